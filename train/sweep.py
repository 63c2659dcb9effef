"""Sweeps of training runs on Ray: any grid of :class:`~train.train.TrainConfig` settings x seeds, each run a Ray
task, on a local Ray instance (the default: nothing to start by hand) or on an existing Ray cluster (``--address``).

A sweep is resumable. Started again (after Ctrl-C, a kill, a lost machine), it skips the runs that finished, resumes
the unfinished ones from their latest checkpoints (``train.train --resume``: a resumed run is the unbroken run) and
starts those that never began. Each run gets ``--cpus-per-run`` CPUs from Ray and as many torch and BLAS threads
(the README's Threads). While it runs, a line on stderr says how many runs are done, running, pending and failed,
the control steps taken and the time left; ``<out>/sweep.csv`` holds every run's status and, once it has finished,
its effort figures, rewritten as each run finishes. A run that fails is reported there with its error, and the
others go on.

Usage::

    python -m train.sweep --set lambda_estimate=critic,replay --set violation_tolerance=none,0.02 --seeds 0 1 2 \\
        --steps 20000 --out runs/sweep [--cpus-per-run 1] [--max-parallel 2] [--address auto]

``--set NAME=V1,V2,...`` is one axis of the grid: a :class:`~train.train.TrainConfig` field and its values (``none``
for no value, ``64x64`` for layer sizes; ``--set NAME=V``, one value, sets it for every run); the grid is every
combination of the axes, times the seeds. Each combination is a *variant*, named by its axes of more than one value,
its runs under ``<out>/<variant>/<run name>/``, e.g.
``runs/sweep/lambda_estimate=replay,violation_tolerance=0.02/safe_sac-4task-flat-large-seed0-<hash>/`` (a run's
name carries a hash of its settings that differ from the defaults: ``train.train``'s Training section).

On a cluster (``--address auto`` on a node of it, or ``ray://<head>:10001`` from outside), every node needs the
same checkout and virtual environment at the same path (the runs import ``train`` from the checkout), and ``--out``
must be a folder that every node and the driver see at the same path (a shared file system): the runs write their
folders there and the driver reads them to skip finished runs and fill the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import shutil
import sys
import time
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

from sb3_safe.common.callbacks import ended
from sb3_safe.common.io import write_atomic
from sb3_safe.common.threads import set_threads, thread_environment
from train.train import LATEST, CheckpointError, InterruptRequest, TrainConfig, TrainingRun, verify_checkpoint

#: The repository root: the runs of a sweep import ``train`` from it.
ROOT = Path(__file__).resolve().parents[1]
#: How often (control steps) a run reports its progress to the sweep.
PROGRESS_EVERY = 250
#: The status table's columns; the effort columns (:func:`run_figures`) follow them once a run has finished.
STATUS_COLUMNS = ["variant", "seed", "folder", "status", "earlier", "steps", "total_steps", "error"]


# --- One run ------------------------------------------------------------------------------------------------------


def run_one(config: TrainConfig, out: Path, progress: Callable[[int], None] | None = None) -> Path:
    """Train one run to its steps: a finished run is left as it is, a killed one resumes from its latest whole
    checkpoint, and one with none to resume from (killed before its first checkpoint, or its checkpoints damaged)
    starts again in a cleared folder (the sweep owns the run folders under ``out``), saying so in one line.
    The process takes the run's ``threads`` first (a worker may run one configuration after another).

    :param progress: called with the run's control steps when it starts and every :data:`PROGRESS_EVERY` steps
    """
    set_threads(config.threads)
    folder = Path(out) / config.run_name
    if finished(config, folder):
        if progress is not None:
            progress(config.steps)
        return folder
    run = None
    if (folder / "config.json").exists():
        try:
            run = TrainingRun(config, out=out, resume=True)
        except (FileNotFoundError, CheckpointError) as error:
            print(f"{folder}: {error}: starting it again", file=sys.stderr, flush=True)
    if run is None:
        shutil.rmtree(folder, ignore_errors=True)
        run = TrainingRun(config, out=out)
    set_threads(config.threads)  # the CPUs this sweep gives it (a resumed run took those of its saved configuration)
    callbacks = [] if progress is None else [ProgressCallback(lambda: run.model.num_timesteps, progress)]
    run.learn(progress_bar=False, callbacks=callbacks)
    run.close()
    return folder


def finished(config: TrainConfig, folder: Path) -> bool:
    """Whether the run's final models and a whole latest checkpoint at (or past) its steps are there."""
    if not (folder / "final").is_dir():
        return False
    try:
        return verify_checkpoint(folder / LATEST, config).num_timesteps >= config.steps
    except CheckpointError:
        return False


