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


def scripted_step(env: gym.Env, speed: float = 0.4, turn_rate: float = 1.0, drift: float = 0.0):
    """One env step with the torso moved along the task: forward or backward at ``speed`` (m/s), turning at
    ``turn_rate`` (rad/s) for turn tasks, and drifting ``drift`` (m/s, to the robot's left) while it walks.

    :return: the env's ``step`` result for a standing action
    """
    backend = env.unwrapped.backend
    state = backend.read_state()
    w1, _, w3 = env.unwrapped.task
    heading = np.array([np.cos(state.yaw), np.sin(state.yaw)])
    left = np.array([-heading[1], heading[0]])
    step = CONTROL_PERIOD_S * (np.sign(w1) * speed * heading + (drift * left if w1 else 0.0))
    backend.set_torso_pose(tuple(state.position[:2] + step), state.yaw + CONTROL_PERIOD_S * np.sign(w3) * turn_rate)
    return env.step(_STAND)


def run_scripted(env: gym.Env, steps: int, seed: int = 0, **walker) -> tuple[np.ndarray, list[str]]:
    """Drive ``env`` with the scripted walker for ``steps`` control steps, resetting after each episode.

    :return: the torso's path (steps x 2) and the task of every episode after the first
    """
    env.reset(seed=seed)
    path, tasks = [], []
    for _ in range(steps):
        _, _, terminated, truncated, info = scripted_step(env, **walker)
        path.append((info["x"], info["y"]))
        if terminated or truncated:
            tasks.append(env.reset()[1]["task"])
    return np.array(path), tasks
