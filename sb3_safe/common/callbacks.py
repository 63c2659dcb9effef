"""SB3 callbacks that account for human effort: falls, stand-ups, manual resets, time spent resetting."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

#: The env's human-effort counters (``info["human_effort"]``), counted per episode.
EFFORT_COUNTERS = [
    "falls",
    "stand_ups",
    "stand_up_failures",
    "manual_resets_out_of_workspace",
    "manual_resets_stuck",
    "manual_resets",
    "boundary_truncations",
    "time_limit_truncations",
    "task_switches",
    "stand_up_time_s",
    "manual_reset_time_s",
    "reset_time_s",
    "link_restore_time_s",
]
#: Columns of the episode table (``episodes.csv``), one row per finished episode.
EPISODE_COLUMNS = [
    "episode",
    "task",
    "timestep",
    "steps",
    "return",
    "task_return",
    "speed_m_s",
    "yaw_rate_rad_s",
    "end",
    "reset_kind",
    "x_end",
    "y_end",
    *EFFORT_COUNTERS,
]


def _write_csv(frame: pd.DataFrame, path: Path) -> None:
    """Write atomically: a killed run leaves the previous file, never half of one."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    frame.to_csv(tmp, index=False)
    os.replace(tmp, path)


class HumanEffortCallback(BaseCallback):
    """Counts what the paper counts, per task and in total, from the ``MinitaurReal-v0`` infos.

    Each finished episode becomes a row of a pandas table: its task, return (``task_return``: less the fixed
    safety penalty of :class:`SafetyPenaltyWrapper`, so baselines compare in task reward), length, mean speed along the
    task direction (m/s) and yaw rate (rad/s), how it ended (``fall``, ``time_limit``, ``boundary``,
    ``out_of_workspace``), the kind of the reset that followed, and how much each of the env's counters
    (falls, stand-ups, manual resets, time spent resetting, ...) grew over the episode and that reset, so
    the effort is charged to the task that caused it. The env's own counters are the source: the callback
    differences the ``human_effort`` snapshots of consecutive resets. :meth:`summary` sums the rows per
    task and in total; the sums go to SB3's logger as ``effort/<counter>`` and ``effort/<task>/<counter>`` at
    every episode end and, with ``log_dir``, to ``episodes.csv`` and ``path.csv`` (the torso's x, y and
    task every ``path_every`` steps).

    :param log_dir: folder for the CSV files (``None``: keep them in memory only)
    :param path_every: record the path every this many steps (0: not at all)
    :param save_every_episodes: rewrite the CSV files every this many episodes (and at the end)
    """

    def __init__(
        self, log_dir: str | Path | None = None, path_every: int = 5, save_every_episodes: int = 10, verbose: int = 0
    ):
        super().__init__(verbose)
        if path_every < 0 or save_every_episodes < 1:
            raise ValueError(f"need path_every >= 0 and save_every_episodes >= 1, got {path_every!r}, {save_every_episodes!r}")
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.path_every = path_every
        self.save_every_episodes = save_every_episodes
        self.episodes: list[dict[str, Any]] = []
        self.path: list[tuple[int, int, float, float, str]] = []
        self._running: dict[int, dict[str, Any]] = {}
        self._effort: dict[int, dict[str, float]] = {}  # the latest human_effort snapshot per env

    def _on_training_start(self) -> None:
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        for i in range(self.training_env.num_envs):
            self._effort[i] = self._reset_info(i).get("human_effort", {})

    def _on_step(self) -> bool:
        rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
        for i, (reward, done, info) in enumerate(zip(rewards, dones, infos)):
            run = self._running.setdefault(i, {"steps": 0, "return": 0.0, "penalty": 0.0, "speed": 0.0, "yaw_rate": 0.0})
            run["steps"] += 1
            run["return"] += float(reward)
            run["penalty"] += float(info.get("reward_safety", 0.0))  # SafetyPenaltyWrapper's w f_s, if any
            run["speed"] += float(info.get("forward_velocity", 0.0)) * self._direction(info)
            run["yaw_rate"] += float(info.get("yaw_rate", 0.0))
            if self.path_every and self.num_timesteps % self.path_every == 0:
                self.path.append((self.num_timesteps, len(self.episodes), info["x"], info["y"], info["task"]))
            if done:
                self._finish(i, info, self._reset_info(i))
        return True

    @staticmethod
    def _direction(info: dict[str, Any]) -> float:
        """+1 when the task walks forward, -1 backward (speeds are reported along the task's direction)."""
        return -1.0 if info.get("task") == "backward" else 1.0

    def _reset_info(self, env_index: int) -> dict[str, Any]:
        reset_infos = getattr(self.training_env, "reset_infos", None)  # a VecEnv keeps each env's latest reset info
        return reset_infos[env_index] if reset_infos else {}

    def _finish(self, env_index: int, info: dict[str, Any], reset_info: dict[str, Any]) -> None:
        run = self._running.pop(env_index)
        task = info["task"]
        before, after = self._effort.get(env_index, {}), reset_info.get("human_effort", info.get("human_effort", {}))
        self._effort[env_index] = after
        row = {
            "episode": len(self.episodes),
            "task": task,
            "timestep": self.num_timesteps,
            "steps": run["steps"],
            "return": run["return"],
            "task_return": run["return"] - run["penalty"],
            "speed_m_s": run["speed"] / run["steps"],
            "yaw_rate_rad_s": run["yaw_rate"] / run["steps"],
            "end": "fall" if info.get("truncation_reason") is None else info["truncation_reason"],
            "reset_kind": reset_info.get("reset_kind", ""),
            "x_end": info["x"],
            "y_end": info["y"],
            **{name: after.get(name, 0) - before.get(name, 0) for name in EFFORT_COUNTERS},
        }
        self.episodes.append(row)
        summary = self.summary()
        for name, value in summary.loc["total"].items():
            self.logger.record(f"effort/{name}", value)
        for name, value in summary.loc[task].items():
            self.logger.record(f"effort/{task}/{name}", value)
        if self.log_dir is not None and len(self.episodes) % self.save_every_episodes == 0:
            self.save()

    def summary(self) -> pd.DataFrame:
        """Counters per task (rows) and in total (row ``total``)."""
        table = pd.DataFrame(self.episodes, columns=EPISODE_COLUMNS)
        counters = table[["task", "steps", *EFFORT_COUNTERS]].assign(episodes=1)
        counters = counters.astype({name: float for name in ["steps", *EFFORT_COUNTERS]})  # numeric even when empty
        per_task = counters.groupby("task").sum(numeric_only=True)
        per_task.loc["total"] = per_task.sum()
        return per_task

    def save(self) -> None:
        """Write ``episodes.csv`` and ``path.csv`` to ``log_dir``."""
        if self.log_dir is None:
            raise ValueError("HumanEffortCallback has no log_dir to save to")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        _write_csv(pd.DataFrame(self.episodes, columns=EPISODE_COLUMNS), self.log_dir / "episodes.csv")
        _write_csv(pd.DataFrame(self.path, columns=["timestep", "episode", "x", "y", "task"]), self.log_dir / "path.csv")

    def _on_training_end(self) -> None:
        if self.log_dir is not None:
            self.save()


