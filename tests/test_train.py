"""The training script end to end, with tiny budgets and small networks: files, plots, resume, baselines."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.save_util import load_from_pkl

from sb3_safe.common.callbacks import EPISODE_COLUMNS
from train.navigate import DirectionalController, choose_gait
from train.train import EVAL_COLUMNS, TrainConfig, TrainingRun, parse_args

TINY = ["--learning-starts", "50", "--net-arch", "8", "--batch-size", "16", "--no-progress-bar"]
ROOT = Path(__file__).resolve().parents[1]


def train_command(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "train.train", "--out", str(out), *TINY, *args]


@pytest.mark.subprocess
def test_the_script_writes_its_configuration_logs_models_and_plots(tmp_path):
    command = train_command(tmp_path, "--steps", "400", "--checkpoint-every", "200", "--eval-every", "200")
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    run = tmp_path / TrainConfig().run_name
    assert run.name == "safe_sac-2task-flat-large-seed0"
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == "safe_sac" and config["tasks"] == 2 and config["workspace"] == "large"
    episodes = pd.read_csv(run / "episodes.csv")
    assert list(episodes.columns) == EPISODE_COLUMNS and len(episodes) >= 1
    assert list(pd.read_csv(run / "path.csv").columns) == ["timestep", "episode", "x", "y", "task"]
    evals = pd.read_csv(run / "eval.csv")
    assert list(evals.columns) == EVAL_COLUMNS
    assert sorted(evals["task"]) == ["backward", "backward", "forward", "forward"]  # at steps 200 and 400
    for name in ("forward.zip", "backward.zip", "multitask.json"):
        assert (run / "final" / name).exists()
    for name in ("learning_curves.png", "human_effort.png", "path.png"):
        assert (run / "plots" / name).stat().st_size > 10_000
    assert json.loads((run / "checkpoint" / "state.json").read_text())["num_timesteps"] == 400
    assert (run / "logs" / "segment0" / "forward" / "progress.csv").exists()
    # The same run again without --resume would overwrite it: refused, nothing lost.
    again = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode != 0 and "--resume" in again.stderr
    assert len(pd.read_csv(run / "episodes.csv")) == len(episodes)


def check_resumed_run(run: Path, steps: int, resumes: int) -> None:
    """What a run resumed after a kill must hold: every step in a replay buffer and in an episode row, the
    episode that each resume cut short closed as ``interrupted``, the episodes numbered on."""
    checkpoint = run / "checkpoint"
    assert json.loads((checkpoint / "state.json").read_text())["num_timesteps"] == steps
    meta = json.loads((checkpoint / "multitask.json").read_text())
    assert sum(meta["num_timesteps"].values()) == steps
    for task, task_steps in meta["num_timesteps"].items():  # no transition lost, none at any checkpoint or resume
        assert load_from_pkl(checkpoint / f"{task}_buffer.pkl").size() == task_steps
    episodes = pd.read_csv(run / "episodes.csv")
    assert episodes["steps"].sum() == steps  # the interrupted episodes and the unfinished last one included
    assert list(episodes["episode"]) == list(range(len(episodes)))
    assert episodes["timestep"].is_monotonic_increasing and episodes["timestep"].iloc[-1] == steps
    interrupted = episodes[episodes["end"] == "interrupted"]
    assert len(interrupted) <= resumes and set(interrupted["reset_kind"]) <= {"resume"}
    assert "fall" not in set(interrupted["end"]) and (episodes["manual_resets"] >= 0).all()
    assert (run / "logs" / f"segment{resumes}").is_dir() and (run / "logs" / "segment0" / "forward" / "progress.csv").exists()


@pytest.mark.subprocess
def test_a_run_killed_at_a_random_moment_resumes_from_its_checkpoint_losing_nothing(tmp_path):
    command = train_command(tmp_path, "--steps", "5000", "--checkpoint-every", "300")
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = tmp_path / TrainConfig().run_name
    state = run / "checkpoint" / "state.json"
    deadline = time.monotonic() + 240
    while not (state.exists() and json.loads(state.read_text())["num_timesteps"] >= 600):
        assert process.poll() is None and time.monotonic() < deadline, "no checkpoint at step 600"
        time.sleep(0.2)
    time.sleep(random.Random(13).uniform(0.0, 3.0))  # anywhere in the steps after it, or in the next checkpoint
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    resumed = subprocess.run(
        train_command(tmp_path, "--steps", "1200", "--resume"), cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    started = int(resumed.stdout.split("(from step ")[1].split(")")[0])
    assert started >= 600 and started % 300 == 0
    check_resumed_run(run, 1200, resumes=1)
    saved_episodes = pd.read_csv(run / "checkpoint.prev" / "episodes.csv")  # the checkpoint before the last, whole
    episodes = pd.read_csv(run / "episodes.csv")
    finished = saved_episodes[~saved_episodes["end"].isin(["in_progress", "unfinished"])]
    pd.testing.assert_frame_equal(episodes.iloc[: len(finished)], finished, check_dtype=False)


# The training script with one of its checkpoint's steps held until the test kills it: the second checkpoint's
# files written but not its state.json, the whole new checkpoint not yet swapped in, or the renames half done.
STALLED_TRAINING = """
import os, sys, time
from pathlib import Path
import train.train as tt
point, marker, argv = sys.argv[1], Path(sys.argv[2]), sys.argv[3:]
def stall():
    marker.write_text(point)
    time.sleep(600)
