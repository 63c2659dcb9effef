"""The scripted stand-up controller (``../shared/DESIGN.md`` item 10).

A fall leaves the Minitaur on its belly, on its back, or propped on its side by its legs. Its legs turn all the way
round in the sagittal plane, which the controller uses to roll it over:

0. **Rest**: a robot still rolling from its fall is left to come to rest first (at most ``REST_WAIT_S``): the
   flip's side is chosen from where it lies, and a tuck begun mid-roll chose it from where it was rolling.
1. **Tuck**: all legs short and straight down (in the torso's frame), so the body settles.
2. **Flip** (only if it lies on its back or its side): the legs of one side swing half a turn, to point at the
   ground, then extend at once; the kick lifts that side, and the body rolls over its other side onto the belly.
   On its side the lower side kicks (it rolls the body back onto its belly); on its back, the side chosen from the
   room each way. Attempts alternate the kicking side.
3. **Stand**: from the belly, the legs ramp from tucked to the standing pose.
4. **Check**: upright (tilt and safety limits) and torso high enough; otherwise try again.

Everything goes through :class:`~minitaur_env.backends.base.RobotBackend`, so the same sequence runs on
the simulated and the real robot; its duration is the backend's clock, charged to the human-effort
account as reset time.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from minitaur_env._validation import integer
from minitaur_env.actions import STANDING_EXTENSION, leg_pose_targets
from minitaur_env.backends.base import RobotBackend, RobotState, StandUpResult
from minitaur_env.robot import MAX_SAFE_PITCH, MAX_SAFE_ROLL, torso_tilt

#: How far (m) the flip off the back carries the robot, towards the side it rolls over (``python -m bench.standup
#: --from-back`` measures it): in a default run a flip to the wrong side stood a robot up outside the workspace.
FLIP_ROLL_M = 0.55
#: A torso turning slower than this (rad/s, roll and pitch) and moving slower than ``REST_SPEED_M_S`` (m/s) over
#: ``REST_HOLD_S`` (s) is at rest.
REST_RATE_RAD_S = 0.3
REST_SPEED_M_S = 0.05
REST_HOLD_S = 0.1
#: A tucked robot rolled further than this (rad) lies on its side: rising from there left it on its side (a default
#: run's only failed stand-ups, after the wait for rest let it settle there), a kick rolls it onto its belly.
SIDE_ROLL_RAD = np.pi / 4
_LEFT_LEGS = np.array([1.0, 1.0, 0.0, 0.0])
_RIGHT_LEGS = np.array([0.0, 0.0, 1.0, 1.0])


class StandUpController:
    """Brings a fallen Minitaur back onto its feet with a scripted sequence of motor targets.

    :param max_attempts: attempts before giving up (then a manual reset is needed)
    :param tuck_extension: leg extension while tucked (rad)
    :param kick_extension: leg extension of the flipping kick (rad)
    :param min_height: lowest torso height above the ground that counts as standing (m)
    :param ground_height: height of the ground's surface (m)
    """

    REST_WAIT_S = 3.0
    HALT_RAMP_S = 0.2
    TUCK_S = 0.6
    SWING_S = 1.0
    BRACE_S = 0.2
    KICK_S = 0.3
    RECOVER_S = 1.5
    RISE_S = 1.0
    SETTLE_S = 1.0

    def __init__(
        self,
        max_attempts: int = 3,
        tuck_extension: float = 0.8,
        kick_extension: float = 2.8,
        min_height: float = 0.12,
        ground_height: float = 0.0,
    ) -> None:
        max_attempts = integer("max_attempts", max_attempts)  # not True, which Python counts as 1
        if not 0 < tuck_extension < STANDING_EXTENSION < kick_extension < np.pi:
            raise ValueError(
                f"need 0 < tuck_extension ({tuck_extension}) < {STANDING_EXTENSION:.3f} "
                f"< kick_extension ({kick_extension}) < pi"
            )
        if not min_height > 0:
            raise ValueError(f"min_height must be positive, got {min_height}")
        self.max_attempts = max_attempts
        self.tuck_extension = tuck_extension
        self.kick_extension = kick_extension
        self.min_height = min_height
        self.ground_height = ground_height

    def is_standing(self, state: RobotState) -> bool:
        """Upright within the safety limits, torso off the ground."""
        return (
            abs(state.roll) < MAX_SAFE_ROLL
            and abs(state.pitch) < MAX_SAFE_PITCH
            and state.position[2] - self.ground_height > self.min_height
        )

    def run(
        self,
        backend: RobotBackend,
        toward: tuple[float, float] | None = None,
        clearance: Callable[[np.ndarray], float] | None = None,
    ) -> StandUpResult:
        """Stand the robot up through ``backend``; return whether it worked, the attempts and the time taken.

        :param toward: a point (x, y) to roll towards when flipping over, e.g. the workspace centre; the
            first attempt kicks with the side that rolls the body that way
        :param clearance: how far a point (x, y) lies inside the workspace (negative outside); given, the first
            attempt rolls the body to the side where it lands (``FLIP_ROLL_M`` away) with more room instead. With the
            centre along the body both sides are as near to it, and in a long workspace one of them may be the edge.
        """
        start = backend.read_state().time
        current = backend.motor_targets
        if current is None:
            current = backend.read_state().motor_angles
        tucked = leg_pose_targets(0.0, self.tuck_extension)
        standing = leg_pose_targets(0.0, STANDING_EXTENSION)
        self._wait_for_rest(backend, current)
        for attempt in range(1, self.max_attempts + 1):
            state = self._ramp(backend, current, tucked, self.TUCK_S)
            current = tucked
            on_back = torso_tilt(state.roll, state.pitch) > np.pi / 2
            if on_back or abs(state.roll) > SIDE_ROLL_RAD:
                # On its side, the lower side kicks: rolled by a negative angle, the torso's left (y) axis points down.
                first_left = self._roll_left(state, toward, clearance) if on_back else bool(np.sin(state.roll) < 0)
                kick_left = first_left != (attempt % 2 == 0)  # alternate between attempts
                kicking = _LEFT_LEGS if kick_left else _RIGHT_LEGS
                swung = leg_pose_targets(np.pi * kicking, self.tuck_extension)
                kick = leg_pose_targets(np.pi * kicking, np.where(kicking > 0, self.kick_extension, self.tuck_extension))
                self._ramp(backend, tucked, swung, self.SWING_S)
                self._hold(backend, swung, self.BRACE_S)
                self._hold(backend, kick, self.KICK_S)
                state = self._ramp(backend, kick, tucked, self.RECOVER_S)
            if torso_tilt(state.roll, state.pitch) < np.pi / 2:  # on its belly
                self._ramp(backend, tucked, standing, self.RISE_S)
                state = self._hold(backend, standing, self.SETTLE_S)
                current = standing
                if self.is_standing(state):
                    return StandUpResult(True, attempt, state.time - start)
        return StandUpResult(False, self.max_attempts, backend.read_state().time - start)

    def halt(self, backend: RobotBackend, max_wait_s: float) -> float:
        """Bring a standing robot that is still moving to rest where it stands: the legs go to the standing pose over
        ``HALT_RAMP_S`` and are held there until the torso has been at rest for ``REST_HOLD_S`` (``max_wait_s`` at
        most). Return the time it took (s).

        An episode that the workspace's band ended leaves a walking robot moving; it carries on into the next episode
        (``MinitaurRealEnv``'s ``edge_halt_s``).
        """
        start = backend.read_state().time
        current = backend.motor_targets
        if current is None:
            current = backend.read_state().motor_angles
        standing = leg_pose_targets(0.0, STANDING_EXTENSION)
        self._ramp(backend, current, standing, self.HALT_RAMP_S)
        self._wait_for_rest(backend, standing, max_wait_s)
        return backend.read_state().time - start

    def _wait_for_rest(self, backend: RobotBackend, targets: np.ndarray, max_wait_s: float | None = None) -> None:
        """Hold ``targets`` until the torso has been at rest for ``REST_HOLD_S``, or for ``max_wait_s`` at most
        (default ``REST_WAIT_S``)."""
        state = backend.read_state()
        rest_steps = max(1, int(round(REST_HOLD_S / backend.control_period_s)))
        resting = 0
        backend.apply_motor_targets(targets)
        max_wait_s = self.REST_WAIT_S if max_wait_s is None else max_wait_s
        for _ in range(int(round(max_wait_s / backend.control_period_s))):
            previous, state = state, backend.advance()
            speed = float(np.linalg.norm(state.position[:2] - previous.position[:2])) / max(state.time - previous.time, 1e-9)
            still = max(abs(state.roll_rate), abs(state.pitch_rate)) < REST_RATE_RAD_S and speed < REST_SPEED_M_S
            resting = resting + 1 if still else 0
            if resting >= rest_steps:
                return

    @staticmethod
    def _roll_left(
        state: RobotState, toward: tuple[float, float] | None, clearance: Callable[[np.ndarray], float] | None = None
    ) -> bool:
        """Whether kicking with the left legs rolls the body the better way: to the side where it lands with more
        room (``clearance``), else towards ``toward``.

        The kick lifts the kicking side, so the body rolls over the other side: towards where the torso's
        right (-y) axis points in the world.
        """
        cr, sr, cp, sp, cy, sy = (f(a) for a in (state.roll, state.pitch, state.yaw) for f in (np.cos, np.sin))
        # Horizontal part of the torso's y axis, the second column of Rz(yaw) Ry(pitch) Rx(roll).
        left_axis = np.array([cy * sp * sr - sy * cr, sy * sp * sr + cy * cr])
        rolls_to = -left_axis / max(float(np.linalg.norm(left_axis)), 1e-9)  # where a left kick rolls the body
        if clearance is not None:
            here = state.position[:2]
            return bool(clearance(here + FLIP_ROLL_M * rolls_to) >= clearance(here - FLIP_ROLL_M * rolls_to))
        if toward is None:
            return True
        return bool(rolls_to @ (np.asarray(toward) - state.position[:2]) > 0)

    @staticmethod
    def _ramp(backend: RobotBackend, start: np.ndarray, end: np.ndarray, duration_s: float) -> RobotState:
        steps = max(1, int(round(duration_s / backend.control_period_s)))
        for k in range(1, steps + 1):
            backend.apply_motor_targets(start + (end - start) * k / steps)
            state = backend.advance()
        return state

    @staticmethod
    def _hold(backend: RobotBackend, targets: np.ndarray, duration_s: float) -> RobotState:
        backend.apply_motor_targets(targets)
        for _ in range(max(1, int(round(duration_s / backend.control_period_s)))):
            state = backend.advance()
        return state
