"""A sweep stopped and started again: is any finished run run again?

Runs ``python -m train.sweep`` on a grid of ``--runs`` tiny runs (3 algorithms x seeds, 60 control steps, 8-unit
networks, one at a time), stops it with SIGINT (as Ctrl-C does) ``--stops`` times, each once a share of the runs
has finished since its start, then lets it finish. It prints, per start: the runs done before it, those done when it
was stopped, and how many runs that had finished before it were run again (their final models rewritten); then the
whole count. The figures are counts, not times: they do not depend on the machine's speed.

Usage::

    python -m bench.sweep_resume [--runs 30] [--stops 2] [--out /tmp/sweep_resume]
"""

from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

ALGOS = ("safe_sac", "sac", "td3")
TINY = ["--steps", "60", "--max-parallel", "1", "--set", "tasks=1", "--set", "net_arch=8", "--set", "learning_starts=10"]
TINY += ["--set", "batch_size=8", "--set", "episode_s=0.7", "--set", "checkpoint_every=30"]


def final_models(folders) -> dict[str, int]:
    """Each finished run's final models' modification times (ns)."""
    return {
        folder: sum(path.stat().st_mtime_ns for path in sorted((Path(folder) / "final").glob("*.zip"))) for folder in folders
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=30, help="a multiple of 3 (three algorithms x seeds)")
    parser.add_argument("--stops", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("/tmp/sweep_resume"))
    args = parser.parse_args(argv)
    if args.runs < 3 or args.runs % 3:
        parser.error(f"--runs must be a positive multiple of 3, got {args.runs}")
    shutil.rmtree(args.out, ignore_errors=True)
    seeds = [str(seed) for seed in range(args.runs // 3)]
    command = [sys.executable, "-m", "train.sweep", "--set", "algo=" + ",".join(ALGOS), "--seeds", *seeds, *TINY]
    command += ["--out", str(args.out)]
    table_file = args.out / "sweep.csv"
    share = max(1, args.runs // (args.stops + 1))

    def done() -> list[str]:
        if not table_file.exists():
            return []
        table = pd.read_csv(table_file)
        return table.loc[table["status"] == "done", "folder"].tolist()

    redone_in_all, started = 0, time.monotonic()
    for start in range(args.stops + 1):
        before = done()
        models = final_models(before)
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        last = start == args.stops
        while not last and len(done()) < len(before) + share and process.poll() is None:
            time.sleep(0.2)
        if not last:
            process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=3600)
        redone = sum(final_models(models)[folder] != at for folder, at in models.items())
        redone_in_all += redone
        how = f"exit {process.returncode}" + (" (stopped)" if process.returncode == 130 else "")
        print(f"start {start + 1}: {len(before)} done before, {len(done())} done at its end, {redone} of those redone; {how}")
        if last and process.returncode != 0:
            sys.exit(err)
    table = pd.read_csv(table_file)
    print(
        f"{args.runs} runs, stopped {args.stops} times: {int((table['status'] == 'done').sum())} done, "
        f"{redone_in_all} finished runs redone; {time.monotonic() - started:.0f} s in all"
    )


if __name__ == "__main__":
    main()
