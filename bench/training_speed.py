"""Wall-clock of the default sim training per 10k control steps: lockstep against asynchronous learning, SafeSAC's
separate safety networks against the safety head, one variant after the other in the same run.

Each variant is a ``train.train`` run of the default configuration (four tasks, SafeSAC, 2 gradient steps per control
step, 256-256 networks, the run's 1 torch thread) in a temporary folder, timed over ``--steps`` control steps from
control step ``--warmup`` (no checkpoints are taken). Its learners take ``--learning-starts`` random steps first,
100 and not ``train.train``'s 1000, so that all four learn within the warm-up (with 1000 the turn that is not
practised begins learning only once it has been needed 1000 steps' worth): a control step past them costs what it
costs in a default run. It prints the wall-clock per 10k control steps, the gradient steps per control step taken in that time
(2 in lockstep once every learner learns; an asynchronous learner may pass 2 in a window while it catches up a
backlog it owed when the window opened, :func:`throttle_backlog`), and each variant's time against the first's.
``--unthrottled`` adds asynchronous variants whose learner takes as many gradient steps as it can
(``train.train --unthrottled``). ``--safety-net-arch 128 128`` adds, for each mode, separate safety networks of
those hidden layers (``train.train --safety-net-arch``) after the variants of the default 256-256 networks.

The goal (the README's "Asynchronous learning"): at most 0.8x the lockstep, separate-networks wall-clock on 2 cores.
Lockstep variants are reproducible; asynchronous ones are not, and their updates per step depend on the machine.

Usage::

    python -m bench.training_speed [--warmup 1500] [--steps 1500] [--learning-starts 100] [--modes lockstep async]
                                   [--safety-critics separate head] [--safety-net-arch 128 128] [--unthrottled]
                                   [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time

from stable_baselines3.common.callbacks import BaseCallback

from sb3_safe.safe_sac import SAFETY_CRITICS
from train.train import TrainConfig, TrainingRun

MODES = ("lockstep", "async")


class LearningClock(BaseCallback):
    """Times ``steps`` control steps from control step ``start``, counts the gradient steps taken meanwhile, then ends
    the run."""

    def __init__(self, start: int, steps: int) -> None:
        super().__init__()
        self.start, self.steps = start, steps
        self.started: tuple[float, int, int] | None = None  # (wall-clock, control steps, gradient steps)
        self.last: tuple[float, int, int] | None = None
        self.backlog_at_start = 0  # gradient steps the learners were short of their throttle when the clock started

    def _on_step(self) -> bool:
        if self.model.num_timesteps < self.start:
            return True
        self.last = (time.perf_counter(), self.model.num_timesteps, gradient_steps(self.model))
        if self.started is None:
            self.started, self.backlog_at_start = self.last, throttle_backlog(self.model)
        return self.last[1] - self.started[1] < self.steps


def gradient_steps(model) -> int:
    """The gradient steps a model (all of a multi-task model's learners) has taken: the learner process's count in
    asynchronous learning, where the actor's own count is the last sync's."""
    if hasattr(model, "learners"):
        return sum(model.learner_updates(task) for task in model.learners)
    return int(getattr(model, "learner_updates", model._n_updates))  # noqa: SLF001 (stock SB3: lockstep only)


def throttle_backlog(model) -> int:
    """The gradient steps a model's learners are short of their throttle, ``gradient_steps`` per control step past
    ``learning_starts``: an asynchronous learner catches them up later, so that over a window its updates per step
    may exceed ``gradient_steps`` by this backlog spread over the window's steps."""
    if hasattr(model, "learners"):
        learners = [(learner, model.learner_updates(task)) for task, learner in model.learners.items()]
    else:
        learners = [(model, gradient_steps(model))]
    return sum(
        max(0, learner.gradient_steps * max(0, learner.num_timesteps - learner.learning_starts) - updates)
        for learner, updates in learners
    )


def measure(config: TrainConfig, warmup: int, steps: int) -> dict[str, float]:
    """A run's seconds per 10k control steps, gradient steps per control step, and the learners' backlog at the start
    per control step (:func:`throttle_backlog`), over ``steps`` control steps from control step ``warmup``."""
    clock = LearningClock(warmup, steps)
    with tempfile.TemporaryDirectory() as out:
        run = TrainingRun(dataclasses.replace(config, steps=10**9, checkpoint_every=10**9), out=out)
        try:
            run.learn(progress_bar=False, callbacks=[clock])
        finally:
            run.close()
    if clock.started is None or clock.last[1] == clock.started[1]:
        raise RuntimeError(f"the run ended before control step {warmup + 1}")
    (t0, steps0, updates0), (t1, steps1, updates1) = clock.started, clock.last
    window = steps1 - steps0
    return dict(
        s_per_10k=(t1 - t0) / window * 10_000,
        updates_per_step=(updates1 - updates0) / window,
        backlog_per_step=clock.backlog_at_start / window,
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--warmup", type=int, default=1500, help="control steps before the clock starts")
    parser.add_argument("--steps", type=int, default=1500, help="control steps timed per variant")
    parser.add_argument(
        "--learning-starts", type=int, default=100, help="random steps per task's learner first (train.train: 1000)"
    )
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--safety-critics", nargs="+", choices=SAFETY_CRITICS, default=list(SAFETY_CRITICS))
    parser.add_argument(
        "--safety-net-arch", type=int, nargs="+", help="add separate safety networks of these hidden layers per mode"
    )
    parser.add_argument("--unthrottled", action="store_true", help="add async with no cap on the updates per step")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.safety_net_arch is not None and min(args.safety_net_arch) < 1:
        raise SystemExit(f"error: --safety-net-arch must be positive layer sizes, got {args.safety_net_arch}")
    if args.steps <= 0 or args.warmup < 0 or args.learning_starts < 0:
        raise SystemExit(
            f"error: need --steps > 0, --warmup >= 0 and --learning-starts >= 0, got {args.steps}, {args.warmup} and "
            f"{args.learning_starts}"
        )
    base = TrainConfig(seed=args.seed, learning_starts=args.learning_starts)
    # (learning, safety critic, separate safety networks' layers or None for net_arch's, unthrottled)
    variants = [(mode, critic, None, False) for mode in args.modes for critic in args.safety_critics]
    if args.safety_net_arch:
        variants += [(mode, "separate", tuple(args.safety_net_arch), False) for mode in args.modes]
    if args.unthrottled:
        variants += [("async", critic, None, True) for critic in args.safety_critics]
    print(f"{'learning':<22} {'safety critic':<18} {'s / 10k steps':>14} {'updates / step':>15} {'vs first':>9}", flush=True)
    first = None
    for mode, critic, safety_net_arch, unthrottled in variants:
        config = dataclasses.replace(
            base, learning=mode, safety_critic=critic, safety_net_arch=safety_net_arch, unthrottled=unthrottled
        )
        result = measure(config, args.warmup, args.steps)
        first = first or result["s_per_10k"]
        label = f"{mode}{' unthrottled' if unthrottled else ''}"
        critic_label = critic + (f" {'-'.join(map(str, safety_net_arch))}" if safety_net_arch else "")
        print(
            f"{label:<22} {critic_label:<18} {result['s_per_10k']:>14.0f} {result['updates_per_step']:>15.2f} "
            f"{result['s_per_10k'] / first:>8.2f}x",
            flush=True,
        )


if __name__ == "__main__":
    main()
