"""``bench.emulator_learning``'s parts that need no emulator: its operator, and how it reads a run."""

from __future__ import annotations

import threading
from multiprocessing import Pipe

import numpy as np
import pandas as pd
import pytest

from bench.emulator_learning import EmulatorOperator, first_reached, learner_log, updates_at
from minitaur_env.backends.hardware import MANUAL_RESET_REQUEST


def test_the_operator_places_the_robot_for_a_manual_reset_and_does_nothing_for_a_lost_link():
    ours, theirs = Pipe()
    placed = []

    def emulator():
        while (request := theirs.recv()) is not None:
            placed.append(request)
            theirs.send("placed")

    thread = threading.Thread(target=emulator)
    thread.start()
    operator = EmulatorOperator(ours)
    operator(MANUAL_RESET_REQUEST.format(x=0.0, y=0.25, yaw_deg=90.0))
    operator("the link to the robot is lost (stale_state): check the robot, the network and the motion capture, then confirm")
    ours.send(None)
    thread.join(timeout=10)
    assert len(placed) == 1 and placed[0][0] == (0.0, 0.25) and placed[0][1] == pytest.approx(np.pi / 2)
    assert len(operator.requests) == 2


def test_the_speed_is_reached_where_a_window_of_whole_episodes_first_averages_it():
    speeds = [0.1, 0.5, 0.1, 0.35, 0.3, 0.9]
    episodes = pd.DataFrame(
        dict(
            timestep=[100, 200, 300, 400, 500, 600],
            speed_m_s=speeds,
            end=["time_limit"] * 5 + ["unfinished"],  # the last one, cut short, does not count
        )
    )
    assert first_reached(episodes, 0.3, window=2) == 200  # (0.1 + 0.5) / 2
    assert first_reached(episodes, 0.32, window=2) == 500  # (0.35 + 0.3) / 2; not 600's cut-short 0.9
    assert first_reached(episodes, 0.5, window=2) is None


def test_the_gradient_steps_by_a_step_are_read_from_the_learners_log(tmp_path):
    segment = tmp_path / "logs" / "segment0"
    (segment / "forward").mkdir(parents=True)
    # The run's own table has no gradient steps; the learner's has them, every 500 control steps.
    pd.DataFrame({"time/total_timesteps": [500, 1000], "effort/falls": [0, 1]}).to_csv(segment / "progress.csv", index=False)
    rows = {"time/total_timesteps": [1000, 1500, 2000], "train/n_updates": [10, 900, 1800]}
    pd.DataFrame(rows).to_csv(segment / "forward" / "progress.csv", index=False)
    log = learner_log(tmp_path)
    assert updates_at(log, 1200) == 900  # the first row from step 1200 on
    assert updates_at(log, 2500) is None and updates_at(log, None) is None
