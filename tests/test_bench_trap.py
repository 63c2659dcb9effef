"""bench.trap_diagnosis on a tiny synthetic run folder whose numbers are known."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.trap_diagnosis import (
    band_endings_by_the_episode_before,
    diagnose,
    line_angle_deg,
    load_run,
    main,
    manual_resets,
    motion_lines,
)
from sb3_safe.common.callbacks import EPISODE_COLUMNS

# Four episodes of 0.02 s steps in the large workspace (5 x 2 m, band 0.2 m: the inner edges at x = +-2.3,
# y = +-0.8): yaw changes 0.1 * 250 * 0.02 = 0.5, 0.2 * 100 * 0.02 = 0.4, -0.5 * 40 * 0.02 = -0.4, 0. The second
# ends at the boundary and is followed by a manual reset (yaw 0, the centre); the third is a short boundary one;
# the fourth is under way.
EPISODES = [
    dict(task="forward", timestep=250, steps=250, yaw_rate_rad_s=0.1, speed_m_s=0.2, end="time_limit", reset_kind="continue",
         x_end=1.0, y_end=0.0),
    dict(task="backward", timestep=350, steps=100, yaw_rate_rad_s=0.2, speed_m_s=0.5, end="boundary",
         reset_kind="manual_reset_out_of_workspace", x_end=-1.0, y_end=0.0),
    dict(task="forward", timestep=390, steps=40, yaw_rate_rad_s=-0.5, speed_m_s=1.0, end="boundary", reset_kind="continue",
         x_end=0.8, y_end=0.0),
    dict(task="backward", timestep=500, steps=110, yaw_rate_rad_s=0.0, speed_m_s=0.3, end="in_progress", reset_kind="",
         x_end=0.0, y_end=0.0),
]  # fmt: skip


def write_run(folder: Path, partial_row: bool = False) -> Path:
    """A run folder as train.train writes it: config.json, episodes.csv, a forward learner's progress.csv."""
    folder.mkdir()
    config = {"workspace": "large", "boundary_margin": 0.2, "boundary_stopping_s": 0.3, "steps": 600}
    (folder / "config.json").write_text(json.dumps(config))
    rows = [{**dict.fromkeys(EPISODE_COLUMNS, 0), "episode": i, "return": 1.0, **row} for i, row in enumerate(EPISODES)]
    text = pd.DataFrame(rows, columns=EPISODE_COLUMNS).to_csv(index=False)
    if partial_row:  # the last line of a file being written
        text += "4,forward,5"
    (folder / "episodes.csv").write_text(text)
    # forward's own steps 100, 250, 270 are the run's 100, 250 and 250 + 20 / 40 * 140 = 320 (its episodes end at
    # its own 250 and 290, the run's 250 and 390)
    log = folder / "logs" / "segment0" / "forward"
    log.mkdir(parents=True)
    progress = pd.DataFrame(
        {"time/total_timesteps": [100, 250, 270], "train/critic_loss": [1.0, 3.0, 5.0], "rollout/ep_len_mean": [250, 250, 145]}
    )
    progress.to_csv(log / "progress.csv", index=False)
    return folder


def test_line_angle_folds_heading_onto_the_long_axis() -> None:
    yaws = [0.0, np.pi, 2.0, -3.0, 1.5 * np.pi, -0.3]
    expected = [0.0, 0.0, 180 - np.degrees(2.0), np.degrees(np.pi - 3.0), 90.0, np.degrees(0.3)]
    np.testing.assert_allclose(line_angle_deg(yaws), expected, atol=1e-9)


def test_shares_headings_and_rooms(tmp_path: Path) -> None:
    tables = diagnose(load_run(write_run(tmp_path / "run")), every=250, short_steps=50, near_steps=10)
    heads = tables["headings"]
    np.testing.assert_allclose(heads["yaw_start"], [0.0, 0.5, 0.0, -0.4])  # the manual reset put it back at 0
    np.testing.assert_allclose(heads["yaw_end"], [0.5, 0.9, -0.4, -0.4])
    np.testing.assert_allclose(heads["line_deg"], np.degrees([0.25, 0.7, 0.2, 0.4]))  # half-way through each
    # the second walks backward from (1, 0) on heading 0.5: it meets y = -0.8 first; behind it, x = 2.3
    np.testing.assert_allclose(heads["room_ahead_m"][:3], [2.3 / np.cos(0.0), 0.8 / np.sin(0.5), 2.3])
    np.testing.assert_allclose(heads["room_behind_m"][:3], [2.3, 1.3 / np.cos(0.5), 2.3])
    # moved 1 m with 1 m along the heading; 2 m with 1 m along (60 degrees off); 0.8 m from the centre, all along
    np.testing.assert_allclose(heads["crab_deg"][:3], [0.0, 60.0, 0.0], atol=1e-9)
    slices = tables["heading_boundary"].set_index("slice")
    late = slices.loc["0.25-0.5k"]
    assert late["steps"] == 250 and late["episodes"] == 3
    assert late["boundary_steps"] == pytest.approx(140 / 250) and late["boundary_eps"] == pytest.approx(2 / 3)
    assert late["short_bnd_steps"] == pytest.approx(40 / 250) and late["near_bnd_steps"] == pytest.approx(20 / 250)
    assert slices.loc["0-0.25k", "boundary_steps"] == 0
    assert late["buffer_bnd_steps"] == pytest.approx(140 / 500) and late["buffer_near_bnd"] == pytest.approx(20 / 500)
    summary = tables["summary"]
    assert summary.loc["whole run", "boundary_steps"] == pytest.approx(140 / 500)
    assert summary.loc["whole run", "boundary_eps"] == pytest.approx(0.5)
    assert summary.loc["last third", "boundary_steps"] == pytest.approx(140 / 250)  # the rows after step 333
    assert summary.loc["last third", "bnd_line_deg_mean"] == pytest.approx(np.degrees(0.45))
    drift = tables["yaw_drift"].set_index(["slice", "task"])
    assert drift.loc[("0.25-0.5k", "forward"), "yaw_rate_mean"] == pytest.approx(-0.5)
    assert drift.loc[("0.25-0.5k", "backward"), "yaw_rate_mean"] == pytest.approx(0.2 * 100 / 210)
    assert drift.loc[("0.25-0.5k", "backward"), "heading_change_abs_rad"] == pytest.approx(0.2)
    assert drift.loc[("0.25-0.5k", "backward"), "speed_m_s"] == pytest.approx((0.5 * 100 + 0.3 * 110) / 210)
    assert drift.loc[("0.25-0.5k", "backward"), "return_per_step"] == pytest.approx(2 / 210)
    learner = tables["learner"].set_index("slice")
    np.testing.assert_allclose(learner["critic_loss"], [2.0, 5.0])  # the log rows mapped onto the run's steps
    np.testing.assert_allclose(learner["ep_len"], [250.0, 145.0])


