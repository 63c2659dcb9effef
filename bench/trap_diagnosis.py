"""Why a two-task run traps itself against the boundary: yaw drift, heading, boundary share and learner logs.

A forward/backward robot moves only along its heading line, so a gait that turns a little each episode swings
that line round; once the line stands steeply to the long axis of a long workspace, both ways along it meet a
side within a metre or two, and almost every episode ends at the boundary. This script reads ``train.train`` run
folders (no training, no simulation; a run still being written is read as far as it goes) and prints, per run
and per slice of ``--every`` control steps (an episode counts in the slice its last step falls in):

- the yaw drift of the learned gaits per task: the step-weighted mean and mean-absolute yaw rate (rad/s) and the
  mean absolute heading change per episode (rad), with the speed along the task direction and return per step;
- the heading, integrated from ``yaw_rate_rad_s * steps * CONTROL_PERIOD_S`` of each episode (a manual reset puts
  the robot at yaw 0; no file records the yaw itself), as the angle of the heading LINE to the long (x) axis in
  [0, 90] degrees, beside the line the robot actually moved along (``path.csv``, first to last point of an
  episode) and ``crab_deg``, how far an episode's displacement stood off its heading (its speed along the start
  heading against the distance it covered). The integral misses what a fall and the stand-up after it turn
  (``stand_ups``: how many it went through since its last yaw-0 anchor): in the first 60k-step default runs it
  agreed with the moved-along line to a median 5 degrees before the first fall and drifted 20-45 degrees off it
  after several, while the crab angle stayed at a median 4-7 degrees; the moved-along line is then the heading
  line to read, and the rooms below are measured along it (along the integral only where an episode did not move);
- the share of steps and of episodes in boundary-ended episodes, of steps in short (``--short-steps``) ones, of
  transitions within ``--near-steps`` steps of a boundary truncation, and the room along the heading line at
  the start of boundary-ended episodes, ahead (the task's direction) and behind, to the inner edge of the
  boundary band (``boundary_margin``; the stopping-time widening left out);
- the learner's SB3 logs per task (``logs/segment*/<task>/progress.csv``, mapped from the task's own steps onto
  the run's): episode length and return (SB3's running means), critic and actor loss, entropy coefficient;
- a summary: the boundary shares over the whole run and its last third, and the heading when trapped (the
  boundary-ended episodes of the last third);
- the last third's episodes by how the episode before ended, its task and their own task: how many the band
  ended (the scheduler's path they follow: a walk after a turn, after a stop by the band, after a time limit)
  and how many room-limited walks ended at a shortened time limit;
- the manual resets: each one's episode, and the episodes of at most one step that the band ended in a row before
  it (a robot stopped again and again by the edge while it drifted out), with where they began.

Usage::

    python -m bench.trap_diagnosis RUN_FOLDER [RUN_FOLDER ...] [--plot FILE.png] [--every 10000]
        [--short-steps 50] [--near-steps 10]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, like train.plots
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from minitaur_env.robot import CONTROL_PERIOD_S  # noqa: E402
from minitaur_env.workspace import WORKSPACE_PRESETS, Workspace  # noqa: E402
from sb3_safe.common.callbacks import EPISODE_COLUMNS, PATH_COLUMNS  # noqa: E402
from train.plots import learner_logs  # noqa: E402

#: The reset kinds (``reset_kind``: the reset that followed the row's episode) that put the robot at yaw 0.
MANUAL_RESETS = ("manual_reset_out_of_workspace", "manual_reset_stuck")
#: The learner log keys of the learner table, and their short names.
LEARNER_KEYS = {
    "rollout/ep_len_mean": "ep_len",
    "rollout/ep_rew_mean": "ep_return",
    "train/critic_loss": "critic_loss",
    "train/actor_loss": "actor_loss",
    "train/ent_coef": "ent_coef",
}
#: An episode's moved-along line counts only when it moved at least this far (m): a standing robot has no line.
MIN_MOTION_M = 0.1
_EPISODE_NUMBERS = ["episode", "timestep", "steps", "yaw_rate_rad_s", "x_end", "y_end"]


@dataclass(frozen=True)
class Run:
    """What the diagnosis reads of one run folder.

    :param folder: the run folder
    :param config: its ``config.json``
    :param episodes: ``episodes.csv``, its rows with their numbers complete
    :param path: ``path.csv`` (empty where there is none)
    :param logs: each task's SB3 log rows (:func:`train.plots.learner_logs`)
    """

    folder: Path
    config: dict[str, Any]
    episodes: pd.DataFrame
    path: pd.DataFrame
    logs: dict[str, pd.DataFrame]

    @property
    def workspace(self) -> Workspace:
        """The run's workspace and its boundary band."""
        return run_workspace(self.config)

    @property
    def full_episode_steps(self) -> int | None:
        """The control steps of the run's full episode (``episode_s``), if its configuration says."""
        episode_s = self.config.get("episode_s")
        return int(round(float(episode_s) / CONTROL_PERIOD_S)) if episode_s else None


