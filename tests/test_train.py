"""The training script end to end, with tiny budgets and small networks: files, plots, resume, baselines."""

from __future__ import annotations

import json
import os
import random
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.save_util import load_from_pkl

from minitaur_env.backends.hardware import terminal_operator
from sb3_safe.common.callbacks import CUT_SHORT, EPISODE_COLUMNS
from train import analysis, plots, watch
from train.analysis import band, iqm_interval
from train.navigate import DirectionalController, choose_gait
from train.sweep import run_one
from train.train import (
    EVAL_COLUMNS,
    LAMBDA_SETTINGS,
    ROOM_GUARDS,
    SETTINGS_BEFORE_THEIR_FLAGS,
    TrainConfig,
    TrainingRun,
    make_env,
    parse_args,
    resumable_folder,
    saved_config,
)

TINY = ["--learning-starts", "50", "--net-arch", "8", "--batch-size", "16", "--no-progress-bar"]
ROOT = Path(__file__).resolve().parents[1]


def test_the_room_schedulers_knobs_reach_the_training_env_and_stay_out_of_the_evaluations():
    knobs = ["--env-kwargs", "room_scheduler_kwargs", "{'practice_until_yaw_rate': 0.4}"]
    config = parse_args(knobs)[0]
    assert config.env_kwargs_extra == dict(room_scheduler_kwargs=dict(practice_until_yaw_rate=0.4))
    training = make_env(config)
    evaluation = make_env(config, tasks=None, task="left")  # one fixed task: nothing to schedule
    try:
        assert training.unwrapped.room_scheduler.practice_until_yaw_rate == 0.4
        assert evaluation.unwrapped.room_scheduler is None
    finally:
        training.close()
        evaluation.close()
    with pytest.raises(ValueError, match="room scheduler's knobs.*'paper'"):
        TrainConfig(tasks=2, env_kwargs_extra=config.env_kwargs_extra)


def test_the_room_guards_are_the_default_one_flag_away_and_an_extras_key_overrides_only_itself():
    guarded, unguarded = parse_args([])[0], parse_args(["--no-room-guards"])[0]
    guards = {**ROOM_GUARDS, "veer_margin": TrainConfig().veer_margin}
    assert guarded.room_scheduler_kwargs == guards == guarded.room_guards_kwargs
    assert unguarded.room_scheduler_kwargs == {}
    overridden = parse_args(["--env-kwargs", "room_scheduler_kwargs", "{'veer_margin': 0.25, 'practice_every': 4}"])[0]
    assert overridden.room_scheduler_kwargs == {**guards, "veer_margin": 0.25, "practice_every": 4}
    assert TrainConfig(tasks=2).room_scheduler_kwargs == {} and TrainConfig(tasks=1).room_scheduler_kwargs == {}
    env = make_env(overridden)
    try:
        scheduler = env.unwrapped.room_scheduler
        assert (scheduler.veer_margin, scheduler.practice_every, scheduler.turns_to_fit) == (0.25, 4, 2)
        assert scheduler.room_limited_walks and scheduler.reach_margin == 1.3
    finally:
        env.close()
    assert guarded.run_name != unguarded.run_name
    with pytest.raises(ValueError, match="room_guards"):
        TrainConfig(room_guards="yes")
    with pytest.raises(ValueError, match="room_scheduler_kwargs must be a dict or None, got 5"):
        TrainConfig(env_kwargs_extra=dict(room_scheduler_kwargs=5))
    with pytest.raises(ValueError, match="practise_until"):
        TrainConfig(env_kwargs_extra=dict(room_scheduler_kwargs=dict(practise_until=0.4)))
    # a knob of the user's own that clashes with a guard names the guards
    with pytest.raises(ValueError, match="practice_until_yaw_rate.*room_guards sets"):
        TrainConfig(env_kwargs_extra=dict(room_scheduler_kwargs=dict(competent_yaw_rate=0.4)))
    assert TrainConfig(room_guards=False, env_kwargs_extra=dict(room_scheduler_kwargs=dict(competent_yaw_rate=0.4)))
    # the guards' veer margin is a setting of its own, one flag away; without the guards it does not act
    wide = parse_args(["--veer-margin", "0.3"])[0]
    assert wide.room_scheduler_kwargs == {**ROOM_GUARDS, "veer_margin": 0.3} and wide.run_name != guarded.run_name
    assert parse_args(["--veer-margin", "0.3", "--no-room-guards"])[0].room_scheduler_kwargs == {}
    with pytest.raises(ValueError, match="veer_margin"):
        TrainConfig(veer_margin=-0.1)
    # competent_turns_only is a setting of its own, one flag away, and reaches the env's scheduler
    competent = parse_args(["--competent-turns-only"])[0]
    assert competent.room_scheduler_kwargs == {**guards, "competent_turns_only": True}
    assert parse_args(["--no-competent-turns-only"])[0].room_scheduler_kwargs == guards
    assert parse_args(["--no-room-guards", "--competent-turns-only"])[0].room_scheduler_kwargs == {
        "competent_turns_only": True
    }
    assert TrainConfig(tasks=2, competent_turns_only=True).room_scheduler_kwargs == {}
    env = make_env(competent)
    try:
        assert env.unwrapped.room_scheduler.competent_turns_only is True
    finally:
        env.close()
    with pytest.raises(ValueError, match="'competent_turns_only' is a setting of the run's own.*--competent-turns-only"):
        TrainConfig(env_kwargs_extra=dict(room_scheduler_kwargs=dict(competent_turns_only=True)))
    with pytest.raises(ValueError, match="competent_turns_only"):
        TrainConfig(competent_turns_only=1)
    # a run played with the paper's scheduler leaves the room's guards behind
    paper = make_env(TrainConfig(), scheduler="paper")
    try:
        assert paper.unwrapped.room_scheduler is None
    finally:
        paper.close()


