"""Navigation, shown: a four-task run's gaits, and waypoint routes walked with them.

Reads a finished (or running) ``train.train --tasks 4`` run folder and prints, per gait: its own control steps,
its final deterministic evaluation (speed in its direction for forward and backward, yaw rate in its direction
for the turns), its own steps when that first reached the target in two evaluations in a row (the rule of
``bench.walking``), the last of its own steps at which SafeSAC's λ was above 0, and the run's falls, stand-ups,
manual resets and time spent resetting in its episodes. Then it walks the routes with ``train.navigate``'s
directional controller (the run's final policies, or its latest checkpoint) and prints, per route, the points
reached, the time, the falls and the seconds each gait ran.

Usage::

    python -m bench.navigation RUN [--target-speed 0.3] [--target-yaw-rate 0.3]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from bench.walking import first_reached
from minitaur_env.tasks import TASKS
from train.navigate import GAITS, DirectionalController, follow_waypoints, make_navigation_env
from train.train import TrainConfig

#: Each exercises other gaits: the left turns, the right turns, and the backward walk.
ROUTES = {
    "square, left turns": [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)],
    "right turns": [(1.0, 0.0), (1.0, -1.0), (0.0, -1.0)],
    "there and back": [(1.0, 0.0), (0.0, 0.0)],
}


def last_constrained_step(run: Path, task: str) -> int | None:
    """The last of the learner's own steps at which λ (``train/lambda`` in SB3's logs, all segments) was above 0."""
    logs = [pd.read_csv(log) for log in sorted(run.glob(f"logs/*/{task}/progress.csv"))]
    logs = pd.concat(logs) if logs else pd.DataFrame()
    if "train/lambda" not in logs:
        return None
    positive = logs[logs["train/lambda"] > 0]
    return int(positive["time/total_timesteps"].max()) if len(positive) else 0


def gait_table(run: Path, target_speed: float, target_yaw_rate: float) -> pd.DataFrame:
    """One row per gait of a four-task run folder."""
    episodes, evals = pd.read_csv(run / "episodes.csv"), pd.read_csv(run / "eval.csv")
    rows = []
    for gait in GAITS:
        gait_evals = evals[evals["task"] == gait]
        turn = TASKS[gait][2]
        progress = gait_evals["yaw_rate_rad_s"] * np.sign(turn) if turn else gait_evals["speed_m_s"]
        reached = first_reached(gait_evals, progress, target_yaw_rate if turn else target_speed)
        effort = episodes[episodes["task"] == gait]
        rows.append(
            dict(
                gait=gait,
                own_steps=int(gait_evals["task_timesteps"].iloc[-1]),
                final=f"{progress.iloc[-1]:.2f} {'rad/s' if turn else 'm/s'}",
                target_at=int(reached["task_timesteps"]) if reached is not None else None,
                lambda_last_above_0=last_constrained_step(run, gait),
                falls=int(effort["falls"].sum()),
                stand_ups=int(effort["stand_ups"].sum()),
                manual_resets=int(effort["manual_resets"].sum()),
                reset_time_min=round(float(effort["reset_time_s"].sum()) / 60, 1),
            )
        )
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a train.train run folder trained with --tasks 4")
    parser.add_argument("--target-speed", type=float, default=0.3, help="m/s, forward and backward")
    parser.add_argument("--target-yaw-rate", type=float, default=0.3, help="rad/s, the turns")
    args = parser.parse_args()
    print(gait_table(args.run, args.target_speed, args.target_yaw_rate).to_string(index=False))
    env = make_navigation_env(TrainConfig.load(args.run / "config.json").terrain)
    controller = DirectionalController.from_run(args.run, env)
    for name, route in ROUTES.items():
        report, _ = follow_waypoints(controller, env, route)
        gait_seconds = " / ".join(f"{report[f'{gait}_s'].sum():.2f}" for gait in GAITS)
        print(
            f"{name} {' '.join(f'{x:g},{y:g}' for x, y in route)}: reached {int(report['reached'].sum())} of {len(route)}, "
            f"{report['time_s'].sum():.2f} s, {int(report['falls'].sum())} falls; seconds per gait ({', '.join(GAITS)}): "
            f"{gait_seconds}"
        )
    env.close()


if __name__ == "__main__":
    main()
