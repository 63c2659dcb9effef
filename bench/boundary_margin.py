"""Effect of the boundary margin: manual resets and early terminations of a scripted walker, per margin.

The scripted walker (``minitaur_env.testing``) walks each scheduled task at a fixed speed, with an
optional sideways drift and a time to turn round, so the figures isolate the workspace logic from learning.
For each margin, band widening (``boundary_stopping_s``) and task set it walks ``--seconds`` of simulated time
from ``--start`` facing ``--heading`` and counts manual resets (out of workspace), boundary truncations and
episodes.

Usage::

    python -m bench.boundary_margin [--workspace small] [--seconds 60] [--speed 0.4] [--drift 0.0]
        [--turnaround-s 0] [--heading 0] [--start 0 0] [--margins 0 0.05 0.1 0.2] [--stopping-s 0]

The fast steep walker of the README: ``--workspace large --seconds 100 --speed 1 --turnaround-s 1
--heading 120 --start 2.1 -0.2 --margins 0.2 --stopping-s 0 0.3``.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401
from minitaur_env.robot import CONTROL_FREQUENCY_HZ
from minitaur_env.testing import ScriptedWalker


def walk(env: gym.Env, steps: int, start: tuple[float, float], heading_rad: float, walker: ScriptedWalker) -> int:
    """Walk ``steps`` control steps from ``start``, resetting after each episode; return the episodes."""
    env.reset(seed=0)
    env.unwrapped.backend.set_torso_pose(start, heading_rad)
    episodes = 0
    for _ in range(steps):
        _, _, terminated, truncated, _ = walker.step(env)
        if terminated or truncated:
            env.reset()
            episodes += 1
    return episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workspace", default="small")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--speed", type=float, default=0.4)
    parser.add_argument("--drift", type=float, default=0.0)
    parser.add_argument("--turnaround-s", type=float, default=0.0, help="time to reverse from full speed (s)")
    parser.add_argument("--heading", type=float, default=0.0, help="initial heading (degrees)")
    parser.add_argument("--start", type=float, nargs=2, default=[0.0, 0.0], help="initial x y (m)")
    parser.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2])
    parser.add_argument("--stopping-s", type=float, nargs="+", default=[0.0], help="boundary_stopping_s values")
    args = parser.parse_args()
    steps = int(args.seconds * CONTROL_FREQUENCY_HZ)
    print(
        f"workspace {args.workspace}, {args.seconds:.0f} s at {args.speed} m/s, drift {args.drift} m/s, "
        f"turnaround {args.turnaround_s} s, from {tuple(args.start)} facing {args.heading} deg, 5 s episodes"
    )
    print(f"{'tasks':>6} {'margin':>7} {'stopping':>9} {'manual resets':>14} {'boundary truncations':>21} {'episodes':>9}")
    for tasks in (None, 2, 4):
        for margin in args.margins:
            for stopping in args.stopping_s:
                band = dict(boundary_margin=margin, boundary_stopping_s=stopping)
                env = gym.make("MinitaurReal-v0", workspace=args.workspace, tasks=tasks, **band)
                walker = ScriptedWalker(speed=args.speed, drift=args.drift, turnaround_s=args.turnaround_s)
                episodes = walk(env, steps, tuple(args.start), np.radians(args.heading), walker)
                effort = env.unwrapped.human_effort
                label = "single" if tasks is None else str(tasks)
                print(
                    f"{label:>6} {margin:7.2f} {stopping:9.2f} {effort.manual_resets:14d} "
                    f"{effort.boundary_truncations:21d} {episodes:9d}"
                )
                env.close()


if __name__ == "__main__":
    main()
