"""Plots of a training run: learning curves per task, human effort over training, the path in the workspace;
and the path of a navigation walk.

Usage (re-plot a run folder at any time, also while it trains)::

    python -m train.plots runs/safe_sac-2task-flat-large-seed0
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: training runs headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from minitaur_env.workspace import workspace_size  # noqa: E402
from sb3_safe.common.callbacks import edge_halt_time_s, ended  # noqa: E402

#: One colour per task, the same in every figure.
TASK_COLOURS = {"forward": "tab:blue", "backward": "tab:orange", "left": "tab:green", "right": "tab:red"}
#: The rare human-effort events plotted over training (``episodes.csv`` columns), on a panel of their own: a few
#: falls or manual resets stay readable beside hundreds of boundary truncations, which have theirs.
RARE_EFFORT_CURVES = {
    "falls": "falls",
    "stand_up_failures": "stand-up failures",
    "manual_resets": "manual resets",
}
#: Under this many points a curve is drawn with markers: a short run shows its points, not a blank panel.
FEW_POINTS = 20


def _style(points: int) -> dict:
    return dict(marker="o", markersize=3) if points < FEW_POINTS else {}


def _rolling(series: pd.Series, window: int = 10) -> pd.Series:
    return series.rolling(window, min_periods=1).mean()


def _rolling_per_step(values: pd.Series, steps: pd.Series, window_steps: int = 1000) -> np.ndarray:
    """Per-step mean over the episodes of the last ``window_steps`` control steps (of this task): a run of
    one-step episodes cut short at the boundary says little about a gait's speed."""
    total = np.concatenate([[0.0], np.cumsum(steps.to_numpy(dtype=float))])
    weighted = np.concatenate([[0.0], np.cumsum((values * steps).to_numpy(dtype=float))])
    first = np.searchsorted(total, total[1:] - window_steps, side="right") - 1  # the window's first episode
    first = np.clip(first, 0, None)
    return (weighted[1:] - weighted[first]) / (total[1:] - total[first])


def plot_learning_curves(episodes: pd.DataFrame, path: Path) -> Path:
    """Return and speed along the task direction (turns: yaw rate) per task against control steps, of the episodes
    the env ended (not the part of one that a stop or a resume cut short)."""
    fig, (ax_return, ax_speed) = plt.subplots(1, 2, figsize=(11, 4))
    for task, rows in ended(episodes).groupby("task"):
        colour, style = TASK_COLOURS.get(task), _style(len(rows))
        turning = task in ("left", "right")
        speed = rows["yaw_rate_rad_s"] * (1 if task == "left" else -1) if turning else rows["speed_m_s"]
        ax_return.plot(rows["timestep"], _rolling(rows["return"]), color=colour, label=task, **style)
        ax_speed.plot(
            rows["timestep"],
            _rolling_per_step(speed, rows["steps"]),
            color=colour,
            label=f"{task} ({'rad/s' if turning else 'm/s'})",
            **style,
        )
    ax_return.set(xlabel="control steps (all tasks)", ylabel="episode return (mean of 10)", title="Return")
    ax_speed.set(
        xlabel="control steps (all tasks)", ylabel="speed in the task direction", title="Speed (per step, last 1000 steps)"
    )
    for ax in (ax_return, ax_speed):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # none while no episode has ended
            ax.legend()
    return _save(fig, path)


def plot_effort(episodes: pd.DataFrame, path: Path) -> Path:
    """Human effort accumulated over training, in three panels: the rare events (falls, stand-up failures, manual
    resets), the boundary truncations (hundreds, on their own axis), and the time spent resetting (and halting by
    the edge, which needs no person)."""
    fig, (ax_rare, ax_boundary, ax_time) = plt.subplots(1, 3, figsize=(15, 4))
    steps, style = episodes["timestep"], _style(len(episodes))
    for column, label in RARE_EFFORT_CURVES.items():
        ax_rare.plot(steps, episodes[column].cumsum(), label=f"{label} ({int(episodes[column].sum())})", **style)
    ax_rare.yaxis.get_major_locator().set_params(integer=True)
    total = int(episodes["boundary_truncations"].sum())
    ax_boundary.plot(steps, episodes["boundary_truncations"].cumsum(), color="tab:purple", label=f"in all ({total})", **style)
    ax_time.plot(steps, episodes["stand_up_time_s"].cumsum() / 60, label="standing up", **style)
    ax_time.plot(steps, episodes["manual_reset_time_s"].cumsum() / 60, label="manual resets", **style)
    ax_time.plot(steps, edge_halt_time_s(episodes).cumsum() / 60, label="halting by the edge (no person)", **style)
    ax_rare.set(xlabel="control steps (all tasks)", ylabel="count", title="Falls and manual resets, accumulated")
    ax_boundary.set(xlabel="control steps (all tasks)", ylabel="count", title="Boundary truncations, accumulated")
    ax_time.set(xlabel="control steps (all tasks)", ylabel="minutes", title="Time spent resetting, accumulated")
    for ax in (ax_rare, ax_boundary, ax_time):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_evaluations(evaluations: pd.DataFrame, path: Path) -> Path | None:
    """The deterministic evaluations (``eval.csv``): each task's mean speed in its direction (turns: yaw rate
    towards their side) against the run's control steps (``None``: no evaluation yet)."""
    if evaluations.empty:
        return None
    fig, (ax_walk, ax_turn) = plt.subplots(1, 2, figsize=(11, 4))
    means = evaluations.groupby(["timestep", "task"], as_index=False)[["speed_m_s", "yaw_rate_rad_s"]].mean()
    for task, rows in means.groupby("task"):
        turning = task in ("left", "right")
        values = rows["yaw_rate_rad_s"] * (1 if task == "left" else -1) if turning else rows["speed_m_s"]
        (ax_turn if turning else ax_walk).plot(
            rows["timestep"], values, color=TASK_COLOURS.get(task), label=task, marker="o", markersize=3
        )
    ax_walk.axhline(0.3, color="grey", linewidth=0.8, linestyle="--")  # the walking target of the benchmarks
    ax_walk.set(xlabel="control steps (all tasks)", ylabel="m/s", title="Deterministic evaluation: walking speed")
    ax_turn.set(xlabel="control steps (all tasks)", ylabel="rad/s", title="Deterministic evaluation: turning rate")
    for ax in (ax_walk, ax_turn):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    return _save(fig, path)


