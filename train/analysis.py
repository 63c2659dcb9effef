"""The paper's two analysis figures, reproduced in simulation (``DESIGN.md``, "The paper's analysis").

``workspace``
    Out-of-workspace failures (manual resets after the robot left the workspace) of the multi-task learner
    (forward and backward, scheduled) against the single-task baseline (one forward policy, no scheduler),
    in the 1.2x0.8, 2.0x1.4 and 5.0x2.0 m workspaces. The paper: multi-task has 5-10 % of the baseline's.
``algorithms``
    Task reward and falls over training, single-task forward: SafeSAC (lambda's step on the current policy, the
    default, and on replayed transitions, the paper's literal form) against stock SAC with a fixed safety weight
    w = 0, 1, 100, TD3 and PPO (w = 1), with SafeSAC's lambda over training. The paper: SafeSAC about 40 falls, SAC
    with w = 0 over 100.

Each (variant, seed) is one ``train.train`` run folder under ``--out``; the runs are a sweep (``train.sweep``):
Ray tasks on a local Ray instance, ``--jobs`` at a time (each with one CPU and its configuration's ``threads``, 1 by
default: the README's Threads), or on an existing Ray cluster (``--address``). A finished run is not run again
and a killed one resumes, so rerunning the command completes an interrupted analysis; ``sweep.csv`` beside the
figures is the runs' status table, rewritten as each finishes. The figure (PNG) shows each variant over seeds
(below); the CSV tables behind it (final figures per run, and the curves) lie beside it.

Usage::

    python -m train.analysis workspace [--seeds 0 1 2 3 4] [--steps 20000] [--jobs 2] [--address auto]
                                                [--out runs/analysis] [--small] [--env-kwargs NAME VALUE ...]
    python -m train.analysis algorithms [...]

With 5 seeds or more the figures' bands are the interquartile mean (IQM) over seeds with its 95 % bootstrap
interval, as ``rliable`` recommends; with fewer, the mean with the min/max range.

``--small`` is a configuration that finishes in minutes (2 seeds, 1500 steps, small networks): it shows that
the pipeline works, not the paper's result, which needs the robot to walk (see the README for timings).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any, Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import scipy.stats  # noqa: E402

from sb3_safe.common.callbacks import ended  # noqa: E402
from train.plots import learner_logs  # noqa: E402
from train.sweep import SweepFailed, SweepRun, run_sweep  # noqa: E402
from train.train import TrainConfig  # noqa: E402

#: From this many seeds on, the figures' bands are the IQM with its bootstrap interval (rliable's recommendation).
IQM_SEEDS = 5
#: variant label -> TrainConfig fields
WORKSPACE_VARIANTS: dict[str, dict[str, Any]] = {
    f"{method} {workspace}": dict(tasks=tasks, workspace=workspace)
    for workspace in ("small", "medium", "large")
    for method, tasks in (("multi-task", 2), ("single-task", 1))
}
ALGORITHM_VARIANTS: dict[str, dict[str, Any]] = {
    "SafeSAC": dict(algo="safe_sac", tasks=1),
    # The paper's literal form of lambda's step: the constraint read on replayed transitions (the README's
    # "SafeSAC's constraint binds"); the current policy's form above is the default.
    "SafeSAC replay lambda": dict(algo="safe_sac", tasks=1, lambda_estimate="replay"),
    "SAC w=0": dict(algo="sac", safety_weight=0.0, tasks=1),
    "SAC w=1": dict(algo="sac", safety_weight=1.0, tasks=1),
    "SAC w=100": dict(algo="sac", safety_weight=100.0, tasks=1),
    "TD3 w=1": dict(algo="td3", safety_weight=1.0, tasks=1),
    "PPO w=1": dict(algo="ppo", safety_weight=1.0, tasks=1),
}
SMALL = dict(steps=1500, net_arch=(32, 32), learning_starts=200, batch_size=64, rollout_steps=256, checkpoint_every=500)


def curve(episodes: pd.DataFrame, column: str, grid: np.ndarray, cumulative: bool) -> np.ndarray:
    """``column`` at the control steps of ``grid``: its running sum, or its mean over the last 10 episodes (that the
    env ended: not the one a run stopped or was resumed in, a part of an episode)."""
    if not cumulative:
        episodes = ended(episodes)
    if episodes.empty:
        return np.zeros(len(grid)) if cumulative else np.full(len(grid), np.nan)
    values = episodes[column].cumsum() if cumulative else episodes[column].rolling(10, min_periods=1).mean()
    return latest_by(episodes["timestep"], values, grid, before=0.0 if cumulative else np.nan)


def latest_by(steps: pd.Series, values: pd.Series, grid: np.ndarray, before: float) -> np.ndarray:
    """At each control step of ``grid``, the latest of ``values`` whose ``steps`` (ascending) are at most it, and
    ``before`` where none are yet."""
    index = np.searchsorted(steps.to_numpy(), grid, side="right") - 1
    result = values.to_numpy(dtype=float)[np.clip(index, 0, None)] if len(values) else np.zeros(len(grid))
    result[index < 0] = before
    return result


def band(ax: plt.Axes, grid: np.ndarray, runs: np.ndarray, label: str) -> None:
    """Over seeds (``runs``: seeds x grid), from :data:`IQM_SEEDS` seeds on the interquartile mean with its 95 %
    bootstrap interval shaded (:func:`iqm_interval`), below that the mean with the min/max range shaded."""
    if len(runs) >= IQM_SEEDS:
        centre, (low, high) = iqm(runs), iqm_interval(runs)
    else:
        centre, low, high = np.nanmean(runs, axis=0), np.nanmin(runs, axis=0), np.nanmax(runs, axis=0)
    sparse = np.isfinite(centre).sum() < 20  # a curve of a few points (a short run's logs) shows as markers
    (line,) = ax.plot(grid, centre, label=label, marker="." if sparse else None)
    ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.2)


def band_description(seeds: int) -> str:
    return "IQM over seeds, 95 % bootstrap CI shaded" if seeds >= IQM_SEEDS else "mean over seeds, min/max shaded"


def iqm(runs: np.ndarray, axis: int = 0) -> np.ndarray:
    """The interquartile mean over ``axis``: the mean of the middle 50 % (Agarwal et al., 2021)."""
    return scipy.stats.trim_mean(runs, 0.25, axis=axis)


def iqm_interval(runs: np.ndarray, resamples: int = 2000, seed: int = 0) -> np.ndarray:
    """The 95 % percentile-bootstrap interval of the IQM over seeds (``runs``: seeds x points), per point: the
    interval ``rliable`` reports for one task. (rliable itself is not used: its ``arch<8`` pin fails to import with
    pandas 3.) A point where a seed has no value yet (NaN) has none: NaN."""
    interval = np.full((2, runs.shape[1]), np.nan)
    whole = np.isfinite(runs).all(axis=0)
    if whole.any():
        result = scipy.stats.bootstrap(
            (runs[:, whole],), iqm, n_resamples=resamples, method="percentile", axis=0, rng=np.random.default_rng(seed)
        )
        interval[:, whole] = result.confidence_interval.low, result.confidence_interval.high
    return interval


def collect(variants: dict[str, dict[str, Any]], base: TrainConfig, seeds: list[int], out: Path, sweep: dict[str, Any]):
    """Run every (variant, seed) as a sweep (:func:`~train.sweep.run_sweep` with the ``sweep`` options; its status
    table is ``out/sweep.csv``) and read back the episode tables: ``{variant: [episodes per seed]}``, and the run
    folders: ``{variant: [folder per seed]}``."""
    runs = [
        SweepRun(label, dataclasses.replace(base, seed=seed, **fields), out)
        for label, fields in variants.items()
        for seed in seeds
    ]
    run_sweep(runs, table=out / "sweep.csv", **sweep)
    folders = {label: [run.folder for run in runs if run.variant == label] for label in variants}
    tables = {label: [pd.read_csv(folder / "episodes.csv") for folder in per_seed] for label, per_seed in folders.items()}
    return tables, folders


def logged_curve(folder: Path, key: str, grid: np.ndarray) -> np.ndarray:
    """A single-task run's logged ``key`` (``train/lambda``, ...) at the control steps of ``grid``: the latest value
    logged by then (NaN before the first, and where the run logs no such key)."""
    logs = learner_logs(folder)
    rows = pd.concat(logs.values(), ignore_index=True) if logs else pd.DataFrame()
    if key not in rows:
        return np.full(len(grid), np.nan)
    rows = rows[["time/total_timesteps", key]].dropna().sort_values("time/total_timesteps", kind="stable")
    return latest_by(rows["time/total_timesteps"], rows[key], grid, before=np.nan)


def _curves_table(
    tables,
    grid: np.ndarray,
    seeds: list[int],
    columns: dict[str, tuple[str, bool]],
    folders: dict[str, list[Path]] | None = None,
    logged: dict[str, str] | None = None,
) -> pd.DataFrame:
    """One row per (variant, seed, point of ``grid``): the episode tables' ``columns`` (name -> (column, whether
    accumulated)), and the learners' ``logged`` keys (name -> ``progress.csv`` key) read from the run ``folders``."""
    rows = []
    for label, per_seed in tables.items():
        for index, (seed, episodes) in enumerate(zip(seeds, per_seed)):
            frame = pd.DataFrame({"variant": label, "seed": seed, "timestep": grid})
            for name, (column, cumulative) in columns.items():
                frame[name] = curve(episodes, column, grid, cumulative)
            for name, key in (logged or {}).items():
                frame[name] = logged_curve(folders[label][index], key, grid)
            rows.append(frame)
    return pd.concat(rows, ignore_index=True)


