"""Why the simulated Minitaur rarely falls: falls and safety violations of exploring policies, setting by setting.

The paper's SAC without a penalty fell often; here the robot rarely falls while it learns. This script measures what
makes it fall, with no learning: for each setting (the env's knobs: terrain, action range, action filter, PD gains)
and each kind of exploration it runs ``--steps`` control steps on an open floor (no boundary in reach; a fallen
robot is stood up and goes on) and prints the falls per 1000 steps, the share of steps that violate the safety constraint
(``f_s < 0``: pitch past pi/12 or roll past pi/6), and the torso's tilt (its 99th percentile and its largest, in
degrees; a fall is a tilt past ``fall_tilt``, 45 deg by default).

Exploration:

- ``uniform``: a new uniform action in [-1, 1] every step (SB3's random steps before ``learning_starts``);
- ``held``: a uniform action held for ``--hold`` steps (a policy whose actions hold for a fifth of a second);
- ``saturated``: a random corner of [-1, 1]^8 held for ``--hold`` steps (a squashed Gaussian policy whose means have
  grown past its noise: what a learned gait commands at its extremes).

Usage::

    python -m bench.fall_causes [--steps 5000] [--hold 10] [--settings default doormat range_0.75 ...]
        [--exploration uniform held saturated] [--seed 0]
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401  (registers the env)
from minitaur_env.robot import torso_tilt

#: The settings compared, each a set of the env's knobs over its defaults.
SETTINGS: dict[str, dict] = {
    "default": {},
    "doormat": dict(terrain="doormat"),
    "mattress": dict(terrain="mattress"),
    "range_0.75": dict(swing_range=0.75, extension_range=0.75),
    "filter_20hz": dict(filter_cutoff_hz=20.0),
    "gains_x4": dict(kp=2.0, kd=0.02),
    "range_0.75_filter_20hz": dict(swing_range=0.75, extension_range=0.75, filter_cutoff_hz=20.0),
}
EXPLORATION = ("uniform", "held", "saturated")
#: The floor explored on (m): no band within reach of exploring actions in a row's steps, and small enough for a
#: grooved terrain's heightfield in a process that has built worlds before (``terrain.MAX_HEIGHTFIELD_SAMPLES``).
OPEN_FLOOR = (12.0, 12.0)


def exploration_actions(kind: str, hold: int, rng: np.random.Generator) -> Callable[[int], np.ndarray]:
    """The action of step ``t`` of exploration ``kind`` (a new draw every step, or every ``hold`` steps)."""
    current = np.zeros(8, dtype=np.float32)

    def action(t: int) -> np.ndarray:
        nonlocal current
        if kind == "uniform" or t % hold == 0:
            draw = rng.uniform(-1.0, 1.0, 8)
            current = (np.sign(draw) if kind == "saturated" else draw).astype(np.float32)
        return current

    return action


def explore(settings: dict, kind: str, steps: int, hold: int, seed: int) -> dict[str, float]:
    """Falls per 1000 steps, the share of steps with ``f_s < 0``, and the tilt's 99th percentile and maximum (deg)."""
    env = gym.make("MinitaurReal-v0", workspace=OPEN_FLOOR, episode_duration_s=2.5, **settings)
    rng = np.random.default_rng(seed)
    action = exploration_actions(kind, hold, rng)
    env.reset(seed=seed)
    falls, violations, tilts = 0, 0, []
    for t in range(steps):
        _, _, terminated, truncated, info = env.step(action(t))
        state = env.unwrapped.backend.read_state()
        tilts.append(torso_tilt(state.roll, state.pitch))
        violations += info["safety"] < 0
        falls += terminated
        if terminated or truncated:
            env.reset()  # a fallen robot is stood up where it lies; the others go on from where they stand
    env.close()
    degrees = np.degrees(tilts)
    return dict(
        falls_per_1000=1000.0 * falls / steps,
        violation_share=violations / steps,
        tilt_p99=float(np.percentile(degrees, 99)),
        tilt_max=float(degrees.max()),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000, help="control steps per setting and exploration")
    parser.add_argument("--hold", type=int, default=10, help="steps an action is held (held, saturated)")
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--exploration", nargs="+", default=list(EXPLORATION), choices=EXPLORATION)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.steps < 1 or args.hold < 1:
        parser.error(f"--steps and --hold must be positive, got {args.steps} and {args.hold}")
    print(f"{args.steps} control steps per row, actions held {args.hold} steps (held, saturated), seed {args.seed}")
    print("| setting | exploration | falls per 1000 steps | steps with f_s < 0 | tilt p99 (deg) | tilt max (deg) |")
    print("|---|---|---|---|---|---|")
    for name in args.settings:
        for kind in args.exploration:
            result = explore(SETTINGS[name], kind, args.steps, args.hold, args.seed)
            print(
                f"| {name} | {kind} | {result['falls_per_1000']:.2f} | {100 * result['violation_share']:.1f} % | "
                f"{result['tilt_p99']:.1f} | {result['tilt_max']:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
