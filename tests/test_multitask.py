"""The multi-task learner: one SafeSAC per task on one robot, separation, save/load, human-effort accounting."""

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_safe import HumanEffortCallback, MultiTaskSafeSAC, SafeSAC
from sb3_safe.common.callbacks import EPISODE_COLUMNS, PATH_COLUMNS

LEARNER = dict(learning_starts=20, batch_size=16, policy_kwargs=dict(net_arch=[16, 16]))


class Perturb(gym.Wrapper):
    """Test fixture: at chosen steps, push the torso over or carry it across the workspace edge."""

    def __init__(self, env, push_at=(), teleport_at=()):
        super().__init__(env)
        self.push_at, self.teleport_at, self.t = set(push_at), dict(teleport_at), 0

    def step(self, action):
        backend = self.env.unwrapped.backend
        if self.t in self.push_at:
            for _ in range(10):
                backend.push((0.0, 120.0, 0.0))
                backend.advance()
        if self.t in self.teleport_at:
            backend.set_torso_pose(self.teleport_at[self.t], backend.read_state().yaw)
        self.t += 1
        return self.env.step(action)


def make_env(**kwargs):
    return gym.make("MinitaurReal-v0", **{"tasks": 2, "workspace": "medium", "episode_duration_s": 0.4, **kwargs})


class Recorder(BaseCallback):
    """Per step: the acting learner's task, the reward, and a fingerprint of every learner's parameters."""

    def __init__(self):
        super().__init__()
        self.steps = []

    def _on_step(self) -> bool:
        acting = self.locals["self"]
        task = next(t for t, learner in self.model.learners.items() if learner is acting)
        with th.no_grad():
            prints = {
                t: float(sum(p.abs().sum() for p in learner.policy.parameters())) for t, learner in self.model.learners.items()
            }
        self.steps.append((task, float(self.locals["rewards"][0]), prints))
        return True


def test_each_learner_gets_only_its_own_episodes_and_only_its_own_updates():
    env = Perturb(make_env(), teleport_at={15: (0.8, 0.0), 60: (-0.8, 0.0)})  # force switches both ways
    model = MultiTaskSafeSAC("MlpPolicy", env, seed=0, learner_kwargs=LEARNER)
    recorder = Recorder()
    model.learn(200, callback=recorder)
    tasks = [task for task, _, _ in recorder.steps]
    assert set(tasks) == {"forward", "backward"}
    for task, learner in model.learners.items():
        rewards = [r for t, r, _ in recorder.steps if t == task]
        assert learner.num_timesteps == learner.replay_buffer.pos == len(rewards)
        np.testing.assert_allclose(learner.replay_buffer.rewards[: len(rewards), 0], rewards, rtol=1e-6)
    # Parameters change between two steps only for the learner that acted (and then trained) at the first of them.
    for (task, _, before), (_, _, after) in zip(recorder.steps, recorder.steps[1:]):
        changed = {t for t in before if before[t] != after[t]}
        assert changed <= {task}
    assert model.num_timesteps == 200


def test_save_load_the_set_and_continue(tmp_path):
    model = MultiTaskSafeSAC("MlpPolicy", make_env(), seed=0, learner_kwargs=LEARNER)
    model.learn(60)
    model.save(tmp_path / "set")
    loaded = MultiTaskSafeSAC.load(tmp_path / "set", env=make_env())
    obs = np.zeros((1, 120), dtype=np.float32)
    for task in model.tasks:
        np.testing.assert_array_equal(model.predict(obs, task=task)[0], loaded.predict(obs, task=task)[0])
        assert loaded.learners[task].replay_buffer.pos == model.learners[task].replay_buffer.pos
        assert loaded.learners[task].lagrange_multiplier == model.learners[task].lagrange_multiplier
    loaded.learn(40)
    assert loaded.num_timesteps == 100
    with pytest.raises(ValueError, match="sideways"):
        loaded.predict(obs, task="sideways")


def test_boundary_truncation_is_a_timeout_in_the_learners_buffer():
    env = Perturb(make_env(episode_duration_s=2.0), teleport_at={10: (0.95, 0.0)})  # within 0.2 m of the +x edge, moving out
    model = MultiTaskSafeSAC("MlpPolicy", env, seed=0, learner_kwargs=LEARNER)
    effort = HumanEffortCallback()
    model.learn(30, callback=effort)
    first = effort.episodes[0]
    assert first["end"] == "boundary" and first["steps"] == 11
    buffer = model.learners[first["task"]].replay_buffer
    assert buffer.dones[10, 0] == 1 and buffer.timeouts[10, 0] == 1  # truncated: the critics bootstrap


