"""An emulated Minitaur and motion-capture source: the robot side of the protocol, served from PyBullet in real time.

It plays the robot's part of :mod:`minitaur_env.hardware.protocol`, all of it: it authenticates every
datagram with the shared key, answers ``HELLO`` with a fresh session, binds one controller (another is refused
as ``not_controller`` until the bound one has been silent for the watchdog plus ``session_grace_s``), and
refuses replays, old sessions and stale sequences, counting each refusal (:attr:`RobotEmulator.commands`,
:attr:`RobotEmulator.subscriptions`). Every control period it applies the latest accepted ``COMMAND``
(targets and gains) to the simulated motors, advances the simulation by one period, and answers with a
``STATE`` to the bound controller; on its pose port it streams ``POSE`` messages (the simulator's ground
truth, as motion capture) to the bound subscriber. It enforces the watchdog (no command for ``watchdog_s``:
motors relaxed, kp = 0, and :attr:`Status.WATCHDOG` set) and the emergency stop (latched until a
``CLEAR_ESTOP`` of the bound controller; the commands it refuses meanwhile are counted in
:attr:`RobotEmulator.ignored`); a ``BYE`` of the bound controller releases the robot (relaxed, free for another
controller) at once; and it can make the network worse on purpose: latency, jitter, packet loss
(each direction) and a disconnect after some time.

Usage (the key: ``--key-file``, else ``$MINITAUR_LINK_KEY_FILE``, else ``$MINITAUR_LINK_KEY``; the motion capture's:
``--pose-key-file``, else ``$MINITAUR_POSE_KEY_FILE``, else the link's)::

    python -m minitaur_env.emulator [--key-file link.key] [--pose-key-file pose.key] [--host 127.0.0.1] [--robot-port 9870]
                                    [--pose-port 9871] [--terrain flat] [--latency-ms 0] [--jitter-ms 0]
                                    [--loss 0] [--disconnect-after-s inf] [--watchdog-ms 100]
                                    [--session-grace-ms 1000]
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from minitaur_env._validation import real
from minitaur_env.backends.sim import PyBulletBackend
from minitaur_env.hardware.protocol import (
    Command,
    LinkKeyError,
    MessageType,
    Pose,
    SessionServer,
    State,
    Status,
    check_key,
    load_key,
    load_pose_key,
)
from minitaur_env.robot import CONTROL_PERIOD_S
from minitaur_env.terrain import get_terrain


@dataclass(frozen=True)
class NetworkFaults:
    """What the emulated network does to each datagram it carries, in both directions.

    :param latency_s: delay of every datagram (s)
    :param jitter_s: extra delay, uniform in [0, jitter_s] (s)
    :param loss: probability that a datagram is dropped
    :param disconnect_after_s: the robot goes silent (sends nothing, hears nothing) this long after it started
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    disconnect_after_s: float = float("inf")

    def __post_init__(self) -> None:
        if not (self.latency_s >= 0 and self.jitter_s >= 0 and np.isfinite(self.latency_s + self.jitter_s)):
            raise ValueError(f"latency and jitter must be finite and non-negative, got {self.latency_s}, {self.jitter_s}")
        if not 0 <= self.loss < 1:
            raise ValueError(f"loss must be a probability below 1, got {self.loss!r}")
        if not self.disconnect_after_s > 0:
            raise ValueError(f"disconnect_after_s must be positive, got {self.disconnect_after_s!r}")


