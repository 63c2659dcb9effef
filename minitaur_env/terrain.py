"""Ground surfaces of the paper's experiments: flat floor, soft mattress, rubber doormat with crevices.

Each terrain changes the physics, not a label: the mattress is a soft contact layer over a rigid
floor 4 cm below (gel memory foam, 4 cm thick), the doormat a rubber heightfield with a grid of
grooves 1.5 cm deep that a foot can catch in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet_data

from minitaur_env._validation import one_of


@dataclass(frozen=True)
class Terrain:
    """A ground surface.

    :param name: the name used by the env's ``terrain`` knob
    :param lateral_friction: Coulomb friction coefficient of the surface
    :param contact_stiffness: soft-contact stiffness (N/m), ``None`` for a rigid surface
    :param contact_damping: soft-contact damping (N s/m), used with ``contact_stiffness``
    :param thickness: depth of the soft layer above the rigid floor (m), for a soft surface
    :param groove_depth: depth of the crevices (m), 0 for a smooth surface
    :param groove_width: width of a crevice (m)
    :param groove_pitch: centre-to-centre spacing of the crevices in both directions (m)
    :param cell_size: heightfield resolution (m)
    """

    name: str
    lateral_friction: float = 0.8
    contact_stiffness: float | None = None
    contact_damping: float | None = None
    thickness: float = 0.0
    groove_depth: float = 0.0
    groove_width: float = 0.0
    groove_pitch: float = 0.0
    cell_size: float = 0.01

    @property
    def surface_height(self) -> float:
        """Height (m) of the top of the surface: where an unloaded foot rests."""
        return self.groove_depth


TERRAINS: dict[str, Terrain] = {
    "flat": Terrain("flat", lateral_friction=0.8),
    # Gel memory foam: soft enough that a standing Minitaur's feet sink about a centimetre (its torso stands 1.4 cm
    # lower than on the floor), damped so that it does not bounce; the rigid floor under it stops a foot 4 cm down.
    "mattress": Terrain("mattress", lateral_friction=1.0, contact_stiffness=150.0, contact_damping=8.0, thickness=0.04),
    # Rubber doormat, 1.5 cm thick, with a grid of 2 cm crevices every 4 cm.
    "doormat": Terrain("doormat", lateral_friction=1.1, groove_depth=0.015, groove_width=0.02, groove_pitch=0.04),
}


def get_terrain(name: str) -> Terrain:
    """Look up a terrain by name.

    :raises ValueError: for an unknown name
    """
    return TERRAINS[one_of("terrain", name, TERRAINS)]


def doormat_heights(terrain: Terrain, rows: int, columns: int) -> np.ndarray:
    """Heightfield samples (rows x columns, m) of a grooved mat: ridges at ``groove_depth``, crevices at 0."""
    pitch_cells = max(int(round(terrain.groove_pitch / terrain.cell_size)), 2)
    width_cells = min(max(int(round(terrain.groove_width / terrain.cell_size)), 1), pitch_cells - 1)
    in_groove_rows = (np.arange(rows) % pitch_cells) < width_cells
    in_groove_columns = (np.arange(columns) % pitch_cells) < width_cells
    grooves = in_groove_rows[:, None] | in_groove_columns[None, :]
    return np.where(grooves, 0.0, terrain.groove_depth)


#: The most heightfield samples a grooved terrain may have. PyBullet crashes the process building a larger one (a
#: segmentation fault, no Python error), and how large depends on what the process built before: far larger as its
#: first world than once it has built another, and this limit is below the smallest crash of the second kind that
#: ``python -m bench.heightfield_limit`` probes (its table is in the README's Benchmarks).
MAX_HEIGHTFIELD_SAMPLES = 3_000_000


def build_terrain(client, terrain: Terrain, center: tuple[float, float], extent: tuple[float, float]) -> list[int]:
    """Create ``terrain`` in a PyBullet world.

    :param client: a ``pybullet_utils.bullet_client.BulletClient``
    :param terrain: the surface to build
    :param center: centre of the area the robot can reach (m)
    :param extent: size of that area along x and y (m); grooves cover it, the floor is infinite
    :return: the body ids that make up the ground
    """
    client.setAdditionalSearchPath(pybullet_data.getDataPath())
    bodies = []
    if terrain.contact_stiffness is not None:
        floor = client.loadURDF("plane.urdf", [0.0, 0.0, -terrain.thickness])
        foam = client.loadURDF("plane.urdf", [0.0, 0.0, 0.0])
        client.changeDynamics(
            foam,
            -1,
            lateralFriction=terrain.lateral_friction,
            contactStiffness=terrain.contact_stiffness,
            contactDamping=terrain.contact_damping,
        )
        client.changeVisualShape(foam, -1, rgbaColor=[0.55, 0.65, 0.9, 1.0])
        client.changeDynamics(floor, -1, lateralFriction=terrain.lateral_friction)
        # The floor lies ``thickness`` below the foam's top: a foot meets it only once it has pushed through the foam.
        bodies += [foam, floor]
    else:
        floor = client.loadURDF("plane.urdf", [0.0, 0.0, 0.0])
        client.changeDynamics(floor, -1, lateralFriction=terrain.lateral_friction)
        bodies.append(floor)
    if terrain.groove_depth > 0:
        rows = int(np.ceil(extent[1] / terrain.cell_size)) + 1
        columns = int(np.ceil(extent[0] / terrain.cell_size)) + 1
        if rows * columns > MAX_HEIGHTFIELD_SAMPLES:
            raise ValueError(
                f"a grooved terrain over {extent[0]:g} x {extent[1]:g} m needs a heightfield of {rows * columns:,} samples "
                f"at {terrain.cell_size:g} m, more than the {MAX_HEIGHTFIELD_SAMPLES:,} PyBullet is known to build: "
                f"use a smaller workspace"
            )
        heights = doormat_heights(terrain, rows, columns)
        shape = client.createCollisionShape(
            client.GEOM_HEIGHTFIELD,
            meshScale=[terrain.cell_size, terrain.cell_size, 1.0],
            heightfieldData=heights.ravel().tolist(),
            numHeightfieldRows=columns,
            numHeightfieldColumns=rows,
        )
        # PyBullet centres a heightfield between its lowest and highest samples.
        mat = client.createMultiBody(0, shape, basePosition=[center[0], center[1], terrain.groove_depth / 2])
        client.changeDynamics(mat, -1, lateralFriction=terrain.lateral_friction)
        client.changeVisualShape(mat, -1, rgbaColor=[0.35, 0.25, 0.2, 1.0])
        bodies.append(mat)
    return bodies
