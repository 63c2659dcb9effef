"""Learning in real time on the emulated robot, asynchronously, against the sim's lockstep run of the same setting.

The hardware path as a lab would run it, with nobody at the robot: ``train.train``'s configuration on
``--backend hardware`` (asynchronous learning: a learner process takes the gradient steps while the policy acts at
50 Hz) against the emulator (:class:`~minitaur_env.hardware.emulator.RobotEmulator`, in its own process, in real
time). Its operator is this script: a manual reset places the emulated robot where the request asks
(:func:`~minitaur_env.backends.hardware.manual_reset_pose`). Then, in the same invocation and one after the other,
the same configuration in sim with the paper's lockstep learning (2 gradient steps per control step).

The task is the single-task baseline's (``--tasks 1``: forward, a manual reset whenever it leaves), so that
the gait learns as fast as it can and nothing else shares its steps. Both runs are ``train.train`` run folders
(``--out``). For each it prints the wall-clock time, the control steps per second of it (stand-ups and manual
resets included), the gradient steps per control step, the falls and manual resets, the control step at which
the forward gait's training speed (the mean of ``--window`` episodes in a row, ``episodes.csv``) first reached
each of ``--targets`` m/s and the learner's gradient steps by then (its SB3 log), and its last such mean. The
goal: the emulator's run reaches 0.3 m/s in the same order of steps as the sim's. (A run on the robot has no
evaluation episodes, which need a second robot: the training episodes' stochastic policy is slower than the
deterministic one ``train.train --eval-every`` evaluates in sim.)

Run it on an otherwise idle machine: the emulator keeps real time only with the cores to itself.

Usage::

    python -m bench.emulator_learning [--steps 25000] [--seed 0] [--out runs/emulator_learning] [--modes emulator sim]
        [--targets 0.2 0.3] [--window 10] [--summarise-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import tempfile
import time
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import pandas as pd

from bench.control_period import write_key
from minitaur_env.backends.hardware import manual_reset_pose
from minitaur_env.hardware.protocol import load_key
from sb3_safe.common.callbacks import ended
from sb3_safe.common.threads import set_threads
from train.train import TrainConfig, TrainingRun

MODES = ("emulator", "sim")


def serve_emulator(key_file: str, connection: Connection) -> None:
    """The emulated robot's process: serve in real time, send the two addresses, then place the robot wherever the
    operator asks, until it sends ``None``."""
    from minitaur_env.hardware.emulator import RobotEmulator

    set_threads(1)
    emulator = RobotEmulator(key=load_key(key_file)).start()
    connection.send((emulator.robot_address, emulator.pose_address))
    try:
        while (request := connection.recv()) is not None:
            position, yaw = request
            emulator.place(position, yaw)
            connection.send("placed")
    finally:
        emulator.stop()


class EmulatorOperator:
    """The operator hook of a run against the emulator: a manual reset places the robot as asked; any other request
    (a lost link) needs nothing, the backend waits for the link to come back by itself.

    :param connection: the emulator process's end of the pipe
    """

    def __init__(self, connection: Connection) -> None:
        self.connection = connection
        self.requests: list[str] = []

    def __call__(self, request: str) -> None:
        self.requests.append(request)
        pose = manual_reset_pose(request)
        if pose is not None:
            self.connection.send(pose)
            self.connection.recv()


def config_for(mode: str, steps: int, seed: int) -> TrainConfig:
    """The run's configuration (without the emulator's addresses and key)."""
    return TrainConfig(tasks=1, steps=steps, seed=seed, learning="async" if mode == "emulator" else "lockstep")


def run(mode: str, steps: int, seed: int, out: Path) -> float:
    """Train one run; its wall-clock time (s)."""
    config = config_for(mode, steps, seed)
    if mode == "sim":
        started = time.monotonic()
        TrainingRun(config, out / mode).learn(progress_bar=False)
        return time.monotonic() - started
    context = multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory() as folder:
        key_file = write_key(Path(folder))
        ours, theirs = context.Pipe()
        emulator = context.Process(target=serve_emulator, args=(str(key_file), theirs), daemon=True)
        emulator.start()
        try:
            (robot_host, robot_port), (pose_host, pose_port) = ours.recv()
            config = dataclasses.replace(
                config,
                backend="hardware",
                key_file=str(key_file),
                robot_address=f"{robot_host}:{robot_port}",
                pose_address=f"{pose_host}:{pose_port}",
            )
            started = time.monotonic()
            TrainingRun(config, out / mode, operator=EmulatorOperator(ours)).learn(progress_bar=False)
            return time.monotonic() - started
        finally:
            ours.send(None)
            emulator.join(timeout=10)
            if emulator.is_alive():
                emulator.kill()


def first_reached(episodes: pd.DataFrame, target: float, window: int) -> int | None:
    """The control step at which the mean training speed of ``window`` episodes in a row first reached ``target``."""
    done = ended(episodes)
    mean = done["speed_m_s"].rolling(window).mean()
    reached = done["timestep"][mean >= target]
    return int(reached.iloc[0]) if len(reached) else None


def learner_log(folder: Path) -> pd.DataFrame:
    """The learner's SB3 log rows (``progress.csv`` of every segment that has its gradient steps, ``train/n_updates``)
    in the order of their control steps."""
    tables = [pd.read_csv(path) for path in sorted((folder / "logs").glob("**/progress.csv"))]
    logged = [table for table in tables if "train/n_updates" in table]
    return pd.concat(logged).sort_values("time/total_timesteps") if logged else pd.DataFrame()


def updates_per_step(log: pd.DataFrame, mode: str) -> float:
    """The learner's gradient steps per control step: the lockstep learner's configured rate, the async learner's
    logged one (the mean of its log rows; NaN before it logged any)."""
    if mode == "sim":
        return float(TrainConfig().gradient_steps)
    values = log["train/updates_per_step"].dropna() if "train/updates_per_step" in log else pd.Series(dtype=float)
    return float(np.mean(values)) if len(values) else float("nan")


def updates_at(log: pd.DataFrame, step: int | None) -> int | None:
    """The learner's gradient steps in all at its first log row from control step ``step`` on."""
    if step is None or log.empty:
        return None
    rows = log[log["time/total_timesteps"] >= step]
    return int(rows["train/n_updates"].iloc[0]) if len(rows) else None