class ControlTimingCallback(BaseCallback):
    """Logs how well a hardware backend's control loop keeps its period while the learner trains.

    At a rollout end, at most once every ``every`` control steps, it records ``hardware/period_error_p50_ms``,
    ``_p99_ms`` and ``_max_ms`` (lateness of the loop's ticks), ``hardware/deadline_misses``,
    ``hardware/round_trip_ms`` and ``hardware/rejected_messages`` to SB3's logger. Envs whose backend has no
    ``timing`` (the simulator) are skipped.

    :param every: control steps between records (the multi-task learner ends a rollout at every step, and the
        percentiles cover up to 100k ticks)
    """

    def __init__(self, every: int = 50, verbose: int = 0) -> None:
        super().__init__(verbose)
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.every = every
        self._recorded_at: int | None = None

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if self._recorded_at is not None and self.num_timesteps - self._recorded_at < self.every:
            return
        self._recorded_at = self.num_timesteps
        for backend in self.training_env.get_attr("backend"):
            timing = getattr(backend, "timing", None)
            if timing is None:
                continue
            for name, value in timing.percentiles().items():
                self.logger.record(f"hardware/period_error_{name}_ms", value * 1000)
            self.logger.record("hardware/deadline_misses", timing.deadline_misses)
            self.logger.record("hardware/round_trip_ms", backend.round_trip_s * 1000)
            self.logger.record("hardware/rejected_messages", backend.states.rejected.total() + backend.poses.rejected.total())
