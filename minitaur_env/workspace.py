"""The training area: a rectangle the robot must stay inside without a person carrying it back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The paper's workspace sizes (length x width, m): like the mattress, the doormat and the flat-ground areas.
WORKSPACE_PRESETS: dict[str, tuple[float, float]] = {"small": (1.2, 0.8), "medium": (2.0, 1.4), "large": (5.0, 2.0)}


def workspace_size(workspace: str | tuple[float, float]) -> tuple[float, float]:
    """(length, width) in m for a preset name or a pair.

    :raises ValueError: for an unknown preset or not a pair
    """
    if isinstance(workspace, str):
        if workspace not in WORKSPACE_PRESETS:
            raise ValueError(
                f"unknown workspace preset {workspace!r}; choose one of {sorted(WORKSPACE_PRESETS)} or give (length, width)"
            )
        return WORKSPACE_PRESETS[workspace]
    if len(workspace) != 2:
        raise ValueError(f"workspace must be (length, width) in metres or a preset name, got {workspace!r}")
    return float(workspace[0]), float(workspace[1])


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned rectangle in the world's horizontal plane.

    :param length: extent along the world's x axis (m)
    :param width: extent along the world's y axis (m)
    :param center: centre (m)
    :param margin: the band inside the boundary where moving outward ends an episode early (m)
    """

    length: float
    width: float
    center: tuple[float, float] = (0.0, 0.0)
    margin: float = 0.2

    def __post_init__(self) -> None:
        for name in ("length", "width"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"workspace {name} must be a positive number of metres, got {value!r}")
        if not (len(self.center) == 2 and np.all(np.isfinite(self.center))):
            raise ValueError(f"workspace center must be two finite numbers, got {self.center!r}")
        if not 0 <= self.margin < min(self.length, self.width) / 2:
            raise ValueError(
                f"boundary margin must be in [0, {min(self.length, self.width) / 2}) for a "
                f"{self.length} x {self.width} m workspace, got {self.margin!r}"
            )

    @property
    def half_extent(self) -> np.ndarray:
        return np.array([self.length, self.width]) / 2

    def contains(self, xy: np.ndarray) -> bool:
        """Whether the point lies inside the boundary."""
        return bool(np.all(np.abs(np.asarray(xy[:2]) - self.center) <= self.half_extent))

    def leaving(self, xy: np.ndarray, velocity: np.ndarray) -> bool:
        """Whether the point lies within ``margin`` of an edge *and* moves towards that edge (the paper's early
        termination)."""
        offset = np.asarray(xy[:2]) - self.center
        near_edge = np.abs(offset) > self.half_extent - self.margin
        moving_out = np.sign(offset) * np.asarray(velocity[:2]) > 0
        return bool(np.any(near_edge & moving_out))