def run_workspace(config: dict[str, Any]) -> Workspace:
    """The workspace a run trained in, from its config (``workspace`` preset, ``boundary_margin``,
    ``boundary_stopping_s``, ``workspace_center`` where given, else the env's default centre (0, 0)).

    :raises ValueError: for an unknown preset
    """
    name = config.get("workspace")
    if name not in WORKSPACE_PRESETS:
        raise ValueError(f"the run's config names no known workspace preset ({sorted(WORKSPACE_PRESETS)}), got {name!r}")
    center = tuple(float(c) for c in config.get("workspace_center", (0.0, 0.0)))
    margin, stopping = float(config.get("boundary_margin", 0.2)), float(config.get("boundary_stopping_s", 0.0))
    return Workspace(*WORKSPACE_PRESETS[name], center=center, margin=margin, stopping_time_s=stopping)


def read_table(path: Path, columns: list[str], numbers: list[str]) -> pd.DataFrame:
    """A CSV table as far as it can be read: empty (with ``columns``) where the file is missing or empty, bad lines
    skipped, and the rows whose ``numbers`` are not all there left out (the last row of a file being written).

    :param path: the CSV file
    :param columns: the columns of an empty table
    :param numbers: the columns a row must have as numbers to be kept
    """
    try:
        table = pd.read_csv(path, on_bad_lines="skip")
    except (FileNotFoundError, pd.errors.EmptyDataError):
        return pd.DataFrame(columns=columns)
    for name in numbers:
        table[name] = pd.to_numeric(table[name], errors="coerce")
    return table.dropna(subset=numbers).reset_index(drop=True)


def load_run(folder: Path) -> Run:
    """Read a ``train.train`` run folder (finished or still being written).

    :raises ValueError: where the folder has no ``config.json`` or ``episodes.csv``
    """
    folder = Path(folder)
    for name in ("config.json", "episodes.csv"):
        if not (folder / name).is_file():
            raise ValueError(f"not a train.train run folder (no {name}): {str(folder)!r}")
    episodes = read_table(folder / "episodes.csv", EPISODE_COLUMNS, _EPISODE_NUMBERS)
    episodes = episodes.astype({"episode": int, "timestep": int, "steps": int})
    for name in ("task", "end", "reset_kind"):  # pandas reads an empty cell as NaN
        episodes[name] = episodes[name].fillna("").astype(str)
    path = read_table(folder / "path.csv", PATH_COLUMNS, ["timestep", "episode", "x", "y"])
    config = json.loads((folder / "config.json").read_text())
    return Run(folder, config, episodes, path, learner_logs(folder))


def line_angle_deg(yaw: np.ndarray | pd.Series | float) -> np.ndarray:
    """The angle (degrees, in [0, 90]) between the line through a heading ``yaw`` (rad) and the x axis: a line has
    no direction, so yaw and yaw + pi give the same angle."""
    folded = np.mod(np.asarray(yaw, dtype=float), np.pi)
    return np.degrees(np.minimum(folded, np.pi - folded))


def slice_start(timestep: pd.Series, every: int) -> pd.Series:
    """The first step of the slice of ``every`` control steps that each (episode end) ``timestep`` falls in."""
    if every < 1:
        raise ValueError(f"every must be a positive number of steps, got {every!r}")
    return (timestep.astype(int) - 1).clip(lower=0) // every * every


