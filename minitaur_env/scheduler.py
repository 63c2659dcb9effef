"""The paper's multi-task scheduler: at each reset, practise the task that walks towards the workspace centre.

The workspace centre is expressed in the robot's frame, and the task whose sector of directions holds it
is chosen (``../shared/DESIGN.md`` item 8). Within the boundary margin of an edge the env asks for the point
straight back in across that edge instead (:meth:`~minitaur_env.workspace.Workspace.scheduling_goal`). Not
round-robin: tasks learn at different rates, and only a
schedule driven by where the robot is keeps it inside.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from minitaur_env.tasks import to_frame

TWO_TASKS = ("forward", "backward")
FOUR_TASKS = ("forward", "backward", "left", "right")
TASK_SETS: dict[int, tuple[str, ...]] = {2: TWO_TASKS, 4: FOUR_TASKS}


def task_set(tasks: int | Sequence[str]) -> tuple[str, ...]:
    """The task set for ``2``, ``4`` or a sequence of task names (a set the scheduler has sectors for).

    :raises ValueError: for any other set
    """
    if isinstance(tasks, int) and not isinstance(tasks, bool):
        if tasks not in TASK_SETS:
            raise ValueError(f"tasks must be 2 or 4 (or their names), got {tasks!r}")
        return TASK_SETS[tasks]
    names = tuple(tasks)
    for known in TASK_SETS.values():
        if sorted(names) == sorted(known):
            return known
    raise ValueError(f"the scheduler has sectors for {TWO_TASKS} and {FOUR_TASKS}, got tasks={tasks!r}")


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
