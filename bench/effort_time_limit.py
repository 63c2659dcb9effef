"""How episodes end in the human-effort table when gymnasium's ``TimeLimit`` sets the horizon.

``gym.make("MinitaurReal-v0", max_episode_steps=N)`` ends episodes with gymnasium's own truncation, which carries
no ``truncation_reason``. SafeSAC learns for ``--steps`` control steps with :class:`HumanEffortCallback`; the
script prints how the table says the episodes ended, the env's own fall count beside it, and the steps the table
accounts for (the episode under way included). A table that called these episodes falls would make up the
paper's headline metric.

Usage::

    python -m bench.effort_time_limit [--steps 600] [--max-episode-steps 30] [--seed 0]
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from sb3_safe import HumanEffortCallback, SafeSAC
from sb3_safe.common.threads import set_threads


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--max-episode-steps", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.max_episode_steps < 1:
        parser.error(f"--steps and --max-episode-steps must be positive, got {args.steps}, {args.max_episode_steps}")
    set_threads(1)
    env = gym.make("MinitaurReal-v0", max_episode_steps=args.max_episode_steps)
    effort = HumanEffortCallback()
    model = SafeSAC("MlpPolicy", env, learning_starts=100, policy_kwargs=dict(net_arch=[8]), seed=args.seed)
    model.learn(args.steps, callback=effort)
    table, total = effort.table(), effort.summary().loc["total"]
    print(f"how the table says the episodes ended: {table['end'].value_counts().to_dict()}")
    print(f"falls the env counted: {env.unwrapped.human_effort.falls}; falls in the table: {int(total['falls'])}")
    print(f"episodes ended: {int(total['episodes'])}, cut short (under way): {int(total['cut_short'])}")
    print(f"steps in the table: {int(total['steps'])} of {model.num_timesteps}")
    env.close()


if __name__ == "__main__":
    main()