if point == "files_written":
    real_save = tt.save_model
    def save_model(model, folder, include_replay_buffers):
        real_save(model, folder, include_replay_buffers)
        if folder.name == tt.NEW and model.num_timesteps >= 200:
            stall()
    tt.save_model = save_model
else:
    real_replace = os.replace
    def replace(src, dst):
        if point == "before_swap" and Path(src).name == tt.LATEST:
            stall()
        real_replace(src, dst)
        if point == "between_renames" and Path(dst).name == tt.PREVIOUS:
            stall()
    os.replace = replace
tt.main(argv)
"""


@pytest.mark.subprocess
@pytest.mark.parametrize(("point", "resumed_from"), [("files_written", 100), ("before_swap", 200), ("between_renames", 200)])
def test_a_run_killed_while_a_checkpoint_is_written_resumes_from_a_whole_one(tmp_path, point, resumed_from):
    marker = tmp_path / "stalled"
    command = [sys.executable, "-c", STALLED_TRAINING, point, str(marker), *train_command(tmp_path, "--steps", "300")[3:]]
    command += ["--checkpoint-every", "100"]
    with (tmp_path / "stderr.txt").open("w") as stderr:  # a file, not a pipe: a full pipe would block the child
        process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr)
    deadline = time.monotonic() + 240
    while not marker.exists():
        assert process.poll() is None, (tmp_path / "stderr.txt").read_text()
        assert time.monotonic() < deadline, "the checkpoint at step 200 never came"
        time.sleep(0.1)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    resumed = subprocess.run(
        train_command(tmp_path, "--steps", "300", "--resume"), cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"(from step {resumed_from})" in resumed.stdout
    assert "Traceback" not in resumed.stderr and "warning" not in resumed.stderr  # nothing damaged: a kill is no damage
    run = tmp_path / TrainConfig().run_name
    check_resumed_run(run, 300, resumes=1)
    assert json.loads((run / "checkpoint.prev" / "state.json").read_text())["num_timesteps"] == 200


@pytest.mark.parametrize(("algo", "weight", "tasks"), [("sac", 1.0, 2), ("td3", 0.0, 2), ("ppo", 100.0, 1)])
def test_the_stock_baselines_train_with_a_fixed_safety_weight(tmp_path, algo, weight, tasks):
    argv = ["--algo", algo, "--safety-weight", str(weight), "--tasks", str(tasks), "--steps", "300", "--rollout-steps", "128"]
    config, _, _, _ = parse_args([*argv, *TINY, "--checkpoint-every", "1000"])
    run = TrainingRun(config, out=tmp_path).learn(progress_bar=False)
    run.close()
    assert run.model.num_timesteps >= 300
    assert (run.folder / "final" / "forward.zip").exists()
    assert run.folder.name == f"{algo}_w{weight:g}-{tasks}task-flat-large-seed0"
    # The learner's return holds the penalty w f_s; the task return, which the analysis compares, does not.
    episodes = pd.read_csv(run.folder / "episodes.csv")
    penalty = episodes["return"] - episodes["task_return"]
    assert (penalty > 0).all() if weight > 0 else (penalty == 0).all()


@pytest.mark.parametrize(
    ("field", "value"),
    [("algo", "dqn"), ("tasks", 3), ("terrain", "ice"), ("workspace", "huge"), ("steps", 0), ("safety_weight", -1.0)],
)
def test_bad_configurations_are_refused_naming_the_value(field, value):
    kwargs = {field: value}
    if field == "safety_weight":
        kwargs["algo"] = "sac"
    with pytest.raises(ValueError, match=field if field != "tasks" else "tasks must be"):
        TrainConfig(**kwargs)


def test_ppo_is_refused_for_several_tasks_and_safe_sac_for_a_fixed_weight():
    with pytest.raises(ValueError, match="on-policy"):
        TrainConfig(algo="ppo", tasks=2)
    with pytest.raises(ValueError, match="safety_weight"):
        TrainConfig(algo="safe_sac", safety_weight=1.0)


# --- Navigation ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def four_task_run(tmp_path_factory):
    """A saved, barely trained four-task run: navigation must run with any saved policies."""
    config = TrainConfig(tasks=4, steps=100, learning_starts=50, net_arch=(8,), batch_size=16)
    run = TrainingRun(config, out=tmp_path_factory.mktemp("runs")).learn(progress_bar=False)
    run.close()
    return run.folder


@pytest.mark.parametrize(
    ("yaw", "target", "gait"),
    [
        (0.0, (1.0, 0.1), "forward"),  # 6 deg off ahead
        (0.0, (-1.0, 0.1), "backward"),  # behind
        (0.0, (0.5, 1.0), "left"),
        (0.0, (0.5, -1.0), "right"),
        (np.pi / 2, (0.0, 1.0), "forward"),  # facing +y
        (np.pi, (1.0, 0.0), "backward"),
        (3.0, (-1.0, -0.2), "forward"),  # across the +-pi seam: bearing +0.34 rad
    ],
)
def test_the_directional_controller_turns_towards_the_waypoint_then_walks(yaw, target, gait):
    assert choose_gait(0.0, 0.0, yaw, np.array(target), heading_tolerance=0.35) == gait


@pytest.mark.subprocess
def test_the_waypoint_mode_runs_with_saved_policies_and_reports_each_point(four_task_run, tmp_path):
    plot = tmp_path / "navigation.png"
    command = [sys.executable, "-m", "train.navigate", "--run", str(four_task_run), "--waypoints", "0.5,0", "0,0.5"]
    command += ["--max-s", "1", "--plot", str(plot)]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "reached 0 of 2 waypoints" in result.stdout  # an untrained robot does not walk 0.5 m in 1 s
    header, *rows = (line.split() for line in result.stdout.splitlines() if line.strip()[:1] in ("w", "0", "1"))
    table = [dict(zip(header, row)) for row in rows]
    assert len(table) == 2 and all(0.3 < float(row["closest_m"]) <= 0.71 for row in table)
    for row in table:  # every step ran one of the four gaits
        gait_seconds = sum(float(row[f"{gait}_s"]) for gait in ("forward", "backward", "left", "right"))
        assert gait_seconds == pytest.approx(float(row["time_s"]))
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.subprocess
def test_the_interactive_mode_switches_gaits_on_keys(four_task_run):
    command = [sys.executable, "-m", "train.navigate", "--run", str(four_task_run), "--interactive"]
    result = subprocess.run(command, cwd=ROOT, input="www" + "aa" + "  " + "q", capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "{'forward': 3, 'backward': 0, 'left': 2, 'right': 0, 'stand': 2}" in result.stdout


def test_navigation_needs_the_four_tasks(tmp_path):
    run = TrainingRun(TrainConfig(steps=10, learning_starts=5, net_arch=(8,), batch_size=4), out=tmp_path)
    with pytest.raises(ValueError, match="lacks"):
        DirectionalController(run.model)
    run.close()


# --- Analysis -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("experiment", "files", "columns"),
    [
        ("workspace", ["workspace_failures.png", "workspace_failures.csv"], ["variant", "seed", "out_of_workspace"]),
        ("algorithms", ["algorithms.png", "algorithms.csv"], ["variant", "seed", "falls", "final_task_return"]),
    ],
)
@pytest.mark.subprocess
def test_the_analysis_scripts_run_in_a_tiny_configuration(tmp_path, experiment, files, columns):
    command = [sys.executable, "-m", "train.analysis", experiment, "--small", "--steps", "260", "--seeds", "0"]
    result = subprocess.run([*command, "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    out = tmp_path / experiment
    assert (out / files[0]).stat().st_size > 10_000  # the figure
    table = pd.read_csv(out / files[1])
    assert set(columns) <= set(table.columns) and len(table) == 6  # six variants, one seed
    curves = pd.read_csv(out / files[1].replace(".csv", "_curves.csv"))
    assert curves["timestep"].max() == 260 and curves["seed"].unique().tolist() == [0]
