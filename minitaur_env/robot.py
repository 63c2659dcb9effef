"""Facts about the Minitaur that every backend and the env share.

Motor order (the order of every 8-vector of motor angles, targets and actions):
front-left L/R, back-left L/R, front-right L/R, back-right L/R. Motor angles use the convention
of ``pybullet_envs``' Minitaur: the joint angle times a per-motor direction, so that both motors of
a leg read about pi/2 in the standing pose, whatever side of the robot the leg is on.
"""

from __future__ import annotations

import numpy as np

NUM_LEGS = 4
NUM_MOTORS = 8
LEG_NAMES = ("front_left", "back_left", "front_right", "back_right")
MOTOR_NAMES = tuple(f"motor_{leg}{side}_joint" for leg in LEG_NAMES for side in ("L", "R"))
# Joint angle = direction * motor angle (the left side's motors are mounted mirrored).
MOTOR_DIRECTIONS = np.array([-1, -1, -1, -1, 1, 1, 1, 1], dtype=np.float64)

#: Both motors of every leg in the standing pose (rad, in the motor-angle convention above).
STANDING_MOTOR_ANGLE = np.pi / 2

#: Control rate of the paper's system (Appendix: "at about 50 Hz").
CONTROL_FREQUENCY_HZ = 50.0
CONTROL_PERIOD_S = 1.0 / CONTROL_FREQUENCY_HZ

#: Safety limits of the paper's equation (safety): pitch pi/12, roll pi/6.
MAX_SAFE_PITCH = np.pi / 12
MAX_SAFE_ROLL = np.pi / 6

#: The range of a typical MEMS gyro (+-2000 deg/s): the observed roll and pitch rates saturate here.
GYRO_RANGE_RAD_S = np.deg2rad(2000.0)


def safety_signal(roll: float, pitch: float) -> float:
    """The paper's safety constraint ``f_s = min(p_hat - |p|, r_hat - |r|)``; positive means safe.

    :param roll: torso roll (rad)
    :param pitch: torso pitch (rad)
    :return: the safety signal (rad)
    """
    return float(min(MAX_SAFE_PITCH - abs(pitch), MAX_SAFE_ROLL - abs(roll)))


def torso_tilt(roll: float, pitch: float) -> float:
    """Angle between the torso's up axis and the world's up axis, from the IMU's roll and pitch.

    For roll-pitch-yaw Euler angles the world z component of the torso's z axis is
    ``cos(roll) cos(pitch)``.
    """
    return float(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))
