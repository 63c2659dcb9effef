"""The paper's multi-task scheduler: at each reset, practise the task that walks towards the workspace centre.

The workspace centre is expressed in the robot's frame, and the task whose sector of directions holds it
is chosen (``../shared/DESIGN.md`` item 8). Within the boundary margin of an edge the env asks for the point
straight back in across that edge instead (:meth:`~minitaur_env.workspace.Workspace.scheduling_goal`). Not
round-robin: tasks learn at different rates, and only a
schedule driven by where the robot is keeps it inside.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np

from minitaur_env._validation import show
from minitaur_env.tasks import to_frame

TWO_TASKS = ("forward", "backward")
FOUR_TASKS = ("forward", "backward", "left", "right")
TASK_SETS: dict[int, tuple[str, ...]] = {2: TWO_TASKS, 4: FOUR_TASKS}


def task_set(tasks: int | Sequence[str]) -> tuple[str, ...]:
    """The task set for ``2``, ``4`` or a sequence of task names (a set the scheduler has sectors for).

    :raises ValueError: for any other set, and for ``True``, ``2.0``, a string or anything else that is neither
    """
    if isinstance(tasks, numbers.Integral) and not isinstance(tasks, bool):  # True would be 1 task
        if tasks not in TASK_SETS:
            raise ValueError(f"tasks must be 2 or 4 (or their names), got {show(tasks)}")
        return TASK_SETS[int(tasks)]
    if isinstance(tasks, (Sequence, np.ndarray)) and not isinstance(tasks, (str, bytes)):
        names = tuple(np.ravel(tasks)) if isinstance(tasks, np.ndarray) else tuple(tasks)
        if all(isinstance(name, str) for name in names):
            for known in TASK_SETS.values():
                if sorted(names) == sorted(known):
                    return known
    raise ValueError(f"tasks must be 2, 4 or the names of {TWO_TASKS} or {FOUR_TASKS}, got tasks={show(tasks)}")


def centre_bearing(position: Sequence[float], yaw: float, centre: Sequence[float]) -> float:
    """Direction (rad, in (-pi, pi], 0 ahead, positive to the left) of ``centre`` seen from the robot."""
    ahead, left = to_frame((centre[0] - position[0], centre[1] - position[1]), yaw)
    return float(np.arctan2(left, ahead))


def schedule_task(bearing: float, tasks: Sequence[str]) -> str:
    """The task whose sector holds ``bearing``.

    Two tasks: the front half (``|bearing| <= pi/2``) is forward, the back half backward. Four tasks: the
    front and back quarters (``|bearing| <= pi/4``, ``>= 3 pi/4``) are forward and backward, the side quarters
    turn towards the centre (left for positive bearings). Borders belong to forward, then backward.
    """
    magnitude = abs(bearing)
    if tuple(tasks) == TWO_TASKS:
        return "forward" if magnitude <= np.pi / 2 else "backward"
    if tuple(tasks) == FOUR_TASKS:
        if magnitude <= np.pi / 4:
            return "forward"
        if magnitude >= 3 * np.pi / 4:
            return "backward"
        return "left" if bearing > 0 else "right"
    raise ValueError(f"no sectors for tasks={tasks!r}; use {TWO_TASKS} or {FOUR_TASKS}")
