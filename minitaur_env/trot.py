"""The scripted trot that walks a robot back in from the workspace's edge (not the paper's; ``edge_walk_in_s``).

An early gait that cannot walk yet has no way back in from the edge: in a default run both walks of a 10k-step
policy moved the robot backwards and to one side, and started by an edge with that way out, the robot was stopped,
halted and stopped again until it left the workspace (the README's Autonomy section). The stand-up controller is
scripted; so is this: an open-loop trot, the diagonal leg pairs (front-left with back-right, back-left with
front-right) swinging in anti-phase, each leg's extension in step with its swing so that a foot is short while
it is swung one way and long while it is swung the other; which way round sets the direction. It walks straight
whatever the policies have learned (``python -m bench.walk_in`` measures it), and moves the robot only along its
heading line, as the learned walks do.

Everything goes through :class:`~minitaur_env.backends.base.RobotBackend`, on the simulated and the real robot alike.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from minitaur_env.actions import STANDING_EXTENSION, leg_pose_targets
from minitaur_env.backends.base import RobotBackend, RobotState

TROT_HZ = 2.0
#: Amplitudes (rad) of each leg's swing and extension.
TROT_SWING_RAD = 0.15
TROT_EXTENSION_RAD = 0.15
#: The amplitude ramps up from the standing pose over this long (s), and back down to it at the end.
TROT_RAMP_S = 0.5
# Legs front-left, back-left, front-right, back-right: the two diagonal pairs in anti-phase.
_PAIRS = np.array([1.0, -1.0, -1.0, 1.0])


def trot_targets(time_s: float, direction: int, amplitude: float = 1.0) -> np.ndarray:
    """The trot's motor targets (rad) ``time_s`` into it, walking forward (``direction`` 1) or backward (-1), at
    ``amplitude`` (0 to 1) of the full swing and extension: 0 is the standing pose."""
    phase = 2 * np.pi * TROT_HZ * time_s
    swing = amplitude * TROT_SWING_RAD * np.sin(phase) * _PAIRS
    # Forward: a leg is long while it is swung back and short while it is swung forward (the other way round walks back).
    extension = STANDING_EXTENSION - direction * amplitude * TROT_EXTENSION_RAD * np.sin(phase) * _PAIRS
    return leg_pose_targets(swing, extension)


def trot(backend: RobotBackend, direction: int, max_s: float, keep_going: Callable[[RobotState], bool]) -> RobotState:
    """Trot forward (``direction`` 1) or backward (-1) from the standing pose while ``keep_going(state)`` holds, for
    at most ``max_s`` seconds (the ramps included), and ramp back down to standing; return the last state."""
    if direction not in (1, -1):
        raise ValueError(f"direction must be 1 or -1, got {direction!r}")
    period = backend.control_period_s
    total, ramp = max(1, int(round(max_s / period))), max(1, int(round(TROT_RAMP_S / period)))
    state = backend.read_state()
    step = 0
    while step < total - ramp and keep_going(state):
        backend.apply_motor_targets(trot_targets(step * period, direction, min(1.0, (step + 1) / ramp)))
        state = backend.advance()
        step += 1
    start_down = step
    for k in range(1, ramp + 1):  # down from where the amplitude got to, through the trot's phase
        amplitude = min(1.0, start_down / ramp) * (1 - k / ramp)
        backend.apply_motor_targets(trot_targets((start_down + k) * period, direction, amplitude))
        state = backend.advance()
    return state
