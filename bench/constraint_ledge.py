"""SafeSAC's lambda against stock SAC where learning, not exploration, leads into the unsafe region.

``LedgeWalk`` (``sb3_safe.common.envs``): a point earns its position ``x`` every step and is unsafe beyond the
ledge, ``f_s = 1 - x^2``. Random exploration stays near the start, safe, so the replay data of the first steps is
safe; the reward leads a learner past the ledge only once it has learned to walk. Unconstrained, the best policy
walks to x = 2 (return 81, mean f_s -1.97); under ``E[f_s] >= 0`` it holds at x = 1.07 (return 48.5). Each seed
trains stock SAC and SafeSAC with each ``lambda_estimate`` (lambda's step size 0.01, not SafeSAC's default
3e-4, which moves lambda by 1 only in tens of thousands of steps) for ``--steps`` steps and prints the greedy
(deterministic) episode's mean f_s and return, and lambda's largest and last value. The target: SafeSAC's
greedy mean f_s at least -0.05 with at least half the constrained optimum's return, on every seed.

Usage::

    python -m bench.constraint_ledge [--seeds 0 1 2 3] [--steps 10000] [--estimates recent critic replay]
                                     [--lambda-learning-rate 0.01] [--safety-window N] [--violation-tolerance D]
                                     [--safety-critics 1] [--safety-critic {separate,head}] [--no-sac]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from stable_baselines3 import SAC

from bench.constraint_toy import LambdaTrace
from sb3_safe import SafeSAC
from sb3_safe.common.envs import LedgeWalk
from sb3_safe.common.threads import set_threads
from sb3_safe.safe_sac import SAFETY_CRITICS
from sb3_safe.safe_sac.safe_sac import LAMBDA_ESTIMATES

#: The learners' settings: small networks, SAC's defaults otherwise (one gradient step per step).
SETTINGS = dict(learning_starts=500, batch_size=128, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]))


def greedy_episode(model, env: LedgeWalk) -> tuple[float, float]:
    """The deterministic policy's episode: its mean f_s and its return."""
    obs, _ = env.reset(seed=0)
    safeties, total, done = [], 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
        safeties.append(info["safety"])
        total += reward
        done = terminated or truncated
    return float(np.mean(safeties)), total


def train(learner: str, seed: int, steps: int, **safe_kwargs) -> dict[str, float]:
    """One learner (``"sac"`` or a ``lambda_estimate``, with SafeSAC's ``safe_kwargs``) on one seed: its greedy
    episode and lambda's trace."""
    env = LedgeWalk()
    if learner == "sac":
        model = SAC("MlpPolicy", env, seed=seed, **SETTINGS).learn(steps)
        lambdas = [float("nan")]
    else:
        trace = LambdaTrace()
        model = SafeSAC("MlpPolicy", env, lambda_estimate=learner, seed=seed, **{**SETTINGS, **safe_kwargs})
        model.learn(steps, callback=trace)
        lambdas = trace.lambdas
    safety, total = greedy_episode(model, LedgeWalk())
    return dict(safety=safety, total=total, lambda_max=max(lambdas), lambda_end=lambdas[-1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--estimates", nargs="+", choices=LAMBDA_ESTIMATES, default=list(LAMBDA_ESTIMATES))
    parser.add_argument("--no-sac", action="store_true", help="leave stock SAC out")
    parser.add_argument("--lambda-learning-rate", type=float, default=0.01, help="SafeSAC's step size of lambda")
    parser.add_argument("--safety-window", type=int, default=None, help="SafeSAC's, for 'recent' (default: its own)")
    parser.add_argument(
        "--violation-tolerance", type=float, default=None, help="SafeSAC's chance constraint (default: E[f_s] >= 0)"
    )
    parser.add_argument("--safety-critics", type=int, default=1, help="SafeSAC's n_safety_critics (2: pessimistic min)")
    parser.add_argument(
        "--safety-critic",
        choices=SAFETY_CRITICS,
        default="separate",
        help="SafeSAC's safety networks, or a head on the reward critics'",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    set_threads(args.threads)
    _, optimum = LedgeWalk().constrained_optimum()
    print(f"constrained optimum: return {optimum:.1f} (half: {optimum / 2:.1f}); target: greedy mean f_s >= -0.05")
    print(f"{'learner':>8} {'seed':>4} {'greedy f_s':>10} {'return':>7} {'lambda max':>10} {'lambda end':>10} {'min':>5}")
    learners = ([] if args.no_sac else ["sac"]) + args.estimates
    safe_kwargs = {
        name: getattr(args, name)
        for name in ("lambda_learning_rate", "safety_window", "violation_tolerance")
        if getattr(args, name) is not None
    }
    safe_kwargs["policy_kwargs"] = dict(
        SETTINGS["policy_kwargs"], n_safety_critics=args.safety_critics, safety_critic=args.safety_critic
    )
    for learner in learners:
        met = 0
        for seed in args.seeds:
            started = time.perf_counter()
            result = train(learner, seed, args.steps, **({} if learner == "sac" else safe_kwargs))
            met += result["safety"] >= -0.05 and result["total"] >= optimum / 2
            print(
                f"{learner:>8} {seed:4d} {result['safety']:10.3f} {result['total']:7.1f} {result['lambda_max']:10.2f} "
                f"{result['lambda_end']:10.2f} {(time.perf_counter() - started) / 60:5.1f}",
                flush=True,
            )
        print(f"{learner:>8}: target met on {met} of {len(args.seeds)} seeds", flush=True)


if __name__ == "__main__":
    main()