def motion_lines(path: pd.DataFrame) -> pd.DataFrame:
    """Per episode (index), the line the robot moved along: from its first to its last recorded path point, the
    direction ``motion_yaw`` (rad) and length ``motion_m``; episodes that moved less than :data:`MIN_MOTION_M` are
    left out (a standing robot has no line)."""
    if path.empty:
        return pd.DataFrame(columns=["motion_yaw", "motion_m"], dtype=float)
    ends = path.groupby("episode")[["x", "y"]].agg(["first", "last"])
    dx, dy = ends[("x", "last")] - ends[("x", "first")], ends[("y", "last")] - ends[("y", "first")]
    lines = pd.DataFrame({"motion_yaw": np.arctan2(dy, dx), "motion_m": np.hypot(dx, dy)}, index=ends.index)
    return lines[lines["motion_m"] >= MIN_MOTION_M]


def headings(episodes: pd.DataFrame, workspace: Workspace, motion: pd.DataFrame | None = None) -> pd.DataFrame:
    """Each episode's heading and room, reconstructed from the episode table (and the path).

    The heading integrates the episodes' yaw changes (``yaw_rate_rad_s * steps * CONTROL_PERIOD_S``: the per-step
    yaw changes, wrapped, summed); it starts at 0 (the run's start pose) and goes back to 0 after a manual reset,
    which puts the robot at the centre at yaw 0. A stand-up's own turn is not in the table (the env measures an
    episode's yaw from its start): ``stand_ups`` counts those since the last yaw-0 anchor, and after one the
    integral may be off by any angle. The line the robot moved along (``motion``, :func:`motion_lines`) is the
    measured check: ``crab_deg``, the angle between the start heading and the episode's net displacement (from
    ``speed_m_s``, the speed along the start heading, and the distance between its start and end), says how far
    the two lines can stand apart. The start position is the previous episode's end (the centre after a manual
    reset and at the start).

    :param episodes: rows of ``episodes.csv`` in order
    :param workspace: the run's workspace (:func:`run_workspace`)
    :param motion: :func:`motion_lines` of the run's path (``None``: none)
    :return: per episode, beside the table's columns: ``yaw_start``, ``yaw_change``, ``yaw_end`` (rad, unwrapped),
        ``line_deg`` (the integrated heading half-way through the episode, :func:`line_angle_deg`), ``stand_ups``,
        ``x_start``, ``y_start``, ``crab_deg``, ``motion_deg`` (the moved-along line, NaN where none), and
        ``room_ahead_m``, ``room_behind_m``: the room along the heading line from the start, in the task's
        direction and against it, to the inner edge of the boundary band; the heading is the moved-along one
        where there is one (the task's direction along it), else the integrated one
    """
    change = (episodes["yaw_rate_rad_s"] * episodes["steps"] * CONTROL_PERIOD_S).to_numpy(dtype=float)
    anchored = np.concatenate([[True], episodes["reset_kind"].isin(MANUAL_RESETS).to_numpy()[:-1]])
    stood = np.concatenate([[False], (episodes["reset_kind"] == "stand_up").to_numpy()[:-1]])
    ends = episodes[["x_end", "y_end"]].to_numpy(dtype=float)
    center = np.asarray(workspace.center, dtype=float)
    yaw_start, stand_ups, start_xy = np.zeros(len(change)), np.zeros(len(change), dtype=int), np.zeros((len(change), 2))
    yaw, count = 0.0, 0
    for i in range(len(change)):
        if anchored[i]:
            yaw, count = 0.0, 0
        count += int(stood[i])
        yaw_start[i], stand_ups[i] = yaw, count
        start_xy[i] = center if anchored[i] else ends[i - 1]
        yaw += change[i]
    out = episodes.copy()
    out["yaw_start"], out["yaw_change"], out["yaw_end"] = yaw_start, change, yaw_start + change
    out["line_deg"] = line_angle_deg(yaw_start + change / 2)
    out["stand_ups"] = stand_ups
    out["x_start"], out["y_start"] = start_xy[:, 0], start_xy[:, 1]
    along = np.abs(episodes["speed_m_s"].to_numpy(dtype=float)) * episodes["steps"].to_numpy() * CONTROL_PERIOD_S
    moved = np.hypot(*(ends - start_xy).T)
    with np.errstate(divide="ignore", invalid="ignore"):
        out["crab_deg"] = np.where(moved >= MIN_MOTION_M, np.degrees(np.arccos(np.clip(along / moved, 0.0, 1.0))), np.nan)
    sign = np.where(episodes["task"] == "backward", -1.0, 1.0)  # forward walks along +heading, backward along -heading
    moved_yaw = np.full(len(out), np.nan)
    if motion is not None and len(motion):
        moved_yaw = episodes["episode"].map(motion["motion_yaw"]).to_numpy(dtype=float)
    out["motion_deg"] = line_angle_deg(moved_yaw)
    task_direction = np.where(np.isnan(moved_yaw), yaw_start + (sign < 0) * np.pi, moved_yaw)
    out["room_ahead_m"], out["room_behind_m"] = _rooms(start_xy, task_direction, workspace)
    return out


