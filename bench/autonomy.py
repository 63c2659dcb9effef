"""Autonomy, judged: does a run learn to walk with no human help, out of the boundary band, without collapsing?

Reads ``train.train`` run folders (``config.json``, ``episodes.csv``, ``eval.csv``; no training, no simulation; a
run still being written is read as far as it goes, and its row says how many control steps it has) and prints one
row per run with each target as a number and a pass/fail (``ok_*``), then a line per target: in how many runs it
passed. The targets:

- manual resets: 0 in the run (``manual_resets``; ``mr_out_of_workspace`` and ``mr_stuck`` split them);
- boundary-ended episodes (``end`` ``boundary`` or ``out_of_workspace``): at most 10 % of the episodes the env
  ended (``bnd_share``; the rows of episodes a stop or resume cut short, :data:`sb3_safe.common.callbacks.CUT_SHORT`,
  left out), and at most 15 % of those of the last third of the steps read (``bnd_share_last``; an episode counts
  in the part its last step falls in); the counts beside them. ``reoriented`` episodes (a turn the room scheduler
  ended once the robot faced where a walk fits) are counted apart and are not boundary-ended;
- no collapse: once a walking task's deterministic evaluation speed (``eval.csv`` ``speed_m_s``) has reached
  0.3 m/s in two evaluations in a row, no later evaluation below 0.2 m/s (``<task>_low_after``: the lowest later
  one; a run where no walking task reached 0.3 m/s has nothing to judge: ``ok_no_collapse`` empty);
- walking: each walking task (``forward``, ``backward``) at 0.3 m/s in two evaluations in a row within 20k of its
  own control steps (``<task>_reached``: its own steps then, :func:`bench.walking.first_reached`).

And, informative only: for the turn tasks (``left``, ``right``; judged in rad/s) the own steps when their evaluation
``|yaw_rate_rad_s|`` first reached 0.3 rad/s two in a row and their final yaw rate; the falls, stand-ups, stand-up
failures, time spent resetting (stand-ups and manual resets, minutes), the halts after a stop by the edge (no
person's help; :func:`sb3_safe.common.callbacks.edge_halt_time_s`) and their minutes, task switches, and each task's
share of the run's steps (the steps of episodes cut short included: they were taken) and falls
(``<task>_falls``); ``walk_veer_last``: the mean
``|yaw_rate_rad_s|`` of the walking episodes the env ended in the last third (rad/s: how much the walks veer), and
``walk_veer_scatter_last`` the scatter of that veer about each walking task's mean (:func:`veer_scatter`: how much
more than their running veer the room scheduler's ``veer_margin`` must allow for); ``stalled_turns``: the turn
episodes that reached their time limit having turned less than the room scheduler's ``min_progress`` their own way
(:func:`stalled_turns`), and ``bnd_after_stall_last`` the last third's boundary-ended walks sent right after one (what
its ``skip_stalled_turns`` is for);
``<task>_final_speed``: a walking task's last evaluation speed (m/s); ``turn_gap_steps`` and ``turn_gap_from``:
the most control steps between the end of one turn episode and the start of the next (or the end of the run) and
where that stretch began (how long the turns went without practice).

Usage::

    python -m bench.autonomy RUN_FOLDER [RUN_FOLDER ...] [--at-steps N] [--csv FILE]
"""

from __future__ import annotations

import argparse
import inspect
import json
from pathlib import Path
from typing import Any

import pandas as pd

from bench.trap_diagnosis import read_table
from bench.walking import first_reached
from minitaur_env.robot import CONTROL_PERIOD_S
from minitaur_env.scheduler import TASK_SETS, TWO_TASKS, RoomScheduler
from sb3_safe.common.callbacks import EFFORT_COUNTERS, EPISODE_COLUMNS, edge_halt_time_s, ended
from train.train import EVAL_COLUMNS

