"""Wrappers that let stock SB3 learners see the safety signal: the paper's fixed-penalty baselines."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class SafetyPenaltyWrapper(gym.Wrapper):
    """Adds a fixed multiple of the safety signal to the reward: ``r + w f_s``.

    The paper's baselines (stock SAC, TD3 and PPO) train on this reward with ``w`` in {0, 1, 100}.
    ``info["reward_safety"]`` holds the added term.

    :param env: an env whose ``info`` carries the safety signal
    :param weight: the weight ``w`` (non-negative: a negative weight would reward tilting)
    :param safety_key: the ``info`` key of the safety signal
    """

    def __init__(self, env: gym.Env, weight: float, safety_key: str = "safety") -> None:
        super().__init__(env)
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"weight must be a finite non-negative number, got {weight!r}")
        self.weight = float(weight)
        self.safety_key = safety_key

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.safety_key not in info:
            raise KeyError(f"the env's info has no safety signal {self.safety_key!r} (keys: {sorted(info)})")
        penalty = self.weight * float(info[self.safety_key])
        info["reward_safety"] = penalty
        return obs, float(reward) + penalty, terminated, truncated, info
