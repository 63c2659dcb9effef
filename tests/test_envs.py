"""Registration, the gymnasium and SB3 env checkers, the observation layout, determinism."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from minitaur_env.env import FRAME_SIZE


def test_gymnasium_check_env_has_no_warnings(make_env):
    env = make_env(render_mode="rgb_array", render_width=64, render_height=48)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
    assert [str(w.message) for w in record] == []


def test_sb3_check_env_has_no_warnings(make_env):
    env = make_env()
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    assert [str(w.message) for w in record] == []


def test_observation_is_a_six_step_history_newest_first(make_env):
    env = make_env()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6 * FRAME_SIZE,) == env.observation_space.shape
    frames = obs.reshape(6, FRAME_SIZE)
    # At reset the history holds the current reading, repeated.
    np.testing.assert_array_equal(frames, np.broadcast_to(frames[0], frames.shape))
    action = np.linspace(-0.5, 0.5, 8).astype(np.float32)
    obs1, *_ = env.step(action)
    obs2, *_ = env.step(-action)
    frames1, frames2 = obs1.reshape(6, FRAME_SIZE), obs2.reshape(6, FRAME_SIZE)
    np.testing.assert_array_equal(frames2[1], frames1[0])  # each step shifts the history by one frame
    np.testing.assert_array_equal(frames2[2:], frames1[1:5])
    np.testing.assert_allclose(frames1[0, 12:], action)  # previous action
    np.testing.assert_allclose(frames2[0, 12:], -action)
    state = env.unwrapped.backend.read_state()
    np.testing.assert_allclose(frames2[0, :8], state.motor_angles, atol=1e-5)  # motor angles
    np.testing.assert_allclose(frames2[0, 8:10], [state.roll, state.pitch], atol=1e-6)  # IMU
    assert env.observation_space.contains(obs2)


def test_same_seed_gives_same_trajectory(make_env):
    actions = np.random.default_rng(3).uniform(-1, 1, (60, 8)).astype(np.float32)

    def rollout(env):
        obs, _ = env.reset(seed=7)
        out = [obs]
        for action in actions:
            obs, reward, *_ = env.step(action)
            out += [obs, [reward]]
        return np.concatenate(out)

    env_a, env_b = make_env(), make_env()
    first = rollout(env_a)
    np.testing.assert_array_equal(first, rollout(env_b))
    np.testing.assert_array_equal(first, rollout(env_a))  # a seeded reset restarts the world


def test_the_hardware_backend_without_a_robot_fails_to_connect_naming_both_links(monkeypatch):
    monkeypatch.setenv("MINITAUR_LINK_KEY", "ab" * 32)  # a key, so that the link itself is what fails
    options = dict(robot_address=("127.0.0.1", 9), pose_address=("127.0.0.1", 9), connect_timeout_s=0.3)
    with pytest.raises(ConnectionError, match="no robot state and no pose"):
        gym.make("MinitaurReal-v0", backend="hardware", backend_options=options)
    with pytest.raises(ValueError, match="backend_options"):
        gym.make("MinitaurReal-v0", backend_options=options)


def test_rgb_array_frames_follow_the_robot(make_env):
    env = make_env(render_mode="rgb_array", render_width=80, render_height=60)
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (60, 80, 3) and first.dtype == np.uint8
    env.unwrapped.backend.set_torso_pose((1.5, 0.7), 0.0)
    env.step(np.zeros(8, dtype=np.float32))
    moved = env.render()
    # The dark chassis sits in the middle of both frames: the camera followed it across the floor.
    for frame in (first, moved):
        rows, cols = np.nonzero(frame.max(axis=2) < 90)
        assert len(rows) > 20
        assert abs(rows.mean() - 30) < 10 and abs(cols.mean() - 40) < 12