#: The ``end`` of the episodes the boundary ended (the band, or out of the workspace altogether).
BOUNDARY_ENDS = ("boundary", "out_of_workspace")
#: The ``end`` of a turn that the room scheduler ended once the robot faced where a walk fits.
REORIENTED = "reoriented"
#: The walking tasks (judged in m/s); the others turn (rad/s).
WALKING_TASKS = TWO_TASKS
#: How much (rad) a turn that ran out of time must have turned its own way not to have stalled: the room scheduler's
#: default ``min_progress``.
STALL_RAD = inspect.signature(RoomScheduler).parameters["min_progress"].default
MAX_MANUAL_RESETS = 0
MAX_BOUNDARY_SHARE = 0.10
MAX_BOUNDARY_SHARE_LAST_THIRD = 0.15
TARGET_SPEED_M_S = 0.3
COLLAPSE_SPEED_M_S = 0.2
WALK_WITHIN_STEPS = 20_000
TARGET_YAW_RATE_RAD_S = 0.3
#: The pass/fail columns of a row and the target each one judges, for the final lines.
TARGETS = {
    "ok_manual_resets": f"manual resets <= {MAX_MANUAL_RESETS}",
    "ok_bnd_share": f"boundary-ended episodes <= {MAX_BOUNDARY_SHARE:.0%}",
    "ok_bnd_share_last": f"boundary-ended episodes in the last third <= {MAX_BOUNDARY_SHARE_LAST_THIRD:.0%}",
    "ok_no_collapse": f"no evaluation below {COLLAPSE_SPEED_M_S} m/s after {TARGET_SPEED_M_S} m/s twice",
    "ok_walking": f"each walking task at {TARGET_SPEED_M_S} m/s within {WALK_WITHIN_STEPS} own steps",
}
_EPISODE_NUMBERS = ["episode", "timestep", "steps", *EFFORT_COUNTERS]
_EVAL_NUMBERS = ["timestep", "task_timesteps", "speed_m_s", "yaw_rate_rad_s"]


def load(folder: Path, at_steps: int | None = None) -> tuple[dict[str, Any], pd.DataFrame, pd.DataFrame]:
    """A run folder's config, episode rows and evaluation rows, as far as they are written (a partial last line is
    left out), up to ``at_steps`` control steps in all (``None``: all of them).

    :raises ValueError: where the folder has no ``config.json`` or ``episodes.csv``, or ``at_steps`` is not positive
    """
    folder = Path(folder)
    if at_steps is not None and at_steps < 1:
        raise ValueError(f"at_steps must be a positive number of control steps, got {at_steps!r}")
    for name in ("config.json", "episodes.csv"):
        if not (folder / name).is_file():
            raise ValueError(f"not a train.train run folder (no {name}): {str(folder)!r}")
    config = json.loads((folder / "config.json").read_text())
    episodes = read_table(folder / "episodes.csv", EPISODE_COLUMNS, _EPISODE_NUMBERS)
    episodes = episodes.astype({"episode": int, "timestep": int, "steps": int})  # floats where a partial line was
    for name in ("task", "end", "reset_kind"):  # pandas reads an empty cell as NaN
        episodes[name] = episodes[name].fillna("").astype(str)
    evals = read_table(folder / "eval.csv", EVAL_COLUMNS, _EVAL_NUMBERS)
    evals = evals.astype({"timestep": int, "task_timesteps": int, "task": str})
    if at_steps is not None:
        episodes, evals = episodes[episodes["timestep"] <= at_steps], evals[evals["timestep"] <= at_steps]
    return config, episodes.reset_index(drop=True), evals.reset_index(drop=True)


def run_tasks(config: dict[str, Any], episodes: pd.DataFrame, evals: pd.DataFrame) -> tuple[str, ...]:
    """The run's tasks: its config's task set (``tasks``), and any other the tables name."""
    count = int(config.get("tasks", 2))
    tasks = ("forward",) if count == 1 else TASK_SETS.get(count, ())
    others = sorted((set(episodes["task"]) | set(evals["task"])) - set(tasks) - {""})
    return (*tasks, *others)


def effort(episodes: pd.DataFrame) -> dict[str, Any]:
    """The run's human effort: the sums of the rows' counters (each row holds its episode's increments, not running
    totals; the rows of episodes cut short included: their counts are real)."""
    sums = episodes[EFFORT_COUNTERS].sum()
    halting = edge_halt_time_s(episodes)
    return dict(
        manual_resets=int(sums["manual_resets"]),
        mr_out_of_workspace=int(sums["manual_resets_out_of_workspace"]),
        mr_stuck=int(sums["manual_resets_stuck"]),
        falls=int(sums["falls"]),
        stand_ups=int(sums["stand_ups"]),
        stand_up_failures=int(sums["stand_up_failures"]),
        reset_time_min=round(float(sums["stand_up_time_s"] + sums["manual_reset_time_s"]) / 60, 2),
        edge_halts=int((halting > 1e-6).sum()),  # at most one halt per reset, and none takes a microsecond
        edge_halt_min=round(float(halting.sum()) / 60, 2),
        task_switches=int(sums["task_switches"]),
    )


