"""The room scheduler against the paper's two-task rule, on a fast scripted walker that veers and crabs.

The scripted walker (``minitaur_env.testing.ScriptedWalker``) moves the simulated torso along the scheduled task at
``--speed``, reversing in ``--turnaround-s``, turning at ``--yaw-drift`` rad/s and moving ``--drift`` m/s to its
left while it walks (as learned gaits veer and crab), and turning at 1 rad/s in a turn task; no learning is
involved, so the figures isolate the scheduling. For each workspace, veer and setting it walks ``--steps`` control
steps from the centre, with ``train.train``'s band (``boundary_margin``, ``boundary_stopping_s``) and edge strip
(``edge_halt_s``, ``edge_tolerance_m``) and walk in (``edge_walk_in_s``, ``edge_walk_in_m``), and prints the
episodes, the share that ended at the band (``boundary`` or ``out_of_workspace``), the turns the room scheduler
ended (``reoriented``) and the manual resets. The settings: the paper's two tasks towards the centre in 5 s
episodes (the first releases' default), the room scheduler with four tasks in 5 s and in 2.5 s episodes, and the
room scheduler with ``train.train``'s room guards (``room_guards``) in 2.5 s episodes (today's default, but for its
``band_tolerance_m``: the band here is the paper's, as the figures the README quotes were measured, candidate 3).

Usage::

    python -m bench.room_scheduler [--workspaces large medium] [--yaw-drifts 0.05 -0.1 0.2] [--speed 0.9]
                                   [--drift 0] [--turnaround-s 0.5] [--steps 6000]
"""

from __future__ import annotations

import argparse
from collections import Counter

import gymnasium as gym

import minitaur_env  # noqa: F401
from minitaur_env.testing import ScriptedWalker
from train.train import TrainConfig

TRAINING = TrainConfig()
#: ``train.train``'s band and edge strip, for every setting (not its ``band_tolerance_m``: candidate 3's band).
EDGES = dict(
    boundary_margin=TRAINING.boundary_margin,
    boundary_stopping_s=TRAINING.boundary_stopping_s,
    edge_halt_s=TRAINING.edge_halt_s,
    edge_tolerance_m=TRAINING.edge_tolerance_m,
    edge_walk_in_s=TRAINING.edge_walk_in_s,
    edge_walk_in_m=TRAINING.edge_walk_in_m,
)

#: The settings compared: (name, env keyword arguments).
SETTINGS = (
    ("paper, 2 tasks, 5 s", dict(tasks=2, episode_duration_s=5.0)),
    ("room, 4 tasks, 5 s", dict(tasks=4, scheduler="room", episode_duration_s=5.0)),
    ("room, 4 tasks, 2.5 s", dict(tasks=4, scheduler="room", episode_duration_s=2.5)),
    (
        "room guards, 2.5 s",
        dict(tasks=4, scheduler="room", episode_duration_s=2.5, room_scheduler_kwargs=TRAINING.room_scheduler_kwargs),
    ),
)


def walk(env: gym.Env, steps: int, walker: ScriptedWalker) -> Counter:
    """Walk ``steps`` control steps, resetting after each episode; how the episodes ended."""
    env.reset(seed=0)
    ends: Counter = Counter()
    for _ in range(steps):
        _, _, terminated, truncated, info = walker.step(env)
        if terminated or truncated:
            ends[info.get("truncation_reason") or "fall"] += 1
            env.reset()
    return ends


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workspaces", nargs="+", default=["large", "medium"])
    parser.add_argument("--yaw-drifts", type=float, nargs="+", default=[0.05, -0.1, 0.2], help="rad/s while walking")
    parser.add_argument("--speed", type=float, default=0.9, help="m/s")
    parser.add_argument("--drift", type=float, default=0.0, help="m/s to the left while walking")
    parser.add_argument("--turnaround-s", type=float, default=0.5, help="time to reverse from full speed (s)")
    parser.add_argument("--steps", type=int, default=6000, help="control steps per walk")
    args = parser.parse_args(argv)
    print(f"{'workspace':>9} {'veer':>6} {'setting':>22} {'episodes':>8} {'at band':>7} {'reoriented':>10} {'manual':>6}")
    for workspace in args.workspaces:
        for yaw_drift in args.yaw_drifts:
            for name, settings in SETTINGS:
                env = gym.make("MinitaurReal-v0", workspace=workspace, **EDGES, **settings)
                walker = ScriptedWalker(
                    speed=args.speed, drift=args.drift, yaw_drift=yaw_drift, turnaround_s=args.turnaround_s
                )
                ends = walk(env, args.steps, walker)
                episodes = sum(ends.values())
                at_band = (ends["boundary"] + ends["out_of_workspace"]) / max(episodes, 1)
                manual = env.unwrapped.human_effort.manual_resets
                print(
                    f"{workspace:>9} {yaw_drift:+6.2f} {name:>22} {episodes:8d} {at_band:7.2f} {ends['reoriented']:10d} "
                    f"{manual:6d}",
                    flush=True,
                )
                env.close()


if __name__ == "__main__":
    main()
