"""Export a trained run's policies alone: a folder small enough to ship, which ``train.watch`` and
``train.navigate`` play as they play the run.

The folder holds each task's actor (``policies.pt``, tensors only, and ``policies.json``: the tasks, the actor's
architecture, the steps each task learned from, the run it came from; :class:`sb3_safe.TaskPolicies`) without
critics, optimizers or replay buffers, and what tells how it was made: the run's ``config.json``, its evaluations
(``eval.csv``), its figures (``plots/``) and its per-episode human effort (``episodes.csv``).

Usage::

    python -m train.export runs/safe_sac-4task-flat-large-seed0 policies/flat-4task [--checkpoint]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from sb3_safe import MultiTaskSafeSAC, TaskPolicies
from train.train import LATEST, CheckpointError, load_model, make_env, saved_config

#: What an exported folder keeps of its run besides the policies: how they were made and what they did.
RUN_RECORDS = ("config.json", "eval.csv", "episodes.csv")


def export_policies(run: Path, out: Path, checkpoint: bool = False) -> TaskPolicies:
    """Write the task policies of the run folder ``run`` (its final models; ``checkpoint``: its latest checkpoint's)
    to ``out``, with the run's records (:data:`RUN_RECORDS`) and figures.

    :raises FileNotFoundError: if the run has no such models
    :raises ValueError: if ``out`` is the run itself, or the run's models are not a multi-task SAC or TD3 set
    """
    run, out = Path(run), Path(out)
    if out.resolve() == run.resolve():
        raise ValueError(f"the export folder must not be the run folder itself, got {out}")
    folder = run / (LATEST if checkpoint else "final")
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} does not exist (a run still training has only --checkpoint)")
    config = saved_config(run / "config.json", backend="sim", learning="lockstep", unthrottled=False)
    env = make_env(config)
    try:
        model = load_model(config, env, folder)
        if not isinstance(model, MultiTaskSafeSAC):
            raise ValueError(f"{run} holds a {type(model).__name__} model; only multi-task SAC and TD3 runs export")
        policies = model.task_policies(info=dict(run=run.resolve().name, models=folder.name, steps=config.steps))
    finally:
        env.close()
    policies.save(out)
    for name in RUN_RECORDS:
        if (run / name).is_file():
            shutil.copy2(run / name, out / name)
    if (run / "plots").is_dir():
        shutil.copytree(run / "plots", out / "plots", dirs_exist_ok=True)
    return policies


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder written by train.train")
    parser.add_argument("out", type=Path, help="the folder to write the policies to")
    parser.add_argument("--checkpoint", action="store_true", help="the latest checkpoint's policies, not the final ones")
    args = parser.parse_args(argv)
    try:
        policies = export_policies(args.run, args.out, args.checkpoint)
    except (FileNotFoundError, CheckpointError, ValueError) as error:
        parser.error(str(error))
    size = sum(file.stat().st_size for file in args.out.rglob("*") if file.is_file())
    steps = ", ".join(f"{task} {steps}" for task, steps in policies.num_timesteps.items())
    print(f"{args.out}: the policies of {list(policies.tasks)} (own steps: {steps}), {size / 1e6:.1f} MB with the figures")


if __name__ == "__main__":
    main()
