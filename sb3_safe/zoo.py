"""RL Baselines3 Zoo with SafeSAC and the Minitaur: ``python -m sb3_safe.zoo train|enjoy|record_video ARGS``.

It registers ``safe_sac`` (:class:`~sb3_safe.SafeSAC`) among the zoo's algorithms and ``MinitaurReal-v0`` (by
importing :mod:`minitaur_env`), then runs the zoo's command with the rest of the arguments, as ``python -m rl_zoo3.cli``
would. For ``train --env MinitaurReal-v0``, without a ``--conf-file`` (``-conf``), the hyperparameters of ``--algo``
are this package's file (``sb3_safe/zoo_hyperparams/<algo>.yml``: ``safe_sac``, ``sac``, ``td3``, ``tqc``, with
this project's training settings: reward scale, drift weight, the band's widening and halts, 2 gradient steps); an
algorithm without one uses the zoo's own. ``record_video`` (which the zoo runs as a script and which takes no
``--gym-packages``) runs as that script, with the env registered.

Usage::

    python -m sb3_safe.zoo train --algo safe_sac --env MinitaurReal-v0 -f logs/ [-n 60000] [--hyperparams ...]
    python -m sb3_safe.zoo enjoy --algo safe_sac --env MinitaurReal-v0 -f logs/ -n 500 [--no-render]
    python -m sb3_safe.zoo record_video --algo safe_sac --env MinitaurReal-v0 -f logs/ -n 500
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from sb3_safe.safe_sac import SafeSAC

#: This package's zoo hyperparameter files, one per algorithm.
HYPERPARAMS = Path(__file__).resolve().parent / "zoo_hyperparams"
COMMANDS = ("train", "enjoy", "record_video")
#: The env the shipped hyperparameter files are for.
ENV_ID = "MinitaurReal-v0"


def register() -> None:
    """Add ``safe_sac`` to the zoo's algorithms (``rl_zoo3.utils.ALGOS``, which every zoo command reads)."""
    from rl_zoo3.utils import ALGOS

    ALGOS["safe_sac"] = SafeSAC


def hyperparams_file(algo: str) -> Path | None:
    """This package's hyperparameter file for ``algo``, where there is one."""
    path = HYPERPARAMS / f"{algo}.yml"
    return path if path.exists() else None


def _option(arguments: list[str], *names: str) -> str | None:
    """The value of the option ``names`` in ``arguments`` (``--algo sac`` or ``--algo=sac``); ``None``: not there."""
    for index, argument in enumerate(arguments):
        name, equals, value = argument.partition("=")
        if name in names:
            if equals:
                return value
            return arguments[index + 1] if index + 1 < len(arguments) else None
    return None


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        sys.exit(f"usage: python -m sb3_safe.zoo {{{','.join(COMMANDS)}}} [the zoo's arguments]\n\n{__doc__}")
    command, arguments = argv[0], argv[1:]
    register()
    if command == "train" and _option(arguments, "--conf-file", "-conf") is None:
        own = hyperparams_file(_option(arguments, "--algo") or "ppo")  # (the zoo's default algorithm)
        if own is not None and _option(arguments, "--env") == ENV_ID:  # the files hold MinitaurReal-v0 only
            arguments += ["--conf-file", str(own)]
    sys.argv = [f"rl_zoo3 {command}", *arguments]
    if command == "record_video":
        runpy.run_module("rl_zoo3.record_video", run_name="__main__")
    elif command == "enjoy":
        from rl_zoo3.enjoy import enjoy

        enjoy()
    else:
        from rl_zoo3.train import train

        train()


if __name__ == "__main__":
    main()