def _rooms(xy: np.ndarray, direction: np.ndarray, workspace: Workspace) -> tuple[np.ndarray, np.ndarray]:
    """Room (m) from each point along each direction (rad) and against it, to the inner edge of the band."""
    inner = Workspace(workspace.length - 2 * workspace.margin, workspace.width - 2 * workspace.margin, workspace.center)
    ahead, behind = np.zeros(len(direction)), np.zeros(len(direction))
    for i, (point, angle) in enumerate(zip(xy, direction)):
        unit = np.array([np.cos(angle), np.sin(angle)])
        ahead[i], behind[i] = inner.room(point, unit), inner.room(point, -unit)
    return ahead, behind


def _weighted(values: pd.Series, weights: pd.Series) -> float:
    total = float(weights.sum())
    return float((values * weights).sum() / total) if total else float("nan")


def yaw_drift(heads: pd.DataFrame, every: int) -> pd.DataFrame:
    """Per slice and task: episodes, steps, the step-weighted mean and mean-absolute yaw rate (rad/s), the mean
    absolute heading change per episode (rad), and beside them what the gait achieves: the step-weighted speed along
    the task direction (m/s) and the return per step (an episode's return says little when the boundary cuts it).

    :param heads: :func:`headings`
    :param every: slice length in control steps
    """
    rows = []
    for (start, task), part in heads.groupby([slice_start(heads["timestep"], every), "task"], sort=True):
        rows.append(
            dict(
                slice=_label(start, every),
                task=task,
                episodes=len(part),
                steps=int(part["steps"].sum()),
                yaw_rate_mean=_weighted(part["yaw_rate_rad_s"], part["steps"]),
                yaw_rate_abs=_weighted(part["yaw_rate_rad_s"].abs(), part["steps"]),
                heading_change_abs_rad=float(part["yaw_change"].abs().mean()),
                speed_m_s=_weighted(part["speed_m_s"], part["steps"]),
                return_per_step=float(part["return"].sum() / part["steps"].sum()),
            )
        )
    return pd.DataFrame(rows)


