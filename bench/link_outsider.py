"""Who can use the robot link: an outsider and a second key holder against the controller, counted.

An emulated robot (in this process, on loopback) and the hardware backend share a fresh random link key. While
the controller drives ``MinitaurReal-v0`` with the standing action, before every control step:

- an *outsider* without the key sends a ``COMMAND`` with stiff gains (kp = 5, the protocol's maximum) and an
  ``ESTOP``, both tagged under a key of its own, and a datagram of the unauthenticated version-1 protocol;
- a *second key holder* (a workstation with the key, which opened a session of its own) sends the same stiff
  ``COMMAND``, authentic but not from the bound controller;
- the outsider replays the controller's last datagram, as captured off the wire.

It prints how many control steps ran, in how many the robot's gains were the attackers' (read from the emulated
motors after each step), whether the robot was ever stopped, and what the robot refused, by reason. Before the
link was authenticated, the stiff gains were applied in up to 49 % of the periods while the controller ran.

Usage::

    python -m bench.link_outsider [--steps 500]
"""

from __future__ import annotations

import argparse
import secrets
import socket
import tempfile
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import minitaur_env  # noqa: F401  (registers MinitaurReal-v0)
from bench.control_period import write_key
from minitaur_env.hardware.emulator import RobotEmulator
from minitaur_env.hardware.protocol import Command, MessageType, SessionClient, Status, encode

STIFF = Command(np.zeros(8), 5.0, 0.5)


class Relay(threading.Thread):
    """A tap on the wire between the controller and the robot: forwards both ways, on a thread of its own, and
    keeps the controller's latest datagram, which an attacker can replay."""

    def __init__(self, robot: tuple[str, int]) -> None:
        super().__init__(daemon=True)
        self.robot = robot
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(0.05)
        self.controller: tuple[str, int] | None = None
        self.captured: bytes | None = None
        self.stopped = threading.Event()

    @property
    def address(self) -> tuple[str, int]:
        return self.socket.getsockname()

    def run(self) -> None:
        while not self.stopped.is_set():
            try:
                data, sender = self.socket.recvfrom(2048)
            except socket.timeout:
                continue
            if sender == self.robot:
                if self.controller is not None:
                    self.socket.sendto(data, self.controller)
            else:
                self.controller, self.captured = sender, data
                self.socket.sendto(data, self.robot)

    def stop(self) -> None:
        self.stopped.set()
        self.join()
        self.socket.close()


def second_key_holder(key: bytes, robot: tuple[str, int], timeout_s: float = 5.0) -> tuple[socket.socket, SessionClient]:
    """A workstation with the key and a session of its own (HELLO until the robot's WELCOME)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    client = SessionClient(key, accept=(MessageType.STATE,))
    deadline = time.monotonic() + timeout_s
    while client.session is None:
        if time.monotonic() > deadline:
            raise RuntimeError("the robot sent the second key holder no WELCOME")
        sock.sendto(client.hello(time.monotonic()), robot)
        try:
            client.check(sock.recvfrom(2048)[0], time.monotonic())
        except socket.timeout:
            pass
    return sock, client


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=500, help="control steps of the controller")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be positive, got {args.steps}")

    wrong_key = secrets.token_bytes(32)
    folder = tempfile.TemporaryDirectory()
    key_file = write_key(Path(folder.name))
    key = bytes.fromhex(key_file.read_text())
    emulator = RobotEmulator(key=key).start()
    relay = Relay(emulator.robot_address)
    relay.start()
    env = gym.make(
        "MinitaurReal-v0",
        backend="hardware",
        backend_options=dict(robot_address=relay.address, pose_address=emulator.pose_address, key_file=key_file),
        episode_duration_s=args.steps * 0.02 + 1.0,  # one episode: the controller drives throughout
    )
    outsider = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    outsider.bind(("127.0.0.1", 0))
    try:
        env.reset()
        insider, insider_session = second_key_holder(key, emulator.robot_address)
        stiff_steps = stopped_steps = 0
        for step in range(args.steps):
            session, now = emulator.commands.session, time.monotonic()
            outsider.sendto(
                encode(wrong_key, MessageType.COMMAND, session, 10**12 + 2 * step, now, STIFF), emulator.robot_address
            )
            outsider.sendto(encode(wrong_key, MessageType.ESTOP, session, 10**12 + 2 * step + 1, now), emulator.robot_address)
            outsider.sendto(b"MNTR\x01\x01" + bytes(58), emulator.robot_address)
            if relay.captured is not None:
                outsider.sendto(relay.captured, emulator.robot_address)
            insider.sendto(insider_session.encode(MessageType.COMMAND, STIFF, now), emulator.robot_address)
            _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
            stiff_steps += emulator.robot.motor_model.kp == STIFF.kp
            stopped_steps += bool(emulator.status & Status.ESTOP)
            if terminated or truncated:
                print(f"the episode ended at step {step + 1}: {info.get('truncation_reason', 'fall')}")
                break
        time.sleep(0.1)  # the emulator's thread takes in the last datagrams
        print(f"control steps: {step + 1}")
        print(f"steps with the attackers' gains (kp = {STIFF.kp:g}) on the motors: {stiff_steps}")
        print(f"steps with the robot emergency-stopped: {stopped_steps}")
        print(f"datagrams the robot accepted: {emulator.commands.accepted}")
        print("datagrams the robot refused, by reason:")
        for reason, count in sorted(emulator.commands.rejected.items()):
            print(f"  {reason}: {count}")
        insider.close()
    finally:
        outsider.close()
        env.close()
        relay.stop()
        emulator.stop()
        folder.cleanup()


if __name__ == "__main__":
    main()
