"""How long an early gait that cannot walk yet stays inside the workspace with each edge setting.

A policy of a default run's first 10k steps moved the robot out by a long side whatever its task, and it left the
workspace (the README's Autonomy section). The walker here (:func:`minitaur_env.testing.creep_from_a_side`) is such a
gait: every task crabs to the robot's right at ``--drift`` m/s and the turns do not turn; it starts 0.25 m inside the
large workspace's -y side, facing ``--yaw`` degrees off it, with the four tasks and the room scheduler. For each
candidate (env keywords over ``train.train``'s band, edge strip and walk in) the script prints, over ``--episodes``
episodes, the episodes the band ended, the walks in, the manual resets, the episode of the first and where the robot
left. No learning is involved and nothing is drawn at random: the figures are the same on any machine.

The candidates: ``default`` (``train.train``'s settings, candidate 9), ``strict_band`` (``band_tolerance_m=0``, the
paper's band: candidate 3), ``no_walk_in`` (``edge_walk_in_s=0``), ``walk_in`` (candidate 4's walk in,
``edge_walk_in_s=6, edge_walk_in_m=0.3``, with the strict band) and ``band_tolerance`` (``band_tolerance_m``
``--band-tolerance-m``: a walk heading back in is stopped in the band only once it stands that much further out than
where its episode began).

Usage::

    python -m bench.early_gait [--episodes 300] [--yaw 40] [--drift 0.05] [--band-tolerance-m 0.005]
        [--candidates default strict_band]
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401  (registers the env)
from minitaur_env.testing import creep_from_a_side
from train.train import TrainConfig

CANDIDATES = ("default", "strict_band", "no_walk_in", "walk_in", "band_tolerance")


def candidate_settings(name: str, band_tolerance_m: float) -> dict[str, Any]:
    """The env keywords of candidate ``name``: ``train.train``'s band, edge strip and walk in, and the candidate's."""
    edges = TrainConfig().band_kwargs
    extra = {
        "default": {},
        "no_walk_in": dict(edge_walk_in_s=0.0),
        "strict_band": dict(band_tolerance_m=0.0),
        "walk_in": dict(edge_walk_in_s=6.0, edge_walk_in_m=0.3, band_tolerance_m=0.0),
        "band_tolerance": dict(band_tolerance_m=band_tolerance_m),
    }[name]
    return dict(workspace="large", tasks=4, scheduler="room", episode_duration_s=2.5, **{**edges, **extra})


def creep(settings: dict[str, Any], episodes: int, yaw_deg: float, drift: float) -> dict[str, Any]:
    """One walker's figures under ``settings``."""
    env = gym.make("MinitaurReal-v0", **settings)
    try:
        ended = creep_from_a_side(env, episodes, np.radians(yaw_deg), drift=-drift)
        effort = env.unwrapped.human_effort
    finally:
        env.close()
    left = [(k, e) for k, e in enumerate(ended, start=1) if e["reset_kind"].startswith("manual_reset")]
    return dict(
        band=sum(e["end"] in ("boundary", "out_of_workspace") for e in ended),
        walk_ins=effort.edge_walk_ins,
        manual_resets=effort.manual_resets,
        first=left[0][0] if left else None,
        where=f"({left[0][1]['x']:.2f}, {left[0][1]['y']:.2f})" if left else "-",
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--yaw", type=float, default=40.0, help="the start heading, degrees off the -y side")
    parser.add_argument("--drift", type=float, default=0.05, help="the crab to the robot's right (m/s)")
    parser.add_argument("--band-tolerance-m", type=float, default=0.005)
    parser.add_argument("--candidates", nargs="+", choices=CANDIDATES, default=list(CANDIDATES))
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    print(f"{args.episodes} episodes, crabbing {args.drift} m/s to the right, heading {args.yaw} deg off the -y side")
    print(f"{'candidate':<16}{'band-ended':>11}{'walks in':>10}{'manual resets':>15}{'first at episode':>18}  where")
    for name in args.candidates:
        row = creep(candidate_settings(name, args.band_tolerance_m), args.episodes, args.yaw, args.drift)
        first = "-" if row["first"] is None else str(row["first"])
        print(f"{name:<16}{row['band']:>11}{row['walk_ins']:>10}{row['manual_resets']:>15}{first:>18}  {row['where']}")


if __name__ == "__main__":
    main()