def boundary_slices(heads: pd.DataFrame, every: int, short_steps: int = 50, near_steps: int = 10) -> pd.DataFrame:
    """Per slice: the heading line and where the steps went.

    Columns: ``from_step`` (the slice's first step), ``line_deg_end`` (the integrated heading line at the slice's
    last episode end), ``line_deg_mean`` (step-weighted over its episodes), ``motion_deg_mean`` (the moved-along
    line, step-weighted over the episodes that moved), ``crab_deg_median`` (how far apart the two can be, see
    :func:`headings`), ``stand_ups`` (under the integral at the slice's end, since its last yaw-0 anchor),
    ``x_end_mean`` (where the robot lives, step-weighted), the shares of steps and episodes in boundary-ended
    episodes (``boundary_steps``, ``boundary_eps``), of steps in boundary-ended episodes shorter than
    ``short_steps`` (``short_bnd_steps``), of transitions within ``near_steps`` steps before a boundary truncation
    (``near_bnd_steps``), the same two over all steps up to the slice's end (``buffer_bnd_steps``,
    ``buffer_near_bnd``: a learner's replay buffer keeps every transition, ``train.train.buffer_size``, and samples
    them uniformly), and the median room along the heading line at the start of the boundary-ended episodes
    (``bnd_room_ahead``, ``bnd_room_behind``, m).

    :param heads: :func:`headings`
    :param every: slice length in control steps
    :param short_steps: a short boundary-ended episode has fewer steps than this
    :param near_steps: the steps before a boundary truncation that count as near it
    """
    if short_steps < 1 or near_steps < 1:
        raise ValueError(f"short_steps and near_steps must be positive, got {short_steps!r}, {near_steps!r}")
    boundary_all = heads["end"] == "boundary"
    cumulative = pd.DataFrame(
        {
            "steps": heads["steps"],
            "bnd": heads["steps"].where(boundary_all, 0),
            "near": heads["steps"].clip(upper=near_steps).where(boundary_all, 0),
        }
    ).cumsum()
    rows = []
    for start, part in heads.groupby(slice_start(heads["timestep"], every)):
        boundary = part["end"] == "boundary"
        steps = part["steps"].sum()
        so_far = cumulative.loc[part.index[-1]]
        rows.append(
            dict(
                slice=_label(start, every),
                from_step=int(start),
                episodes=len(part),
                steps=int(steps),
                line_deg_end=float(line_angle_deg(part["yaw_end"].iloc[-1])),
                line_deg_mean=_weighted(part["line_deg"], part["steps"]),
                motion_deg_mean=_weighted(part["motion_deg"].fillna(0.0), part["steps"] * part["motion_deg"].notna()),
                crab_deg_median=float(part["crab_deg"].median()),
                stand_ups=int(part["stand_ups"].iloc[-1]),
                x_end_mean=_weighted(part["x_end"], part["steps"]),
                boundary_steps=float(part["steps"][boundary].sum() / steps),
                boundary_eps=float(boundary.mean()),
                short_bnd_steps=float(part["steps"][boundary & (part["steps"] < short_steps)].sum() / steps),
                near_bnd_steps=float(part["steps"][boundary].clip(upper=near_steps).sum() / steps),
                buffer_bnd_steps=float(so_far["bnd"] / so_far["steps"]),
                buffer_near_bnd=float(so_far["near"] / so_far["steps"]),
                bnd_room_ahead=float(part["room_ahead_m"][boundary].median()),
                bnd_room_behind=float(part["room_behind_m"][boundary].median()),
            )
        )
    return pd.DataFrame(rows)


def run_steps(episodes: pd.DataFrame, task: str) -> tuple[np.ndarray, np.ndarray]:
    """The run's step count at each of a task's episode ends against the task's own step count then: the map
    from a task learner's ``time/total_timesteps`` to the run's steps (both start at 0)."""
    rows = episodes[episodes["task"] == task]
    own = np.concatenate([[0], rows["steps"].cumsum().to_numpy()])
    return own, np.concatenate([[0], rows["timestep"].to_numpy()])


def learner_slices(logs: dict[str, pd.DataFrame], episodes: pd.DataFrame, every: int) -> pd.DataFrame:
    """Per slice and task: the means of the learner log keys of :data:`LEARNER_KEYS` over the log rows whose step,
    mapped onto the run's steps (:func:`run_steps`), falls in the slice.

    :param logs: :func:`train.plots.learner_logs`
    :param episodes: the run's ``episodes.csv`` rows
    :param every: slice length in control steps
    """
    frames = []
    for task, log in logs.items():
        own, run = run_steps(episodes, task)
        if len(own) < 2:
            continue  # no episode of this task yet: nothing to map its steps with
        keys = [key for key in LEARNER_KEYS if key in log]
        rows = log[keys].rename(columns=LEARNER_KEYS)
        step = pd.Series(np.interp(log["time/total_timesteps"], own, run), index=log.index)
        grouped = rows.groupby(slice_start(step.round(), every).rename("from_step")).mean().reset_index()
        grouped.insert(0, "task", task)
        frames.append(grouped)
    if not frames:
        return pd.DataFrame(columns=["slice", "task", *LEARNER_KEYS.values()])
    table = pd.concat(frames, ignore_index=True).sort_values(["from_step", "task"], ignore_index=True)
    table.insert(0, "slice", [_label(start, every) for start in table.pop("from_step")])
    return table