def test_the_moved_along_line_sets_the_room(tmp_path: Path) -> None:
    run = load_run(write_run(tmp_path / "run"))
    path = pd.DataFrame(
        {"timestep": [5, 10, 15, 355, 360], "episode": [2, 2, 2, 3, 3], "x": [0, 0, 0, 0, 0.05], "y": [0, 0.3, 0.6, 0, 0]}
    )
    lines = motion_lines(path)
    assert list(lines.index) == [2]  # the fourth moved 5 cm: no line
    assert lines.loc[2, "motion_yaw"] == pytest.approx(np.pi / 2)
    run = type(run)(run.folder, run.config, run.episodes, path, run.logs)
    heads = diagnose(run, every=250)["headings"]
    assert heads.loc[2, "motion_deg"] == pytest.approx(90.0) and np.isnan(heads.loc[3, "motion_deg"])
    assert heads.loc[2, "room_ahead_m"] == pytest.approx(0.8) and heads.loc[2, "room_behind_m"] == pytest.approx(0.8)


def test_a_run_being_written_is_read_as_far_as_it_goes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = write_run(tmp_path / "run", partial_row=True)
    assert len(load_run(folder).episodes) == 4  # the half-written row is left out
    main([str(folder), "--every", "250", "--plot", str(tmp_path / "trap.png")])
    out = capsys.readouterr().out
    assert "trap summary" in out and "0.25-0.5k" in out
    assert (tmp_path / "trap.png").stat().st_size > 0
    with pytest.raises(ValueError, match="no config.json"):
        load_run(tmp_path)


def test_the_one_step_stops_before_a_manual_reset_are_counted_from_where_they_began():
    rows = [
        ("time_limit", "continue", 125, 0.5, 0.85),
        ("boundary", "continue", 1, 0.5, 0.91),
        ("boundary", "continue", 1, 0.5, 0.95),
    ]
    rows += [("out_of_workspace", "manual_reset_out_of_workspace", 1, 0.5, 1.0), ("fall", "manual_reset_stuck", 40, 0.0, 0.2)]
    episodes = pd.DataFrame(
        [
            dict(
                timestep=100 * k,
                task="forward",
                end=end,
                reset_kind=kind,
                steps=steps,
                x_end=x,
                y_end=y,
                stand_up_failures=int(k == 4),
            )
            for k, (end, kind, steps, x, y) in enumerate(rows)
        ]
    )
    table = manual_resets(episodes)
    assert table["timestep"].tolist() == [300, 400]
    assert table["one_step_stops"].tolist() == [3, 0]  # the reset's own one-step episode and the two before it
    assert (table["stops_from_x"][0], table["stops_from_y"][0]) == (0.5, 0.85)  # where the first of them began
    assert table["stand_up_failures"].tolist() == [0, 1]


def test_the_last_thirds_band_endings_are_grouped_by_the_end_and_the_task_of_the_episode_before():
    ends = ["time_limit", "reoriented", "boundary", "time_limit", "reoriented", "boundary", "time_limit"]
    tasks = ["forward", "left", "forward", "backward", "left", "forward", "backward"]
    steps = [125, 60, 40, 125, 50, 30, 80]  # the last a room-limited walk's shortened time limit
    episodes = pd.DataFrame(dict(end=ends, task=tasks, steps=steps, timestep=np.cumsum(steps)))
    table = band_endings_by_the_episode_before(episodes, full_steps=125)
    # the last third: after step 510 * 2 / 3 = 340, the episodes ending at 350, 400, 430 and 510
    assert table["episodes"].to_dict() == {
        ("boundary", "forward", "backward"): 2,
        ("reoriented", "left", "forward"): 1,
        ("time_limit", "backward", "left"): 1,
    }
    assert table["boundary"].to_dict() == {
        ("boundary", "forward", "backward"): 0,
        ("reoriented", "left", "forward"): 1,
        ("time_limit", "backward", "left"): 0,
    }
    assert table.loc[("reoriented", "left", "forward"), "bnd_steps_median"] == 30
    assert table["short_time_limits"].to_dict() == {
        ("boundary", "forward", "backward"): 1,
        ("reoriented", "left", "forward"): 0,
        ("time_limit", "backward", "left"): 0,
    }
