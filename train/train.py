"""Train the simulated Minitaur to walk with minimal human effort: the paper's system, end to end.

The default is the paper's flat-ground experiment: a 5.0x2.0 m workspace, the forward and backward tasks
scheduled by the workspace centre, one SafeSAC per task, 2 gradient steps per control step. Each run
writes one folder, ``<out>/<run name>/``, named after its configuration and seed::

    config.json           the configuration (a resumed run reads it back)
    episodes.csv          one row per episode: task, return, speed, how it ended, human-effort counters
    path.csv              the torso's x, y and task every 5 control steps
    eval.csv              deterministic evaluation episodes (with --eval-every)
    logs/<segment>/       SB3's CSV logs (progress.csv per task: lambda, losses, ...), one segment per (re)start
    checkpoint/           the latest checkpoint: models, replay buffers, the CSV tables at that step
    final/                the final models
    plots/*.png           learning curves, human effort over training, the path in the workspace

``--resume`` continues a killed run from its checkpoint, replay buffers and counters included.

Usage::

    python -m train.train [--algo safe_sac] [--tasks 2] [--terrain flat] [--workspace large] [--seed 0]
                          [--steps 60000] [--out runs] [--resume]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from minitaur_env.backends.hardware import terminal_operator
from minitaur_env.hardware.protocol import load_key
from minitaur_env.scheduler import task_set
from minitaur_env.terrain import TERRAINS
from minitaur_env.workspace import WORKSPACE_PRESETS, Workspace
from sb3_safe import HumanEffortCallback, MultiTaskSafeSAC, SafeSAC, SafetyPenaltyWrapper
from sb3_safe.common.callbacks import EPISODE_COLUMNS, ControlTimingCallback

ALGOS: dict[str, type[BaseAlgorithm]] = {"safe_sac": SafeSAC, "sac": SAC, "td3": TD3, "ppo": PPO}
OFF_POLICY = ("safe_sac", "sac", "td3")
EVAL_COLUMNS = ["timestep", "task", "task_timesteps", "steps", "fell", "speed_m_s", "yaw_rate_rad_s", "drift_m"]
PATH_COLUMNS = ["timestep", "episode", "x", "y", "task"]


@dataclass
class TrainConfig:
    """One training run. ``tasks=1`` is the paper's single-task baseline: one forward policy, no scheduler.

    ``reward_scale``, ``drift_weight`` and ``boundary_stopping_s`` are this project's defaults, not the paper's
    (see the README): at reward scale 1 a step's reward (a few mm) is lost beside SAC's entropy bonus; the drift
    cost and the band that widens with the outward speed keep a fast two-task robot from leaving the workspace
    by a long side.

    ``key_file`` (hardware) names the file of the link's shared key; ``None``: ``$MINITAUR_LINK_KEY_FILE`` or
    ``$MINITAUR_LINK_KEY`` (the README's hardware section). The key itself is never stored in ``config.json``.
    """

    algo: str = "safe_sac"
    safety_weight: float = 0.0
    tasks: int = 2
    terrain: str = "flat"
    workspace: str = "large"
    seed: int = 0
    steps: int = 60_000
    reward_scale: float = 20.0
    drift_weight: float = 1.0
    boundary_margin: float = 0.2
    boundary_stopping_s: float = 0.3
    episode_s: float = 5.0
    gradient_steps: int = 2
    learning_starts: int = 1000
    batch_size: int = 256
    net_arch: tuple[int, ...] = (256, 256)
    rollout_steps: int = 2048
    checkpoint_every: int = 5000
    eval_every: int = 0
    threads: int = 1
    backend: str = "sim"
    robot_address: str = "127.0.0.1:9870"
    pose_address: str = "127.0.0.1:9871"
    key_file: str | None = None

    def __post_init__(self) -> None:
        self.net_arch = tuple(self.net_arch)
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; choose one of {sorted(ALGOS)}")
        if self.tasks not in (1, 2, 4):
            raise ValueError(f"tasks must be 1 (single-task baseline), 2 or 4, got {self.tasks!r}")
        if self.algo == "ppo" and self.tasks != 1:
            raise ValueError(
                f"algo 'ppo' is on-policy and its rollouts cannot be split episode by episode between tasks: "
                f"use it with tasks=1, got tasks={self.tasks!r}"
            )
        if self.algo == "safe_sac" and self.safety_weight != 0:
            raise ValueError(f"safety_weight is for the stock baselines; SafeSAC learns its own, got {self.safety_weight!r}")
        if self.terrain not in TERRAINS:
            raise ValueError(f"unknown terrain {self.terrain!r}; choose one of {sorted(TERRAINS)}")
        if self.workspace not in WORKSPACE_PRESETS:
            raise ValueError(f"unknown workspace {self.workspace!r}; choose one of {sorted(WORKSPACE_PRESETS)}")
        # the boundary band's checks, with their messages naming the value
        Workspace(*WORKSPACE_PRESETS[self.workspace], margin=self.boundary_margin, stopping_time_s=self.boundary_stopping_s)
        for name in ("steps", "gradient_steps", "batch_size", "rollout_steps", "checkpoint_every", "threads"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        for name in ("learning_starts", "eval_every"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a non-negative integer, got {getattr(self, name)!r}")
        if not (np.isfinite(self.safety_weight) and self.safety_weight >= 0):
            raise ValueError(f"safety_weight must be finite and non-negative, got {self.safety_weight!r}")
        if self.backend not in ("sim", "hardware"):
            raise ValueError(f"backend must be 'sim' or 'hardware', got {self.backend!r}")
        if self.backend == "hardware" and self.eval_every:
            raise ValueError(f"eval_every needs a second robot: use it in sim only, got eval_every={self.eval_every!r}")
        for name in ("robot_address", "pose_address"):
            _address(getattr(self, name), name)
        if self.backend == "hardware":
            load_key(self.key_file)  # no key, an unreadable or a short one: say so now, not after the setup
        if not self.net_arch or min(self.net_arch) < 1:
            raise ValueError(f"net_arch must be positive layer sizes, got {self.net_arch!r}")

    @property
    def task_names(self) -> tuple[str, ...]:
        return ("forward",) if self.tasks == 1 else task_set(self.tasks)

    @property
    def run_name(self) -> str:
        algo = self.algo if self.algo == "safe_sac" else f"{self.algo}_w{self.safety_weight:g}"
        return f"{algo}-{self.tasks}task-{self.terrain}-{self.workspace}-seed{self.seed}"

    def env_kwargs(self) -> dict[str, Any]:
        hardware = {}
        if self.backend == "hardware":
            hardware = dict(
                backend="hardware",
                backend_options=dict(
                    robot_address=_address(self.robot_address, "robot_address"),
                    pose_address=_address(self.pose_address, "pose_address"),
                    operator=terminal_operator,  # manual resets, lost links: a prompt in this terminal
                    key_file=self.key_file,
                ),
            )
        return dict(
            **hardware,
            terrain=self.terrain,
            workspace=self.workspace,
            tasks=None if self.tasks == 1 else self.tasks,
            task="forward",
            reward_scale=self.reward_scale,
            drift_weight=self.drift_weight,
            boundary_margin=self.boundary_margin,
            boundary_stopping_s=self.boundary_stopping_s,
            episode_duration_s=self.episode_s,
        )

    def save(self, path: Path) -> None:
        _write_atomic(path, json.dumps(dataclasses.asdict(self), indent=2))

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        return cls(**json.loads(path.read_text()))


def _address(text: str, name: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not (host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"{name} must be host:port, got {text!r}")
    return host, int(port)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def make_env(config: TrainConfig, **overrides: Any) -> gym.Env:
    """The training env: ``MinitaurReal-v0`` with the run's knobs, and the fixed safety penalty for the baselines."""
    env = gym.make("MinitaurReal-v0", **{**config.env_kwargs(), **overrides})
    if config.algo != "safe_sac":
        env = SafetyPenaltyWrapper(env, config.safety_weight)
    return env


def make_model(config: TrainConfig, env: gym.Env, log_dir: Path) -> MultiTaskSafeSAC | BaseAlgorithm:
    """One learner per task (off-policy algorithms), or one stock PPO for the single-task baseline."""
    kwargs: dict[str, Any] = dict(policy_kwargs=dict(net_arch=list(config.net_arch)))
    if config.algo == "ppo":
        model = PPO(
            "MlpPolicy",
            env,
            n_steps=config.rollout_steps,
            batch_size=min(64, config.rollout_steps),
            seed=config.seed,
            **kwargs,
        )
        model.set_logger(configure(str(log_dir / "forward"), ["csv"]))
        return model
    # A learner never holds more than the run's steps; SB3's default of 1M rows would make every checkpoint
    # pickle about 1 GB of empty buffer per task. Sampling is the same: SB3 samples from the filled part.
    buffer_size = min(1_000_000, config.steps)
    kwargs.update(learning_starts=config.learning_starts, batch_size=config.batch_size, buffer_size=buffer_size)
    return MultiTaskSafeSAC(
        "MlpPolicy",
        env,
        tasks=config.task_names,
        learner_class=ALGOS[config.algo],
        gradient_steps=config.gradient_steps,
        seed=config.seed,
        log_dir=log_dir,
        learner_kwargs=kwargs,
    )


def load_model(config: TrainConfig, env: gym.Env, folder: Path, log_dir: Path) -> MultiTaskSafeSAC | BaseAlgorithm:
    """A model saved by :func:`save_model`, replay buffers included."""
    if config.algo == "ppo":
        model = PPO.load(folder / "forward.zip", env=env)
        model.set_logger(configure(str(log_dir / "forward"), ["csv"]))
        return model
    return MultiTaskSafeSAC.load(folder, env=env, learner_class=ALGOS[config.algo], log_dir=log_dir)


def save_model(model: MultiTaskSafeSAC | BaseAlgorithm, folder: Path, include_replay_buffers: bool) -> None:
    if isinstance(model, MultiTaskSafeSAC):
        model.save(folder, include_replay_buffers=include_replay_buffers)
    else:
        folder.mkdir(parents=True, exist_ok=True)
        model.save(folder / "forward.zip")


def policy_for(model: MultiTaskSafeSAC | BaseAlgorithm, task: str):
    """``obs -> action`` of one task's policy, deterministic."""
    if isinstance(model, MultiTaskSafeSAC):
        return lambda obs: model.predict(obs, task=task, deterministic=True)[0]
    return lambda obs: model.predict(obs, deterministic=True)[0]


def task_timesteps(model: MultiTaskSafeSAC | BaseAlgorithm, task: str) -> int:
    if isinstance(model, MultiTaskSafeSAC):
        return model.learners[task].num_timesteps
    return model.num_timesteps


def evaluate(policy, env: gym.Env, task: str, seed: int) -> dict[str, Any]:
    """One deterministic episode of ``task`` from the workspace centre: mean speed along the task direction
    (m/s), mean yaw rate (rad/s) and the drift across the direction (m). ``env`` is a single-task env of ``task``."""
    obs, info = env.reset(seed=seed)
    x0, y0, yaw0 = info["x"], info["y"], info["yaw"]
    direction = -1.0 if task == "backward" else 1.0
    speed, yaw_rate, steps, terminated, done = 0.0, 0.0, 0, False, False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        speed += direction * info["forward_velocity"]
        yaw_rate += info["yaw_rate"]
        steps += 1
        done = terminated or truncated
    drift = float(np.array([info["x"] - x0, info["y"] - y0]) @ [-np.sin(yaw0), np.cos(yaw0)])
    return dict(steps=steps, fell=bool(terminated), speed_m_s=speed / steps, yaw_rate_rad_s=yaw_rate / steps, drift_m=drift)


class CheckpointAndEvalCallback(BaseCallback):
    """Every ``checkpoint_every`` control steps, a checkpoint that a killed run resumes from; every
    ``eval_every`` steps, one deterministic episode per task on a separate evaluation env.

    SB3's ``CheckpointCallback`` keeps every checkpoint under a new name; a resumable run needs one latest
    checkpoint, written so that a kill at any moment leaves a whole one: it is written beside the old one,
    then swapped in by renames.
    """

    def __init__(self, run: TrainingRun) -> None:
        super().__init__()
        self.run = run

    def _on_step(self) -> bool:
        config, step = self.run.config, self.run.model.num_timesteps
        if config.eval_every and step % config.eval_every == 0:
            self.run.evaluate()
        if step % config.checkpoint_every == 0:
            self.run.checkpoint()
        return True


class TrainingRun:
    """A run folder and everything in it: make or resume, learn, checkpoint, evaluate, plot.

    :param config: the run's configuration
    :param out: the folder that holds the run folders
    :param resume: continue the run in ``out/<config.run_name>`` from its checkpoint
    """

    def __init__(self, config: TrainConfig, out: str | Path = "runs", resume: bool = False) -> None:
        self.folder = Path(out) / config.run_name
        config_file = self.folder / "config.json"
        if resume:
            if not config_file.exists():
                raise FileNotFoundError(f"nothing to resume: {config_file} does not exist")
            saved = TrainConfig.load(config_file)
            # The run is what it was; only its length may change on resume.
            config = dataclasses.replace(saved, steps=config.steps)
        elif config_file.exists():
            raise FileExistsError(f"{self.folder} holds a run already: pass --resume to continue it, or another --out")
        self.config = config
        th.set_num_threads(config.threads)
        self.folder.mkdir(parents=True, exist_ok=True)
        config.save(config_file)

        checkpoint = self._checkpoint_folder()
        segment = len(list((self.folder / "logs").glob("segment*"))) if (self.folder / "logs").exists() else 0
        log_dir = self.folder / "logs" / f"segment{segment}"  # SB3's CSV writer truncates: a new folder per (re)start
        self.env = make_env(config)
        self.effort = HumanEffortCallback(log_dir=self.folder)
        self.eval_rows: list[dict[str, Any]] = []
        if resume and checkpoint is not None:
            self.model = load_model(config, self.env, checkpoint, log_dir)
            self.effort.episodes = pd.read_csv(checkpoint / "episodes.csv").to_dict("records")
            self.effort.path = list(pd.read_csv(checkpoint / "path.csv").itertuples(index=False, name=None))
            self.eval_rows = pd.read_csv(checkpoint / "eval.csv").to_dict("records")
            self.resumed_from = self.model.num_timesteps
        else:
            self.model = make_model(config, self.env, log_dir)
            self.resumed_from = 0
        self._eval_envs: dict[str, gym.Env] = {}

    def _checkpoint_folder(self) -> Path | None:
        for name in ("checkpoint", "checkpoint.old"):  # .old: a kill came between the two renames
            if (self.folder / name / "state.json").exists():
                return self.folder / name
        return None

    def learn(self, progress_bar: bool = True) -> TrainingRun:
        """Train up to ``config.steps`` control steps in all, then save the final models and the plots."""
        remaining = self.config.steps - self.model.num_timesteps
        if remaining > 0:
            callbacks = [self.effort, CheckpointAndEvalCallback(self), ControlTimingCallback()]
            if isinstance(self.model, MultiTaskSafeSAC):
                self.model.learn(remaining, callback=callbacks, progress_bar=progress_bar)
            else:
                self.model.learn(remaining, callback=callbacks, progress_bar=progress_bar, reset_num_timesteps=False)
        self.effort.save()
        self._save_eval()
        save_model(self.model, self.folder / "final", include_replay_buffers=False)
        self.checkpoint()
        self.plot()
        return self

    def checkpoint(self) -> None:
        """Write the latest checkpoint: models, replay buffers, the CSV tables and the step count."""
        new, current, old = (self.folder / name for name in ("checkpoint.new", "checkpoint", "checkpoint.old"))
        shutil.rmtree(new, ignore_errors=True)
        save_model(self.model, new, include_replay_buffers=True)
        pd.DataFrame(self.effort.episodes, columns=EPISODE_COLUMNS).to_csv(new / "episodes.csv", index=False)
        pd.DataFrame(self.effort.path, columns=PATH_COLUMNS).to_csv(new / "path.csv", index=False)
        pd.DataFrame(self.eval_rows, columns=EVAL_COLUMNS).to_csv(new / "eval.csv", index=False)
        (new / "state.json").write_text(json.dumps(dict(num_timesteps=self.model.num_timesteps, time=time.time())))
        shutil.rmtree(old, ignore_errors=True)
        if current.exists():
            os.replace(current, old)
        os.replace(new, current)
        shutil.rmtree(old, ignore_errors=True)
        self.effort.save()

    def evaluate(self) -> list[dict[str, Any]]:
        """One deterministic episode per task, appended to ``eval.csv``."""
        rows = []
        for task in self.config.task_names:
            if task not in self._eval_envs:
                self._eval_envs[task] = make_env(self.config, tasks=None, task=task)
            result = evaluate(policy_for(self.model, task), self._eval_envs[task], task, seed=self.config.seed)
            rows.append(
                dict(timestep=self.model.num_timesteps, task=task, task_timesteps=task_timesteps(self.model, task), **result)
            )
        self.eval_rows += rows
        self._save_eval()
        return rows

    def _save_eval(self) -> None:
        if self.eval_rows:
            _write_atomic(self.folder / "eval.csv", pd.DataFrame(self.eval_rows, columns=EVAL_COLUMNS).to_csv(index=False))

    def plot(self) -> list[Path]:
        from train.plots import plot_run

        return plot_run(self.folder)

    def close(self) -> None:
        self.env.close()
        for env in self._eval_envs.values():
            env.close()


def parse_args(argv: list[str] | None = None) -> tuple[TrainConfig, Path, bool, bool]:
    defaults = TrainConfig()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add = parser.add_argument
    add("--algo", choices=sorted(ALGOS), default=defaults.algo, help="safe_sac, or a stock SB3 baseline")
    add("--safety-weight", type=float, default=defaults.safety_weight, help="fixed w of r + w f_s (baselines only)")
    add("--tasks", type=int, choices=[1, 2, 4], default=defaults.tasks, help="1: single-task forward baseline")
    add("--terrain", choices=sorted(TERRAINS), default=defaults.terrain)
    add("--workspace", choices=sorted(WORKSPACE_PRESETS), default=defaults.workspace)
    add("--seed", type=int, default=defaults.seed)
    add("--steps", type=int, default=defaults.steps, help="control steps in all (all tasks together)")
    add("--reward-scale", type=float, default=defaults.reward_scale)
    add("--drift-weight", type=float, default=defaults.drift_weight, help="cost per m of sideways drift")
    add("--boundary-margin", type=float, default=defaults.boundary_margin, help="m")
    add("--boundary-stopping-s", type=float, default=defaults.boundary_stopping_s, help="band widening, s of outward speed")
    add("--episode-s", type=float, default=defaults.episode_s, help="episode time limit, s")
    add("--gradient-steps", type=int, default=defaults.gradient_steps, help="per control step")
    add("--learning-starts", type=int, default=defaults.learning_starts, help="random steps per learner first")
    add("--batch-size", type=int, default=defaults.batch_size)
    add("--net-arch", type=int, nargs="+", default=list(defaults.net_arch), help="hidden layer sizes")
    add("--rollout-steps", type=int, default=defaults.rollout_steps, help="PPO's n_steps")
    add("--checkpoint-every", type=int, default=defaults.checkpoint_every, help="control steps")
    add("--eval-every", type=int, default=defaults.eval_every, help="control steps; 0: no evaluation")
    add("--threads", type=int, default=defaults.threads, help="torch threads")
    add("--backend", choices=["sim", "hardware"], default=defaults.backend, help="hardware: the real robot (README)")
    add("--robot-address", default=defaults.robot_address, help="host:port of the robot (hardware)")
    add("--pose-address", default=defaults.pose_address, help="host:port of the motion-capture source (hardware)")
    add(
        "--key-file",
        default=defaults.key_file,
        help="the link's key (hardware); default: $MINITAUR_LINK_KEY_FILE or $MINITAUR_LINK_KEY",
    )
    add("--out", type=Path, default=Path("runs"), help="folder of the run folders")
    add("--resume", action="store_true", help="continue the run from its checkpoint")
    add("--no-progress-bar", action="store_true")
    args = vars(parser.parse_args(argv))
    out, resume, no_bar = args.pop("out"), args.pop("resume"), args.pop("no_progress_bar")
    args["net_arch"] = tuple(args["net_arch"])
    try:
        config = TrainConfig(**args)
    except ValueError as error:
        parser.error(str(error))
    return config, out, resume, not no_bar


def main(argv: list[str] | None = None) -> None:
    config, out, resume, progress_bar = parse_args(argv)
    try:
        run = TrainingRun(config, out=out, resume=resume)
    except (FileExistsError, FileNotFoundError) as error:
        raise SystemExit(f"error: {error}") from None
    started = time.perf_counter()
    print(f"run folder: {run.folder} (from step {run.resumed_from})", flush=True)
    run.learn(progress_bar=progress_bar)
    run.close()
    summary = run.effort.summary()
    print(f"{run.model.num_timesteps} control steps in {(time.perf_counter() - started) / 60:.1f} min")
    print(summary[["episodes", "steps", "falls", "stand_ups", "manual_resets", "reset_time_s"]].to_string())


if __name__ == "__main__":
    main()
