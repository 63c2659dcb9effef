"""The wire protocol between the workstation, the robot and the motion-capture source (version 1).

Every message is one UDP datagram, little-endian::

    header   magic b"MNTR" | version u8 | type u8 | payload length u16 | sequence u32 | timestamp f64
    payload  (by type, below)
    trailer  CRC-32 (zlib) of header and payload, u32

====================  ======  ===========================================================================
type                  number  payload
====================  ======  ===========================================================================
``COMMAND``           1       8 target motor angles f32 (rad), kp f32, kd f32 (workstation -> robot)
``STATE``             2       8 motor angles f32 (rad), 8 motor velocities f32 (rad/s), roll, pitch f32 (rad),
                              roll rate, pitch rate f32 (rad/s), status u32 (:class:`Status` bits), the
                              sequence of the last command applied u32 (robot -> workstation)
``POSE``              3       x, y, z f64 (m), yaw f64 (rad) of the torso (motion capture -> workstation)
``ESTOP``             4       none: relax the motors and ignore commands until restarted (workstation -> robot)
``SUBSCRIBE``         5       none: send your stream to the sender of this message (workstation -> either)
====================  ======  ===========================================================================

The sequence numbers of each sender's stream rise by at least one per message; the timestamp is the
sender's monotonic clock (s). A :class:`MessageChecker` rejects, counts and never returns a message that is
too short or too long, of another magic or version or type, with a bad checksum, a non-finite value, a
value out of range, or a sequence number that is not newer than the last one accepted (a replay or a
reordered datagram).

The robot side must: apply each accepted ``COMMAND``'s targets and gains to its motors' PD controllers;
answer every control period with a ``STATE`` to the sender of the latest command; and, when no command has
come for ``watchdog_s`` (the *watchdog*), hold the last targets with the motors relaxed (kp = 0, kd kept:
the robot sinks down slowly), setting :attr:`Status.WATCHDOG` until commands resume.
"""

from __future__ import annotations

import enum
import struct
import zlib
from collections import Counter
from dataclasses import dataclass

import numpy as np

from minitaur_env.backends.base import MotorLimits
from minitaur_env.robot import GYRO_RANGE_RAD_S, NUM_MOTORS

MAGIC = b"MNTR"
VERSION = 1
HEADER = struct.Struct("<4sBBHId")
TRAILER = struct.Struct("<I")
#: Gains a command may carry (duty cycle per rad, per rad/s): the paper's are 0.5 and 0.005.
MAX_KP, MAX_KD = 5.0, 0.5
#: Motor velocities a state may report (rad/s): beyond the motors' no-load speed.
MAX_MOTOR_VELOCITY = 200.0
#: Positions a pose may report (m from the motion-capture origin).
MAX_POSITION = 100.0


class MessageType(enum.IntEnum):
    COMMAND = 1
    STATE = 2
    POSE = 3
    ESTOP = 4
    SUBSCRIBE = 5


class Status(enum.IntFlag):
    """Status bits of a ``STATE`` message."""

    OK = 0
    WATCHDOG = 1  # no command within the watchdog timeout: motors relaxed
    ESTOP = 2  # emergency-stopped: motors relaxed until the robot side is restarted


PAYLOADS = {
    MessageType.COMMAND: struct.Struct(f"<{NUM_MOTORS}fff"),
    MessageType.STATE: struct.Struct(f"<{NUM_MOTORS}f{NUM_MOTORS}fffffII"),
    MessageType.POSE: struct.Struct("<dddd"),
    MessageType.ESTOP: struct.Struct("<"),
    MessageType.SUBSCRIBE: struct.Struct("<"),
}


#: Every reason a :class:`ProtocolError` gives (the counters of :class:`MessageChecker` use them).
REJECT_REASONS = (
    "truncated",
    "bad_magic",
    "bad_version",
    "unknown_type",
    "bad_length",
    "bad_checksum",
    "non_finite",
    "out_of_range",
    "unexpected_type",
    "stale_sequence",
)


