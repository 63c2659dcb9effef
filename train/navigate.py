"""Steer the robot with its four trained gaits, as the paper did with a remote control.

A run trained with ``--tasks 4`` holds four policies: forward, backward, turn left, turn right. The
directional controller switches between them (and the standing pose) while the robot walks; each
policy sees the same observation, so a switch needs no reset.

``--waypoints``
    Headless: walk through the given points (m, in the world frame; the robot starts at the origin facing
    +x). Towards each point the controller turns until the point lies ahead (or behind: it walks backward)
    within ``--heading-tolerance``, then walks; a point is reached within ``--tolerance``. It prints, per
    point, whether it was reached, the closest approach, the time taken, the falls and the seconds each gait ran;
    ``--plot FILE.png`` also draws the path, coloured by gait, with the waypoints and the falls.
``--interactive``
    In a terminal, in real time: ``w`` forward, ``s`` backward, ``a`` turn left, ``d`` turn right, space
    stands, ``q`` quits. The robot's position, heading and gait are printed as it goes.

Usage::

    python -m train.navigate --run runs/safe_sac-4task-flat-large-seed0 --waypoints 1,0 1,1 0,1 [--plot nav.png]
    python -m train.navigate --run runs/safe_sac-4task-flat-large-seed0 --interactive
"""

from __future__ import annotations

import argparse
import json
import select
import sys
import termios
import time
import tty
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import gymnasium as gym
import numpy as np
import pandas as pd

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from minitaur_env.robot import CONTROL_PERIOD_S, NUM_MOTORS
from minitaur_env.tasks import wrap_angle
from sb3_safe import MultiTaskSafeSAC, TaskPolicies
from train.plots import plot_navigation
from train.train import ALGOS

GAITS = ("forward", "backward", "left", "right")
TURNS = ("left", "right")
KEYS = {"w": "forward", "s": "backward", "a": "left", "d": "right", " ": "stand"}


class DirectionalController:
    """The four task policies of a multi-task learner behind one ``action(obs, gait)``.

    :param model: a multi-task learner (or its exported :class:`~sb3_safe.TaskPolicies`) with the tasks forward,
        backward, left and right
    :param turns: the turns to steer with: both, or one that turns well where the other never learned to (a run's
        scheduler practises one turn: the README's Autonomy section)
    """

    def __init__(self, model: MultiTaskSafeSAC | TaskPolicies, turns: tuple[str, ...] = TURNS) -> None:
        missing = [gait for gait in GAITS if gait not in model.tasks]
        if missing:
            raise ValueError(f"navigation needs the four tasks {GAITS}; the model lacks {missing} (train with --tasks 4)")
        turns = tuple(turns)
        if not turns or len(set(turns)) != len(turns) or not set(turns) <= set(TURNS):
            raise ValueError(f"turns must be one or both of {TURNS}, got {turns!r}")
        self.model, self.turns = model, turns

    def action(self, obs: np.ndarray, gait: str) -> np.ndarray:
        """The gait's deterministic action; ``"stand"`` holds the standing pose (the zero action)."""
        if gait == "stand":
            return np.zeros(NUM_MOTORS, dtype=np.float32)
        return self.model.predict(obs, task=gait, deterministic=True)[0]

    @classmethod
    def from_run(cls, run: str | Path, env: gym.Env, turns: tuple[str, ...] = TURNS) -> DirectionalController:
        """The final models of a ``train.train`` run folder (its latest checkpoint while it still trains), or the
        policies a ``train.export`` folder holds."""
        run = Path(run)
        if TaskPolicies.saved_in(run):
            return cls(TaskPolicies.load(run, env=env), turns)
        for folder in (run / "final", run / "checkpoint"):
            meta = folder / "multitask.json"
            if meta.exists():
                name = json.loads(meta.read_text())["learner_class"]
                learner_class = next(algo for algo in ALGOS.values() if algo.__name__ == name)
                return cls(MultiTaskSafeSAC.load(folder, env=env, learner_class=learner_class), turns)
        raise FileNotFoundError(f"no saved multi-task models in {run}/final or {run}/checkpoint, nor exported policies")


def choose_gait(
    x: float, y: float, yaw: float, target: np.ndarray, heading_tolerance: float, turns: tuple[str, ...] = TURNS
) -> str:
    """Walk forward when the target lies ahead within the tolerance, backward when it lies behind, else turn towards
    it (with one of ``turns`` only, that one, the long way round where need be)."""
    bearing = wrap_angle(np.arctan2(target[1] - y, target[0] - x) - yaw)
    if abs(bearing) <= heading_tolerance:
        return "forward"
    if abs(bearing) >= np.pi - heading_tolerance:
        return "backward"
    if len(turns) == 1:
        return turns[0]
    return "left" if bearing > 0 else "right"


def make_navigation_env(terrain: str) -> gym.Env:
    """An env without episode limits: the operator, not a workspace, keeps the robot in place."""
    return gym.make("MinitaurReal-v0", terrain=terrain, workspace=(1000.0, 1000.0), episode_duration_s=3600.0)


