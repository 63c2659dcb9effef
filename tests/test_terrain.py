"""The three terrains differ in their physics, measurably."""

import numpy as np
import pytest
from conftest import ZERO_ACTION

from minitaur_env.terrain import TERRAINS, doormat_heights, get_terrain


def stand(make_env, terrain, steps=50):
    env = make_env(terrain=terrain)
    env.reset(seed=0)
    for _ in range(steps):
        env.step(ZERO_ACTION)
    return env.unwrapped.backend


def test_feet_sink_into_the_mattress_but_not_into_the_floor(make_env):
    flat = stand(make_env, "flat").foot_contact_heights()
    mattress = stand(make_env, "mattress").foot_contact_heights()
    assert len(flat) and len(mattress)
    assert np.abs(flat).max() < 0.003  # rigid: contacts at the surface
    sink = -np.median(mattress)
    assert 0.005 < sink < TERRAINS["mattress"].thickness  # into the foam, not through it


def test_doormat_contacts_are_uneven(make_env):
    flat = stand(make_env, "flat").foot_contact_heights()
    doormat = stand(make_env, "doormat").foot_contact_heights()
    assert np.ptp(flat) < 0.003
    assert np.ptp(doormat) > 0.005  # some feet on the ridges, some in or on the edge of a crevice


def test_doormat_heightfield_has_grooves_of_the_stated_depth():
    mat = get_terrain("doormat")
    heights = doormat_heights(mat, 40, 40)
    assert set(np.unique(heights)) == {0.0, mat.groove_depth}
    assert mat.groove_depth == pytest.approx(0.015)
    assert 0.2 < (heights == 0).mean() < 0.9


def test_unknown_terrain_names_itself():
    with pytest.raises(ValueError, match="lava"):
        get_terrain("lava")


def test_a_doormat_too_large_for_pybullet_is_refused_with_a_clear_error(make_env):
    # 44 x 44 m of 1 cm cells: PyBullet would crash the process building it.
    with pytest.raises(ValueError, match=r"heightfield of 19,368,801 samples.*smaller workspace"):
        make_env(terrain="doormat", workspace=(40.0, 40.0))
    make_env(terrain="flat", workspace=(40.0, 40.0)).reset(seed=0)  # no heightfield: any size


def test_a_doormat_pybullet_crashes_on_once_it_has_built_a_world_is_refused_and_a_smaller_one_builds(make_env):
    make_env(terrain="flat").reset(seed=0)  # a world built before: PyBullet then crashed at 20 x 20 m
    with pytest.raises(ValueError, match=r"heightfield of 4,004,001 samples.*smaller workspace"):
        make_env(terrain="doormat", workspace=(16.0, 16.0))  # 20 x 20 m with the 2 m around it
    make_env(terrain="doormat", workspace=(8.0, 8.0)).reset(seed=0)  # 1.44M samples, well below the limit
