"""Sim throughput: env steps per second with a random policy, beside a bare PyBullet loop of the same physics.

The bare loop is the least any controller of this robot must do per control step: for each physics
substep, read the 8 motor joints, turn the held targets into torques with the same motor model, set
them and step the world (same URDF, knee constraints, terrain, substeps, solver settings). The env
adds the leg model, the filter, the observation history, reward, safety and episode checks, and its
resets (stand-ups included, if the random policy falls). Rounds alternate between the two so drift
on a noisy machine hits both alike.

Usage::

    python -m bench.sim_throughput [--steps 2000] [--rounds 3] [--terrain flat] [--substeps 5]
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np
import pybullet

import minitaur_env  # noqa: F401
from minitaur_env.robot import MOTOR_DIRECTIONS


def bare_loop_steps_per_s(backend, steps: int, rng: np.random.Generator) -> float:
    client, robot, motors, substeps = backend.bullet_client, backend.robot_id, backend.motor_joint_ids, backend.substeps
    model = backend.motor_model
    start = time.perf_counter()
    for _ in range(steps):
        targets = np.pi / 2 + rng.uniform(-0.5, 0.5, 8)
        for _ in range(substeps):
            states = client.getJointStates(robot, motors)
            angles = np.array([s[0] for s in states]) * MOTOR_DIRECTIONS
            velocities = np.array([s[1] for s in states]) * MOTOR_DIRECTIONS
            torques = model.torque(targets, angles, velocities) * MOTOR_DIRECTIONS
            client.setJointMotorControlArray(robot, motors, pybullet.TORQUE_CONTROL, forces=torques)
            client.stepSimulation()
    return steps / (time.perf_counter() - start)


def env_steps_per_s(env: gym.Env, steps: int) -> tuple[float, int]:
    resets = 0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
            resets += 1
    return steps / (time.perf_counter() - start), resets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--terrain", default="flat")
    parser.add_argument("--substeps", type=int, default=5, help="physics steps per control step (the env's default: 5)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, as the goal states

    env = gym.make("MinitaurReal-v0", terrain=args.terrain, substeps=args.substeps)
    env.reset(seed=0)
    env.action_space.seed(0)
    # A world of its own, driven directly by the bare loop.
    bare = gym.make("MinitaurReal-v0", terrain=args.terrain, substeps=args.substeps).unwrapped
    rng = np.random.default_rng(0)
    env_rates, bare_rates, resets = [], [], 0
    for _ in range(args.rounds):
        bare_rates.append(bare_loop_steps_per_s(bare.backend, args.steps, rng))
        rate, n = env_steps_per_s(env, args.steps)
        env_rates.append(rate)
        resets += n
    env_rate, bare_rate = float(np.median(env_rates)), float(np.median(bare_rates))
    print(f"terrain={args.terrain} substeps={bare.backend.substeps} steps/round={args.steps} rounds={args.rounds} (one core)")
    print(f"bare PyBullet loop: {bare_rate:8.1f} control steps/s  ({bare_rate / 50:.1f}x real time)")
    print(f"MinitaurReal-v0   : {env_rate:8.1f} control steps/s  ({env_rate / 50:.1f}x real time, {resets} resets)")
    print(f"env cost / bare loop cost: {bare_rate / env_rate:.3f}x (goal <= 1.3x)")
    env.close()
    bare.close()


if __name__ == "__main__":
    main()
