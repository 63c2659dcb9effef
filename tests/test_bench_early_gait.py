"""bench.early_gait: the candidates' settings and a short walk of the crabbing early gait."""

from __future__ import annotations

import pytest

from bench.early_gait import CANDIDATES, candidate_settings, main
from train.train import TrainConfig


def test_each_candidate_is_train_trains_edges_with_its_own_keywords():
    default = candidate_settings("default", 0.005)
    trained = TrainConfig().env_kwargs()
    assert default["edge_walk_in_s"] == trained["edge_walk_in_s"] > 0 and default["edge_halt_s"] == trained["edge_halt_s"]
    assert default["band_tolerance_m"] == TrainConfig().band_tolerance_m > 0
    assert candidate_settings("strict_band", 0.005) == {**default, "band_tolerance_m": 0.0}
    assert candidate_settings("band_tolerance", 0.005) == {**default, "band_tolerance_m": 0.005}
    assert candidate_settings("no_walk_in", 0.005) == {**default, "edge_walk_in_s": 0.0}
    assert set(CANDIDATES) == {"default", "strict_band", "no_walk_in", "walk_in", "band_tolerance"}


def test_a_short_creep_prints_a_row_per_candidate(capsys):
    # Three episodes from 0.25 m inside the side: the band has not let the robot reach the edge yet.
    main(["--episodes", "3", "--candidates", "default", "strict_band"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("3 episodes") and len(lines) == 4
    for line, name in zip(lines[2:], ("default", "strict_band")):
        fields = line.split()
        assert fields[0] == name and fields[3] == "0" and fields[4] == "-"  # no manual reset, none first
    with pytest.raises(SystemExit):
        main(["--episodes", "0"])
