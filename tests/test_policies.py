"""Task policies alone (``sb3_safe.TaskPolicies``, ``train.export``): the same actions as their learner, files that
run no code when loaded, played by the watch and navigation commands, and the policies shipped in ``policies/``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from sb3_safe import MultiTaskSafeSAC, TaskPolicies
from train import export, navigate, watch
from train.train import TrainConfig, TrainingRun, make_env, saved_config

ROOT = Path(__file__).resolve().parents[1]
#: The policies shipped with the repository (``policies/README.md``).
SHIPPED = {"flat-2task": ("forward", "backward"), "flat-4task": ("forward", "backward", "left", "right")}


def observations(env: gym.Env, count: int = 20) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(-1.0, 1.0, size=(count, *env.observation_space.shape)).astype(np.float32)


@pytest.fixture
def env():
    env = gym.make("MinitaurReal-v0", tasks=2)
    yield env
    env.close()


@pytest.mark.parametrize("learner_class", [None, TD3], ids=["safe_sac", "td3"])
def test_saved_task_policies_act_exactly_as_their_learner_and_keep_none_of_its_training_state(env, tmp_path, learner_class):
    kwargs = {} if learner_class is None else dict(learner_class=learner_class)
    model = MultiTaskSafeSAC("MlpPolicy", env, learner_kwargs=dict(policy_kwargs=dict(net_arch=[16, 8])), seed=3, **kwargs)
    model.task_policies(info=dict(run="tiny")).save(tmp_path)
    loaded = TaskPolicies.load(tmp_path, env=env)
    assert loaded.tasks == ("forward", "backward") and loaded.info == {"run": "tiny"}
    assert loaded.num_timesteps == {"forward": 0, "backward": 0}
    for task in loaded.tasks:
        expected, _ = model.predict(observations(env), task=task)
        actions, _ = loaded.predict(observations(env), task=task)
        np.testing.assert_array_equal(actions, expected)
        assert env.action_space.contains(actions[0])
    saved = th.load(tmp_path / "policies.pt", weights_only=True)["actors"]["forward"]
    assert saved.keys() == model.learners["forward"].actor.state_dict().keys()  # the actor's weights, nothing else
    with pytest.raises(ValueError, match="unknown task 'left'"):
        loaded.predict(observations(env), task="left")
    other = MultiTaskSafeSAC("MlpPolicy", env, learner_kwargs=dict(policy_kwargs=dict(net_arch=[4])), seed=0, **kwargs)
    with pytest.raises(ValueError, match="one architecture"):  # a set saves one architecture for all its tasks
        TaskPolicies(dict(forward=loaded.actors["forward"], backward=other.learners["backward"].actor))


def test_task_policies_are_a_copy_that_training_on_does_not_change(env):
    model = MultiTaskSafeSAC("MlpPolicy", env, learner_kwargs=dict(policy_kwargs=dict(net_arch=[8])), seed=0)
    policies = model.task_policies()
    before, _ = policies.predict(observations(env), task="forward")
    with th.no_grad():
        for parameter in model.learners["forward"].actor.parameters():
            parameter.add_(1.0)
    after, _ = policies.predict(observations(env), task="forward")
    np.testing.assert_array_equal(after, before)
    assert not np.array_equal(model.predict(observations(env), task="forward")[0], before)


class _Payload:
    """A pickled object that would leave a file behind if loading it ran its code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_loading_refuses_files_that_hold_code_a_newer_format_or_another_envs_spaces(env, tmp_path):
    model = MultiTaskSafeSAC("MlpPolicy", env, learner_kwargs=dict(policy_kwargs=dict(net_arch=[8])), seed=0)
    model.task_policies().save(tmp_path)
    with pytest.raises(FileNotFoundError, match="no saved task policies"):
        TaskPolicies.load(tmp_path / "elsewhere")
    other = gym.make("MinitaurReal-v0", tasks=2, history_length=1)  # a shorter observation
    with pytest.raises(ValueError, match="observation space"):
        TaskPolicies.load(tmp_path, env=other)
    other.close()

    description = json.loads((tmp_path / "policies.json").read_text())
    (tmp_path / "policies.json").write_text(json.dumps(dict(description, format=99)))
    with pytest.raises(ValueError, match="format 99"):
        TaskPolicies.load(tmp_path)
    (tmp_path / "policies.json").write_text(json.dumps(description))

    marker = tmp_path / "code-ran"
    weights = th.load(tmp_path / "policies.pt", weights_only=True)
    th.save(dict(weights, actors=_Payload(marker)), tmp_path / "policies.pt")
    with pytest.raises(ValueError, match="does not hold task policies"):
        TaskPolicies.load(tmp_path)
    assert not marker.exists()
    (tmp_path / "policies.pt").write_bytes(b"\x00" * 64)  # damaged
    with pytest.raises(ValueError, match="does not hold task policies"):
        TaskPolicies.load(tmp_path)


