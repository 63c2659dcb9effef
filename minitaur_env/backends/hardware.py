"""The real Minitaur over the network: a 50 Hz control loop in its own process, motion capture for the pose.

The env's code is the same as in sim: it reads :class:`RobotState` and writes motor targets. Between the
two, a control process (:mod:`minitaur_env.hardware.link`) keeps the robot's clock: every period of a
monotonic clock it sends the latest targets (``COMMAND``), whether or not the env has produced new ones,
and takes in the robot's ``STATE`` and the motion capture's ``POSE`` (:mod:`minitaur_env.hardware.protocol`).
A learner that takes longer than a period for its gradient steps delays only its own next action; the robot
keeps being commanded, and each period's lateness is measured (:attr:`HardwareBackend.timing`). Being a
process, not a thread, the loop never waits for the learner's hold on the Python interpreter; it is a fresh
interpreter that imports only this package, so a script needs no ``if __name__ == "__main__":`` guard.
:meth:`advance` waits for the next period and returns the freshest reading; a reading older than its
timeout raises :class:`LinkLost`, which the env turns into a safe end of the episode with the reason (and,
between episodes, into a request to the operator: :meth:`HardwareBackend.restore_link`).

Every datagram is authenticated with the shared key (:func:`~minitaur_env.hardware.protocol.load_key`: the
``key_file`` option, or ``$MINITAUR_LINK_KEY_FILE``, or ``$MINITAUR_LINK_KEY``); there is no default key. The
motion capture's link may have a key of its own (``pose_key_file``, ``$MINITAUR_POSE_KEY_FILE``).
"""

from __future__ import annotations

import os
import re
import socket
import time
import weakref
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from minitaur_env._validation import address, flag, positive, real, show
from minitaur_env.backends.base import MotorLimits, RobotBackend, RobotState
from minitaur_env.hardware.link import ERROR_RING, ControlProcess, LoopConfig, PhaseLock
from minitaur_env.hardware.protocol import MAX_KD, MAX_KP, Status, load_key, load_pose_key
from minitaur_env.robot import CONTROL_PERIOD_S, NUM_MOTORS, STANDING_MOTOR_ANGLE

#: How long the control process may take to start (s): a fresh interpreter imports numpy and this package.
START_TIMEOUT_S = 60.0

#: ``operator(request)`` is called when a person must act (a manual reset, a lost link, an emergency stop to
#: clear); it returns once they have.
Operator = Callable[[str], None]

#: What :meth:`HardwareBackend.manual_reset` asks of the operator (:func:`manual_reset_pose` reads it back).
MANUAL_RESET_REQUEST = "put the robot upright at x={x:.2f} m, y={y:.2f} m, facing {yaw_deg:.0f} deg"
_MANUAL_RESET_PATTERN = re.compile(r"put the robot upright at x=(-?[\d.]+) m, y=(-?[\d.]+) m, facing (-?\d+) deg")


def manual_reset_pose(request: str) -> tuple[tuple[float, float], float] | None:
    """The position (m) and yaw (rad) a manual-reset request asks for, or ``None`` for another request: for an
    operator that is not a person (an emulated robot's, placing it)."""
    match = _MANUAL_RESET_PATTERN.fullmatch(request)
    if match is None:
        return None
    x, y, yaw_deg = (float(group) for group in match.groups())
    return (x, y), float(np.radians(yaw_deg))


#: How long :meth:`HardwareBackend.clear_emergency_stop` waits for the robot to confirm (s).
CLEAR_TIMEOUT_S = 1.5


