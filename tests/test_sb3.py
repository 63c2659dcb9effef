"""The env drives stock Stable-Baselines3 learners as they are."""

import gymnasium as gym
import numpy as np
from stable_baselines3 import SAC


def test_sac_learns_a_few_steps_and_stores_time_limits_as_timeouts():
    env = gym.make("MinitaurReal-v0", episode_duration_s=0.5)
    model = SAC("MlpPolicy", env, learning_starts=40, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0)
    model.learn(120)
    buffer = model.replay_buffer
    assert buffer.pos == 120
    # Every 25th transition ends an episode by the time limit: a truncation, so SAC bootstraps through it.
    ends = np.flatnonzero(buffer.dones[:120, 0])
    np.testing.assert_array_equal(ends, np.arange(24, 120, 25))
    assert np.all(buffer.timeouts[ends, 0] == 1)
    env.close()