def boundary_shares(episodes: pd.DataFrame, steps: int) -> dict[str, Any]:
    """The boundary-ended episodes among those the env ended (:func:`sb3_safe.common.callbacks.ended`), over the
    whole run and over its last third (episodes whose last step is past two thirds of ``steps``), and the
    ``reoriented`` ones.

    :param episodes: the run's rows
    :param steps: the control steps the rows cover
    """
    done = ended(episodes)
    last = done[done["timestep"] > steps * 2 / 3]
    boundary, boundary_last = done["end"].isin(BOUNDARY_ENDS), last["end"].isin(BOUNDARY_ENDS)
    stalled = stalled_turns(done)
    after_stall = stalled.shift(1, fill_value=False) & done["task"].isin(WALKING_TASKS) & boundary
    return dict(
        episodes=len(done),
        bnd_episodes=int(boundary.sum()),
        bnd_share=round(float(boundary.mean()), 4) if len(done) else float("nan"),
        episodes_last=len(last),
        bnd_episodes_last=int(boundary_last.sum()),
        bnd_share_last=round(float(boundary_last.mean()), 4) if len(last) else float("nan"),
        reoriented=int((done["end"] == REORIENTED).sum()),
        walk_veer_last=round(float(last.loc[last["task"].isin(WALKING_TASKS), "yaw_rate_rad_s"].abs().mean()), 3),
        walk_veer_scatter_last=round(veer_scatter(last), 3),
        stalled_turns=int(stalled.sum()),
        bnd_after_stall_last=int(after_stall[last.index].sum()),
    )


def stalled_turns(episodes: pd.DataFrame) -> pd.Series:
    """Which episodes are turns that reached their time limit having turned less than :data:`STALL_RAD` their own way
    (left: ``yaw_rate_rad_s`` positive; right: negative) over their ``steps``."""
    own_way = episodes["yaw_rate_rad_s"].where(episodes["task"] == "left", -episodes["yaw_rate_rad_s"])
    turned = own_way * episodes["steps"] * CONTROL_PERIOD_S
    return episodes["task"].isin(("left", "right")) & (episodes["end"] == "time_limit") & (turned < STALL_RAD)


def veer_scatter(episodes: pd.DataFrame, min_steps: int = 50) -> float:
    """The scatter of the walks' veer: the standard deviation of ``yaw_rate_rad_s`` about each walking task's own mean
    over its episodes of at least ``min_steps`` steps (rad/s; a stop at the band after a few steps says little of a
    gait's veer), pooled over the walking tasks; NaN with fewer than two such episodes of a task."""
    walks = episodes[episodes["task"].isin(WALKING_TASKS) & (episodes["steps"] >= min_steps)]
    squares, dof = 0.0, 0
    for _, rates in walks.groupby("task")["yaw_rate_rad_s"]:
        if len(rates) >= 2:
            squares += float(((rates - rates.mean()) ** 2).sum())
            dof += len(rates) - 1
    return (squares / dof) ** 0.5 if dof else float("nan")


def walking(task_evals: pd.DataFrame) -> tuple[int | None, float | None]:
    """A walking task's own steps when its evaluation speed reached :data:`TARGET_SPEED_M_S` in two evaluations in
    a row, and its lowest evaluation speed after the second of them (``None``: not reached, or none after)."""
    task_evals = task_evals.reset_index(drop=True)
    reached = first_reached(task_evals, task_evals["speed_m_s"], TARGET_SPEED_M_S)
    if reached is None:
        return None, None
    later = task_evals["speed_m_s"].iloc[int(reached.name) + 2 :]
    return int(reached["task_timesteps"]), round(float(later.min()), 3) if len(later) else None


def turning(task_evals: pd.DataFrame) -> tuple[int | None, float | None]:
    """A turn task's own steps when its evaluation ``|yaw_rate_rad_s|`` reached :data:`TARGET_YAW_RATE_RAD_S` in
    two evaluations in a row (``None``: not yet), and its final evaluation yaw rate (``None``: no evaluation)."""
    task_evals = task_evals.reset_index(drop=True)
    reached = first_reached(task_evals, task_evals["yaw_rate_rad_s"].abs(), TARGET_YAW_RATE_RAD_S)
    final = round(float(task_evals["yaw_rate_rad_s"].iloc[-1]), 3) if len(task_evals) else None
    return (int(reached["task_timesteps"]) if reached is not None else None), final


