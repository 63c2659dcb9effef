"""The 50 Hz control loop in its own process, and the shared memory between it and the env's process.

A learner's gradient steps are Python and torch code that holds the interpreter. A control *thread* in the
same process waits for it at every switch (bench.control_period measured a p99 period error of 1.7-2.6 ms
that way); a control *process* does not share an interpreter, so the learner cannot delay a command. The
two processes share two blocks of float64 slots:

- the **command block**, written by the env's process: the latest motor targets with a number that grows
  with each new command, the ``relax``, ``estop`` and ``stop`` flags, and the number of emergency-stop
  clearances an operator has asked for (``clear``);
- the **report block**, written by the loop: the latest robot state and pose with their receive times, the
  round trip, which command numbers have gone out, the clearances the robot has confirmed, the next tick's
  time, and the loop's counters (each receiver's rejections by reason).

Every datagram is authenticated under the shared key (:mod:`minitaur_env.hardware.protocol`): the loop opens a
session with the robot and one with the motion capture (``HELLO``/``WELCOME``), binds them with ``SUBSCRIBE``
(repeated every :data:`SUBSCRIBE_TICKS` ticks, so that the sessions stay bound while no commands go out), and
opens new ones when a peer has gone quiet (a restart). The handshake has a round-trip limit: a ``WELCOME`` must
come back while its nonce is among the last :data:`~minitaur_env.hardware.protocol.MAX_NONCES` the loop sent, one
every :data:`~minitaur_env.hardware.protocol.HELLO_INTERVAL_S` (0.4 s in all); over a slower link no session
ever opens (the staleness checks report it). When it stops it sends ``BYE`` in both sessions, so the
robot is released at once (relaxed, and free for the next controller: a restarted one on another port is not
locked out for the robot's watchdog and grace).

Each block has one writer and is guarded by a sequence lock (the writer makes the version odd while it
writes, then even again; a reader retries a copy during which the version changed), so neither side ever
waits for the other. The lock issues no memory fence (numpy has none to issue): it relies on the CPU keeping
each core's stores in order as the other cores see them, which x86's total store order does. On a weakly
ordered CPU (ARM, POWER) a reader may take a torn copy for a consistent one: the control process is supported
on x86 only (a limitation, not checked). The period error of every tick goes into a ring buffer beside them. After each tick
and each robot state, the loop drops a byte into a pipe without blocking (:attr:`SharedLink.wakeup`), so
that the env's process sleeps until there is news instead of polling (a poll every 0.2 ms, 5000 wake-ups a
second, took the loop's p99 from 0.1 to 2 ms on 2 cores).

:class:`ControlProcess` starts the loop as a fresh interpreter of its own (``python -I -c``, importing this module
only), never through :mod:`multiprocessing`'s spawn method, which re-imports the user's main module: a script
with no ``if __name__ == "__main__":`` guard, or code fed through standard input, then fails. The child gets
the parent's ``sys.path`` and the pickled :class:`LoopConfig` over its standard input, and inherits exactly two
descriptors: the shared memory (an anonymous file, so a crash leaves no name behind) and the pipe's write end.
"""

from __future__ import annotations

import math
import mmap
import os
import pickle
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from minitaur_env._validation import integer, real
from minitaur_env.hardware.protocol import HEADER, REJECT_REASONS, Command, MessageType, SessionClient, Status
from minitaur_env.robot import NUM_MOTORS

#: SCHED_FIFO priority of the control process, where the OS grants one (1-99; modest on purpose).
REALTIME_PRIORITY = 10

#: How long before a tick the loop stops sleeping and polls (s): the OS wakes a sleeper up to a millisecond late.
SPIN_S = 0.0015

#: The longest the loop blocks on its socket (s), so that an emergency stop goes out within this time.
MAX_BLOCK_S = 0.002

#: Period errors kept in the ring buffer (33 minutes at 50 Hz).
ERROR_RING = 100_000

#: How long a reader sleeps while a sequence-locked block is being written (s): long enough to block, so that the
#: writer gets the core (:meth:`SeqLockBlock.snapshot`), short beside a period.
SEQLOCK_RETRY_S = 50e-6

#: The longest of those sleeps, as they double (s).
SEQLOCK_MAX_RETRY_S = 0.001

#: Ticks between two ``SUBSCRIBE`` to each peer (0.2 s at 50 Hz): well inside the robot's session grace.
SUBSCRIBE_TICKS = 10

