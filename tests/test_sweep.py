"""The sweep engine on a local Ray instance: a tiny grid runs, a stopped sweep resumes without redoing finished runs,
a failing run is reported and the others finish, both forms of SafeSAC's constraint are axes of a grid."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from train.sweep import SweepFailed, SweepRun, grid, parse_axis, run_sweep
from train.train import TrainConfig, TrainingRun

ray = pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]
TINY = TrainConfig(tasks=1, steps=40, checkpoint_every=1000, learning_starts=10, net_arch=(8,), batch_size=8, episode_s=0.7)


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the module's sweeps (a sweep uses a Ray that is up and leaves it up)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def final_model_time(folder: Path) -> int:
    return (folder / "final" / "forward.zip").stat().st_mtime_ns


# --- The grid -----------------------------------------------------------------------------------------------------


def test_an_axis_reads_each_value_as_its_settings_type():
    assert parse_axis("lambda_estimate=recent,replay") == ("lambda_estimate", ["recent", "replay"])
    assert parse_axis("safety_weight=0,1,100") == ("safety_weight", [0.0, 1.0, 100.0])
    assert parse_axis("net_arch=64x64,8") == ("net_arch", [(64, 64), (8,)])
    assert parse_axis("violation_tolerance=none,0.02") == ("violation_tolerance", [None, 0.02])
    assert parse_axis("unthrottled=true,false") == ("unthrottled", [True, False])
    for bad, named in [
        ("learning_rate=1e-3", "learning_rate"),
        ("steps=many", "many"),
        ("tasks=none", "tasks"),
        ("unthrottled=yes", "yes"),
        ("algo", "NAME=V1"),
    ]:
        with pytest.raises(ValueError, match=named):
            parse_axis(bad)


def test_the_grid_is_every_combination_times_the_seeds_each_variant_in_its_own_folder(tmp_path):
    runs = grid(TINY, {"algo": ["sac", "td3"], "safety_weight": [0.0, 1.0]}, [0, 1], tmp_path)
    assert len(runs) == 8 and len({run.folder for run in runs}) == 8
    labels = sorted({run.variant for run in runs})
    assert labels[0] == "algo=sac,safety_weight=0.0" and (tmp_path / labels[0]) in {run.out for run in runs}
    assert [run.config.seed for run in runs[:2]] == [0, 1] and runs[0].config.steps == TINY.steps
    assert grid(TINY, {}, [3], tmp_path)[0].variant == "base"
    one_value = grid(TINY, {"algo": ["sac"], "safety_weight": [0.0, 1.0]}, [0], tmp_path)  # a setting, not an axis
    assert [run.variant for run in one_value] == ["safety_weight=0.0", "safety_weight=1.0"]
    assert all(run.config.algo == "sac" for run in one_value)
    with pytest.raises(ValueError, match="lambda_estimate"):
        grid(TINY, {"lambda_estimate": ["nonsense"]}, [0], tmp_path)  # TrainConfig validates each combination
    with pytest.raises(ValueError, match="seed"):
        grid(TINY, {"seed": [0, 1]}, [0], tmp_path)
    with pytest.raises(ValueError, match="no values"):
        grid(TINY, {"algo": []}, [0], tmp_path)


def test_a_sweep_refuses_two_runs_in_one_folder_and_bad_counts(tmp_path):
    run = SweepRun("a", TINY, tmp_path)
    with pytest.raises(ValueError, match="share a folder"):
        run_sweep([run, SweepRun("b", TINY, tmp_path)], table=tmp_path / "sweep.csv")
    for bad in (dict(cpus_per_run=0), dict(max_parallel=0), dict(cpus_per_run=True)):
        with pytest.raises(ValueError, match="cpus_per_run|max_parallel|threads"):
            run_sweep([run], table=tmp_path / "sweep.csv", **bad)
    with pytest.raises(ValueError, match="at least one run"):
        run_sweep([], table=tmp_path / "sweep.csv")


# --- On Ray -------------------------------------------------------------------------------------------------------


@pytest.mark.subprocess
def test_a_tiny_grid_of_both_constraint_forms_runs_on_ray_with_its_threads_and_a_table(tmp_path, local_ray):
    runs = grid(TINY, {"lambda_estimate": ["recent", "replay"]}, [0], tmp_path)
    lines = []
    table = run_sweep(runs, table=tmp_path / "sweep.csv", cpus_per_run=1, poll_s=0.5, display=lines.append)
    assert table["status"].tolist() == ["done", "done"] and not table["earlier"].any()
    for run in runs:
        saved = json.loads((run.folder / "config.json").read_text())
        assert saved["lambda_estimate"] == run.config.lambda_estimate and saved["threads"] == 1
        assert pd.read_csv(run.folder / "episodes.csv")["steps"].sum() == TINY.steps
    written = pd.read_csv(tmp_path / "sweep.csv")
    assert written["status"].tolist() == ["done", "done"] and written["steps"].tolist() == [40, 40]
    assert {"falls", "manual_resets", "boundary_truncations", "final_task_return"} <= set(written.columns)
    assert lines[-1].startswith("sweep: 2/2 done (0 earlier), 0 running, 0 pending, 0 failed; 80/80 control steps")


@pytest.mark.subprocess
def test_a_sweep_skips_finished_runs_and_resumes_an_unfinished_one_from_its_checkpoint(tmp_path, local_ray):
    done, unfinished = grid(TINY, {"algo": ["safe_sac", "sac"]}, [0], tmp_path)
    run_sweep([done], table=tmp_path / "sweep.csv", display=lambda line: None)
    finished_at = final_model_time(done.folder)
    # The other one stopped at step 20, at its checkpoint there.
    TrainingRun(dataclasses.replace(unfinished.config, steps=20), out=unfinished.out).learn(progress_bar=False).close()
    table = run_sweep([done, unfinished], table=tmp_path / "sweep.csv", display=lambda line: None)
    assert table["status"].tolist() == ["done", "done"] and table["earlier"].tolist() == [True, False]
    assert final_model_time(done.folder) == finished_at  # not run again
    assert sorted(path.name for path in (unfinished.folder / "logs").iterdir()) == ["segment0", "segment1"]  # resumed
    assert pd.read_csv(unfinished.folder / "episodes.csv")["steps"].sum() == TINY.steps


@pytest.mark.subprocess
def test_a_failing_run_is_reported_with_its_error_and_the_others_finish(tmp_path, local_ray):
    good = SweepRun("good", TINY, tmp_path / "good")
    (tmp_path / "not-a-folder").write_text("a file where the run's folder would go")
    bad = SweepRun("bad", TINY, tmp_path / "not-a-folder")
    finished = []
    with pytest.raises(SweepFailed, match="1 of 2 runs failed") as failure:
        run_sweep([bad, good], table=tmp_path / "sweep.csv", on_finished=finished.append, display=lambda line: None)
    table = pd.read_csv(tmp_path / "sweep.csv")
    assert table["status"].tolist() == ["failed", "done"] and failure.value.table["status"].tolist() == ["failed", "done"]
    assert "Error" in table.loc[0, "error"] and finished == [good]
    assert (good.folder / "final").is_dir()


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_sweep_command_stopped_twice_finishes_with_no_finished_run_redone(tmp_path):
    command = [sys.executable, "-m", "train.sweep", "--set", "algo=safe_sac,sac,td3", "--seeds", "0", "1", "--steps", "60"]
    command += ["--out", str(tmp_path), "--max-parallel", "1", "--set", "tasks=1", "--set", "net_arch=8"]
    command += [
        "--set",
        "learning_starts=10",
        "--set",
        "batch_size=8",
        "--set",
        "episode_s=0.7",
        "--set",
        "checkpoint_every=30",
    ]
    table_file = tmp_path / "sweep.csv"

    def done() -> pd.DataFrame:
        table = pd.read_csv(table_file) if table_file.exists() else pd.DataFrame(columns=["status", "folder"])
        return table[table["status"] == "done"]

    finished_at: dict[str, int] = {}
    for _ in range(2):
        before = len(done())
        process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 600
        while len(done()) <= before and time.monotonic() < deadline:  # until one more run has finished
            time.sleep(0.2)
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=120)
        assert process.returncode == 130 and "sweep stopped" in err, err
        assert (pd.read_csv(table_file)["status"] == "stopped").any()
        for folder in done()["folder"]:
            finished_at.setdefault(folder, final_model_time(Path(folder)))
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    table = pd.read_csv(table_file)
    assert (table["status"] == "done").all() and table["earlier"].sum() == len(finished_at) >= 2
    for folder, at in finished_at.items():
        assert final_model_time(Path(folder)) == at  # not run again
