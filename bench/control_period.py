"""Control-period error of the hardware backend's 50 Hz loop, with and without SafeSAC learning beside it.

Starts ``python -m minitaur_env.emulator`` as its own process (the robot), drives it through
``MinitaurReal-v0(backend="hardware")`` and measures how late each control tick starts against its
schedule: first for ``--steps`` control steps of a policy with no learning, then for ``--steps`` steps of
``SafeSAC.learn`` with 2 gradient steps per control step (256-256 networks, batch 256), in the same run.
The goal: p99 at most 2 ms with learning on.

Usage::

    python -m bench.control_period [--steps 1000] [--threads 1] [--no-realtime]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import torch as th

import minitaur_env  # noqa: F401
from sb3_safe import SafeSAC


def start_emulator() -> tuple[subprocess.Popen, tuple[str, int], tuple[str, int]]:
    command = [sys.executable, "-m", "minitaur_env.emulator", "--robot-port", "0", "--pose-port", "0"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    for line in process.stdout:
        found = re.findall(r"udp://([\d.]+):(\d+)", line)
        if len(found) == 2:
            (robot_host, robot_port), (pose_host, pose_port) = found
            return process, (robot_host, int(robot_port)), (pose_host, int(pose_port))
    raise RuntimeError("the emulator did not start")


def cpu_times() -> np.ndarray | None:
    """The machine's CPU time counters (``/proc/stat``: user, nice, system, idle, iowait, irq, softirq, steal), or
    ``None`` off Linux."""
    try:
        with open("/proc/stat") as stat:
            return np.array(stat.readline().split()[1:9], dtype=float)
    except OSError:
        return None


def stolen_percent(before: np.ndarray | None) -> str:
    """The share of CPU time a virtual machine's host took since ``before`` (steal): it stalls any loop."""
    after = cpu_times()
    if before is None or after is None or after.sum() <= before.sum():
        return "steal n/a"
    spent = after - before
    return f"{100 * spent[7] / spent.sum():.1f} % stolen by the host"


def report(name: str, backend, env_steps: int, wall_s: float, cpu_before: np.ndarray | None) -> None:
    timing = backend.timing
    errors = np.abs(np.asarray(timing.period_errors)) * 1000
    print(
        f"{name:>22}: {timing.ticks} ticks, period error p50 {np.percentile(errors, 50):.2f} ms, "
        f"p99 {np.percentile(errors, 99):.2f} ms, max {errors.max():.2f} ms; {timing.deadline_misses} deadline misses "
        f"(> {backend.deadline_miss_s * 1000:.0f} ms); env steps {env_steps / wall_s:.1f}/s; "
        f"real-time priority {'granted' if backend.realtime else 'not granted'}; {stolen_percent(cpu_before)}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1000, help="control steps per phase")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the learner")
    parser.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO (as a non-root user)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    emulator, robot, pose = start_emulator()
    try:
        options = dict(robot_address=robot, pose_address=pose, realtime=not args.no_realtime)
        env = gym.make("MinitaurReal-v0", backend="hardware", backend_options=options, episode_duration_s=3600.0)
        backend = env.unwrapped.backend
        obs, _ = env.reset(seed=0)
        backend.reset_timing()
        started, cpu_before = time.perf_counter(), cpu_times()
        for _ in range(args.steps):
            env.step(np.zeros(8, dtype=np.float32))
        report("no learning", backend, args.steps, time.perf_counter() - started, cpu_before)

        model = SafeSAC("MlpPolicy", env, gradient_steps=2, learning_starts=100, seed=0)
        backend.reset_timing()
        started, cpu_before = time.perf_counter(), cpu_times()
        model.learn(args.steps)
        report("SafeSAC, 2 grad steps", backend, args.steps, time.perf_counter() - started, cpu_before)
        env.close()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)


if __name__ == "__main__":
    main()
