"""How fast a turn task learns to turn, with the env's reward and with a cost on all of the turn's displacement.

The env charges its drift cost (``drift_weight``) only across a walking direction, nothing for a turn task.
It used to charge a turn for all of its torso's displacement. This benchmark shows why that changed. It trains one
SafeSAC (2 gradient steps per control step, 256-256 networks, the training script's ``reward_scale`` and
``drift_weight``) on the single task ``left`` in an open floor for ``--steps`` control steps. It does this once per
``--displacement-cost`` (0: the env's reward; 1: the old charge, added back by a wrapper), then walks the
deterministic policy for one 5 s episode. It prints the yaw rate (rad/s, positive to the left), how far the
torso moved, whether it fell, and the falls in training. ``--jobs 2`` runs the settings side by side.

Usage::

    python -m bench.turn_learning [--steps 10000] [--seed 0] [--displacement-cost 0 1] [--jobs 2]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from minitaur_env.robot import CONTROL_PERIOD_S
from sb3_safe import SafeSAC
from sb3_safe.common.threads import set_threads
from train.train import TrainConfig

TRAINING = TrainConfig()  # the training script's defaults: reward scale and drift weight


class DisplacementCost(gym.Wrapper):
    """Subtracts ``reward_scale * weight`` per metre the torso moved in the step: the turn's old drift cost."""

    def __init__(self, env: gym.Env, weight: float) -> None:
        super().__init__(env)
        self.weight = weight

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        moved = np.hypot(info["forward_velocity"], info["lateral_velocity"]) * CONTROL_PERIOD_S  # the step's displacement
        return obs, reward - TRAINING.reward_scale * self.weight * moved, terminated, truncated, info


def make_turn_env() -> gym.Env:
    open_floor = (100.0, 100.0)
    return gym.make(
        "MinitaurReal-v0",
        task="left",
        reward_scale=TRAINING.reward_scale,
        drift_weight=TRAINING.drift_weight,
        workspace=open_floor,
    )


def train_and_walk(cost: float, steps: int, seed: int) -> str:
    set_threads(1)
    started = time.perf_counter()
    env = DisplacementCost(make_turn_env(), cost)
    model = SafeSAC("MlpPolicy", env, gradient_steps=2, learning_starts=1000, buffer_size=steps, seed=seed)
    model.learn(steps)
    evaluation = make_turn_env()
    obs, info = evaluation.reset(seed=seed)
    yaws, start, done, walked, fell = [info["yaw"]], np.array([info["x"], info["y"]]), False, 0, False
    while not done:
        obs, _, fell, truncated, info = evaluation.step(model.predict(obs, deterministic=True)[0])
        yaws.append(info["yaw"])
        walked, done = walked + 1, fell or truncated
    yaw_rate = (np.unwrap(yaws)[-1] - yaws[0]) / (walked * CONTROL_PERIOD_S)
    moved = np.linalg.norm(np.array([info["x"], info["y"]]) - start)
    return (
        f"displacement cost {cost:g}: {yaw_rate:+.3f} rad/s over {walked} steps, moved {moved:.2f} m, fell {fell}; "
        f"{env.unwrapped.human_effort.falls} falls in training; {(time.perf_counter() - started) / 60:.1f} min"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--displacement-cost", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(train_and_walk, cost, args.steps, args.seed) for cost in args.displacement_cost]
        for future in futures:
            print(future.result(), flush=True)


if __name__ == "__main__":
    main()