class ProgressCallback(BaseCallback):
    """Reports a run's control steps, when its training starts and every ``every`` steps.

    :param steps: the run's control steps so far (a multi-task run's, not one learner's)
    :param report: called with them
    :param every: control steps between reports
    """

    def __init__(self, steps: Callable[[], int], report: Callable[[int], None], every: int = PROGRESS_EVERY) -> None:
        super().__init__()
        self.steps, self.report, self.every = steps, report, every

    def _on_training_start(self) -> None:
        self.report(self.steps())

    def _on_step(self) -> bool:
        steps = self.steps()
        if steps % self.every == 0:
            self.report(steps)
        return True


def run_figures(folder: Path) -> dict[str, Any]:
    """A finished run's effort and learning figures, from its ``episodes.csv``."""
    episodes = pd.read_csv(folder / "episodes.csv")
    last = ended(episodes).tail(10)
    return dict(
        episodes=len(episodes),
        falls=int(episodes["falls"].sum()),
        manual_resets=int(episodes["manual_resets"].sum()),
        manual_resets_out_of_workspace=int(episodes["manual_resets_out_of_workspace"].sum()),
        boundary_truncations=int(episodes["boundary_truncations"].sum()),
        final_task_return=float(last["task_return"].mean()),
        final_speed_m_s=float(last["speed_m_s"].mean()),
    )


# --- The grid -----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its variant's label, its configuration, and the folder that holds its run folder."""

    variant: str
    config: TrainConfig
    out: Path

    @property
    def folder(self) -> Path:
        return self.out / self.config.run_name


def grid(base: TrainConfig, axes: Mapping[str, Sequence[Any]], seeds: Sequence[int], out: str | Path) -> list[SweepRun]:
    """Every combination of the ``axes``' values, times the ``seeds``, from ``base``: one variant per combination,
    labelled ``name=value,...`` by its axes of more than one value (an axis of one value is a setting of all the
    runs; ``base`` where no axis has two), its runs under ``out/<label>/``.

    :raises ValueError: if an axis is not a :class:`TrainConfig` field or has no values, a combination is not a valid
        configuration, or there are no seeds
    """
    fields = {field.name for field in dataclasses.fields(TrainConfig)}
    for name, values in axes.items():
        if name not in fields:
            raise ValueError(f"{name!r} is not a TrainConfig setting (one of {sorted(fields)})")
        if name == "seed":
            raise ValueError("'seed' is not an axis: give the seeds")
        if len(values) == 0:
            raise ValueError(f"axis {name!r} has no values")
    if len(seeds) == 0:
        raise ValueError("a sweep needs at least one seed")
    runs = []
    for combination in itertools.product(*axes.values()):
        settings = dict(zip(axes, combination))
        label = ",".join(f"{name}={_text(value)}" for name, value in settings.items() if len(axes[name]) > 1) or "base"
        for seed in seeds:
            config = dataclasses.replace(base, seed=int(seed), **settings)  # TrainConfig validates
            runs.append(SweepRun(label, config, Path(out) / label))
    return runs


def parse_axis(text: str) -> tuple[str, list[Any]]:
    """``NAME=V1,V2,...`` as a field of :class:`TrainConfig` and its values, each read as the field's type:
    ``none`` is no value, ``true``/``false`` a flag, ``64x64`` layer sizes.

    :raises ValueError: naming the axis or the value that cannot be read
    """
    name, equals, values = text.partition("=")
    hints = typing.get_type_hints(TrainConfig)
    if not equals or not values:
        raise ValueError(f"an axis is NAME=V1,V2,..., got {text!r}")
    if name not in hints:
        raise ValueError(f"{name!r} is not a TrainConfig setting (one of {sorted(hints)})")
    return name, [_parse_value(name, hints[name], value) for value in values.split(",")]


def _parse_value(name: str, hint: Any, text: str) -> Any:
    kinds = set(typing.get_args(hint)) if typing.get_origin(hint) in (typing.Union, types.UnionType) else {hint}
    if text.lower() == "none":
        if type(None) not in kinds:
            raise ValueError(f"{name} cannot be none")
        return None
    kinds.discard(type(None))
    (kind,) = kinds
    origin = typing.get_origin(kind) or kind
    try:
        if origin is bool:
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if origin is tuple:
            return tuple(int(size) for size in text.split("x"))
        return origin(text)
    except ValueError:
        raise ValueError(f"{name}: cannot read {text!r} as {getattr(kind, '__name__', kind)}") from None


def _text(value: Any) -> str:
    if isinstance(value, tuple):
        return "x".join(str(size) for size in value)
    return str(value).lower() if value is None or isinstance(value, bool) else str(value)


# --- The engine ---------------------------------------------------------------------------------------------------


class SweepFailed(RuntimeError):
    """Some runs of a sweep failed (the others finished); :attr:`table` is the sweep's status table."""

    def __init__(self, table: pd.DataFrame) -> None:
        failed = table[table["status"] == "failed"]
        lines = [f"  {row.folder}: {row.error}" for row in failed.itertuples()]
        super().__init__(f"{len(failed)} of {len(table)} runs failed:\n" + "\n".join(lines))
        self.table = table


