"""Control-period error of the hardware backend's 50 Hz loop, with and without SafeSAC learning beside it.

Starts ``python -m minitaur_env.emulator`` as its own process (the robot), drives it through
``MinitaurReal-v0(backend="hardware")`` and measures how late each control tick starts against its
schedule: first for ``--steps`` control steps of a policy with no learning, then for ``--steps`` steps of
``SafeSAC.learn`` with 2 gradient steps per control step (256-256 networks, batch 256), in the same run.
``--learning async`` runs that phase with asynchronous learning instead (a learner process takes the gradient steps,
at most 2 per control step; the README's "Asynchronous learning") and prints the updates per control step it
achieved (``--learner-niceness``: the learner's priority below the actor's); ``--learning both`` runs the two phases
one after the other. For each learning phase it also prints the share of its steps that took more than one and a
half control periods (a step that missed its tick), how long after its command the robot's answer came (median) and
how often later than ``--decision-time-s`` before the next tick (the backend's ``decision_time_s``), which leaves the
policy only that long to act in time for it; the backend's phase lock keeps the answers early in the period
(``--no-phase-lock``: the ticks on their own clock, at whatever phase the emulator's run). It times the actor's own
work in each step, from the robot's answer to the next command (the step's end, the replay buffer and callbacks; the
weights taken up and the policy; the env before the command), its CPU share, its preemptions and voluntary waits,
and how often it ran past the tick.
The goal: p99 at most 2 ms with learning on. A learning phase's ticks are also given from its first control step
on: those before it ticked while ``learn`` set up (an async learner's process starting, the replay buffer copied
into shared memory), which a run does once. On a virtual machine the host's steal stalls every loop
inside it, so each phase's ticks are also split by the share of CPU time the host took in the same 0.25 s
window. The emulator and the backend share a fresh random link key, in a file of a temporary folder.

Usage::

    python -m bench.control_period [--steps 1000] [--threads 1] [--no-realtime] [--learning {lockstep,async,both}]
        [--learner-niceness N] [--max-updates-per-step 2] [--decision-time-s 0.005] [--no-phase-lock]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import secrets
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

import minitaur_env  # noqa: F401
from sb3_safe import SafeSAC
from sb3_safe.common.async_learning import AsyncOptions, learner_niceness
from sb3_safe.common.threads import set_threads


def write_key(folder: Path) -> Path:
    """A fresh random link key in ``folder`` (mode 600): the bench's robot and backend hold it, nobody else."""
    path = folder / "link.key"
    # Created private (O_EXCL: a new file, never one that exists), so the key is never readable by others.
    with os.fdopen(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY | os.O_CLOEXEC, 0o600), "w") as file:
        file.write(secrets.token_hex(32))
    return path


def start_emulator(key_file: Path) -> tuple[subprocess.Popen, tuple[str, int], tuple[str, int]]:
    command = [
        sys.executable,
        "-m",
        "minitaur_env.emulator",
        "--key-file",
        str(key_file),
        "--robot-port",
        "0",
        "--pose-port",
        "0",
    ]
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


class StealSampler(threading.Thread):
    """Samples the host's steal counter every ``interval_s`` (monotonic clock, as the control loop's), so each
    tick's error can be set beside what the host took in the same window."""

    def __init__(self, interval_s: float = 0.25) -> None:
        super().__init__(daemon=True)
        self.interval_s, self.samples, self._done = interval_s, [], threading.Event()
        self.started = time.monotonic()

    def sample(self) -> None:
        times = cpu_times()
        if times is not None:
            self.samples.append((time.monotonic(), times[7], times.sum()))

    def run(self) -> None:
        while not self._done.is_set():
            self.sample()
            self._done.wait(self.interval_s)

    def stop(self) -> None:
        self._done.set()
        self.join()
        self.sample()  # the phase's end

    def stolen_percent(self) -> str:
        """The share of CPU time a virtual machine's host took over the whole phase (steal): it stalls any loop."""
        if len(self.samples) < 2 or self.samples[-1][2] <= self.samples[0][2]:
            return "steal n/a"
        (_, steal_before, total_before), (_, steal_after, total_after) = self.samples[0], self.samples[-1]
        return f"{100 * (steal_after - steal_before) / (total_after - total_before):.1f} % stolen by the host"

    def steal_share(self, at: np.ndarray) -> np.ndarray | None:
        """The host's share of CPU time in the sampling window around each of the times ``at``."""
        if len(self.samples) < 2:
            return None
        t, steal, total = np.array(self.samples).T
        share = np.diff(steal) / np.maximum(np.diff(total), 1e-9)
        return share[np.clip(np.searchsorted(t, at) - 1, 0, share.size - 1)]


class StepClock(BaseCallback):
    """The time of every control step of a learning phase, and how many ticks the loop had timed in the phase before
    its first one (while ``learn`` set up)."""

    def __init__(self, backend) -> None:
        super().__init__()
        self.backend = backend
        self.times: list[float] = []
        self.answer_delays: list[float] = []
        self.ticks_before: int | None = None

    def start_phase(self) -> None:
        self.times, self.answer_delays, self.ticks_before = [], [], None

    def _on_step(self) -> bool:
        if self.ticks_before is None:
            self.ticks_before = len(self.backend.timing.period_errors)
        self.times.append(time.monotonic())
        self.answer_delays.append(self.backend.answer_delay_s)  # the robot's answer: when it came, after its command
        return True


