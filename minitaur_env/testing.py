"""Simulation fixtures for tests and benchmarks: a scripted walker that needs no learned gait.

It moves the simulated torso in the current task's direction by teleporting it a little every control
step (``PyBulletBackend.set_torso_pose``), so the scheduler, the workspace checks and the human-effort
accounting can be exercised with known motion. Simulation only: the real robot has no such thing.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from minitaur_env.robot import CONTROL_PERIOD_S, NUM_MOTORS

_STAND = np.zeros(NUM_MOTORS, dtype=np.float32)


class ScriptedWalker:
    """Walks the current task: forward or backward at ``speed`` (m/s), turning at ``turn_rate`` (rad/s) for turn
    tasks, drifting ``drift`` (m/s, to the robot's left) and turning at ``yaw_drift`` (rad/s, to the left) while it
    walks, as a learned gait veers (``bench.trap_diagnosis``).

    :param turnaround_s: the time it takes to reverse from full speed one way to full speed the other, at a
        constant deceleration (0: at once). A learned gait at 1 m/s needs about 0.5 s (``bench.walking``), and
        covers ``speed * turnaround_s / 4`` m before it stops.
    :param turn_travel: the velocity (m/s; ahead, left in the robot's frame) it moves at while it turns, as learned
        turns travel: along a circle
    """

    def __init__(
        self,
        speed: float = 0.4,
        turn_rate: float = 1.0,
        drift: float = 0.0,
        turnaround_s: float = 0.0,
        yaw_drift: float = 0.0,
        turn_travel: tuple[float, float] = (0.0, 0.0),
    ):
        for name, value in dict(speed=speed, turn_rate=turn_rate, turnaround_s=turnaround_s).items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value!r}")
        for name, value in dict(drift=drift, yaw_drift=yaw_drift).items():
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        self.speed, self.turn_rate, self.drift, self.turnaround_s = speed, turn_rate, drift, turnaround_s
        self.yaw_drift = yaw_drift
        self.turn_travel = np.asarray(turn_travel, dtype=float)
        if self.turn_travel.shape != (2,) or not np.isfinite(self.turn_travel).all():
            raise ValueError(f"turn_travel must be a pair of finite numbers (m/s), got {turn_travel!r}")
        self.velocity = np.zeros(2)  # world frame, m/s

    def step(self, env: gym.Env):
        """One env step with the torso moved along the task.

        :return: the env's ``step`` result for a standing action
        """
        backend = env.unwrapped.backend
        state = backend.read_state()
        w1, _, w3 = env.unwrapped.task
        heading = np.array([np.cos(state.yaw), np.sin(state.yaw)])
        left = np.array([-heading[1], heading[0]])
        target = np.sign(w1) * self.speed * heading + (self.drift * left if w1 else 0.0)
        if w3 and not w1:
            target = target + self.turn_travel[0] * heading + self.turn_travel[1] * left
        if self.turnaround_s > 0:
            change, limit = target - self.velocity, 2 * self.speed / self.turnaround_s * CONTROL_PERIOD_S
            self.velocity = self.velocity + change * min(1.0, limit / max(np.linalg.norm(change), 1e-12))
        else:
            self.velocity = target
        yaw = state.yaw + CONTROL_PERIOD_S * (np.sign(w3) * self.turn_rate + (self.yaw_drift if w1 else 0.0))
        backend.set_torso_pose(tuple(state.position[:2] + CONTROL_PERIOD_S * self.velocity), yaw)
        return env.step(_STAND)


def run_scripted(env: gym.Env, steps: int, seed: int = 0, **walker) -> tuple[np.ndarray, list[str]]:
    """Drive ``env`` with a :class:`ScriptedWalker` (``walker`` its keyword arguments) for ``steps`` control
    steps, resetting after each episode. The walker keeps its momentum across resets, as a robot does.

    :return: the torso's path (steps x 2) and the task of every episode after the first
    """
    env.reset(seed=seed)
    walker = ScriptedWalker(**walker)
    path, tasks = [], []
    for _ in range(steps):
        _, _, terminated, truncated, info = walker.step(env)
        path.append((info["x"], info["y"]))
        if terminated or truncated:
            tasks.append(env.reset()[1]["task"])
    return np.array(path), tasks


def creep_from_a_side(
    env: gym.Env, episodes: int, yaw: float, start: tuple[float, float] = (0.0, -0.75), drift: float = -0.05
) -> list[dict]:
    """Drive ``env`` from ``start`` (by default 0.25 m inside the large workspace's -y side), facing ``yaw``, with an
    early gait that cannot walk yet: every task crabs to the robot's right at ``-drift`` m/s (``drift`` to its left),
    and the turns do not turn. A policy of a default run's first 10k steps moved the robot so, and left the workspace
    by a long side (the README's Autonomy section).

    :return: per episode, its reason for ending, where it ended (``x``, ``y``, ``yaw``) and the next reset's kind
    """
    env.reset(seed=0)
    env.unwrapped.backend.manual_reset(start, yaw)
    env.reset()
    walker, ended = ScriptedWalker(speed=0.0, turn_rate=0.0, drift=drift), []
    while len(ended) < episodes:
        _, _, terminated, truncated, info = walker.step(env)
        if terminated or truncated:
            reason = "fall" if terminated else info["truncation_reason"]
            reset_kind = env.reset()[1]["reset_kind"]
            ended.append(dict(end=reason, x=info["x"], y=info["y"], yaw=info["yaw"], reset_kind=reset_kind))
    return ended
