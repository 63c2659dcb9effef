"""The wire protocol between the workstation, the robot and the motion-capture source (version 2, authenticated).

Every message is one UDP datagram, little-endian::

    header   magic b"MNTR" | version u8 (2) | type u8 | payload length u16 | session u64 | sequence u64 | timestamp f64
    payload  (by type, below)
    tag      HMAC-SHA256 of header and payload under the shared key (32 bytes)

====================  ======  ===========================================================================
type                  number  payload
====================  ======  ===========================================================================
``COMMAND``           1       8 target motor angles f32 (rad), kp f32, kd f32 (workstation -> robot)
``STATE``             2       8 motor angles f32 (rad), 8 motor velocities f32 (rad/s), roll, pitch f32 (rad),
                              roll rate, pitch rate f32 (rad/s), status u32 (:class:`Status` bits), the
                              sequence of the last command applied u64 (robot -> workstation)
``POSE``              3       x, y, z f64 (m), yaw f64 (rad) of the torso (motion capture -> workstation)
``ESTOP``             4       none: relax the motors and latch the emergency stop (workstation -> robot)
``SUBSCRIBE``         5       none: bind this session and stream to it (workstation -> either)
``HELLO``             6       a fresh random nonce u64; session 0 (workstation -> either)
``WELCOME``           7       the nonce of the ``HELLO`` it answers u64; session: a fresh one (either -> workstation)
``CLEAR_ESTOP``       8       none: release a latched emergency stop, sent only on an operator's word (workstation -> robot)
``BYE``               9       none: the bound controller leaves; the robot is released at once (workstation -> either)
====================  ======  ===========================================================================

**Key.** Both ends hold the same secret key of at least :data:`MIN_KEY_BYTES` bytes (:func:`load_key`: a
file or an environment variable, never a default); the motion-capture link may have a key of its own
(:func:`load_pose_key`), so that the motion-capture host cannot command the robot. A datagram whose tag does
not verify is never acted on; the key is the only thing that distinguishes the controller from anyone else on
the network.

**Sessions.** A session id is drawn by the robot (or the motion-capture source), never by the workstation:
the workstation sends ``HELLO`` with a fresh random nonce; the robot answers ``WELCOME`` carrying that nonce
and a session id it can check later without having stored it (:meth:`SessionServer.welcome`: a 32-bit count
of the offers of this boot and a 32-bit HMAC, under a secret drawn at each boot, of that count and the
address the ``HELLO`` came from); every later message either way carries that session id and a sequence
number that grows by at least one per message (64 bits: it never wraps). The robot acts only on the session
it is bound to (:class:`SessionServer`): the first authenticated message of an offered session binds it, if
the offer was made to the address it comes from, is newer than the session bound last (an older one is spent),
and no other controller is bound and has been heard within the robot's watchdog plus a grace (the bound
controller itself, from the same address, may start over at any time, and a ``BYE`` of its session releases
the robot at once); anything else is refused (``wrong_session``, ``not_controller``). As offers are not
stored, no number of ``HELLO``, replayed or new, pushes out the controller's: each is answered by one
``WELCOME`` of the same size to the address it claims (a reflection with no amplification). A message
recorded before a restart of either end carries a session that does not verify under the new boot's secret,
or that the workstation no longer holds (``wrong_session``), and a restarted robot is reached by the
workstation's next ``HELLO`` (it sends one after :data:`REHELLO_S` without an accepted message). Memory is
bounded: the robot keeps its bound session, the count of its offers and the sequences of the unbound
messages (``ESTOP``) of the last :data:`MAX_UNBOUND` offers; the workstation its session and the last
:data:`MAX_NONCES` nonces (so a ``WELCOME`` that takes longer than :data:`MAX_NONCES` times
:data:`HELLO_INTERVAL_S`, 0.4 s, to come back answers no nonce still held, and the handshake never completes).

A receiver (:class:`SessionServer` on the robot side, :class:`SessionClient` on the workstation's) rejects,
counts by reason (:data:`REJECT_REASONS`) and never returns a message that is too short or too long, of another
magic or version or type, with a tag that does not verify, a non-finite value, a value out of range, a session
that is not its own, or a sequence number that is not newer than the last one accepted in that session (a
replay or a reordered datagram).

The robot side must: apply each accepted ``COMMAND``'s targets and gains to its motors' PD controllers;
answer every control period with a ``STATE`` to the bound controller; when no command has come for
``watchdog_s`` (the *watchdog*), hold the last targets with the motors relaxed (kp = 0, kd kept: the robot
sinks down slowly), setting :attr:`Status.WATCHDOG` until commands resume; on ``ESTOP``, relax and refuse
commands until a ``CLEAR_ESTOP`` from the bound controller (one that binds no session: it is refused in an
unbound offer), or a restart.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import itertools
import math
import os
import secrets
import stat
import struct
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from minitaur_env.backends.base import MotorLimits
from minitaur_env.robot import GYRO_RANGE_RAD_S, NUM_MOTORS

MAGIC = b"MNTR"
VERSION = 2
HEADER = struct.Struct("<4sBBHQQd")
TAG_SIZE = hashlib.sha256().digest_size
#: Gains a command may carry (duty cycle per rad, per rad/s): the paper's are 0.5 and 0.005.
MAX_KP, MAX_KD = 5.0, 0.5
#: Motor velocities a state may report (rad/s): beyond the motors' no-load speed.
MAX_MOTOR_VELOCITY = 200.0
#: Positions a pose may report (m from the motion-capture origin).
MAX_POSITION = 100.0

#: The shortest key accepted (bytes): HMAC-SHA256's own block of security.
MIN_KEY_BYTES = 32
#: Environment variables :func:`load_key` reads: the path of a key file, or the key itself (hex).
KEY_FILE_ENV, KEY_ENV = "MINITAUR_LINK_KEY_FILE", "MINITAUR_LINK_KEY"
#: The environment variable :func:`load_pose_key` reads: the path of the motion capture's own key file.
POSE_KEY_FILE_ENV = "MINITAUR_POSE_KEY_FILE"
#: Offers (sessions sent in a ``WELCOME`` and not bound) whose unbound messages' sequences (``ESTOP``) a
#: :class:`SessionServer` remembers, so that a replayed e-stop of a key holder does not stop the robot again.
MAX_UNBOUND = 8
#: ``HELLO`` nonces a :class:`SessionClient` waits for an answer to.
MAX_NONCES = 4
#: The workstation starts a new session after this long without an accepted message from a peer (s): past the
#: state timeout (0.2 s), so a stream that is merely late is not interrupted, and soon after a restart.
REHELLO_S = 0.25
#: The shortest time between two ``HELLO`` to one peer (s).
HELLO_INTERVAL_S = 0.1


class MessageType(enum.IntEnum):
    COMMAND = 1
    STATE = 2
    POSE = 3
    ESTOP = 4
    SUBSCRIBE = 5
    HELLO = 6
    WELCOME = 7
    CLEAR_ESTOP = 8
    BYE = 9


class Status(enum.IntFlag):
    """Status bits of a ``STATE`` message."""

    OK = 0
    WATCHDOG = 1  # no command within the watchdog timeout: motors relaxed
    ESTOP = 2  # emergency-stopped: motors relaxed until an authenticated CLEAR_ESTOP or a restart


PAYLOADS = {
    MessageType.COMMAND: struct.Struct(f"<{NUM_MOTORS}fff"),
    MessageType.STATE: struct.Struct(f"<{NUM_MOTORS}f{NUM_MOTORS}fffffIQ"),
    MessageType.POSE: struct.Struct("<dddd"),
    MessageType.ESTOP: struct.Struct("<"),
    MessageType.SUBSCRIBE: struct.Struct("<"),
    MessageType.HELLO: struct.Struct("<Q"),
    MessageType.WELCOME: struct.Struct("<Q"),
    MessageType.CLEAR_ESTOP: struct.Struct("<"),
    MessageType.BYE: struct.Struct("<"),
}
_LONGEST = HEADER.size + max(payload.size for payload in PAYLOADS.values()) + TAG_SIZE


#: Every reason a message is refused (the receivers count them; the control process reports each).
REJECT_REASONS = (
    "truncated",  # shorter than a header and a tag
    "bad_magic",
    "bad_version",
    "unknown_type",
    "bad_length",  # the length does not match the type
    "bad_tag",  # not sent under this key, or changed on the way
    "non_finite",
    "out_of_range",
    "unexpected_type",  # a type this receiver does not act on
    "wrong_session",  # no session this receiver knows: from before a restart, spent, or never offered to its sender
    "not_controller",  # authentic, but another controller holds the robot (or another address sent it)
    "stale_sequence",  # replayed or reordered
    "unsolicited",  # a WELCOME answering no HELLO of ours
    "unknown_sender",  # a datagram from neither the robot's nor the motion capture's address (workstation)
)


class ProtocolError(ValueError):
    """A message that must not be acted on; ``reason`` (one of :data:`REJECT_REASONS`) names the check it failed."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class LinkKeyError(ValueError):
    """No usable key for the link: none configured, unreadable, too short or readable by others."""


