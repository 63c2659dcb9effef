"""Asynchronous learning: the actor steps the env while a learner process takes the gradient steps.

In SB3's off-policy loop (``learning="lockstep"``, the default) every control step waits for the algorithm's
``gradient_steps`` gradient steps. With ``learning="async"`` the process that steps the env (the *actor*) runs SB3's
own ``collect_rollouts`` as before (callbacks see every step), and a second process (the *learner*, started with
the ``spawn`` method) holds the authoritative model and trains it continuously with the algorithm's own
``train(gradient_steps=k)`` on the replay data the actor writes:

- the replay buffer's arrays (and SafeSAC's recent-safety window) live in shared memory; only the actor writes
  them, through its usual ``_store_transition``, and publishes ``pos``, ``full``, its step count and training
  progress after each step; the learner samples only the rows published so far;
- every ``publish_every`` gradient steps the learner publishes the actor network's parameters
  (``policy.actor``) under a sequence lock (the counter is odd while it writes); the actor copies them into its
  policy before each action when they changed, never mid-forward, and never a half-written set;
- before a save the actor pulls the learner's whole state (networks, targets, optimizers, alpha, lambda, update
  count): a save holds the learner's latest networks, not the actor's copy;
- the actor checks the learner before every action: a learner process that died, or sent no heartbeat for
  ``heartbeat_timeout_s``, raises :class:`LearnerError`; one that falls behind (no weights published for
  ``stale_after_s`` of a model's acting while it has data to learn from, or fewer than ``min_updates_per_step``
  updates per step over the last ``behind_window`` steps) gives a :class:`LearnerBehindWarning`, and the metrics
  say by how much.

Logged by the actor: ``train/updates_per_step`` (the learner's gradient steps per control step over the last
``behind_window`` steps), ``train/learner_updates`` (its gradient steps in all), ``train/weights_version`` (the
version of the weights the policy acts with: one per publication), ``train/weights_lag_updates`` (the gradient steps
the learner took since it published them), ``train/weights_age_s`` (seconds since the learner last published), and
the algorithm's own ``train/...`` keys as the learner last recorded them.

An async run is resumable, not reproducible: how many gradient steps come between two control steps depends on the
machine's speed. ``lockstep`` stays the reproducible mode.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
import warnings
import zlib
from collections import deque
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import set_random_seed

#: The values of the ``learning`` option.
LEARNING_MODES = ("lockstep", "async")


class LearnerError(RuntimeError):
    """The asynchronous learner process died, hung, or failed; the actor stops rather than act on stale weights."""


class _LearnerFailed(LearnerError):
    """The learner process raised, and sent its traceback (the message holds it)."""


class LearnerBehindWarning(UserWarning):
    """The asynchronous learner falls behind the actor (few updates per step, or no weights published lately)."""


@dataclass(frozen=True)
class AsyncOptions:
    """The settings of asynchronous learning.

    :param publish_every: gradient steps between two publications of the actor's weights (and the learner's
        training chunk: it reads commands and the actor's progress between chunks)
    :param max_updates_per_step: the most gradient steps the learner takes per control step past
        ``learning_starts`` (counting the model's updates in all); ``None``: as many as it can
    :param wait_for_updates_per_step: before each control step the actor waits until the learner has taken this many
        gradient steps per control step past ``learning_starts`` (counting the model's updates in all, less one
        training chunk); ``None``: it never waits. For a simulated robot, which is stepped faster than the learner
        learns: it keeps lockstep's updates per step, with the acting overlapped with the learning. Never on a real
        robot, which cannot wait. At most ``max_updates_per_step``
    :param min_updates_per_step: a :class:`LearnerBehindWarning` when the learner's updates per control step over the
        last ``behind_window`` steps fall below this; ``None``: no such warning (the metric is logged anyway)
    :param behind_window: the control steps over which ``train/updates_per_step`` is measured
    :param stale_after_s: a :class:`LearnerBehindWarning` when the learner published no weights of a model for this
        long of the model's acting while it had data to learn from and room under ``max_updates_per_step``
        (:class:`BehindMonitor`)
    :param heartbeat_timeout_s: a learner that sends no heartbeat (it sends one between training chunks) for this
        long is taken for hung: :class:`LearnerError`
    :param start_timeout_s: how long the actor waits for the learner process to start (import torch, load the model)
    :param threads: the learner process's compute threads (:func:`sb3_safe.common.threads.set_threads`)
    :param learner_niceness: how much lower the learner process's CPU priority is than the actor's (the ``nice``
        increment, 0 to 19; the niceness stops at 19): a policy acting at a robot's control rate comes first, and
        the learner takes the CPU time left over. ``None``: 10 where the actor does not wait for the learner
        (``wait_for_updates_per_step`` ``None``: a robot), 0 where it does (a simulated robot waits for its
        updates, so a learner below it and beside other programs would only slow the run)
    :raises ValueError: naming a bad value
    """

    publish_every: int = 2
    max_updates_per_step: float | None = None
    wait_for_updates_per_step: float | None = None
    min_updates_per_step: float | None = None
    behind_window: int = 500
    stale_after_s: float = 10.0
    heartbeat_timeout_s: float = 60.0
    start_timeout_s: float = 300.0
    threads: int = 1
    learner_niceness: int | None = None

    def __post_init__(self) -> None:
        for name in ("publish_every", "behind_window", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        niceness = self.learner_niceness
        if niceness is not None and (
            isinstance(niceness, bool) or not isinstance(niceness, (int, np.integer)) or not 0 <= niceness <= 19
        ):
            raise ValueError(f"learner_niceness must be None or an integer from 0 to 19, got {niceness!r}")
        for name in ("max_updates_per_step", "wait_for_updates_per_step", "min_updates_per_step"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not (np.isfinite(value) and value > 0)):
                raise ValueError(f"{name} must be None or a positive number, got {value!r}")
        wait, most = self.wait_for_updates_per_step, self.max_updates_per_step
        if wait is not None and most is not None and wait > most:
            raise ValueError(
                f"wait_for_updates_per_step ({wait!r}) must not exceed max_updates_per_step ({most!r}): the actor "
                f"would wait for updates the learner is not allowed to take"
            )
        for name in ("stale_after_s", "heartbeat_timeout_s", "start_timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")


#: How long the actor waits for a learner process whose pipe broke to end, so that its exit code can be read (short:
#: beside a robot the actor sends nothing meanwhile).
LOST_PROCESS_JOIN_S = 1.0

#: ``AsyncOptions.learner_niceness`` where it is ``None`` and the actor does not wait for the learner.
ROBOT_LEARNER_NICENESS = 10


def learner_niceness(options: AsyncOptions) -> int:
    """The ``nice`` increment of the learner process under ``options``."""
    if options.learner_niceness is not None:
        return int(options.learner_niceness)
    return ROBOT_LEARNER_NICENESS if options.wait_for_updates_per_step is None else 0


def _lower_priority(increment: int) -> None:
    """Lower this process's CPU priority by ``increment`` (``nice``), every thread of it: on Linux a niceness is a
    thread's, and the threads a library started at import (a BLAS pool) would keep the old one."""
    target = min(19, os.getpriority(os.PRIO_PROCESS, 0) + increment)
    try:
        threads = [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the process's niceness is all there is
        threads = [0]
    for tid in threads:
        with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
            os.setpriority(os.PRIO_PROCESS, tid, target)


def to_async_options(options: AsyncOptions | dict[str, Any] | None) -> AsyncOptions:
    """``options`` as :class:`AsyncOptions` (``None``: the defaults; a dict: its fields).

    :raises ValueError: for a value that is none of these, or a field that :class:`AsyncOptions` lacks
    """
    if options is None:
        return AsyncOptions()
    if isinstance(options, AsyncOptions):
        return options
    if isinstance(options, dict):
        unknown = set(options) - {field.name for field in dataclasses.fields(AsyncOptions)}
        if unknown:
            raise ValueError(f"unknown async option(s) {sorted(unknown)}; AsyncOptions has {AsyncOptions.__annotations__}")
        return AsyncOptions(**options)
    raise ValueError(f"async_options must be None, a dict or AsyncOptions, got {options!r}")


def check_learning(learning: str) -> str:
    """:raises ValueError: if ``learning`` is not one of :data:`LEARNING_MODES`"""
    if learning not in LEARNING_MODES:
        raise ValueError(f"learning must be one of {LEARNING_MODES}, got {learning!r}")
    return learning


# --- Shared memory ----------------------------------------------------------------------------------------------


class _SharedArrays:
    """Named numpy arrays in one shared-memory block (``layout``: name -> (shape, dtype)). The creator unlinks it."""

    def __init__(self, layout: dict[str, tuple[tuple[int, ...], str]], name: str | None = None) -> None:
        self.layout = layout
        offsets, size = {}, 0
        for key, (shape, dtype) in layout.items():
            offsets[key] = size
            size += -(-int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize // 64) * 64  # 64-byte aligned
        self.size = max(size, 64)
        self.owner = name is None
        self.memory = shared_memory.SharedMemory(name=name, create=self.owner, size=self.size if self.owner else 0)
        self.bytes = np.ndarray((self.size,), dtype=np.uint8, buffer=self.memory.buf)
        self.arrays = {
            key: np.ndarray(shape, dtype=dtype, buffer=self.memory.buf, offset=offsets[key])
            for key, (shape, dtype) in layout.items()
        }
        self.offsets = offsets

    @property
    def spec(self) -> tuple[str, dict[str, tuple[tuple[int, ...], str]]]:
        return self.memory.name, self.layout

    @classmethod
    def attach(cls, spec: tuple[str, dict[str, tuple[tuple[int, ...], str]]]) -> _SharedArrays:
        return cls(spec[1], name=spec[0])

    def views_of(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """The arrays of this layout in another byte array of the same size (a snapshot)."""
        return {
            key: np.ndarray(shape, dtype=dtype, buffer=flat, offset=self.offsets[key])
            for key, (shape, dtype) in self.layout.items()
        }

    def close(self) -> None:
        self.arrays, self.bytes = {}, None
        self.memory.close()
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                self.memory.unlink()


def _buffer_arrays(buffer: ReplayBuffer) -> dict[str, np.ndarray]:
    """The per-row arrays of a replay buffer (observations, actions, rewards, dones, timeouts, SafeSAC's safeties)."""
    return {
        name: value
        for name, value in vars(buffer).items()
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == buffer.buffer_size
    }


def _state_arrays(model: BaseAlgorithm) -> dict[str, np.ndarray]:
    """The model's arrays that the actor writes and the learner's ``train`` reads (SafeSAC's recent window)."""
    return {name: getattr(model, name) for name in getattr(model, "_async_shared_arrays", ())}


def _state_counters(model: BaseAlgorithm) -> tuple[str, ...]:
    return tuple(getattr(model, "_async_shared_counters", ()))


# Columns of the actor's table (one row per model; written by the actor only) and of the learner's.
A_POS, A_FULL, A_TIMESTEPS, A_PROGRESS, A_COUNTERS = range(5)
L_SEQ, L_UPDATES, L_PUBLISHED_AT, L_PUBLISHED_UPDATES, L_CRC = range(5)


# --- The learner process ----------------------------------------------------------------------------------------


@dataclass
class _Slot:
    """What the learner process needs to take up one model."""

    model_class: type[BaseAlgorithm]
    model_bytes: bytes
    device: str
    buffer_spec: tuple
    weights_spec: tuple
    counters: tuple[str, ...]


def _full_state(model: BaseAlgorithm) -> bytes:
    """Everything a save holds that training changes: the networks with their targets, the optimizers, the torch
    variables (alpha's log, lambda) and the update count."""
    _, variables = model._get_torch_save_params()  # noqa: SLF001
    state = dict(
        params=model.get_parameters(),
        variables={name: getattr(model, name).detach().cpu() for name in variables},
        n_updates=model._n_updates,  # noqa: SLF001
    )
    data = io.BytesIO()
    th.save(state, data)
    return data.getvalue()


def _publish(model: BaseAlgorithm, weights: _SharedArrays, row: np.ndarray) -> None:
    """Write the actor network's parameters under the sequence lock: odd while writing, even when whole. The reader
    checks the sequence before and after its copy, and the copy's CRC-32 against the one written with it: the
    sequence alone relies on the stores reaching memory in program order, as x86-64 keeps them and ARM need not."""
    row[L_SEQ] += 1
    with th.no_grad():
        for name, tensor in model.policy.actor.state_dict().items():
            weights.arrays[name][...] = tensor.detach().cpu().numpy()
    row[L_CRC] = zlib.crc32(weights.bytes)
    row[L_PUBLISHED_UPDATES] = model._n_updates  # noqa: SLF001
    row[L_PUBLISHED_AT] = time.time()
    row[L_SEQ] += 1


def _learner_main(connection, control_spec: tuple, options: AsyncOptions, seed: int | None) -> None:
    """The learner process: take up the models (its first message), then train whichever is furthest behind its
    share, for ever."""
    try:
        from sb3_safe.common.threads import set_threads

        _lower_priority(learner_niceness(options))  # first: the robot's control rate comes before any learning
        # Ctrl-C in the terminal reaches the whole process group: the actor handles it (and stops this process after
        # taking its state back), so the learner does not die under it first.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        connection.send(("started", os.getpid()))
        slots: list[_Slot] = connection.recv()
        set_threads(options.threads)
        if seed is not None:
            set_random_seed(seed)
        control = _SharedArrays.attach(control_spec)
        actor_table, learner_table, heartbeat = (control.arrays[key] for key in ("actor", "learner", "heartbeat"))
        models, attached = [], [control]
        for index, slot in enumerate(slots):
            model = slot.model_class.load(io.BytesIO(slot.model_bytes), device=slot.device)
            shared = _SharedArrays.attach(slot.buffer_spec)
            weights = _SharedArrays.attach(slot.weights_spec)
            attached += [shared, weights]
            for key, array in shared.arrays.items():
                kind, name = key.split(".", 1)
                setattr(model.replay_buffer if kind == "buffer" else model, name, array)
            model.set_logger(Logger(None, []))  # the learner's records go to the actor as stats
            learner_table[index, L_UPDATES] = model._n_updates  # noqa: SLF001
            _publish(model, weights, learner_table[index])
            models.append((model, weights))
        latest_stats: dict[int, dict[str, float]] = {}  # since the last "stats" answer
        last_stats: dict[int, dict[str, float]] = {}  # the latest of each model, for a sync
        parent = mp.parent_process()
        heartbeat[0] = time.time()
        connection.send(("ready", os.getpid()))
        while True:
            heartbeat[0] = time.time()
            if parent is not None and not parent.is_alive():
                return  # the actor is gone: nobody to learn for
            while connection.poll():
                command = connection.recv()
                if command[0] == "stop":
                    connection.send(("stopped",))
                    return
                if command[0] == "sync":
                    index = command[1]
                    model = models[index][0]
                    seq = int(learner_table[index, L_SEQ])
                    connection.send(("state", index, _full_state(model), seq, last_stats.get(index, {})))
                elif command[0] == "stats":
                    connection.send(("stats", dict(latest_stats)))
                    latest_stats = {}
            index = _choose(models, actor_table, options)
            if index is None:
                connection.poll(0.002)  # nothing to learn: wait for a command or the next step
                continue
            model, weights = models[index]
            row = actor_table[index]
            model.replay_buffer.pos = int(row[A_POS])
            model.replay_buffer.full = bool(row[A_FULL])
            model.num_timesteps = int(row[A_TIMESTEPS])
            model._current_progress_remaining = float(row[A_PROGRESS])  # noqa: SLF001 (the learning-rate schedule)
            for offset, name in enumerate(slots[index].counters):
                setattr(model, name, int(row[A_COUNTERS + offset]))
            model.train(gradient_steps=options.publish_every, batch_size=model.batch_size)
            latest_stats[index] = last_stats[index] = {
                key: float(value) for key, value in model.logger.name_to_value.items() if np.isscalar(value)
            }
            model.logger.dump()  # no outputs: this only clears the records
            _publish(model, weights, learner_table[index])
            learner_table[index, L_UPDATES] = model._n_updates  # noqa: SLF001 (after: counted updates are published)
    except BaseException:  # noqa: BLE001 (whatever it is, the actor must hear of it)
        with contextlib.suppress(Exception):
            connection.send(("error", traceback.format_exc()))
        raise SystemExit(1) from None


def _choose(models: list, actor_table: np.ndarray, options: AsyncOptions) -> int | None:
    """The model to train next: of those with data past ``learning_starts`` and room under the throttle, the one
    with the fewest updates per step (so that each model's updates follow its own steps, as in lockstep)."""
    best, best_ratio = None, np.inf
    for index, (model, _) in enumerate(models):
        row = actor_table[index]
        steps = int(row[A_TIMESTEPS]) - model.learning_starts
        if steps <= 0 or (row[A_POS] < 1 and not row[A_FULL]):
            continue
        updates = model._n_updates  # noqa: SLF001
        if options.max_updates_per_step is not None and updates + options.publish_every > options.max_updates_per_step * steps:
            continue
        ratio = updates / steps
        if ratio < best_ratio:
            best, best_ratio = index, ratio
    return best


# --- The actor's side -------------------------------------------------------------------------------------------


class AsyncLearner:
    """The actor's handle on one learner process that trains ``models`` (one per task for the multi-task learner).

    Made by the algorithms themselves (:class:`AsyncLearningMixin`, ``MultiTaskSafeSAC(learning="async")``) at the
    start of ``learn`` and stopped at its end; between ``learn`` calls the models are ordinary ones again (their
    replay buffers in private memory, their networks the learner's last).

    :param models: off-policy SB3 models with an actor network (SAC, TD3, SafeSAC) and a plain ``ReplayBuffer``
    :param options: :class:`AsyncOptions`
    :raises ValueError: for a model that cannot learn asynchronously (no ``policy.actor``, a dict replay buffer, a
        ``VecNormalize`` env)
    :raises LearnerError: if the learner process does not start
    """

    def __init__(self, models: list[BaseAlgorithm], options: AsyncOptions) -> None:
        for model in models:
            _check_model(model)
        _check_shared_memory_room(models)  # before any block is made
        self.models = list(models)
        self.options = options
        n = len(models)
        counters = max((len(_state_counters(model)) for model in models), default=0)
        self._control = _SharedArrays(
            {"actor": ((n, A_COUNTERS + counters), "float64"), "learner": ((n, 5), "float64"), "heartbeat": ((1,), "float64")}
        )
        self._actor_table = self._control.arrays["actor"]
        self._learner_table = self._control.arrays["learner"]
        self._heartbeat = self._control.arrays["heartbeat"]
        self._shared: list[_SharedArrays] = []
        self._weights: list[_SharedArrays] = []
        self._snapshots: list[np.ndarray] = []
        self._seen_seq = [0] * n  # the sequence number of the weights each policy acts with
        self._acting_updates = [model._n_updates for model in models]  # noqa: SLF001 (and the updates they had)
        self._behind = BehindMonitor(n, options)
        self._stats_requested_at: float | None = None
        self._last_request = 0.0
        self.process = None
        self._connection = None  # the pipe to the learner, once it starts
        slots = []
        try:
            for index, model in enumerate(models):
                model_bytes = io.BytesIO()
                model.save(model_bytes)  # no replay buffer: that goes by shared memory
                arrays = {f"buffer.{k}": v for k, v in _buffer_arrays(model.replay_buffer).items()}
                arrays.update({f"model.{k}": v for k, v in _state_arrays(model).items()})
                shared = _SharedArrays({key: (value.shape, value.dtype.str) for key, value in arrays.items()})
                self._shared.append(shared)
                for key, value in arrays.items():  # the actor's arrays become views of the shared ones
                    shared.arrays[key][...] = value
                    kind, name = key.split(".", 1)
                    setattr(model.replay_buffer if kind == "buffer" else model, name, shared.arrays[key])
                state = model.policy.actor.state_dict()
                weights = _SharedArrays(
                    {name: (tuple(t.shape), t.detach().cpu().numpy().dtype.str) for name, t in state.items()}
                )
                self._weights.append(weights)
                self._snapshots.append(np.empty(weights.size, dtype=np.uint8))
                self.publish_progress(index, model)
                slots.append(
                    _Slot(
                        type(model),
                        model_bytes.getvalue(),
                        str(model.device),
                        shared.spec,
                        weights.spec,
                        _state_counters(model),
                    )
                )
            context = mp.get_context("spawn")
            self._connection, child = context.Pipe(duplex=True)
            seed = next((model.seed for model in models if model.seed is not None), None)
            # The models go by the pipe once the process runs, not with its start: spawn writes what it starts a
            # process with into a pipe it holds both ends of until the write is done, so a child that dies before
            # reading (a script without a main guard) would leave a start with megabytes to write hanging for ever.
            self.process = context.Process(
                target=_learner_main, args=(child, self._control.spec, options, seed), daemon=True, name="sb3-learner"
            )
            # Ctrl-C reaches the whole process group: a learner still importing, before it ignores SIGINT itself,
            # would die of it. Ignored while it starts, the signal stays ignored in it (an exec keeps an ignored one).
            in_main = threading.current_thread() is threading.main_thread()
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None
            try:
                self.process.start()
            finally:
                if previous is not None:
                    signal.signal(signal.SIGINT, previous)
            child.close()
            self._receive_start()
            try:
                self._connection.send(slots)
            except OSError:
                self._lost("start")
            self._receive(("ready",), options.start_timeout_s, "start")
            # The learner's first publication is the policy's own weights.
            self._seen_seq = [int(self._learner_table[index, L_SEQ]) for index in range(n)]
        except BaseException:
            self.close(sync=False)
            raise

    def _receive_start(self) -> None:
        """Wait for the learner process to run (:raises LearnerError: if it dies first, with the likely cause)."""
        try:
            self._receive(("started",), self.options.start_timeout_s, "start")
        except _LearnerFailed:
            raise  # its own traceback says why
        except LearnerError:
            if self.process.is_alive():
                raise  # it did not start in time
            raise LearnerError(
                f"the asynchronous learner process died as it started (exit code {self.process.exitcode}). It is "
                f"started with the 'spawn' method, which imports the main module again: a script that learns "
                f'asynchronously must start learning under `if __name__ == "__main__":`. The process\'s own error, '
                f"if any, is on stderr above."
            ) from None

    # The actor's step -----------------------------------------------------------------------------------------

    def before_step(self, index: int, model: BaseAlgorithm) -> None:
        """Before an action of ``models[index]``: check the learner, then take up its latest published weights.

        :raises LearnerError: if the learner died or hung
        """
        self.check()
        self._wait_for_updates(index, model)
        self.pull_weights(index, model)

    def _wait_for_updates(self, index: int, model: BaseAlgorithm) -> None:
        """Wait until ``models[index]``'s learner has the updates ``wait_for_updates_per_step`` asks for (a dead or
        hung learner raises :class:`LearnerError` meanwhile)."""
        ratio = self.options.wait_for_updates_per_step
        if ratio is None:
            return
        needed = ratio * (model.num_timesteps - model.learning_starts) - self.options.publish_every
        while self._learner_table[index, L_UPDATES] < needed:
            time.sleep(0.0002)
            self._poll()
            self.check()

    def after_step(self, index: int, model: BaseAlgorithm) -> None:
        """After a step of ``models[index]`` (its transition stored): publish its progress, log, and warn if behind."""
        self.publish_progress(index, model)
        self._poll()
        self._record(index, model)

    def publish_progress(self, index: int, model: BaseAlgorithm) -> None:
        """Tell the learner how far the actor is: the buffer's ``pos``/``full`` (the rows it may sample), the steps,
        the training progress (the learning-rate schedule) and the algorithm's shared counters."""
        row = self._actor_table[index]
        for offset, name in enumerate(_state_counters(model)):
            row[A_COUNTERS + offset] = getattr(model, name)
        row[A_PROGRESS] = model._current_progress_remaining  # noqa: SLF001
        row[A_TIMESTEPS] = model.num_timesteps
        row[A_FULL] = float(model.replay_buffer.full)
        row[A_POS] = model.replay_buffer.pos  # last: the rows below it are written

    def pull_weights(self, index: int, model: BaseAlgorithm) -> bool:
        """Copy the learner's latest published actor weights into ``model``'s policy if there are newer ones than
        those it acts with; a set being written (odd sequence) or one that changed during the copy is left for the
        next step. :return: whether the policy changed"""
        row = self._learner_table[index]
        seq = int(row[L_SEQ])
        if seq <= self._seen_seq[index] or seq % 2:
            return False
        weights, snapshot = self._weights[index], self._snapshots[index]
        np.copyto(snapshot, weights.bytes)
        published_updates, crc = int(row[L_PUBLISHED_UPDATES]), int(row[L_CRC])
        if int(row[L_SEQ]) != seq or zlib.crc32(snapshot) != crc:
            return False  # written over while we copied: the next step takes the newer set
        with th.no_grad():
            views = weights.views_of(snapshot)
            for name, tensor in model.policy.actor.state_dict().items():
                tensor.copy_(th.from_numpy(views[name]))
        self._seen_seq[index], self._acting_updates[index] = seq, published_updates
        return True

    def check(self) -> None:
        """:raises LearnerError: if the learner process is dead (with its traceback where it sent one) or hung"""
        if self.process is None or not self.process.is_alive():
            code = None if self.process is None else self.process.exitcode
            detail = self._drain_error()
            raise LearnerError(
                f"the asynchronous learner process died (exit code {code}); the actor stops rather than act on "
                f"weights that no longer learn: its networks are those of the last sync (the last save)"
                + (f"; the learner's error:\n{detail}" if detail else "")
            )
        last_heartbeat = float(self._heartbeat[0])  # 0 until the learner has taken up its models
        silent = time.time() - last_heartbeat
        if last_heartbeat > 0 and silent > self.options.heartbeat_timeout_s:
            raise LearnerError(
                f"the asynchronous learner process (pid {self.process.pid}) sent no heartbeat for {silent:.0f} s "
                f"(heartbeat_timeout_s={self.options.heartbeat_timeout_s}): taken for hung"
            )

    # Sync and stop --------------------------------------------------------------------------------------------

    def sync(self, index: int, model: BaseAlgorithm) -> None:
        """Take ``models[index]``'s whole state from the learner into ``model`` (before a save).

        :raises LearnerError: if the learner is dead, or does not answer within ``heartbeat_timeout_s``
        """
        self.check()
        try:
            self._connection.send(("sync", index))
        except OSError:
            self._lost("sync")
        _, _, state, seq, stats = self._receive(("state", index), self.options.heartbeat_timeout_s, "sync")
        self._record_stats({index: stats})  # the training records that go with the state
        state = th.load(io.BytesIO(state), map_location=model.device, weights_only=False)
        model.set_parameters(state["params"], exact_match=True, device=model.device)
        with th.no_grad():
            for name, value in state["variables"].items():
                getattr(model, name).data.copy_(value)
        model._n_updates = state["n_updates"]  # noqa: SLF001
        if seq >= self._seen_seq[index]:  # those weights (or newer) are in the policy now
            self._seen_seq[index], self._acting_updates[index] = seq, state["n_updates"]

    def updates(self, index: int) -> int:
        """The gradient steps ``models[index]`` has taken in all (the learner's count)."""
        return int(self._learner_table[index, L_UPDATES])

    def weights_version(self, index: int) -> int:
        """The version of the weights ``models[index]``'s policy acts with (one per publication)."""
        return self._seen_seq[index] // 2

    def close(self, sync: bool = True) -> None:
        """Stop the learner (its state first taken into the models where ``sync`` and it is healthy), and give the
        models private copies of their shared arrays again. A dead, hung or unresponsive learner is killed."""
        healthy = self._healthy()
        try:
            if healthy and sync:
                for index, model in enumerate(self.models):
                    self.sync(index, model)
        finally:
            if self.process is not None:
                if healthy and self.process.is_alive():
                    with contextlib.suppress(OSError, EOFError, LearnerError):
                        self._connection.send(("stop",))
                        self._receive(("stopped",), 10.0, "stop")
                        self.process.join(10.0)
                if self.process.is_alive():
                    self.process.kill()
                self.process.join()
                self._connection.close()
            for model, shared in zip(self.models, self._shared):
                for key in shared.arrays:
                    kind, name = key.split(".", 1)
                    owner = model.replay_buffer if kind == "buffer" else model
                    setattr(owner, name, np.array(getattr(owner, name)))  # a private copy
                shared.close()
            for block in [*self._weights, self._control]:
                block.close()
            self._shared, self._weights = [], []
            self.process = None

    def _healthy(self) -> bool:
        try:
            self.check()
        except LearnerError:
            return False
        return True

    # Messages and metrics -------------------------------------------------------------------------------------

    def _receive(self, expected: tuple, timeout_s: float, what: str) -> tuple:
        """The learner's next message that starts with ``expected`` (stats on the way are taken up)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                ready = self._connection.poll(0.05)
                message = self._connection.recv() if ready else None
            except (EOFError, OSError):  # the other end is gone
                self._lost(what)
            if message is not None:
                if message[: len(expected)] == expected:
                    return message
                self._take(message)
            elif self.process is None or not self.process.is_alive():
                self.check()
        raise LearnerError(f"the asynchronous learner did not answer {what!r} within {timeout_s} s")

    def _lost(self, what: str) -> None:
        """The pipe to the learner broke during ``what``: the process is on its way out, so give it a moment to
        end, and say how it ended.

        :raises LearnerError: always
        """
        if self.process is not None:
            self.process.join(LOST_PROCESS_JOIN_S)
        self.check()
        raise LearnerError(f"lost the connection to the asynchronous learner process during {what!r}") from None

    def _take(self, message: tuple) -> None:
        if message[0] == "error":
            raise _LearnerFailed(f"the asynchronous learner failed:\n{message[1]}")
        if message[0] == "stats":
            self._stats_requested_at = None  # answered: the next request may go
            self._record_stats(message[1])

    def _record_stats(self, stats_of: dict[int, dict[str, float]]) -> None:
        """The learner's latest training records (``train/actor_loss``, ``train/lambda``, ...) into each model's log."""
        for index, stats in stats_of.items():
            logger = getattr(self.models[index], "_logger", None)
            if logger is not None:
                for key, value in stats.items():
                    logger.record(key, value)

    def _drain_error(self) -> str | None:
        if self._connection is None:  # stopped before the learner started (an error while setting it up)
            return None
        with contextlib.suppress(OSError, EOFError):
            while self._connection.poll():
                message = self._connection.recv()
                if message[0] == "error":
                    return message[1]
        return None

    def _poll(self) -> None:
        """Take up the learner's answers, and ask for its latest training records twice a second."""
        try:
            while self._connection.poll():
                self._take(self._connection.recv())
            now = time.monotonic()
            if self._stats_requested_at is None and now - self._last_request > 0.5:
                self._connection.send(("stats",))
                self._stats_requested_at = self._last_request = now
        except (EOFError, OSError):  # the other end is gone
            self._lost("a step")

    def _record(self, index: int, model: BaseAlgorithm) -> None:
        row = self._learner_table[index]
        updates, steps = int(row[L_UPDATES]), model.num_timesteps - model.learning_starts
        now = time.time()
        reason = self._behind.record(index, steps, updates, float(row[L_PUBLISHED_AT]), now)
        logger = getattr(model, "_logger", None)
        if logger is not None:
            logger.record("train/learner_updates", updates)
            logger.record("train/weights_version", self.weights_version(index))
            logger.record("train/weights_lag_updates", max(0, updates - self._acting_updates[index]))
            logger.record("train/weights_age_s", now - float(row[L_PUBLISHED_AT]))
            rate = self._behind.updates_per_step(index)
            if rate is not None:
                logger.record("train/updates_per_step", rate)
        if reason is not None:
            warnings.warn(f"the asynchronous learner falls behind the actor: {reason}", LearnerBehindWarning, stacklevel=2)


class BehindMonitor:
    """Whether the asynchronous learner falls behind the actor, model by model, from what the actor reads after each
    of its steps. Behind is *stale* or *slow*:

    - stale: the model's learner is *due* (more than one training chunk short of the throttle, with data to learn
      from) and published none of its weights for ``stale_after_s`` of the model's own acting. The clock runs only
      while the model acts: it starts again at the first step of a model that another one's steps came before.
      While one task acts, the learner serves it first (the fewest updates per step), so a task that stopped acting
      may wait a chunk for its last updates until it acts again; the time it spent idle is not the learner's delay.
    - slow: fewer than ``min_updates_per_step`` updates per control step over the last ``behind_window`` steps.

    :param n: the number of models
    :param options: :class:`AsyncOptions` (``publish_every``, ``max_updates_per_step``, ``stale_after_s``,
        ``min_updates_per_step``, ``behind_window``)
    """

    def __init__(self, n: int, options: AsyncOptions) -> None:
        self.options = options
        self._window = [deque(maxlen=options.behind_window + 1) for _ in range(n)]
        self._due_since: list[float | None] = [None] * n
        self._warned = [False] * n
        self._acting: int | None = None  # the model of the last step recorded

    def updates_per_step(self, index: int) -> float | None:
        """The learner's updates per control step of ``index`` over the window (``None`` before two steps)."""
        window = self._window[index]
        if len(window) < 2:
            return None
        (steps0, updates0), (steps1, updates1) = window[0], window[-1]
        return (updates1 - updates0) / max(1, steps1 - steps0)

    def record(self, index: int, steps: int, updates: int, published_at: float, now: float) -> str | None:
        """Record a step of model ``index``.

        :param steps: the model's control steps past ``learning_starts``, this one counted
        :param updates: the model's gradient steps in all, as the learner last published them
        :param published_at: when the learner last published the model's weights (``time.time()``)
        :param now: the time of this step
        :return: why the learner is behind, the first step it is since it last was not; ``None`` otherwise
        """
        options = self.options
        if index != self._acting:  # the model acts again (or for the first time): its idle time does not count
            self._acting, self._due_since[index] = index, None
        if steps > 0:
            self._window[index].append((steps, updates))
        due = steps > 0 and (
            options.max_updates_per_step is None or updates + 2 * options.publish_every <= options.max_updates_per_step * steps
        )
        if not due:
            self._due_since[index] = None
        elif self._due_since[index] is None:
            self._due_since[index] = now
        stale = due and now - max(published_at, self._due_since[index]) > options.stale_after_s
        rate = self.updates_per_step(index)
        slow = (
            options.min_updates_per_step is not None
            and rate is not None
            and len(self._window[index]) > options.behind_window
            and rate < options.min_updates_per_step
        )
        if not (stale or slow):
            self._warned[index] = False
            return None
        if self._warned[index]:
            return None
        self._warned[index] = True
        if stale:
            return f"no weights published for {now - published_at:.1f} s (stale_after_s={options.stale_after_s})"
        return (
            f"{rate:.2f} updates per step over the last {options.behind_window} steps "
            f"(min_updates_per_step={options.min_updates_per_step})"
        )


#: Where Linux keeps POSIX shared memory (a tmpfs; a container's is often small).
SHARED_MEMORY_FOLDER = "/dev/shm"


def _check_shared_memory_room(models: list[BaseAlgorithm]) -> None:
    """Refuse to start where the shared-memory file system cannot hold the replay buffers: a block larger than its
    free room is created all the same, and the first write beyond that room kills the actor with SIGBUS.

    :raises LearnerError: naming the bytes needed and free
    """
    if not os.path.isdir(SHARED_MEMORY_FOLDER):
        return  # another system's shared memory: no such limit to read
    needed = sum(
        array.nbytes
        for model in models
        for array in [*_buffer_arrays(model.replay_buffer).values(), *_state_arrays(model).values()]
    )
    room = os.statvfs(SHARED_MEMORY_FOLDER)
    free = room.f_bavail * room.f_frsize
    if needed > free:
        raise LearnerError(
            f"asynchronous learning puts the replay buffers ({needed / 2**20:.0f} MiB) in shared memory, but "
            f"{SHARED_MEMORY_FOLDER} has {free / 2**20:.0f} MiB free: give it more room (a container: --shm-size), "
            f"or use a smaller buffer_size"
        )


def _check_model(model: BaseAlgorithm) -> None:
    if getattr(model.policy, "actor", None) is None:
        raise ValueError(
            f"asynchronous learning needs a policy with an actor network (SAC, TD3, SafeSAC), got {type(model).__name__}"
        )
    buffer = getattr(model, "replay_buffer", None)
    if not isinstance(buffer, ReplayBuffer) or isinstance(buffer, DictReplayBuffer):
        raise ValueError(f"asynchronous learning shares a ReplayBuffer's arrays (not a dict's), got {type(buffer).__name__}")
    if getattr(model, "_vec_normalize_env", None) is not None:
        raise ValueError(
            "asynchronous learning does not support a VecNormalize env (the learner has no env to normalise with)"
        )


class AsyncLearningMixin:
    """``learning="lockstep"`` (SB3's loop: ``gradient_steps`` gradient steps after every rollout) or ``"async"`` (a
    learner process trains while the actor steps the env; :mod:`sb3_safe.common.async_learning`) for an off-policy
    SB3 algorithm with an actor network: ``class AsyncSAC(AsyncLearningMixin, SAC)``. :class:`~sb3_safe.SafeSAC` is
    one.

    In async mode ``learn`` starts the learner and stops it at its end (its state taken into this model first);
    ``save`` takes the learner's state first; ``train`` takes no gradient steps in the actor. Between ``learn``
    calls the model is an ordinary one. A subclass that overrides ``train`` returns at once while :attr:`learner` is
    set (as :class:`~sb3_safe.SafeSAC` does), since its ``train`` comes before the mixin's.

    :param learning: ``"lockstep"`` (the default) or ``"async"``
    :param async_options: :class:`AsyncOptions`, or a dict of its fields (``None``: the defaults)
    """

    def __init__(
        self, *args: Any, learning: str = "lockstep", async_options: AsyncOptions | dict | None = None, **kwargs: Any
    ) -> None:
        self.learning = check_learning(learning)
        self.async_options = to_async_options(async_options)
        self._async: AsyncLearner | None = None
        super().__init__(*args, **kwargs)

    @property
    def learner(self) -> AsyncLearner | None:
        """The running asynchronous learner (``None``: lockstep, or outside ``learn``)."""
        return getattr(self, "_async", None)

    @property
    def learner_updates(self) -> int:
        """The gradient steps taken in all (the learner's count while it runs)."""
        learner = self.learner
        return self._n_updates if learner is None else learner.updates(0)  # type: ignore[attr-defined]

    @property
    def weights_version(self) -> int:
        """The version of the weights the policy acts with (one per publication; 0 outside an async ``learn``)."""
        learner = self.learner
        return 0 if learner is None else learner.weights_version(0)

    def _setup_learn(self, *args: Any, **kwargs: Any):
        result = super()._setup_learn(*args, **kwargs)  # type: ignore[misc]
        if getattr(self, "learning", "lockstep") == "async" and self.learner is None:
            self._async = AsyncLearner([self], self.async_options)  # type: ignore[list-item]
        return result

    def learn(self, *args: Any, **kwargs: Any):
        try:
            result = super().learn(*args, **kwargs)  # type: ignore[misc]
        except BaseException:
            self._stop_learner(quiet=True)
            raise
        self._stop_learner()
        return result

    def _stop_learner(self, quiet: bool = False) -> None:
        learner, self._async = self.learner, None
        if learner is not None:
            if quiet:  # already failing: keep that error, not one of the stop's
                with contextlib.suppress(Exception):
                    learner.close(sync=True)
            else:
                learner.close(sync=True)

    def _sample_action(self, *args: Any, **kwargs: Any):
        if self.learner is not None:
            self.learner.before_step(0, self)  # type: ignore[arg-type]
        return super()._sample_action(*args, **kwargs)  # type: ignore[misc]

    def _on_step(self) -> None:
        super()._on_step()  # type: ignore[misc]
        if self.learner is not None:
            self.learner.after_step(0, self)  # type: ignore[arg-type]

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.learner is not None:
            return  # the learner process takes the gradient steps
        super().train(gradient_steps, batch_size)  # type: ignore[misc]

    def save(self, path, exclude=None, include=None) -> None:
        if self.learner is not None:
            self.learner.sync(0, self)  # type: ignore[arg-type]
        super().save(path, exclude=exclude, include=include)  # type: ignore[misc]

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_async"]  # type: ignore[misc]

    def load_replay_buffer(self, *args: Any, **kwargs: Any) -> None:
        if self.learner is not None:
            raise RuntimeError("load_replay_buffer while the asynchronous learner runs: load it before learn()")
        super().load_replay_buffer(*args, **kwargs)  # type: ignore[misc]