def trap_summary(heads: pd.DataFrame) -> pd.DataFrame:
    """The boundary shares over the whole run and its last third (of the steps the table covers), and the heading
    when trapped: the boundary-ended episodes of each.

    :param heads: :func:`headings`
    :return: rows ``whole run`` and ``last third``
    """
    last = heads["timestep"] > heads["timestep"].max() * 2 / 3
    rows = []
    for name, part in (("whole run", heads), ("last third", heads[last])):
        boundary = part["end"] == "boundary"
        trapped = part[boundary]
        rows.append(
            dict(
                part=name,
                episodes=len(part),
                steps=int(part["steps"].sum()),
                boundary_steps=float(trapped["steps"].sum() / part["steps"].sum()) if len(part) else float("nan"),
                boundary_eps=float(boundary.mean()),
                bnd_line_deg_mean=float(trapped["line_deg"].mean()),
                bnd_line_deg_std=float(trapped["line_deg"].std()),
                bnd_motion_deg_mean=float(trapped["motion_deg"].mean()),
                bnd_motion_deg_std=float(trapped["motion_deg"].std()),
                bnd_crab_deg_median=float(trapped["crab_deg"].median()),
                bnd_steps_median=float(trapped["steps"].median()),
                bnd_room_ahead=float(trapped["room_ahead_m"].median()),
                bnd_room_behind=float(trapped["room_behind_m"].median()),
                bnd_x_end_mean=float(trapped["x_end"].mean()),
                stand_ups=int(part["stand_ups"].iloc[-1]) if len(part) else 0,
            )
        )
    return pd.DataFrame(rows).set_index("part")


def band_endings_by_the_episode_before(episodes: pd.DataFrame, full_steps: int | None = None) -> pd.DataFrame:
    """The last third's episodes (of the steps the table covers) by how the episode before them ended, by its task
    (``before_task``) and by their own task: how many, how many the band ended (``boundary``), the median steps of
    those, and how many ended at a time limit shorter than ``full_steps`` (a room-limited walk's,
    ``RoomScheduler(room_limited_walks=True)``). After a turn (``reoriented``) comes the walk the scheduler sends once
    the robot faces where a walk fits, after a stop by the band the other walk or a turn: the rows say which of the
    scheduler's paths the band endings follow, and after which turn (one that has not learned to turn yet is followed
    by walks the band ends)."""
    table = episodes.assign(
        before=episodes["end"].shift().fillna("start"), before_task=episodes["task"].shift().fillna("start")
    )
    table = table[table["timestep"] > table["timestep"].max() * 2 / 3]
    rows = []
    for (before, before_task, task), part in table.groupby(["before", "before_task", "task"], sort=True):
        boundary = part["end"] == "boundary"
        shortened = (part["end"] == "time_limit") & (part["steps"] < full_steps) if full_steps else boundary & False
        rows.append(
            dict(
                before=before,
                before_task=before_task,
                task=task,
                episodes=len(part),
                boundary=int(boundary.sum()),
                bnd_steps_median=float(part.loc[boundary, "steps"].median()) if boundary.any() else float("nan"),
                short_time_limits=int(shortened.sum()),
            )
        )
    index = ["before", "before_task", "task"]
    return pd.DataFrame(rows, columns=list(rows[0]) if rows else index).set_index(index)


