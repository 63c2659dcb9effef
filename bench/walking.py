"""Walking, shown: the default training configuration, SafeSAC against stock SAC (w = 0), same seeds.

Runs ``python -m train.train`` for each algorithm and seed (``--jobs`` at a time, one torch thread each)
with a deterministic evaluation episode per task every ``--eval-every`` control steps, then prints per
run and task: the policy's own control steps when its evaluation speed first reached ``--target`` m/s in two
evaluations in a row (and the manual resets before then),
its final evaluation speed and drift, and the run's falls, stand-ups, manual resets and time spent
resetting. The goal: both policies at 0.3 m/s or more within 30k steps each (60k in all), with no
manual reset, for at least 2 seeds.

Usage::

    python -m bench.walking [--seeds 0 1] [--steps 60000] [--jobs 2] [--out runs/walking] [--summarise-only]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from train.train import TrainConfig

ALGOS = [("safe_sac", 0.0), ("sac", 0.0)]


def run_folder(out: Path, algo: str, weight: float, seed: int) -> Path:
    return out / TrainConfig(algo=algo, safety_weight=weight, seed=seed).run_name


def first_reached(task_evals: pd.DataFrame, progress: pd.Series, target: float) -> pd.Series | None:
    """The first of a task's evaluations (``eval.csv`` rows) whose ``progress`` reached ``target`` in it and in the
    next one (two in a row: not a fluke), or ``None``."""
    fast = progress >= target
    reached = task_evals[fast & fast.shift(-1, fill_value=False)]
    return reached.iloc[0] if len(reached) else None


def summarise(folder: Path, target: float, at_steps: int | None = None) -> list[dict[str, object]]:
    """One row per task of a finished (or running) run folder, counting up to ``at_steps`` control steps in all
    (``None``: all of it), so that runs of different lengths compare at the same budget."""
    episodes, evals = pd.read_csv(folder / "episodes.csv"), pd.read_csv(folder / "eval.csv")
    if at_steps is not None:
        episodes, evals = episodes[episodes["timestep"] <= at_steps], evals[evals["timestep"] <= at_steps]
    rows = []
    for task, task_evals in evals.groupby("task"):
        reached = first_reached(task_evals, task_evals["speed_m_s"], target)
        last = task_evals.iloc[-1]
        reached_at = int(reached["timestep"]) if reached is not None else None
        rows.append(
            dict(
                run=folder.name,
                task=task,
                steps_to_target=int(reached["task_timesteps"]) if reached is not None else None,
                manual_resets_before=int(episodes[episodes["timestep"] <= reached_at]["manual_resets"].sum())
                if reached_at is not None
                else None,
                total_steps=int(last["timestep"]),
                policy_steps=int(last["task_timesteps"]),
                final_speed_m_s=round(float(last["speed_m_s"]), 3),
                best_speed_m_s=round(float(task_evals["speed_m_s"].max()), 3),
                final_drift_m=round(float(last["drift_m"]), 2),
                final_fell=bool(last["fell"]),
                episodes=len(episodes),
                one_step_episodes=int((episodes["steps"] <= 1).sum()),
                falls=int(episodes["falls"].sum()),
                stand_ups=int(episodes["stand_ups"].sum()),
                manual_resets=int(episodes["manual_resets"].sum()),
                reset_time_min=round(float(episodes["reset_time_s"].sum()) / 60, 1),
            )
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=60_000, help="control steps per run, all tasks together")
    parser.add_argument("--eval-every", type=int, default=2500)
    parser.add_argument("--target", type=float, default=0.3, help="m/s")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/walking"))
    parser.add_argument("--summarise-only", action="store_true", help="only read the run folders")
    parser.add_argument("--at-steps", type=int, help="summarise up to this many control steps in all")
    args = parser.parse_args()

    runs = [(algo, weight, seed) for algo, weight in ALGOS for seed in args.seeds]
    if not args.summarise_only:
        args.out.mkdir(parents=True, exist_ok=True)
        started, pending, running = time.perf_counter(), list(runs), []
        while pending or running:
            while pending and len(running) < args.jobs:
                algo, weight, seed = pending.pop(0)
                resume = ["--resume"] if (run_folder(args.out, algo, weight, seed) / "config.json").exists() else []
                command = [
                    sys.executable,
                    "-m",
                    "train.train",
                    "--algo",
                    algo,
                    "--seed",
                    str(seed),
                    "--steps",
                    str(args.steps),
                ]
                command += ["--eval-every", str(args.eval_every), "--out", str(args.out), "--no-progress-bar", *resume]
                if algo != "safe_sac":
                    command += ["--safety-weight", str(weight)]
                log = open(args.out / f"{algo}_w{weight:g}_seed{seed}.log", "w")
                running.append((subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT), log))
            time.sleep(5)
            for process, log in list(running):
                if process.poll() is not None:
                    log.close()
                    running.remove((process, log))
        print(f"{len(runs)} runs in {(time.perf_counter() - started) / 60:.1f} min ({args.jobs} at a time)")

    folders = [run_folder(args.out, algo, weight, seed) for algo, weight, seed in runs]
    for folder in folders:
        if not (folder / "eval.csv").exists():
            print(f"{folder.name}: no evaluations yet")
    rows = [
        row for folder in folders if (folder / "eval.csv").exists() for row in summarise(folder, args.target, args.at_steps)
    ]
    with pd.option_context("display.width", 250, "display.max_columns", 30):
        print(pd.DataFrame(rows).to_string(index=False))


if __name__ == "__main__":
    main()
