"""Asynchronous learning: a learner process trains while the actor acts; weights, saves, a dead or stalled learner."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest
import torch as th
from conftest import MemoryWriter, greedy_action
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger

from sb3_safe import MultiTaskSafeSAC, SafeSAC
from sb3_safe.common.async_learning import (
    AsyncLearningMixin,
    AsyncOptions,
    BehindMonitor,
    LearnerBehindWarning,
    LearnerError,
    learner_niceness,
    to_async_options,
)
from sb3_safe.common.envs import UnsafeBandit
from train.train import PREVIOUS, SETTINGS_BEFORE_THEIR_FLAGS, TrainConfig, TrainingRun, parse_args, verify_checkpoint

BANDIT = dict(
    learning_starts=100, batch_size=64, buffer_size=500, learning_rate=1e-3, policy_kwargs=dict(net_arch=[32, 32]), seed=0
)
TINY = dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[16]), seed=0)
#: One gradient step per control step at most, published after each: lockstep's ratio, paced by :class:`Paced`.
PACED = dict(max_updates_per_step=1, publish_every=1)


def wait_for(condition, timeout_s: float = 60.0, what: str = "a condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.001)


def fingerprint(module: th.nn.Module) -> np.ndarray:
    with th.no_grad():
        return th.cat([p.flatten() for p in module.parameters()]).numpy().copy()


class Paced(BaseCallback):
    """Holds each step until the learner has taken one update per step published past ``learning_starts`` (the
    throttle's most), so that what the test asserts does not depend on how fast this machine learns (up to
    ``pace_until`` steps; ``None``: all). Records the weights the actor acts with at every step, then calls ``act``."""

    def __init__(self, act=None, pace_until: int | None = None):
        super().__init__()
        self.versions, self.actors, self.critics, self.act, self.pace_until = [], [], [], act, pace_until

    def _on_step(self) -> bool:
        model = self.model
        due = model.num_timesteps - 1 - model.learning_starts  # the steps the learner has been told of
        if due > 0 and (self.pace_until is None or model.num_timesteps <= self.pace_until):
            wait_for(lambda: model.learner_updates >= due, what=f"{due} updates")
        self.versions.append(model.weights_version)
        self.actors.append(fingerprint(model.policy.actor))
        self.critics.append(fingerprint(model.critic))
        return True if self.act is None else self.act(self)


# --- Options ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (dict(publish_every=0), "publish_every"),
        (dict(max_updates_per_step=-1), "max_updates_per_step"),
        (dict(min_updates_per_step=True), "min_updates_per_step"),
        (dict(max_updates_per_step=1, wait_for_updates_per_step=2), "must not exceed max_updates_per_step"),
        (dict(stale_after_s=0), "stale_after_s"),
        (dict(threads=1.5), "threads"),
        (dict(learner_niceness=20), "learner_niceness"),
        (dict(learner_niceness=-1), "learner_niceness"),
        (dict(bogus=1), "bogus"),
        ("fast", "fast"),
    ],
)
def test_bad_async_options_raise_value_error_naming_them(options, named):
    with pytest.raises(ValueError, match=named):
        to_async_options(options)


def test_the_learner_runs_below_an_actor_that_does_not_wait_for_it():
    assert learner_niceness(AsyncOptions()) == 10  # a robot's actor: the learner yields to it
    assert learner_niceness(AsyncOptions(max_updates_per_step=2, wait_for_updates_per_step=2)) == 0  # a sim's waits
    assert learner_niceness(AsyncOptions(wait_for_updates_per_step=2, learner_niceness=5)) == 5


@pytest.mark.skipif(not os.path.isdir("/dev/shm"), reason="Linux's shared-memory file system")
def test_replay_buffers_larger_than_the_shared_memory_room_are_refused_before_anything_starts(monkeypatch):
    import sb3_safe.common.async_learning as async_learning

    class Tiny:
        f_bavail, f_frsize = 10, 4096  # 40 KiB free

    monkeypatch.setattr(async_learning.os, "statvfs", lambda path: Tiny())
    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", buffer_size=100_000, **TINY)
    with pytest.raises(LearnerError, match=r"MiB\) in shared memory, but /dev/shm has 0 MiB free"):
        model.learn(10)
    assert model.learner is None and model.num_timesteps == 0


def test_an_error_while_the_learner_is_set_up_comes_through_unchanged_and_leaves_the_model_whole(monkeypatch):
    import sb3_safe.common.async_learning as async_learning

    def failing(*args):
        raise RuntimeError("a model it cannot send")

    monkeypatch.setattr(async_learning, "_Slot", failing)  # before the learner process or its pipe exist
    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", buffer_size=1000, **TINY)
    with pytest.raises(RuntimeError, match="a model it cannot send"):
        model.learn(10)
    assert model.learner is None and model.num_timesteps == 0


def test_learning_is_lockstep_by_default_and_checked():
    assert SafeSAC("MlpPolicy", UnsafeBandit(), **TINY).learning == "lockstep"
    assert (
        MultiTaskSafeSAC("MlpPolicy", UnsafeBandit(), tasks=("a",), learner_kwargs=dict(learning_starts=50)).learning
        == "lockstep"
    )
    with pytest.raises(ValueError, match="'sometimes'"):
        SafeSAC("MlpPolicy", UnsafeBandit(), learning="sometimes", **TINY)
    with pytest.raises(ValueError, match="learner_kwargs"):
        MultiTaskSafeSAC("MlpPolicy", UnsafeBandit(), tasks=("a",), learner_kwargs=dict(learning="async"))
    assert to_async_options(None) == AsyncOptions()


def test_train_learning_is_async_on_hardware_only_under_auto_and_old_configs_stay_lockstep():
    config = TrainConfig()
    assert config.learning == "auto" and config.learning_mode == "lockstep"  # sim
    config.backend = "hardware"  # (a real hardware configuration needs the link key; the rule is all that is read)
    assert config.learning_mode == "async"
    config.algo = "ppo"
    assert config.learning_mode == "lockstep"
    assert TrainConfig(learning="async").learning_mode == "async"
    assert TrainConfig(learning="lockstep").async_options() == dict(max_updates_per_step=2, wait_for_updates_per_step=2)
    hardware = TrainConfig()
    hardware.backend = "hardware"
    assert hardware.async_options() == dict(max_updates_per_step=2, wait_for_updates_per_step=None)  # it cannot wait
    with pytest.raises(ValueError, match="'ppo'"):
        TrainConfig(algo="ppo", tasks=1, learning="async")
    with pytest.raises(ValueError, match="'never'"):
        TrainConfig(learning="never")
    assert TrainConfig(learning="async", unthrottled=True).async_options() == dict(max_updates_per_step=None)
    assert parse_args(["--learning", "async", "--unthrottled"])[0].async_options() == dict(max_updates_per_step=None)
    with pytest.raises(ValueError, match="unthrottled is for asynchronous learning"):
        TrainConfig(unthrottled=True)  # lockstep in sim
    with pytest.raises(ValueError, match="'yes'"):
        TrainConfig(learning="async", unthrottled="yes")
    assert SETTINGS_BEFORE_THEIR_FLAGS["learning"] == "lockstep"
    assert parse_args([])[0].learning == "auto" and parse_args(["--learning", "async"])[0].learning == "async"


# --- SafeSAC ------------------------------------------------------------------------------------------------------


@pytest.mark.subprocess
def test_async_safe_sac_reaches_the_constrained_optimum_of_the_bandit():
    # As tests/test_safe_sac.py's lockstep test: reward a, safety 0.25 - a^2, the constrained optimum a = 0.5.
    safe = SafeSAC(
        "MlpPolicy",
        UnsafeBandit(),
        lambda_init=1.0,
        lambda_learning_rate=1e-2,
        learning="async",
        async_options=PACED,
        **BANDIT,
    )
    paced = Paced()
    safe.learn(1500, callback=paced)
    assert 1500 - 100 - 2 <= safe._n_updates <= 1500 - 100  # the learner's count, taken back at the end
    a_safe = greedy_action(safe)
    assert 0.25 - a_safe**2 > -0.03  # the constraint holds (to sampling noise) ...
    assert a_safe > 0.3  # ... while it still earns reward
    assert safe.lagrange_multiplier != 1.0
    assert safe.learner is None and safe.replay_buffer.safeties.flags.owndata  # an ordinary model again


@pytest.mark.subprocess
def test_the_actor_acts_with_the_learners_weights_as_they_change_and_trains_nothing_itself():
    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", async_options=PACED, **TINY)
    writer = MemoryWriter()
    model.set_logger(Logger(None, [writer]))
    before = fingerprint(model.critic)
    paced = Paced()
    model.learn(150, callback=paced)
    versions = np.array(paced.versions)
    assert np.all(np.diff(versions) >= 0) and versions[-1] >= 90  # one publication per update, taken up
    changed = [i for i in range(1, len(versions)) if versions[i] != versions[i - 1]]
    for i in changed:
        assert not np.array_equal(paced.actors[i], paced.actors[i - 1])  # a new version is new weights
    for i in set(range(1, len(versions))) - set(changed):
        np.testing.assert_array_equal(paced.actors[i], paced.actors[i - 1])  # and only then
    for critic in paced.critics:
        np.testing.assert_array_equal(critic, before)  # the actor's own critic never trains ...
    assert not np.array_equal(fingerprint(model.critic), before)  # ... the learner's comes back at the end
    assert model._n_updates == model.learner_updates >= 150 - 50 - 2
    last = writer.rows[-1]  # dumped at the last episode end (every step ends one)
    assert last["train/updates_per_step"] == pytest.approx(1.0, abs=0.05)  # paced at the throttle's cap
    assert last["train/learner_updates"] >= 150 - 50 - 3 and last["train/weights_version"] >= 90
    assert 0 <= last["train/weights_lag_updates"] <= 2 and last["train/weights_age_s"] >= 0
    pending = model.logger.name_to_value  # what the learner recorded, taken back with its state at the end
    assert pending["train/n_updates"] == model._n_updates and "train/actor_loss" in pending and "train/lambda" in pending


@pytest.mark.subprocess
def test_a_set_of_weights_being_written_or_torn_is_never_taken_up():
    from sb3_safe.common.async_learning import L_SEQ

    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", async_options=PACED, **TINY)
    checked = []

    def tamper_at_60(callback):
        if model.num_timesteps != 60:
            return True
        learner = model.learner
        os.kill(learner.process.pid, signal.SIGSTOP)  # the learner writes nothing meanwhile
        try:
            row, block = learner._learner_table[0], learner._weights[0]
            acting, seq = fingerprint(model.policy.actor), int(row[L_SEQ])
            row[L_SEQ] = seq + 1  # odd: a publication under way
            checked.append(learner.pull_weights(0, model))
            block.bytes[:64] ^= 0xFF  # a torn set: a new even sequence, but not the bytes its CRC-32 was taken of
            row[L_SEQ] = seq + 2
            checked.append(learner.pull_weights(0, model))
            np.testing.assert_array_equal(fingerprint(model.policy.actor), acting)
            block.bytes[:64] ^= 0xFF  # whole again: taken up
            checked.append(learner.pull_weights(0, model))
            row[L_SEQ] = seq  # (as the learner left it, so that its next publication counts on from there)
        finally:
            os.kill(learner.process.pid, signal.SIGCONT)
        return False  # done

    model.learn(1000, callback=Paced(act=tamper_at_60))
    assert checked == [False, False, True]


@pytest.mark.subprocess
def test_a_save_in_async_mode_holds_the_learners_networks_optimizers_alpha_and_lambda(tmp_path):
    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", async_options=PACED, lambda_learning_rate=0.05, **TINY)
    critic, log_alpha, lam = fingerprint(model.critic), float(model.log_ent_coef.item()), model.lagrange_multiplier
    seen = {}

    def save_at_120(callback):
        if model.num_timesteps == 120:
            model.save(tmp_path / "mid")
            seen.update(updates=model._n_updates, critic=fingerprint(model.critic), actor=fingerprint(model.policy.actor))
            seen.update(optimizer=model.critic.optimizer.state_dict()["state"][0]["exp_avg"].clone())
        return True

    model.learn(150, callback=Paced(act=save_at_120))
    saved = SafeSAC.load(tmp_path / "mid", env=UnsafeBandit())
    assert saved._n_updates == seen["updates"] >= 120 - 1 - 50  # the learner's count at the save
    np.testing.assert_array_equal(fingerprint(saved.critic), seen["critic"])
    np.testing.assert_array_equal(fingerprint(saved.policy.actor), seen["actor"])
    assert not np.array_equal(seen["critic"], critic)  # trained: the learner's, not the actor's untrained copy
    th.testing.assert_close(saved.critic.optimizer.state_dict()["state"][0]["exp_avg"], seen["optimizer"])
    assert float(saved.log_ent_coef.item()) != log_alpha and saved.lagrange_multiplier != lam
    assert saved.learning == "async" and saved.learner is None


@pytest.mark.subprocess
def test_a_script_without_a_main_guard_gets_a_clear_error_not_a_hang(tmp_path):
    # Spawn imports the script again in the learner process, which dies starting a process of its own. The model's
    # bytes (256-256 networks: far more than a pipe holds) must not be in the way of the actor hearing of it.
    script = tmp_path / "unguarded.py"
    script.write_text(
        textwrap.dedent(
            """
            from sb3_safe import SafeSAC
            from sb3_safe.common.envs import UnsafeBandit

            model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", learning_starts=10, seed=0)
            model.learn(20)
            """
        )
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 1
    assert "LearnerError: the asynchronous learner process died as it started" in done.stderr
    assert 'if __name__ == "__main__":' in done.stderr


@pytest.mark.subprocess
def test_a_killed_learner_stops_the_actor_at_its_next_step_with_a_clear_error():
    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", async_options=PACED, **TINY)
    killed_at, niceness = [], []

    def kill_at_80(callback):
        if model.num_timesteps == 80:
            niceness.append(os.getpriority(os.PRIO_PROCESS, model.learner.process.pid) - os.getpriority(os.PRIO_PROCESS, 0))
            os.kill(model.learner.process.pid, signal.SIGKILL)
            model.learner.process.join(30)
            killed_at.append(model.num_timesteps)
        return True

    with pytest.raises(LearnerError, match="learner process died"):
        model.learn(200, callback=Paced(act=kill_at_80))
    assert killed_at == [80] and model.num_timesteps == 80  # not one action on the dead learner's weights
    assert niceness == [min(10, 19 - os.getpriority(os.PRIO_PROCESS, 0))]  # the learner below the actor
    assert model.learner is None and model.replay_buffer.observations.flags.owndata


@pytest.mark.subprocess
def test_a_stalled_learner_warns_then_counts_as_hung():
    model = SafeSAC(
        "MlpPolicy",
        UnsafeBandit(),
        learning="async",
        async_options=dict(PACED, stale_after_s=1.0, heartbeat_timeout_s=4.0),
        **TINY,
    )
    stopped = []

    def stop_at_70(callback):
        if model.num_timesteps == 70:
            os.kill(model.learner.process.pid, signal.SIGSTOP)  # alive, but takes no step and sends no heartbeat
            stopped.append(model.num_timesteps)
        elif stopped:
            time.sleep(0.01)  # a control period: the stall lasts seconds, not millions of steps
        return True

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(LearnerError, match="no heartbeat"):
            model.learn(100_000, callback=Paced(act=stop_at_70, pace_until=70))
    behind_warnings = [w for w in caught if issubclass(w.category, LearnerBehindWarning)]
    assert len(behind_warnings) == 1 and "no weights published" in str(behind_warnings[0].message)
    assert model.learner is None


def test_a_task_that_waited_idle_is_not_stale_when_it_acts_again_and_one_the_learner_neglects_while_it_acts_is():
    # Two tasks at lockstep's 2 updates per step, one chunk of 2. While task 1 acts, the learner serves it first and
    # task 0 keeps its last chunk owed: when task 0 acts again 30 s later, it is due with weights 30 s old.
    options = AsyncOptions(publish_every=2, max_updates_per_step=2, stale_after_s=10.0)
    monitor = BehindMonitor(2, options)
    clock, published = 0.0, [0.0, 0.0]
    steps, updates = [0, 0], [0, 0]

    def step(task: int, served: bool, period_s: float = 0.02) -> str | None:
        nonlocal clock
        clock += period_s
        steps[task] += 1
        if served:  # as in lockstep pace: the actor waited for the updates of the steps before; none came since
            updates[task], published[task] = 2 * (steps[task] - 1) - 2, clock
        return monitor.record(task, steps[task], updates[task], published[task], clock)

    assert [step(0, served=True) for _ in range(200)] == [None] * 200  # due at each step, published at each
    assert [step(1, served=True) for _ in range(1500)] == [None] * 1500  # 30 s of the other task
    assert published[0] == pytest.approx(4.0) and updates[0] + 4 <= 2 * steps[0]  # task 0 owes 2 chunks
    assert step(0, served=False) is None  # its 30 s idle are not the learner's delay
    quiet = [step(0, served=False, period_s=1.0) for _ in range(9)]  # now the learner neglects it as it acts
    assert quiet == [None] * 9
    reason = step(0, served=False, period_s=1.5)  # 10.5 s of its acting without its weights
    assert reason == "no weights published for 40.5 s (stale_after_s=10.0)"
    assert step(0, served=False) is None  # warned once, until it is no longer behind
    assert step(0, served=True) is None and step(0, served=False) is None
    assert step(0, served=False, period_s=11.0) is not None


@pytest.mark.subprocess
def test_fewer_updates_per_step_than_asked_for_warn_once():
    # The throttle allows 1 update per step, the warning asks for 3: below it whatever this machine's speed.
    options = dict(PACED, min_updates_per_step=3, behind_window=20)
    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", async_options=options, **TINY)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(100, callback=Paced())
    behind = [str(w.message) for w in caught if issubclass(w.category, LearnerBehindWarning)]
    assert len(behind) == 1 and "updates per step over the last 20 steps (min_updates_per_step=3)" in behind[0]


@pytest.mark.subprocess
def test_an_actor_told_to_wait_for_the_updates_steps_no_faster_than_the_learner_learns():
    class Counting(BaseCallback):
        def __init__(self):
            super().__init__()
            self.behind = []  # (steps past learning_starts, learner updates) where the learner was more than a chunk behind

        def _on_step(self):
            past = self.model.num_timesteps - 1 - self.model.learning_starts  # the step just taken waited for these
            if self.model.learner.updates(0) < past - 1:
                self.behind.append((past, self.model.learner.updates(0)))
            return True

    options = dict(PACED, wait_for_updates_per_step=1)
    model = SafeSAC("MlpPolicy", UnsafeBandit(), learning="async", async_options=options, **TINY)
    counting = Counting()
    model.learn(150, callback=counting)  # no pacing callback: the option alone holds each step
    assert counting.behind == []
    assert model._n_updates >= 150 - 50 - 1


class AsyncSAC(AsyncLearningMixin, SAC):
    """Stock SAC with the option."""


@pytest.mark.subprocess
def test_the_mixin_gives_stock_sac_the_option(tmp_path):
    model = AsyncSAC("MlpPolicy", UnsafeBandit(), learning="async", async_options=PACED, **TINY)
    critic = fingerprint(model.critic)
    paced = Paced()
    model.learn(100, callback=paced)
    assert 100 - 50 - 2 <= model._n_updates <= 100 - 50 and paced.versions[-1] > paced.versions[0]
    for seen in paced.critics:
        np.testing.assert_array_equal(seen, critic)  # SAC's own train stood aside in the actor
    model.save(tmp_path / "sac")
    np.testing.assert_array_equal(fingerprint(SAC.load(tmp_path / "sac").critic), fingerprint(model.critic))


# --- The multi-task learner and train.train -------------------------------------------------------------------------


class TwoTaskBandit(UnsafeBandit):
    """The bandit with two scheduled tasks: "even" and "odd" episodes, named in the reset info."""

    tasks = ("even", "odd")

    def __init__(self) -> None:
        super().__init__()
        self.episodes = 0

    def reset(self, *, seed=None, options=None):
        obs, _ = super().reset(seed=seed)
        self.episodes += 1
        return obs, {"task": self.tasks[self.episodes % 2]}


@pytest.mark.subprocess
@pytest.mark.parametrize("learner_class", [SafeSAC, TD3])
def test_one_learner_process_trains_every_task_in_proportion_to_its_data(tmp_path, learner_class):
    kwargs = dict(learning_starts=20, batch_size=16, policy_kwargs=dict(net_arch=[16]))
    model = MultiTaskSafeSAC(
        "MlpPolicy",
        TwoTaskBandit(),
        learner_class=learner_class,
        seed=0,
        learner_kwargs=kwargs,
        learning="async",
        async_options=dict(max_updates_per_step=2),
    )

    class Paced2(BaseCallback):
        def _on_step(self) -> bool:
            acting = self.locals["self"]
            due = 2 * (acting.num_timesteps - 1 - acting.learning_starts)
            task = next(t for t, learner in model.learners.items() if learner is acting)
            if due > 0:
                wait_for(lambda: model.learner_updates(task) >= due, what=f"{due} updates of {task}")
            return True

    model.learn(120, callback=Paced2())
    for task, learner in model.learners.items():
        assert learner.num_timesteps == 60
        assert 2 * 40 - 2 <= learner._n_updates <= 2 * 40  # its own steps past learning_starts, twice
    model.save(tmp_path / "set")
    assert json.loads((tmp_path / "set" / "multitask.json").read_text())["learning"] == "async"
    loaded = MultiTaskSafeSAC.load(tmp_path / "set", env=TwoTaskBandit(), learner_class=learner_class)
    assert loaded.learning == "async"
    for task in model.tasks:
        np.testing.assert_array_equal(fingerprint(loaded.learners[task].policy), fingerprint(model.learners[task].policy))
    assert (
        MultiTaskSafeSAC.load(tmp_path / "set", env=TwoTaskBandit(), learner_class=learner_class, learning="lockstep").learning
        == "lockstep"
    )


@pytest.mark.subprocess
def test_train_resumes_an_async_run_from_its_checkpoint(tmp_path):
    tiny = dict(learning_starts=30, net_arch=(8,), batch_size=8, episode_s=0.7, threads=1, tasks=2, learning="async")
    first = TrainingRun(TrainConfig(steps=70, checkpoint_every=30, **tiny), out=tmp_path).learn(progress_bar=False)
    first.close()
    assert json.loads((first.folder / "config.json").read_text())["learning"] == "async"
    updates = {task: learner._n_updates for task, learner in first.model.learners.items()}
    # 35-step episodes, checkpoint_every=30: checkpoints at the episode ends 35 and 105 come while the learner runs.
    resumed = TrainingRun(TrainConfig(steps=140, checkpoint_every=30, **tiny), out=tmp_path, resume=True)
    assert resumed.resumed_from == 70 and resumed.model.learning == "async"
    assert {task: learner._n_updates for task, learner in resumed.model.learners.items()} == updates  # from the save
    resumed.learn(progress_bar=False)
    resumed.close()
    assert resumed.model.num_timesteps == 140
    for task, learner in resumed.model.learners.items():
        assert updates[task] <= learner._n_updates <= 2 * max(0, learner.num_timesteps - 30)
        assert learner.replay_buffer.size() == learner.num_timesteps
    middle = verify_checkpoint(resumed.folder / PREVIOUS, resumed.config)  # taken mid-run, its files whole
    assert middle.num_timesteps == 105 and sum(middle.learner_steps.values()) == 105


def test_a_configuration_saved_before_the_option_resumes_lockstep(tmp_path):
    config = TrainConfig(steps=40, checkpoint_every=1000, learning_starts=30, net_arch=(8,), batch_size=8, episode_s=0.7)
    run = TrainingRun(config, out=tmp_path).learn(progress_bar=False)
    run.close()
    fields = json.loads((run.folder / "config.json").read_text())
    del fields["learning"]
    (run.folder / "config.json").write_text(json.dumps(fields))
    resumed = TrainingRun(config, out=tmp_path, resume=True)
    try:
        assert resumed.config.learning == "lockstep" and resumed.model.learning == "lockstep"
    finally:
        resumed.close()
