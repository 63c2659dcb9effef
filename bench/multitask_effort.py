"""A short multi-task run's human-effort counters: MultiTaskSafeSAC on the scheduled MinitaurReal-v0.

Usage::

    python -m bench.multitask_effort [--steps 2000] [--tasks 2] [--workspace small] [--seed 0] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import pandas as pd

import minitaur_env  # noqa: F401
from sb3_safe import HumanEffortCallback, MultiTaskSafeSAC
from sb3_safe.common.threads import set_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--tasks", type=int, default=2)
    parser.add_argument("--workspace", default="small")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    set_threads(args.threads)
    env = gym.make("MinitaurReal-v0", tasks=args.tasks, workspace=args.workspace)
    model = MultiTaskSafeSAC("MlpPolicy", env, gradient_steps=2, seed=args.seed, learner_kwargs=dict(learning_starts=500))
    effort = HumanEffortCallback()
    start = time.perf_counter()
    model.learn(args.steps, callback=effort)
    minutes = (time.perf_counter() - start) / 60
    print(f"{args.steps} control steps, tasks={args.tasks}, workspace {args.workspace}, seed {args.seed}: {minutes:.1f} min")
    columns = [
        "episodes",
        "steps",
        "falls",
        "stand_ups",
        "stand_up_failures",
        "manual_resets_out_of_workspace",
        "manual_resets_stuck",
        "boundary_truncations",
        "time_limit_truncations",
        "task_switches",
        "reset_time_s",
    ]
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(effort.summary()[columns].to_string())


if __name__ == "__main__":
    main()
