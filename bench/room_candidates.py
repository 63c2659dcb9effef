"""Room-scheduler candidates on a scattered scripted walker: how many episodes each ends at the band.

A learned gait's walks scatter about its running speed and veer by different amounts from one episode to the next,
and its turns travel while they turn; the scheduler sees only the running averages. The walker here
(``minitaur_env.testing.ScriptedWalker``, reversing in ``--turnaround-s``) draws, at every reset, its speed
(``--speed`` times ``1 + --scatter`` times a standard normal, at least 0.3 of ``--speed``), its veer (``--yaw-drift``
plus ``--yaw-scatter`` times a standard normal, rad/s) and its turn's travel (``--turn-travel`` m/s in a uniformly
drawn direction of the robot's frame, turning at ``--turn-rate``); no learning is involved, so the figures isolate
the scheduling. Each candidate (an env setting on top of ``train.train``'s band, edge strip and walk in) walks
``--steps`` control steps from the centre of the large workspace for every speed, veer and seed, and the script
prints each walk's episodes, the share that ended at the band (``boundary`` or ``out_of_workspace``), the same share
in the last third of its episodes, the turns the room scheduler ended (``reoriented``) and the manual resets, then each
candidate's mean shares. The draws depend on the seed only, so a candidate's figures are the same on any machine.

The candidates: ``unguarded`` (the room scheduler's own defaults), ``margin`` (``practice_until_yaw_rate=0.3``,
``reach_margin=1.3``: the second candidate the README measured in training), and on top of it ``refit``
(``turns_to_fit=2``: after a turn that got there, a walk only where one fits from where the turn ended),
``turnaround`` (``boundary_turnaround_s=0.5``: a walk heading back in is not stopped in the band while it turns round
from the last episode's momentum), ``both``, ``limited`` (``room_limited_walks=True``: a walk whose room holds less
than its reach runs only as long as its room lasts), ``refit_limited``, ``veer`` (``veer_margin=0.1``: the arcs
veering 0.1 rad/s more either way must stay clear of the band too) and ``veer_all`` (``refit_limited`` and ``veer``:
``train.train``'s room guards with ``--veer-margin 0.1``, candidate 3, ``GUARDS``); ``walk_in``, candidate 4
(``veer_all`` with the walk in of ``LONG_WALK_IN``); ``widening``, candidate 5 (``veer_all`` with the walk in of
``WIDENING_WALK_IN``: to 0.05 m past the band as wide as the speed the robot was stopped at makes it); ``veer_wide``
(``veer_all`` with ``veer_margin=0.2``: learned walks veer more than 0.1 rad/s about their running veer),
``veer_learned`` (``veer_all`` with each walk's arcs veering its own running veer scatter more either way,
``veer_scatter_margin=1``, in place of the fixed 0.1 rad/s); and on top of ``walk_in`` ``turn_stop``
(``turn_stopping_s=0.3``: a travelling turn is stopped where its velocity would carry it into the edge strip within
0.3 s) and ``turn_room`` (``turn_travel_margin=1``: a turn goes only where its running travel over its time to the
target stays out of the edge strip).

Usage::

    python -m bench.room_candidates [--candidates unguarded margin ... walk_in] [--speeds 0.6 0.8]
        [--yaw-drifts 0.1 -0.2] [--seeds 0 1] [--steps 15000] [--scatter 0.15] [--yaw-scatter 0.1]
        [--turn-travel 0.12] [--turn-rate 0.9] [--turnaround-s 0.5]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from typing import Any

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401
from bench.room_scheduler import EDGES
from minitaur_env.testing import ScriptedWalker
from train.train import TrainConfig

TRAINING = TrainConfig()
#: The room guards as candidates 3 to 6 trained with them: their veer margin 0.1 rad/s.
GUARDS = TrainConfig(veer_margin=0.1).room_scheduler_kwargs
MARGIN = dict(practice_until_yaw_rate=0.3, reach_margin=1.3)
#: The walk in from the edge of candidate 4 (the README's Autonomy section): 6 s, to 0.3 m past the band's margin, where
#: ``train.train``'s walks 4 s, to 0.05 m past it.
LONG_WALK_IN = dict(edge_walk_in_s=6.0, edge_walk_in_m=0.3)
#: Candidate 5's walk in: 6 s, to 0.05 m past the band as wide as the speed the robot was stopped at makes it.
WIDENING_WALK_IN = dict(edge_walk_in_s=6.0, edge_walk_in_m=0.05, edge_walk_in_widens=True)
#: The candidates: (room scheduler keywords, other env keywords, over ``train.train``'s band, edge strip and walk in).
CANDIDATES: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "unguarded": ({}, {}),
    "margin": (MARGIN, {}),
    "refit": ({**MARGIN, "turns_to_fit": 2}, {}),
    "turnaround": (MARGIN, dict(boundary_turnaround_s=0.5)),
    "both": ({**MARGIN, "turns_to_fit": 2}, dict(boundary_turnaround_s=0.5)),
    "limited": ({**MARGIN, "room_limited_walks": True}, {}),
    "refit_limited": ({**MARGIN, "turns_to_fit": 2, "room_limited_walks": True}, {}),
    "veer": ({**MARGIN, "veer_margin": 0.1}, {}),
    "veer_all": (GUARDS, {}),
    "walk_in": (GUARDS, LONG_WALK_IN),
    "turn_stop": (GUARDS, dict(turn_stopping_s=0.3, **LONG_WALK_IN)),
    "turn_room": ({**GUARDS, "turn_travel_margin": 1.0}, LONG_WALK_IN),
    "widening": (GUARDS, WIDENING_WALK_IN),
    "veer_wide": ({**GUARDS, "veer_margin": 0.2}, {}),
    "veer_learned": ({**GUARDS, "veer_margin": 0.0, "veer_scatter_margin": 1.0}, {}),
}
AT_BAND = ("boundary", "out_of_workspace")


def draw(walker: ScriptedWalker, rng: np.random.Generator, speed: float, yaw_drift: float, args: argparse.Namespace) -> None:
    """The walker's speed, veer and turn travel for the next episode, about ``speed`` (m/s) and ``yaw_drift``
    (rad/s)."""
    walker.speed = speed * max(0.3, 1.0 + args.scatter * rng.standard_normal())
    walker.yaw_drift = yaw_drift + args.yaw_scatter * rng.standard_normal()
    angle = rng.uniform(-np.pi, np.pi)
    walker.turn_travel = args.turn_travel * np.array([np.cos(angle), np.sin(angle)])


def walk(candidate: str, speed: float, yaw_drift: float, seed: int, args: argparse.Namespace) -> dict[str, float]:
    """One candidate's walk of ``args.steps`` steps: its episodes, shares at the band, turns ended and manual resets."""
    room_kwargs, env_kwargs = CANDIDATES[candidate]
    env = gym.make(
        "MinitaurReal-v0",
        workspace="large",
        tasks=4,
        scheduler="room",
        episode_duration_s=TRAINING.episode_s,
        room_scheduler_kwargs=room_kwargs,
        **{**EDGES, **env_kwargs},
    )
    rng = np.random.default_rng(seed)
    walker = ScriptedWalker(turn_rate=args.turn_rate, turnaround_s=args.turnaround_s)
    env.reset(seed=seed)
    draw(walker, rng, speed, yaw_drift, args)
    ends = []
    for _ in range(args.steps):
        _, _, terminated, truncated, info = walker.step(env)
        if terminated or truncated:
            ends.append(info.get("truncation_reason") or "fall")
            env.reset()
            draw(walker, rng, speed, yaw_drift, args)
    manual = env.unwrapped.human_effort.manual_resets
    env.close()
    last_third = ends[2 * len(ends) // 3 :]
    return dict(
        episodes=len(ends),
        at_band=sum(end in AT_BAND for end in ends) / max(len(ends), 1),
        last_third=sum(end in AT_BAND for end in last_third) / max(len(last_third), 1),
        reoriented=ends.count("reoriented"),
        manual=manual,
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    parser.add_argument("--speeds", type=float, nargs="+", default=[0.6, 0.8], help="m/s")
    parser.add_argument("--yaw-drifts", type=float, nargs="+", default=[0.1, -0.2], help="rad/s while walking")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=15000, help="control steps per walk")
    parser.add_argument("--scatter", type=float, default=0.15, help="the speed's relative scatter per episode")
    parser.add_argument("--yaw-scatter", type=float, default=0.1, help="the veer's scatter per episode (rad/s)")
    parser.add_argument("--turn-travel", type=float, default=0.12, help="a turn's speed (m/s)")
    parser.add_argument("--turn-rate", type=float, default=0.9, help="rad/s")
    parser.add_argument("--turnaround-s", type=float, default=0.5, help="time to reverse from full speed (s)")
    args = parser.parse_args(argv)
    print(
        f"{'candidate':>10} {'speed':>5} {'veer':>6} {'seed':>4} {'episodes':>8} {'at band':>7} {'last third':>10} "
        f"{'reoriented':>10} {'manual':>6}"
    )
    means: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for candidate in args.candidates:
        for speed in args.speeds:
            for yaw_drift in args.yaw_drifts:
                for seed in args.seeds:
                    row = walk(candidate, speed, yaw_drift, seed, args)
                    means[candidate].append((row["at_band"], row["last_third"]))
                    print(
                        f"{candidate:>10} {speed:5.2f} {yaw_drift:+6.2f} {seed:4d} {row['episodes']:8d} "
                        f"{row['at_band']:7.3f} {row['last_third']:10.3f} {row['reoriented']:10d} {row['manual']:6d}",
                        flush=True,
                    )
    print("mean share at the band (last third):")
    for candidate, shares in means.items():
        at_band, last_third = np.mean(shares, axis=0)
        print(f"  {candidate:>10}: {at_band:.3f} ({last_third:.3f}) over {len(shares)} walks")


if __name__ == "__main__":
    main()