def test_the_cli_is_the_configuration_and_its_keyword_overrides_reach_sac_and_the_env(tmp_path, capsys):
    argv = ["--algo", "sac", "--tasks", "2", "--algo-kwargs", "learning_rate", "3e-4", "tau", "0.01", "gamma", "0.98"]
    argv += ["policy_kwargs", "{'log_std_init': -2.0}"]
    argv += ["--env-kwargs", "fall_tilt", "0.6", "smoothness_weight", "0.002", *TINY, "--steps", "20"]
    config, _, _, _, steps_given = parse_args(argv)
    assert config.algo_kwargs == dict(learning_rate=3e-4, tau=0.01, gamma=0.98, policy_kwargs=dict(log_std_init=-2.0))
    assert steps_given
    assert config.env_kwargs_extra == dict(fall_tilt=0.6, smoothness_weight=0.002)
    run = TrainingRun(config, out=tmp_path)
    try:
        for learner in run.model.learners.values():
            assert (learner.learning_rate, learner.tau, learner.gamma) == (3e-4, 0.01, 0.98)
            assert {"net_arch": [8], "log_std_init": -2.0}.items() <= learner.policy_kwargs.items()  # added, not instead
        assert run.env.unwrapped._fall_tilt == 0.6  # noqa: SLF001
    finally:
        run.close()
    # A file of settings, which the flags override; a run's own config.json is one.
    (tmp_path / "settings.yaml").write_text("tasks: 1\nnet_arch: [16, 16]\nalgo_kwargs: {gamma: 0.9}\n")
    from_file = parse_args(["--config-file", str(tmp_path / "settings.yaml"), "--net-arch", "8"])[0]
    assert (from_file.tasks, from_file.net_arch, from_file.algo_kwargs) == (1, (8,), dict(gamma=0.9))
    assert parse_args(["--config-file", str(run.folder / "config.json")])[0] == config
    for bad, named in [
        (["--algo-kwargs", "learning_starts", "5"], "--learning-starts"),  # a setting of the run's own
        (["--env-kwargs", "no_such_knob", "1"], "no_such_knob"),
        (["--tasks", "3"], "tasks"),
        (["--config-file", str(tmp_path / "broken.yaml")], "broken.yaml"),
    ]:
        (tmp_path / "broken.yaml").write_text("tasks: [1\n")
        with pytest.raises(SystemExit) as exit_:
            parse_args(bad)
        assert exit_.value.code == 2 and named in capsys.readouterr().err


def test_runs_that_differ_in_any_setting_get_their_own_folders_and_a_default_run_a_short_name():
    assert TrainConfig().run_name == "safe_sac-4task-flat-large-seed0"
    names = {TrainConfig().run_name}
    for setting in (
        dict(lambda_estimate="replay"),
        dict(violation_tolerance=0.02),
        dict(net_arch=(64, 64)),
        dict(safety_critic="head"),
        dict(edge_walk_in_s=0.0),
        dict(learning="async"),
        dict(scheduler="paper"),
    ):
        names.add(TrainConfig(**setting).run_name)
    assert len(names) == 8  # every one its own folder
    # How long a run runs, its threads and how often it checkpoints do not move it: a resume finds it.
    assert TrainConfig(steps=100, threads=2, checkpoint_every=10, eval_every=5).run_name == TrainConfig().run_name
    assert TrainConfig(net_arch=(64, 64)).run_name == TrainConfig(net_arch=(64, 64), steps=7).run_name


def test_resume_finds_the_only_run_like_it_whatever_its_other_settings_and_refuses_to_guess_between_two(tmp_path):
    tuned = TrainConfig(net_arch=(64, 64))
    (tmp_path / tuned.run_name).mkdir()
    (tmp_path / tuned.run_name / "config.json").write_text("{}")
    (tmp_path / "safe_sac-4task-flat-large-seed0-notahash").mkdir()  # not a run folder's name: never taken
    assert resumable_folder(tmp_path, TrainConfig()) == tmp_path / tuned.run_name  # --resume alone finds it
    assert resumable_folder(tmp_path, TrainConfig(seed=1)) == tmp_path / TrainConfig(seed=1).run_name  # none: its own
    other = TrainConfig(lambda_estimate="replay")
    (tmp_path / other.run_name).mkdir()
    (tmp_path / other.run_name / "config.json").write_text("{}")
    assert resumable_folder(tmp_path, other) == tmp_path / other.run_name  # its own, exactly
    with pytest.raises(FileNotFoundError, match="2 runs like it"):
        resumable_folder(tmp_path, TrainConfig())


