"""The real Minitaur over the network: a 50 Hz control loop on its own thread, motion capture for the pose.

The env's code is the same as in sim: it reads :class:`RobotState` and writes motor targets. Between the
two, a control thread keeps the robot's clock: every period of a monotonic clock it sends the latest
targets (``COMMAND``), whether or not the env has produced new ones, and takes in the robot's ``STATE`` and
the motion capture's ``POSE`` (:mod:`minitaur_env.hardware.protocol`). A learner that takes longer than a
period for its gradient steps delays only its own next action; the robot keeps being commanded, and each
period's lateness is measured (:attr:`HardwareBackend.timing`). :meth:`advance` waits for the next period
and returns the freshest reading; a reading older than its timeout raises :class:`LinkLost`, which the env
turns into a safe end of the episode with the reason.
"""

from __future__ import annotations

import itertools
import os
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from minitaur_env.backends.base import MotorLimits, RobotBackend, RobotState
from minitaur_env.hardware.protocol import MAX_KD, MAX_KP, Command, MessageChecker, MessageType, Pose, State, Status, encode
from minitaur_env.robot import CONTROL_PERIOD_S, NUM_MOTORS, STANDING_MOTOR_ANGLE

#: Python's thread switch interval while a hardware backend runs (s).
SWITCH_INTERVAL_S = 0.0002

#: SCHED_FIFO priority of the control thread, where the OS grants one (1-99; modest on purpose).
REALTIME_PRIORITY = 10

#: How long before a tick the control thread stops sleeping and polls (s).
SPIN_S = 0.0015

#: ``operator(request)`` is called when a person must act (a manual reset); it returns once they have.
Operator = Callable[[str], None]


class LinkLost(RuntimeError):
    """The robot's state or the motion capture's pose is stale or missing; ``reason`` says which."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass
class LoopTiming:
    """How well the control loop keeps its period: lateness of each tick against its schedule (s)."""

    period_errors: deque
    deadline_misses: int = 0
    ticks: int = 0

    def percentiles(self) -> dict[str, float]:
        errors = np.abs(np.asarray(self.period_errors))
        if errors.size == 0:
            return dict(p50=np.nan, p99=np.nan, max=np.nan)
        return dict(p50=float(np.percentile(errors, 50)), p99=float(np.percentile(errors, 99)), max=float(errors.max()))


def terminal_operator(request: str) -> None:
    """The operator hook for a terminal: print the request, wait for Enter (``train/`` uses it; the env never prompts)."""
    input(f"\n[operator] {request} -- press Enter when done ")


def _try_realtime_priority() -> bool:
    """Ask Linux to run the calling thread before ordinary ones (SCHED_FIFO): the learner then cannot keep
    the control thread off a core. Needs the privilege (root, or CAP_SYS_NICE); without it, nothing changes."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
    except (AttributeError, OSError):
        return False
    return True


