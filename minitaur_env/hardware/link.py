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
opens new ones when a peer has gone quiet (a restart).

Each block has one writer and is guarded by a sequence lock (the writer makes the version odd while it
writes, then even again; a reader retries a copy during which the version changed), so neither side ever
waits for the other. The period error of every tick goes into a ring buffer beside them. After each tick
and each robot state, the loop drops a byte into a pipe without blocking (:attr:`SharedLink.wakeup`), so
that the env's process sleeps until there is news instead of polling (a poll every 0.2 ms, 5000 wake-ups a
second, took the loop's p99 from 0.1 to 2 ms on 2 cores).
"""

from __future__ import annotations

import multiprocessing
import os
import socket
import time
from collections import Counter
from dataclasses import dataclass, field
from multiprocessing.sharedctypes import RawArray

import numpy as np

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

#: Ticks between two ``SUBSCRIBE`` to each peer (0.2 s at 50 Hz): well inside the robot's session grace.
SUBSCRIBE_TICKS = 10

#: Ticks a clearance of the emergency stop is sent for before the loop gives up (the backend then reports it).
CLEAR_TICKS = 50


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
    *_REJECTS,
)


class SeqLockBlock:
    """One writer's block of float64 slots in shared memory (slot 0 is the version of the sequence lock)."""

    def __init__(self, raw, slots: dict[str, slice]) -> None:
        self.raw, self.slots = raw, slots
        self._values = np.frombuffer(raw, dtype=np.float64)

    def write(self, **values) -> None:
        """Set slots (writer side only)."""
        self._values[0] += 1  # odd: a write is under way
        for name, value in values.items():
            self._values[self.slots[name]] = value
        self._values[0] += 1

    def snapshot(self) -> dict[str, np.ndarray]:
        """A consistent copy of every slot (any side)."""
        while True:
            version = self._values[0]
            if version % 2 == 0:
                copy = self._values.copy()
                if self._values[0] == version:
                    return {name: copy[where] for name, where in self.slots.items()}
            time.sleep(0)  # the writer is mid-write: let it finish


@dataclass(frozen=True)
class LoopConfig:
    """What the control process needs to know; picklable, as the process is spawned."""

    robot_address: tuple[str, int]
    pose_address: tuple[str, int]
    kp: float
    kd: float
    control_period_s: float
    deadline_miss_s: float
    realtime: bool
    parent_pid: int
    key: bytes = field(repr=False)  # the link's shared key: it travels through the spawn pipe, never on a command line
    bind_address: str  # the local interface the loop's socket binds (never every interface by default)


class SharedLink:
    """The shared memory of one backend and its control process."""

    def __init__(self) -> None:
        self.wakeup, self._notifier = multiprocessing.get_context("spawn").Pipe(duplex=False)
        self.command = SeqLockBlock(RawArray("d", COMMAND_SIZE), COMMAND_SLOTS)
        self.report = SeqLockBlock(RawArray("d", REPORT_SIZE), REPORT_SLOTS)
        self.errors = RawArray("d", ERROR_RING)
        nan = float("nan")
        self.report.write(state_received=nan, pose_received=nan, round_trip=nan, next_tick=time.monotonic())

    def __getstate__(self) -> dict:  # RawArrays travel to the spawned process; the numpy views are made again
        return dict(command=self.command.raw, report=self.report.raw, errors=self.errors, notifier=self._notifier)

    def __setstate__(self, state: dict) -> None:
        self.command = SeqLockBlock(state["command"], COMMAND_SLOTS)
        self.report = SeqLockBlock(state["report"], REPORT_SLOTS)
        self.errors, self._notifier, self.wakeup = state["errors"], state["notifier"], None
        os.set_blocking(self._notifier.fileno(), False)

    def notify(self) -> None:
        """Wake the env's process if it waits (loop side); never blocks: a full pipe already says it."""
        try:
            os.write(self._notifier.fileno(), b"!")
        except (BlockingIOError, BrokenPipeError):
            pass

    def wait(self, timeout_s: float) -> None:
        """Sleep until the loop has news or ``timeout_s`` has passed (env side)."""
        if self.wakeup.poll(max(0.0, timeout_s)):
            os.read(self.wakeup.fileno(), 4096)  # the news is in the report block; the bytes only woke us

    def rejected(self, receiver: str, report: dict[str, np.ndarray]) -> Counter:
        """The messages that ``receiver`` (``"state"`` or ``"pose"``) rejected, by reason, in a report."""
        counts = {reason: int(report[f"{receiver}_{reason}"][0]) for reason in REJECT_REASONS}
        return Counter({reason: count for reason, count in counts.items() if count})


