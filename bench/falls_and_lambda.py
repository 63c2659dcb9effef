"""Falls and λ, run by run: does SafeSAC's constraint bind where unconstrained SAC falls?

Reads ``train.train`` run folders (``config.json``, ``episodes.csv``, the learners' ``logs/segment*/<task>/progress.csv``;
no training, no simulation; a run still being written is read as far as it goes) and prints one row per run: its
learner (algorithm, the fixed safety weight ``w`` of the stock baselines, SafeSAC's ``lambda_estimate`` and
``violation_tolerance``, and the run's ``--algo-kwargs`` as ``name=value``), the control steps read, falls, manual
resets, the mean speed of the training episodes of the last ``--last-steps`` control steps, and then per slice of
``--slice-steps`` control steps the falls, SafeSAC's mean ``train/lambda``, the mean of what λ's steps read
(``train/lambda_estimate``: λ rises where it is negative) and the share of recent steps that violated the constraint
(``rollout/recent_violation_rate``). Single-task runs only (a multi-task run's learners log against their own steps).

Usage::

    python -m bench.falls_and_lambda RUN_FOLDER [RUN_FOLDER ...] [--slice-steps 5000] [--last-steps 2000]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from bench.trap_diagnosis import read_table
from sb3_safe.common.callbacks import EPISODE_COLUMNS, ended
from train.plots import learner_logs

#: The learners' logged keys read per slice: column name -> ``progress.csv`` key.
LOGGED = {
    "lambda": "train/lambda",
    "estimate": "train/lambda_estimate",
    "violations": "rollout/recent_violation_rate",
}


def summarise(folder: Path, slice_steps: int = 5000, last_steps: int = 2000) -> tuple[dict, pd.DataFrame]:
    """One run's row (its learner, steps, falls, manual resets, final speed) and its table per slice of
    ``slice_steps`` control steps (falls, and the means of :data:`LOGGED` where the learners log them)."""
    config = json.loads((folder / "config.json").read_text())
    if config.get("tasks", 1) != 1:
        raise ValueError(
            f"{folder}: a {config['tasks']}-task run; this bench reads single-task runs (figure 5's), as each learner "
            f"of a multi-task run logs against its own steps"
        )
    episodes = read_table(folder / "episodes.csv", EPISODE_COLUMNS, ["timestep", "falls", "manual_resets", "speed_m_s"])
    steps = int(episodes["timestep"].max()) if len(episodes) else 0
    finished = ended(episodes)
    last = finished[finished["timestep"] > steps - last_steps]
    row = dict(
        run=folder.name,
        algo=config["algo"],
        w=config["safety_weight"] if config["algo"] != "safe_sac" else None,
        lambda_estimate=config["lambda_estimate"] if config["algo"] == "safe_sac" else None,
        violation_tolerance=config["violation_tolerance"] if config["algo"] == "safe_sac" else None,
        algo_kwargs=" ".join(f"{name}={value}" for name, value in config.get("algo_kwargs", {}).items()) or None,
        steps=steps,
        falls=int(episodes["falls"].sum()),
        manual_resets=int(episodes["manual_resets"].sum()),
        final_speed=float(last["speed_m_s"].mean()) if len(last) else np.nan,
    )
    slices = pd.DataFrame({"from": np.arange(0, max(steps, 1), slice_steps)})
    # A row counts in the slice its last step falls in (control step ``timestep``, 1-based).
    falls = episodes.groupby((episodes["timestep"] - 1).clip(lower=0) // slice_steps * slice_steps)["falls"].sum()
    slices["falls"] = slices["from"].map(falls).fillna(0).astype(int)
    logs = learner_logs(folder)
    rows = pd.concat(logs.values(), ignore_index=True) if logs else pd.DataFrame(columns=["time/total_timesteps"])
    for name, key in LOGGED.items():
        if key in rows:
            logged = rows[["time/total_timesteps", key]].dropna()
            means = logged.groupby((logged["time/total_timesteps"] - 1).clip(lower=0) // slice_steps * slice_steps)[key]
            slices[name] = slices["from"].map(means.mean())
    return row, slices


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="train.train run folders")
    parser.add_argument("--slice-steps", type=int, default=5000, help="control steps per slice of the table")
    parser.add_argument("--last-steps", type=int, default=2000, help="the final speed's window, control steps")
    args = parser.parse_args(argv)
    if args.slice_steps <= 0 or args.last_steps <= 0:
        parser.error(f"--slice-steps and --last-steps must be positive, got {args.slice_steps} and {args.last_steps}")
    rows = []
    for folder in args.runs:
        row, slices = summarise(folder, args.slice_steps, args.last_steps)
        rows.append(row)
        print(f"{folder.name}:")
        print(slices.round(3).to_string(index=False))
    print()
    print(pd.DataFrame(rows).round(3).to_string(index=False))


if __name__ == "__main__":
    main()