#: Ticks a clearance of the emergency stop is sent for before the loop gives up (the backend then reports it).
CLEAR_TICKS = 50

#: Times the loop sends ``BYE`` to each peer when it stops (UDP: one may be lost; the watchdog covers all lost).
BYE_REPEATS = 3


def _layout(*fields: tuple[str, int]) -> tuple[dict[str, slice], int]:
    """Slots (name -> slice) after slot 0, the block's version, and the block's size."""
    slots, start = {}, 1
    for name, size in fields:
        slots[name] = slice(start, start + size)
        start += size
    return slots, start


COMMAND_SLOTS, COMMAND_SIZE = _layout(
    ("targets", NUM_MOTORS), ("number", 1), ("relax", 1), ("estop", 1), ("stop", 1), ("clear", 1)
)
_REJECTS = [(f"{receiver}_{reason}", 1) for receiver in ("state", "pose") for reason in REJECT_REASONS]
REPORT_SLOTS, REPORT_SIZE = _layout(
    ("ready", 1),
    ("realtime", 1),
    ("state_received", 1),  # monotonic time (system-wide on Linux: both processes read the same clock); nan: none
    ("motor_angles", NUM_MOTORS),
    ("motor_velocities", NUM_MOTORS),
    ("imu", 4),  # roll, pitch, roll rate, pitch rate
    ("status", 1),
    ("command_sequence", 1),  # the command the robot had applied when it sent that state
    ("round_trip", 1),
    ("answer_delay", 1),  # of the newest command a state echoed: when that state came, less when it was sent; nan: none
    ("answer_target", 1),  # the answer delay the ticks lock onto (PhaseLock); nan: the ticks keep their own clock
    ("pose_received", 1),
    ("pose", 4),  # x, y, z, yaw
    ("sent_number", 1),  # the newest command number that a tick has sent
    ("awaited", 1),  # the sequence of the first message that carried it: its answer is the step's result
    ("cleared", 1),  # the newest clearance (command block's ``clear``) after which the robot reported no ESTOP
    ("clear_failed", 1),  # the newest clearance the loop gave up on (the robot kept reporting ESTOP)
    ("next_tick", 1),
    ("ticks", 1),
    ("deadline_misses", 1),
    ("errors_written", 1),
    ("states_accepted", 1),
    ("poses_accepted", 1),
    ("state_welcomed", 1),  # WELCOMEs accepted from the robot: it holds the key and answered the handshake
    ("pose_welcomed", 1),
    *_REJECTS,
)


class SeqLockBlock:
    """One writer's block of float64 slots in shared memory (slot 0 is the version of the sequence lock).

    :param values: the block's slots, a float64 view of the shared memory
    :param slots: name -> slice of ``values``
    """

    def __init__(self, values: np.ndarray, slots: dict[str, slice]) -> None:
        self.slots = slots
        self._values: np.ndarray | None = values

    def _live(self) -> np.ndarray:
        if self._values is None:
            raise RuntimeError("the link to the control process is closed (the backend was closed)")
        return self._values

    def write(self, **values) -> None:
        """Set slots (writer side only)."""
        block = self._live()
        block[0] += 1  # odd: a write is under way
        for name, value in values.items():
            block[self.slots[name]] = value
        block[0] += 1

    def snapshot(self) -> dict[str, np.ndarray]:
        """A consistent copy of every slot (any side)."""
        block, wait_s = self._live(), SEQLOCK_RETRY_S
        while True:
            version = block[0]
            if version % 2 == 0:
                copy = block.copy()
                if block[0] == version:
                    return {name: copy[where] for name, where in self.slots.items()}
            # The writer is mid-write: a real sleep lets it finish. Not sleep(0) or sched_yield: the control process
            # runs at real-time priority, and a writer it preempted on its core runs only once the reader blocks
            # (the spin stalled the loop for 65-120 ms while Linux moved the writer to the other core, if it did).
            # Doubling, so that a writer kept waiting for a core is not preempted again every few microseconds.
            time.sleep(wait_s)
            wait_s = min(2 * wait_s, SEQLOCK_MAX_RETRY_S)

    def release(self) -> None:
        """Drop the view of the shared memory, so that its mapping can close; the block is unusable after."""
        self._values = None