def test_a_hardware_run_hands_its_operator_hook_to_the_backend():
    config = TrainConfig()
    config.backend = "hardware"  # (a real hardware configuration needs the link key; only the options are read)
    requests = []
    assert config.env_kwargs(requests.append)["backend_options"]["operator"] == requests.append
    assert config.env_kwargs()["backend_options"]["operator"] is terminal_operator  # a prompt in this terminal
    assert "backend_options" not in TrainConfig().env_kwargs(requests.append)  # sim: no person is asked


def train_command(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "train.train", "--out", str(out), *TINY, *args]


@pytest.mark.subprocess
def test_the_script_writes_its_configuration_logs_models_and_plots(tmp_path):
    command = train_command(tmp_path, "--steps", "400", "--checkpoint-every", "200", "--eval-every", "200")
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    run = tmp_path / TrainConfig(learning_starts=50, net_arch=(8,), batch_size=16).run_name
    assert run.name.startswith("safe_sac-4task-flat-large-seed0-")  # TINY's settings are not the defaults
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == "safe_sac" and config["tasks"] == 4 and config["workspace"] == "large"
    assert config["scheduler"] is None and config["episode_s"] == 2.5  # None: the four tasks' room scheduler
    episodes = pd.read_csv(run / "episodes.csv")
    assert list(episodes.columns) == EPISODE_COLUMNS and len(episodes) >= 1
    assert list(pd.read_csv(run / "path.csv").columns) == ["timestep", "episode", "x", "y", "task"]
    evals = pd.read_csv(run / "eval.csv")
    assert list(evals.columns) == EVAL_COLUMNS
    assert sorted(evals["task"]) == sorted(["forward", "backward", "left", "right"] * 2)  # at steps 200 and 400
    for name in ("forward.zip", "backward.zip", "left.zip", "right.zip", "multitask.json"):
        assert (run / "final" / name).exists()
    for name in ("learning_curves.png", "human_effort.png", "path.png", "safety.png", "evaluations.png"):
        assert (run / "plots" / name).stat().st_size > 10_000
    assert json.loads((run / "checkpoint" / "state.json").read_text())["num_timesteps"] == 400
    assert (run / "logs" / "segment0" / "forward" / "progress.csv").exists()
    # The same run again without --resume would overwrite it: refused, nothing lost.
    again = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode != 0 and "--resume" in again.stderr
    assert len(pd.read_csv(run / "episodes.csv")) == len(episodes)


def check_resumed_run(run: Path, steps: int, resumes: int, resumed_from: int) -> None:
    """What a run resumed after a kill from a periodic checkpoint must hold: every step in a replay buffer and in an
    episode row, the episodes numbered on, and no episode cut short by the resume (a periodic checkpoint is taken at
    an episode end: one ended at ``resumed_from``)."""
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
    assert episodes["end"].iloc[-1] == "unfinished" and not episodes["end"].iloc[:-1].isin(CUT_SHORT).any()
    assert resumed_from in set(episodes["timestep"]) and (episodes["manual_resets"] >= 0).all()
    assert (run / "logs" / f"segment{resumes}").is_dir() and (run / "logs" / "segment0" / "forward" / "progress.csv").exists()


def logged_steps(progress: Path) -> int:
    """The set's latest ``time/total_timesteps`` in its SB3 log (0 while none, or a row is half written)."""
    try:
        return int(pd.read_csv(progress)["time/total_timesteps"].iloc[-1])
    except (FileNotFoundError, pd.errors.EmptyDataError, pd.errors.ParserError, KeyError, IndexError, ValueError):
        return 0


