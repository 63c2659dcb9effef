"""Stand-up controller: success rate, attempts and time per terrain, after pushes that tip the robot over.

Each trial places the robot standing (facing a different way each time), pushes its torso sideways or
along its length for 0.2 s, lets it come to rest, and runs the stand-up controller through the
backend interface, rolling towards the workspace centre. A trial succeeds when the robot ends upright
within the safety limits.

Usage::

    python -m bench.standup [--trials 12] [--terrains flat mattress doormat] [--from-back]

``--from-back`` starts each trial with the robot at rest on its back instead, so that every stand-up flips it over:
"moved" is then how far the flip carries the robot (``minitaur_env.standup.FLIP_ROLL_M`` models it).
"""

from __future__ import annotations

import argparse

import numpy as np

from minitaur_env.backends.sim import PyBulletBackend
from minitaur_env.standup import StandUpController
from minitaur_env.terrain import TERRAINS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=12)
    parser.add_argument("--terrains", nargs="+", default=sorted(TERRAINS))
    parser.add_argument("--from-back", action="store_true", help="start on the back: every stand-up flips")
    args = parser.parse_args()
    pushes = [(0, 120, 0), (0, -120, 0), (0, 60, 0), (0, -60, 0), (0, 90, 0), (0, -90, 0), (150, 0, 0), (-150, 0, 0)]
    for name in args.terrains:
        terrain = TERRAINS[name]
        backend = PyBulletBackend(terrain)
        controller = StandUpController(ground_height=terrain.surface_height)
        results, moved = [], []
        for trial in range(args.trials):
            backend.manual_reset((0.0, 0.0), 0.4 * trial)
            if args.from_back:
                client = backend._client
                on_back = client.getQuaternionFromEuler([np.pi, 0.0, 0.4 * trial])
                client.resetBasePositionAndOrientation(backend.robot_id, [0.0, 0.0, 0.2], on_back)
            else:
                for _ in range(10):
                    backend.push(pushes[trial % len(pushes)])
                    backend.advance()
            for _ in range(50):
                rest = backend.advance()
            result = backend.stand_up(controller, toward=(0.0, 0.0))
            results.append(result)
            moved.append(np.linalg.norm(backend.read_state().position[:2] - rest.position[:2]))
        ok = [r for r in results if r.success]
        print(
            f"{name:9s}: {len(ok)}/{len(results)} stood up; attempts {np.mean([r.attempts for r in ok]) if ok else 0:.2f} "
            f"(successes); time {np.mean([r.duration_s for r in ok]) if ok else 0:.1f} s (successes), "
            f"{np.mean([r.duration_s for r in results]):.1f} s (all); moved {np.median(moved):.2f} m (median)"
        )
        backend.close()


if __name__ == "__main__":
    main()
