"""Resuming a run: the env and the simulated robot taken up exactly, checkpoints verified, damaged ones refused."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3.common.save_util import load_from_pkl

from minitaur_env.backends.base import MotorLimits, RobotBackend
from train.train import LATEST, NEW, PREVIOUS, CheckpointError, TrainConfig, TrainingRun, main

TINY = dict(learning_starts=30, net_arch=(8,), batch_size=8, episode_s=0.7, threads=1)  # 35-step episodes
TINY_ARGS = ["--learning-starts", "30", "--net-arch", "8", "--batch-size", "8", "--episode-s", "0.7", "--no-progress-bar"]


def walk(env, steps: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for action in rng.uniform(-1, 1, (steps, 8)):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()


# --- The env ------------------------------------------------------------------------------------------------------


def test_a_restored_env_takes_up_the_robot_where_it_stood_and_steps_on_exactly(make_env, tmp_path):
    env = make_env(workspace="medium")
    env.reset(seed=0)
    env.unwrapped.human_effort.falls = 3  # counters to carry over
    walk(env, 130)
    assert env.unwrapped.save_resume_state(tmp_path) is True
    before = env.unwrapped.backend.read_state()
    resumed = make_env(workspace="medium")
    assert resumed.unwrapped.restore_resume_state(tmp_path) is True
    obs, info = resumed.reset(seed=5)  # SB3 seeds the first reset: it must not rebuild the world
    assert info["reset_kind"] == "resume" and info["reset_time_s"] == 0.0
    assert (info["x"], info["y"], info["yaw"]) == (before.position[0], before.position[1], before.yaw)
    assert info["human_effort"] == env.unwrapped.human_effort.as_dict()  # nothing counted: no manual reset
    assert info["human_effort"]["falls"] == 3 and info["human_effort"]["manual_resets"] == 0
    # The original robot, reset where it stands, and the restored one step on identically.
    original_obs, original_info = env.reset()
    assert original_info["reset_kind"] == "continue"
    np.testing.assert_array_equal(obs, original_obs)
    actions = np.random.default_rng(1).uniform(-1, 1, (60, 8))
    for action in actions:
        np.testing.assert_array_equal(resumed.step(action)[0], env.step(action)[0])


def test_a_resumed_reset_keeps_the_task_and_counts_no_switch(make_env, tmp_path):
    env = make_env(tasks=2, workspace="medium")
    env.reset(seed=0)
    env.unwrapped.reset(options={"task": "backward"})
    env.unwrapped._task = np.array([-1.0, 0.0, 0.0])  # the episode under way was backward
    env.unwrapped.save_resume_state(tmp_path)
    resumed = make_env(tasks=2, workspace="medium")
    resumed.unwrapped.restore_resume_state(tmp_path)
    _, info = resumed.reset()
    assert info["task"] == "backward" and info["task_switched"] is False
    assert info["human_effort"]["task_switches"] == env.unwrapped.human_effort.task_switches


def test_restoring_is_for_a_new_env_and_a_damaged_state_is_named(make_env, tmp_path):
    env = make_env()
    env.reset(seed=0)
    env.unwrapped.save_resume_state(tmp_path)
    with pytest.raises(RuntimeError, match="new env"):
        env.unwrapped.restore_resume_state(tmp_path)
    (tmp_path / "env.json").write_text((tmp_path / "env.json").read_text()[:40])
    with pytest.raises(ValueError, match="env.json is damaged"):
        make_env().unwrapped.restore_resume_state(tmp_path)
    with pytest.raises(FileNotFoundError, match="env.json"):
        make_env().unwrapped.restore_resume_state(tmp_path / "nowhere")


def test_a_backend_that_cannot_save_its_robot_says_so():
    class Robot(RobotBackend):  # what a real robot's backend inherits
        _send_motor_targets = advance = read_state = manual_reset = lambda self, *args: None

    robot = Robot(0.02, motor_limits=MotorLimits())
    assert robot.save_state(Path("unused")) is False
    with pytest.raises(NotImplementedError, match="cannot restore"):
        robot.restore_state(Path("unused"))


# --- A run resumed from its checkpoint ----------------------------------------------------------------------------


def buffers_and_parameters(run: TrainingRun) -> dict[str, tuple]:
    out = {}
    for task, learner in run.model.learners.items():
        buffer, n = learner.replay_buffer, learner.replay_buffer.size()
        names = ("observations", "actions", "rewards", "dones", "timeouts", "safeties")
        arrays = [getattr(buffer, name)[:n].copy() for name in names]
        with th.no_grad():
            parameters = th.cat([p.flatten() for p in learner.policy.parameters()]).numpy().copy()
        out[task] = (n, arrays, parameters)
    return out


def test_a_run_resumed_at_an_episode_end_is_indistinguishable_from_an_unbroken_one(tmp_path):
    config = TrainConfig(steps=140, checkpoint_every=1000, **TINY)
    unbroken = TrainingRun(config, out=tmp_path / "unbroken").learn(progress_bar=False)
    unbroken.close()
    first = TrainingRun(dataclasses.replace(config, steps=70), out=tmp_path / "broken").learn(progress_bar=False)
    first.close()
    assert pd.read_csv(first.folder / "episodes.csv")["end"].tolist() == ["time_limit", "time_limit"]  # an episode end
    resumed = TrainingRun(config, out=tmp_path / "broken", resume=True)
    assert resumed.resumed_from == 70
    resumed.learn(progress_bar=False)
    resumed.close()
    expected, got = buffers_and_parameters(unbroken), buffers_and_parameters(resumed)
    for task in expected:
        assert got[task][0] == expected[task][0] == resumed.model.learners[task].num_timesteps
        for a, b in zip(got[task][1], expected[task][1]):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(got[task][2], expected[task][2])  # gradient steps, sampling: the same
    columns = ["episode", "task", "timestep", "steps", "return", "end", "reset_kind", "x_end", "y_end"]
    pd.testing.assert_frame_equal(
        pd.read_csv(resumed.folder / "episodes.csv")[columns], pd.read_csv(unbroken.folder / "episodes.csv")[columns]
    )


@pytest.fixture(scope="module")
def checkpointed_run(tmp_path_factory) -> Path:
    """A run of 120 steps with checkpoints at 60 (the previous one) and 120 (the latest), both mid-episode."""
    config = TrainConfig(steps=120, checkpoint_every=60, **TINY)
    run = TrainingRun(config, out=tmp_path_factory.mktemp("runs")).learn(progress_bar=False)
    run.close()
    return run.folder


def copy_run(folder: Path, tmp_path: Path) -> Path:
    shutil.copytree(folder, tmp_path / folder.name)
    return tmp_path / folder.name


def resume(folder: Path, steps: int = 150) -> TrainingRun:
    return TrainingRun(TrainConfig(steps=steps, **TINY), out=folder.parent, resume=True)


def test_the_checkpoints_hold_every_step_and_the_episode_under_way(checkpointed_run):
    for name, step in ((LATEST, 120), (PREVIOUS, 60)):
        folder = checkpointed_run / name
        assert json.loads((folder / "state.json").read_text())["num_timesteps"] == step
        meta = json.loads((folder / "multitask.json").read_text())
        for task, steps in meta["num_timesteps"].items():  # no transition lost at the checkpoint
            assert load_from_pkl(folder / f"{task}_buffer.pkl").size() == steps
        episodes = pd.read_csv(folder / "episodes.csv")
        assert episodes["steps"].sum() == step and episodes["end"].iloc[-1] in ("in_progress", "unfinished")
    assert pd.read_csv(checkpointed_run / "checkpoint.prev" / "episodes.csv")["end"].iloc[-1] == "in_progress"


def test_a_resumed_run_closes_the_interrupted_episode_and_accounts_for_every_step(checkpointed_run, tmp_path):
    folder = copy_run(checkpointed_run, tmp_path)
    under_way = pd.read_csv(folder / LATEST / "episodes.csv").iloc[-1]
    run = resume(folder)
    assert run.resumed_from == 120
    for learner in run.model.learners.values():
        assert learner.replay_buffer.size() == learner.num_timesteps
    # The robot stands where it stood at the checkpoint (the last step's position), not at the centre.
    position = run.env.unwrapped.backend.read_state().position
    assert (position[0], position[1]) == (under_way["x_end"], under_way["y_end"]) and np.hypot(*position[:2]) > 0.01
    run.learn(progress_bar=False)
    run.close()
    episodes = pd.read_csv(folder / "episodes.csv")
    assert episodes["steps"].sum() == 150 == run.model.num_timesteps
    interrupted = episodes[episodes["end"] == "interrupted"]
    assert len(interrupted) == 1 and interrupted["reset_kind"].tolist() == ["resume"]
    assert interrupted["timestep"].tolist() == [120] and interrupted["manual_resets"].tolist() == [0]
    assert episodes["episode"].tolist() == list(range(len(episodes)))
    assert (folder / "logs" / "segment1").is_dir()


def damage_truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.parametrize(
    ("damage", "file"),
    [
        (damage_truncate, "forward.zip"),
        (damage_truncate, "backward_buffer.pkl"),
        (damage_truncate, "multitask.json"),
        (damage_truncate, "state.json"),
        (damage_truncate, "episodes.csv"),
        (damage_truncate, "env/robot.bullet"),
        (Path.unlink, "forward_buffer.pkl"),
    ],
)
def test_a_damaged_latest_checkpoint_falls_back_to_the_previous_one(checkpointed_run, tmp_path, capsys, damage, file):
    folder = copy_run(checkpointed_run, tmp_path)
    damage(folder / LATEST / file)
    run = resume(folder)
    warning = capsys.readouterr().err.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith("warning: checkpoint: ") and file.split("/")[-1] in warning[0]
    assert "resuming from checkpoint.prev at step 60" in warning[0]
    assert run.resumed_from == 60
    for learner in run.model.learners.values():
        assert learner.replay_buffer.size() == learner.num_timesteps
    assert (folder / "checkpoint.damaged").is_dir() and not (folder / LATEST).exists()  # kept out of the rotation
    run.learn(progress_bar=False)
    run.close()
    # 60 was resumed from, 120 written on the way: the damaged one never came back into the rotation.
    assert json.loads((folder / PREVIOUS / "state.json").read_text())["num_timesteps"] == 120
    assert json.loads((folder / LATEST / "state.json").read_text())["num_timesteps"] == 150
    assert pd.read_csv(folder / "episodes.csv")["steps"].sum() == 150


def test_with_both_checkpoints_damaged_the_resume_stops_with_a_one_line_error(checkpointed_run, tmp_path, capsys):
    folder = copy_run(checkpointed_run, tmp_path)
    (folder / LATEST / "backward_buffer.pkl").unlink()
    damage_truncate(folder / PREVIOUS / "path.csv")
    before = sorted(p.name for p in folder.iterdir())
    with pytest.raises(CheckpointError, match="missing replay buffer backward_buffer.pkl.*path.csv is truncated"):
        resume(folder)
    argv = ["--out", str(tmp_path), "--steps", "150", "--resume", *TINY_ARGS]
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    message = str(stopped.value.code)
    assert message.startswith("error: cannot resume") and "\n" not in message
    assert sorted(p.name for p in folder.iterdir()) == before  # nothing written over


def test_an_interrupted_rotation_is_taken_up_from_the_new_checkpoint(checkpointed_run, tmp_path):
    # A kill between the renames: the latest went to .prev, the new one is whole but not yet renamed.
    folder = copy_run(checkpointed_run, tmp_path)
    shutil.rmtree(folder / PREVIOUS)
    (folder / LATEST).rename(folder / NEW)
    run = resume(folder)
    assert run.resumed_from == 120 and (folder / LATEST).is_dir() and not (folder / NEW).exists()
    run.close()


def test_a_resume_without_a_checkpoint_is_refused_and_writes_nothing(tmp_path):
    config = TrainConfig(steps=40, checkpoint_every=1000, **TINY)
    TrainingRun(config, out=tmp_path).close()  # configured, killed before its first checkpoint
    folder = tmp_path / config.run_name
    before = {str(p): p.stat().st_mtime_ns for p in folder.rglob("*")}
    with pytest.raises(SystemExit) as stopped:
        main(["--out", str(tmp_path), "--steps", "40", "--resume", *TINY_ARGS])
    assert "nothing to resume" in str(stopped.value.code) and "no checkpoint" in str(stopped.value.code)
    assert {str(p): p.stat().st_mtime_ns for p in folder.rglob("*")} == before
    with pytest.raises(SystemExit, match="config.json does not exist"):
        main(["--out", str(tmp_path / "elsewhere"), "--resume", *TINY_ARGS])
    (folder / "config.json").write_text((folder / "config.json").read_text()[:30])
    with pytest.raises(SystemExit, match="config.json is damaged") as stopped:
        main(["--out", str(tmp_path), "--resume", *TINY_ARGS])
    assert "\n" not in str(stopped.value.code)


def test_run_files_without_a_configuration_are_not_written_over(tmp_path):
    folder = tmp_path / TrainConfig().run_name
    folder.mkdir()
    (folder / "episodes.csv").write_text("precious\n")
    with pytest.raises(SystemExit) as stopped:
        main(["--out", str(tmp_path), "--steps", "40", *TINY_ARGS])
    assert "holds run files (episodes.csv) but no config.json" in str(stopped.value.code)
    assert (folder / "episodes.csv").read_text() == "precious\n"
    assert sorted(p.name for p in folder.iterdir()) == ["episodes.csv"]