class ProtocolError(ValueError):
    """A message that must not be acted on; ``reason`` names the check it failed."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Command:
    targets: np.ndarray
    kp: float
    kd: float


@dataclass(frozen=True)
class State:
    motor_angles: np.ndarray
    motor_velocities: np.ndarray
    roll: float
    pitch: float
    roll_rate: float
    pitch_rate: float
    status: Status
    command_sequence: int


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    z: float
    yaw: float


@dataclass(frozen=True)
class Message:
    """An accepted message: its type, sequence number, sender timestamp and body (``None`` for ESTOP, SUBSCRIBE)."""

    type: MessageType
    sequence: int
    timestamp: float
    body: Command | State | Pose | None


def _values(body: Command | State | Pose | None) -> tuple:
    if isinstance(body, Command):
        return (*body.targets, body.kp, body.kd)
    if isinstance(body, State):
        return (
            *body.motor_angles,
            *body.motor_velocities,
            body.roll,
            body.pitch,
            body.roll_rate,
            body.pitch_rate,
            int(body.status),
            body.command_sequence,
        )
    if isinstance(body, Pose):
        return (body.x, body.y, body.z, body.yaw)
    return ()


def encode(kind: MessageType, sequence: int, timestamp: float, body: Command | State | Pose | None = None) -> bytes:
    """One datagram. Encoding checks nothing beyond what ``struct`` does: :class:`MessageChecker` is the gate."""
    payload = PAYLOADS[kind].pack(*_values(body))
    head = HEADER.pack(MAGIC, VERSION, int(kind), len(payload), sequence & 0xFFFFFFFF, timestamp)
    return head + payload + TRAILER.pack(zlib.crc32(head + payload))


def decode(data: bytes) -> Message:
    """Parse and check one datagram without stream state (see :class:`MessageChecker` for sequences).

    :raises ProtocolError: for any message that must not be acted on
    """
    if len(data) < HEADER.size + TRAILER.size:
        raise ProtocolError("truncated", f"{len(data)} bytes")
    magic, version, kind, length, sequence, timestamp = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("bad_magic", repr(magic))
    if version != VERSION:
        raise ProtocolError("bad_version", f"version {version}, this side speaks {VERSION}")
    try:
        kind = MessageType(kind)
    except ValueError:
        raise ProtocolError("unknown_type", str(kind)) from None
    payload = PAYLOADS[kind]
    if length != payload.size or len(data) != HEADER.size + payload.size + TRAILER.size:
        raise ProtocolError("bad_length", f"{len(data)} bytes for a {kind.name}")
    (checksum,) = TRAILER.unpack_from(data, HEADER.size + payload.size)
    if checksum != zlib.crc32(data[: HEADER.size + payload.size]):
        raise ProtocolError("bad_checksum")
    if not np.isfinite(timestamp):
        raise ProtocolError("non_finite", "timestamp")
    values = payload.unpack_from(data, HEADER.size)
    floats = np.array(values[:-2] if kind == MessageType.STATE else values, dtype=np.float64)
    if not np.all(np.isfinite(floats)):
        raise ProtocolError("non_finite", kind.name)
    return Message(kind, sequence, timestamp, _body(kind, values))


def _body(kind: MessageType, values: tuple) -> Command | State | Pose | None:
    n = NUM_MOTORS
    if kind == MessageType.COMMAND:
        targets = np.array(values[:n])
        limits = MotorLimits()
        if np.any(targets < limits.low) or np.any(targets > limits.high):
            raise ProtocolError("out_of_range", f"targets {targets}")
        kp, kd = values[n:]
        if not (0 <= kp <= MAX_KP and 0 <= kd <= MAX_KD):
            raise ProtocolError("out_of_range", f"gains kp={kp}, kd={kd}")
        return Command(targets, float(kp), float(kd))
    if kind == MessageType.STATE:
        angles, velocities = np.array(values[:n]), np.array(values[n : 2 * n])
        roll, pitch, roll_rate, pitch_rate, status, command_sequence = values[2 * n :]
        if np.any(np.abs(angles) > 4 * np.pi) or np.any(np.abs(velocities) > MAX_MOTOR_VELOCITY):
            raise ProtocolError("out_of_range", "motor readings")
        if (
            abs(roll) > np.pi
            or abs(pitch) > np.pi / 2 + 1e-6
            or max(abs(roll_rate), abs(pitch_rate)) > GYRO_RANGE_RAD_S * 1.01
        ):
            raise ProtocolError("out_of_range", "IMU readings")
        if status & ~int(Status.WATCHDOG | Status.ESTOP):
            raise ProtocolError("out_of_range", f"status bits {status:#x}")
        return State(
            angles,
            velocities,
            float(roll),
            float(pitch),
            float(roll_rate),
            float(pitch_rate),
            Status(status),
            command_sequence,
        )
    if kind == MessageType.POSE:
        x, y, z, yaw = values
        if max(abs(x), abs(y), abs(z)) > MAX_POSITION or abs(yaw) > np.pi + 1e-6:
            raise ProtocolError("out_of_range", f"pose {values}")
        return Pose(float(x), float(y), float(z), float(yaw))
    return None


class MessageChecker:
    """The gate of one receiving socket: decodes, checks sequences per sender, counts what it rejects.

    :param accept: the message types this receiver acts on; any other is rejected as ``unexpected_type``
    """

    def __init__(self, accept: tuple[MessageType, ...]) -> None:
        self.accept = tuple(accept)
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self._last_sequence: dict[tuple[object, MessageType], int] = {}

    def check(self, data: bytes, sender: object = None) -> Message | None:
        """The message, or ``None`` (counted in :attr:`rejected` by reason) if it must not be acted on."""
        try:
            message = decode(data)
            if message.type not in self.accept:
                raise ProtocolError("unexpected_type", message.type.name)
            key = (sender, message.type)
            if key in self._last_sequence and message.sequence <= self._last_sequence[key]:
                raise ProtocolError("stale_sequence", f"{message.sequence} after {self._last_sequence[key]}")
        except ProtocolError as error:
            self.rejected[error.reason] += 1
            return None
        self._last_sequence[key] = message.sequence
        self.accepted += 1
        return message