@pytest.mark.subprocess
@pytest.mark.parametrize("seed", [13, 14])
def test_a_run_killed_at_a_random_moment_resumes_from_its_checkpoint_losing_nothing(tmp_path, seed):
    # 35-step episodes; the set's log gets a row every 4 episodes (140 steps), the checkpoints come every 300 steps.
    command = train_command(tmp_path, "--steps", "5000", "--checkpoint-every", "300", "--episode-s", "0.7")
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = tmp_path / parse_args([*TINY, "--episode-s", "0.7"])[0].run_name
    state, progress = run / "checkpoint" / "state.json", run / "logs" / "segment0" / "progress.csv"
    # The kill comes once the log has seen a chosen step past the checkpoint after step 600 (the next checkpoint
    # included: 0-599 steps later), plus a random moment within the next log rows' steps.
    kill_at = 600 + random.Random(seed).randrange(600)
    deadline = time.monotonic() + 240
    while logged_steps(progress) < kill_at:
        assert process.poll() is None and time.monotonic() < deadline, f"step {kill_at} never logged"
        time.sleep(0.05)
    time.sleep(random.Random(seed).uniform(0.0, 0.5))
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    checkpoint_step = json.loads(state.read_text())["num_timesteps"]
    resumed = subprocess.run(
        train_command(tmp_path, "--steps", "1200", "--resume", "--episode-s", "0.7"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr
    started = int(resumed.stdout.split("(from step ")[1].split(")")[0])
    assert 600 <= started <= kill_at + 300 and started >= checkpoint_step  # (a whole checkpoint.new may be newer)
    check_resumed_run(run, 1200, resumes=1, resumed_from=started)
    saved_episodes = pd.read_csv(run / "checkpoint.prev" / "episodes.csv")  # the checkpoint before the last, whole
    episodes = pd.read_csv(run / "episodes.csv")
    pd.testing.assert_frame_equal(episodes.iloc[: len(saved_episodes)], saved_episodes, check_dtype=False)


@pytest.mark.subprocess
def test_ctrl_c_stops_the_script_at_an_episode_end_with_a_checkpoint_and_tells_how_to_continue(tmp_path):
    command = train_command(tmp_path, "--steps", "600", "--checkpoint-every", "1000", "--episode-s", "0.7")
    # Its own process group, signalled as a terminal's Ctrl-C signals every process of the job.
    process = subprocess.Popen(
        command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    run = tmp_path / parse_args([*TINY, "--episode-s", "0.7"])[0].run_name
    deadline = time.monotonic() + 240
    while logged_steps(run / "logs" / "segment0" / "progress.csv") < 140:  # learning, well before the end
        assert process.poll() is None and time.monotonic() < deadline, "step 140 never logged"
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGINT)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert "stopping at the next episode end" in stderr and "Traceback" not in stderr
    stopped_at = int(stdout.split("the checkpoint of step ")[1].split()[0])
    continued = shlex.split(stdout.split("continues with: ")[1].strip())
    assert continued[:3] == [sys.executable, "-m", "train.train"] and continued[-1] == "--resume"
    assert 140 <= stopped_at < 600
    assert json.loads((run / "checkpoint" / "state.json").read_text())["num_timesteps"] == stopped_at
    episodes = pd.read_csv(run / "checkpoint" / "episodes.csv")
    assert "unfinished" not in set(episodes["end"])
    assert episodes["timestep"].max() == stopped_at  # at an episode end (the step it ended at)
    assert not (run / "final").exists()  # not a finished run's models
    resumed = subprocess.run(continued, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"(from step {stopped_at})" in resumed.stdout
    check_resumed_run(run, 600, resumes=1, resumed_from=stopped_at)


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
@pytest.mark.parametrize(("point", "resumed_from"), [("files_written", 105), ("before_swap", 210), ("between_renames", 210)])
def test_a_run_killed_while_a_checkpoint_is_written_resumes_from_a_whole_one(tmp_path, point, resumed_from):
    # 35-step episodes: the checkpoints come at the episode ends 105 and 210 (the second one stalls), and 300.
    marker = tmp_path / "stalled"
    command = [sys.executable, "-c", STALLED_TRAINING, point, str(marker), *train_command(tmp_path, "--steps", "300")[3:]]
    command += ["--checkpoint-every", "100", "--episode-s", "0.7"]
    with (tmp_path / "stderr.txt").open("w") as stderr:  # a file, not a pipe: a full pipe would block the child
        process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr)
    deadline = time.monotonic() + 240
    while not marker.exists():
        assert process.poll() is None, (tmp_path / "stderr.txt").read_text()
        assert time.monotonic() < deadline, "the checkpoint at step 200 never came"
        time.sleep(0.1)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    resumed = subprocess.run(train_command(tmp_path, "--resume"), cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"(from step {resumed_from})" in resumed.stdout
    assert "Traceback" not in resumed.stderr and "warning" not in resumed.stderr  # nothing damaged: a kill is no damage
    run = tmp_path / parse_args([*TINY, "--episode-s", "0.7"])[0].run_name  # (resumed without repeating that)
    check_resumed_run(run, 300, resumes=1, resumed_from=resumed_from)  # 300 steps: the saved length, no --steps
    assert json.loads((run / "checkpoint.prev" / "state.json").read_text())["num_timesteps"] == 210


@pytest.mark.parametrize(("algo", "weight", "tasks"), [("sac", 1.0, 2), ("td3", 0.0, 2), ("ppo", 100.0, 1)])
def test_the_stock_baselines_train_with_a_fixed_safety_weight(tmp_path, algo, weight, tasks):
    argv = ["--algo", algo, "--safety-weight", str(weight), "--tasks", str(tasks), "--steps", "300", "--rollout-steps", "128"]
    config, _, _, _, _ = parse_args([*argv, *TINY, "--checkpoint-every", "1000"])
    run = TrainingRun(config, out=tmp_path).learn(progress_bar=False)
    run.close()
    assert run.model.num_timesteps >= 300
    assert (run.folder / "final" / "forward.zip").exists()
    assert run.folder.name.startswith(f"{algo}_w{weight:g}-{tasks}task-flat-large-seed0-")
    # The learner's return holds the penalty w f_s; the task return, which the analysis compares, does not.
    episodes = pd.read_csv(run.folder / "episodes.csv")
    penalty = episodes["return"] - episodes["task_return"]
    assert (penalty > 0).all() if weight > 0 else (penalty == 0).all()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("algo", "dqn"),
        ("tasks", 3),
        ("terrain", "ice"),
        ("workspace", "huge"),
        ("steps", 0),
        ("safety_weight", -1.0),
        ("lambda_estimate", "latest"),
        ("lambda_learning_rate", 0.0),
        ("edge_halt_s", -1.0),
        ("edge_halt_s", float("nan")),
        ("edge_tolerance_m", -0.01),
        ("edge_tolerance_m", 0.5),
        ("edge_walk_in_s", -1.0),
        ("edge_walk_in_s", float("inf")),
        ("edge_walk_in_m", -0.1),
        ("edge_walk_in_m", float("nan")),
        ("band_tolerance_m", -0.01),
        ("band_tolerance_m", 0.2),
    ],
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
    run = TrainingRun(TrainConfig(tasks=2, steps=10, learning_starts=5, net_arch=(8,), batch_size=4), out=tmp_path)
    with pytest.raises(ValueError, match="lacks"):
        DirectionalController(run.model)
    run.close()


# --- Analysis -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("experiment", "files", "columns", "variants"),
    [
        ("workspace", ["workspace_failures.png", "workspace_failures.csv"], ["variant", "seed", "out_of_workspace"], 6),
        ("algorithms", ["algorithms.png", "algorithms.csv"], ["variant", "seed", "falls", "final_task_return"], 7),
    ],
)
@pytest.mark.subprocess
def test_the_analysis_scripts_run_in_a_tiny_configuration(tmp_path, experiment, files, columns, variants):
    command = [sys.executable, "-m", "train.analysis", experiment, "--small", "--steps", "260", "--seeds", "0"]
    result = subprocess.run([*command, "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    out = tmp_path / experiment
    assert (out / files[0]).stat().st_size > 10_000  # the figure
    table = pd.read_csv(out / files[1])
    assert set(columns) <= set(table.columns) and len(table) == variants  # one seed
    curves = pd.read_csv(out / files[1].replace(".csv", "_curves.csv"))
    assert curves["timestep"].max() == 260 and curves["seed"].unique().tolist() == [0]
    if experiment == "algorithms":  # lambda over training, for the SafeSAC variants only
        lambdas = curves.groupby("variant", sort=False)["lambda"].apply(lambda values: values.notna().any())
        assert lambdas[lambdas].index.tolist() == ["SafeSAC", "SafeSAC replay lambda"]
        last = curves[curves.timestep == 260].set_index("variant")["lambda"]
        assert 0 <= last["SafeSAC"] and 0 <= last["SafeSAC replay lambda"]
        forms = {json.loads(path.read_text())["lambda_estimate"] for path in out.glob("safe_sac-*/config.json")}
        assert forms == {"critic", "replay"}


def test_the_analysis_gives_every_run_the_env_keywords_and_refuses_bad_ones(tmp_path, monkeypatch, capsys):
    bases = []
    monkeypatch.setattr(analysis, "algorithms_analysis", lambda base, *args, **kwargs: bases.append(base) or pd.DataFrame())
    analysis.main(["algorithms", "--small", "--out", str(tmp_path), "--env-kwargs", "swing_range", "0.75"])
    assert bases[0].env_kwargs_extra == {"swing_range": 0.75} and bases[0].steps == analysis.SMALL["steps"]
    for bad, named in ((["swing_range"], "NAME VALUE pairs"), (["no_such_keyword", "1"], "no_such_keyword")):
        with pytest.raises(SystemExit) as exit_:
            analysis.main(["algorithms", "--small", "--out", str(tmp_path), "--env-kwargs", *bad])
        assert exit_.value.code == 2 and named in capsys.readouterr().err


def test_an_analysis_stopped_with_ctrl_c_exits_130_without_a_traceback(tmp_path, monkeypatch):
    def stopped(*args, **kwargs):
        raise KeyboardInterrupt  # as run_sweep raises it again once it has marked the runs stopped

    monkeypatch.setattr(analysis, "workspace_analysis", stopped)
    with pytest.raises(SystemExit) as exit_:
        analysis.main(["workspace", "--small", "--out", str(tmp_path)])
    assert exit_.value.code == 130


def test_the_analysis_bands_are_the_iqm_with_a_bootstrap_interval_from_five_seeds_and_the_range_below():
    runs = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 1.0], [4.0, 1.0], [100.0, np.nan]])  # one outlier, one seed late
    fig, ax = plt.subplots()
    band(ax, np.array([0, 1]), runs, "five")
    band(ax, np.array([0, 1]), runs[:2], "two")
    five, two = ax.lines
    assert five.get_ydata()[0] == 3.0  # the mean of the middle three: the outlier does not drag it
    assert np.isnan(five.get_ydata()[1])  # the trimmed mean of a column with a seed missing is not taken
    low, high = iqm_interval(runs)
    assert 1.0 <= low[0] <= 3.0 <= high[0] <= 100.0 and np.isnan(low[1])
    np.testing.assert_array_equal(iqm_interval(runs), iqm_interval(runs))  # a seeded bootstrap
    assert two.get_ydata().tolist() == [1.5, 0.0]  # two seeds: the mean (and the min/max range)
    plt.close(fig)