class ActorClock:
    """Times the actor's own work in each control step: from the robot's answer (``advance`` returns) to the next
    command written (``_send_motor_targets``), split at the policy's action (``_sample_action``: the async learner's
    weights taken up, then the policy). The span must end before the next tick, or the command waits a whole period;
    its slack is that tick less the answer's return. Its CPU time (this thread's) against its wall time tells work from
    waiting, and the thread's context switches in the span tell which waiting: involuntary ones are a core taken by
    another program, voluntary ones a wait the actor chose (a lock, a pipe, a sleep)."""

    def __init__(self, backend) -> None:
        self.backend = backend
        self.rows: list[tuple[float, ...]] = []
        self._answered: tuple[float, ...] | None = None  # wall, CPU, next tick and context switches at the answer
        self._action: tuple[float, float] | None = None  # when the policy began and ended
        advance, send = backend.advance, backend._send_motor_targets

        def timed_advance():
            state = advance()
            self._answered = (time.monotonic(), time.thread_time(), backend.next_tick, *_context_switches())
            return state

        def timed_send(targets):
            if self._answered is not None and self._action is not None:
                (answered, cpu, tick, voluntary, involuntary), (began, ended) = self._answered, self._action
                now, (voluntary_now, involuntary_now) = time.monotonic(), _context_switches()
                cpu_s = time.thread_time() - cpu
                switches = (voluntary_now - voluntary, involuntary_now - involuntary)
                self.rows.append((began - answered, ended - began, now - ended, cpu_s, tick - answered, *switches))
            self._answered = self._action = None
            send(targets)

        backend.advance, backend._send_motor_targets = timed_advance, timed_send

    def time_actions(self, algorithm: type) -> None:
        """Time ``algorithm``'s ``_sample_action`` (the async learner's weights taken up, then the policy). Wrapped on
        the class, in this process only: a model's own attributes are saved with it, and this one would hold the env."""
        sample, clock = algorithm._sample_action, self

        def timed_sample(model, *args, **kwargs):
            began = time.monotonic()
            action = sample(model, *args, **kwargs)
            clock._action = (began, time.monotonic())
            return action

        algorithm._sample_action = timed_sample

    def start_phase(self) -> None:
        self.rows, self._answered, self._action = [], None, None

    def report(self) -> None:
        if not self.rows:
            return
        rows = np.array(self.rows).T
        after_answer, action, before_send, cpu, slack = rows[:5] * 1000
        voluntary, involuntary = rows[5:]
        span = after_answer + action + before_send
        print(
            f"{'':>30}  the actor from the answer to its next command: median {np.median(span):.2f} ms, p90 "
            f"{np.percentile(span, 90):.2f}, p99 {np.percentile(span, 99):.2f} (median: the step's end, buffer, "
            f"callbacks {np.median(after_answer):.2f}; weights and policy {np.median(action):.2f}; the env before the "
            f"command {np.median(before_send):.2f}); CPU {np.sum(cpu) / max(np.sum(span), 1e-9):.0%} of it; per step "
            f"{np.mean(involuntary):.2f} preemptions and {np.mean(voluntary):.2f} voluntary waits; slack to the tick median "
            f"{np.median(slack):.2f} ms; {np.mean(span > slack):.1%} of steps past it"
        )


def _context_switches() -> tuple[int, int]:
    """This thread's voluntary and involuntary context switches so far."""
    usage = resource.getrusage(resource.RUSAGE_THREAD)
    return usage.ru_nvcsw, usage.ru_nivcsw


