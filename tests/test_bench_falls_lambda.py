"""bench.falls_and_lambda on tiny synthetic run folders whose numbers are known."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.falls_and_lambda import main, summarise
from sb3_safe.common.callbacks import EPISODE_COLUMNS

# (timestep at the episode's end, falls, speed m/s, end); slices of 100 steps: falls 1 (an episode ending at step 100
# is in the first), 2, 0 and the row under way's 1; the last 100 steps' episodes the env ended: 0.4 and 0.6 m/s.
EPISODES = [(100, 1, 0.1, "fall"), (180, 2, 0.2, "fall"), (260, 0, 0.4, "time_limit"), (300, 0, 0.6, "time_limit"),
            (320, 1, 5.0, "in_progress")]  # fmt: skip


def write_run(folder: Path, config: dict, progress: list[dict] | None) -> Path:
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(config))
    rows = [
        {**dict.fromkeys(EPISODE_COLUMNS, 0), "episode": i, "task": "forward", "timestep": t, "falls": f, "speed_m_s": v,
         "end": end, "manual_resets": int(i == 1)}
        for i, (t, f, v, end) in enumerate(EPISODES)
    ]  # fmt: skip
    text = pd.DataFrame(rows, columns=EPISODE_COLUMNS).to_csv(index=False)
    (folder / "episodes.csv").write_text(text + "5,forward,3")  # a half-written last line
    if progress is not None:
        log = folder / "logs" / "segment0" / "forward"
        log.mkdir(parents=True)
        pd.DataFrame(progress).to_csv(log / "progress.csv", index=False)
    return folder


SAFE_SAC = dict(algo="safe_sac", safety_weight=0.0, lambda_estimate="critic", violation_tolerance=0.05)
LOG = [
    {"time/total_timesteps": 50, "train/lambda": 1.0, "train/lambda_estimate": -0.2, "rollout/recent_violation_rate": 0.1},
    {"time/total_timesteps": 100, "train/lambda": 0.8, "train/lambda_estimate": 0.0, "rollout/recent_violation_rate": 0.3},
    {"time/total_timesteps": 250, "train/lambda": 0.1, "train/lambda_estimate": 0.4, "rollout/recent_violation_rate": 0.0},
]


def test_a_safe_sac_run_reads_as_falls_and_lambda_per_slice(tmp_path):
    row, slices = summarise(write_run(tmp_path / "safe", SAFE_SAC, LOG), slice_steps=100, last_steps=100)
    assert row["falls"] == 4 and row["manual_resets"] == 1 and row["steps"] == 320
    assert row["final_speed"] == 0.5  # the row under way left out
    assert (row["lambda_estimate"], row["violation_tolerance"], row["w"]) == ("critic", 0.05, None)
    assert row["algo_kwargs"] is None
    assert slices["from"].tolist() == [0, 100, 200, 300] and slices["falls"].tolist() == [1, 2, 0, 1]
    np.testing.assert_allclose(slices["lambda"], [0.9, np.nan, 0.1, np.nan])
    np.testing.assert_allclose(slices["estimate"], [-0.1, np.nan, 0.4, np.nan])
    np.testing.assert_allclose(slices["violations"], [0.2, np.nan, 0.0, np.nan])


def test_a_stock_baseline_has_its_weight_and_no_lambda_and_the_command_prints_both(tmp_path, capsys):
    sac = write_run(tmp_path / "sac", dict(algo="sac", safety_weight=1.0, lambda_estimate="critic",
                                           violation_tolerance=None), progress=None)  # fmt: skip
    row, slices = summarise(sac, slice_steps=100)
    assert row["w"] == 1.0 and row["lambda_estimate"] is None and "lambda" not in slices
    absorbing = write_run(tmp_path / "absorbing", dict(SAFE_SAC, algo_kwargs=dict(terminal_safety="absorbing", tau=0.01)), LOG)
    assert summarise(absorbing)[0]["algo_kwargs"] == "terminal_safety=absorbing tau=0.01"
    main([str(sac), str(write_run(tmp_path / "safe", SAFE_SAC, LOG)), "--slice-steps", "100"])
    out = capsys.readouterr().out
    assert "sac:" in out and "safe:" in out and "lambda" in out


def test_a_multi_task_run_is_refused_by_name(tmp_path):
    folder = write_run(tmp_path / "four", dict(SAFE_SAC, tasks=4), LOG)
    with pytest.raises(ValueError, match="4-task run"):
        summarise(folder)
