import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.logger import KVWriter

import minitaur_env  # noqa: F401  (registers the env)

ZERO_ACTION = np.zeros(8, dtype=np.float32)


@pytest.fixture
def make_env():
    """Make ``MinitaurReal-v0`` envs with the given knobs and close them after the test."""
    envs = []

    def _make(**kwargs):
        env = gym.make("MinitaurReal-v0", **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


def run_until_done(env, action=ZERO_ACTION, max_steps=10_000):
    """Step a constant action until the episode ends; return the last step's results and the step count."""
    for steps in range(1, max_steps + 1):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return obs, reward, terminated, truncated, info, steps
    raise AssertionError(f"episode did not end within {max_steps} steps")


def tip_over(env, force=(0.0, 120.0, 0.0), push_steps=10):
    """Push the torso sideways until the episode terminates; return the final info."""
    backend = env.unwrapped.backend
    for step in range(200):
        if step < push_steps:
            backend.push(force)
        _, _, terminated, truncated, info = env.step(ZERO_ACTION)
        assert not truncated
        if terminated:
            return info
    raise AssertionError("the push did not tip the robot over")


class MemoryWriter(KVWriter):
    """An SB3 logger output that keeps every dumped row."""

    def __init__(self):
        self.rows = []

    def write(self, key_values, key_excluded, step=0):
        self.rows.append(dict(key_values))


def greedy_action(model) -> float:
    """A bandit model's deterministic action."""
    return float(model.predict(np.zeros(1, np.float32), deterministic=True)[0][0])