class HardwareBackend(RobotBackend):
    """A Minitaur that speaks the protocol of :mod:`minitaur_env.hardware.protocol`, and a motion-capture source.

    :param robot_address: (host, port) of the robot
    :param pose_address: (host, port) of the motion-capture source
    :param kp: PD proportional gain sent with every command (duty cycle per rad)
    :param kd: PD derivative gain (duty cycle per rad/s)
    :param operator: called with a request when a person must act; ``None``: a manual reset raises
    :param state_timeout_s: a robot state older than this, or reporting a command sent longer ago than this (the
        round trip), ends the episode (``LinkLost("stale_state")``)
    :param pose_timeout_s: a pose received longer ago than this ends the episode (``LinkLost("stale_pose")``); the
        motion capture's own latency cannot be measured without synchronised clocks
    :param deadline_miss_s: a tick later than this against its schedule counts as a deadline miss
    :param decision_time_s: what :meth:`advance` leaves the policy before the next tick when the robot's answer
        is late (s)
    :param connect_timeout_s: how long to wait for the first state and pose
    :param motor_limits: accepted range of motor targets
    :param control_period_s: the loop's period (s)
    """

    def __init__(
        self,
        robot_address: tuple[str, int] = ("127.0.0.1", 9870),
        pose_address: tuple[str, int] = ("127.0.0.1", 9871),
        kp: float = 0.5,
        kd: float = 0.005,
        operator: Operator | None = None,
        state_timeout_s: float = 0.2,
        pose_timeout_s: float = 0.2,
        deadline_miss_s: float = 0.004,
        decision_time_s: float = 0.005,
        connect_timeout_s: float = 2.0,
        motor_limits: MotorLimits | None = None,
        control_period_s: float = CONTROL_PERIOD_S,
    ) -> None:
        super().__init__(control_period_s, motor_limits or MotorLimits())
        if not (0 < kp <= MAX_KP and 0 <= kd <= MAX_KD):
            raise ValueError(f"gains must lie in (0, {MAX_KP}] and [0, {MAX_KD}], got kp={kp!r}, kd={kd!r}")
        for name, value in dict(
            state_timeout_s=state_timeout_s,
            pose_timeout_s=pose_timeout_s,
            deadline_miss_s=deadline_miss_s,
            decision_time_s=decision_time_s,
            connect_timeout_s=connect_timeout_s,
        ).items():
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        self.kp, self.kd = float(kp), float(kd)
        self.operator = operator
        self.state_timeout_s, self.pose_timeout_s = float(state_timeout_s), float(pose_timeout_s)
        self.deadline_miss_s = float(deadline_miss_s)
        # Resolved once: datagrams are told apart by the sender address recvfrom reports.
        self._robot_address = (socket.gethostbyname(robot_address[0]), int(robot_address[1]))
        self._pose_address = (socket.gethostbyname(pose_address[0]), int(pose_address[1]))
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind(("0.0.0.0", 0))
        self._socket.settimeout(self.control_period_s / 4)
        self.states = MessageChecker(accept=(MessageType.STATE,))
        self.poses = MessageChecker(accept=(MessageType.POSE,))
        self.timing = LoopTiming(period_errors=deque(maxlen=100_000))
        self.estopped = False
        self.realtime = False  # whether the control thread got a real-time scheduling priority
        self._state: tuple[float, State] | None = None  # (receive time, message)
        self._pose: tuple[float, Pose] | None = None
        self._targets: np.ndarray | None = None
        self._targets_new = False  # set by the env's command, cleared by the tick that sends it
        self._awaited: int | None = None  # the sequence of that tick's command: advance() waits for its answer
        self._next_tick = time.monotonic()
        self.decision_time_s = float(decision_time_s)
        self._sequence = itertools.count(1)  # shared by the control thread and emergency_stop: count() is atomic
        self._sent: dict[int, float] = {}  # command sequence -> send time, for the round trip
        self.round_trip_s = float("nan")  # of the latest state: now - when the command it reports applied was sent
        self._tick = threading.Condition()
        self._stop = threading.Event()
        # The control thread needs the interpreter within a fraction of a millisecond of its tick, not after
        # the 5 ms that Python lets a busy thread (the learner's Python code) hold it by default.
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._control_loop, name="minitaur-control", daemon=True)
        self._thread.start()
        self._wait_for_link(connect_timeout_s)

    # --- The control thread ---------------------------------------------------------------------------------------

    def _send(self, kind: MessageType, body=None, address=None) -> int:
        sequence, now = next(self._sequence), time.monotonic()
        if kind == MessageType.COMMAND:
            self._sent[sequence] = now
            while len(self._sent) > 500:
                del self._sent[next(iter(self._sent))]
        try:
            self._socket.sendto(encode(kind, sequence, now, body), address or self._robot_address)
        except OSError:
            pass  # the network is down: the staleness checks end the episode
        return sequence

    def _control_loop(self) -> None:
        self.realtime = _try_realtime_priority()
        next_tick = time.monotonic()
        while not self._stop.is_set():
            self._receive_until(next_tick)
            lateness = time.monotonic() - next_tick
            targets, new = self._targets, self._targets_new
            if targets is not None and not self.estopped:
                sequence = self._send(MessageType.COMMAND, Command(targets, self.kp, self.kd))
                if new:
                    self._targets_new, self._awaited = False, sequence
            elif self.estopped:
                self._send(MessageType.ESTOP)
            if self.timing.ticks % 50 == 0:  # once a second: the robot and the mocap source may have restarted
                self._send(MessageType.SUBSCRIBE)
                self._send(MessageType.SUBSCRIBE, address=self._pose_address)
            self.timing.period_errors.append(lateness)
            self.timing.deadline_misses += lateness > self.deadline_miss_s
            self.timing.ticks += 1
            with self._tick:
                self._tick.notify_all()
            next_tick += self.control_period_s
            if time.monotonic() - next_tick > 5 * self.control_period_s:
                next_tick = time.monotonic()  # a stall (counted above): start a fresh schedule rather than burst
            self._next_tick = next_tick

    def _receive_until(self, deadline: float) -> None:
        """Take in datagrams until ``deadline``: blocking until ``SPIN_S`` before it, then polling, because
        the OS wakes a sleeping thread up to a millisecond late."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._socket.settimeout(remaining - SPIN_S if remaining > SPIN_S else 0.0)
            try:
                data, sender = self._socket.recvfrom(2048)
            except (socket.timeout, BlockingIOError):
                continue
            except OSError:
                return
            now = time.monotonic()
            if sender == self._robot_address:
                message = self.states.check(data, sender)
                if message is not None:
                    self._state = (now, message.body)
                    sent = self._sent.get(message.body.command_sequence)
                    # Clocks of two machines do not compare; a round trip on this one does.
                    self.round_trip_s = now - sent if sent is not None else float("nan")
                    with self._tick:
                        self._tick.notify_all()
            elif sender == self._pose_address:
                message = self.poses.check(data, sender)
                if message is not None:
                    self._pose = (now, message.body)

    def _wait_for_link(self, timeout_s: float) -> None:
        # No command goes out before the env's first: until then the robot's watchdog keeps its motors relaxed.
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._state is not None and self._pose is not None:
                return
            time.sleep(self.control_period_s)
        self.close()
        missing = [name for name, value in (("robot state", self._state), ("pose", self._pose)) if value is None]
        raise ConnectionError(
            f"no {' and no '.join(missing)} within {timeout_s} s from robot {self._robot_address}, "
            f"motion capture {self._pose_address}"
        )

    # --- The backend interface -------------------------------------------------------------------------------------

    def _send_motor_targets(self, targets: np.ndarray) -> None:
        if self.estopped:
            raise LinkLost("estop", "emergency-stopped: the robot takes no commands until the backend is made again")
        self._targets, self._targets_new = targets.copy(), True  # the control thread sends it at its next tick

    def advance(self) -> RobotState:
        """Let the next tick send the latest targets, then return the robot's answer to them (as the sim's
        step does), or, if it is not in by ``decision_time_s`` before the following tick, the freshest
        reading: the policy then still decides in time for that tick, and the loop stays at 50 Hz."""
        with self._tick:
            if not self._tick.wait_for(lambda: not self._targets_new, timeout=self.control_period_s + self.state_timeout_s):
                raise LinkLost("control_loop_stalled", "the control thread did not send the latest command")
            decide_by = self._next_tick - self.decision_time_s
            self._tick.wait_for(self._answered, timeout=max(0.0, decide_by - time.monotonic()))
        return self.read_state()

    def _answered(self) -> bool:
        if self._awaited is None or self._state is None:
            return False
        return self._state[1].command_sequence >= self._awaited

    def read_state(self) -> RobotState:
        now = time.monotonic()
        if self._state is None or now - self._state[0] > self.state_timeout_s:
            age = "none received" if self._state is None else f"{now - self._state[0]:.3f} s old"
            raise LinkLost("stale_state", f"robot state {age} (timeout {self.state_timeout_s} s)")
        if self.round_trip_s > self.state_timeout_s:
            raise LinkLost("stale_state", f"round trip {self.round_trip_s:.3f} s (timeout {self.state_timeout_s} s)")
        if self._pose is None or now - self._pose[0] > self.pose_timeout_s:
            age = "none received" if self._pose is None else f"{now - self._pose[0]:.3f} s old"
            raise LinkLost("stale_pose", f"motion-capture pose {age} (timeout {self.pose_timeout_s} s)")
        (received, state), (_, pose) = self._state, self._pose
        if state.status & Status.ESTOP:
            raise LinkLost("estop", "the robot reports an emergency stop")
        return RobotState(
            time=received,
            motor_angles=state.motor_angles,
            motor_velocities=state.motor_velocities,
            roll=state.roll,
            pitch=state.pitch,
            roll_rate=state.roll_rate,
            pitch_rate=state.pitch_rate,
            position=np.array([pose.x, pose.y, pose.z]),
            yaw=pose.yaw,
        )

    def manual_reset(self, position: tuple[float, float], yaw: float) -> float:
        """Ask the operator to put the robot upright at ``position`` facing ``yaw``; the time they took."""
        if self.operator is None:
            raise RuntimeError("a manual reset needs a person: make the backend with an operator hook")
        started = time.monotonic()
        self._targets = None  # no commands while a person handles the robot: the watchdog relaxes the motors
        self.operator(
            f"put the robot upright at x={position[0]:.2f} m, y={position[1]:.2f} m, facing {np.rad2deg(yaw):.0f} deg"
        )
        self.apply_motor_targets(np.full(NUM_MOTORS, STANDING_MOTOR_ANGLE))  # the person lets go: it stands
        return time.monotonic() - started

    def emergency_stop(self) -> None:
        """Stop commanding and tell the robot to relax its motors; irreversible for this backend."""
        self.estopped = True
        self._targets = None
        for _ in range(3):  # UDP: say it more than once
            self._send(MessageType.ESTOP)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)
        self._socket.close()