def plot_path(
    path_table: pd.DataFrame,
    episodes: pd.DataFrame,
    size: tuple[float, float],
    center: tuple[float, float],
    margin: float,
    path: Path,
) -> Path:
    """Top-down map of the torso's path inside the workspace boundary, coloured by task, falls and manual
    resets marked."""
    length, width = size
    fig, ax = plt.subplots(figsize=(10, 10 * width / length + 1))
    ax.add_patch(Rectangle((center[0] - length / 2, center[1] - width / 2), length, width, fill=False, lw=2, color="k"))
    inner = (length - 2 * margin, width - 2 * margin)
    ax.add_patch(
        Rectangle((center[0] - inner[0] / 2, center[1] - inner[1] / 2), *inner, fill=False, ls="--", color="grey", lw=1)
    )
    for (_, task), rows in path_table.groupby(["episode", "task"]):
        ax.plot(rows["x"], rows["y"], color=TASK_COLOURS.get(task), lw=0.6, alpha=0.6)
    for task, colour in TASK_COLOURS.items():
        if task in set(path_table["task"]):
            ax.plot([], [], color=colour, label=task)
    falls = episodes[episodes["end"] == "fall"]
    ax.scatter(falls["x_end"], falls["y_end"], marker="x", color="k", s=25, label=f"falls ({len(falls)})", zorder=3)
    manual = episodes[episodes["manual_resets"] > 0]
    ax.scatter(
        manual["x_end"], manual["y_end"], marker="o", facecolor="none", color="r", s=40, label=f"manual resets ({len(manual)})"
    )
    pad = 0.3
    ax.set(
        xlim=(center[0] - length / 2 - pad, center[0] + length / 2 + pad),
        ylim=(center[1] - width / 2 - pad, center[1] + width / 2 + pad),
        xlabel="x (m)",
        ylabel="y (m)",
        title=f"Path in the {length} x {width} m workspace (dashed: the boundary margin)",
        aspect="equal",
    )
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def plot_navigation(path_table: pd.DataFrame, report: pd.DataFrame, path: Path) -> Path:
    """Top-down map of a ``train.navigate`` waypoint walk: the torso's path coloured by gait, the waypoints
    (filled where reached) and the falls."""
    fig, ax = plt.subplots(figsize=(8.5, 7))
    switches = np.flatnonzero(path_table["gait"].to_numpy()[1:] != path_table["gait"].to_numpy()[:-1]) + 1
    starts = [0, *switches] if len(path_table) else []  # no steps at all where the first point is the start
    for start, end in zip(starts, [*switches, len(path_table)]):
        rows = path_table.iloc[max(start - 1, 0) : end]  # from the last point of the gait before: no gaps
        ax.plot(rows["x"], rows["y"], color=TASK_COLOURS[path_table["gait"].iloc[start]], lw=1.5)
    for gait, colour in TASK_COLOURS.items():
        ax.plot([], [], color=colour, label=gait)
    for _, point in report.iterrows():
        ax.scatter(point["x"], point["y"], s=120, marker="*", color="gold" if point["reached"] else "none", edgecolor="k")
        ax.annotate(str(point["waypoint"]), (point["x"], point["y"]), textcoords="offset points", xytext=(8, 8))
    falls = path_table[path_table["fell"].astype(bool)]  # an empty column is not boolean
    ax.scatter(falls["x"], falls["y"], marker="x", color="k", s=40, label=f"falls ({len(falls)})", zorder=3)
    ax.scatter([0.0], [0.0], marker="o", color="k", s=30, label="start (facing +x)")
    points = np.vstack([path_table[["x", "y"]].to_numpy(float), report[["x", "y"]].to_numpy(float), [[0.0, 0.0]]])
    middle, half = (points.max(0) + points.min(0)) / 2, (points.max(0) - points.min(0)).max() / 2 + 0.3
    reached = int(report["reached"].sum())
    ax.set(
        xlim=(middle[0] - half, middle[0] + half),  # square, so that a turn looks like one
        ylim=(middle[1] - half, middle[1] + half),
        xlabel="x (m)",
        ylabel="y (m)",
        title=f"Waypoints reached: {reached} of {len(report)}",
        aspect="equal",
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    return _save(fig, path)


#: The keys in a learner's ``progress.csv`` that ``safety.png`` plots, each a panel: SafeSAC's lambda and safety,
#: and SAC's entropy coefficient alpha (the other weight of the actor's loss).
SAFETY_CURVES = {
    "train/lambda": "lambda",
    "train/ent_coef": "alpha (entropy coefficient)",
    "train/lambda_estimate": "what lambda's step read (f_s: mean or quantile)",
    "rollout/recent_violation_rate": "share of recent steps with f_s < 0",
}


def learner_logs(folder: Path) -> dict[str, pd.DataFrame]:
    """Each task's SB3 log rows (``logs/segment<k>/<task>/progress.csv``, every segment in order), by task."""
    frames: dict[str, list[pd.DataFrame]] = {}
    numbered = [path for path in (folder / "logs").glob("segment*") if path.name.removeprefix("segment").isdigit()]
    for segment in sorted(numbered, key=lambda path: int(path.name.removeprefix("segment"))):
        for progress in sorted(segment.glob("*/progress.csv")):
            try:
                frame = pd.read_csv(progress)
            except (pd.errors.EmptyDataError, pd.errors.ParserError):
                continue  # a log still empty, or being written: the next redraw has it
            if "time/total_timesteps" in frame:
                frames.setdefault(progress.parent.name, []).append(frame)
    return {task: _resumed_history(parts) for task, parts in frames.items()}


def _resumed_history(segments: list[pd.DataFrame]) -> pd.DataFrame:
    """One task's log rows over its segments: a resumed segment starts again at its checkpoint's step, so the
    rows a killed segment logged after that step (a branch the run abandoned) are left out."""
    kept = []
    for segment, following in zip(segments, [*segments[1:], None]):
        if following is not None and len(following):
            segment = segment[segment["time/total_timesteps"] < following["time/total_timesteps"].iloc[0]]
        kept.append(segment)
    return pd.concat(kept, ignore_index=True)


def plot_safety(logs: dict[str, pd.DataFrame], path: Path) -> Path | None:
    """SafeSAC's lambda, SAC's alpha, the estimate of the current policy's safety that lambda's steps read, and the
    share of recent steps that violated the safety constraint, per task against the task's own control steps (those
    of the keys the logs have; ``None``: none, e.g. TD3's run)."""
    present = [key for key in SAFETY_CURVES if any(key in frame for frame in logs.values())]
    if not present:
        return None
    fig, axes = plt.subplots(1, len(present), figsize=(5 * len(present), 3.6), squeeze=False)
    for ax, key in zip(axes[0], present):
        for task, frame in logs.items():
            if key in frame:
                rows = frame[["time/total_timesteps", key]].dropna()
                ax.plot(rows["time/total_timesteps"], rows[key], color=TASK_COLOURS.get(task), label=task, **_style(len(rows)))
        if key == "train/lambda_estimate":
            ax.axhline(0.0, color="grey", linewidth=0.8)  # the constraint: the estimate >= 0
        ax.set_xlabel("the task's control steps")
        ax.set_title(SAFETY_CURVES[key], fontsize=10)
        ax.legend(fontsize=8)
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_run(folder: str | Path) -> list[Path]:
    """Write ``plots/learning_curves.png``, ``plots/human_effort.png``, ``plots/path.png``, ``plots/safety.png``
    (lambda, alpha, lambda's estimate and the recent violation rate per task, those the learners log) and, with
    evaluations, ``plots/evaluations.png`` for a run folder.

    :return: the files written (none while the run has no finished episode)
    """
    folder = Path(folder)
    config = json.loads((folder / "config.json").read_text())
    episodes_file = folder / "episodes.csv"
    if not episodes_file.exists():
        return []
    episodes = pd.read_csv(episodes_file)
    if episodes.empty:
        return []
    plots = folder / "plots"
    written = [
        plot_learning_curves(episodes, plots / "learning_curves.png"),
        plot_effort(episodes, plots / "human_effort.png"),
    ]
    path_table = pd.read_csv(folder / "path.csv")
    size = workspace_size(config["workspace"])
    written.append(plot_path(path_table, episodes, size, (0.0, 0.0), config["boundary_margin"], plots / "path.png"))
    optional = [plot_safety(learner_logs(folder), plots / "safety.png")]
    if (folder / "eval.csv").exists():
        optional.append(plot_evaluations(pd.read_csv(folder / "eval.csv"), plots / "evaluations.png"))
    return written + [path for path in optional if path is not None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder written by train.train")
    for written in plot_run(parser.parse_args().run):
        print(written)


if __name__ == "__main__":
    main()
