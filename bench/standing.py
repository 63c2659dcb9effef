"""The standing robot per terrain: torso height, foot contact heights, creep, and their physics settings.

For each terrain the robot stands (zero action) for ``--seconds`` and the script prints the torso height,
the heights of its ground contacts (the feet sink into the mattress, sit unevenly on the doormat), the
motor angles it sags to under the low PD gains, and how far it creeps; then, on flat ground, the creep
for other substep counts and solver iterations (PyBullet contact jitter).

Usage::

    python -m bench.standing [--seconds 5]
"""

from __future__ import annotations

import argparse

import numpy as np

from minitaur_env.actions import LegModel
from minitaur_env.backends.sim import PyBulletBackend
from minitaur_env.robot import CONTROL_FREQUENCY_HZ
from minitaur_env.terrain import TERRAINS


def stand(backend: PyBulletBackend, seconds: float):
    backend.apply_motor_targets(LegModel().motor_targets(np.zeros(8)))
    start = backend.read_state()
    for _ in range(int(seconds * CONTROL_FREQUENCY_HZ)):
        state = backend.advance()
    return start, state


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    print(f"standing {args.seconds:.0f} s (zero action), 5 substeps, 50 solver iterations")
    for name, terrain in TERRAINS.items():
        backend = PyBulletBackend(terrain)
        start, end = stand(backend, args.seconds)
        contacts = backend.foot_contact_heights()
        creep = np.linalg.norm(end.position[:2] - start.position[:2])
        low, median, high = np.percentile(contacts, [0, 50, 100]) * 100
        print(
            f"  {name:9s}: torso {end.position[2]:.3f} m; contacts {len(contacts)} at {low:+.2f} .. {high:+.2f} cm "
            f"(median {median:+.2f}); motors {end.motor_angles.mean():.2f} rad; creep {creep * 100:.1f} cm"
        )
        backend.close()
    print("creep on flat ground by physics setting")
    for substeps, iterations in [(5, 50), (10, 50), (5, 100), (2, 50)]:
        backend = PyBulletBackend(TERRAINS["flat"], substeps=substeps)
        backend.bullet_client.setPhysicsEngineParameter(numSolverIterations=iterations)
        start, end = stand(backend, args.seconds)
        creep = end.position[:2] - start.position[:2]
        print(
            f"  substeps {substeps:2d}, solver iterations {iterations:3d}: creep {np.linalg.norm(creep) * 100:.1f} cm "
            f"({creep[0] * 100:+.1f}, {creep[1] * 100:+.1f})"
        )
        backend.close()


if __name__ == "__main__":
    main()
