"""Resuming a run: the env and the simulated robot taken up exactly, checkpoints verified, damaged ones refused."""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_pkl

import train.train as train_module
from minitaur_env.backends.base import MotorLimits, RobotBackend
from train.train import LATEST, NEW, PREVIOUS, CheckpointError, TrainConfig, TrainingRun, checkpoint_due, main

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


def assert_learned_the_same(resumed: TrainingRun, unbroken: TrainingRun) -> None:
    """Each learner's replay buffer, to the bit, and its parameters (gradient steps, sampling: the same)."""
    expected, got = buffers_and_parameters(unbroken), buffers_and_parameters(resumed)
    for task in expected:
        assert got[task][0] == expected[task][0] == resumed.model.learners[task].num_timesteps
        for a, b in zip(got[task][1], expected[task][1]):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(got[task][2], expected[task][2])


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
    assert_learned_the_same(resumed, unbroken)
    columns = ["episode", "task", "timestep", "steps", "return", "end", "reset_kind", "x_end", "y_end"]
    pd.testing.assert_frame_equal(
        pd.read_csv(resumed.folder / "episodes.csv")[columns], pd.read_csv(unbroken.folder / "episodes.csv")[columns]
    )


class StopAt(BaseCallback):
    """Asks ``run`` to stop at step ``step`` (as Ctrl-C does the script)."""

    def __init__(self, run: TrainingRun, step: int) -> None:
        super().__init__()
        self.run, self.step = run, step

    def _on_step(self) -> bool:
        if self.run.model.num_timesteps == self.step:
            self.run.request_stop()
        return True


