"""The threads of a process: torch's and the math libraries', set in one place.

The rule (the README's "Threads", with what it measured): every process sets its own threads, 1 by default, and
the processes that run at once together use no more threads than the machine has cores. Over-subscribed cores
cost far more than the threads gain: the threads of one parallel operation wait for each other at its end, so a
thread that the scheduler put aside holds up all the others.
"""

from __future__ import annotations

import os

import numpy as np
import torch as th

#: The variables that the OpenMP runtime, MKL and OpenBLAS read when a process loads them.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def thread_environment(threads: int) -> dict[str, str]:
    """The environment variables that give a new process ``threads`` OpenMP/MKL/OpenBLAS threads.

    :param threads: a positive integer
    :raises ValueError: if ``threads`` is not a positive integer (``True`` and ``2.5`` are not)
    """
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValueError(f"threads must be a positive integer, got {threads!r}")
    return {name: str(int(threads)) for name in THREAD_VARIABLES}


def set_threads(threads: int) -> None:
    """Give this process ``threads`` compute threads, and its child processes from now on as many.

    It sets torch's intra-op threads (:func:`torch.set_num_threads`, which also sets the OpenMP and MKL threads of
    torch's own operations) and :data:`THREAD_VARIABLES` in ``os.environ``, which every process started from now on
    inherits (the spawned workers of ``train.analysis``, the 50 Hz control process, the hardware emulator). A library
    that read them already in this process keeps the count it read: NumPy's OpenBLAS reads its variable when NumPy
    is imported, so a process whose NumPy must keep to ``threads`` gets them before it starts (its parent calls
    this function, or the shell sets them), as the README's Threads says.

    :param threads: a positive integer
    :raises ValueError: if ``threads`` is not a positive integer (``0``, ``True``, ``2.5`` are not), before anything
        is set
    """
    environment = thread_environment(threads)
    th.set_num_threads(int(threads))
    os.environ.update(environment)