def run_sweep(
    runs: Sequence[SweepRun],
    *,
    table: str | Path,
    address: str | None = None,
    cpus_per_run: int = 1,
    max_parallel: int | None = None,
    poll_s: float = 5.0,
    train: Callable[[TrainConfig, Path, Callable[[int], None]], Path] = run_one,
    on_finished: Callable[[SweepRun], None] | None = None,
    display: Callable[[str], None] | None = None,
) -> pd.DataFrame:
    """Run ``runs`` as Ray tasks, resuming what an earlier sweep left unfinished, and return the status table.

    Finished runs (final models and a whole checkpoint at their steps) are not run again (``earlier`` in the
    table); the others are Ray tasks of ``cpus_per_run`` CPUs each, whose runs take as many threads. The table is
    written to ``table`` at every change; a run that raises is ``failed`` with its error and the others go on. On
    Ctrl-C the tasks are cancelled, the unfinished runs marked ``stopped`` and the interrupt raised again: the next
    sweep resumes them from their checkpoints.

    :param table: the status table's CSV file
    :param address: an existing Ray cluster (``"auto"``, ``"ray://<head>:10001"``); ``None``: a local Ray instance,
        started here and shut down at the end (a Ray already initialised in this process is used as it is)
    :param max_parallel: with a local instance, at most this many runs at once (``None``: as many as the cores hold)
    :param poll_s: seconds between progress lines
    :param train: trains one run (``run_one``): ``(config, out, progress)``
    :param on_finished: called on the driver with each run that finishes in this sweep
    :param display: shows the progress lines (default: stderr)
    :raises ValueError: for no runs, two runs in one folder, or ``cpus_per_run``/``max_parallel`` not positive
    :raises SweepFailed: after the other runs have finished, if any run failed
    """
    import ray  # here, not at the top: importing ray takes seconds that only a sweep needs to spend

    thread_environment(cpus_per_run)  # validates
    if max_parallel is not None and (isinstance(max_parallel, bool) or not isinstance(max_parallel, int) or max_parallel < 1):
        raise ValueError(f"max_parallel must be a positive integer or None, got {max_parallel!r}")
    if not runs:
        raise ValueError("a sweep needs at least one run")
    runs = [dataclasses.replace(run, config=dataclasses.replace(run.config, threads=cpus_per_run)) for run in runs]
    folders = [run.folder.resolve() for run in runs]
    duplicates = sorted({str(folder) for folder in folders if folders.count(folder) > 1})
    if duplicates:
        raise ValueError(f"two runs of the sweep would share a folder: {duplicates}")
    show = display or (lambda line: print(line, file=sys.stderr, flush=True))
    status = pd.DataFrame(
        [
            dict(
                variant=run.variant,
                seed=run.config.seed,
                folder=str(run.folder),
                status="pending",
                earlier=False,
                steps=0,
                total_steps=run.config.steps,
                error="",
            )
            for run in runs
        ],
        columns=STATUS_COLUMNS,
    )
    status["error"] = status["error"].astype(object)
    table = Path(table)
    table.parent.mkdir(parents=True, exist_ok=True)

    def finish(index: int, state: str, error: str = "", earlier: bool = False) -> None:
        status.loc[index, ["status", "error", "earlier"]] = [state, error, earlier]
        if state == "done":
            status.loc[index, "steps"] = runs[index].config.steps
            for name, value in run_figures(runs[index].folder).items():
                status.loc[index, name] = value
        write_atomic(table, status.to_csv(index=False))

    todo = []
    for index, run in enumerate(runs):
        if finished(run.config, run.folder):
            finish(index, "done", earlier=True)
        else:
            todo.append(index)
    write_atomic(table, status.to_csv(index=False))
    if not todo:
        show(f"sweep: all {len(runs)} runs were done already")
        return status

    owns_ray, pending = not ray.is_initialized(), {}
    # Ctrl-C (SIGINT) only asks the loop to stop: raised at whatever line it came, a KeyboardInterrupt can land in
    # a callback that swallows it (seen in logging's lock release), and the sweep would go on.
    stop = InterruptRequest()
    try:
        if owns_ray:
            local = {} if address is not None else dict(num_cpus=None if max_parallel is None else max_parallel * cpus_per_run)
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False, **local)
        progress = ray.remote(num_cpus=0)(_Progress).remote()
        task = ray.remote(_train_task).options(
            num_cpus=cpus_per_run,
            # The threads before the worker imports NumPy; the checkout on the path for ``train``.
            runtime_env=dict(env_vars={**thread_environment(cpus_per_run), "PYTHONPATH": str(ROOT)}),
            retry_exceptions=False,  # a run that raises fails; a worker that dies is retried, resuming the run
        )
        pending = {task.remote(train, runs[index].config, runs[index].out, progress, index): index for index in todo}
        started, last_line = time.monotonic(), ""
        first_steps: dict[int, int] = {}
        while pending:
            stop.check()
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=poll_s)
            for ref in ready:
                index = pending.pop(ref)
                try:
                    ray.get(ref)
                except ray.exceptions.RayError as error:  # the run raised (RayTaskError), or its worker is gone
                    finish(index, "failed", _error_text(error))
                else:
                    finish(index, "done")
                    if on_finished is not None:
                        on_finished(runs[index])
            reported = ray.get(progress.snapshot.remote())
            for index, steps in reported.items():
                first_steps.setdefault(index, steps)
                if status.loc[index, "status"] in ("pending", "running"):
                    status.loc[index, ["status", "steps"]] = ["running", steps]
            line = _progress_line(status, first_steps, time.monotonic() - started)
            if line != last_line:
                show(line)
                last_line = line
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        unfinished = status["status"].isin(["pending", "running"])
        status.loc[unfinished, "status"] = "stopped"
        write_atomic(table, status.to_csv(index=False))
        show(f"sweep stopped: {int(unfinished.sum())} runs left unfinished; the same command again resumes them")
        raise
    finally:
        stop.restore()
        if owns_ray:
            ray.shutdown()
    write_atomic(table, status.to_csv(index=False))
    if (status["status"] == "failed").any():
        raise SweepFailed(status)
    return status