ANALYSIS_RUN = dict(steps=40, checkpoint_every=1000, learning_starts=10, net_arch=(8,), batch_size=8, episode_s=0.7)


@pytest.mark.parametrize("killed", ["before_its_first_checkpoint", "with_its_state_json_damaged"])
def test_the_analysis_completes_a_run_that_has_no_checkpoint_to_resume_from(tmp_path, capsys, killed):
    config = TrainConfig(tasks=1, **ANALYSIS_RUN)
    if killed == "before_its_first_checkpoint":
        TrainingRun(config, out=tmp_path).close()  # config.json written, killed before step 40
    else:
        TrainingRun(config, out=tmp_path).learn(progress_bar=False).close()
        state = tmp_path / config.run_name / "checkpoint" / "state.json"
        state.write_text(state.read_text()[:20])
    folder = run_one(config, tmp_path)
    assert "starting it again" in capsys.readouterr().err
    assert json.loads((folder / "checkpoint" / "state.json").read_text())["num_timesteps"] == 40
    episodes = pd.read_csv(folder / "episodes.csv")
    assert episodes["steps"].sum() == 40 and not (folder / "checkpoint.damaged").exists()
    assert sorted(p.name for p in (folder / "logs").iterdir()) == ["segment0"]  # started afresh in a cleared folder
    finished = (folder / "final" / "forward.zip").stat().st_mtime_ns
    assert run_one(config, tmp_path) == folder and (folder / "final" / "forward.zip").stat().st_mtime_ns == finished


