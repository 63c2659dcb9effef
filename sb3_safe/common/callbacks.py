"""SB3 callbacks that account for human effort: falls, stand-ups, manual resets, time spent resetting."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

from sb3_safe.common.io import write_atomic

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
    "link_losses",
    "link_restore_time_s",
]
#: Columns of the episode table (``episodes.csv``), one row per episode.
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
#: Columns of the path table (``path.csv``).
PATH_COLUMNS = ["timestep", "episode", "x", "y", "task"]


#: What :class:`HumanEffortCallback` needs in every step's ``info`` (``MinitaurReal-v0`` gives them).
REQUIRED_INFO_KEYS = ("x", "y", "task")
#: ``end`` of the row of an episode still under way: while training goes on (a checkpoint), after it stopped, and
#: once a resumed run has taken over (the episode was cut by the stop; the resumed run starts a new one).
IN_PROGRESS, UNFINISHED, INTERRUPTED = "in_progress", "unfinished", "interrupted"
#: The ``end`` of the rows of episodes that the env did not end (their returns are of part of an episode).
CUT_SHORT = (IN_PROGRESS, UNFINISHED, INTERRUPTED)
#: The columns of :meth:`HumanEffortCallback.summary`: sums of the rows, the episodes the env ended, the rows cut short.
SUMMARY_COLUMNS = ["steps", *EFFORT_COUNTERS, "episodes", "cut_short"]


def edge_halt_time_s(episodes: pd.DataFrame) -> pd.Series:
    """Each row's time (s) spent halting the robot by the edge (``MinitaurReal-v0``'s ``edge_halt_s``): its reset time
    less the stand-ups', manual resets' and link restores' (``reset_time_s`` is their sum and the halt's). The halt's
    own counters are not columns of the table, whose columns a saved run's must match."""
    others = episodes[["stand_up_time_s", "manual_reset_time_s", "link_restore_time_s"]].sum(axis=1)
    return (episodes["reset_time_s"] - others).clip(lower=0.0)  # clipped: the sum's rounding, a few 1e-12 s


def ended(episodes: pd.DataFrame) -> pd.DataFrame:
    """The rows of the episodes the env ended: without those under way when a run stopped or was resumed (their
    return, length and speed are of a part of an episode; their effort counters are real and stay in the sums)."""
    return episodes[~episodes["end"].isin(CUT_SHORT)]


