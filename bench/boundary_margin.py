"""Effect of the boundary margin: manual resets and early terminations of a scripted walker, per margin.

The scripted walker (``minitaur_env.testing``) walks each scheduled task at a fixed speed, with an
optional sideways drift, so the figures isolate the workspace logic from learning. For each margin
and task set it walks ``--seconds`` of simulated time and counts manual resets (out of workspace),
boundary truncations and episodes.

Usage::

    python -m bench.boundary_margin [--workspace small] [--seconds 60] [--speed 0.4] [--drift 0.0]
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import minitaur_env  # noqa: F401
from minitaur_env.robot import CONTROL_FREQUENCY_HZ
from minitaur_env.testing import run_scripted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workspace", default="small")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--speed", type=float, default=0.4)
    parser.add_argument("--drift", type=float, default=0.0)
    parser.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2])
    args = parser.parse_args()
    steps = int(args.seconds * CONTROL_FREQUENCY_HZ)
    print(f"workspace {args.workspace}, {args.seconds:.0f} s at {args.speed} m/s, drift {args.drift} m/s, 5 s episodes")
    print(f"{'tasks':>6} {'margin':>7} {'manual resets':>14} {'boundary truncations':>21} {'episodes':>9}")
    for tasks in (None, 2, 4):
        for margin in args.margins:
            env = gym.make("MinitaurReal-v0", workspace=args.workspace, boundary_margin=margin, tasks=tasks)
            _, episodes = run_scripted(env, steps, speed=args.speed, drift=args.drift)
            effort = env.unwrapped.human_effort
            label = "single" if tasks is None else str(tasks)
            print(f"{label:>6} {margin:7.2f} {effort.manual_resets:14d} {effort.boundary_truncations:21d} {len(episodes):9d}")
            env.close()


if __name__ == "__main__":
    main()
