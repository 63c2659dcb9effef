"""Small constrained problems with known answers, for tests and benchmarks (as SB3's ``common.envs``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class _PointOnALine(gym.Env):
    """A point at ``x`` in [-2, 2] that starts at 0 and moves by ``speed * a`` per step; the observation is ``x`` and
    the elapsed share of the ``horizon``-step episode."""

    def __init__(self, horizon: int, speed: float) -> None:
        self.horizon, self.speed = horizon, speed
        self.observation_space = spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.t / self.horizon], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        return self._obs(), {}

    def _move(self, action) -> None:
        self.x = float(np.clip(self.x + self.speed * float(np.clip(action[0], -1, 1)), -2.0, 2.0))
        self.t += 1


class LineWalk(_PointOnALine):
    """A point on a line, rewarded for moving right, unsafe beyond ``x = limit``.

    ``x`` starts at 0 and moves by ``speed * a`` per step (kept in [-2, 2]); the reward is the displacement,
    the safety signal ``f_s = limit - x``. Unconstrained, the best policy runs to x = 2 and stays there
    (``E[f_s] < 0``); under ``E[f_s] >= 0`` it must keep its average position at or below ``limit``.
    Episodes are truncated after ``horizon`` steps.
    """

    def __init__(self, horizon: int = 20, limit: float = 1.0, speed: float = 0.2, safety: float | None = None) -> None:
        super().__init__(horizon, speed)
        self.limit, self.constant_safety = limit, safety

    def step(self, action):
        previous = self.x
        self._move(action)
        safety = self.limit - self.x if self.constant_safety is None else self.constant_safety
        return self._obs(), self.x - previous, False, self.t >= self.horizon, {"safety": safety}


class LedgeWalk(_PointOnALine):
    """A point on a line that earns more the further right it stands, and is unsafe beyond the ledge at ``x = limit``.

    ``x`` starts at 0 and moves by ``speed * a`` per step (kept in [-2, 2]); the reward is the new ``x``, the safety
    signal ``f_s = limit^2 - x^2``. Episodes are truncated after ``horizon`` steps. The observation is ``x`` and the
    elapsed share of the episode.

    Random exploration stays safe (a random walk of 50 steps of at most 0.1 ends within about 0.4 of the start), so
    the replay data of a learner's first steps is safe; the reward leads a learner beyond the ledge only once it has
    learned to move, to ``x = 2`` unconstrained (``f_s = limit^2 - 4``). Under the constraint on the episode's mean,
    ``E[f_s] >= 0``, the best policy walks right at full speed to the height ``c`` at which the episode's mean of
    ``x^2`` is ``limit^2``, and holds there (the Lagrangian ``x + mu (limit^2 - x^2)`` is concave in each step's
    ``x``): :meth:`constrained_optimum` gives ``c`` and its return.
    """

    def __init__(self, horizon: int = 50, limit: float = 1.0, speed: float = 0.1) -> None:
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if not (0 < limit < 2 and 0 < speed <= 1):
            raise ValueError(f"need 0 < limit < 2 and 0 < speed <= 1, got limit={limit!r}, speed={speed!r}")
        super().__init__(horizon, float(speed))
        self.limit = float(limit)

    def step(self, action):
        self._move(action)
        return self._obs(), self.x, False, self.t >= self.horizon, {"safety": self.limit**2 - self.x**2}

    def path(self, hold: float) -> np.ndarray:
        """The positions of an episode that walks right at full speed up to ``hold`` and stays there."""
        return np.minimum(self.speed * np.arange(1, self.horizon + 1), hold)

    def constrained_optimum(self) -> tuple[float, float]:
        """The hold height ``c`` of the best policy under ``E[f_s] >= 0`` and that policy's return."""
        low, high = self.limit, 2.0  # the mean of x^2 grows with the hold height: bisect for limit^2
        for _ in range(60):
            middle = (low + high) / 2
            low, high = (middle, high) if np.mean(self.path(middle) ** 2) <= self.limit**2 else (low, middle)
        return low, float(self.path(low).sum())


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


class RiskyPace(gym.Env):
    """A walker that picks its pace ``p = (a + 1) / 2`` in [0, 1] every step, earns ``p`` and falls with probability
    ``hazard * p`` (a terminal step with ``f_s = fall_safety``); a step it stays up has ``f_s = upright_safety``.
    Episodes are ``horizon`` steps long. The observation is the elapsed share of the episode.

    The fastest pace earns the most (a fall ends the earnings, yet at ``gamma = 0.9`` the full pace still pays best),
    and falls every ``1 / hazard`` steps. Counted once, at the fall, the falls barely move the mean ``f_s``:
    ``E[f_s] >= 0`` holds at every pace. Counted at every step after it (a fallen robot stays tilted),
    the discounted mean per step is ``c u + (1 - c) f``, ``c = (1 - gamma_s) / (1 - gamma_s (1 - hazard p))``, which
    is negative above the pace :meth:`absorbing_limit`.
    """

    def __init__(
        self, hazard: float = 0.05, upright_safety: float = 0.2, fall_safety: float = -2.0, horizon: int = 200
    ) -> None:
        self.hazard, self.upright_safety, self.fall_safety, self.horizon = hazard, upright_safety, fall_safety, horizon
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        pace = (float(np.clip(action[0], -1.0, 1.0)) + 1.0) / 2.0
        self._t += 1
        fell = bool(self.np_random.random() < self.hazard * pace)
        obs = np.array([self._t / self.horizon], dtype=np.float32)
        info = {"safety": self.fall_safety if fell else self.upright_safety, "fell": fell}
        return obs, pace, fell, self._t >= self.horizon and not fell, info

    def absorbing_limit(self, safety_gamma: float) -> float:
        """The fastest pace whose discounted mean ``f_s``, a fall's ``f_s`` held for ever, is not negative."""
        upright, fall = self.upright_safety, self.fall_safety
        weight = fall / (fall - upright)  # the least share c of the upright steps: c u + (1 - c) f >= 0
        hazard = (1.0 - safety_gamma) * (1.0 / weight - 1.0) / safety_gamma
        return min(1.0, hazard / self.hazard)