def check_key(key: bytes, where: str = "the key") -> bytes:
    """``key`` if it is bytes of at least :data:`MIN_KEY_BYTES`, else :class:`LinkKeyError` naming ``where``."""
    if not isinstance(key, bytes):
        raise LinkKeyError(f"{where} must be bytes, got {type(key).__name__}")
    if len(key) < MIN_KEY_BYTES:
        raise LinkKeyError(f"{where} has {len(key)} bytes; the link needs at least {MIN_KEY_BYTES}")
    return key


def load_key(key_file: str | os.PathLike | None = None, environ: dict[str, str] | None = None) -> bytes:
    """The link's shared key: from ``key_file``, else the file named by ``$MINITAUR_LINK_KEY_FILE``, else
    ``$MINITAUR_LINK_KEY``. A key file holds the key as hex (whitespace ignored), must be a regular file (not a
    symbolic link) owned by this user and must not be readable by group or others (as ssh insists for its keys);
    the checks and the read are of the one file opened. ``$MINITAUR_LINK_KEY`` holds it as hex. There is no
    default.

    Make one with ``(umask 077; python -c "import secrets; print(secrets.token_hex(32))" > link.key)``.

    :raises LinkKeyError: no key in any of those places, or one that is unreadable, exposed or shorter than 32 bytes
    """
    environ = os.environ if environ is None else environ
    if key_file is None and environ.get(KEY_FILE_ENV):
        key_file = environ[KEY_FILE_ENV]
    if key_file is not None:
        where = f"the link key file {str(Path(key_file))!r}"
        return check_key(_from_hex(_read_private(Path(key_file), where), where), where)
    if environ.get(KEY_ENV):
        return check_key(_from_hex(environ[KEY_ENV], f"${KEY_ENV}"), f"${KEY_ENV}")
    raise LinkKeyError(
        f"no key for the robot link: looked for a key_file argument, ${KEY_FILE_ENV} and ${KEY_ENV} "
        "(see README: 'The real robot: the hardware backend')"
    )


