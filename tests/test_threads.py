"""One place sets a process's threads: torch's, and the environment its child processes start with."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch as th

from sb3_safe.common.threads import THREAD_VARIABLES, set_threads, thread_environment


@pytest.fixture
def torch_threads():
    """Give torch back the threads it had: the tests that follow run with them."""
    before = th.get_num_threads()
    yield
    th.set_num_threads(before)


def test_set_threads_sets_torchs_threads_and_the_environment(monkeypatch, torch_threads):
    for name in THREAD_VARIABLES:
        monkeypatch.setenv(name, "7")
    set_threads(2)
    assert th.get_num_threads() == 2
    assert {name: os.environ[name] for name in THREAD_VARIABLES} == dict.fromkeys(THREAD_VARIABLES, "2")
    set_threads(np.int64(1))  # a NumPy integer is an integer
    assert th.get_num_threads() == 1 and os.environ["OPENBLAS_NUM_THREADS"] == "1"
    assert thread_environment(3) == {"OMP_NUM_THREADS": "3", "MKL_NUM_THREADS": "3", "OPENBLAS_NUM_THREADS": "3"}


@pytest.mark.subprocess
def test_a_child_process_starts_with_the_threads_set(monkeypatch, torch_threads):
    for name in THREAD_VARIABLES:
        monkeypatch.setenv(name, "7")
    set_threads(1)
    # torch reads OMP_NUM_THREADS when it starts: the child's intra-op threads are the parent's.
    child = "import os, torch; print(torch.get_num_threads(), os.environ['OPENBLAS_NUM_THREADS'])"
    result = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, check=True, timeout=120)
    assert result.stdout.split() == ["1", "1"]


@pytest.mark.parametrize("threads", [0, -1, True, 2.5, "2", None])
def test_set_threads_refuses_what_is_not_a_positive_integer_and_sets_nothing(monkeypatch, torch_threads, threads):
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    before = th.get_num_threads()
    with pytest.raises(ValueError, match=re.escape(f"got {threads!r}")):
        set_threads(threads)
    assert th.get_num_threads() == before and os.environ["OMP_NUM_THREADS"] == "7"