def test_counters_and_csv_agree_with_what_happened(tmp_path):
    env = Perturb(make_env(), push_at=(5,), teleport_at={40: (1.3, 0.0)})  # a fall, then out of the workspace
    model = MultiTaskSafeSAC("MlpPolicy", env, seed=0, learner_kwargs=LEARNER)
    effort = HumanEffortCallback(tmp_path, path_every=1, save_every_episodes=1)
    model.learn(120, callback=effort)
    totals = effort.summary().loc["total"]
    truth = env.unwrapped.human_effort
    # The env's counters as of the last reset are the sum of the episodes' rows.
    last_reset = model.env.reset_infos[0]["human_effort"]
    for name in ("falls", "stand_ups", "manual_resets_out_of_workspace", "boundary_truncations", "stand_up_time_s"):
        assert totals[name] == pytest.approx(last_reset[name])
    assert totals["falls"] == 1 and totals["stand_ups"] == 1 and totals["manual_resets_out_of_workspace"] == 1
    assert totals["manual_reset_time_s"] == pytest.approx(30.0) and totals["stand_up_time_s"] > 0
    assert truth.falls == 1
    episodes = pd.read_csv(tmp_path / "episodes.csv")
    # Every step is in a row: the finished episodes and the one the run stopped in.
    assert len(episodes) == len(effort.episodes) + 1 and episodes["steps"].sum() == 120 == totals["steps"]
    assert episodes["end"].iloc[-1] == "unfinished" and episodes["episode"].tolist() == list(range(len(episodes)))
    assert episodes.loc[episodes["falls"] == 1, "end"].tolist() == ["fall"]
    assert "manual_reset_out_of_workspace" in episodes["reset_kind"].tolist()
    path = pd.read_csv(tmp_path / "path.csv")
    assert list(path.columns) == ["timestep", "episode", "x", "y", "task"] and len(path) == 120
    assert set(path["task"]) <= {"forward", "backward"}


def test_a_wrappers_time_limit_is_a_time_limit_and_only_a_fall_is_a_fall():
    # gymnasium's TimeLimit truncates without a truncation_reason: that is no fall (the env counted none).
    env = Perturb(gym.make("MinitaurReal-v0", max_episode_steps=30), push_at=(70,))
    model = SafeSAC("MlpPolicy", env, seed=0, **LEARNER)
    effort = HumanEffortCallback()
    model.learn(100, callback=effort)
    table = effort.table()
    falls = env.unwrapped.human_effort.falls
    assert falls == 1  # the push at step 70 tips the robot over
    assert (table["end"] == "fall").sum() == falls == table["falls"].sum()
    assert table["end"].iloc[:2].tolist() == ["time_limit", "time_limit"] and table["steps"].iloc[:2].tolist() == [30, 30]
    assert set(table["end"].iloc[:-1]) == {"time_limit", "fall"} and table["end"].iloc[-1] == "unfinished"
    assert table["steps"].sum() == 100 == effort.summary().loc["total", "steps"]


def test_another_env_gets_told_what_the_callback_needs():
    model = SafeSAC("MlpPolicy", gym.make("Pendulum-v1"), **LEARNER)
    with pytest.raises(ValueError, match=r"needs info\['x'\], info\['y'\].*lacks \['x', 'y', 'task'\]"):
        model.learn(5, callback=HumanEffortCallback())


def test_the_logs_get_their_last_rows_and_the_sets_log_a_step_column(tmp_path):
    model = MultiTaskSafeSAC("MlpPolicy", make_env(), seed=0, log_dir=tmp_path, learner_kwargs=LEARNER)
    model.learn(70, callback=HumanEffortCallback(), log_interval=1000)  # no dump during learn: only the final one
    trained = [task for task, learner in model.learners.items() if learner.num_timesteps > LEARNER["learning_starts"]]
    assert trained  # a precondition: some learner trained, and logged train/...
    for task, learner in model.learners.items():
        if task not in trained:  # warm-up steps only: nothing to log
            assert (tmp_path / task / "progress.csv").stat().st_size == 0
            continue
        progress = pd.read_csv(tmp_path / task / "progress.csv")
        assert progress["time/total_timesteps"].iloc[-1] == learner.num_timesteps
        assert "train/lambda" in progress.columns
    overall = pd.read_csv(tmp_path / "progress.csv")
    assert overall["time/total_timesteps"].iloc[-1] == 70 and "effort/falls" in overall.columns


def test_log_dir_gets_sb3_csv_logs_per_task_and_for_the_set(tmp_path):
    model = MultiTaskSafeSAC("MlpPolicy", make_env(), seed=0, log_dir=tmp_path, learner_kwargs=LEARNER)
    model.learn(120, callback=HumanEffortCallback(), log_interval=1)
    overall = pd.read_csv(tmp_path / "progress.csv")
    assert {"effort/falls", "effort/manual_resets", "effort/reset_time_s"} <= set(overall.columns)
    rows = {}
    for task in model.tasks:
        progress = pd.read_csv(tmp_path / task / "progress.csv")
        assert {"train/lambda", "train/safety_critic_loss", "rollout/safety_violation_rate"} <= set(progress.columns)
        rows[task] = len(progress)
    model.learn(60, log_interval=1)  # a second learn() appends to the logs, it does not start them afresh
    assert sum(len(pd.read_csv(tmp_path / task / "progress.csv")) for task in model.tasks) > sum(rows.values())
    assert len(pd.read_csv(tmp_path / "progress.csv")) > len(overall)


