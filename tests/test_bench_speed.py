"""bench.training_speed on tiny runs: the clock counts the steps it is asked to, and the updates per step are the run's."""

from __future__ import annotations

import pytest

from bench.training_speed import measure
from train.train import TrainConfig

TINY = dict(learning_starts=30, net_arch=(8,), batch_size=8, episode_s=0.7)


def test_a_lockstep_run_takes_its_gradient_steps_per_learning_step():
    result = measure(TrainConfig(tasks=1, **TINY), warmup=40, steps=20)
    assert result["updates_per_step"] == pytest.approx(2.0)  # 2 per control step past the 30 random steps
    assert result["s_per_10k"] > 0


@pytest.mark.subprocess
def test_an_async_run_reports_the_updates_its_learner_took():
    result = measure(TrainConfig(learning="async", tasks=2, **TINY), warmup=70, steps=20)
    assert 0 <= result["updates_per_step"] <= 2.0 + 1e-9  # at most gradient_steps per control step
    assert result["s_per_10k"] > 0
