"""The scripted trot that walks a halted robot back in from the edge (``minitaur_env.trot``)."""

import numpy as np
import pytest
from conftest import ZERO_ACTION

from minitaur_env.actions import STANDING_EXTENSION, leg_pose_targets
from minitaur_env.trot import TROT_RAMP_S, trot, trot_targets


def _standing_backend(make_env):
    env = make_env(workspace=(10.0, 10.0))
    env.reset(seed=0)
    for _ in range(25):  # at rest on its feet
        env.step(ZERO_ACTION)
    return env.unwrapped.backend


@pytest.mark.parametrize("direction", [1, -1])
def test_the_trot_walks_straight_along_the_heading_either_way(make_env, direction):
    backend = _standing_backend(make_env)
    start = backend.read_state()
    heading = np.array([np.cos(start.yaw), np.sin(start.yaw)])
    end = trot(backend, direction, 4.0, lambda state: True)
    moved = end.position[:2] - start.position[:2]
    along, across = direction * float(moved @ heading), float(heading[0] * moved[1] - heading[1] * moved[0])
    assert along > 0.3 and abs(across) < 0.05  # the way it was sent, and straight
    assert abs(end.yaw - start.yaw) < np.radians(5.0)
    assert abs(end.roll) < 0.2 and abs(end.pitch) < 0.2
    assert np.allclose(backend.motor_targets, leg_pose_targets(0.0, STANDING_EXTENSION))  # it ends standing


def test_the_trot_stops_once_told_and_ramps_down_from_where_it_got(make_env):
    backend = _standing_backend(make_env)
    start, seen = backend.read_state(), []

    def keep_going(state):
        seen.append(state.time)
        return len(seen) <= 10

    end = trot(backend, 1, 4.0, keep_going)
    ramp_steps = round(TROT_RAMP_S / backend.control_period_s)
    assert len(seen) == 11  # asked before each of its 10 steps, and once more
    assert end.time - start.time == pytest.approx((10 + ramp_steps) * backend.control_period_s)
    assert np.allclose(trot_targets(0.3, 1, amplitude=0.0), leg_pose_targets(0.0, STANDING_EXTENSION))


def test_the_trot_takes_only_a_direction_of_one_or_minus_one(make_env):
    backend = _standing_backend(make_env)
    with pytest.raises(ValueError, match="direction must be 1 or -1, got 0"):
        trot(backend, 0, 1.0, lambda state: True)
