"""Watch a trained run: play its policies in the simulator, print what they do, record MP4s.

It plays a ``train.train`` run's final policies (``--checkpoint``: those of its latest checkpoint, e.g. of a run
still training) for ``--episodes`` episodes, either one task's (``--task forward``: each episode from the workspace
centre, as the run's evaluations) or the run's own schedule (``--task scheduled``, the default for a multi-task
run: the scheduler picks each episode's task and the resets do not teleport, as in training). The actions are
deterministic unless ``--stochastic`` (sampled, as in training). It prints one line per episode (its task, steps,
speed along the task's direction, yaw rate, mean |yaw rate| (the veer and the sway), how it ended) and the env's
human-effort counters at the end.
``--video FOLDER`` records every episode as an MP4 there, through gymnasium's ``RecordVideo``, with the workspace
boundary (red) and the inner edge of its band (orange) drawn on the floor.

A run trained on the hardware backend is played in the simulator, with its other settings. A folder of policies
exported by ``train.export`` (e.g. the repository's ``policies/flat-4task``) plays as its run would.

Usage::

    python -m train.watch runs/safe_sac-4task-flat-large-seed0 [--task scheduled|forward|backward|left|right]
        [--checkpoint] [--stochastic] [--episodes 4] [--seed 0] [--video videos/] [--size 480x360]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import pandas as pd

from sb3_safe import MultiTaskSafeSAC, TaskPolicies
from train.train import LATEST, CheckpointError, TrainConfig, load_model, make_env, play_episode, saved_config

#: ``--task``'s value for the run's own schedule.
SCHEDULED = "scheduled"
#: The columns of an episode's line, besides its number and task.
PLAYED = ("steps", "speed_m_s", "yaw_rate_rad_s", "abs_yaw_rate_rad_s", "end")


def watch_env(
    config: TrainConfig, task: str, video: Path | None = None, size: tuple[int, int] = (480, 360), name: str | None = None
) -> gym.Env:
    """The run's env in the simulator, for one ``task`` (or :data:`SCHEDULED`: the run's tasks and scheduler), with
    frames recorded to ``video`` (one MP4 per episode, ``<name>-<task>-episode-<k>.mp4``; ``name``: the run's folder
    name, default its configuration's) when given."""
    overrides: dict[str, Any] = {} if task == SCHEDULED else dict(tasks=None, task=task)
    if video is not None:
        overrides.update(render_mode="rgb_array", render_width=size[0], render_height=size[1])
    env = make_env(config, **overrides)
    if video is not None:
        env = gym.wrappers.RecordVideo(
            env,
            str(video),
            episode_trigger=lambda episode: True,
            name_prefix=f"{name or config.run_name}-{task}",
            disable_logger=True,
        )
    return env


def play(
    model, env: gym.Env, episodes: int, deterministic: bool = True, seed: int = 0, fixed_task: bool = False
) -> pd.DataFrame:
    """``episodes`` episodes of the model's policies on ``env``: one row each (task, steps, speed along the task's
    direction in m/s, yaw rate and mean |yaw rate| in rad/s, how it ended; :func:`~train.train.play_episode`). With
    ``fixed_task`` every episode starts from the workspace centre (a reset with a seed: ``seed``, ``seed + 1``, ...);
    else the resets are the env's own, after the first."""
    rows = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode) if fixed_task or episode == 0 else env.reset()
        task = info["task"]
        if isinstance(model, (MultiTaskSafeSAC, TaskPolicies)):
            policy = lambda obs, task=task: model.predict(obs, task=task, deterministic=deterministic)[0]  # noqa: E731
        else:
            policy = lambda obs: model.predict(obs, deterministic=deterministic)[0]  # noqa: E731
        result = play_episode(policy, env, task, obs, info)
        rows.append(dict(episode=episode, task=task, **{name: result[name] for name in PLAYED}))
    return pd.DataFrame(rows)


def parse_size(text: str) -> tuple[int, int]:
    width, _, height = text.partition("x")
    try:
        size = int(width), int(height)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a frame size is WIDTHxHEIGHT, got {text!r}") from None
    if min(size) < 16:
        raise argparse.ArgumentTypeError(f"a frame is at least 16x16 pixels, got {text!r}")
    return size


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder written by train.train, or policies exported by train.export")
    parser.add_argument("--task", help=f"a task of the run, or {SCHEDULED!r} (default: scheduled, or the run's one task)")
    parser.add_argument("--checkpoint", action="store_true", help="the latest checkpoint's policies, not the final ones")
    parser.add_argument("--stochastic", action="store_true", help="sampled actions, as in training")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--video", type=Path, help="a folder: one MP4 per episode, the boundary drawn in")
    parser.add_argument("--size", type=parse_size, default=(480, 360), help="the video's frame size, WIDTHxHEIGHT")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    try:
        # Played in the simulator, the learners acting only: no learner process, no robot (nor its key).
        config = saved_config(args.run / "config.json", backend="sim", learning="lockstep", unthrottled=False)
    except (FileNotFoundError, CheckpointError) as error:
        parser.error(f"{args.run} is not a run folder that can be played: {error}")
    tasks = config.task_names
    task = args.task or (SCHEDULED if len(tasks) > 1 else tasks[0])
    if task != SCHEDULED and task not in tasks:
        parser.error(f"--task must be one of the run's tasks {list(tasks)} or {SCHEDULED!r}, got {task!r}")
    if task == SCHEDULED and len(tasks) == 1:
        task = tasks[0]
    exported = TaskPolicies.saved_in(args.run)
    folder = args.run / (LATEST if args.checkpoint else "final")
    if exported and args.checkpoint:
        parser.error(f"{args.run} holds exported policies (train.export), not a run's checkpoints: drop --checkpoint")
    if not exported and not folder.is_dir():
        parser.error(f"{folder} does not exist (a run still training has only --checkpoint)")
    env = watch_env(config, task, args.video, args.size, name=args.run.name)
    model = TaskPolicies.load(args.run, env=env) if exported else load_model(config, env, folder)
    try:
        table = play(
            model, env, args.episodes, deterministic=not args.stochastic, seed=args.seed, fixed_task=task != SCHEDULED
        )
        effort = env.unwrapped.human_effort.as_dict()
    finally:
        env.close()
    print(table.to_string(index=False, float_format=lambda value: f"{value:.3f}"))
    print("human effort: " + ", ".join(f"{name} {value:g}" for name, value in effort.items()))
    if args.video is not None:
        for path in sorted(args.video.glob(f"{args.run.name}-{task}-episode-*.mp4")):
            print(f"video: {path}")


if __name__ == "__main__":
    main()