def _per_run(tables, seeds: list[int], figures: Callable[[pd.DataFrame], dict[str, Any]]) -> pd.DataFrame:
    """One row per (variant, seed): ``figures`` of its episode table."""
    rows = [
        dict(variant=label, seed=seed, **figures(episodes))
        for label, per_seed in tables.items()
        for seed, episodes in zip(seeds, per_seed)
    ]
    return pd.DataFrame(rows)


def workspace_analysis(base: TrainConfig, seeds: list[int], out: Path, **sweep: Any) -> pd.DataFrame:
    """Out-of-workspace failures, multi-task vs single-task, per workspace size: figure, tables, summary.

    :param sweep: :func:`~train.sweep.run_sweep`'s options (``address``, ``max_parallel``, ...)"""
    tables, _ = collect(WORKSPACE_VARIANTS, base, seeds, out, sweep)
    grid = np.linspace(0, base.steps, 51)
    curves = _curves_table(tables, grid, seeds, {"out_of_workspace": ("manual_resets_out_of_workspace", True)})
    curves.to_csv(out / "workspace_failures_curves.csv", index=False)
    final = _per_run(
        tables,
        seeds,
        lambda episodes: dict(
            steps=int(episodes["steps"].sum()),
            out_of_workspace=int(episodes["manual_resets_out_of_workspace"].sum()),
            boundary_truncations=int(episodes["boundary_truncations"].sum()),
            task_switches=int(episodes["task_switches"].sum()),
            falls=int(episodes["falls"].sum()),
        ),
    )
    final.to_csv(out / "workspace_failures.csv", index=False)

    fig, axes = plt.subplots(1, 3, figsize=(14, 4), sharey=True)
    for ax, workspace in zip(axes, ("small", "medium", "large")):
        for method in ("multi-task", "single-task"):
            label = f"{method} {workspace}"
            band(
                ax,
                grid,
                np.stack([curves[(curves.variant == label) & (curves.seed == s)]["out_of_workspace"] for s in seeds]),
                method,
            )
        ax.set(title=f"{workspace} workspace", xlabel="control steps")
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("out-of-workspace failures, accumulated")
    fig.suptitle(band_description(len(seeds)), fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "workspace_failures.png", dpi=100)
    plt.close(fig)
    return final.groupby("variant", sort=False)[["out_of_workspace", "boundary_truncations", "falls"]].mean()