def try_realtime_priority() -> bool:
    """Ask Linux to run this process before ordinary ones (SCHED_FIFO): nothing else then keeps the loop off
    a core. Needs the privilege (root, or CAP_SYS_NICE); without it, nothing changes."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
    except (AttributeError, OSError):
        return False
    return True


class ControlLoop:
    """The control process's side: every period of a monotonic clock it sends the latest targets
    (``COMMAND``), whether or not the env has produced new ones, and takes in ``STATE`` and ``POSE``, all of it
    in authenticated sessions with the robot and the motion capture."""

    def __init__(self, link: SharedLink, config: LoopConfig) -> None:
        self.link, self.config = link, config
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind((config.bind_address, 0))
        self.robot = SessionClient(config.key, accept=(MessageType.STATE,))
        self.mocap = SessionClient(config.key, accept=(MessageType.POSE,))
        self.sent: dict[int, float] = {}  # command sequence -> send time, for the round trip (in sending order)
        self.round_trip = float("nan")
        self.answered = 0  # the newest command a state has echoed
        self.errors = np.frombuffer(link.errors, dtype=np.float64)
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
            self.receive_until(next_tick)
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
                cleared=self.cleared,
                clear_failed=self.clear_failed,
            )
            self.link.notify()
        self.socket.close()

    def tick(self, command: dict[str, np.ndarray]) -> None:
        now = time.monotonic()
        for peer in (self.robot, self.mocap):
            if peer.needs_hello(now):  # none yet, or the peer went quiet (restarted?): open a new session
                self.send(MessageType.HELLO, peer=peer)
        if not command["estop"][0]:
            self.estop_sent = False
        if command["estop"][0]:
            self.send_estop()
        elif command["clear"][0] > max(self.cleared, self.clear_failed):
            self.send_clear(int(command["clear"][0]))
        elif command["number"][0] > 0 and not command["relax"][0]:
            sequence = self.send(MessageType.COMMAND, Command(command["targets"].copy(), self.config.kp, self.config.kd))
            if sequence is not None and command["number"][0] > self.sent_number:
                self.sent_number, self.awaited = command["number"][0], sequence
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

    def receive_until(self, deadline: float) -> None:
        """Take in datagrams until ``deadline``: blocking (at most ``MAX_BLOCK_S`` at a time, to see an emergency
        stop) until ``SPIN_S`` before it, then polling."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            if not self.estop_sent and self.link.command.snapshot()["estop"][0]:
                self.send_estop()
            self.socket.settimeout(min(remaining - SPIN_S, MAX_BLOCK_S) if remaining > SPIN_S else 0.0)
            try:
                data, sender = self.socket.recvfrom(2048)
            except (socket.timeout, BlockingIOError):
                continue
            except OSError:
                return
            self.receive(data, sender, time.monotonic())

    def receive(self, data: bytes, sender: tuple[str, int], now: float) -> None:
        if sender == self.config.robot_address:
            message = self.robot.check(data, now)
            if message is None:
                self.report_rejects()
            elif message.type == MessageType.WELCOME:
                # A new session (the robot may have restarted): round trips count from its commands only.
                self.sent.clear()
                self.answered, self.round_trip = 0, float("nan")
                self.send(MessageType.SUBSCRIBE)  # binds the new session at once
            else:
                self.take_state(message.body, now)
        elif sender == self.config.pose_address:
            message = self.mocap.check(data, now)
            if message is None:
                self.report_rejects()
            elif message.type == MessageType.WELCOME:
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

    def report_rejects(self) -> None:
        counts = {f"state_{reason}": self.robot.rejected[reason] for reason in REJECT_REASONS}
        counts.update({f"pose_{reason}": self.mocap.rejected[reason] for reason in REJECT_REASONS})
        self.link.report.write(**counts)


def run_control_loop(link: SharedLink, config: LoopConfig) -> None:
    """The control process's entry point."""
    ControlLoop(link, config).run()
