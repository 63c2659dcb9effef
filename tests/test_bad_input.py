"""Bad actions never reach a motor; bad knobs raise ValueError naming the value."""

import gymnasium as gym
import numpy as np
import pytest

from minitaur_env.backends.base import MotorLimits, check_motor_targets
from minitaur_env.env import MinitaurRealEnv


@pytest.mark.parametrize(
    "action",
    [np.full(8, np.nan), np.r_[np.zeros(7), np.inf], np.zeros(7), np.zeros((2, 8)), np.zeros(9)],
    ids=["nan", "inf", "short", "2d", "long"],
)
def test_bad_actions_raise_and_nothing_reaches_the_motors(make_env, action):
    env = make_env()
    env.reset(seed=0)
    backend = env.unwrapped.backend
    held, time = backend.motor_targets, backend.read_state().time
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    np.testing.assert_array_equal(backend.motor_targets, held)
    assert backend.read_state().time == time  # no time passed either


def test_out_of_range_actions_are_clipped(make_env):
    env = make_env()
    env.reset(seed=0)
    obs, *_ = env.step(np.array([5.0, -5.0, 0.5, 0, 0, 0, 0, -2.0]))
    np.testing.assert_allclose(obs[12:20], [1.0, -1.0, 0.5, 0, 0, 0, 0, -1.0])
    low, high = env.unwrapped.backend.motor_limits.low, env.unwrapped.backend.motor_limits.high
    assert np.all(env.unwrapped.backend.motor_targets >= low) and np.all(env.unwrapped.backend.motor_targets <= high)


@pytest.mark.parametrize("targets", [np.full(8, np.nan), np.full(8, 10.0), np.zeros(3)])
def test_backend_refuses_unsafe_motor_targets(targets):
    with pytest.raises(ValueError, match="motor targets"):
        check_motor_targets(targets, MotorLimits())


@pytest.mark.parametrize(
    "kwargs, named",
    [
        (dict(terrain="ice"), "ice"),
        (dict(task="sideways"), "sideways"),
        (dict(task=[0.0, 0.0, 0.0]), "task vector"),
        (dict(workspace=(0.0, 2.0)), "0.0"),
        (dict(workspace=(5.0, -1.0)), "-1.0"),
        (dict(workspace=(5.0,)), "workspace"),
        (dict(episode_duration_s=0), "episode_duration_s"),
        (dict(boundary_margin=1.5), "1.5"),
        (dict(backend="ros"), "ros"),
        (dict(fall_tilt=0.1), "0.1"),
        (dict(kp=-1.0), "kp"),
        (dict(substeps=0), "substeps"),
        (dict(swing_range=2.0), "swing_range"),
        (dict(reward_scale=0.0), "reward_scale"),
        (dict(drift_weight=-1.0), "drift_weight"),
        (dict(history_length=0), "history_length"),
    ],
)
def test_bad_knobs_raise_value_error_naming_the_value(kwargs, named):
    with pytest.raises(ValueError, match=named):
        gym.make("MinitaurReal-v0", **kwargs)


def test_unsupported_render_mode_names_itself():
    # Directly: gym.make would warn first, or wrap "human" in its HumanRendering wrapper.
    with pytest.raises(ValueError, match="ansi"):
        MinitaurRealEnv(render_mode="ansi")


def test_step_before_reset_is_an_error(make_env):
    env = make_env()
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(8))