def algorithms_analysis(base: TrainConfig, seeds: list[int], out: Path, **sweep: Any) -> pd.DataFrame:
    """Task reward and falls over training for SafeSAC and the fixed-weight baselines: figure, tables, summary.

    :param sweep: :func:`~train.sweep.run_sweep`'s options (``address``, ``max_parallel``, ...)"""
    tables, folders = collect(ALGORITHM_VARIANTS, base, seeds, out, sweep)
    grid = np.linspace(0, base.steps, 51)
    columns = {"task_return": ("task_return", False), "falls": ("falls", True)}
    curves = _curves_table(tables, grid, seeds, columns, folders, logged={"lambda": "train/lambda"})
    curves.to_csv(out / "algorithms_curves.csv", index=False)
    final = _per_run(
        tables,
        seeds,
        lambda episodes: dict(
            falls=int(episodes["falls"].sum()),
            final_task_return=float(ended(episodes)["task_return"].tail(10).mean()),
            final_speed_m_s=float(ended(episodes)["speed_m_s"].tail(10).mean()),
        ),
    )
    final.to_csv(out / "algorithms.csv", index=False)

    fig, (ax_reward, ax_falls, ax_lambda) = plt.subplots(1, 3, figsize=(17, 4.5))
    for label in tables:
        rows = curves[curves.variant == label]
        band(ax_reward, grid, np.stack([rows[rows.seed == s]["task_return"] for s in seeds]), label)
        band(ax_falls, grid, np.stack([rows[rows.seed == s]["falls"] for s in seeds]), label)
        if rows["lambda"].notna().any():  # the SafeSAC variants: the multiplier beside the falls it is to prevent
            band(ax_lambda, grid, np.stack([rows[rows.seed == s]["lambda"] for s in seeds]), label)
    ax_reward.set(xlabel="control steps", ylabel="task return (mean of 10 episodes)", title="Reward")
    ax_falls.set(xlabel="control steps", ylabel="falls, accumulated", title="Falls")
    ax_lambda.set(xlabel="control steps", ylabel="lambda (latest logged)", title="SafeSAC's lambda")
    fig.suptitle(band_description(len(seeds)), fontsize=9)
    for ax in (ax_reward, ax_falls, ax_lambda):
        ax.set_xlim(0, base.steps)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "algorithms.png", dpi=100)
    plt.close(fig)
    return final.groupby("variant", sort=False)[["falls", "final_task_return", "final_speed_m_s"]].mean()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", choices=["workspace", "algorithms"])
    parser.add_argument("--seeds", type=int, nargs="+", help="default: 0 1 2 3 4 (with --small: 0 1)")
    parser.add_argument("--steps", type=int, help="control steps per run (default: 20000; with --small: 1500)")
    parser.add_argument("--jobs", type=int, default=2, help="local Ray: runs at a time (one CPU each, the runs' threads)")
    parser.add_argument("--address", help="an existing Ray cluster: auto, or ray://<head>:10001 (default: a local Ray)")
    parser.add_argument("--out", type=Path, default=Path("runs/analysis"))
    parser.add_argument("--small", action="store_true", help="a configuration that finishes in minutes")
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="NAME VALUE",
        help="more keywords of every run's env, as train.train's --env-kwargs: NAME VALUE ... (Python literals)",
    )
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    if len(args.env_kwargs) % 2:
        parser.error(f"--env-kwargs takes NAME VALUE pairs, got {args.env_kwargs}")
    base = TrainConfig(**SMALL) if args.small else TrainConfig(steps=20_000)
    try:
        base = dataclasses.replace(
            base,
            steps=base.steps if args.steps is None else args.steps,
            env_kwargs_extra=dict(zip(args.env_kwargs[::2], args.env_kwargs[1::2])),
        )
    except ValueError as error:
        parser.error(str(error))
    seeds = args.seeds or ([0, 1] if args.small else [0, 1, 2, 3, 4])
    out = (args.out / args.experiment).resolve()  # absolute: a cluster's workers write where the driver reads
    out.mkdir(parents=True, exist_ok=True)
    analysis = workspace_analysis if args.experiment == "workspace" else algorithms_analysis
    try:
        summary = analysis(base, seeds, out, address=args.address, max_parallel=args.jobs)
    except SweepFailed as error:
        sys.exit(f"{error}\nthe figures need every run; the table: {out / 'sweep.csv'}")
    except KeyboardInterrupt:
        sys.exit(130)  # (the sweep said what it left, and that the same command resumes it)
    print(f"{out}: mean over seeds {seeds}, {base.steps} control steps per run")
    print(summary.to_string())


if __name__ == "__main__":
    main()