def follow_waypoints(
    controller: DirectionalController,
    env: gym.Env,
    waypoints: list[tuple[float, float]],
    tolerance: float = 0.2,
    heading_tolerance: float = 0.35,
    max_s_per_waypoint: float = 30.0,
    seed: int = 0,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Walk through ``waypoints``.

    :return: the report, one row per point: reached, closest approach (m), time (s), falls, and the seconds each
        gait ran (``forward_s``, ...); and the path, one row per control step: ``waypoint``, ``x``, ``y``,
        ``gait`` and ``fell``
    """
    obs, info = env.reset(seed=seed)
    rows, path = [], []
    for number, point in enumerate(waypoints):
        target = np.asarray(point, dtype=float)
        closest, steps, falls, reached = np.inf, 0, 0, False
        gait_steps = dict.fromkeys(GAITS, 0)
        while steps * CONTROL_PERIOD_S < max_s_per_waypoint:
            distance = float(np.hypot(*(target - (info["x"], info["y"]))))
            closest = min(closest, distance)
            if distance <= tolerance:
                reached = True
                break
            gait = choose_gait(info["x"], info["y"], info["yaw"], target, heading_tolerance, controller.turns)
            obs, _, terminated, truncated, info = env.step(controller.action(obs, gait))
            steps += 1
            gait_steps[gait] += 1
            path.append(dict(waypoint=number, x=info["x"], y=info["y"], gait=gait, fell=terminated))
            if terminated or truncated:
                falls += int(terminated)
                obs, info = env.reset()  # after a fall: the stand-up, where the robot lies
        rows.append(
            dict(
                waypoint=number,
                x=target[0],
                y=target[1],
                reached=reached,
                closest_m=closest,
                time_s=steps * CONTROL_PERIOD_S,
                falls=falls,
                **{f"{gait}_s": count * CONTROL_PERIOD_S for gait, count in gait_steps.items()},
            )
        )
    return pd.DataFrame(rows), pd.DataFrame(path, columns=["waypoint", "x", "y", "gait", "fell"])


@contextmanager
def _keyboard() -> Iterator[None]:
    """Key presses without Enter in a terminal; a pipe (tests, scripts) is read as it is."""
    if not sys.stdin.isatty():
        yield
        return
    saved = termios.tcgetattr(sys.stdin)
    tty.setcbreak(sys.stdin.fileno())
    try:
        yield
    finally:
        termios.tcsetattr(sys.stdin, termios.TCSADRAIN, saved)


def _read_key() -> str | None:
    ready, _, _ = select.select([sys.stdin], [], [], 0)
    return sys.stdin.read(1) if ready else None


def interactive(controller: DirectionalController, env: gym.Env, seed: int = 0) -> dict[str, int]:
    """Drive the robot from the keyboard at the control rate; returns how many steps each gait ran."""
    obs, info = env.reset(seed=seed)
    gait, counts = "stand", dict.fromkeys((*GAITS, "stand"), 0)
    print("keys: w forward, s backward, a left, d right, space stand, q quit", flush=True)
    with _keyboard():
        next_tick = time.monotonic()
        while True:
            key = _read_key()
            if key == "q" or key == "":  # q, or the end of a piped input
                break
            gait = KEYS.get(key, gait) if key else gait
            obs, _, terminated, truncated, info = env.step(controller.action(obs, gait))
            counts[gait] += 1
            if terminated or truncated:
                print("fell: standing up", flush=True)
                obs, info = env.reset()
            if counts[gait] % 25 == 0:
                print(
                    f"\r{gait:>8}  x {info['x']:+.2f} m  y {info['y']:+.2f} m  yaw {np.rad2deg(info['yaw']):+.0f} deg",
                    end="",
                    flush=True,
                )
            next_tick += CONTROL_PERIOD_S  # real time: one control step per 20 ms of wall clock
            time.sleep(max(0.0, next_tick - time.monotonic()))
    print()
    return counts


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a waypoint is x,y in metres, got {text!r}") from None
    if not np.isfinite([x, y]).all():
        raise argparse.ArgumentTypeError(f"a waypoint must be finite, got {text!r}")
    return x, y


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--run", type=Path, required=True, help="a train.train run folder trained with --tasks 4, or its train.export folder"
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--waypoints", type=_point, nargs="+", help="x,y points in m")
    mode.add_argument("--interactive", action="store_true")
    parser.add_argument("--tolerance", type=float, default=0.2, help="m: a waypoint within it is reached")
    parser.add_argument("--heading-tolerance", type=float, default=0.35, help="rad: walk when the point lies this close ahead")
    parser.add_argument("--max-s", type=float, default=30.0, help="s per waypoint before giving up on it")
    parser.add_argument("--turns", nargs="+", choices=TURNS, default=list(TURNS), help="the turns to steer with")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", type=Path, help="waypoint mode: a PNG of the path, coloured by gait")
    args = parser.parse_args(argv)
    for name in ("tolerance", "heading_tolerance", "max_s"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    config = json.loads((args.run / "config.json").read_text())
    env = make_navigation_env(config["terrain"])
    try:
        controller = DirectionalController.from_run(args.run, env, tuple(args.turns))
    except (FileNotFoundError, ValueError) as error:
        env.close()
        parser.error(str(error))
    if args.interactive:
        print(interactive(controller, env, seed=args.seed))
    else:
        report, path = follow_waypoints(
            controller, env, args.waypoints, args.tolerance, args.heading_tolerance, args.max_s, args.seed
        )
        print(report.to_string(index=False))
        if args.plot:
            print(f"path plotted in {plot_navigation(path, report, args.plot)}")
        reached, closest = int(report["reached"].sum()), report["closest_m"].mean()
        print(f"reached {reached} of {len(report)} waypoints; mean closest approach {closest:.2f} m")
    env.close()


if __name__ == "__main__":
    main()
