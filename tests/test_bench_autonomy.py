"""bench.autonomy on a tiny synthetic four-task run folder whose numbers are known."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.autonomy import boundary_shares, load, main, stalled_turns, summarise, veer_scatter
from sb3_safe.common.callbacks import EPISODE_COLUMNS
from train.train import EVAL_COLUMNS

# Ten episodes, 900 control steps of a planned 1200; each row holds its own episode's counter increments. Ended by
# the env: rows 0-7 (8 episodes), three of them at the boundary (4, 5, 7); the last third (past step 600) has 6 and
# 7 ended, one at the boundary. Row 8 was interrupted, row 9 is under way: their ends are left out of the shares,
# their steps and counters (row 9's fall) are not.
EPISODES = [
    dict(task="forward", timestep=100, steps=100, end="time_limit", falls=1, stand_ups=1, stand_up_time_s=30.0),
    dict(task="backward", timestep=200, steps=100, end="time_limit", task_switches=1),
    dict(task="left", timestep=300, steps=100, end="reoriented", task_switches=1),
    dict(task="right", timestep=400, steps=100, end="fall", falls=1, stand_ups=1, stand_up_failures=1,
         stand_up_time_s=30.0),
    dict(task="backward", timestep=500, steps=100, end="boundary", manual_resets=1, manual_resets_out_of_workspace=1,
         manual_reset_time_s=60.0),
    dict(task="forward", timestep=600, steps=100, end="out_of_workspace"),
    dict(task="forward", timestep=700, steps=100, end="time_limit", manual_resets=1, manual_resets_stuck=1,
         manual_reset_time_s=60.0),
    dict(task="forward", timestep=800, steps=100, end="boundary", reset_kind="edge_halt", reset_time_s=1.8),
    dict(task="backward", timestep=850, steps=50, end="interrupted"),
    dict(task="backward", timestep=900, steps=50, end="in_progress", falls=1),
]  # fmt: skip
# (run steps, own steps, speed m/s, yaw rate rad/s); own steps are of a longer run's scale: only the thresholds matter.
EVALS = {
    "forward": [(100, 5000, 0.1, 0.0), (200, 10000, 0.31, 0.0), (300, 15000, 0.35, 0.0), (400, 17000, 0.3, 0.0),
                (600, 20000, 0.25, 0.0), (800, 25000, 0.19, 0.0)],
    "backward": [(100, 4000, -0.1, 0.0), (200, 8000, 0.3, 0.0), (300, 12000, 0.4, 0.0), (600, 14000, 0.22, 0.0),
                 (800, 16000, 0.5, 0.0)],
    "left": [(100, 3000, 0.0, 0.1), (300, 6000, 0.0, 0.35), (600, 9000, 0.0, 0.31)],
    "right": [(300, 3000, 0.0, -0.2), (600, 6000, 0.0, -0.35)],
}  # fmt: skip


def write_run(folder: Path, partial_rows: bool = True) -> Path:
    """A run folder as train.train writes it; with ``partial_rows`` both tables end in a half-written line."""
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"tasks": 4, "steps": 1200, "workspace": "large"}))
    rows = [{**dict.fromkeys(EPISODE_COLUMNS, 0), "episode": i, "reset_kind": "continue", **r} for i, r in enumerate(EPISODES)]
    for row in rows:  # the env's reset time: the stand-ups', the manual resets' and (row 7) a halt's
        row["reset_time_s"] += row["stand_up_time_s"] + row["manual_reset_time_s"]
    text = pd.DataFrame(rows, columns=EPISODE_COLUMNS).to_csv(index=False)
    (folder / "episodes.csv").write_text(text + ("10,forward,9" if partial_rows else ""))
    evals = [
        dict(timestep=t, task=task, task_timesteps=own, steps=250, fell=False, speed_m_s=v, yaw_rate_rad_s=w, drift_m=0.0)
        for task, task_rows in EVALS.items()
        for t, own, v, w in task_rows
    ]
    text = pd.DataFrame(evals, columns=EVAL_COLUMNS).to_csv(index=False)
    (folder / "eval.csv").write_text(text + ("900,forward,30" if partial_rows else ""))
    return folder


def test_partial_last_lines_are_left_out(tmp_path: Path) -> None:
    _, episodes, evals = load(write_run(tmp_path / "run"))
    _, whole_episodes, whole_evals = load(write_run(tmp_path / "whole", partial_rows=False))
    assert len(episodes) == len(EPISODES) and len(evals) == sum(map(len, EVALS.values()))
    # the same values (a column a half-written line left empty reads as floats)
    pd.testing.assert_frame_equal(episodes, whole_episodes, check_dtype=False)
    pd.testing.assert_frame_equal(evals, whole_evals, check_dtype=False)
    assert episodes["steps"].dtype == int and evals["task_timesteps"].dtype == int


def test_whole_run(tmp_path: Path) -> None:
    row = summarise(write_run(tmp_path / "run"))
    assert (row["steps"], row["of_steps"]) == (900, 1200)
    # the counters are per-episode increments: summed, the cut-short rows' included
    assert (row["manual_resets"], row["mr_out_of_workspace"], row["mr_stuck"]) == (2, 1, 1)
    assert (row["falls"], row["stand_ups"], row["stand_up_failures"], row["task_switches"]) == (3, 2, 1, 2)
    assert row["reset_time_min"] == pytest.approx(3.0)
    assert row["edge_halts"] == 1 and row["edge_halt_min"] == pytest.approx(0.03)  # not the people's reset time
    assert row["ok_manual_resets"] is False
    assert (row["episodes"], row["bnd_episodes"], row["reoriented"]) == (8, 3, 1)
    assert row["bnd_share"] == pytest.approx(3 / 8, abs=1e-4) and row["ok_bnd_share"] is False
    assert (row["episodes_last"], row["bnd_episodes_last"]) == (2, 1)
    assert row["bnd_share_last"] == pytest.approx(0.5) and row["ok_bnd_share_last"] is False
    # forward: 0.31 and 0.35 at its own 10000 and 15000, then 0.3, 0.25, 0.19 (below 0.2: a collapse)
    assert (row["forward_reached"], row["forward_low_after"]) == (10000, 0.19)
    # backward: 0.3 and 0.4 at its own 8000 and 12000, then 0.22 and 0.5
    assert (row["backward_reached"], row["backward_low_after"]) == (8000, 0.22)
    assert (row["forward_final_speed"], row["backward_final_speed"]) == (0.19, 0.5)
    assert row["ok_no_collapse"] is False and row["ok_walking"] is True
    # left: |0.35| and |0.31| at its own 6000; right reached 0.3 rad/s only once
    assert (row["left_turn_reached"], row["left_final_yaw_rate"]) == (6000, 0.31)
    assert (row["right_turn_reached"], row["right_final_yaw_rate"]) == (None, -0.35)
    # the turns ran at 200-300 and 300-400, then none to the end (900): 500 steps without a turn from step 400
    assert (row["turn_gap_steps"], row["turn_gap_from"]) == (500, 400)
    shares = [row[f"{task}_share"] for task in ("forward", "backward", "left", "right")]
    assert shares == pytest.approx([400 / 900, 300 / 900, 100 / 900, 100 / 900], abs=1e-3)


def test_at_steps(tmp_path: Path) -> None:
    folder = write_run(tmp_path / "run")
    row = summarise(folder, at_steps=450)  # episodes 0-3 and the evaluations up to step 400
    assert row["steps"] == 400 and row["manual_resets"] == 0 and row["ok_manual_resets"] is True
    assert (row["episodes"], row["bnd_episodes"], row["bnd_share"], row["ok_bnd_share"]) == (4, 0, 0.0, True)
    assert (row["episodes_last"], row["bnd_share_last"], row["ok_bnd_share_last"]) == (2, 0.0, True)  # steps 300, 400
    assert (row["forward_low_after"], row["backward_low_after"]) == (0.3, None)
    assert row["ok_no_collapse"] is True and row["ok_walking"] is True
    early = summarise(folder, at_steps=150)  # no walking task has reached 0.3 m/s: no collapse to judge
    assert (early["forward_reached"], early["backward_reached"]) == (None, None)
    assert early["ok_no_collapse"] is None and early["ok_walking"] is False
    with pytest.raises(ValueError, match="0"):
        summarise(folder, at_steps=0)


def test_main_prints_the_tally_and_writes_the_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder, csv = write_run(tmp_path / "run"), tmp_path / "autonomy.csv"
    main([str(folder), str(folder), "--at-steps", "450", "--csv", str(csv)])
    out = capsys.readouterr().out
    assert "run: 400 of 1200 control steps" in out
    assert "manual resets <= 0: passed in 2 of 2 runs" in out
    assert "no evaluation below 0.2 m/s after 0.3 m/s twice: passed in 2 of 2 runs" in out
    table = pd.read_csv(csv)
    assert len(table) == 2 and list(table["backward_reached"]) == [8000, 8000]
    main([str(folder), "--at-steps", "150"])
    assert "passed in 0 of 1 runs (1 with nothing to judge)" in capsys.readouterr().out


def test_the_halting_time_is_what_a_reset_took_beyond_its_stand_ups_manual_resets_and_link_restores():
    from sb3_safe.common.callbacks import edge_halt_time_s

    rows = pd.DataFrame(
        dict(
            reset_kind=["edge_halt", "stand_up", "continue", "manual_reset_out_of_workspace"],
            reset_time_s=[0.6, 6.0 + 0.8, 0.0, 30.0 + 1.2],  # a halt; a fall while halted; nothing; a halt, then out
            stand_up_time_s=[0.0, 6.0, 0.0, 0.0],
            manual_reset_time_s=[0.0, 0.0, 0.0, 30.0],
            link_restore_time_s=[0.0, 0.0, 0.0, 0.0],
        )
    )
    assert edge_halt_time_s(rows).tolist() == pytest.approx([0.6, 0.8, 0.0, 1.2])


def test_the_veer_scatter_is_about_each_walking_tasks_own_mean_over_its_long_episodes() -> None:
    episodes = pd.DataFrame(
        dict(
            task=["forward", "forward", "forward", "backward", "backward", "left", "forward"],
            yaw_rate_rad_s=[0.1, 0.3, 0.2, -0.4, -0.2, 2.0, 5.0],
            steps=[125, 125, 125, 100, 100, 125, 11],  # the last: a stop at the band, left out
        )
    )
    # forward about 0.2: 0.01 + 0.01 + 0 over 2 dof; backward about -0.3: 0.01 + 0.01 over 1; pooled: 0.04 / 3
    assert veer_scatter(episodes) == pytest.approx((0.04 / 3) ** 0.5)
    assert np.isnan(veer_scatter(episodes[episodes["task"] == "left"]))  # no walks


def test_stalled_turns_and_the_band_endings_of_the_walks_right_after_them_are_counted():
    # 125-step turns (2.5 s): 10 degrees is 0.07 rad/s. Row 0 turned 0.05 rad/s left (stalled), row 2 0.2 rad/s right
    # the wrong way (stalled), row 4 0.2 rad/s right (not), row 6 fell (not a time limit); the walks after rows 0 and 2
    # ended at the band, the one after row 4 too, and only those after rows 2 and 4 are in the last third.
    rows = [
        dict(task="left", timestep=125, steps=125, end="time_limit", yaw_rate_rad_s=0.05),
        dict(task="backward", timestep=136, steps=11, end="boundary", yaw_rate_rad_s=0.0),
        dict(task="right", timestep=700, steps=125, end="time_limit", yaw_rate_rad_s=0.2),
        dict(task="forward", timestep=720, steps=20, end="boundary", yaw_rate_rad_s=0.0),
        dict(task="right", timestep=845, steps=125, end="time_limit", yaw_rate_rad_s=-0.2),
        dict(task="forward", timestep=860, steps=15, end="boundary", yaw_rate_rad_s=0.0),
        dict(task="left", timestep=900, steps=40, end="fall", yaw_rate_rad_s=0.0),
    ]
    episodes = pd.DataFrame([{**dict.fromkeys(EPISODE_COLUMNS, 0), "reset_kind": "continue", **row} for row in rows])
    assert stalled_turns(episodes).tolist() == [True, False, True, False, False, False, False]
    shares = boundary_shares(episodes, 900)
    assert (shares["stalled_turns"], shares["bnd_after_stall_last"]) == (2, 1)


def test_each_tasks_falls_are_counted_apart(tmp_path: Path) -> None:
    row = summarise(write_run(tmp_path / "run"))
    # the falls of rows 0 (forward), 3 (right) and 9 (backward, under way)
    assert [row[f"{task}_falls"] for task in ("forward", "backward", "left", "right")] == [1, 1, 0, 1]