def test_the_learning_curves_leave_out_the_rows_of_episodes_cut_short(tmp_path, monkeypatch):
    rows = [
        dict(task="forward", timestep=35, steps=35, end="time_limit", ret=1.0),
        dict(task="forward", timestep=40, steps=5, end="interrupted", ret=100.0),
        dict(task="forward", timestep=75, steps=35, end="fall", ret=3.0),
        dict(task="forward", timestep=80, steps=5, end="unfinished", ret=200.0),
    ]
    episodes = pd.DataFrame([{name: 0.0 for name in EPISODE_COLUMNS} | row for row in rows], columns=EPISODE_COLUMNS)
    episodes["return"] = [row["ret"] for row in rows]
    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig) or path)
    plots.plot_learning_curves(episodes, tmp_path / "curves.png")
    (returns,) = figures[0].axes[0].lines
    assert returns.get_xdata().tolist() == [35, 75] and returns.get_ydata().tolist() == [1.0, 2.0]  # mean of 10


def test_the_watch_command_plays_a_runs_policies_and_records_an_mp4_per_episode_with_the_boundary(tmp_path, capsys):
    config = TrainConfig(tasks=2, steps=40, learning_starts=10, net_arch=(8,), batch_size=8, episode_s=0.3)
    TrainingRun(config, out=tmp_path).learn(progress_bar=False).close()
    run = tmp_path / config.run_name
    watch.main([str(run), "--episodes", "2", "--video", str(tmp_path / "videos"), "--size", "64x48"])
    out = capsys.readouterr().out
    assert "forward" in out and "backward" in out and "human effort: falls 0" in out  # two scheduled episodes
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [video.name for video in videos] == [f"{config.run_name}-scheduled-episode-{k}.mp4" for k in (0, 1)]
    assert all(video.stat().st_size > 1000 for video in videos)
    watch.main([str(run), "--task", "backward", "--episodes", "1", "--stochastic"])
    table = capsys.readouterr().out.splitlines()
    assert table[1].split()[1:3] == ["backward", "15"]  # one episode of 0.3 s, from the centre
    with pytest.raises(SystemExit):
        watch.main([str(run), "--task", "left"])  # not a task of the run
    with pytest.raises(SystemExit):
        watch.main([str(tmp_path / "videos")])  # not a run folder


def test_the_effort_plot_puts_the_rare_events_apart_from_the_boundary_truncations_and_marks_a_short_runs_points(
    tmp_path, monkeypatch
):
    rows = [dict(timestep=50 * (k + 1), steps=50, falls=int(k == 3), boundary_truncations=1) for k in range(12)]
    episodes = pd.DataFrame([{name: 0.0 for name in EPISODE_COLUMNS} | row for row in rows], columns=EPISODE_COLUMNS)
    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig) or path)
    plots.plot_effort(episodes, tmp_path / "effort.png")
    rare, boundary, _ = figures[0].axes
    assert [line.get_label() for line in rare.lines] == ["falls (1)", "stand-up failures (0)", "manual resets (0)"]
    assert max(rare.lines[0].get_ydata()) == 1 and max(boundary.lines[0].get_ydata()) == 12  # an axis of its own
    assert all(line.get_marker() == "o" for line in rare.lines)  # 12 episodes: points, not a bare line
    evaluations = pd.DataFrame(
        dict(timestep=[200, 200, 400, 400], task=["forward", "left"] * 2, speed_m_s=[0.1, 0.0, 0.35, 0.0])
        | dict(yaw_rate_rad_s=[0.0, 0.2, 0.0, 0.4])
    )
    plots.plot_evaluations(evaluations, tmp_path / "evaluations.png")
    walk, turn = figures[1].axes
    assert walk.lines[0].get_label() == "forward" and walk.lines[0].get_ydata().tolist() == [0.1, 0.35]
    assert turn.lines[0].get_ydata().tolist() == [0.2, 0.4]
    assert plots.plot_evaluations(evaluations.iloc[:0], tmp_path / "none.png") is None