@dataclass(frozen=True)
class LoopConfig:
    """What the control process needs to know; it travels pickled over the process's standard input (never on
    its command line, which any user of the machine can read), so any picklable field may join."""

    robot_address: tuple[str, int]
    pose_address: tuple[str, int]
    kp: float
    kd: float
    control_period_s: float
    deadline_miss_s: float
    realtime: bool
    parent_pid: int
    key: bytes = field(repr=False)  # the link's shared key: it travels over the pipe to the process, never on a command line
    pose_key: bytes = field(repr=False)  # the motion-capture link's key (the link's, unless it has one of its own)
    bind_address: str  # the local interface the loop's socket binds (never every interface by default)
    answer_target_s: float | None = None  # PhaseLock's target; None: the ticks keep their own clock
    phase_slew_s: float = 0.0005  # the most PhaseLock moves one tick
    max_answer_target_s: float | None = None  # the highest PhaseLock raises its target (None: its own default)


#: Bytes of shared memory: the command block, the report block, the ring of period errors (float64 each).
SHARED_BYTES = 8 * (COMMAND_SIZE + REPORT_SIZE + ERROR_RING)


def anonymous_file(size: int) -> int:
    """A descriptor of a new, zero-filled file of ``size`` bytes that has no name: the kernel frees it when its
    last descriptor and mapping go, so neither a crash nor a missed clean-up leaves it behind (a named block,
    as ``multiprocessing.shared_memory`` makes, lives on until someone unlinks it)."""
    if hasattr(os, "memfd_create"):  # Linux
        fd = os.memfd_create("minitaur-link", os.MFD_CLOEXEC)
    else:  # other POSIX systems: a temporary file, unlinked at once
        fd, path = tempfile.mkstemp(prefix="minitaur-link-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        os.unlink(path)
    try:
        os.ftruncate(fd, size)
    except BaseException:
        os.close(fd)
        raise
    return fd


class SharedLink:
    """The shared memory of one backend and its control process, and the pipe by which the loop wakes the env.

    Made with :meth:`create` on the env's side (which owns both ends of the pipe until the control process has
    inherited the write end) and with :meth:`attach` on the loop's side. :meth:`close` releases the mapping and
    the descriptors; it may be called more than once.

    :param memory_fd: a descriptor of the shared memory (``SHARED_BYTES``); the mapping keeps its own, so the
        caller closes this one when it no longer needs it
    :param wakeup_fd: the pipe's read end (env side), or ``None``
    :param notifier_fd: the pipe's write end (loop side, and env side until the loop has it), or ``None``
    """

    def __init__(self, memory_fd: int, wakeup_fd: int | None, notifier_fd: int | None) -> None:
        self._memory: mmap.mmap | None = mmap.mmap(memory_fd, SHARED_BYTES)  # shared, read and write
        values = np.frombuffer(self._memory, dtype=np.float64)
        self.command = SeqLockBlock(values[:COMMAND_SIZE], COMMAND_SLOTS)
        self.report = SeqLockBlock(values[COMMAND_SIZE : COMMAND_SIZE + REPORT_SIZE], REPORT_SLOTS)
        self.errors: np.ndarray | None = values[COMMAND_SIZE + REPORT_SIZE :]
        self.wakeup, self.notifier = wakeup_fd, notifier_fd
        self.memory_fd: int | None = None  # the env's side keeps it until the control process has inherited it
        self._poller = None
        if wakeup_fd is not None:
            self._poller = select.poll()  # poll, not select: no limit on the descriptor's number
            self._poller.register(wakeup_fd, select.POLLIN)

    @classmethod
    def create(cls) -> SharedLink:
        """The env's side: new shared memory (its descriptor kept in ``memory_fd`` until :meth:`hand_over`) and a
        new pipe. The report starts with no state, pose or round trip, and the first tick due now."""
        fds = [anonymous_file(SHARED_BYTES)]
        try:
            fds += os.pipe()
            os.set_blocking(fds[1], False)
            link = cls(*fds)
        except BaseException:
            for fd in fds:
                os.close(fd)
            raise
        link.memory_fd = fds[0]
        nan = float("nan")
        link.report.write(
            state_received=nan,
            pose_received=nan,
            round_trip=nan,
            answer_delay=nan,
            answer_target=nan,
            next_tick=time.monotonic(),
        )
        return link

    @classmethod
    def attach(cls, memory_fd: int, notifier_fd: int) -> SharedLink:
        """The loop's side, from the descriptors it inherited (it keeps the pipe's write end, closes the other)."""
        try:
            link = cls(memory_fd, None, notifier_fd)
        finally:
            os.close(memory_fd)
        os.set_blocking(notifier_fd, False)  # a full pipe must never hold up a tick
        return link

    def hand_over(self) -> None:
        """The env's side, once the control process has inherited the shared memory and the pipe's write end:
        close this process's copies (the mapping stays), so that the pipe reads end-of-file once the loop is gone."""
        for name in ("memory_fd", "notifier"):
            fd = getattr(self, name)
            if fd is not None:
                setattr(self, name, None)
                os.close(fd)

    def notify(self) -> None:
        """Wake the env's process if it waits (loop side); never blocks: a full pipe already says it."""
        try:
            os.write(self.notifier, b"!")
        except (BlockingIOError, BrokenPipeError):
            pass

    def wait(self, timeout_s: float) -> None:
        """Sleep until the loop has news or ``timeout_s`` has passed (env side)."""
        timeout_s = max(0.0, timeout_s)
        if not self._poller.poll(math.ceil(timeout_s * 1000)):  # in ms, rounded up: never back early
            return
        try:
            news = os.read(self.wakeup, 4096)  # the news is in the report block; the bytes only woke us
        except BlockingIOError:
            return
        if not news:  # end of file: the loop is gone, nothing will wake us (the caller checks why)
            time.sleep(timeout_s)

    def rejected(self, receiver: str, report: dict[str, np.ndarray]) -> Counter:
        """The messages that ``receiver`` (``"state"`` or ``"pose"``) rejected, by reason, in a report."""
        counts = {reason: int(report[f"{receiver}_{reason}"][0]) for reason in REJECT_REASONS}
        return Counter({reason: count for reason, count in counts.items() if count})

    def close(self) -> None:
        """Release the mapping and close every descriptor of this side; a second call does nothing."""
        self.hand_over()
        if self.wakeup is not None:
            self._poller.unregister(self.wakeup)
            os.close(self.wakeup)
            self.wakeup = None
        if self._memory is not None:
            # Every numpy view of the mapping must go first: mmap refuses to close while a buffer is exported.
            self.command.release()
            self.report.release()
            self.errors = None
            self._memory.close()
            self._memory = None


def try_realtime_priority() -> bool:
    """Ask Linux to run this process before ordinary ones (SCHED_FIFO): nothing else then keeps the loop off
    a core. Needs the privilege (root, or CAP_SYS_NICE); without it, nothing changes."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
    except (AttributeError, OSError):
        return False
    return True


class PhaseLock:
    """Locks the loop's ticks onto the clock of a robot that keeps its own period.

    Such a robot applies the latest command at the start of each of its periods and answers at the end of its work
    on it, ``c`` later. A command sent ``phi`` before one of the robot's period starts is answered ``phi + c`` after
    it is sent, and one that arrives just after a start a whole period later. Two free-running 50 Hz clocks keep the
    phase they started with (and drift): at a bad one the policy learns each answer late in the period and has only
    the backend's ``decision_time_s`` left to act, or acts on a reading a period old. So after each new answer the next
    tick moves by ``gain`` times the answer's delay less ``target_s``, at most ``slew_s``: a later tick shortens
    ``phi``, an earlier one lengthens it (the gain keeps the ticks from chasing the robot's jitter). It is for a
    robot that answers within a period: over a link slower than that, no target can be met.

    A target below the robot's own work ``c`` cannot be met: the ticks would cross the robot's period start, the
    answer delay jumps up by about a period, and the next ticks step back by ``slew_s`` until it is down again (for
    at most a period's phase: a robot whose work grew by half a period answers late at every phase). Each such jump
    raises the target by ``margin_s`` (at most to ``max_target_s``); after ``hold_answers`` answers without one it
    comes back down by ``margin_s``, never below the target asked for. Where the target asked for is too short, a few
    answers in about ``hold_answers`` are late.

    :param period_s: the control period (s)
    :param target_s: the answer delay to lock onto (s), in (0, ``max_target_s``]
    :param slew_s: the most one tick moves (s), in (0, ``period_s`` / 10]
    :param gain: the share of an answer's error from the target that the next tick takes up, in (0, 1]
    :param margin_s: what a jump adds to the target (s)
    :param max_target_s: the highest the target rises (s); ``None``: ``period_s`` less ``margin_s``
    :param hold_answers: answers without a jump before a raised target comes down a step
    """

    def __init__(
        self,
        period_s: float,
        target_s: float,
        slew_s: float = 0.0005,
        gain: float = 0.25,
        margin_s: float = 0.001,
        max_target_s: float | None = None,
        hold_answers: int = 500,
    ) -> None:
        margin_s = real("margin_s", margin_s, low=0.0, high=period_s / 2, low_open=True, high_open=True)
        max_target_s = period_s - margin_s if max_target_s is None else max_target_s
        max_target_s = real("max_target_s", max_target_s, low=0.0, high=period_s, low_open=True, high_open=True)
        target_s = real("target_s", target_s, low=0.0, high=max_target_s, low_open=True)
        slew_s = real("slew_s", slew_s, low=0.0, high=period_s / 10, low_open=True)
        gain = real("gain", gain, low=0.0, high=1.0, low_open=True)
        hold_answers = integer("hold_answers", hold_answers)
        self.period_s, self.asked_s, self.target_s = period_s, target_s, target_s
        self.slew_s, self.gain, self.margin_s, self.max_target_s = slew_s, gain, margin_s, max_target_s
        self.hold_answers = hold_answers
        self.jumps = 0  # answers that came a period late: the ticks crossed the robot's period start
        self._last: float | None = None
        self._since_jump = 0
        self._back_below: float | None = None  # after a jump: the ticks step back until an answer is below this
        self._backing = 0  # answers since the step back began

    def forget(self) -> None:
        """Start over with the next answer (a new session: the robot may have restarted on another phase)."""
        self._last = self._back_below = None

    def shift(self, answer_delay_s: float) -> float:
        """How much later than its period the next tick comes (s; negative: sooner), given a new answer's delay."""
        if not np.isfinite(answer_delay_s):
            return 0.0
        if self._last is not None and answer_delay_s - self._last > self.period_s / 2:  # crossed the robot's start
            self.jumps += 1
            self.target_s, self._since_jump = min(self.target_s + self.margin_s, self.max_target_s), 0
            if self._back_below is None:  # a late answer while stepping back does not move the line
                self._back_below, self._backing = self._last + self.period_s / 2, 0
        else:
            self._since_jump += 1
            if self._since_jump >= self.hold_answers and self.target_s > self.asked_s:
                self.target_s, self._since_jump = max(self.target_s - self.margin_s, self.asked_s), 0
        self._last = answer_delay_s
        if self._back_below is not None:  # after a crossing, back the short way (the long way: a period of slews)
            self._backing += 1
            if answer_delay_s > self._back_below and self._backing * self.slew_s <= self.period_s:
                return -self.slew_s
            self._back_below = None  # back below the line; or a period's phase stepped back, and the robot now
            # answers later whatever the phase (its work grew): the gain takes over from there
        return float(np.clip(self.gain * (answer_delay_s - self.target_s), -self.slew_s, self.slew_s))


class ControlLoop:
    """The control process's side: every period of a monotonic clock it sends the latest targets
    (``COMMAND``), whether or not the env has produced new ones, and takes in ``STATE`` and ``POSE``, all of it
    in authenticated sessions with the robot and the motion capture."""

    def __init__(self, link: SharedLink, config: LoopConfig) -> None:
        self.link, self.config = link, config
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind((config.bind_address, 0))
        self.robot = SessionClient(config.key, accept=(MessageType.STATE,))
        self.mocap = SessionClient(config.pose_key, accept=(MessageType.POSE,))
        self.sent: dict[int, float] = {}  # command sequence -> send time, for the round trip (in sending order)
        self.round_trip = float("nan")
        self.answered = 0  # the newest command a state has echoed
        self.answer_delay = float("nan")  # of the newest command a state has echoed (s)
        self.echoed, self.locked_on = 0, 0  # the newest command a state has echoed; the newest PhaseLock has used
        self.phase_lock = (
            None
            if config.answer_target_s is None
            else PhaseLock(
                config.control_period_s,
                config.answer_target_s,
                config.phase_slew_s,
                max_target_s=config.max_answer_target_s,
            )
        )
        self.errors = link.errors
        self.ticks = self.deadline_misses = self.errors_written = 0
        self.sent_number, self.awaited = 0, 0
        self.estop_sent = False
        self.clearing, self.clear_ticks, self.cleared, self.clear_failed = 0, 0, 0, 0

    def send(self, kind: MessageType, body=None, peer: SessionClient | None = None) -> int | None:
        """Send in ``peer``'s session (the robot's by default); the sequence, or ``None`` without a session."""
        peer = peer or self.robot
        now = time.monotonic()
        data = peer.hello(now) if kind == MessageType.HELLO else peer.encode(kind, body, now)
        if data is None:
            return None  # no session yet: the next HELLO's answer opens one
        sequence = HEADER.unpack_from(data)[5]
        if kind == MessageType.COMMAND:
            self.sent[sequence] = now
            while len(self.sent) > 500:
                del self.sent[next(iter(self.sent))]
        address = self.config.robot_address if peer is self.robot else self.config.pose_address
        try:
            self.socket.sendto(data, address)
        except OSError:
            pass  # the network is down: the env's staleness checks end the episode
        return sequence

    def run(self) -> None:
        realtime = self.config.realtime and try_realtime_priority()
        self.link.report.write(ready=1, realtime=realtime)
        period, next_tick = self.config.control_period_s, time.monotonic()
        while True:
            command = self.link.command.snapshot()
            if command["stop"][0] or os.getppid() != self.config.parent_pid:  # closed, or the env's process died
                break
            while not self.receive_until(next_tick, until_answer=self.phase_lock is not None):
                next_tick = max(next_tick + self.phase_shift(), time.monotonic())  # the tick not yet sent
                self.link.report.write(next_tick=next_tick)
            lateness = time.monotonic() - next_tick
            self.tick(self.link.command.snapshot())
            self.errors[self.errors_written % ERROR_RING] = lateness
            self.errors_written += 1
            self.deadline_misses += lateness > self.config.deadline_miss_s
            self.ticks += 1
            next_tick += period
            if time.monotonic() - next_tick > 5 * period:
                next_tick = time.monotonic()  # a stall (counted above): start a fresh schedule rather than burst
            self.link.report.write(
                next_tick=next_tick,
                ticks=self.ticks,
                deadline_misses=self.deadline_misses,
                errors_written=self.errors_written,
                sent_number=self.sent_number,
                awaited=self.awaited,
                answer_target=np.nan if self.phase_lock is None else self.phase_lock.target_s,
                cleared=self.cleared,
                clear_failed=self.clear_failed,
            )
            self.link.notify()
        self.say_bye()
        self.socket.close()

    def phase_shift(self) -> float:
        """The next tick's move from its period: :class:`PhaseLock`'s, once per new answer (none without one)."""
        if self.phase_lock is None or self.echoed <= self.locked_on:
            return 0.0
        self.locked_on = self.echoed
        return self.phase_lock.shift(self.answer_delay)

    def say_bye(self) -> None:
        """Release the robot and the motion capture at once (the robot relaxes): ``BYE`` in each bound session."""
        for peer in (self.robot, self.mocap):
            for _ in range(BYE_REPEATS):
                if self.send(MessageType.BYE, peer=peer) is None:
                    break  # no session: nothing to release

    def tick(self, command: dict[str, np.ndarray]) -> None:
        now = time.monotonic()
        for peer in (self.robot, self.mocap):
            if peer.needs_hello(now):  # none yet, or the peer went quiet (restarted?): open a new session
                self.send(MessageType.HELLO, peer=peer)
        if not command["estop"][0]:
            self.estop_sent = False
        commanding = False
        if command["estop"][0]:
            self.send_estop()
        elif command["clear"][0] > max(self.cleared, self.clear_failed):
            self.send_clear(int(command["clear"][0]))
        elif command["number"][0] > 0 and not command["relax"][0]:
            sequence = self.send(MessageType.COMMAND, Command(command["targets"].copy(), self.config.kp, self.config.kd))
            if sequence is not None and command["number"][0] > self.sent_number:
                self.sent_number, self.awaited = command["number"][0], sequence
            commanding = True
        if not commanding and self.phase_lock is not None:  # stopped, relaxed, a person at the robot: after the
            self.phase_lock.forget()  # pause, the first answer's delay is not compared with one from before it
        if self.ticks % SUBSCRIBE_TICKS == 0:  # keeps both sessions bound while no command goes out
            self.send(MessageType.SUBSCRIBE)
            self.send(MessageType.SUBSCRIBE, peer=self.mocap)

    def send_estop(self) -> None:
        for _ in range(1 if self.estop_sent else 3):  # UDP: say it more than once, then at every tick
            if self.send(MessageType.ESTOP) is None:
                return  # no session with the robot yet: at the next tick, once the HELLO is answered
        self.estop_sent = True

    def send_clear(self, number: int) -> None:
        """Ask the robot to release its emergency stop (an operator asked for it), at every tick until a state
        says it has, for at most ``CLEAR_TICKS`` ticks."""
        if number != self.clearing:
            self.clearing, self.clear_ticks = number, 0
        if self.clear_ticks >= CLEAR_TICKS:
            self.clear_failed = number
            return
        if self.send(MessageType.CLEAR_ESTOP) is not None:
            self.clear_ticks += 1

    def receive_until(self, deadline: float, until_answer: bool = False) -> bool:
        """Take in datagrams until ``deadline``: blocking (at most ``MAX_BLOCK_S`` at a time, to see an emergency
        stop) until ``SPIN_S`` before it, then polling. With ``until_answer``, return ``False`` as soon as a state
        answers a command no state answered before (:class:`PhaseLock` then moves the tick not yet sent); ``True``:
        the deadline came."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return True
            if not self.estop_sent and self.link.command.snapshot()["estop"][0]:
                self.send_estop()
            self.socket.settimeout(min(remaining - SPIN_S, MAX_BLOCK_S) if remaining > SPIN_S else 0.0)
            try:
                data, sender = self.socket.recvfrom(2048)
            except (socket.timeout, BlockingIOError):
                continue
            except OSError:
                return True
            self.receive(data, sender, time.monotonic())
            if until_answer and self.echoed > self.locked_on:
                return False

    def receive(self, data: bytes, sender: tuple[str, int], now: float) -> None:
        if sender == self.config.robot_address:
            message = self.robot.check(data, now)
            if message is None:
                self.report_rejects()
            elif message.type == MessageType.WELCOME:
                # A new session (the robot may have restarted): round trips count from its commands only.
                self.sent.clear()
                self.answered, self.round_trip = 0, float("nan")
                self.echoed = self.locked_on = 0
                self.answer_delay = float("nan")
                if self.phase_lock is not None:
                    self.phase_lock.forget()  # a restarted robot: a new clock
                self.link.report.write(state_welcomed=self.robot.welcomed, answer_delay=np.nan)
                self.send(MessageType.SUBSCRIBE)  # binds the new session at once
            else:
                self.take_state(message.body, now)
        elif sender == self.config.pose_address:
            message = self.mocap.check(data, now)
            if message is None:
                self.report_rejects()
            elif message.type == MessageType.WELCOME:
                self.link.report.write(pose_welcomed=self.mocap.welcomed)
                self.send(MessageType.SUBSCRIBE, peer=self.mocap)
            else:
                pose = message.body
                self.link.report.write(
                    pose_received=now, pose=(pose.x, pose.y, pose.z, pose.yaw), poses_accepted=self.mocap.accepted
                )
        else:  # from neither peer: counted with the robot's rejections, never looked at
            self.robot.rejected["unknown_sender"] += 1
            self.report_rejects()

    def take_state(self, state, now: float) -> None:
        if self.clearing > max(self.cleared, self.clear_failed) and self.clear_ticks and not state.status & Status.ESTOP:
            self.cleared = self.clearing
        self.link.report.write(
            state_received=now,
            motor_angles=state.motor_angles,
            motor_velocities=state.motor_velocities,
            imu=(state.roll, state.pitch, state.roll_rate, state.pitch_rate),
            status=state.status,
            command_sequence=state.command_sequence,
            round_trip=self.measure_round_trip(state.command_sequence, now),
            answer_delay=self.measure_answer_delay(state.command_sequence, now),
            states_accepted=self.robot.accepted,
            cleared=self.cleared,
        )
        self.link.notify()

    def measure_round_trip(self, echoed: int, now: float) -> float:
        """The round trip a state shows (clocks of two machines do not compare; a round trip on this one does).
        While a newer command than the one it echoes is on its way, at least the time since the first of those
        was sent; otherwise the time the echoed command took to be answered the first time (a robot answering
        the same command for long, as while nothing is sent during an emergency stop or a manual reset, is not
        late for it)."""
        newer = None
        for sequence in reversed(self.sent):  # the newest first: a state echoes one of the last few
            if sequence <= echoed:
                break
            newer = sequence
        if newer is not None:
            return now - self.sent[newer]
        if echoed > self.answered and echoed in self.sent:
            self.answered, self.round_trip = echoed, now - self.sent[echoed]
        return self.round_trip

    def measure_answer_delay(self, echoed: int, now: float) -> float:
        """How long after it was sent the newest command a state echoes was answered, once per command: unlike the
        round trip, a period and more when the robot applied it a period late (it came after the robot's period
        had begun), whatever newer command is on its way."""
        if echoed > self.echoed and echoed in self.sent:
            self.echoed, self.answer_delay = echoed, now - self.sent[echoed]
        return self.answer_delay

    def report_rejects(self) -> None:
        counts = {f"state_{reason}": self.robot.rejected[reason] for reason in REJECT_REASONS}
        counts.update({f"pose_{reason}": self.mocap.rejected[reason] for reason in REJECT_REASONS})
        self.link.report.write(**counts)


#: What the control process runs (``python -I -c``: isolated, so that neither the working directory nor ``PYTHON*``
#: variables nor the user's site-packages come before the standard library it imports first): it reads its start
#: from standard input, takes the env's ``sys.path`` (so that it imports the same code, wherever the env's script
#: lives), and imports this module, never the user's main module.
BOOTSTRAP = (
    "import pickle, sys\n"
    "start = pickle.load(sys.stdin.buffer)\n"
    "sys.path[:] = start['sys_path']\n"
    "from minitaur_env.hardware.link import serve_control_loop\n"
    "serve_control_loop(start)\n"
)


def serve_control_loop(start: dict) -> None:
    """The control process's entry point (see :class:`ControlProcess`).

    :param start: what :data:`BOOTSTRAP` read from standard input: the pickled :class:`LoopConfig` and the numbers
        of the inherited shared-memory and pipe descriptors
    """
    # A Ctrl-C in the terminal reaches the whole process group: the env's process decides (it closes the backend,
    # or dies, and the loop stops then), not this one.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    config = pickle.loads(start["config"])
    link = SharedLink.attach(start["memory_fd"], start["notifier_fd"])
    ControlLoop(link, config).run()  # the process's exit then releases the mapping and the pipe


class ControlProcess:
    """The control process of one backend and the :class:`SharedLink` to it.

    Starts ``python -I -c BOOTSTRAP`` with the env's interpreter; it inherits the shared memory and the pipe's write
    end and nothing else (``subprocess``'s ``pass_fds``), and reads its start, the config among it, from its
    standard input. :meth:`close` stops it and reaps it, and closes every descriptor and the mapping.

    :param config: what the loop needs to know
    """

    def __init__(self, config: LoopConfig) -> None:
        if not sys.executable:
            raise RuntimeError("the control process needs a Python interpreter to run, and sys.executable is empty")
        self.link = SharedLink.create()
        self._closed = False
        self._owner = os.getpid()
        try:
            start = pickle.dumps(
                dict(
                    sys_path=list(sys.path),
                    config=pickle.dumps(config),
                    memory_fd=self.link.memory_fd,
                    notifier_fd=self.link.notifier,
                )
            )
            self._popen = subprocess.Popen(
                [sys.executable, "-I", "-c", BOOTSTRAP],
                stdin=subprocess.PIPE,
                pass_fds=(self.link.memory_fd, self.link.notifier),
            )
        except BaseException:
            self.link.close()
            raise
        self.link.hand_over()
        try:
            with self._popen.stdin:  # a few hundred bytes: the pipe's buffer takes them without waiting for the child
                self._popen.stdin.write(start)
        except BrokenPipeError:
            pass  # it died at once: alive and exit_code say so

    @property
    def pid(self) -> int:
        return self._popen.pid

    @property
    def alive(self) -> bool:
        return self._popen.poll() is None

    @property
    def exit_code(self) -> int | None:
        """The process's exit code (negative: the signal that ended it), ``None`` while it runs."""
        return self._popen.poll()

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the loop (its ``stop`` flag; after ``timeout_s``, SIGTERM, then SIGKILL), reap it, and release the
        link; a second call does nothing. In a process forked from the owner, only the link is released: the loop
        is the owner's."""
        if self._closed:
            return
        self._closed = True
        try:
            if os.getpid() != self._owner:
                return
            if self._popen.poll() is None:
                self.link.command.write(stop=1)  # seen at the next tick
            try:
                self._popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._popen.terminate()
                try:
                    self._popen.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    self._popen.kill()
                    self._popen.wait()
        finally:
            self.link.close()
