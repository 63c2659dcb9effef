"""The one interface between the env and a robot, simulated or real.

The env builds observations, rewards, safety signals and terminations from :class:`RobotState`
alone, so they are the same code whichever backend runs (``../shared/DESIGN.md``, "One control
step"). A backend only moves motors, advances time and reports what its sensors read.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from minitaur_env._validation import positive, show
from minitaur_env.robot import NUM_MOTORS

#: A closed polygon on the ground to draw into rendered frames: its corners' (x, y) (m), and an RGB colour.
Outline = tuple[np.ndarray, tuple[int, int, int]]


@dataclass(frozen=True)
class RobotState:
    """One reading of the robot's sensors.

    :param time: seconds on the backend's clock (simulated or monotonic)
    :param motor_angles: the 8 motor encoder angles (rad), in :data:`minitaur_env.robot.MOTOR_NAMES` order
    :param motor_velocities: the 8 motor velocities (rad/s)
    :param roll: IMU torso roll (rad)
    :param pitch: IMU torso pitch (rad)
    :param roll_rate: IMU roll rate (rad/s)
    :param pitch_rate: IMU pitch rate (rad/s)
    :param position: torso position x, y, z in the world (m): motion capture on the robot, ground truth in sim
    :param yaw: torso yaw in the world (rad), from the same source as ``position``
    """

    time: float
    motor_angles: np.ndarray
    motor_velocities: np.ndarray
    roll: float
    pitch: float
    roll_rate: float
    pitch_rate: float
    position: np.ndarray
    yaw: float


@dataclass(frozen=True)
class StandUpResult:
    """What a stand-up attempt sequence did.

    :param success: whether the robot ended upright
    :param attempts: how many attempts ran
    :param duration_s: time the sequence took on the backend's clock
    """

    success: bool
    attempts: int
    duration_s: float


@dataclass(frozen=True)
class MotorLimits:
    """The range of motor targets a backend accepts (rad), checked before anything reaches a motor.

    The Minitaur's direct-drive motors turn all the way round; the default range covers the policy's leg
    model and the stand-up controller's half-turn swings (about -2.2 to 5.6 rad) and nothing beyond.
    """

    low: np.ndarray = field(default_factory=lambda: np.full(NUM_MOTORS, -np.pi))
    high: np.ndarray = field(default_factory=lambda: np.full(NUM_MOTORS, 2 * np.pi))


def check_motor_targets(targets: np.ndarray, limits: MotorLimits) -> np.ndarray:
    """Return ``targets`` as a float64 8-vector, or raise ``ValueError`` if it must not reach the motors.

    :param targets: target motor angles (rad)
    :param limits: the accepted range
    :raises ValueError: on a wrong shape, a non-finite value or a value out of range
    """
    targets = np.asarray(targets, dtype=np.float64)
    if targets.shape != (NUM_MOTORS,):
        raise ValueError(f"motor targets must have shape ({NUM_MOTORS},), got {targets.shape}")
    if not np.all(np.isfinite(targets)):
        raise ValueError(f"motor targets must be finite, got {targets}")
    if np.any(targets < limits.low) or np.any(targets > limits.high):
        raise ValueError(f"motor targets {targets} outside the safe range [{limits.low}, {limits.high}]")
    return targets


class RobotBackend(abc.ABC):
    """A Minitaur the env can drive: the simulation (:class:`~minitaur_env.backends.sim.PyBulletBackend`) or the robot.

    Subclasses implement the ``_send_motor_targets`` / ``advance`` / ``read_state`` / ``manual_reset`` /
    ``close`` primitives; command validation and the stand-up controller live here, so every backend
    shares them.

    :param control_period_s: length of one control step (s)
    :param motor_limits: accepted range of motor targets
    """

    def __init__(self, control_period_s: float, motor_limits: MotorLimits) -> None:
        self.control_period_s = positive("control_period_s", control_period_s)
        if not isinstance(motor_limits, MotorLimits):
            raise ValueError(f"motor_limits must be a MotorLimits, got {show(motor_limits)}")
        self.motor_limits = motor_limits
        self._motor_targets: np.ndarray | None = None

    @property
    def motor_targets(self) -> np.ndarray | None:
        """The last motor targets sent (a copy), or ``None`` before the first command."""
        return None if self._motor_targets is None else self._motor_targets.copy()

    def apply_motor_targets(self, targets: np.ndarray) -> None:
        """Command target motor angles, held until the next command.

        :param targets: 8 target motor angles (rad)
        :raises ValueError: if the command is malformed or unsafe; then nothing is sent
        """
        targets = check_motor_targets(targets, self.motor_limits)
        self._send_motor_targets(targets)
        self._motor_targets = targets

    @abc.abstractmethod
    def _send_motor_targets(self, targets: np.ndarray) -> None:
        """Deliver validated targets to the motors' PD controllers."""

    @abc.abstractmethod
    def advance(self) -> RobotState:
        """Let one control period pass under the current targets and return the new reading."""

    @abc.abstractmethod
    def read_state(self) -> RobotState:
        """The latest sensor reading, without advancing time."""

    @abc.abstractmethod
    def manual_reset(self, position: tuple[float, float], yaw: float) -> float:
        """A person puts the robot upright at ``position`` facing ``yaw``.

        :return: the time it took (s), charged to the human-effort account
        """

    def stand_up(
        self,
        controller=None,
        toward: tuple[float, float] | None = None,
        clearance: Callable[[np.ndarray], float] | None = None,
    ) -> StandUpResult:
        """Run the scripted stand-up controller through this interface.

        :param controller: a :class:`~minitaur_env.standup.StandUpController`; the default one if ``None``
        :param toward: a point to roll towards while flipping over (the workspace centre)
        :param clearance: how far a point (x, y) lies inside the workspace; given, the flip rolls towards the side
            where it lands with more room (:meth:`~minitaur_env.standup.StandUpController.run`)
        """
        from minitaur_env.standup import StandUpController

        return (controller or StandUpController()).run(self, toward, clearance=clearance)

    def save_state(self, folder: Path) -> bool:
        """Write the robot's physical state into ``folder``, for a run that resumes from a checkpoint.

        The default says it cannot: a real robot cannot be put back where it stood by writing a file.

        :param folder: an existing folder
        :return: whether a state was written (then :meth:`restore_state` reads it back)
        """
        return False

    def restore_state(self, folder: Path) -> None:
        """Put the robot back in the state :meth:`save_state` wrote into ``folder``.

        :raises NotImplementedError: where the backend cannot (its :meth:`save_state` writes nothing)
        """
        raise NotImplementedError(f"{type(self).__name__} cannot restore a saved physical state")

    def render(self, width: int, height: int, outlines: Sequence[Outline] = ()) -> np.ndarray:
        """An RGB frame of the robot (``height x width x 3``, uint8), where the backend has a camera, with
        ``outlines`` (closed polygons on the ground, e.g. the workspace boundary) drawn in."""
        raise NotImplementedError(f"{type(self).__name__} cannot render frames")

    def close(self) -> None:
        """Release the robot or the simulation."""
