"""SafeSAC against stock SAC on a constrained problem with a known answer, over several seeds.

``UnsafeBandit`` rewards the action a and has the safety signal ``f_s = 0.25 - a^2``: unconstrained, the
best action is 1 (f_s = -0.75); under ``E[f_s] >= 0`` it is 0.5 (lambda* = 1). Each seed trains SAC and, for
each of ``--safety-critics`` (SafeSAC's separate safety networks, or the safety head on the reward critics), SafeSAC
for ``--steps`` steps with the settings of the learning test, and prints the greedy action's safety signal,
SafeSAC's action and the range of lambda. The networks are 32-32; ``--safety-net-arch 16 16`` adds separate safety
networks of those hidden layers.

Usage::

    python -m bench.constraint_toy [--seeds 0 1 2 3] [--steps 1500] [--safety-critics separate head]
                                   [--safety-net-arch 16 16]
"""

from __future__ import annotations

import argparse

import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

from sb3_safe import SafeSAC
from sb3_safe.common.envs import UnsafeBandit
from sb3_safe.common.threads import set_threads
from sb3_safe.safe_sac import SAFETY_CRITICS


class LambdaTrace(BaseCallback):
    """SafeSAC's lambda after every step (the benches' and the tests' trace)."""

    def __init__(self):
        super().__init__()
        self.lambdas: list[float] = []

    def _on_step(self) -> bool:
        self.lambdas.append(self.model.lagrange_multiplier)
        return True


def greedy(model) -> float:
    return float(model.predict(np.zeros(1, np.float32), deterministic=True)[0][0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--safety-critics", choices=SAFETY_CRITICS, nargs="+", default=list(SAFETY_CRITICS))
    parser.add_argument("--safety-net-arch", type=int, nargs="+", help="add separate safety networks of these hidden layers")
    parser.add_argument("--threads", type=int, default=1, help="torch and BLAS threads")
    args = parser.parse_args()
    if args.safety_net_arch is not None and min(args.safety_net_arch) < 1:
        parser.error(f"--safety-net-arch must be positive layer sizes, got {args.safety_net_arch}")
    # (safety_critic, the separate safety networks' layers or None for net_arch's)
    variants = [(critic, None) for critic in args.safety_critics]
    if args.safety_net_arch:
        variants.append(("separate", list(args.safety_net_arch)))
    set_threads(args.threads)
    columns = [("seed", 4), ("SAC f_s", 8), ("safety critic", 16), ("SafeSAC f_s", 12), ("SafeSAC a", 10)]
    print(" ".join(f"{name:>{width}}" for name, width in [*columns, ("lambda max", 11), ("lambda end", 11)]))
    for seed in args.seeds:
        kwargs = dict(
            learning_starts=100,
            batch_size=64,
            buffer_size=500,
            learning_rate=1e-3,
            policy_kwargs=dict(net_arch=[32, 32]),
            seed=seed,
        )
        a_sac = greedy(SAC("MlpPolicy", UnsafeBandit(), **kwargs).learn(args.steps))
        for critic, safety_net_arch in variants:
            trace = LambdaTrace()
            policy_kwargs = dict(kwargs["policy_kwargs"], safety_critic=critic)
            if safety_net_arch:
                policy_kwargs["safety_net_arch"] = safety_net_arch
            safe = SafeSAC(
                "MlpPolicy",
                UnsafeBandit(),
                lambda_init=1.0,
                lambda_learning_rate=1e-2,
                **dict(kwargs, policy_kwargs=policy_kwargs),
            )
            a_safe = greedy(safe.learn(args.steps, callback=trace))
            lambdas = trace.lambdas
            label = critic + (f" {'-'.join(map(str, safety_net_arch))}" if safety_net_arch else "")
            print(
                f"{seed:4d} {0.25 - a_sac**2:8.3f} {label:>16} {0.25 - a_safe**2:12.3f} {a_safe:10.3f} "
                f"{max(lambdas):11.2f} {lambdas[-1]:11.2f}"
            )


if __name__ == "__main__":
    main()
