"""RL Baselines3 Zoo with SafeSAC: the shipped hyperparameter files carry train.train's settings, and the zoo's train,
enjoy and record_video run with them on MinitaurReal-v0."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from sb3_safe.zoo import HYPERPARAMS, hyperparams_file
from sb3_safe.zoo import main as zoo_main
from train.train import TrainConfig, buffer_size

pytest.importorskip("rl_zoo3")

ZOO_ALGOS = {"safe_sac": "safe_sac", "sac": "sac", "td3": "td3", "tqc": "sac"}  # zoo's name -> train.train's run
TINY = ["-n", "200", "--hyperparams", "learning_starts:50", "batch_size:16", "policy_kwargs:dict(net_arch=[8])"]
TINY += ["buffer_size:200", "--eval-freq", "-1", "--seed", "0"]


@pytest.mark.parametrize("algo", sorted(ZOO_ALGOS))
def test_the_zoo_hyperparameters_are_train_trains_single_task_settings(algo):
    assert hyperparams_file(algo) == HYPERPARAMS / f"{algo}.yml"
    settings = yaml.safe_load(hyperparams_file(algo).read_text())["MinitaurReal-v0"]
    config = TrainConfig(tasks=1, algo=ZOO_ALGOS[algo])
    env_kwargs = {name: value for name, value in config.env_kwargs().items() if value is not None}
    assert settings["env_kwargs"] == env_kwargs
    assert settings["n_timesteps"] == config.steps and settings["buffer_size"] == buffer_size(config)
    assert (settings["learning_starts"], settings["batch_size"]) == (config.learning_starts, config.batch_size)
    assert (settings["train_freq"], settings["gradient_steps"]) == (1, config.gradient_steps)
    assert settings["policy_kwargs"] == f"dict(net_arch={list(config.net_arch)})"
    assert hyperparams_file("ppo") is None  # the zoo's own


def test_the_shipped_file_goes_only_to_a_minitaur_training_without_a_file_of_its_own(monkeypatch):
    ran = []
    monkeypatch.setattr("rl_zoo3.train.train", lambda: ran.append(list(sys.argv[1:])))
    for arguments in (["--algo=sac", "--env", "MinitaurReal-v0"], ["--algo", "sac", "--env=Pendulum-v1"]):
        zoo_main(["train", *arguments])
    zoo_main(["train", "--algo", "sac", "--env", "MinitaurReal-v0", "--conf-file=mine.yml"])
    assert ran[0][-2:] == ["--conf-file", str(HYPERPARAMS / "sac.yml")]
    assert "--conf-file" not in ran[1] and ran[2][-1] == "--conf-file=mine.yml"


def zoo(*arguments: str, cwd: Path) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "sb3_safe.zoo", *arguments]
    result = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    return result


@pytest.mark.subprocess
def test_zoo_trains_enjoys_and_records_safe_sac_on_the_minitaur(tmp_path):
    zoo("train", "--algo", "safe_sac", "--env", "MinitaurReal-v0", "-f", str(tmp_path), *TINY, cwd=tmp_path)
    run = tmp_path / "safe_sac" / "MinitaurReal-v0_1"
    assert (run / "MinitaurReal-v0.zip").exists()
    saved = yaml.unsafe_load((run / "MinitaurReal-v0" / "config.yml").read_text())  # the zoo's own file: an OrderedDict
    assert dict(saved)["env_kwargs"]["reward_scale"] == 20.0  # the shipped file's settings reached the env
    enjoyed = zoo(
        "enjoy", "--algo", "safe_sac", "--env", "MinitaurReal-v0", "-f", str(tmp_path), "-n", "60", "--no-render", cwd=tmp_path
    )
    assert "Loading" in enjoyed.stdout
    zoo("record_video", "--algo", "safe_sac", "--env", "MinitaurReal-v0", "-f", str(tmp_path), "-n", "60", cwd=tmp_path)
    (video,) = (run / "videos").glob("*.mp4")
    assert video.stat().st_size > 1000


@pytest.mark.subprocess
@pytest.mark.parametrize("algo", ["sac", "td3", "tqc"])
def test_zoo_trains_the_stock_algorithms_with_the_shipped_files(tmp_path, algo):
    zoo("train", "--algo", algo, "--env", "MinitaurReal-v0", "-f", str(tmp_path), *TINY, cwd=tmp_path)
    assert (tmp_path / algo / "MinitaurReal-v0_1" / "MinitaurReal-v0.zip").exists()