def test_needs_a_scheduled_env():
    with pytest.raises(ValueError, match="tasks"):
        MultiTaskSafeSAC("MlpPolicy", gym.make("MinitaurReal-v0"))


def test_four_tasks_with_a_progress_bar():
    env = gym.make("MinitaurReal-v0", tasks=4, workspace="small", episode_duration_s=0.3)
    model = MultiTaskSafeSAC("MlpPolicy", env, seed=0, learner_kwargs=LEARNER)
    model.learn(60, progress_bar=True)
    assert set(model.learners) == {"forward", "backward", "left", "right"} and model.num_timesteps == 60


def test_another_env_gets_told_what_the_multi_task_learner_needs():
    with pytest.raises(ValueError, match=r"needs a scheduled env: one with a 'tasks' attribute.*Pendulum-v1 has no 'tasks'"):
        MultiTaskSafeSAC("MlpPolicy", gym.make("Pendulum-v1"), learner_kwargs=LEARNER)
    model = MultiTaskSafeSAC("MlpPolicy", gym.make("Pendulum-v1"), tasks=("forward",), learner_kwargs=LEARNER)
    with pytest.raises(ValueError, match=r"reset info\['task'\].*lacks it"):
        model.learn(5)


def test_load_refuses_a_set_whose_saved_replay_buffer_is_missing(tmp_path):
    model = MultiTaskSafeSAC("MlpPolicy", make_env(), seed=0, learner_kwargs=LEARNER)
    model.learn(30)
    model.save(tmp_path / "with")
    model.save(tmp_path / "without", include_replay_buffers=False)
    (tmp_path / "with" / "backward_buffer.pkl").unlink()
    with pytest.raises(FileNotFoundError, match="backward_buffer.pkl not found: .*multitask.json says the replay buffers"):
        MultiTaskSafeSAC.load(tmp_path / "with", env=make_env())
    loaded = MultiTaskSafeSAC.load(tmp_path / "without", env=make_env())  # none saved: empty buffers, as recorded
    assert all(learner.replay_buffer.size() == 0 for learner in loaded.learners.values())


def test_each_learners_total_is_the_sets_after_a_save_and_load(tmp_path):
    def switching_env():  # carried across the edge at step 15: the backward task comes next
        return Perturb(make_env(), teleport_at={15: (0.8, 0.0)})

    unbroken = MultiTaskSafeSAC("MlpPolicy", switching_env(), seed=0, learner_kwargs=LEARNER)
    unbroken.learn(100)
    first = MultiTaskSafeSAC("MlpPolicy", switching_env(), seed=0, learner_kwargs=LEARNER)
    first.learn(60)
    first.save(tmp_path / "set")
    resumed = MultiTaskSafeSAC.load(tmp_path / "set", env=make_env())
    assert min(learner.num_timesteps for learner in resumed.learners.values()) > 0  # a precondition: both learned
    before = {task: learner.num_timesteps for task, learner in resumed.learners.items()}
    resumed.learn(40)
    acted = [task for task, learner in resumed.learners.items() if learner.num_timesteps > before[task]]
    assert acted  # a precondition
    for task, learner in resumed.learners.items():
        assert learner._total_timesteps == unbroken.learners[task]._total_timesteps == 100
    for task in acted:  # SB3 updates a learner's progress when it steps
        learner = resumed.learners[task]
        assert learner._current_progress_remaining == pytest.approx(1 - learner.num_timesteps / 100)


def test_the_summary_counts_the_episodes_the_env_ended_and_the_rows_cut_short(tmp_path):
    model = MultiTaskSafeSAC("MlpPolicy", make_env(), seed=0, learner_kwargs=LEARNER)
    effort = HumanEffortCallback()
    model.learn(50, callback=effort)  # 20-step episodes: two ended, one under way
    table, summary = effort.table(), effort.summary()
    assert table["end"].tolist()[-1] == "unfinished" and len(table) == 3
    assert summary.loc["total", "episodes"] == 2 and summary.loc["total", "cut_short"] == 1
    assert summary.loc["total", "steps"] == 50
    sums = table.groupby("task")[["steps", "falls", "reset_time_s"]].sum()
    pd.testing.assert_frame_equal(summary.drop(index="total")[sums.columns], sums.astype(float), check_names=False)


def test_a_table_read_back_from_csv_keeps_its_empty_reset_kinds(tmp_path):
    row = {name: 0 for name in EPISODE_COLUMNS} | dict(task="forward", end="terminated", reset_kind="", steps=3)
    pd.DataFrame([row], columns=EPISODE_COLUMNS).to_csv(tmp_path / "episodes.csv", index=False)
    effort = HumanEffortCallback()
    state = dict(finished_episodes=1, running={}, effort={})
    effort.load_state_dict(state, pd.read_csv(tmp_path / "episodes.csv"), pd.DataFrame(columns=PATH_COLUMNS))
    assert effort.episodes[0]["reset_kind"] == "" and effort.table()["reset_kind"].tolist() == [""]
    assert effort.summary().loc["total", "steps"] == 3