def test_a_run_asked_to_stop_stops_at_the_next_episode_end_and_resumes_as_the_unbroken_one(tmp_path):
    config = TrainConfig(steps=140, checkpoint_every=1000, **TINY)  # 35-step episodes, no periodic checkpoint
    unbroken = TrainingRun(config, out=tmp_path / "unbroken").learn(progress_bar=False)
    unbroken.close()
    stopped = TrainingRun(config, out=tmp_path / "broken")
    stopped.learn(progress_bar=False, callbacks=[StopAt(stopped, 50)])
    stopped.close()
    assert stopped.stopped and stopped.checkpointed_at == 70  # the first episode end from step 50 on
    assert set(pd.read_csv(stopped.folder / LATEST / "episodes.csv")["end"]) == {"time_limit"}  # no episode under way
    assert not (stopped.folder / "final").exists()
    resumed = TrainingRun(config, out=tmp_path / "broken", resume=True)
    assert resumed.resumed_from == 70
    resumed.learn(progress_bar=False)
    resumed.close()
    assert_learned_the_same(resumed, unbroken)
    for name in ("episodes.csv", "path.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(resumed.folder / name), pd.read_csv(unbroken.folder / name))


def test_a_stop_whose_checkpoint_fails_goes_on_to_the_next_episode_end(tmp_path, monkeypatch):
    config = TrainConfig(steps=140, checkpoint_every=1000, **TINY)  # 35-step episodes, no periodic checkpoint
    checkpoint, tried = TrainingRun.checkpoint, []

    def full_disk_once(run: TrainingRun) -> bool:
        tried.append(run.model.num_timesteps)
        return False if len(tried) == 1 else checkpoint(run)  # as checkpoint() answers an OSError

    monkeypatch.setattr(TrainingRun, "checkpoint", full_disk_once)
    run = TrainingRun(config, out=tmp_path / "run")
    run.learn(progress_bar=False, callbacks=[StopAt(run, 50)])
    run.close()
    assert tried == [70, 105] and run.stopped and run.checkpointed_at == 105  # nothing lost: it stopped with one


class Killed(Exception):
    """Stands for a kill right after a checkpoint."""


def test_a_run_resumed_from_a_periodic_checkpoint_goes_on_exactly_as_the_unbroken_one(tmp_path, monkeypatch):
    # 35-step episodes; checkpoint_every=40: the periodic checkpoints come at the episode ends 70 and 105.
    config = TrainConfig(steps=140, checkpoint_every=40, **TINY)
    unbroken = TrainingRun(config, out=tmp_path / "unbroken").learn(progress_bar=False)
    unbroken.close()
    checkpoint = TrainingRun.checkpoint

    def checkpoint_then_kill(run: TrainingRun) -> bool:
        written = checkpoint(run)
        if run.model.num_timesteps == 70:
            raise Killed
        return written

    monkeypatch.setattr(TrainingRun, "checkpoint", checkpoint_then_kill)
    killed = TrainingRun(config, out=tmp_path / "broken")
    with pytest.raises(Killed):
        killed.learn(progress_bar=False)
    killed.close()
    monkeypatch.undo()
    assert json.loads((killed.folder / LATEST / "state.json").read_text())["num_timesteps"] == 70
    assert set(pd.read_csv(killed.folder / LATEST / "episodes.csv")["end"]) == {"time_limit"}  # nothing under way
    resumed = TrainingRun(config, out=tmp_path / "broken", resume=True)
    assert resumed.resumed_from == 70
    resumed.learn(progress_bar=False)
    resumed.close()
    assert_learned_the_same(resumed, unbroken)
    for task in unbroken.model.learners:
        # Each learner's total is the run's: progress_remaining (learning-rate schedules) as in the unbroken run.
        learner, reference = resumed.model.learners[task], unbroken.model.learners[task]
        assert learner._total_timesteps == reference._total_timesteps == 140
        assert learner._current_progress_remaining == reference._current_progress_remaining
    for name in ("episodes.csv", "path.csv"):  # every column: no interrupted episode, no counter that differs
        pd.testing.assert_frame_equal(pd.read_csv(resumed.folder / name), pd.read_csv(unbroken.folder / name))
    assert json.loads((resumed.folder / PREVIOUS / "state.json").read_text())["num_timesteps"] == 105


def test_checkpoints_come_at_episode_ends_or_an_episode_limit_late():
    # due at 100 (the multiple after the last checkpoint at 60), 35-step episodes
    assert not checkpoint_due(99, 60, 50, 35, episode_ended=True)
    assert checkpoint_due(100, 60, 50, 35, episode_ended=True) and checkpoint_due(120, 60, 50, 35, episode_ended=True)
    assert not checkpoint_due(120, 60, 50, 35, episode_ended=False)  # mid-episode: wait for its end
    assert checkpoint_due(135, 60, 50, 35, episode_ended=False)  # an episode that never ends: taken anyway
    assert not checkpoint_due(140, 120, 50, 35, episode_ended=True)  # taken at 120: the next is due at 150


@pytest.fixture(scope="module")
def checkpointed_run(tmp_path_factory) -> Path:
    """A run of 120 steps with checkpoints at 70 (the previous one: the first episode end after step 60) and 120
    (the latest: the end of the run, mid-episode)."""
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
    for name, step in ((LATEST, 120), (PREVIOUS, 70)):
        folder = checkpointed_run / name
        assert json.loads((folder / "state.json").read_text())["num_timesteps"] == step
        meta = json.loads((folder / "multitask.json").read_text())
        for task, steps in meta["num_timesteps"].items():  # no transition lost at the checkpoint
            assert load_from_pkl(folder / f"{task}_buffer.pkl").size() == steps
        assert pd.read_csv(folder / "episodes.csv")["steps"].sum() == step
    # The periodic one is taken at an episode end: no episode under way; only the end of the run holds one.
    assert set(pd.read_csv(checkpointed_run / PREVIOUS / "episodes.csv")["end"]) == {"time_limit"}
    assert pd.read_csv(checkpointed_run / LATEST / "episodes.csv")["end"].iloc[-1] == "unfinished"
    assert not (checkpointed_run / "final.new").exists() and (checkpointed_run / "final" / "forward.zip").is_file()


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
    # The summary counts the episodes the env ended, and the cut-short rows apart (no phantom episode per resume).
    total = run.effort.summary().loc["total"]
    cut_short = episodes["end"].isin(["interrupted", "unfinished"])
    assert total["episodes"] == (~cut_short).sum() and total["cut_short"] == cut_short.sum() == 2
    assert total["steps"] == 150


def test_a_resume_takes_up_the_next_log_segment_after_the_highest(checkpointed_run, tmp_path):
    folder = copy_run(checkpointed_run, tmp_path)
    (folder / "logs" / "segment0").rename(folder / "logs" / "segment4")  # a count would give segment1
    run = resume(folder)
    run.close()
    assert (folder / "logs" / "segment5" / "progress.csv").is_file() and not (folder / "logs" / "segment1").exists()


def damage_truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def damage_drop_a_column(path: Path) -> None:
    pd.read_csv(path).drop(columns="reset_kind").to_csv(path, index=False)


def damage_garbage(path: Path) -> None:
    path.write_bytes(b"\x80\x04not a pickle" * 10)


def damage_foreign_rng(path: Path) -> None:
    """A pickle that loads but is not a state these versions restore (as one from other torch/NumPy versions)."""
    state = pickle.loads(path.read_bytes())
    path.write_bytes(pickle.dumps({**state, "numpy": ("MT19937", "not a state"), "torch": th.zeros(3)}))


def rewrite_manifest(folder: Path) -> None:
    """Record the files as they are now in state.json: the damage passes the size and SHA-256 checks, so that the
    parsing checks behind them (zip, JSON, pickle, CSV, the RNG restore) must catch it."""
    state = json.loads((folder / "state.json").read_text())
    for relative in state["files"]:
        data = (folder / relative).read_bytes()
        state["files"][relative] = dict(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    (folder / "state.json").write_text(json.dumps(state))


@pytest.mark.parametrize(
    ("damage", "file", "manifest_rewritten"),
    [
        (damage_truncate, "forward.zip", False),
        (damage_truncate, "backward_buffer.pkl", False),
        (damage_truncate, "multitask.json", False),
        (damage_truncate, "state.json", False),
        (damage_truncate, "episodes.csv", False),
        (damage_truncate, "env/robot.bullet", False),
        (Path.unlink, "forward_buffer.pkl", False),
        # Damage that the manifest vouches for: the zip, JSON, pickle, CSV and RNG checks must catch it.
        (damage_truncate, "forward.zip", True),
        (damage_truncate, "multitask.json", True),
        (damage_garbage, "rng.pkl", True),
        (damage_drop_a_column, "episodes.csv", True),
        (damage_foreign_rng, "rng.pkl", True),
    ],
)
def test_a_damaged_latest_checkpoint_falls_back_to_the_previous_one(
    checkpointed_run, tmp_path, capsys, damage, file, manifest_rewritten
):
    folder = copy_run(checkpointed_run, tmp_path)
    damage(folder / LATEST / file)
    if manifest_rewritten:
        rewrite_manifest(folder / LATEST)
    run = resume(folder)
    warning = capsys.readouterr().err.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith("warning: checkpoint: ") and file.split("/")[-1] in warning[0]
    assert "resuming from checkpoint.prev at step 70" in warning[0]
    assert run.resumed_from == 70
    for learner in run.model.learners.values():
        assert learner.replay_buffer.size() == learner.num_timesteps
    assert (folder / "checkpoint.damaged").is_dir() and not (folder / LATEST).exists()  # kept out of the rotation
    assert sorted(p.name for p in (folder / "logs").iterdir()) == ["segment0", "segment1"]  # one new segment
    run.learn(progress_bar=False)
    run.close()
    # 70 was resumed from, 140 (the episode end after 120) written on the way: the damaged one stayed out.
    assert json.loads((folder / PREVIOUS / "state.json").read_text())["num_timesteps"] == 140
    assert json.loads((folder / LATEST / "state.json").read_text())["num_timesteps"] == 150
    assert pd.read_csv(folder / "episodes.csv")["steps"].sum() == 150


def test_checkpoints_that_pass_their_checks_but_do_not_load_write_nothing(checkpointed_run, tmp_path):
    folder = copy_run(checkpointed_run, tmp_path)
    for name in (LATEST, PREVIOUS):
        damage_foreign_rng(folder / name / "rng.pkl")
        rewrite_manifest(folder / name)
    before = {str(p): p.stat().st_mtime_ns for p in folder.rglob("*")}
    with pytest.raises(CheckpointError, match=r"checkpoint: rng.pkl does not restore.*checkpoint.prev: rng.pkl") as error:
        resume(folder)
    assert "\n" not in str(error.value)
    assert {str(p): p.stat().st_mtime_ns for p in folder.rglob("*")} == before  # no log segment, nothing renamed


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
    folder = tmp_path / TrainConfig(**TINY).run_name  # the folder of the run that main() below starts
    folder.mkdir()
    (folder / "episodes.csv").write_text("precious\n")
    with pytest.raises(SystemExit) as stopped:
        main(["--out", str(tmp_path), "--steps", "40", *TINY_ARGS])
    assert "holds run files (episodes.csv) but no config.json" in str(stopped.value.code)
    assert (folder / "episodes.csv").read_text() == "precious\n"
    assert sorted(p.name for p in folder.iterdir()) == ["episodes.csv"]


def test_a_run_whose_configuration_predates_the_safety_critic_option_resumes_with_separate_networks(
    checkpointed_run, tmp_path
):
    folder = copy_run(checkpointed_run, tmp_path)
    fields = json.loads((folder / "config.json").read_text())
    del fields["safety_critic"], fields["safety_net_arch"]  # as the code before the option wrote it
    (folder / "config.json").write_text(json.dumps(fields))
    run = resume(folder, steps=130).learn(progress_bar=False)
    run.close()
    assert run.config.safety_critic == "separate" and run.config.safety_net_arch is None
    for learner in run.model.learners.values():
        assert learner.policy.safety_critic == "separate" and len(learner.critic.q_networks) == 3
    assert run.model.num_timesteps == 130
    assert json.loads((folder / "config.json").read_text())["safety_critic"] == "separate"


def test_a_resume_without_steps_keeps_the_runs_length(checkpointed_run, tmp_path, monkeypatch):
    folder = copy_run(checkpointed_run, tmp_path)
    shutil.rmtree(folder / LATEST)  # killed after the checkpoint at 70 of its 120 steps
    lengths = []
    monkeypatch.setattr(TrainingRun, "learn", lambda run, progress_bar=True: lengths.append(run.config.steps) or run)
    main(["--out", str(tmp_path), "--resume", *TINY_ARGS])  # no --steps: not the default 60000
    assert lengths == [120] and json.loads((folder / "config.json").read_text())["steps"] == 120
    main(["--out", str(tmp_path), "--resume", "--steps", "150", *TINY_ARGS])  # given: the run is made longer
    assert lengths == [120, 150] and json.loads((folder / "config.json").read_text())["steps"] == 150


def test_a_checkpoint_that_cannot_be_written_is_skipped_in_one_line_and_training_goes_on(tmp_path, monkeypatch, capsys):
    real_save = train_module.save_model

    def save_model(model, folder: Path, include_replay_buffers: bool) -> None:
        if folder.name == NEW and model.num_timesteps == 70:
            folder.mkdir()
            (folder / "forward.zip").write_bytes(b"half")  # what the disk took before it was full
            raise OSError(errno.ENOSPC, "No space left on device")
        real_save(model, folder, include_replay_buffers)

    monkeypatch.setattr(train_module, "save_model", save_model)
    # 35-step episodes, checkpoint_every=30: checkpoints due at the episode ends 35, 70 (fails), then 105, and 120.
    run = TrainingRun(TrainConfig(steps=120, checkpoint_every=30, **TINY), out=tmp_path).learn(progress_bar=False)
    run.close()
    warning = capsys.readouterr().err.strip().splitlines()
    assert warning == [
        "warning: checkpoint at step 70 not written (OSError: [Errno 28] No space left on device); "
        "the latest checkpoint stays at step 35"
    ]
    assert not (run.folder / NEW).exists() and run.model.num_timesteps == 120
    assert json.loads((run.folder / PREVIOUS / "state.json").read_text())["num_timesteps"] == 105
    assert json.loads((run.folder / LATEST / "state.json").read_text())["num_timesteps"] == 120
    assert not list(run.folder.rglob("*.tmp"))


def test_a_hardware_run_without_its_key_is_not_called_damaged(tmp_path, monkeypatch):
    config = TrainConfig(steps=40, checkpoint_every=1000, **TINY)
    TrainingRun(config, out=tmp_path).close()
    config_file = tmp_path / config.run_name / "config.json"
    config_file.write_text(json.dumps({**json.loads(config_file.read_text()), "backend": "hardware"}))
    for name in ("MINITAUR_LINK_KEY_FILE", "MINITAUR_LINK_KEY"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(SystemExit) as stopped:
        main(["--out", str(tmp_path), "--resume", *TINY_ARGS])
    message = str(stopped.value.code)
    assert message.startswith("error: cannot resume") and "key" in message and "damaged" not in message


def test_the_gpus_random_states_are_saved_and_restored_where_cuda_is_there(monkeypatch, tmp_path):
    # No GPU here: torch's CUDA calls are stood in for, to check what is saved and what is restored.
    run = TrainingRun(TrainConfig(steps=10, checkpoint_every=1000, **TINY), out=tmp_path)  # on the CPU
    restored = []
    monkeypatch.setattr(th.cuda, "is_available", lambda: True)
    monkeypatch.setattr(th.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(th.cuda, "get_rng_state_all", lambda: [th.full((4,), 1, dtype=th.uint8), th.zeros(4, dtype=th.uint8)])
    monkeypatch.setattr(th.cuda, "set_rng_state_all", restored.append)
    state = pickle.loads(pickle.dumps(train_module.rng_state(run.model)))
    assert [t.tolist() for t in state["cuda"]] == [[1, 1, 1, 1], [0, 0, 0, 0]]
    train_module.set_rng_state(run.model, state)
    assert len(restored) == 1 and [t.tolist() for t in restored[0]] == [[1, 1, 1, 1], [0, 0, 0, 0]]
    monkeypatch.setattr(th.cuda, "device_count", lambda: 1)  # another machine: not restored, the run goes on
    train_module.set_rng_state(run.model, state)
    assert len(restored) == 1
    monkeypatch.undo()
    run.close()
