"""Learner speed: time per gradient step of SafeSAC beside stock SB3 SAC, same networks, same batch, same run.

Both learners get the Minitaur's spaces (120 observations, 8 actions), 256-256 ReLU networks, batch 256, Adam
3e-4, and a replay buffer of random transitions; each round times ``train(gradient_steps)`` of each, in
alternation so that drift on a noisy machine hits both alike. The budget at 50 Hz with 2 gradient steps per
control step is 10 ms per gradient step. ``--safety-critic head`` times SafeSAC with its safety critic as a head on
the reward critics' networks, ``--safety-net-arch 64 64`` with smaller separate safety networks.

Usage::

    python -m bench.learner_speed [--steps 200] [--rounds 5] [--batch-size 256] [--threads N] [--n-safety-critics 1]
                                  [--safety-critic {separate,head}] [--safety-net-arch 64 64]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

from sb3_safe import SafeSAC
from sb3_safe.common.threads import set_threads
from sb3_safe.safe_sac import SAFETY_CRITICS


class MinitaurShapedEnv(gym.Env):
    """Spaces of MinitaurReal-v0 without the physics: the benchmark times the learner only."""

    observation_space = spaces.Box(-10.0, 10.0, (120,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (8,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {"safety": 0.1}


def fill(model, n: int, rng: np.random.Generator) -> None:
    for _ in range(n):
        model.replay_buffer.add(
            rng.normal(size=(1, 120)).astype(np.float32),
            rng.normal(size=(1, 120)).astype(np.float32),
            rng.uniform(-1, 1, (1, 8)).astype(np.float32),
            rng.normal(size=1).astype(np.float32),
            np.array([rng.random() < 0.02]),
            [{"safety": float(rng.normal(0.1, 0.2))}],
        )


def ms_per_gradient_step(model, steps: int) -> float:
    start = time.perf_counter()
    model.train(gradient_steps=steps, batch_size=model.batch_size)
    return (time.perf_counter() - start) / steps * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200, help="gradient steps per round and learner")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--n-safety-critics", type=int, default=1)
    parser.add_argument("--safety-critic", choices=SAFETY_CRITICS, default="separate", help="SafeSAC's safety_critic")
    parser.add_argument("--safety-net-arch", type=int, nargs="+", help="separate safety networks' layers (default 256 256)")
    args = parser.parse_args()
    if args.threads:
        set_threads(args.threads)

    common = dict(batch_size=args.batch_size, buffer_size=20_000, learning_starts=0, seed=0)
    sac = SAC("MlpPolicy", MinitaurShapedEnv(), policy_kwargs=dict(net_arch=[256, 256]), **common)
    safety_critics = dict(
        net_arch=[256, 256],
        n_safety_critics=args.n_safety_critics,
        safety_critic=args.safety_critic,
        safety_net_arch=args.safety_net_arch,
    )
    safe = SafeSAC("MlpPolicy", MinitaurShapedEnv(), policy_kwargs=safety_critics, **common)
    for model in (sac, safe):
        model.set_logger(configure(None, []))  # train() records its losses; keep them quiet
        fill(model, 5_000, np.random.default_rng(0))
        model.train(gradient_steps=10, batch_size=args.batch_size)  # warm-up
    sac_ms, safe_ms = [], []
    for _ in range(args.rounds):
        sac_ms.append(ms_per_gradient_step(sac, args.steps))
        safe_ms.append(ms_per_gradient_step(safe, args.steps))
    sac_t, safe_t = float(np.median(sac_ms)), float(np.median(safe_ms))
    print(
        f"networks 256-256, batch {args.batch_size}, torch threads {th.get_num_threads()}, "
        f"{args.rounds} rounds x {args.steps} gradient steps, median"
    )
    print(f"stock SB3 SAC   : {sac_t:6.2f} ms per gradient step")
    critics = f"{args.n_safety_critics} safety critic{'s' if args.n_safety_critics > 1 else ''}, {args.safety_critic}"
    if args.safety_net_arch:
        critics += f" {'-'.join(map(str, args.safety_net_arch))}"
    print(f"SafeSAC ({critics}): {safe_t:6.2f} ms per gradient step")
    budget = f"2 steps per 50 Hz control step: {2 * safe_t:.1f} of 20 ms"
    print(f"SafeSAC / SAC   : {safe_t / sac_t:.3f}x (goal <= 1.05x); {budget}")


if __name__ == "__main__":
    main()