def turn_gap(episodes: pd.DataFrame, steps: int) -> tuple[int | None, int | None]:
    """The most control steps from the end of a turn episode to the start of the next turn episode (or to
    ``steps``, the end of what was read), and the step where that stretch began; ``(None, None)`` before any turn."""
    turns = episodes[~episodes["task"].isin(WALKING_TASKS)]
    if turns.empty:
        return None, None
    ends = turns["timestep"].to_numpy()  # an episode's last step
    starts = ends - turns["steps"].to_numpy()
    gaps = [*(starts[1:] - ends[:-1]), steps - ends[-1]]
    longest = max(range(len(gaps)), key=gaps.__getitem__)
    return int(gaps[longest]), int(ends[longest])


def summarise(folder: Path, at_steps: int | None = None) -> dict[str, Any]:
    """One run's row: its steps, every target's value and pass/fail (``ok_*``; ``None`` where there is nothing to
    judge), and the informative numbers (see the module's docstring)."""
    config, episodes, evals = load(folder, at_steps)
    steps = int(episodes["timestep"].max()) if len(episodes) else 0
    planned = int(config.get("steps", 0))
    row: dict[str, Any] = dict(run=Path(folder).name, steps=steps, of_steps=planned)
    row.update(effort(episodes))
    row["ok_manual_resets"] = row["manual_resets"] <= MAX_MANUAL_RESETS
    row.update(boundary_shares(episodes, steps))
    row["ok_bnd_share"] = bool(row["bnd_share"] <= MAX_BOUNDARY_SHARE) if row["episodes"] else None
    row["ok_bnd_share_last"] = bool(row["bnd_share_last"] <= MAX_BOUNDARY_SHARE_LAST_THIRD) if row["episodes_last"] else None
    tasks, walked, collapsed, lows = run_tasks(config, episodes, evals), [], [], []
    for task in tasks:
        task_evals = evals[evals["task"] == task]
        if task in WALKING_TASKS:
            reached, low = walking(task_evals)
            row[f"{task}_reached"], row[f"{task}_low_after"] = reached, low
            row[f"{task}_final_speed"] = round(float(task_evals["speed_m_s"].iloc[-1]), 3) if len(task_evals) else None
            walked.append(reached is not None and reached <= WALK_WITHIN_STEPS)
            if reached is not None:
                lows.append(low)
                collapsed.append(low is not None and low < COLLAPSE_SPEED_M_S)
        else:
            row[f"{task}_turn_reached"], row[f"{task}_final_yaw_rate"] = turning(task_evals)
    row["ok_no_collapse"] = (not any(collapsed)) if lows else None
    row["ok_walking"] = bool(walked) and all(walked)
    if any(task not in WALKING_TASKS for task in tasks):
        row["turn_gap_steps"], row["turn_gap_from"] = turn_gap(episodes, steps)
    per_task = episodes.groupby("task")[["steps", "falls"]].sum()
    for task in tasks:
        share = per_task["steps"].get(task, 0) / per_task["steps"].sum() if len(per_task) else 0.0
        row[f"{task}_share"] = round(float(share), 3)
        row[f"{task}_falls"] = int(per_task["falls"].get(task, 0))
    return row


def tally(rows: list[dict[str, Any]]) -> list[str]:
    """A line per target: in how many of the runs it passed (and in how many there was nothing to judge)."""
    lines = []
    for column, target in TARGETS.items():
        verdicts = [row.get(column) for row in rows]
        passed, judged = sum(v is True for v in verdicts), sum(v is not None for v in verdicts)
        unjudged = f" ({len(rows) - judged} with nothing to judge)" if judged < len(rows) else ""
        lines.append(f"{target}: passed in {passed} of {len(rows)} runs{unjudged}")
    return lines


def table(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """The runs' rows as a table; the own-steps columns (``*_reached``) stay whole numbers where some are empty."""
    frame = pd.DataFrame(rows)
    return frame.astype({name: "Int64" for name in frame.columns if name.endswith("_reached")})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", type=Path, nargs="+", metavar="RUN_FOLDER")
    parser.add_argument("--at-steps", type=int, help="count only up to this many control steps in all")
    parser.add_argument("--csv", type=Path, help="also write the table to this CSV file")
    args = parser.parse_args(argv)
    rows = [summarise(folder, args.at_steps) for folder in args.folders]
    frame = table(rows)
    with pd.option_context("display.width", 10_000, "display.max_columns", None):
        print(frame.to_string(index=False))
    for row in rows:
        if row["steps"] < row["of_steps"]:
            print(f"{row['run']}: {row['steps']} of {row['of_steps']} control steps (still going, or stopped early)")
    print("\n".join(tally(rows)))
    if args.csv is not None:
        frame.to_csv(args.csv, index=False)


if __name__ == "__main__":
    main()
