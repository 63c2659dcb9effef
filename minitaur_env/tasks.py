"""Locomotion tasks and the paper's task reward (equation (reward))."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from minitaur_env._validation import real_array, show

#: The paper's task vectors w = [w1, w2, w3]: forward, backward, turn left, turn right.
TASKS: dict[str, np.ndarray] = {
    "forward": np.array([1.0, 0.0, 0.0]),
    "backward": np.array([-1.0, 0.0, 0.0]),
    "left": np.array([0.0, 0.0, 0.5]),
    "right": np.array([0.0, 0.0, -0.5]),
}


def task_vector(task: str | Sequence[float] | np.ndarray) -> np.ndarray:
    """The task vector for a task name or a 3-vector.

    :raises ValueError: for an unknown name, a vector that is not 3 finite real numbers (bools, strings and complex
        numbers included), or an all-zero one
    """
    if isinstance(task, str):
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; choose one of {sorted(TASKS)} or give a task vector [w1, w2, w3]")
        return TASKS[task].copy()
    vector = real_array("task vector", task, (3,), note=f" (or a task name: {sorted(TASKS)})")
    if not np.any(vector):
        raise ValueError(f"a task vector must not be all zero, got {show(task)}")
    return vector


def task_name(vector: np.ndarray) -> str:
    """The name of a task vector, or its numbers for a custom one."""
    for name, known in TASKS.items():
        if np.array_equal(known, vector):
            return name
    return np.array2string(np.asarray(vector), separator=",")


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi)."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def to_frame(vector: Sequence[float] | np.ndarray, yaw: float) -> np.ndarray:
    """A horizontal world vector in the frame of a robot facing ``yaw``: (ahead, left). This is ``R^-1 v``."""
    cos, sin = np.cos(yaw), np.sin(yaw)
    return np.array([cos * vector[0] + sin * vector[1], -sin * vector[0] + cos * vector[1]])


def task_reward_terms(
    task: np.ndarray,
    displacement: np.ndarray,
    yaw_change: float,
    desired_acceleration: np.ndarray,
    smoothness_weight: float = 0.001,
    drift_weight: float = 0.0,
    heading_weight: float = 0.0,
) -> dict[str, float]:
    """The terms of the paper's reward for one control step:

    ``r = [w1, w2] . R0^-1 (x_t - x_{t-1}) + w3 (yaw_t - yaw_{t-1}) - 0.001 |a_dd|^2``

    :param task: task vector w
    :param displacement: the step's torso displacement in the start frame, ``R0^-1 (x_t - x_{t-1})`` (m; see
        :func:`to_frame`)
    :param yaw_change: torso yaw change over the step, wrapped (rad)
    :param desired_acceleration: second difference of the desired motor angles (rad per step^2)
    :param smoothness_weight: weight of the action-smoothness cost
    :param drift_weight: weight of an optional drift cost, not in the paper: the displacement (m) across the
        task's walking direction [w1, w2]; none for a turn task, whose reward is the paper's (a turning gait
        sways its torso, and charging that kept a left turn from learning to turn: ``bench.turn_learning``)
    :param heading_weight: weight of an optional heading cost, not in the paper: the yaw change (rad) of a walking
        task's step, against gaits that veer off their heading line (and into a side); none for a turn task
    :return: ``reward_displacement``, ``reward_turn``, ``reward_smoothness``, ``reward_drift`` and ``reward_heading``
        (the last three costs, <= 0)
    """
    walk = task[:2]
    across = 0.0
    if np.any(walk):
        across = abs(float(displacement[0] * walk[1] - displacement[1] * walk[0])) / float(np.hypot(*walk))
    return {
        "reward_displacement": float(walk @ displacement),
        "reward_turn": float(task[2] * yaw_change),
        "reward_smoothness": -smoothness_weight * float(desired_acceleration @ desired_acceleration),
        "reward_drift": -drift_weight * across,
        "reward_heading": -heading_weight * abs(float(yaw_change)) if np.any(walk) else 0.0,
    }
