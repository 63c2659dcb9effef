"""Demo of the simulated Minitaur: a standing policy and a random policy, with speeds and human-effort counters.

Usage::

    python -m train.demo [--episodes 3] [--terrain flat] [--task forward] [--seed 0] [--episode-duration-s 5]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from minitaur_env.terrain import TERRAINS


@dataclass
class Args:
    episodes: int = 3
    terrain: str = "flat"
    task: str = "forward"
    seed: int = 0
    episode_duration_s: float = 5.0


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=Args.episodes, help="episodes per policy")
    parser.add_argument("--terrain", choices=sorted(TERRAINS), default=Args.terrain)
    parser.add_argument("--task", default=Args.task, help="forward, backward, left or right")
    parser.add_argument("--seed", type=int, default=Args.seed)
    parser.add_argument("--episode-duration-s", type=float, default=Args.episode_duration_s)
    return Args(**vars(parser.parse_args()))


def run_policy(env: gym.Env, policy, episodes: int) -> list[dict[str, float]]:
    """Run ``policy(obs) -> action`` for ``episodes`` episodes; one summary row per episode."""
    rows = []
    obs, info = env.reset()
    for _ in range(episodes):
        start_kind, steps, ret, forward, yaw_rate = info["reset_kind"], 0, 0.0, [], []
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            steps, ret = steps + 1, ret + reward
            forward.append(info["forward_velocity"])
            yaw_rate.append(info["yaw_rate"])
            done = terminated or truncated
        rows.append(
            dict(
                started_by=start_kind,
                steps=steps,
                ret=ret,
                forward_m_s=float(np.mean(forward)),
                yaw_rad_s=float(np.mean(yaw_rate)),
                ended_by="fall" if terminated else info["truncation_reason"],
            )
        )
        obs, info = env.reset()
    return rows


def main(args: Args) -> None:
    env = gym.make("MinitaurReal-v0", terrain=args.terrain, task=args.task, episode_duration_s=args.episode_duration_s)
    env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    policies = {"standing": lambda obs: np.zeros(8, dtype=np.float32), "random": lambda obs: env.action_space.sample()}
    print(f"MinitaurReal-v0: terrain={args.terrain} task={args.task} episodes={args.episodes} per policy")
    for name, policy in policies.items():
        for i, row in enumerate(run_policy(env, policy, args.episodes)):
            print(
                f"  {name:8s} episode {i}: {row['steps']:4d} steps, return {row['ret']:+.3f}, "
                f"speed {row['forward_m_s']:+.3f} m/s, turn {row['yaw_rad_s']:+.3f} rad/s, "
                f"started by {row['started_by']}, ended by {row['ended_by']}"
            )
    effort = env.unwrapped.human_effort
    print(
        f"human effort: falls {effort.falls}, stand-ups {effort.stand_ups} ({effort.stand_up_failures} failed), "
        f"manual resets {effort.manual_resets} (out of workspace {effort.manual_resets_out_of_workspace}, "
        f"stuck {effort.manual_resets_stuck}), time spent resetting {effort.reset_time_s:.1f} s"
    )
    env.close()


if __name__ == "__main__":
    main(parse_args())