def manual_resets(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per manual reset: the episode it ended (step, task, end, where), and how many episodes of at most one
    step that the band ended came in a row up to it (``one_step_stops``, the reset's own episode counted), with
    where the first of them began (``stops_from_x``, ``stops_from_y``; the episode before's end)."""
    one_step_stop = (episodes["end"].isin(["boundary", "out_of_workspace"]) & (episodes["steps"] <= 1)).to_numpy()
    rows = []
    for i in np.flatnonzero(episodes["reset_kind"].astype(str).str.startswith("manual").to_numpy()):
        first = i
        while first > 0 and one_step_stop[first - 1]:
            first -= 1
        streak = int(i - first + 1) if one_step_stop[i] else 0
        before = episodes.iloc[max(first - 1, 0)]
        row = episodes.iloc[i]
        rows.append(
            dict(
                timestep=int(row["timestep"]),
                reset_kind=row["reset_kind"],
                task=row["task"],
                end=row["end"],
                x_end=float(row["x_end"]),
                y_end=float(row["y_end"]),
                stand_up_failures=int(row["stand_up_failures"]),
                one_step_stops=streak,
                stops_from_x=float(before["x_end"]) if streak else float("nan"),
                stops_from_y=float(before["y_end"]) if streak else float("nan"),
            )
        )
    return pd.DataFrame(rows, columns=list(rows[0]) if rows else ["timestep"])


def diagnose(run: Run, every: int = 10_000, short_steps: int = 50, near_steps: int = 10) -> dict[str, pd.DataFrame]:
    """All of one run's tables: ``yaw_drift``, ``heading_boundary``, ``learner``, ``summary`` and the per-episode
    ``headings``."""
    heads = headings(run.episodes, run.workspace, motion_lines(run.path))
    return dict(
        headings=heads,
        yaw_drift=yaw_drift(heads, every),
        heading_boundary=boundary_slices(heads, every, short_steps, near_steps),
        learner=learner_slices(run.logs, run.episodes, every),
        summary=trap_summary(heads),
        band_endings=band_endings_by_the_episode_before(run.episodes, run.full_episode_steps),
        manual_resets=manual_resets(run.episodes),
    )


def report(run: Run, tables: dict[str, pd.DataFrame]) -> str:
    """One run's block of plain-text tables."""
    last_end = run.episodes["end"].iloc[-1] if len(run.episodes) else "none"
    head = (
        f"=== {run.folder} ({int(run.episodes['steps'].sum())} of {run.config.get('steps', '?')} steps, "
        f"{len(run.episodes)} episodes, last row {last_end!r}, workspace {run.config.get('workspace')}) ==="
    )
    parts = [head]
    titles = dict(
        yaw_drift="yaw drift per task (rad/s; heading change per episode, rad), speed (m/s) and return per step",
        heading_boundary="heading line to the long axis (deg) and boundary shares per slice",
        learner="learner logs per task (means over the slice's log rows)",
        summary="trap summary (bnd_: the boundary-ended episodes)",
        band_endings="the last third's episodes by the end and the task of the episode before, and their task",
        manual_resets="manual resets, and the one-step stops at the band just before each",
    )
    for key, title in titles.items():
        table = tables[key]
        text = table.to_string(float_format=lambda v: f"{v:.3f}") if len(table) else "(no rows)"
        parts.append(f"-- {title}\n{text}")
    return "\n".join(parts)


def plot(results: list[tuple[Run, dict[str, pd.DataFrame]]], path: Path, every: int) -> Path:
    """One figure: the heading line's angle to the long axis per episode (integrated, and the moved-along line of
    ``path.csv``) over training, and the share of steps in boundary-ended episodes (all, and short ones) per slice
    of ``every`` steps, for every run (:func:`diagnose`'s tables)."""
    fig, (ax_line, ax_share) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for k, (run, tables) in enumerate(results):
        colour, heads = f"C{k}", tables["headings"]
        ax_line.plot(heads["timestep"], heads["line_deg"], color=colour, lw=1, label=f"{run.folder.name}: integrated")
        ax_line.scatter(heads["timestep"], heads["motion_deg"], color=colour, s=5, alpha=0.4, label="moved along (path)")
        slices = tables["heading_boundary"]
        edges = [*slices["from_step"], slices["from_step"].iloc[-1] + every] if len(slices) else []
        for key, style, label in (("boundary_steps", "-", run.folder.name), ("short_bnd_steps", ":", "short ones")):
            values = [*slices[key], *slices[key].iloc[-1:]]  # the last slice drawn to its end
            ax_share.step(edges, values, where="post", color=colour, ls=style, label=label)
    ax_line.set(ylabel="heading line to long axis (deg)", ylim=(0, 90))
    ax_share.set(xlabel="control steps", ylabel="share in boundary-ended episodes", ylim=(0, 1))
    for ax in (ax_line, ax_share):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _label(start: int, every: int) -> str:
    return f"{start / 1000:g}-{(start + every) / 1000:g}k"


def main(argv: list[str] | None = None) -> None:
    """Print the tables of every run folder named in ``argv`` (default: the command line), and draw ``--plot``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", type=Path, nargs="+", help="run folders of train.train")
    parser.add_argument("--plot", type=Path, help="draw the heading line and the boundary share into this PNG")
    parser.add_argument("--every", type=int, default=10_000, help="slice length (control steps)")
    parser.add_argument("--short-steps", type=int, default=50, help="a short boundary episode: fewer steps than this")
    parser.add_argument("--near-steps", type=int, default=10, help="steps before a boundary truncation that are near it")
    args = parser.parse_args(argv)
    results = []
    for folder in args.runs:
        run = load_run(folder)
        tables = diagnose(run, args.every, args.short_steps, args.near_steps)
        results.append((run, tables))
        with pd.option_context("display.width", 250, "display.max_columns", 40, "display.max_rows", 500):
            print(report(run, tables), end="\n\n")
    if args.plot is not None:
        print(f"plot: {plot(results, args.plot, args.every)}")


if __name__ == "__main__":
    main()