class HumanEffortCallback(BaseCallback):
    """Counts what the paper counts, per task and in total, from the ``MinitaurReal-v0`` infos.

    Each episode becomes a row of a pandas table: its task, return (``task_return``: less the fixed safety penalty
    of :class:`SafetyPenaltyWrapper`, so baselines compare in task reward), length, mean speed along the task
    direction (m/s) and yaw rate (rad/s), how it ended, the kind of the reset that followed, and how much each of the
    env's counters (falls, stand-ups, manual resets, time spent resetting, ...) grew over the episode and that reset,
    so the effort is charged to the task that caused it. The env's own counters are the source: the callback
    differences the ``human_effort`` snapshots of consecutive resets.

    ``end`` is what the env said: ``info["truncation_reason"]`` where it gives one (``time_limit``, ``boundary``,
    ``out_of_workspace``, a hardware link loss); ``fall`` where the env's fall counter grew; ``time_limit`` for a
    wrapper's time limit (gymnasium's ``TimeLimit``, ``gym.make(..., max_episode_steps=...)``: SB3 marks it
    ``TimeLimit.truncated``; the env's ``time_limit_truncations`` does not count these); ``terminated`` where another
    env terminated without saying why. The episode under way is a row too, so that the rows' steps always add up to
    the steps taken: ``in_progress`` while training goes on (the tables written at a checkpoint), ``unfinished``
    once it stopped, and ``interrupted`` (reset kind ``resume``) when a resumed run took over from a checkpoint
    (:meth:`state_dict`, :meth:`load_state_dict`).

    :meth:`summary` sums the rows per task and in total (``episodes``: those the env ended; ``cut_short``: the rows
    of :data:`CUT_SHORT`); the sums go to SB3's logger as ``effort/<counter>`` and
    ``effort/<task>/<counter>`` at every episode end and, with ``log_dir``, to ``episodes.csv`` and ``path.csv``
    (the torso's x, y and task every ``path_every`` steps).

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
        #: The finished episodes' rows (:meth:`table` adds the episodes under way).
        self.episodes: list[dict[str, Any]] = []
        self.path: list[tuple[int, int, float, float, str]] = []
        self._running: dict[int, dict[str, Any]] = {}
        self._effort: dict[int, dict[str, float]] = {}  # the latest human_effort snapshot per env
        self._interrupted: dict[int, dict[str, Any]] = {}  # episodes under way at a checkpoint, closed on resume
        self._training = False
        self._info_checked = False
        self._sums: dict[str, dict[str, float]] = {}  # per task: the finished rows' sums (summary() stays cheap)

    def _on_training_start(self) -> None:
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self._training = True
        for i in range(self.training_env.num_envs):
            reset_info = self._reset_info(i)
            if i in self._interrupted:  # its steps are counted; the resumed run's reset began a new episode
                self._running[i] = self._interrupted.pop(i)
                self._finish(i, INTERRUPTED, reset_info.get("reset_kind", ""), reset_info.get("human_effort", {}))
            self._effort[i] = reset_info.get("human_effort", {})

    def _on_step(self) -> bool:
        rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
        for i, (reward, done, info) in enumerate(zip(rewards, dones, infos)):
            if not self._info_checked:
                self._check_info(info)
            run = self._running.setdefault(i, {"steps": 0, "return": 0.0, "penalty": 0.0, "speed": 0.0, "yaw_rate": 0.0})
            run["steps"] += 1
            run["return"] += float(reward)
            run["penalty"] += float(info.get("reward_safety", 0.0))  # SafetyPenaltyWrapper's w f_s, if any
            run["speed"] += float(info.get("forward_velocity", 0.0)) * self._direction(info)
            run["yaw_rate"] += float(info.get("yaw_rate", 0.0))
            run.update(task=info["task"], x=float(info["x"]), y=float(info["y"]))
            if self.path_every and self.num_timesteps % self.path_every == 0:
                self.path.append((self.num_timesteps, len(self.episodes), info["x"], info["y"], info["task"]))
            if done:
                reset_info = self._reset_info(i)
                after = reset_info.get("human_effort", info.get("human_effort", {}))
                end = self._end(info, self._effort.get(i, {}), after)
                self._finish(i, end, reset_info.get("reset_kind", ""), after)
        return True

    def _check_info(self, info: dict[str, Any]) -> None:
        missing = [key for key in REQUIRED_INFO_KEYS if key not in info]
        if missing:
            raise ValueError(
                f"HumanEffortCallback needs info['x'], info['y'] (the torso's position, m) and info['task'] at every "
                f"step, as MinitaurReal-v0 gives them, and info['human_effort'] (the env's counters) at resets; this "
                f"env's step info lacks {missing} (it has {sorted(info)})"
            )
        self._info_checked = True

    @staticmethod
    def _end(info: dict[str, Any], before: dict[str, float], after: dict[str, float]) -> str:
        """How an episode ended, as the env said it (never a guess)."""
        reason = info.get("truncation_reason")
        if reason:
            return str(reason)
        if after.get("falls", 0) > before.get("falls", 0):
            return "fall"
        if info.get("TimeLimit.truncated", False):  # a wrapper's time limit, which has no truncation_reason
            return "time_limit"
        return "terminated"  # the env ended the episode without saying why

    @staticmethod
    def _direction(info: dict[str, Any]) -> float:
        """+1 when the task walks forward, -1 backward (speeds are reported along the task's direction)."""
        return -1.0 if info.get("task") == "backward" else 1.0

    def _reset_info(self, env_index: int) -> dict[str, Any]:
        reset_infos = getattr(self.training_env, "reset_infos", None)  # a VecEnv keeps each env's latest reset info
        return reset_infos[env_index] if reset_infos else {}

    def _row(
        self,
        run: dict[str, Any],
        before: dict[str, float],
        after: dict[str, float],
        end: str,
        reset_kind: str,
        episode: int,
        timestep: int,
    ) -> dict[str, Any]:
        return {
            "episode": episode,
            "task": run["task"],
            "timestep": timestep,
            "steps": run["steps"],
            "return": run["return"],
            "task_return": run["return"] - run["penalty"],
            "speed_m_s": run["speed"] / run["steps"],
            "yaw_rate_rad_s": run["yaw_rate"] / run["steps"],
            "end": end,
            "reset_kind": reset_kind,
            "x_end": run["x"],
            "y_end": run["y"],
            **{name: after.get(name, 0) - before.get(name, 0) for name in EFFORT_COUNTERS},
        }

    def _finish(self, env_index: int, end: str, reset_kind: str, after: dict[str, float]) -> None:
        run, before = self._running.pop(env_index), self._effort.get(env_index, {})
        timestep = run.pop("timestep") if "timestep" in run else self._timestep()  # an interrupted one: its checkpoint's
        row = self._row(run, before, after, end, reset_kind, len(self.episodes), timestep)
        self._effort[env_index] = after
        self.episodes.append(row)
        self._add_to_sums(self._sums, row)
        summary = self.summary()
        for name, value in summary.loc["total"].items():
            self.logger.record(f"effort/{name}", value)
        for name, value in summary.loc[row["task"]].items():
            self.logger.record(f"effort/{row['task']}/{name}", value)
        if self.log_dir is not None and len(self.episodes) % self.save_every_episodes == 0:
            self.save()

    def _current_effort(self, env_index: int) -> dict[str, float]:
        """The env's counters now, mid-episode (the last snapshot where the env does not expose them)."""
        try:
            return self.training_env.get_attr("human_effort", [env_index])[0].as_dict()
        except AttributeError:
            return self._effort.get(env_index, {})

    def _timestep(self) -> int:
        model = getattr(self, "model", None)
        return self.num_timesteps if model is None else model.num_timesteps

    def running_rows(self) -> list[dict[str, Any]]:
        """A row for each episode under way: ``end`` is ``in_progress`` while training goes on, else ``unfinished``
        (the reset kind is empty: no reset has followed)."""
        rows, end = [], IN_PROGRESS if self._training else UNFINISHED
        for env_index, run in sorted(self._running.items()):
            if run["steps"]:
                before, after = self._effort.get(env_index, {}), self._current_effort(env_index)
                rows.append(self._row(run, before, after, end, "", len(self.episodes) + len(rows), self._timestep()))
        for env_index, run in sorted(self._interrupted.items()):  # from a checkpoint, before a resumed run took over
            before = self._effort.get(env_index, {})
            rows.append(self._row(run, before, before, UNFINISHED, "", len(self.episodes) + len(rows), run["timestep"]))
        return rows

    def table(self) -> pd.DataFrame:
        """Every episode's row, the ones under way included: their ``steps`` add up to the steps taken."""
        return pd.DataFrame(self.episodes + self.running_rows(), columns=EPISODE_COLUMNS)

    def summary(self) -> pd.DataFrame:
        """Sums per task (rows) and in total (row ``total``) of the rows' ``steps`` and effort counters, the episodes
        under way included, so that ``steps`` adds up to the steps taken; ``episodes`` counts the episodes the env
        ended, ``cut_short`` the rows of those a stop or a resume cut (:data:`CUT_SHORT`). Running sums: cheap at
        every episode end."""
        sums = {task: dict(values) for task, values in self._sums.items()}
        for row in self.running_rows():
            self._add_to_sums(sums, row)
        per_task = pd.DataFrame.from_dict(sums, orient="index", columns=SUMMARY_COLUMNS, dtype=float)
        per_task.index.name = "task"
        per_task = per_task.sort_index()
        per_task.loc["total"] = per_task.sum()
        return per_task

    @staticmethod
    def _add_to_sums(sums: dict[str, dict[str, float]], row: dict[str, Any]) -> None:
        values = sums.setdefault(row["task"], dict.fromkeys(SUMMARY_COLUMNS, 0.0))
        for name in ("steps", *EFFORT_COUNTERS):
            values[name] += float(row[name])
        values["cut_short" if row["end"] in CUT_SHORT else "episodes"] += 1.0

    def save(self, folder: str | Path | None = None) -> None:
        """Write ``episodes.csv`` (:meth:`table`) and ``path.csv`` to ``folder`` (default: ``log_dir``)."""
        folder = self.log_dir if folder is None else Path(folder)
        if folder is None:
            raise ValueError("HumanEffortCallback has no log_dir to save to")
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(folder / "episodes.csv", self.table().to_csv(index=False))
        write_atomic(folder / "path.csv", pd.DataFrame(self.path, columns=PATH_COLUMNS).to_csv(index=False))

    def state_dict(self) -> dict[str, Any]:
        """What a resumed run needs beyond the tables: the episodes under way and the counters they started from
        (JSON-serialisable; floats round-trip exactly)."""
        running = {str(i): {**run, "timestep": self._timestep()} for i, run in self._running.items() if run["steps"]}
        running.update({str(i): run for i, run in self._interrupted.items()})
        return dict(finished_episodes=len(self.episodes), running=running, effort={str(i): e for i, e in self._effort.items()})

    def load_state_dict(self, state: dict[str, Any], episodes: pd.DataFrame, path: pd.DataFrame) -> None:
        """Take up the tables and state of a checkpoint (:meth:`state_dict`, :meth:`table`, ``path.csv``).

        The episodes that were under way are closed as ``interrupted`` when training starts again: the env's first
        reset (a resumed env's, ``reset_kind="resume"``) begins a new episode.

        :raises ValueError: if the tables and the state do not agree
        """
        finished, running = int(state["finished_episodes"]), state["running"]
        if list(episodes.columns) != EPISODE_COLUMNS or list(path.columns) != PATH_COLUMNS:
            raise ValueError(f"the tables' columns are not {EPISODE_COLUMNS} and {PATH_COLUMNS}")
        if len(episodes) != finished + len(running):
            raise ValueError(f"{len(episodes)} episode rows, expected {finished} finished and {len(running)} under way")
        # pandas reads an empty cell as NaN: the text columns' empty values ("" reset kinds) come back as "".
        text = {name: "" for name in ("task", "end", "reset_kind")}
        rows = episodes.iloc[:finished].astype(dict.fromkeys(text, object))  # an all-empty column was read as float
        self.episodes = rows.fillna(text).to_dict("records")
        self._sums = {}
        for row in self.episodes:
            self._add_to_sums(self._sums, row)
        self.path = list(path.itertuples(index=False, name=None))
        self._interrupted = {int(i): dict(run) for i, run in running.items()}
        self._effort = {int(i): dict(e) for i, e in state["effort"].items()}
        self._running = {}

    def _on_training_end(self) -> None:
        self._training = False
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
            self.logger.record("hardware/answer_delay_ms", backend.answer_delay_s * 1000)
            self.logger.record("hardware/answer_target_ms", backend.answer_target_s * 1000)
            self.logger.record("hardware/rejected_messages", backend.states.rejected.total() + backend.poses.rejected.total())
