"""The training area: a rectangle the robot must stay inside without a person carrying it back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from minitaur_env._validation import non_negative, pair, positive, real

#: The band's outer strip (m from the workspace's edge), where nothing moves outward unstopped: not the grace steps,
#: not a turn's sway. Without it an early gait that could not yet walk crept out by a side, a little in each episode
#: (the README's Autonomy section).
EDGE_STRIP_M = 0.1
#: The paper's workspace sizes (length x width, m): like the mattress, the doormat and the flat-ground areas.
WORKSPACE_PRESETS: dict[str, tuple[float, float]] = {"small": (1.2, 0.8), "medium": (2.0, 1.4), "large": (5.0, 2.0)}


def workspace_size(workspace: str | tuple[float, float]) -> tuple[float, float]:
    """(length, width) in m for a preset name or a pair.

    :raises ValueError: for an unknown preset or anything but two positive numbers
    """
    if isinstance(workspace, str):
        if workspace not in WORKSPACE_PRESETS:
            raise ValueError(
                f"unknown workspace preset {workspace!r}; choose one of {sorted(WORKSPACE_PRESETS)} or give (length, width)"
            )
        return WORKSPACE_PRESETS[workspace]
    presets = sorted(WORKSPACE_PRESETS)
    return pair("workspace", workspace, positive=True, what=f"(length, width) in metres, or one of {presets}")


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned rectangle in the world's horizontal plane.

    :param length: extent along the world's x axis (m)
    :param width: extent along the world's y axis (m)
    :param center: centre (m)
    :param margin: the band inside the boundary where moving outward ends an episode early (m)
    :param stopping_time_s: the band widens by the distance the robot covers outward in this time (s, default 0:
        the paper's fixed band). A fast gait needs more room to turn round than a 0.2 m band leaves it
        (``bench.manual_resets`` of the first default runs: a robot moving out at 0.96 m/s still moved out at
        0.35 m/s 13 steps after its task was reversed, and crossed the long side).
    """

    length: float
    width: float
    center: tuple[float, float] = (0.0, 0.0)
    margin: float = 0.2
    stopping_time_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("length", "width"):
            positive(f"workspace {name}", getattr(self, name))
        pair("workspace center", self.center)
        half = min(self.length, self.width) / 2
        room = f" for a {self.length} x {self.width} m workspace"
        real("boundary margin", self.margin, low=0.0, high=half, high_open=True, why=room)
        non_negative("stopping_time_s", self.stopping_time_s)

    @property
    def half_extent(self) -> np.ndarray:
        return np.array([self.length, self.width]) / 2

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The lowest and the highest (x, y) inside the boundary."""
        return self.center - self.half_extent, self.center + self.half_extent

    def clearance(self, xy: np.ndarray) -> float:
        """How far (m) the point lies inside the boundary, to its nearest edge (negative outside)."""
        return float(np.min(self.half_extent - np.abs(np.asarray(xy[:2], dtype=float) - self.center)))

    def contains(self, xy: np.ndarray) -> bool:
        """Whether the point lies inside the boundary."""
        return bool(np.all(np.abs(np.asarray(xy[:2]) - self.center) <= self.half_extent))

    def room(self, xy: np.ndarray, direction: np.ndarray, inset: float = 0.0) -> float:
        """How far (m) the point can go along ``direction`` (a unit vector) before it crosses the boundary, or with
        ``inset`` (m) the line that far inside it (the band's inner edge: :meth:`band_inset`); 0 outside the
        boundary, or past that line already in the direction's way. A two-task robot moves only along its heading
        line, so the room either way along that line bounds how far it can walk (``bench.corner_starts``)."""
        offset = np.asarray(xy[:2], dtype=float) - self.center
        if np.any(np.abs(offset) > self.half_extent):
            return 0.0
        direction = np.asarray(direction[:2], dtype=float)
        moving = direction != 0
        edge = np.sign(direction[moving]) * (self.half_extent[moving] - inset)
        to_edge = (edge - offset[moving]) / direction[moving]
        return float(max(np.min(to_edge, initial=np.inf), 0.0))

    def band_inset(self, speed: float) -> float:
        """How far inside the boundary the band begins for a robot moving straight out at ``speed`` (m/s)."""
        return self.margin + self.stopping_time_s * max(speed, 0.0)

    def near_edges(self, xy: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per axis: whether the point is in the band by that axis' nearer edge, and whether it moves towards it."""
        offset = np.asarray(xy[:2], dtype=float) - self.center
        outward_speed = np.sign(offset) * np.asarray(velocity[:2], dtype=float)
        reach = np.abs(offset) + self.stopping_time_s * np.maximum(outward_speed, 0.0)
        return reach > self.half_extent - self.margin, outward_speed > 0

    def scheduling_goal(self, xy: np.ndarray, velocity: np.ndarray = (0.0, 0.0)) -> np.ndarray:
        """The point the scheduler heads for from ``xy`` (moving at ``velocity``, m/s): the centre, except in the
        band by an edge (:meth:`leaving`'s).

        There it is straight back in across that edge (the centre's coordinate across the edge, the robot's own
        along it; the centre itself in a corner). In a long workspace the centre alone misleads: from next to a
        long side, the centre lies mostly along the length, and a robot that walks at a steep angle to the long
        axis was sent on towards the side it had just been stopped at (``bench.manual_resets`` of the first
        default runs: before 13 of their 17 manual resets, all through a long side). With ``margin=0`` it is the
        paper's rule everywhere.
        """
        near_edge, _ = self.near_edges(xy, velocity)
        center = np.asarray(self.center, dtype=float)
        return np.where(near_edge | ~near_edge.any(), center, np.asarray(xy[:2], dtype=float))

    def leaving(self, xy: np.ndarray, velocity: np.ndarray) -> bool:
        """Whether the point lies in the band by an edge *and* moves towards that edge (the paper's early
        termination); ``velocity`` in m/s."""
        near_edge, moving_out = self.near_edges(xy, velocity)
        return bool(np.any(near_edge & moving_out))