def local_address_toward(address: tuple[str, int]) -> str:
    """The address of the local interface that routes to ``address`` (the OS picks it for a connected UDP
    socket; nothing is sent)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(address)
        return probe.getsockname()[0]
    finally:
        probe.close()


def _stale(now: float, received: float, timeout_s: float) -> bool:
    """Whether a reading received at ``received`` (``nan``: none yet) is older than ``timeout_s`` at ``now``."""
    return not np.isfinite(received) or now - received > timeout_s


def _age(now: float, received: float) -> str:
    return "none received" if not np.isfinite(received) else f"{now - received:.3f} s old"


class LinkLost(RuntimeError):
    """The robot's state or the motion capture's pose is stale or missing; ``reason`` says which."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class ReceiverCounts:
    """What one receiver (robot states, or poses) has accepted and rejected (by reason)."""

    accepted: int
    rejected: Counter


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
    :param realtime: ask the OS for a real-time priority (SCHED_FIFO) for the control process; granted to root
        or ``CAP_SYS_NICE`` only (:attr:`realtime` says whether it was)
    :param motor_limits: accepted range of motor targets
    :param control_period_s: the loop's period (s)
    :param key_file: the file holding the link's shared key (hex; mode 600); ``None``: ``$MINITAUR_LINK_KEY_FILE``,
        else ``$MINITAUR_LINK_KEY`` (:func:`~minitaur_env.hardware.protocol.load_key`)
    :param bind_address: the local address the control process listens on; ``None``: the interface that routes
        to the robot
    :param pose_key_file: the file of the motion-capture link's own key (hex; mode 600); ``None``:
        ``$MINITAUR_POSE_KEY_FILE``, else the link's key (:func:`~minitaur_env.hardware.protocol.load_pose_key`)
    :param answer_target_s: the loop's ticks lock onto the robot's own clock so that it answers each command this
        long after it (:class:`~minitaur_env.hardware.link.PhaseLock`): the policy then has the rest of the period
        to act on the answer. At most ``control_period_s - decision_time_s``. ``None``: the ticks keep their own
        clock, whatever phase the robot's runs at
    :param phase_slew_s: the most the lock moves one tick (s)
    :raises LinkKeyError: no usable key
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
        realtime: bool = True,
        motor_limits: MotorLimits | None = None,
        control_period_s: float = CONTROL_PERIOD_S,
        key_file: str | os.PathLike | None = None,
        bind_address: str | None = None,
        pose_key_file: str | os.PathLike | None = None,
        answer_target_s: float | None = 0.004,
        phase_slew_s: float = 0.0005,
    ) -> None:
        super().__init__(control_period_s, motor_limits or MotorLimits())
        # Every argument is checked before a name is resolved or the control process started.
        kp = real("kp", kp, low=0.0, high=MAX_KP, low_open=True)  # what a command can carry
        kd = real("kd", kd, low=0.0, high=MAX_KD)
        robot_address, pose_address = address("robot_address", robot_address), address("pose_address", pose_address)
        if operator is not None and not callable(operator):
            raise ValueError(f"operator must be a callable operator(request) or None, got {show(operator)}")
        flag("realtime", realtime)
        for name, value in dict(
            state_timeout_s=state_timeout_s,
            pose_timeout_s=pose_timeout_s,
            deadline_miss_s=deadline_miss_s,
            decision_time_s=decision_time_s,
            connect_timeout_s=connect_timeout_s,
        ).items():
            positive(name, value)  # seconds
        if answer_target_s is not None:
            answer_target_s = real(
                "answer_target_s",
                answer_target_s,
                low=0.0,
                high=control_period_s - decision_time_s,
                low_open=True,
                why=" (the policy needs decision_time_s of each period after the answer)",
            )
        phase_slew_s = real("phase_slew_s", phase_slew_s, low=0.0, high=control_period_s / 10, low_open=True)
        if answer_target_s is not None:  # the control process makes the same one: refused here, by name, not there
            PhaseLock(control_period_s, answer_target_s, phase_slew_s, max_target_s=control_period_s - decision_time_s)
        key = load_key(key_file)  # after the arguments, before anything is resolved or started
        pose_key = load_pose_key(key, pose_key_file)
        self.kp, self.kd = float(kp), float(kd)
        self.operator = operator
        self.state_timeout_s, self.pose_timeout_s = float(state_timeout_s), float(pose_timeout_s)
        self.deadline_miss_s, self.decision_time_s = float(deadline_miss_s), float(decision_time_s)
        self.connect_timeout_s = float(connect_timeout_s)
        # Resolved once: datagrams are told apart by the sender address recvfrom reports.
        self._robot_address = (socket.gethostbyname(robot_address[0]), int(robot_address[1]))
        self._pose_address = (socket.gethostbyname(pose_address[0]), int(pose_address[1]))
        self.bind_address = local_address_toward(self._robot_address) if bind_address is None else str(bind_address)
        self.estopped = False
        self._clears = 0  # clearances of the emergency stop asked for
        self._number = 0  # of the latest command written for the control process
        self._targets_held = False  # whether the control process sends targets (not while a person holds the robot)
        self._timing_base = (0, 0, 0)  # ticks, deadline misses, errors written at the last reset_timing()
        config = LoopConfig(
            robot_address=self._robot_address,
            pose_address=self._pose_address,
            kp=self.kp,
            kd=self.kd,
            control_period_s=self.control_period_s,
            deadline_miss_s=self.deadline_miss_s,
            realtime=bool(realtime),
            parent_pid=os.getpid(),
            key=key,
            pose_key=pose_key,
            bind_address=self.bind_address,
            answer_target_s=None if answer_target_s is None else float(answer_target_s),
            phase_slew_s=float(phase_slew_s),
            max_answer_target_s=self.control_period_s - self.decision_time_s,  # the policy's decision time stays
        )
        # A fresh interpreter, not a fork (a fork of a process that runs torch's threads may inherit a held lock),
        # and not multiprocessing's spawn either (it re-imports the user's main module).
        self._process = ControlProcess(config)
        self._link = self._process.link
        # Closes it if the backend is dropped unclosed, or at the interpreter's exit; close() calls it at most once.
        self._finalizer = weakref.finalize(self, self._process.close)
        self._wait_for_link(connect_timeout_s)

    def _wait_for_link(self, timeout_s: float) -> None:
        # No command goes out before the env's first: until then the robot's watchdog keeps its motors relaxed.
        started = time.monotonic()
        while not self._link.report.snapshot()["ready"][0]:
            if not self._process.alive or time.monotonic() - started > START_TIMEOUT_S:
                self.close()
                raise ConnectionError(f"the control process did not start (exit code {self._process.exit_code})")
            time.sleep(0.01)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            report = self._link.report.snapshot()
            if np.isfinite(report["state_received"][0]) and np.isfinite(report["pose_received"][0]):
                return
            time.sleep(self.control_period_s)
        self.close()
        raise ConnectionError(self._no_link_message(report, timeout_s))

    def _no_link_message(self, report: dict[str, np.ndarray], timeout_s: float) -> str:
        """Why no state or pose came, as far as this side can tell: whether each peer answered the handshake."""
        peers = {
            "state": ("robot state", "robot", self._robot_address),
            "pose": ("pose", "motion capture", self._pose_address),
        }
        causes = []
        for name, (what, peer, where) in peers.items():
            if np.isfinite(report[f"{name}_received"][0]):
                continue
            if report[f"{name}_welcomed"][0]:
                causes.append(
                    f"no {what} from the {peer} at {where}, though it answered the handshake (it holds the key): it may be "
                    "bound to another controller, which it releases when that one closes or has been silent for its "
                    "watchdog plus grace"
                )
            else:
                causes.append(
                    f"no answer at all from the {peer} at {where}: not running, not reachable from {self.bind_address}, "
                    "or holding another key (this side cannot tell which)"
                )
        return f"within {timeout_s} s, " + "; ".join(causes)

    # --- What the control process reports --------------------------------------------------------------------------

    @property
    def realtime(self) -> bool:
        """Whether the control process got a real-time scheduling priority."""
        return bool(self._link.report.snapshot()["realtime"][0])

    @property
    def round_trip_s(self) -> float:
        """Of the latest state: when it came in, less when the command it reports applied was sent (s)."""
        return float(self._link.report.snapshot()["round_trip"][0])

    @property
    def answer_delay_s(self) -> float:
        """How long after it was sent the newest command a state reported was answered (s): a period and more where
        the robot applied it a period late, which the round trip does not show while a newer command is on its way."""
        return float(self._link.report.snapshot()["answer_delay"][0])

    @property
    def answer_target_s(self) -> float:
        """The answer delay the ticks lock onto now (it rises where the robot cannot answer as soon); ``nan``: the
        ticks keep their own clock."""
        return float(self._link.report.snapshot()["answer_target"][0])

    @property
    def next_tick(self) -> float:
        """When the control loop's next tick is due (``time.monotonic`` s): a command written before it goes out then."""
        return float(self._link.report.snapshot()["next_tick"][0])

    @property
    def states(self) -> ReceiverCounts:
        """The robot states the control process accepted and rejected."""
        return self._receiver_counts("state")

    @property
    def poses(self) -> ReceiverCounts:
        """The motion-capture poses the control process accepted and rejected."""
        return self._receiver_counts("pose")

    def _receiver_counts(self, receiver: str) -> ReceiverCounts:
        report = self._link.report.snapshot()
        return ReceiverCounts(int(report[f"{receiver}s_accepted"][0]), self._link.rejected(receiver, report))

    @property
    def timing(self) -> LoopTiming:
        """The loop's period errors (the latest ``ERROR_RING``), ticks and deadline misses since
        :meth:`reset_timing` (or the start)."""
        report = self._link.report.snapshot()
        ticks, misses, written = (int(report[name][0]) for name in ("ticks", "deadline_misses", "errors_written"))
        base_ticks, base_misses, base_written = self._timing_base
        ring = self._link.errors
        count = min(written - base_written, ERROR_RING)
        order = np.arange(written - count, written) % ERROR_RING
        return LoopTiming(deque(ring[order].tolist(), maxlen=ERROR_RING), misses - base_misses, ticks - base_ticks)

    def reset_timing(self) -> None:
        """Count :attr:`timing` from now (a benchmark's phases)."""
        report = self._link.report.snapshot()
        self._timing_base = tuple(int(report[name][0]) for name in ("ticks", "deadline_misses", "errors_written"))

    # --- The backend interface -------------------------------------------------------------------------------------

    def _send_motor_targets(self, targets: np.ndarray) -> None:
        if self.estopped:
            raise LinkLost("estop", "emergency-stopped: no commands until an operator clears it (clear_emergency_stop)")
        self._number += 1  # the control process sends it at its next tick
        self._targets_held = True
        self._link.command.write(targets=targets, number=self._number, relax=0)

    def advance(self) -> RobotState:
        """Let the next tick send the latest targets, then return the robot's answer to them (as the sim's
        step does), or, if it is not in by ``decision_time_s`` before the following tick, the freshest
        reading: the policy then still decides in time for that tick, and the loop stays at 50 Hz."""
        give_up = time.monotonic() + self.control_period_s + self.state_timeout_s
        report = self._link.report.snapshot()
        while self._targets_held and report["sent_number"][0] < self._number:
            if time.monotonic() > give_up or not self._process.alive:
                exit_code = self._process.exit_code
                raise LinkLost("control_loop_stalled", f"the control process (exit code {exit_code}) did not send the command")
            self._link.wait(give_up - time.monotonic())
            report = self._link.report.snapshot()
        decide_by = report["next_tick"][0] - self.decision_time_s
        while not self._answered(report) and time.monotonic() < decide_by:  # nothing sent: a period passes all the same
            self._link.wait(decide_by - time.monotonic())
            report = self._link.report.snapshot()
        return self.read_state()

    def _answered(self, report: dict[str, np.ndarray]) -> bool:
        return self._targets_held and report["command_sequence"][0] >= report["awaited"][0]

    def read_state(self) -> RobotState:
        now, report = time.monotonic(), self._link.report.snapshot()
        state_received, pose_received = report["state_received"][0], report["pose_received"][0]
        round_trip = report["round_trip"][0]
        if _stale(now, state_received, self.state_timeout_s):
            raise LinkLost("stale_state", f"robot state {_age(now, state_received)} (timeout {self.state_timeout_s} s)")
        if round_trip > self.state_timeout_s:
            raise LinkLost("stale_state", f"round trip {round_trip:.3f} s (timeout {self.state_timeout_s} s)")
        if _stale(now, pose_received, self.pose_timeout_s):
            raise LinkLost("stale_pose", f"motion-capture pose {_age(now, pose_received)} (timeout {self.pose_timeout_s} s)")
        if int(report["status"][0]) & Status.ESTOP:
            raise LinkLost("estop", "the robot reports an emergency stop")
        roll, pitch, roll_rate, pitch_rate = report["imu"]
        x, y, z, yaw = report["pose"]
        return RobotState(
            time=state_received,
            motor_angles=report["motor_angles"],
            motor_velocities=report["motor_velocities"],
            roll=float(roll),
            pitch=float(pitch),
            roll_rate=float(roll_rate),
            pitch_rate=float(pitch_rate),
            position=np.array([x, y, z]),
            yaw=float(yaw),
        )

    def manual_reset(self, position: tuple[float, float], yaw: float) -> float:
        """Ask the operator to put the robot upright at ``position`` facing ``yaw``; the time they took."""
        if self.operator is None:
            raise RuntimeError("a manual reset needs a person: make the backend with an operator hook")
        started = time.monotonic()
        self._relax()  # no commands while a person handles the robot: the watchdog relaxes the motors
        self.operator(MANUAL_RESET_REQUEST.format(x=position[0], y=position[1], yaw_deg=np.rad2deg(yaw)))
        self.apply_motor_targets(np.full(NUM_MOTORS, STANDING_MOTOR_ANGLE))  # the person lets go: it stands
        return time.monotonic() - started

    def _relax(self, **flags: int) -> None:
        """Send no targets until the next command, so that the robot's watchdog relaxes its motors (``flags``: more
        command-block flags, written with it). The backend then holds no targets: what commands the robot next (the
        env's action filter, the stand-up controller) starts from the measured angles of the relaxed legs, not from
        targets held before, which the robot would jump back to."""
        self._targets_held = False
        self._motor_targets = None
        self._link.command.write(relax=1, **flags)

    def emergency_stop(self) -> None:
        """Stop commanding and tell the robot to relax its motors (the control process sends an authenticated
        ``ESTOP`` within 2 ms, three times, then at every tick). The robot latches it: it refuses commands until
        :meth:`clear_emergency_stop`, which only an operator's decision should call."""
        self.estopped = True
        self._relax(estop=1)  # relax as well: once the stop is cleared no old targets go out again, only the next command

    def clear_emergency_stop(self, timeout_s: float = CLEAR_TIMEOUT_S) -> None:
        """Release the emergency stop, the robot's latched one included: the deliberate act of an operator who
        has made the robot safe (:meth:`restore_link` calls it once the operator hook returns). No targets go out
        until the next command (:meth:`emergency_stop` set ``relax``): the robot's motors stay relaxed (watchdog)
        until then.

        :raises LinkLost: ``"estop"`` if the robot does not confirm within ``timeout_s``
        """
        self._clears += 1
        self._link.command.write(estop=0, clear=self._clears)
        deadline = time.monotonic() + timeout_s
        while True:
            report = self._link.report.snapshot()
            if report["cleared"][0] >= self._clears:
                self.estopped = False
                return
            if report["clear_failed"][0] >= self._clears or time.monotonic() > deadline:
                self.estopped = True
                self._link.command.write(estop=1)  # still stopped: keep saying so
                raise LinkLost("estop", f"the robot did not confirm the clearance of its emergency stop in {timeout_s} s")
            self._link.wait(min(self.control_period_s, deadline - time.monotonic()))

    def restore_link(self, lost: LinkLost) -> float:
        """Between episodes: ask the operator to restore a lost link (``lost.reason``: ``stale_state``,
        ``stale_pose``, ``control_loop_stalled``) or to make an emergency-stopped robot safe (``estop``, then
        cleared with :meth:`clear_emergency_stop`), then wait up to ``connect_timeout_s`` for a fresh reading;
        the time it took. The control process stops sending targets before the operator is asked (the robot
        relaxes), and sends none until the next command.

        :raises RuntimeError: without an operator hook, or when the control process has exited (never
            :class:`LinkLost`: a link still lost is for the caller's next read to find)
        """
        if self.operator is None:
            raise RuntimeError(
                f"the link to the robot is lost between episodes ({lost}); restoring it needs a person: "
                "make the backend with an operator hook"
            )
        if not self._process.alive:
            raise RuntimeError(f"the control process has exited (code {self._process.exit_code}): make the env again")
        started = time.monotonic()
        # No commands while a person looks at the robot, as in a manual reset: the loop would otherwise keep sending
        # the last targets at full gain, and a link that comes back mid-prompt would hold the robot stiff under their
        # hands. The robot stays relaxed (watchdog) until the next command.
        self._relax()
        if lost.reason == "estop":
            self.operator(f"the robot is emergency-stopped ({lost}): make it safe, then confirm to clear the emergency stop")
            try:
                self.clear_emergency_stop()
            except LinkLost:
                pass  # not confirmed (yet): the reset's next try finds the robot stopped and asks again
        else:
            self.operator(
                f"the link to the robot is lost ({lost}): check the robot, the network and the motion capture, then confirm"
            )
        deadline = time.monotonic() + self.connect_timeout_s
        while time.monotonic() < deadline:  # the control process re-opens the sessions by itself
            try:
                self.read_state()
                break
            except LinkLost:
                self._link.wait(self.control_period_s)
        return time.monotonic() - started

    def close(self) -> None:
        """Stop the control process and reap it, and release the shared memory and the pipe; the process says
        ``BYE`` on its way out, so the robot relaxes and is free for the next controller at once (the watchdog
        relaxes it if every ``BYE`` is lost). A second call does nothing; reading the backend after it raises
        ``RuntimeError``."""
        self._finalizer()