class _Progress:
    """A Ray actor: the latest control steps each run of the sweep reported."""

    def __init__(self) -> None:
        self.steps: dict[int, int] = {}

    def report(self, index: int, steps: int) -> None:
        self.steps[index] = steps

    def snapshot(self) -> dict[int, int]:
        return dict(self.steps)


def _train_task(train: Callable, config: TrainConfig, out: Path, progress: Any, index: int) -> str:
    """A Ray task: one run, reporting its steps to the sweep's progress actor."""
    return str(train(config, out, lambda steps: progress.report.remote(index, steps)))


def _error_text(error: Exception) -> str:
    """One line: the exception a run raised (a :class:`ray.exceptions.RayTaskError`'s cause), else Ray's own."""
    cause = getattr(error, "cause", None) or error
    lines = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {lines[-1] if lines else ''}"[:500]


def _progress_line(status: pd.DataFrame, first_steps: Mapping[int, int], elapsed_s: float) -> str:
    counts = status["status"].value_counts()
    done, steps, total = int(counts.get("done", 0)), int(status["steps"].sum()), int(status["total_steps"].sum())
    taken = sum(int(status.loc[index, "steps"]) - first for index, first in first_steps.items())
    eta = "unknown"
    if steps >= total:
        eta = "none left"
    elif taken > 0 and elapsed_s > 0:
        eta = _duration((total - steps) / (taken / elapsed_s))
    return (
        f"sweep: {done}/{len(status)} done ({int(status['earlier'].sum())} earlier), {int(counts.get('running', 0))} running, "
        f"{int(counts.get('pending', 0))} pending, {int(counts.get('failed', 0))} failed; "
        f"{steps:,}/{total:,} control steps; ETA {eta}"
    )


def _duration(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60} min" if minutes >= 60 else f"{max(minutes, 1)} min"


# --- CLI ----------------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--set", dest="axes", action="append", default=[], metavar="NAME=V1,V2", help="an axis of the grid")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--steps", type=int, help=f"control steps per run (default: {TrainConfig.steps})")
    parser.add_argument("--out", type=Path, default=Path("runs/sweep"))
    parser.add_argument("--cpus-per-run", type=int, default=1, help="Ray CPUs per run, and its torch/BLAS threads")
    parser.add_argument("--max-parallel", type=int, help="local Ray: at most this many runs at once (default: the cores')")
    parser.add_argument("--address", help="an existing Ray cluster: auto, or ray://<head>:10001 (default: a local Ray)")
    args = parser.parse_args(argv)
    try:
        axes = dict(parse_axis(text) for text in args.axes)
        base = TrainConfig() if args.steps is None else TrainConfig(steps=args.steps)
        out = args.out.resolve()
        runs = grid(base, axes, args.seeds, out)
        table = run_sweep(
            runs, table=out / "sweep.csv", address=args.address, cpus_per_run=args.cpus_per_run, max_parallel=args.max_parallel
        )
    except ValueError as error:
        parser.error(str(error))
    except SweepFailed as error:
        sys.exit(f"{error}\nthe table: {out / 'sweep.csv'}")
    except KeyboardInterrupt:
        sys.exit(130)  # (the sweep said what it left)
    print(table.drop(columns=["folder", "error"]).to_string(index=False))


if __name__ == "__main__":
    main()