def test_a_run_exports_to_a_folder_that_watch_and_navigate_play_as_the_run(tmp_path, capsys):
    config = TrainConfig(tasks=4, steps=60, learning_starts=10, net_arch=(8,), batch_size=8, episode_s=0.3, eval_every=50)
    TrainingRun(config, out=tmp_path).learn(progress_bar=False).close()
    run, out = tmp_path / config.run_name, tmp_path / "exported"
    export.main([str(run), str(out)])
    assert "the policies of ['forward', 'backward', 'left', 'right']" in capsys.readouterr().out
    assert {"policies.json", "policies.pt", "config.json", "eval.csv", "episodes.csv", "plots"} <= {
        path.name for path in out.iterdir()
    }
    assert not list(out.glob("*.zip")) and not list(out.rglob("*buffer*"))  # no learner, no replay buffer

    watch.main([str(run), "--task", "left", "--episodes", "1"])
    from_run = capsys.readouterr().out.splitlines()[1]
    watch.main([str(out), "--task", "left", "--episodes", "1"])
    assert capsys.readouterr().out.splitlines()[1] == from_run  # the same episode, to the last digit printed
    with pytest.raises(SystemExit):
        watch.main([str(out), "--checkpoint"])  # an export has no checkpoints

    nav_env = navigate.make_navigation_env("flat")
    controller = navigate.DirectionalController.from_run(out, nav_env, turns=("left",))
    assert isinstance(controller.model, TaskPolicies) and controller.turns == ("left",)
    report, _ = navigate.follow_waypoints(controller, nav_env, [(0.0, -0.5)], max_s_per_waypoint=0.2)
    assert report.loc[0, "right_s"] == 0.0 and report.loc[0, "left_s"] > 0.0  # a right-hand point, turned to left
    nav_env.close()
    with pytest.raises(ValueError, match="turns must be"):
        navigate.DirectionalController(controller.model, turns=("up",))
    with pytest.raises(ValueError, match="must not be the run folder"):
        export.export_policies(run, run)


def test_with_one_turn_the_controller_turns_that_way_the_long_way_round():
    target = np.array([0.5, -1.0])  # to the right
    assert navigate.choose_gait(0.0, 0.0, 0.0, target, 0.35) == "right"
    assert navigate.choose_gait(0.0, 0.0, 0.0, target, 0.35, turns=("left",)) == "left"
    assert navigate.choose_gait(0.0, 0.0, 0.0, np.array([1.0, 0.0]), 0.35, turns=("left",)) == "forward"


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_the_shipped_policies_load_and_walk(name):
    folder = ROOT / "policies" / name
    env = make_env(saved_config(folder / "config.json"), tasks=None, task="forward")
    policies = TaskPolicies.load(folder, env=env)
    assert policies.tasks == SHIPPED[name]
    obs, _ = env.reset(seed=0)
    speeds, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policies.predict(obs, task="forward")[0])
        speeds.append(info["forward_velocity"])
        done = terminated or truncated
    assert not terminated and np.mean(speeds) > 0.3  # a trained gait: over 0.3 m/s forward, from the centre
    env.close()


@pytest.mark.subprocess
def test_the_watch_command_records_an_mp4_of_a_shipped_policy(tmp_path):
    command = [sys.executable, "-m", "train.watch", "policies/flat-2task", "--task", "forward", "--episodes", "1"]
    command += ["--video", str(tmp_path), "--size", "64x48"]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "forward" in result.stdout and "human effort: falls 0" in result.stdout
    (video,) = tmp_path.glob("flat-2task-forward-episode-0.mp4")
    assert video.stat().st_size > 1000