def test_the_safety_plot_joins_each_tasks_log_segments_and_skips_runs_without_lambda(tmp_path):
    # A run killed at step 300 and resumed from its checkpoint at 200: segment 0's row at 300 is an abandoned branch.
    for segment, steps in (("segment0", [100, 200, 300]), ("segment1", [200, 300, 400])):
        for task in ("forward", "backward"):
            folder = tmp_path / "logs" / segment / task
            folder.mkdir(parents=True)
            rows = dict(
                {"time/total_timesteps": steps, "train/lambda": [0.5] * len(steps)},
                **({"train/lambda_estimate": [-0.1] * len(steps)} if task == "forward" else {}),
            )
            pd.DataFrame(rows).to_csv(folder / "progress.csv", index=False)
    (tmp_path / "logs" / "segment1" / "left").mkdir()
    (tmp_path / "logs" / "segment1" / "left" / "progress.csv").write_text("")  # a log not yet written to
    logs = plots.learner_logs(tmp_path)
    assert sorted(logs) == ["backward", "forward"]
    assert logs["forward"]["time/total_timesteps"].tolist() == [100, 200, 300, 400]
    (tmp_path / "logs" / "segment_old").mkdir()  # not a segment of the run's: ignored, not a crash
    assert plots.learner_logs(tmp_path)["forward"]["time/total_timesteps"].tolist() == [100, 200, 300, 400]
    written = plots.plot_safety(logs, tmp_path / "safety.png")
    assert written is not None and written.stat().st_size > 10_000
    baseline = {
        task: frame.drop(columns=["train/lambda", "train/lambda_estimate"], errors="ignore") for task, frame in logs.items()
    }
    assert plots.plot_safety(baseline, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_the_runs_lambda_settings_reach_every_safe_sac_learner_and_no_baseline(tmp_path):
    config = TrainConfig(
        steps=100, lambda_estimate="critic", lambda_learning_rate=0.005, violation_tolerance=0.02, net_arch=(8,), batch_size=16
    )
    run = TrainingRun(config, out=tmp_path)
    try:
        for learner in run.model.learners.values():
            assert (learner.lambda_estimate, learner.lambda_learning_rate, learner.violation_tolerance) == (
                "critic",
                0.005,
                0.02,
            )
    finally:
        run.close()
    parsed = parse_args(["--lambda-estimate", "recent", "--lambda-learning-rate", "0.01", "--violation-tolerance", "0.03"])[0]
    assert (parsed.lambda_estimate, parsed.violation_tolerance) == ("recent", 0.03)
    assert parse_args(["--violation-tolerance", "None"])[0].violation_tolerance is None
    with pytest.raises(ValueError, match="violation_tolerance"):
        TrainConfig(violation_tolerance=1.5)
    for setting in (dict(lambda_estimate="recent"), dict(violation_tolerance=0.01)):
        with pytest.raises(ValueError, match="SafeSAC's"):
            TrainConfig(algo="sac", **setting)


def test_a_saved_configuration_without_a_later_setting_resumes_with_what_its_run_ran_with(tmp_path):
    config = TrainConfig(lambda_estimate="critic", violation_tolerance=0.02, tasks=4, scheduler="room", safety_critic="head")
    config_file = tmp_path / "config.json"
    config.save(config_file)
    fields = json.loads(config_file.read_text())
    for name in SETTINGS_BEFORE_THEIR_FLAGS:
        del fields[name]  # as a run of the code before these settings wrote it
    config_file.write_text(json.dumps(fields))
    saved = saved_config(config_file)
    assert saved.lambda_settings == dict(lambda_estimate="replay", lambda_learning_rate=3e-4, violation_tolerance=None)
    assert saved.scheduler == "paper" and saved.tasks == 4  # the settings it did save are its own
    assert saved.safety_critic == "separate" and saved.safety_net_arch is None  # the safety networks of before
    assert saved.edge_halt_s == 0.0 and TrainConfig().edge_halt_s > 0  # it walked on after a stop by the edge
    assert saved.edge_tolerance_m == 0.0 and TrainConfig().edge_tolerance_m > 0  # any move out in the strip stopped it
    assert saved.edge_walk_in_s == 0.0 and TrainConfig().edge_walk_in_s > 0  # no scripted walk back in
    assert saved.edge_walk_in_m == 0.05 and saved.room_guards is False and saved.room_scheduler_kwargs == {}
    assert saved.edge_walk_in_widens is False  # its walk in went past the fixed margin
    # a walk in given through --env-kwargs before it was a setting of its own is that setting now
    fields["env_kwargs_extra"] = dict(edge_walk_in_m=0.3, fall_tilt=0.6)
    config_file.write_text(json.dumps(fields))
    saved = saved_config(config_file)
    assert saved.edge_walk_in_m == 0.3 and saved.env_kwargs_extra == dict(fall_tilt=0.6)
    assert saved.band_tolerance_m == 0.0 and TrainConfig().band_tolerance_m > 0  # any outward motion stopped a walk
    fields["env_kwargs_extra"] = dict(band_tolerance_m=0.005)  # candidate 9's runs gave it so
    config_file.write_text(json.dumps(fields))
    saved = saved_config(config_file)
    assert saved.band_tolerance_m == 0.005 and saved.env_kwargs()["band_tolerance_m"] == 0.005
    assert saved.env_kwargs_extra == {}
    assert saved.competent_turns_only is False  # the scheduler sent any turn
    assert saved.veer_margin == 0.1  # the room guards' veer margin of before (it acts only with them)
    # ...and so is competent_turns_only given through the scheduler's keywords, the others kept where they were
    fields["scheduler"] = "room"
    fields["env_kwargs_extra"] = dict(room_scheduler_kwargs=dict(competent_turns_only=True, veer_margin=0.2))
    config_file.write_text(json.dumps(fields))
    saved = saved_config(config_file)
    assert saved.competent_turns_only is True
    assert saved.env_kwargs_extra == dict(room_scheduler_kwargs=dict(veer_margin=0.2))
    # a guarded run that widened the veer margin through the scheduler's keywords resumes with its own
    fields["room_guards"] = True
    config_file.write_text(json.dumps(fields))
    assert saved_config(config_file).room_scheduler_kwargs == {**ROOM_GUARDS, "veer_margin": 0.2, "competent_turns_only": True}
    fields["env_kwargs_extra"] = dict(room_scheduler_kwargs=dict(competent_turns_only=True))
    config_file.write_text(json.dumps(fields))
    assert saved_config(config_file).env_kwargs_extra == {}
    assert set(LAMBDA_SETTINGS) < set(SETTINGS_BEFORE_THEIR_FLAGS)


def test_the_runs_safety_critic_reaches_every_safe_sac_learner(tmp_path):
    config = TrainConfig(steps=100, safety_critic="head", net_arch=(8,), batch_size=16)
    run = TrainingRun(config, out=tmp_path)
    try:
        for learner in run.model.learners.values():
            assert learner.policy.safety_critic == "head"
            assert [net[-1].out_features for net in learner.critic.q_networks] == [2, 1]
    finally:
        run.close()
    assert parse_args(["--safety-critic", "head"])[0].safety_critic == "head"
    assert parse_args(["--safety-critic", "readout"])[0].safety_critic == "readout"
    assert parse_args([])[0].safety_critic == "separate" and parse_args([])[0].safety_net_arch is None
    small = parse_args(["--safety-net-arch", "16", "8"])[0]
    assert small.safety_net_arch == (16, 8)
    small.save(tmp_path / "small.json")  # JSON holds a list: it loads back as the tuple
    assert TrainConfig.load(tmp_path / "small.json") == small
    with pytest.raises(ValueError, match="'heads'"):
        TrainConfig(safety_critic="heads")
    with pytest.raises(ValueError, match="safety_net_arch"):
        TrainConfig(safety_critic="head", safety_net_arch=(8,))
    with pytest.raises(ValueError, match=r"\(0,\)"):
        TrainConfig(safety_net_arch=(0,))
    for setting in (dict(safety_critic="head"), dict(safety_net_arch=(8,))):
        with pytest.raises(ValueError, match="SafeSAC's"):
            TrainConfig(algo="sac", **setting)


def test_the_halt_after_a_stop_by_the_edge_reaches_the_env_and_the_paper_s_walk_on_is_one_flag_away():
    assert parse_args([])[0].edge_halt_s == TrainConfig().edge_halt_s == 1.0
    paper = parse_args(["--edge-halt-s", "0"])[0]
    assert paper.edge_halt_s == 0.0 and paper.env_kwargs()["edge_halt_s"] == 0.0
    strict = parse_args(["--edge-tolerance-m", "0"])[0]
    assert strict.env_kwargs()["edge_tolerance_m"] == 0.0 and TrainConfig().env_kwargs()["edge_tolerance_m"] == 0.01
    assert TrainConfig().env_kwargs()["edge_walk_in_s"] == 4.0 and TrainConfig().env_kwargs()["edge_walk_in_m"] == 0.05
    assert TrainConfig().env_kwargs()["band_tolerance_m"] == 0.005
    paper_band = parse_args(["--band-tolerance-m", "0"])[0]
    assert paper_band.env_kwargs()["band_tolerance_m"] == 0.0 and paper_band.run_name != parse_args([])[0].run_name
    with pytest.raises(ValueError, match="--band-tolerance-m"):
        TrainConfig(env_kwargs_extra=dict(band_tolerance_m=0.005))
    assert parse_args(["--edge-walk-in-s", "0"])[0].env_kwargs()["edge_walk_in_s"] == 0.0  # the learned gaits alone
    widening = parse_args(["--edge-walk-in-widens"])[0]
    assert widening.env_kwargs()["edge_walk_in_widens"] is True and widening.run_name != parse_args([])[0].run_name
    assert parse_args(["--no-edge-walk-in-widens"])[0].env_kwargs()["edge_walk_in_widens"] is False
    with pytest.raises(ValueError, match="--edge-walk-in-widens"):
        TrainConfig(env_kwargs_extra=dict(edge_walk_in_widens=True))
    with pytest.raises(ValueError, match="edge_walk_in_widens"):
        TrainConfig(edge_walk_in_widens=1)
    env = make_env(TrainConfig(edge_halt_s=0.5, edge_walk_in_s=2.0))
    try:
        assert env.unwrapped._edge_halt_s == 0.5 and env.unwrapped._edge_walk_in_s == 2.0
    finally:
        env.close()
