"""From the policy's action to motor targets: the leg model and the Butterworth low-pass filter."""

from __future__ import annotations

import numpy as np
from scipy import signal

from minitaur_env._validation import integer, positive, real
from minitaur_env.robot import NUM_LEGS, NUM_MOTORS

#: Extension (mean of a leg's two motor angles, rad) of the standing pose.
STANDING_EXTENSION = np.pi / 2
# +1 where raising the leg's L motor swings its foot forward (the left legs), -1 where it swings it back.
_SWING_SIGN = np.array([1.0, 1.0, -1.0, -1.0])


def leg_pose_targets(swing: np.ndarray | float, extension: np.ndarray | float) -> np.ndarray:
    """Motor targets (rad) for each leg's swing (rad, positive forward) and extension (rad, the mean motor angle).

    A leg's L and R motors move apart by the swing: ``L = extension + swing``, ``R = extension - swing``
    on the left legs, mirrored on the right legs.
    """
    swing = np.broadcast_to(swing, (NUM_LEGS,)) * _SWING_SIGN
    extension = np.broadcast_to(extension, (NUM_LEGS,))
    targets = np.empty(NUM_MOTORS)
    targets[0::2] = extension + swing
    targets[1::2] = extension - swing
    return targets


class LegModel:
    """Maps an action in [-1, 1]^8 to 8 target motor angles through the Minitaur's leg model.

    Each leg's two motors drive a four-bar linkage in the sagittal plane. The mean of the two motor
    angles sets the leg's *extension* (how far the foot is from the hip), half their difference its
    *swing* (the leg's angle forward or back). The first 4 action entries are the swings of the
    legs (front-left, back-left, front-right, back-right), positive forward; the last 4 their
    extensions, positive longer. Zero is the standing pose, so a zero action stands.

    :param swing_range: swing (rad) at an action of +-1
    :param extension_range: extension change (rad) at an action of +-1
    """

    def __init__(self, swing_range: float = 0.5, extension_range: float = 0.5) -> None:
        why = " rad, to keep the legs off their singular poses"
        self.swing_range = real("swing_range", swing_range, low=0.0, high=0.75, low_open=True, why=why)
        self.extension_range = real("extension_range", extension_range, low=0.0, high=0.75, low_open=True, why=why)

    @property
    def motor_range(self) -> tuple[np.ndarray, np.ndarray]:
        """The lowest and highest motor target any action in [-1, 1]^8 can produce (rad)."""
        reach = self.swing_range + self.extension_range
        return np.full(NUM_MOTORS, STANDING_EXTENSION - reach), np.full(NUM_MOTORS, STANDING_EXTENSION + reach)

    def motor_targets(self, action: np.ndarray) -> np.ndarray:
        """Target motor angles (rad) for an action in [-1, 1]^8."""
        return leg_pose_targets(
            self.swing_range * action[:NUM_LEGS], STANDING_EXTENSION + self.extension_range * action[NUM_LEGS:]
        )

    def action(self, motor_angles: np.ndarray) -> np.ndarray:
        """The action whose targets are ``motor_angles`` (the inverse map), clipped to [-1, 1]."""
        swing = (motor_angles[0::2] - motor_angles[1::2]) / 2 * _SWING_SIGN
        extension = (motor_angles[0::2] + motor_angles[1::2]) / 2
        action = np.concatenate([swing / self.swing_range, (extension - STANDING_EXTENSION) / self.extension_range])
        return np.clip(action, -1.0, 1.0)


class ButterworthFilter:
    """A Butterworth low-pass filter applied channel-wise, one sample per control step.

    The paper post-processes the action commands with a first-order low-pass Butterworth filter with
    a 5 Hz cutoff (Appendix). The coefficients come from :func:`scipy.signal.butter`; :meth:`reset`
    sets the state to the steady state of a constant input (:func:`scipy.signal.lfilter_zi`), so the
    first filtered command equals the current pose: no jump.

    :param cutoff_hz: cutoff frequency (Hz), where the gain is -3 dB
    :param sample_rate_hz: control rate (Hz)
    :param order: filter order
    :param num_channels: number of filtered signals
    """

    def __init__(self, cutoff_hz: float = 5.0, sample_rate_hz: float = 50.0, order: int = 1, num_channels: int = NUM_MOTORS):
        sample_rate_hz = positive("sample_rate_hz", sample_rate_hz)
        nyquist = sample_rate_hz / 2
        cutoff_hz = real("cutoff_hz", cutoff_hz, low=0.0, high=nyquist, low_open=True, high_open=True, why=" Hz (Nyquist)")
        order = integer("order", order)
        num_channels = integer("num_channels", num_channels)
        self.b, self.a = signal.butter(order, cutoff_hz, btype="low", fs=sample_rate_hz)
        self._zi_unit = signal.lfilter_zi(self.b, self.a)
        self._state = np.zeros((len(self._zi_unit), num_channels))

    def reset(self, value: np.ndarray) -> None:
        """Start the filter at rest at ``value``: a constant ``value`` then passes unchanged."""
        self._state = np.outer(self._zi_unit, value)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample per channel (transposed direct form II, as :func:`scipy.signal.lfilter`)."""
        y = self.b[0] * x + self._state[0]
        for i in range(len(self._state) - 1):
            self._state[i] = self.b[i + 1] * x - self.a[i + 1] * y + self._state[i + 1]
        self._state[-1] = self.b[-1] * x - self.a[-1] * y
        return y