def summarise(out: Path, mode: str, seed: int, wall_s: float | None, targets: list[float], window: int) -> dict[str, object]:
    folder = out / mode / config_for(mode, 1, seed).run_name
    episodes, log = pd.read_csv(folder / "episodes.csv"), learner_log(folder)
    steps = int(episodes["steps"].sum())
    row: dict[str, object] = dict(mode=mode, steps=steps)
    if wall_s is not None:
        row.update(wall_min=round(wall_s / 60, 1), steps_per_wall_s=round(steps / wall_s, 1))
    row.update(
        updates_per_step=round(updates_per_step(log, mode), 2),
        falls=int(episodes["falls"].sum()),
        manual_resets=int(episodes["manual_resets"].sum()),
    )
    for target in targets:
        reached = first_reached(episodes, target, window)
        row.update({f"reached_{target:g}_at": reached, f"updates_then_{target:g}": updates_at(log, reached)})
    row.update(
        last_speed=round(float(ended(episodes)["speed_m_s"].tail(window).mean()), 3),
    )
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=25_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/emulator_learning"))
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--targets", type=float, nargs="+", default=[0.2, 0.3], help="training speeds (m/s) to reach")
    parser.add_argument("--window", type=int, default=10, help="episodes in a row whose mean speed must reach it")
    parser.add_argument("--summarise-only", action="store_true", help="print the table of runs already in --out")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.window < 1:
        parser.error(f"--steps and --window must be positive, got {args.steps} and {args.window}")
    set_threads(1)
    walls = {mode: None if args.summarise_only else run(mode, args.steps, args.seed, args.out) for mode in args.modes}
    rows = [summarise(args.out, mode, args.seed, walls[mode], args.targets, args.window) for mode in args.modes]
    table = pd.DataFrame(rows)
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
