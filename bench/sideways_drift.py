"""Sideways drift of a learned forward gait: train one forward policy, then walk it for one long episode.

The two-task scheduler (forward, backward) only corrects along the robot's heading; a gait that drifts
sideways leaves the workspace through a long side. This script measures the drift: it trains a
single forward policy (stock SB3 SAC or SafeSAC, 2 gradient steps per control step, leg-space actions)
in a workspace too large to leave, then runs one deterministic episode of ``--eval-s`` seconds and
prints the distance walked along the start heading and the drift across it.

Usage::

    python -m bench.sideways_drift [--algo sac] [--steps 15000] [--eval-s 10] [--seed 0] [--threads 1] [--reward-scale 1]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from stable_baselines3 import SAC

import minitaur_env  # noqa: F401
from minitaur_env.robot import CONTROL_PERIOD_S
from sb3_safe import SafeSAC
from sb3_safe.common.threads import set_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["sac", "safe_sac"], default="sac")
    parser.add_argument("--steps", type=int, default=15_000)
    parser.add_argument("--eval-s", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--reward-scale", type=float, default=1.0, help="the env's reward_scale")
    args = parser.parse_args()
    set_threads(args.threads)

    env = gym.make("MinitaurReal-v0", workspace=(1000.0, 1000.0), task="forward", reward_scale=args.reward_scale)
    algo = SAC if args.algo == "sac" else SafeSAC
    model = algo("MlpPolicy", env, gradient_steps=2, seed=args.seed, learning_starts=1000)
    start = time.perf_counter()
    model.learn(args.steps)
    train_s = time.perf_counter() - start

    eval_env = gym.make("MinitaurReal-v0", workspace=(1000.0, 1000.0), task="forward", episode_duration_s=args.eval_s)
    obs, info = eval_env.reset(seed=args.seed)
    x0, y0, yaw0 = info["x"], info["y"], info["yaw"]
    done, steps = False, 0
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = eval_env.step(action)
        done, steps = terminated or truncated, steps + 1
    walked_s = steps * CONTROL_PERIOD_S
    offset = np.array([info["x"] - x0, info["y"] - y0])
    along = offset @ [np.cos(yaw0), np.sin(yaw0)]
    across = offset @ [-np.sin(yaw0), np.cos(yaw0)]
    effort = env.unwrapped.human_effort
    print(
        f"{args.algo}, {args.steps} steps ({train_s / 60:.1f} min), seed {args.seed}, reward scale {args.reward_scale}; "
        f"falls in training {effort.falls}"
    )
    ending = "fell after" if terminated else "no fall in"
    print(
        f"deterministic episode of up to {args.eval_s:.0f} s: {ending} {walked_s:.1f} s; "
        f"{along:+.2f} m along the start heading ({along / walked_s:+.3f} m/s), {across:+.2f} m sideways, "
        f"heading change {np.rad2deg(info['yaw'] - yaw0):+.0f} deg"
    )


if __name__ == "__main__":
    main()
