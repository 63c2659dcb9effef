"""A replay buffer that also stores the safety signal f_s of every transition."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


class SafetyReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` plus the safety signal of each transition."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    safeties: th.Tensor
    discounts: th.Tensor | None = None


class SafetyReplayBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` with a column for the safety signal ``f_s``, read from each step's ``info``.

    :param safety_key: the ``info`` key of the safety signal (``MinitaurReal-v0`` writes ``"safety"``)
    :param args: SB3's ``ReplayBuffer`` arguments (buffer size, spaces, device, ...)
    :param kwargs: SB3's ``ReplayBuffer`` keyword arguments
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *args,
        safety_key: str = "safety",
        **kwargs,
    ):
        super().__init__(buffer_size, observation_space, action_space, *args, **kwargs)
        if not isinstance(safety_key, str) or not safety_key:
            raise ValueError(f"safety_key must be a non-empty string, got {safety_key!r}")
        self.safety_key = safety_key
        self.safeties = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # Read and check f_s before anything is written, so a bad step leaves the buffer as it was.
        safety = np.array([self._safety(info) for info in infos], dtype=np.float32)
        self.safeties[self.pos] = safety
        super().add(obs, next_obs, action, reward, done, infos)

    def _safety(self, info: dict[str, Any]) -> float:
        if self.safety_key not in info:
            raise KeyError(
                f"the env's info has no safety signal {self.safety_key!r} (keys: {sorted(info)}); "
                "SafeSAC needs one every step: set safety_key to the env's key"
            )
        value = float(info[self.safety_key])
        if not np.isfinite(value):
            raise ValueError(f"the safety signal info[{self.safety_key!r}] must be finite, got {value}")
        return value

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> SafetyReplayBufferSamples:
        # The parent draws one env index per sample from numpy's global generator as its first act; replay that
        # draw so the safety column is read at the same (step, env) entries as the rest of the transition.
        rng_state = np.random.get_state()
        samples = super()._get_samples(batch_inds, env)
        if self.n_envs == 1:
            env_indices = np.zeros(len(batch_inds), dtype=int)
        else:
            after = np.random.get_state()
            np.random.set_state(rng_state)
            env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
            np.random.set_state(after)
        safeties = self.to_torch(self.safeties[batch_inds, env_indices].reshape(-1, 1))
        return SafetyReplayBufferSamples(*samples[:5], safeties, samples.discounts)