class RobotEmulator:
    """The emulated robot and motion-capture source, on two UDP ports of ``host``.

    :param host: the address to serve on
    :param robot_port: the robot's port (0: any free port; see :attr:`robot_address`)
    :param pose_port: the motion-capture port (0: any free port)
    :param terrain: the simulated ground
    :param faults: what the network does to the datagrams
    :param watchdog_s: relax the motors when no command came for this long (s)
    :param seed: seed of the network faults
    :param substeps: physics steps per control period
    :param key: the link's shared key; ``None``: :func:`~minitaur_env.hardware.protocol.load_key` (the environment)
    :param session_grace_s: a bound controller silent for the watchdog plus this long may be replaced by another
    :param pose_key: the motion-capture link's key; ``None``: :func:`~minitaur_env.hardware.protocol.load_pose_key`
        (``$MINITAUR_POSE_KEY_FILE``, else the link's key)
    :param clock_rate: how fast the robot's clock runs against the workstation's: each simulated control period
        lasts ``CONTROL_PERIOD_S / clock_rate`` of wall time (0.99: a robot 1 % slow, whose periods start a whole
        period later against the workstation's loop every 100 periods; a real robot's clock is off by some parts
        per million, and starts at whatever phase it starts)
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        robot_port: int = 0,
        pose_port: int = 0,
        terrain: str = "flat",
        faults: NetworkFaults | None = None,
        watchdog_s: float = 0.1,
        seed: int = 0,
        substeps: int = 5,
        key: bytes | None = None,
        session_grace_s: float = 1.0,
        pose_key: bytes | None = None,
        clock_rate: float = 1.0,
    ) -> None:
        self.period_s = CONTROL_PERIOD_S / real("clock_rate", clock_rate, low=0.5, high=2.0)
        if not watchdog_s > 0:
            raise ValueError(f"watchdog_s must be positive, got {watchdog_s!r}")
        if not (np.isfinite(session_grace_s) and session_grace_s >= 0):
            raise ValueError(f"session_grace_s must be finite and non-negative, got {session_grace_s!r}")
        key = load_key() if key is None else check_key(key)
        pose_key = load_pose_key(key) if pose_key is None else check_key(pose_key)
        self.faults = faults or NetworkFaults()
        self.watchdog_s = float(watchdog_s)
        self.robot = PyBulletBackend(get_terrain(terrain), substeps=substeps)
        self._rng = np.random.default_rng(seed)
        self._robot_socket = self._bind(host, robot_port)
        self._pose_socket = self._bind(host, pose_port)
        idle_s = self.watchdog_s + float(session_grace_s)
        self.commands = SessionServer(
            key,
            accept=(MessageType.COMMAND, MessageType.ESTOP, MessageType.CLEAR_ESTOP, MessageType.SUBSCRIBE),
            idle_s=idle_s,
            unbound=(MessageType.ESTOP,),  # whoever holds the key may stop the robot
            bound_only=(MessageType.CLEAR_ESTOP,),  # only the controller that holds it may release it
        )
        self.subscriptions = SessionServer(pose_key, accept=(MessageType.SUBSCRIBE,), idle_s=idle_s)
        self.ignored: Counter[str] = Counter()  # accepted commands not acted on: "estopped" (the stop is latched)
        self.status = Status.OK
        self.periods = 0
        self._command: Command | None = None
        self._command_sequence = 0
        self._last_command_time = -np.inf
        self._outbox: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
        self._inbox: list[tuple[float, int, str, bytes, tuple[str, int]]] = []
        self._order = itertools.count()
        self._started = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    @staticmethod
    def _bind(host: str, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, port))
        sock.setblocking(False)
        return sock

    @property
    def robot_address(self) -> tuple[str, int]:
        return self._robot_socket.getsockname()

    @property
    def pose_address(self) -> tuple[str, int]:
        return self._pose_socket.getsockname()

    # --- Running ------------------------------------------------------------------------------------------------

    def start(self) -> RobotEmulator:
        """Serve on a background thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="robot-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._stop.is_set():
            return  # already stopped (a test that restarts the robot, then the fixture)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._robot_socket.close()
        self._pose_socket.close()
        self.robot.close()

    def serve_forever(self) -> None:
        """One simulated control period per wall-clock period, until :meth:`stop`."""
        next_tick = time.monotonic()
        while not self._stop.is_set():
            self._pump_until(next_tick)
            with self._lock:
                self._control_period()
            next_tick += self.period_s
            if time.monotonic() - next_tick > 5 * self.period_s:
                next_tick = time.monotonic()  # fell far behind (a paused process): do not race to catch up

    def place(self, position: tuple[float, float], yaw: float) -> None:
        """What a person does in a manual reset: put the robot upright at ``position`` facing ``yaw``."""
        with self._lock:
            self.robot.manual_reset(position, yaw)

    # --- One period -----------------------------------------------------------------------------------------------

    def _disconnected(self) -> bool:
        return time.monotonic() - self._started > self.faults.disconnect_after_s

    def _pump_until(self, deadline: float) -> None:
        """Receive, deliver what the faults let through when they let it, and send what is due, until ``deadline``."""
        while True:
            now = time.monotonic()
            for name, sock in (("robot", self._robot_socket), ("pose", self._pose_socket)):
                while True:
                    try:
                        data, sender = sock.recvfrom(2048)
                    except (BlockingIOError, OSError):
                        break
                    if not self._disconnected() and self._rng.random() >= self.faults.loss:
                        heapq.heappush(self._inbox, (now + self._delay(), next(self._order), name, data, sender))
            while self._inbox and self._inbox[0][0] <= now:
                _, _, name, data, sender = heapq.heappop(self._inbox)
                with self._lock:
                    self._receive(name, data, sender)
            while self._outbox and self._outbox[0][0] <= now:
                _, _, sock, data, address = heapq.heappop(self._outbox)
                try:
                    sock.sendto(data, address)
                except OSError:
                    pass  # the workstation went away; the watchdog takes over
            due = [deadline] + [queue[0][0] for queue in (self._inbox, self._outbox) if queue]
            wait = min(due) - time.monotonic()
            if time.monotonic() >= deadline:
                return
            time.sleep(min(max(wait, 0.0), 0.001))

    def _delay(self) -> float:
        return self.faults.latency_s + self._rng.uniform(0.0, self.faults.jitter_s)

    def _receive(self, name: str, data: bytes, sender: tuple[str, int]) -> None:
        now = time.monotonic()
        gate, sock = (self.subscriptions, self._pose_socket) if name == "pose" else (self.commands, self._robot_socket)
        message = gate.check(data, sender, now)
        if message is None:
            return
        if message.type == MessageType.HELLO:
            self._send(sock, gate.welcome(message, sender, now), sender)
        elif message.type == MessageType.ESTOP:
            self.status |= Status.ESTOP
        elif message.type == MessageType.CLEAR_ESTOP:  # in the bound session, from its controller (the gate says)
            self.status &= ~Status.ESTOP
        elif message.type == MessageType.BYE and gate is self.commands:  # the controller left: relax at once
            self._last_command_time = -np.inf
        elif message.type == MessageType.COMMAND:
            if self.status & Status.ESTOP:
                self.ignored["estopped"] += 1
                return
            self._command, self._command_sequence = message.body, message.sequence
            self._last_command_time = now

    def _send(self, sock: socket.socket, data: bytes, address: tuple[str, int] | None) -> None:
        if address is None or self._disconnected() or self._rng.random() < self.faults.loss:
            return
        heapq.heappush(self._outbox, (time.monotonic() + self._delay(), next(self._order), sock, data, address))

    def _control_period(self) -> None:
        # Before the first command the robot holds the pose it was started in; once commands have come,
        # their stopping for watchdog_s relaxes it.
        if self._command is not None and time.monotonic() - self._last_command_time > self.watchdog_s:
            self.status |= Status.WATCHDOG
        else:
            self.status &= ~Status.WATCHDOG
        command = self._command
        model = self.robot.motor_model
        if command is not None:
            self.robot.apply_motor_targets(command.targets)
            model.kp, model.kd = command.kp, command.kd
        if self.status & (Status.WATCHDOG | Status.ESTOP):
            model.kp = 0.0  # relaxed: damping only, the robot sinks down slowly
        if self.robot.motor_targets is None:
            self.robot.apply_motor_targets(self.robot.read_state().motor_angles)
        reading = self.robot.advance()
        self.periods += 1
        now = time.monotonic()
        state = State(
            reading.motor_angles,
            reading.motor_velocities,
            reading.roll,
            reading.pitch,
            reading.roll_rate,
            reading.pitch_rate,
            self.status,
            self._command_sequence,
        )
        if self.commands.active(now):  # only to the bound controller, while it is there
            self._send(self._robot_socket, self.commands.encode(MessageType.STATE, state, now), self.commands.client)
        if self.subscriptions.active(now):
            x, y, z = reading.position
            pose = Pose(float(x), float(y), float(z), float(reading.yaw))
            self._send(self._pose_socket, self.subscriptions.encode(MessageType.POSE, pose, now), self.subscriptions.client)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--key-file", help="the link's key (hex, mode 600); default: $MINITAUR_LINK_KEY_FILE or $MINITAUR_LINK_KEY"
    )
    parser.add_argument(
        "--pose-key-file", help="the motion-capture link's own key; default: $MINITAUR_POSE_KEY_FILE, else the link's key"
    )
    parser.add_argument("--host", default="127.0.0.1", help="the interface to serve on")
    parser.add_argument("--robot-port", type=int, default=9870)
    parser.add_argument("--pose-port", type=int, default=9871)
    parser.add_argument("--terrain", default="flat")
    parser.add_argument("--latency-ms", type=float, default=0.0)
    parser.add_argument("--jitter-ms", type=float, default=0.0)
    parser.add_argument("--loss", type=float, default=0.0, help="probability of dropping a datagram")
    parser.add_argument("--disconnect-after-s", type=float, default=float("inf"))
    parser.add_argument("--watchdog-ms", type=float, default=100.0)
    parser.add_argument(
        "--session-grace-ms", type=float, default=1000.0, help="beyond the watchdog, before another controller may bind"
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        key = load_key(args.key_file)
        pose_key = load_pose_key(key, args.pose_key_file)
    except LinkKeyError as error:
        parser.error(str(error))
    faults = NetworkFaults(args.latency_ms / 1000, args.jitter_ms / 1000, args.loss, args.disconnect_after_s)
    emulator = RobotEmulator(
        args.host,
        args.robot_port,
        args.pose_port,
        args.terrain,
        faults,
        args.watchdog_ms / 1000,
        args.seed,
        key=key,
        session_grace_s=args.session_grace_ms / 1000,
        pose_key=pose_key,
    )
    robot, pose = emulator.robot_address, emulator.pose_address
    print(f"robot on udp://{robot[0]}:{robot[1]}, motion capture on udp://{pose[0]}:{pose[1]}", flush=True)
    try:
        emulator.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()


if __name__ == "__main__":
    main()
