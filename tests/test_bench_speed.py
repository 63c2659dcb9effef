"""bench.training_speed on tiny runs: the clock counts the steps it is asked to, and the updates per step are the run's."""

from __future__ import annotations

import pytest

from bench.training_speed import main, measure
from train.train import TrainConfig

TINY = dict(learning_starts=30, net_arch=(8,), batch_size=8, episode_s=0.7)


def test_a_lockstep_run_takes_its_gradient_steps_per_learning_step():
    result = measure(TrainConfig(tasks=1, **TINY), warmup=40, steps=20)
    assert result["updates_per_step"] == pytest.approx(2.0)  # 2 per control step past the 30 random steps
    # Lockstep owes only the step the clock started on: SB3 trains after the step's callbacks.
    assert result["backlog_per_step"] == pytest.approx(2 / 20)


@pytest.mark.subprocess
@pytest.mark.parametrize("tasks", [1, 2])
def test_an_async_sim_run_reports_the_updates_its_learner_took(tasks):
    result = measure(TrainConfig(learning="async", tasks=tasks, **TINY), warmup=70, steps=40)
    # In sim the robot waits for 2 updates per step, less a chunk per learner at each end of the window; a
    # learner still in its random steps (a task not yet scheduled) takes none. No learner passes its throttle, so a
    # rate above 2 is only the backlog the learners owed when the window opened (an idle task's learner catching up).
    assert (1.5 if tasks == 1 else 0.5) <= result["updates_per_step"]
    assert result["updates_per_step"] <= 2.0 + result["backlog_per_step"] + 1e-9


def test_the_bench_refuses_safety_network_layers_below_one():
    with pytest.raises(SystemExit, match="safety-net-arch"):
        main(["--safety-net-arch", "0"])
