"""Where and how a training run's manual resets (out of the workspace) happened, from its ``episodes.csv``.

For every out-of-workspace reset it prints the position, which part of the workspace it left by (a corner:
within ``--corner-m`` of two sides; else a long or a short side), and the run of short boundary episodes
before it (``--short-steps`` steps or fewer: ended as soon as the boundary grace period let them), with the
speed in the task direction of the first and the last of them. ``kept task`` says whether the scheduler gave
the same task again after the last full episode ended at the boundary: the robot was sent on towards the
side it had just been stopped at. Per run it also counts the short boundary episodes, those in corners, and
their longest run. These are the figures behind the scheduler's edge rule and ``boundary_stopping_s``.

Usage::

    python -m bench.manual_resets RUN_FOLDER [RUN_FOLDER ...] [--corner-m 0.5] [--short-steps 11]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from minitaur_env.workspace import workspace_size


def side_left_by(x: float, y: float, half_extent: np.ndarray, corner_m: float) -> str:
    near = half_extent - np.abs([x, y]) <= corner_m
    if near.all():
        return "corner"
    return "short side" if near[0] else "long side"


def analyse(folder: Path, corner_m: float, short_steps: int) -> tuple[pd.DataFrame, dict[str, object]]:
    """One row per out-of-workspace reset, and the run's short-episode figures."""
    episodes = pd.read_csv(folder / "episodes.csv")
    half_extent = np.array(workspace_size(json.loads((folder / "config.json").read_text())["workspace"])) / 2
    short = (episodes["end"] == "boundary") & (episodes["steps"] <= short_steps)
    in_corner = [side_left_by(x, y, half_extent, corner_m) == "corner" for x, y in zip(episodes["x_end"], episodes["y_end"])]
    rows = []
    for reset in episodes.index[episodes["manual_resets_out_of_workspace"] > 0]:
        first = reset  # the cascade of short boundary episodes that ends in this one
        while first > 0 and short[first - 1]:
            first -= 1
        before = episodes.loc[first - 1] if first > 0 else None
        kept = before is not None and before["end"] == "boundary" and before["task"] == episodes.loc[first, "task"]
        rows.append(
            dict(
                run=folder.name,
                timestep=int(episodes.loc[reset, "timestep"]),
                x=round(float(episodes.loc[reset, "x_end"]), 2),
                y=round(float(episodes.loc[reset, "y_end"]), 2),
                left_by=side_left_by(episodes.loc[reset, "x_end"], episodes.loc[reset, "y_end"], half_extent, corner_m),
                short_episodes_before=int(reset - first),
                first_speed_m_s=round(float(episodes.loc[first, "speed_m_s"]), 2),
                last_speed_m_s=round(float(episodes.loc[max(first, reset - 1), "speed_m_s"]), 2),
                kept_task=bool(kept),
            )
        )
    runs = (short != short.shift()).cumsum()[short]
    summary = dict(
        run=folder.name,
        episodes=len(episodes),
        short_boundary_episodes=int(short.sum()),
        in_corners=int((short & np.array(in_corner)).sum()),
        longest_run=int(runs.value_counts().max()) if len(runs) else 0,
    )
    return pd.DataFrame(rows), summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", type=Path, nargs="+", help="run folders of train.train")
    parser.add_argument("--corner-m", type=float, default=0.5, help="a corner: within this of two sides (m)")
    parser.add_argument("--short-steps", type=int, default=11, help="a short episode: this many steps or fewer")
    args = parser.parse_args()
    resets, summaries = zip(*(analyse(folder, args.corner_m, args.short_steps) for folder in args.runs))
    resets = pd.concat(resets, ignore_index=True)
    with pd.option_context("display.width", 250, "display.max_columns", 30, "display.max_rows", 500):
        print(resets.to_string(index=False) if len(resets) else "no manual resets")
        print()
        print(pd.DataFrame(summaries).to_string(index=False))
    if len(resets):
        counts = resets["left_by"].value_counts().to_dict()
        print(f"\n{len(resets)} manual resets: {counts}; the scheduler kept the task before {int(resets['kept_task'].sum())}")


if __name__ == "__main__":
    main()
