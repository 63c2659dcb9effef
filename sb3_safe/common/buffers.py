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


def signal_keys(safety_key: str | None, cost_key: str | None) -> tuple[str | None, str | None]:
    """The ``info`` keys of the safety signal: ``(safety_key, None)`` (``None``: ``"safety"``), or ``(None,
    cost_key)`` for a cost.

    :raises ValueError: if both are given, or one is not a non-empty string
    """
    if safety_key is not None and cost_key is not None:
        raise ValueError(f"give safety_key or cost_key, not both: got safety_key={safety_key!r}, cost_key={cost_key!r}")
    for name, key in (("safety_key", safety_key), ("cost_key", cost_key)):
        if key is not None and (not isinstance(key, str) or not key):
            raise ValueError(f"{name} must be a non-empty string, got {key!r}")
    return (safety_key or "safety", None) if cost_key is None else (None, cost_key)


class SafetyReplayBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` with a column for the safety signal ``f_s``, read from each step's ``info``.

    :param safety_key: the ``info`` key of the safety signal, positive where safe (``None``: ``"safety"``, which
        ``MinitaurReal-v0`` writes)
    :param cost_key: instead, the ``info`` key of a cost in the Safety-Gymnasium / OmniSafe convention (positive where
        unsafe, e.g. ``"cost"``): the stored safety signal is its negative, ``f_s = -cost``
    :param args: SB3's ``ReplayBuffer`` arguments (buffer size, spaces, device, ...)
    :param kwargs: SB3's ``ReplayBuffer`` keyword arguments
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *args,
        safety_key: str | None = None,
        cost_key: str | None = None,
        **kwargs,
    ):
        super().__init__(buffer_size, observation_space, action_space, *args, **kwargs)
        self.safety_key, self.cost_key = signal_keys(safety_key, cost_key)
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
        cost_key = getattr(self, "cost_key", None)  # (a buffer saved before the option has none)
        key = self.safety_key if cost_key is None else cost_key
        if key not in info:
            what = "safety signal" if cost_key is None else "cost"
            raise KeyError(
                f"the env's info has no {what} {key!r} (keys: {sorted(info)}); "
                "SafeSAC needs one every step: set safety_key (or cost_key) to the env's key"
            )
        value = float(info[key])
        if not np.isfinite(value):
            raise ValueError(
                f"the {'safety signal' if cost_key is None else 'cost'} info[{key!r}] must be finite, got {value}"
            )
        return value if cost_key is None else -value  # a cost is positive where unsafe: f_s = -cost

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
