"""Small constrained problems with known answers, for tests and benchmarks (as SB3's ``common.envs``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class LineWalk(gym.Env):
    """A point on a line, rewarded for moving right, unsafe beyond ``x = limit``.

    ``x`` starts at 0 and moves by ``speed * a`` per step (kept in [-2, 2]); the reward is the displacement,
    the safety signal ``f_s = limit - x``. Unconstrained, the best policy runs to x = 2 and stays there
    (``E[f_s] < 0``); under ``E[f_s] >= 0`` it must keep its average position at or below ``limit``.
    Episodes are truncated after ``horizon`` steps.
    """

    def __init__(self, horizon: int = 20, limit: float = 1.0, speed: float = 0.2, safety: float | None = None) -> None:
        self.speed = speed
        self.horizon, self.limit, self.constant_safety = horizon, limit, safety
        self.observation_space = spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.t / self.horizon], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        return self._obs(), {}

    def step(self, action):
        previous = self.x
        self.x = float(np.clip(self.x + self.speed * float(np.clip(action[0], -1, 1)), -2.0, 2.0))
        self.t += 1
        safety = self.limit - self.x if self.constant_safety is None else self.constant_safety
        return self._obs(), self.x - previous, False, self.t >= self.horizon, {"safety": safety}


class UnsafeBandit(gym.Env):
    """One-step episodes: reward ``a``, safety ``f_s = limit^2 - a^2``.

    Unconstrained, the best action is ``a = 1`` (``f_s = limit^2 - 1 < 0``). The Lagrangian
    ``a + lambda (limit^2 - a^2)`` peaks at ``a = 1 / (2 lambda)``, so the constrained optimum ``a = limit``
    has ``lambda* = 1 / (2 limit)``, and ``f_s = 0`` there. ``safety`` fixes ``f_s`` to a constant instead.
    """

    def __init__(self, limit: float = 0.5, safety: float | None = None) -> None:
        self.limit, self.constant_safety = limit, safety
        self.observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        a = float(np.clip(action[0], -1.0, 1.0))
        safety = self.limit**2 - a**2 if self.constant_safety is None else self.constant_safety
        return np.zeros(1, dtype=np.float32), a, True, False, {"safety": safety}
