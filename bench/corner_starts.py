"""A trained multi-task run's policies started in the workspace's corners, or by a side: how often they leave, and why.

Loads the final models of a ``train.train`` run (its checkpoint while it still trains), its env configuration and
the room scheduler's state from its checkpoint, puts the simulated robot down at ``--starts`` seeded random poses
within 0.5 m of two sides (with ``--edge LOW HIGH``: LOW-HIGH m from a long side, facing any way; a manual reset,
so at rest), and runs the policies (stochastic, as in training; no learning) for ``--steps`` control steps from each.
Per start it prints the manual resets, the episodes, the short boundary episodes (``--short-steps`` steps or fewer:
ended as soon as the grace period let them), the halts by the edge, the clearance to the nearest edge at the end
and, at the end of the short episodes, the room along the robot's heading line
(:meth:`~minitaur_env.workspace.Workspace.room`), ahead and behind. Two tasks move the robot only along that line:
where both ways meet a side within a few tenths of a metre, neither forward nor backward gets it out of the band,
and it dithers until its gait turns it or it leaves. ``--trace`` prints every episode's clearance to the edge at its
start and end and after the reset that followed it.

Usage::

    python -m bench.corner_starts RUN_FOLDER [--starts 12] [--steps 750] [--short-steps 11] [--seed 0]
        [--edge LOW HIGH] [--trace] [--env KEY=VALUE ...]

``--env`` overrides the run's env keyword arguments (values as JSON, else strings), to try a boundary or
scheduling variant on the same policies: ``--env boundary_grace_s=0.4``, ``--env edge_walk_in_s=4.0``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.utils import set_random_seed

from minitaur_env.backends.sim import PyBulletBackend
from sb3_safe import MultiTaskSafeSAC
from train.train import ALGOS, TrainConfig, make_env


def env_override(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` as a keyword argument; the value is JSON where it parses, else the string."""
    key, sep, value = text.partition("=")
    if not (sep and key.isidentifier()):
        raise argparse.ArgumentTypeError(f"--env takes KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def corner_poses(half_extent: np.ndarray, count: int, seed: int) -> list[tuple[float, float, float]]:
    """``count`` poses (x, y, yaw) in random corners, 0.2-0.5 m from the short side and from the long side."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        sx, sy = rng.choice([-1.0, 1.0], 2)
        x, y = half_extent - rng.uniform(0.2, 0.5, 2)
        poses.append((sx * x, sy * y, rng.uniform(-np.pi, np.pi)))
    return poses


def edge_poses(
    half_extent: np.ndarray, count: int, seed: int, within: tuple[float, float]
) -> list[tuple[float, float, float]]:
    """``count`` poses (x, y, yaw) by a random long side, ``within`` m (low, high) from it and at least 0.5 m from
    the short sides, facing any way: where an early gait that cannot walk yet has to get back in by itself."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        x = rng.uniform(-1.0, 1.0) * (half_extent[0] - 0.5)
        y = rng.choice([-1.0, 1.0]) * (half_extent[1] - rng.uniform(*within))
        poses.append((x, y, rng.uniform(-np.pi, np.pi)))
    return poses


def run_from(
    env: gym.Env,
    model: MultiTaskSafeSAC,
    pose: tuple[float, float, float],
    steps: int,
    short_steps: int,
    trace: bool = False,
) -> tuple[int, int, np.ndarray, float, int]:
    """Walk ``steps`` control steps from ``pose``: the manual resets, episodes, the room ahead and behind at the end
    of every short boundary episode, the clearance (m) to the nearest edge at the end, and the halts by the edge.
    ``trace``: print each episode's task, steps, end, and the clearance at its start, at its end and after the reset
    that followed it (a halt, a walk in, a stand-up or a manual reset moves the robot too)."""
    backend, effort = env.unwrapped.backend, env.unwrapped.human_effort
    workspace = env.unwrapped.workspace
    env.step(np.zeros(env.action_space.shape, dtype=np.float32))  # standing: the next reset sees no velocity
    backend.manual_reset(pose[:2], pose[2])
    obs, info = env.reset()
    before, halts_before, episodes, length, rooms = effort.manual_resets, effort.edge_halts, 0, 0, []
    began = workspace.clearance(backend.read_state().position)
    for _ in range(steps):
        action, _ = model.predict(obs, task=info["task"], deterministic=False)
        obs, _, terminated, truncated, step_info = env.step(action)
        length += 1
        if terminated or truncated:
            ended, task = workspace.clearance(backend.read_state().position), info["task"]
            if step_info.get("truncation_reason") == "boundary" and length <= short_steps:
                heading = np.array([np.cos(step_info["yaw"]), np.sin(step_info["yaw"])])
                xy = np.array([step_info["x"], step_info["y"]])
                rooms.append((workspace.room(xy, heading), workspace.room(xy, -heading)))
            obs, info = env.reset()
            after = workspace.clearance(backend.read_state().position)
            if trace:
                end = step_info.get("truncation_reason") or "fall"
                print(
                    f"    {task:8s} {length:4d} steps, {end:16s} from the edge {began:+.3f} -> {ended:+.3f} m, "
                    f"after the reset ({info['reset_kind']}) {after:+.3f} m"
                )
            episodes, length, began = episodes + 1, 0, after
    clearance = workspace.clearance(backend.read_state().position)
    return effort.manual_resets - before, episodes, np.array(rooms).reshape(-1, 2), clearance, effort.edge_halts - halts_before


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a train.train run folder of a two- or four-task off-policy run")
    parser.add_argument("--starts", type=int, default=12)
    parser.add_argument("--steps", type=int, default=750, help="control steps from each start")
    parser.add_argument("--short-steps", type=int, default=11)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--edge",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        help="start by a long side, LOW-HIGH m from it, instead of in a corner",
    )
    parser.add_argument("--trace", action="store_true", help="print every episode's clearance to the edge")
    parser.add_argument("--env", type=env_override, nargs="*", default=[], help="env keyword overrides, KEY=VALUE")
    args = parser.parse_args()
    config = TrainConfig.load(args.run / "config.json")
    if config.tasks == 1 or config.algo == "ppo":
        parser.error("corner starts need a multi-task off-policy run")
    if args.edge is not None and not (0 < args.edge[0] <= args.edge[1]):
        parser.error(f"--edge takes 0 < LOW <= HIGH, got {args.edge}")
    folder = next((args.run / name for name in ("final", "checkpoint") if (args.run / name / "multitask.json").exists()), None)
    if folder is None:
        parser.error(f"no saved models in {args.run}/final or {args.run}/checkpoint")

    env = make_env(config, **dict(args.env))
    if not isinstance(env.unwrapped.backend, PyBulletBackend):
        parser.error("corner starts place the robot by hand: simulation only")
    model = MultiTaskSafeSAC.load(folder, env=env, learner_class=ALGOS[config.algo])
    set_random_seed(args.seed)  # the policies' sampled actions: the same figures on every run of the same command
    # The room scheduler starts from what the run had learned of its gaits (a fresh one knows nothing of them).
    scheduler_state = _saved_scheduler_state(args.run / "checkpoint" / "env" / "env.json")
    half_extent = env.unwrapped.workspace.half_extent
    if args.edge is None:
        poses = corner_poses(half_extent, args.starts, args.seed)
    else:
        poses = edge_poses(half_extent, args.starts, args.seed, tuple(args.edge))
    total_resets = total_short = total_halts = 0
    clearances = []
    for i, pose in enumerate(poses):
        env.reset(seed=args.seed + i)
        if scheduler_state is not None and env.unwrapped.room_scheduler is not None:
            env.unwrapped.room_scheduler.restore(scheduler_state)
        resets, episodes, rooms, clearance, halts = run_from(env, model, pose, args.steps, args.short_steps, args.trace)
        total_resets, total_short, total_halts = total_resets + resets, total_short + len(rooms), total_halts + halts
        clearances.append(clearance)
        ahead, behind = np.median(rooms, axis=0) if len(rooms) else (np.nan, np.nan)
        room = f"; room ahead / behind at their ends (median) {ahead:.2f} / {behind:.2f} m" if len(rooms) else ""
        print(
            f"start {i:2d} at ({pose[0]:+.2f}, {pose[1]:+.2f}) heading {np.degrees(pose[2]):+4.0f} deg: "
            f"{resets} manual resets, {episodes} episodes, {len(rooms)} short boundary episodes, {halts} halts, "
            f"{clearance:.2f} m from the edge at the end{room}",
            flush=True,
        )
    print(
        f"{total_resets} manual resets, {total_short} short boundary episodes and {total_halts} halts in "
        f"{args.starts} x {args.steps} steps; from the edge at the end: median {np.median(clearances):.2f} m"
    )


def _saved_scheduler_state(path: Path) -> dict | None:
    """The room scheduler's state in a run's saved env state, if any."""
    if not path.exists():
        return None
    return json.loads(path.read_text()).get("room_scheduler")


if __name__ == "__main__":
    main()