def report(name: str, backend, env_steps: int, wall_s: float, steal: StealSampler, ticks_before: int | None) -> None:
    """Print a phase's tick lateness (in all, then split by the host's steal), and for a learning phase the ticks
    from its first control step on (``ticks_before``: the ticks before it, while ``learn`` set up: an async learner's
    process starting, the replay buffer copied into shared memory)."""
    timing = backend.timing
    errors = np.abs(np.asarray(timing.period_errors)) * 1000
    print(
        f"{name:>30}: {timing.ticks} ticks, period error p50 {np.percentile(errors, 50):.2f} ms, "
        f"p99 {np.percentile(errors, 99):.2f} ms, max {errors.max():.2f} ms; {timing.deadline_misses} deadline misses "
        f"(> {backend.deadline_miss_s * 1000:.0f} ms); env steps {env_steps / wall_s:.1f}/s; "
        f"real-time priority {'granted' if backend.realtime else 'not granted'}; {steal.stolen_percent()}"
    )
    # Each tick at its schedule (ticks since the phase began, one period apart) plus its lateness.
    ticks_at = steal.started + backend.control_period_s * np.arange(errors.size) + errors / 1000
    if ticks_before is not None:
        learning = errors[ticks_before:]
        if learning.size:
            print(
                f"{'':>30}  from the first control step of learning on: {learning.size} ticks, "
                f"p99 {np.percentile(learning, 99):.2f} ms, max {learning.max():.2f} ms, "
                f"{int((learning > backend.deadline_miss_s * 1000).sum())} deadline misses"
            )
    share = steal.steal_share(ticks_at)
    if share is None:
        return
    for label, chosen in (("host took < 1 %", share < 0.01), ("host took >= 1 %", share >= 0.01)):
        if chosen.any():
            print(
                f"{'':>30}  in {steal.interval_s} s windows where the {label}: {chosen.sum()} ticks, "
                f"p99 {np.percentile(errors[chosen], 99):.2f} ms, max {errors[chosen].max():.2f} ms"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1000, help="control steps per phase")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the learner")
    parser.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO (as a non-root user)")
    parser.add_argument(
        "--learning",
        choices=["lockstep", "async", "both"],
        default="lockstep",
        help="the learning phase: gradient steps in the control loop (lockstep) or in a learner process (async)",
    )
    parser.add_argument(
        "--learner-niceness",
        type=int,
        default=None,
        help="async: how much lower the learner process's CPU priority is than the actor's (0: the same; default: "
        "AsyncOptions' for an actor that does not wait, 10)",
    )
    parser.add_argument(
        "--no-phase-lock",
        action="store_true",
        help="the loop's ticks on their own clock, whatever phase the emulator's run at (the backend's answer_target_s None)",
    )
    parser.add_argument(
        "--max-updates-per-step",
        type=float,
        default=2.0,
        help="async: the most gradient steps the learner takes per control step (lower: a learner that leaves the cores "
        "to the actor more often)",
    )
    parser.add_argument(
        "--decision-time-s",
        type=float,
        default=None,
        help="the backend's decision_time_s: what a step leaves the policy before the next tick when the robot's answer "
        "is late (default: the backend's, 0.005)",
    )
    args = parser.parse_args()
    set_threads(args.threads)

    folder = tempfile.TemporaryDirectory()
    key_file = write_key(Path(folder.name))
    emulator, robot, pose = start_emulator(key_file)
    try:
        options = dict(robot_address=robot, pose_address=pose, realtime=not args.no_realtime, key_file=key_file)
        if args.decision_time_s is not None:
            options.update(decision_time_s=args.decision_time_s)
        if args.no_phase_lock:
            options.update(answer_target_s=None)
        env = gym.make("MinitaurReal-v0", backend="hardware", backend_options=options, episode_duration_s=3600.0)
        backend = env.unwrapped.backend
        obs, _ = env.reset(seed=0)
        phases = {"no learning": lambda: [env.step(np.zeros(8, dtype=np.float32)) for _ in range(args.steps)]}
        models = {}
        if args.learning in ("lockstep", "both"):
            models["SafeSAC, 2 grad steps"] = SafeSAC("MlpPolicy", env, gradient_steps=2, learning_starts=100, seed=0)
        if args.learning in ("async", "both"):
            async_options = AsyncOptions(
                max_updates_per_step=args.max_updates_per_step, learner_niceness=args.learner_niceness
            )
            models[f"SafeSAC async, <= {args.max_updates_per_step:g}, nice +{learner_niceness(async_options)}"] = SafeSAC(
                "MlpPolicy", env, learning_starts=100, seed=0, learning="async", async_options=async_options
            )
        clock, actor = StepClock(backend), ActorClock(backend)
        actor.time_actions(SafeSAC)
        for name, model in models.items():
            phases[name] = lambda model=model: model.learn(args.steps, callback=clock)
        for name, run_phase in phases.items():
            backend.reset_timing()
            clock.start_phase()
            actor.start_phase()
            steal, started = StealSampler(), time.monotonic()
            steal.start()
            run_phase()
            steal.stop()
            wall = time.monotonic() - started
            if len(clock.times) > 1:  # from the first step to the last: an async learner's start left out
                wall = (clock.times[-1] - clock.times[0]) * args.steps / (len(clock.times) - 1)
            report(name, backend, args.steps, wall, steal, clock.ticks_before)
            if len(clock.times) > 1:  # a step that took more than a period and a half missed its tick
                late = backend.control_period_s - backend.decision_time_s  # leaves the policy its decision time only
                target = backend.answer_target_s
                lock = "ticks on their own clock" if np.isnan(target) else f"phase lock's target {target * 1000:.1f} ms"
                periods = np.diff(clock.times) / backend.control_period_s
                print(
                    f"{'':>30}  steps longer than 1.5 control periods: {np.mean(periods > 1.5):.1%}; the robot's "
                    f"answer {np.nanmedian(clock.answer_delays) * 1000:.1f} ms after its command (median), "
                    f"{np.mean(np.asarray(clock.answer_delays) > late):.1%} of answers later than "
                    f"{late * 1000:.0f} ms; {lock}"
                )
            if name in models:
                actor.report()
                model = models[name]
                per_step = model._n_updates / max(1, model.num_timesteps - model.learning_starts)
                print(f"{'':>30}  {per_step:.2f} gradient steps per control step past learning_starts")
        env.close()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
        folder.cleanup()


if __name__ == "__main__":
    main()
