"""Registration, the gymnasium and SB3 env checkers, the observation layout, determinism."""

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from minitaur_env.env import BAND_COLOUR, BOUNDARY_COLOUR, FRAME_SIZE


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


def test_making_an_env_writes_nothing_to_stdout(make_env, capfd):
    make_env().reset(seed=0)
    make_env().reset(seed=1)
    assert capfd.readouterr().out == ""  # PyBullet's C code writes "argv[0]=" at every connection, unless silenced
    print("stdout works after it")
    assert capfd.readouterr().out == "stdout works after it\n"


@pytest.mark.parametrize("copy_with", [pickle.dumps, copy.deepcopy])
def test_pickling_or_copying_an_env_raises_a_clear_error_and_leaves_it_working(make_env, copy_with):
    env = make_env()
    env.reset(seed=0)
    with pytest.raises(TypeError, match="cannot be pickled or deep-copied.*gymnasium.make"):
        copy_with(env)
    env.step(np.zeros(8, dtype=np.float32))  # the env itself is untouched


def test_the_spec_declares_the_envs_own_time_limit_as_its_horizon(make_env):
    env = make_env(episode_duration_s=0.4)
    assert env.spec.max_episode_steps == 20 and make_env().spec.max_episode_steps == 250
    assert "TimeLimit" not in str(env)  # the env keeps its own time limit (its truncations are effort)
    timed = gym.wrappers.TimeAwareObservation(env)  # reads spec.max_episode_steps
    obs, _ = timed.reset(seed=0)
    for step in range(1, 100):
        obs, _, terminated, truncated, info = timed.step(np.zeros(8, dtype=np.float32))
        if terminated or truncated:
            break
    assert truncated and step == 20 and obs[-1] == 20 and info["truncation_reason"] == "time_limit"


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
    with pytest.raises(ConnectionError, match="no answer at all from the robot .*; no answer at all from the motion capture"):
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


def test_a_rendered_frame_shows_the_workspace_boundary_and_its_band(make_env):
    def pixels(frame, colour):
        return int(np.all(frame == colour, axis=2).sum())

    small = make_env(workspace="small", render_mode="rgb_array", render_width=160, render_height=120)
    small.reset(seed=0)
    frame = small.render()
    assert pixels(frame, BOUNDARY_COLOUR) > 100 and pixels(frame, BAND_COLOUR) > 50
    huge = make_env(workspace=(100.0, 100.0), render_mode="rgb_array", render_width=160, render_height=120)
    huge.reset(seed=0)
    assert pixels(huge.render(), BOUNDARY_COLOUR) == 0  # 50 m away: out of the camera's view


# --- Effort accounting when a lost link interrupts a reset (the hardware backend's case, played in sim) -----------


def lose_the_link_once(backend, method: str, after_calls: int = 0, armed_by: str | None = None) -> None:
    """Make ``backend.method`` raise ``LinkLost`` once, at its call number ``after_calls + 1`` counted from the return
    of ``backend.armed_by`` (from now if ``None``); every other call runs as it is. The backend's operator restores
    a link in 2 s."""
    from minitaur_env.backends.hardware import LinkLost

    original, calls, armed = getattr(backend, method), [0], [armed_by is None]

    def flaky(*args, **kwargs):
        if armed[0]:
            calls[0] += 1
            if calls[0] == after_calls + 1:
                if method == "manual_reset":  # the person did it; the loss comes after (the next command)
                    original(*args, **kwargs)
                raise LinkLost("stale_state", "robot state 0.3 s old")
        return original(*args, **kwargs)

    setattr(backend, method, flaky)
    if armed_by is not None:
        arming = getattr(backend, armed_by)

        def arm(*args, **kwargs):
            result = arming(*args, **kwargs)
            armed[0] = True
            return result

        setattr(backend, armed_by, arm)
    backend.restore_link = lambda lost: 2.0


def effort_delta(env, before: dict) -> dict:
    after = env.unwrapped.human_effort.as_dict()
    return {name: after[name] - before[name] for name in before}


@pytest.mark.parametrize(
    ("method", "armed_by", "stand_ups"),
    [
        ("read_state", "stand_up", 1),  # after the stand-up, at the workspace check: the retry finds the robot upright
        ("advance", None, 2),  # in the middle of the stand-up: that run counts, and the one the retry makes
    ],
)
def test_a_stand_up_interrupted_by_a_lost_link_is_counted_once_with_its_time(make_env, method, armed_by, stand_ups):
    from conftest import tip_over

    env = make_env()
    env.reset(seed=0)
    tip_over(env)
    before = env.unwrapped.human_effort.as_dict()
    lose_the_link_once(env.unwrapped.backend, method, after_calls=0 if armed_by else 20, armed_by=armed_by)
    _, info = env.reset()
    delta = effort_delta(env, before)
    assert delta["link_losses"] == 1 and info["link_restores"] == 1 and delta["link_restore_time_s"] == 2.0
    assert delta["stand_ups"] == stand_ups and info["reset_kind"] == "stand_up"
    assert delta["stand_up_time_s"] > 0 and delta["manual_resets"] == 0
    # Every second the effort counters took is in the reset's own account, and nothing else.
    assert info["reset_time_s"] == pytest.approx(delta["reset_time_s"]) == pytest.approx(delta["stand_up_time_s"] + 2.0)


def test_a_manual_reset_followed_by_a_lost_link_is_counted_once_with_its_time(make_env):
    env = make_env()
    env.reset(seed=0)
    env.unwrapped.backend.set_torso_pose((10.0, 0.0), 0.0)  # outside the 5 x 2 m workspace
    before = env.unwrapped.human_effort.as_dict()
    lose_the_link_once(env.unwrapped.backend, "manual_reset")
    _, info = env.reset()
    delta = effort_delta(env, before)
    # Interrupted, the reset's time is the wall clock's up to the loss (a real robot's, as the hardware backend
    # charges it): not the sim's charge, but there, and once.
    assert delta["manual_resets_out_of_workspace"] == 1 and delta["manual_reset_time_s"] > 0
    assert info["reset_kind"] == "manual_reset_out_of_workspace" and delta["link_losses"] == 1
    assert info["reset_time_s"] == pytest.approx(delta["reset_time_s"]) == pytest.approx(delta["manual_reset_time_s"] + 2.0)