def load_pose_key(
    link_key: bytes, pose_key_file: str | os.PathLike | None = None, environ: dict[str, str] | None = None
) -> bytes:
    """The key of the motion-capture link: from ``pose_key_file``, else the file named by ``$MINITAUR_POSE_KEY_FILE``,
    else ``link_key`` (the robot's). A key of its own keeps the motion-capture host, often another machine, from
    commanding the robot: it holds that key only. The file is checked as :func:`load_key` checks the link's.

    :raises LinkKeyError: a key file that is unreadable, exposed or shorter than 32 bytes
    """
    environ = os.environ if environ is None else environ
    if pose_key_file is None and environ.get(POSE_KEY_FILE_ENV):
        pose_key_file = environ[POSE_KEY_FILE_ENV]
    if pose_key_file is None:
        return check_key(link_key)
    where = f"the motion-capture key file {str(Path(pose_key_file))!r}"
    return check_key(_from_hex(_read_private(Path(pose_key_file), where), where), where)


def _read_private(path: Path, where: str) -> str:
    """The text of ``path``, checked on the descriptor it is read from (no window between check and read in which
    the file could be swapped), and refused if it is a link, not a regular file, another user's or exposed."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as error:
        hint = " (a symbolic link is refused: name the file itself)" if path.is_symlink() else ""
        raise LinkKeyError(f"cannot read {where}: {error}{hint}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise LinkKeyError(f"{where} is not a regular file")
        if info.st_uid != os.geteuid():
            raise LinkKeyError(f"{where} belongs to user {info.st_uid}, not to this user ({os.geteuid()})")
        if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            mode = info.st_mode & 0o777
            raise LinkKeyError(f"{where} is readable by others (mode {mode:o}): chmod 600 it")
        with os.fdopen(os.dup(fd), "rb") as file:  # the checked file, not whatever the name points to now
            return file.read().decode()
    except (OSError, UnicodeDecodeError) as error:
        raise LinkKeyError(f"cannot read {where}: {error}") from None
    finally:
        os.close(fd)


def _from_hex(text: str, where: str) -> bytes:
    try:
        return bytes.fromhex("".join(text.split()))
    except ValueError:
        raise LinkKeyError(f"{where} must hold the key as hex digits") from None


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


Body = Command | State | Pose | int | None


@dataclass(frozen=True)
class Message:
    """An accepted message: its type, session, sequence number, sender timestamp and body (the nonce for HELLO
    and WELCOME, ``None`` for ESTOP, SUBSCRIBE and CLEAR_ESTOP)."""

    type: MessageType
    session: int
    sequence: int
    timestamp: float
    body: Body


def _values(body: Body) -> tuple:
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
    if isinstance(body, int):
        return (body,)
    return ()


def _tag(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()


def encode(key: bytes, kind: MessageType, session: int, sequence: int, timestamp: float, body: Body = None) -> bytes:
    """One datagram, tagged under ``key``. Encoding checks nothing beyond what ``struct`` does: the receivers are
    the gate."""
    payload = PAYLOADS[kind].pack(*_values(body))
    signed = HEADER.pack(MAGIC, VERSION, int(kind), len(payload), session, sequence, timestamp) + payload
    return signed + _tag(key, signed)


def decode(key: bytes, data: bytes) -> Message:
    """Parse, authenticate and check one datagram without session state (see :class:`SessionServer`,
    :class:`SessionClient`).

    :raises ProtocolError: for any message that must not be acted on, and for nothing else
    """
    if len(data) < HEADER.size + TAG_SIZE:
        raise ProtocolError("truncated", f"{len(data)} bytes")
    if len(data) > _LONGEST:
        raise ProtocolError("bad_length", f"{len(data)} bytes")
    magic, version, kind, length, session, sequence, timestamp = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("bad_magic", repr(magic))
    if version != VERSION:
        raise ProtocolError("bad_version", f"version {version}, this side speaks {VERSION}")
    try:
        kind = MessageType(kind)
    except ValueError:
        raise ProtocolError("unknown_type", str(kind)) from None
    payload = PAYLOADS[kind]
    if length != payload.size or len(data) != HEADER.size + payload.size + TAG_SIZE:
        raise ProtocolError("bad_length", f"{len(data)} bytes for a {kind.name}")
    signed = data[: HEADER.size + payload.size]
    if not hmac.compare_digest(data[len(signed) :], _tag(key, signed)):
        raise ProtocolError("bad_tag")
    if not math.isfinite(timestamp):
        raise ProtocolError("non_finite", "timestamp")
    values = payload.unpack_from(data, HEADER.size)
    if kind in (MessageType.COMMAND, MessageType.STATE, MessageType.POSE):
        floats = np.array(values[:-2] if kind == MessageType.STATE else values, dtype=np.float64)
        if not np.all(np.isfinite(floats)):
            raise ProtocolError("non_finite", kind.name)
    return Message(kind, session, sequence, timestamp, _body(kind, values))


def _body(kind: MessageType, values: tuple) -> Body:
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
    if kind in (MessageType.HELLO, MessageType.WELCOME):
        return int(values[0])
    return None


def _newer(sequence: int, last: int) -> None:
    """Refuse a sequence number that is not newer than the last one accepted (a replay, or a reordered datagram)."""
    if sequence <= last:
        raise ProtocolError("stale_sequence", f"{sequence} after {last}")


class _Receiver:
    def __init__(self, key: bytes, accept: tuple[MessageType, ...]) -> None:
        self.key = check_key(key)
        self.accept = frozenset(accept)
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.session: int | None = None
        self._sequence = itertools.count(1)

    def _decode(self, data: bytes) -> Message:
        message = decode(self.key, data)
        if message.type not in self.accept:
            raise ProtocolError("unexpected_type", message.type.name)
        return message

    def _encode(self, kind: MessageType, session: int, body: Body, now: float) -> bytes:
        return encode(self.key, kind, session, next(self._sequence), now, body)

    def encode(self, kind: MessageType, body: Body, now: float) -> bytes | None:
        """A message in the current session: the bound one (robot side), the one opened (workstation side);
        ``None`` while there is none."""
        return None if self.session is None else self._encode(kind, self.session, body, now)


#: Bits of a session id that count the offers of a boot (the rest: the offer's HMAC).
_COUNT_BITS = 32
_MAC_MASK = (1 << (64 - _COUNT_BITS)) - 1


class SessionServer(_Receiver):
    """The robot's (or the motion-capture source's) gate: answers ``HELLO``, binds one controller, counts refusals.

    Offers are not stored: a session id is ``count << 32 | mac``, ``count`` the number of offers made so far
    (this boot) and ``mac`` 32 bits of HMAC-SHA256, under a secret drawn at the start, of ``count`` and the
    address the offer went to; the robot recomputes it when a message comes in the session. Binding spends the
    offer and every older one (a replay of any of them is ``wrong_session``); so nothing that arrives, however
    many ``HELLO`` it answers, can push out the controller's offer.

    :param key: the shared key
    :param accept: the message types acted on besides ``HELLO`` and ``BYE``
    :param idle_s: a bound session silent for longer than this (the watchdog plus a grace) may be replaced by
        another controller's
    :param unbound: types accepted from an offered session without binding it (``ESTOP``: anyone who holds the
        key may stop the robot, none may take it over while its controller is active)
    :param bound_only: types accepted only in the bound session, from the bound controller: they never bind one
        (``CLEAR_ESTOP``: only the controller that holds the robot releases its stop)
    :param max_unbound: offers whose unbound messages' sequences are remembered (the oldest is forgotten first)
    """

    def __init__(
        self,
        key: bytes,
        accept: tuple[MessageType, ...],
        idle_s: float,
        unbound: tuple[MessageType, ...] = (),
        bound_only: tuple[MessageType, ...] = (),
        max_unbound: int = MAX_UNBOUND,
    ) -> None:
        super().__init__(key, (*accept, MessageType.HELLO, MessageType.BYE))
        if not idle_s > 0:
            raise ValueError(f"idle_s must be positive, got {idle_s!r}")
        if not (isinstance(max_unbound, int) and max_unbound >= 1):
            raise ValueError(f"max_unbound must be a positive integer, got {max_unbound!r}")
        self.idle_s, self.max_unbound = float(idle_s), max_unbound
        self.unbound, self.bound_only = frozenset(unbound), frozenset(bound_only)
        self.client: tuple[str, int] | None = None  # the bound controller's address
        self.welcomes = 0  # offers made (one per authenticated HELLO): what the robot sent in answer
        self._last_sequence = 0
        self._last_heard = -math.inf
        self._secret = secrets.token_bytes(32)  # of this boot: no offer of an earlier one verifies
        self._count = 0  # offers made under this secret
        self._spent = 0  # the count of the newest session bound: it and every older offer are spent
        self._unbound_sequences: OrderedDict[int, int] = OrderedDict()  # offer -> last sequence of an unbound message

    def active(self, now: float) -> bool:
        """Whether a controller is bound and was heard from within ``idle_s``."""
        return self.session is not None and now - self._last_heard <= self.idle_s

    def _mac(self, count: int, address: tuple[str, int]) -> int:
        data = count.to_bytes(8, "little") + f"{address[0]}:{address[1]}".encode()
        return int.from_bytes(_tag(self._secret, data)[:8], "little") & _MAC_MASK

    def _offer_count(self, session: int, sender: tuple[str, int]) -> int:
        """The count of ``session`` if it is an offer of this boot to ``sender``, not spent; else ``ProtocolError``."""
        count = session >> (64 - _COUNT_BITS)
        if not 0 < count <= self._count or not hmac.compare_digest(
            (session & _MAC_MASK).to_bytes(8, "little"), self._mac(count, sender).to_bytes(8, "little")
        ):
            raise ProtocolError("wrong_session", f"{session:#x} was not offered to {sender} in this boot")
        if count <= self._spent:
            raise ProtocolError("wrong_session", f"{session:#x} is spent: a newer session was bound")
        return count

    def check(self, data: bytes, sender: tuple[str, int], now: float) -> Message | None:
        """The message, or ``None`` (counted in :attr:`rejected` by reason) if it must not be acted on. An
        accepted ``HELLO`` is to be answered with :meth:`welcome`; an accepted ``BYE`` has released the robot."""
        try:
            message = self._decode(data)
            if message.type != MessageType.HELLO:
                self._admit(message, sender, now)
        except ProtocolError as error:
            self.rejected[error.reason] += 1
            return None
        self.accepted += 1
        return message

    def _admit(self, message: Message, sender: tuple[str, int], now: float) -> None:
        if self.session is not None and message.session == self.session:
            if sender != self.client:
                raise ProtocolError("not_controller", f"session of {self.client}, sent from {sender}")
            _newer(message.sequence, self._last_sequence)
            self._last_sequence, self._last_heard = message.sequence, now
            if message.type == MessageType.BYE:  # the controller leaves: free at once (the session stays spent)
                self.session = self.client = None
            return
        count = self._offer_count(message.session, sender)
        if message.type in self.unbound:
            _newer(message.sequence, self._unbound_sequences.get(message.session, 0))
            self._unbound_sequences[message.session] = message.sequence
            self._unbound_sequences.move_to_end(message.session)
            while len(self._unbound_sequences) > self.max_unbound:
                self._unbound_sequences.popitem(last=False)
        elif message.type == MessageType.BYE:
            raise ProtocolError("wrong_session", "a BYE of a session that is not bound")
        elif self.active(now) and sender != self.client:
            raise ProtocolError("not_controller", f"{self.client} holds the session")
        elif message.type in self.bound_only:
            raise ProtocolError("not_controller", f"a {message.type.name} binds no session: only the bound controller's")
        else:  # free, idle, or the controller itself starting over: bind, and spend this offer and every older one
            self.session, self.client, self._spent = message.session, sender, count
            self._last_sequence, self._last_heard = message.sequence, now
            for session in [session for session in self._unbound_sequences if session >> (64 - _COUNT_BITS) <= count]:
                del self._unbound_sequences[session]

    def welcome(self, hello: Message, sender: tuple[str, int], now: float) -> bytes:
        """The answer to an accepted ``HELLO``: a ``WELCOME`` offering a session to ``sender`` (nothing is stored
        but the count of offers)."""
        if self._count == (1 << _COUNT_BITS) - 1:  # 4 billion offers: a new secret spends every offer at once
            self._secret, self._count, self._spent = secrets.token_bytes(32), 0, 0
            self._unbound_sequences.clear()
        self._count += 1
        self.welcomes += 1
        session = self._count << (64 - _COUNT_BITS) | self._mac(self._count, sender)
        return self._encode(MessageType.WELCOME, session, hello.body, now)


class SessionClient(_Receiver):
    """The workstation's gate for one peer (the robot, or the motion capture): opens sessions, checks what comes.

    :param key: the shared key
    :param accept: the message types acted on besides ``WELCOME``
    """

    def __init__(self, key: bytes, accept: tuple[MessageType, ...]) -> None:
        super().__init__(key, (*accept, MessageType.WELCOME))
        self.last_heard = -math.inf  # when a message was last accepted
        self.last_hello = -math.inf
        self.welcomed = 0  # WELCOMEs accepted: the peer holds the key and answered
        self._last_sequence = 0
        self._nonces: deque[int] = deque(maxlen=MAX_NONCES)

    def needs_hello(self, now: float) -> bool:
        """Whether to open a (new) session: none yet, or nothing accepted for :data:`REHELLO_S` (the peer may
        have restarted), and no ``HELLO`` within :data:`HELLO_INTERVAL_S`."""
        return (self.session is None or now - self.last_heard > REHELLO_S) and now - self.last_hello >= HELLO_INTERVAL_S

    def hello(self, now: float) -> bytes:
        """A ``HELLO`` with a fresh nonce (the current session stays in use until a ``WELCOME`` answers it)."""
        nonce = secrets.randbits(64)
        self._nonces.append(nonce)
        self.last_hello = now
        return self._encode(MessageType.HELLO, 0, nonce, now)

    def check(self, data: bytes, now: float) -> Message | None:
        """The message, or ``None`` (counted in :attr:`rejected` by reason) if it must not be acted on. An
        accepted ``WELCOME`` makes its session the current one."""
        try:
            message = self._decode(data)
            if message.type == MessageType.WELCOME:
                if message.body not in self._nonces:
                    raise ProtocolError("unsolicited", "a WELCOME answering no HELLO of ours")
                self._nonces.clear()  # one answer opens the session; later ones are late answers
                self.session, self._last_sequence = message.session, message.sequence
                self.welcomed += 1
            elif self.session is None or message.session != self.session:
                raise ProtocolError("wrong_session", f"{message.session:#x}")
            else:
                _newer(message.sequence, self._last_sequence)
                self._last_sequence = message.sequence
        except ProtocolError as error:
            self.rejected[error.reason] += 1
            return None
        self.last_heard = now
        self.accepted += 1
        return message
