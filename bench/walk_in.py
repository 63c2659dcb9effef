"""The scripted trot that walks a halted robot back in from the edge (:mod:`minitaur_env.trot`), on each terrain.

From a standing start, after a few seeded random actions and a halt (as the env leaves a robot the band stopped),
it trots forward and backward for ``--seconds`` (ramps included) and prints per terrain and direction the median
distance along the heading the way it was sent, across it, the heading change, the least distance along it at any
step (a start that sways back first) and the falls, over ``--starts`` starts.

Usage::

    python -m bench.walk_in [--starts 5] [--seconds 4] [--terrains flat doormat mattress]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401  (registers the env)
from minitaur_env.terrain import TERRAINS
from minitaur_env.trot import trot


def trot_from_a_halt(env: gym.Env, seed: int, direction: int, seconds: float) -> dict[str, float]:
    """One trot after a halt: along and across the heading (m), heading change (deg), least along (m), fell."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(20):  # an early gait's few steps, then the halt the env gives a robot stopped by the edge
        env.step(rng.uniform(-0.5, 0.5, env.action_space.shape).astype(np.float32))
    unwrapped = env.unwrapped
    unwrapped._stand_up.halt(unwrapped.backend, 1.0)
    start = unwrapped.backend.read_state()
    heading = np.array([np.cos(start.yaw), np.sin(start.yaw)])
    along = []

    def keep_going(state) -> bool:
        along.append(direction * float((state.position[:2] - start.position[:2]) @ heading))
        return not unwrapped._fallen(state)

    end = trot(unwrapped.backend, direction, seconds, keep_going)
    moved = end.position[:2] - start.position[:2]
    return dict(
        along=direction * float(moved @ heading),
        across=float(heading[0] * moved[1] - heading[1] * moved[0]),
        turned=float(np.degrees(np.angle(np.exp(1j * (end.yaw - start.yaw))))),
        least=min(along),
        fell=float(unwrapped._fallen(end)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--terrains", nargs="+", default=sorted(TERRAINS), choices=sorted(TERRAINS))
    args = parser.parse_args()
    if args.starts < 1 or not args.seconds > 0:
        parser.error(f"--starts must be positive and --seconds above 0, got {args.starts} and {args.seconds}")
    print("| terrain | way | along (m) | across (m) | turned (deg) | least along (m) | falls |")
    print("|---|---|---|---|---|---|---|")
    for terrain in args.terrains:
        env = gym.make("MinitaurReal-v0", terrain=terrain, workspace=(20.0, 20.0))
        for direction, way in ((1, "forward"), (-1, "backward")):
            runs = [trot_from_a_halt(env, seed, direction, args.seconds) for seed in range(args.starts)]
            median = {key: float(np.median([run[key] for run in runs])) for key in runs[0]}
            falls = int(sum(run["fell"] for run in runs))
            print(
                f"| {terrain} | {way} | {median['along']:.3f} | {median['across']:+.3f} | {median['turned']:+.1f} | "
                f"{median['least']:+.3f} | {falls} / {args.starts} |",
                flush=True,
            )
        env.close()


if __name__ == "__main__":
    main()
