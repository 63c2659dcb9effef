"""The link's protocol without a network: the decoder's guarantees (property-based), the sessions, the key."""

from __future__ import annotations

import os
import secrets
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minitaur_env.hardware.protocol import (
    HEADER,
    KEY_ENV,
    KEY_FILE_ENV,
    MAX_KD,
    MAX_KP,
    MAX_NONCES,
    MAX_UNBOUND,
    PAYLOADS,
    REHELLO_S,
    REJECT_REASONS,
    TAG_SIZE,
    Command,
    LinkKeyError,
    MessageType,
    Pose,
    ProtocolError,
    SessionClient,
    SessionServer,
    State,
    Status,
    decode,
    encode,
    load_key,
)

KEY = secrets.token_bytes(32)
STAND = np.full(8, np.pi / 2)
CONTROLLER, OTHER = ("10.0.0.1", 5000), ("10.0.0.9", 5000)
ROBOT_TYPES = (MessageType.COMMAND, MessageType.ESTOP, MessageType.CLEAR_ESTOP, MessageType.SUBSCRIBE)


# --- The decoder: no wrong accept, no exception but ProtocolError (hypothesis) ----------------------------------------

finite = st.floats(-1.0, 1.0, allow_nan=False, width=32)
u64 = st.integers(0, 2**64 - 1)
bodies = st.one_of(
    st.tuples(
        st.just(MessageType.COMMAND),
        st.builds(
            lambda t, kp, kd: Command(STAND + np.array(t), kp, kd),
            st.lists(finite, min_size=8, max_size=8),
            st.floats(0, MAX_KP, width=32),
            st.floats(0, MAX_KD, width=32),
        ),
    ),
    st.tuples(
        st.just(MessageType.STATE),
        st.builds(
            lambda a, v, imu, status, seq: State(np.array(a), np.array(v), *imu, Status(status), seq),
            st.lists(finite, min_size=8, max_size=8),
            st.lists(finite, min_size=8, max_size=8),
            st.lists(finite, min_size=4, max_size=4),
            st.integers(0, 3),
            u64,
        ),
    ),
    st.tuples(st.just(MessageType.POSE), st.builds(Pose, finite, finite, finite, finite)),
    st.tuples(st.sampled_from([MessageType.HELLO, MessageType.WELCOME]), u64),
    st.tuples(st.sampled_from([MessageType.ESTOP, MessageType.SUBSCRIBE, MessageType.CLEAR_ESTOP]), st.none()),
)
authentic = st.builds(
    lambda kind_body, session, sequence, timestamp: encode(KEY, kind_body[0], session, sequence, timestamp, kind_body[1]),
    bodies,
    u64,
    u64,
    st.floats(0, 1e9),
)


def rejection(data: bytes, key: bytes = KEY) -> str:
    """The reason ``decode`` refuses ``data``; any other outcome (an accept, another exception) fails the test."""
    with pytest.raises(ProtocolError) as rejected:
        decode(key, data)
    assert rejected.value.reason in REJECT_REASONS
    return rejected.value.reason


@given(authentic)
def test_an_authentic_datagram_is_accepted_as_sent(data):
    message = decode(KEY, data)
    assert data == encode(KEY, message.type, message.session, message.sequence, message.timestamp, message.body)


@given(authentic, st.data())
def test_any_changed_bit_of_an_authentic_datagram_is_refused(data, draw):
    bit = draw.draw(st.integers(0, 8 * len(data) - 1))
    mutated = bytearray(data)
    mutated[bit // 8] ^= 1 << (bit % 8)
    rejection(bytes(mutated))


@given(authentic, st.data())
def test_an_authentic_datagram_cut_short_extended_or_spliced_is_refused(data, draw):
    cut = draw.draw(st.integers(0, len(data) - 1))
    rejection(data[:cut])
    rejection(data + draw.draw(st.binary(min_size=1, max_size=64)))
    start = draw.draw(st.integers(0, len(data) - 1))
    replacement = draw.draw(st.binary(min_size=1, max_size=16))
    spliced = data[:start] + replacement + data[start + len(replacement) :]
    if spliced != data:
        rejection(spliced)


@given(authentic)
def test_a_datagram_under_another_key_is_refused(data):
    assert rejection(data, secrets.token_bytes(32)) == "bad_tag"


@given(st.binary(max_size=200))
@settings(max_examples=300)
def test_random_bytes_are_refused(data):
    rejection(data)


@given(st.sampled_from(list(MessageType)), st.binary(min_size=0, max_size=128), u64, u64)
def test_a_well_formed_header_with_random_payload_and_tag_is_refused(kind, rest, session, sequence):
    payload = PAYLOADS[kind].size
    header = HEADER.pack(b"MNTR", 2, int(kind), payload, session, sequence, 0.0)
    rejection(header + rest[: payload + TAG_SIZE].ljust(payload + TAG_SIZE, b"\0"))


@given(st.lists(st.one_of(authentic, st.binary(max_size=120)), max_size=20))
def test_the_gates_never_raise_and_count_every_datagram(datagrams):
    server = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.0)
    client = SessionClient(KEY, accept=(MessageType.STATE,))
    for data in datagrams:
        message = server.check(data, CONTROLLER, 0.0)
        if message is not None and message.type == MessageType.HELLO:
            server.welcome(message, CONTROLLER, 0.0)
        client.check(data, 0.0)
    assert server.accepted + server.rejected.total() == len(datagrams)
    assert client.accepted + client.rejected.total() == len(datagrams)
    assert set(server.rejected) | set(client.rejected) <= set(REJECT_REASONS)
    assert client.accepted == 0  # nothing it did not ask for: no WELCOME to a HELLO of its own, no session


# --- Sessions ----------------------------------------------------------------------------------------------------------


def handshake(server: SessionServer, client: SessionClient, address=CONTROLLER, now: float = 0.0) -> None:
    """HELLO, WELCOME, SUBSCRIBE: ``client`` holds a session of ``server`` (bound, if the server is free)."""
    hello = server.check(client.hello(now), address, now)
    assert client.check(server.welcome(hello, address, now), now).type == MessageType.WELCOME
    server.check(client.encode(MessageType.SUBSCRIBE, None, now), address, now)


def command(client: SessionClient, kp: float = 0.5, now: float = 0.0) -> bytes:
    return client.encode(MessageType.COMMAND, Command(STAND, kp, 0.005), now)


def test_a_session_binds_one_controller_and_streams_only_to_it():
    server, client = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1), SessionClient(KEY, accept=(MessageType.STATE,))
    assert client.encode(MessageType.COMMAND, None, 0.0) is None  # nothing goes out before a session
    assert server.encode(MessageType.STATE, None, 0.0) is None
    handshake(server, client)
    assert server.session == client.session and server.client == CONTROLLER and server.active(0.0)
    assert server.check(command(client), CONTROLLER, 0.01).body.kp == 0.5
    state = State(STAND, np.zeros(8), 0.0, 0.0, 0.0, 0.0, Status.OK, 3)
    assert client.check(server.encode(MessageType.STATE, state, 0.02), 0.02).body.command_sequence == 3
    assert server.rejected.total() == 0 and client.rejected.total() == 0


def test_replays_are_refused_from_anywhere_and_after_the_controller_left():
    server, client = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1), SessionClient(KEY, accept=(MessageType.STATE,))
    handshake(server, client)
    recorded = command(client, kp=5.0)
    assert server.check(recorded, CONTROLLER, 0.0) is not None
    assert server.check(recorded, CONTROLLER, 0.1) is None  # the same datagram again (a forged source address)
    assert server.check(recorded, OTHER, 0.1) is None  # from elsewhere
    assert server.check(recorded, OTHER, 100.0) is None  # long after the controller left: no one takes its session
    assert server.rejected == {"stale_sequence": 1, "not_controller": 2}
    old_welcome = server.welcome(server.check(client.hello(0.0), CONTROLLER, 0.0), CONTROLLER, 0.0)
    assert client.check(old_welcome, 0.0) is not None and client.check(old_welcome, 0.1) is None  # answered once
    assert client.rejected == {"unsolicited": 1}


def test_a_second_controller_is_refused_until_the_first_has_been_idle_past_the_grace():
    server = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1, unbound=(MessageType.ESTOP,))  # as the robot's
    first, second = (SessionClient(KEY, accept=(MessageType.STATE,)) for _ in range(2))
    handshake(server, first, CONTROLLER, now=0.0)
    handshake(server, second, OTHER, now=0.5)  # a key holder elsewhere: offered a session, not bound
    assert server.client == CONTROLLER and server.rejected == {"not_controller": 1}
    assert server.check(command(second, 5.0), OTHER, 1.0) is None
    assert server.check(command(first), CONTROLLER, 1.0) is not None  # the controller keeps working
    assert (
        server.check(second.encode(MessageType.ESTOP, None, 1.5), OTHER, 1.5).type == MessageType.ESTOP
    )  # any key holder may stop it
    assert server.check(second.encode(MessageType.CLEAR_ESTOP, None, 1.6), OTHER, 1.6) is None  # but not clear it
    assert server.check(command(second, 5.0), OTHER, 2.2) is not None  # the first has been silent for 1.2 s > 1.1 s
    assert server.client == OTHER and server.check(command(first), CONTROLLER, 2.3) is None
    assert server.rejected == {"not_controller": 3, "wrong_session": 1}  # the first one's session is gone


def test_a_restarted_robot_refuses_the_old_session_and_is_reached_by_the_next_hello():
    before = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1)
    client = SessionClient(KEY, accept=(MessageType.STATE,))
    handshake(before, client)
    old_command = command(client)
    old_state = before.encode(MessageType.STATE, State(STAND, np.zeros(8), 0, 0, 0, 0, Status.OK, 1), 0.0)
    after = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1)  # the robot restarted: it remembers nothing
    assert after.check(old_command, CONTROLLER, 0.1) is None and after.rejected == {"wrong_session": 1}
    assert not client.needs_hello(0.1) and client.needs_hello(REHELLO_S + 0.01)  # quiet for REHELLO_S: a new session
    handshake(after, client, now=0.3)
    assert after.check(command(client, now=0.31), CONTROLLER, 0.31) is not None  # no lockout
    assert client.check(old_state, 0.32) is None and client.rejected == {"wrong_session": 1}  # the old boot's replays


def test_sequences_of_64_bits_lock_no_one_out():
    server, client = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1), SessionClient(KEY, accept=(MessageType.STATE,))
    handshake(server, client)
    high = encode(KEY, MessageType.SUBSCRIBE, client.session, 2**64 - 1, 0.0)  # (only a key holder can send it)
    assert server.check(high, CONTROLLER, 0.0) is not None
    assert server.check(command(client), CONTROLLER, 0.1) is None  # that session is spent ...
    handshake(server, client, now=0.2)  # ... and the next HELLO opens a fresh one, at once (same controller)
    assert server.check(command(client, now=0.2), CONTROLLER, 0.2) is not None


def test_the_memory_of_each_side_is_bounded():
    server = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1, unbound=(MessageType.ESTOP,))
    client = SessionClient(KEY, accept=(MessageType.STATE,))
    for n in range(100):  # replayed (or real) HELLOs from many addresses: nothing is stored per offer
        address = (f"10.0.{n // 256}.{n % 256}", 4000 + n)
        server.welcome(server.check(client.hello(0.0), address, 0.0), address, 0.0)
    assert server.welcomes == 100 and not server._unbound_sequences and len(client._nonces) == MAX_NONCES
    for n in range(3 * MAX_UNBOUND):  # key holders' e-stops in offers of their own: a bounded memory of them
        holder = SessionClient(KEY, accept=(MessageType.STATE,))
        address = ("10.0.1.1", 6000 + n)
        holder.check(server.welcome(server.check(holder.hello(0.0), address, 0.0), address, 0.0), 0.0)
        assert server.check(holder.encode(MessageType.ESTOP, None, 0.0), address, 0.0) is not None
    assert len(server._unbound_sequences) == MAX_UNBOUND


def test_replayed_hellos_cannot_push_out_the_controllers_offer():
    server = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1)
    controller = SessionClient(KEY, accept=(MessageType.STATE,))
    recorded = [controller.hello(0.0) for _ in range(3)]  # HELLOs an attacker recorded off the wire
    hello = controller.hello(0.0)
    welcome = server.welcome(server.check(hello, CONTROLLER, 0.0), CONTROLLER, 0.0)
    answers = []
    for n in range(100):  # no key needed: replayed copies, from the controller's address and from others
        address = CONTROLLER if n % 2 else (f"10.0.2.{n}", 7000 + n)
        replayed = server.check((recorded + [hello])[n % 4], address, 0.01)
        answers.append(server.welcome(replayed, address, 0.01))
    assert controller.check(welcome, 0.02).type == MessageType.WELCOME
    assert server.check(controller.encode(MessageType.SUBSCRIBE, None, 0.02), CONTROLLER, 0.02) is not None
    assert server.session == controller.session and server.client == CONTROLLER  # bound: the offer held
    assert server.check(command(controller), CONTROLLER, 0.03) is not None and server.rejected.total() == 0
    # What the replays cost: one WELCOME each, no larger than the HELLO, to the address it claimed (no amplification).
    assert server.welcomes == 101 and {len(answer) for answer in answers} == {len(hello)}
    # The controller takes none of those answers for its session: it holds no nonce of theirs any more.
    assert all(controller.check(answer, 0.04) is None for answer in answers)
    assert controller.session == server.session and controller.rejected == {"unsolicited": 100}


def test_binding_spends_every_older_offer_and_an_offer_is_for_its_address_only():
    server = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1)
    client = SessionClient(KEY, accept=(MessageType.STATE,))
    handshake(server, client)
    first = client.session
    old = command(client)
    handshake(server, client, now=0.1)  # the controller starts over: the new session spends the old one
    assert server.session == client.session != first
    assert server.check(old, CONTROLLER, 0.2) is None and server.rejected == {"wrong_session": 1}
    other = SessionClient(KEY, accept=(MessageType.STATE,))
    offered = server.welcome(server.check(other.hello(0.3), OTHER, 0.3), OTHER, 0.3)
    assert other.check(offered, 0.3) is not None
    subscribe = other.encode(MessageType.SUBSCRIBE, None, 5.0)
    assert server.check(subscribe, CONTROLLER, 5.0) is None  # offered to OTHER, not to whoever sends it
    assert server.rejected == {"wrong_session": 2} and server.session == client.session


def test_a_clear_estop_binds_no_session():
    server = SessionServer(
        KEY, accept=ROBOT_TYPES, idle_s=1.1, unbound=(MessageType.ESTOP,), bound_only=(MessageType.CLEAR_ESTOP,)
    )
    client = SessionClient(KEY, accept=(MessageType.STATE,))
    client.check(server.welcome(server.check(client.hello(0.0), CONTROLLER, 0.0), CONTROLLER, 0.0), 0.0)
    assert server.check(client.encode(MessageType.CLEAR_ESTOP, None, 0.1), CONTROLLER, 0.1) is None
    assert server.session is None and server.rejected == {"not_controller": 1}  # free robot, offered session: refused
    server.check(client.encode(MessageType.SUBSCRIBE, None, 0.2), CONTROLLER, 0.2)  # bound now
    assert server.check(client.encode(MessageType.CLEAR_ESTOP, None, 0.3), CONTROLLER, 0.3).type == MessageType.CLEAR_ESTOP


def test_a_bye_releases_the_robot_at_once_and_cannot_be_replayed():
    server = SessionServer(KEY, accept=ROBOT_TYPES, idle_s=1.1)
    first, second = (SessionClient(KEY, accept=(MessageType.STATE,)) for _ in range(2))
    handshake(server, first, CONTROLLER, now=0.0)
    recorded = [command(first, now=0.1), first.encode(MessageType.BYE, None, 0.2)]
    assert server.check(recorded[0], CONTROLLER, 0.1) is not None
    assert server.check(recorded[1], CONTROLLER, 0.2).type == MessageType.BYE and server.session is None
    handshake(server, second, OTHER, now=0.3)  # another controller, long before the watchdog plus grace
    assert server.client == OTHER and server.session == second.session
    for datagram in recorded:  # the first one's session is spent: its recordings do nothing
        assert server.check(datagram, CONTROLLER, 0.4) is None
    assert server.rejected == {"wrong_session": 2} and server.client == OTHER
    assert server.check(first.encode(MessageType.BYE, None, 0.5), CONTROLLER, 0.5) is None  # nor can it release another's


# --- The key -----------------------------------------------------------------------------------------------------------


def key_file(tmp_path, text: str, mode: int = 0o600):
    path = tmp_path / "link.key"
    path.write_text(text)
    path.chmod(mode)
    return path


def test_the_key_comes_from_a_file_or_the_environment_and_never_from_a_default(tmp_path):
    key = secrets.token_bytes(32)
    path = key_file(tmp_path, key.hex() + "\n")
    assert load_key(path, environ={}) == key
    assert load_key(environ={KEY_FILE_ENV: str(path)}) == key
    assert load_key(environ={KEY_ENV: key.hex()}) == key
    assert load_key(path, environ={KEY_ENV: "00" * 32}) == key  # the argument first
    with pytest.raises(LinkKeyError, match=f"key_file argument, \\${KEY_FILE_ENV} and \\${KEY_ENV}"):
        load_key(environ={})


@pytest.mark.parametrize(
    ("text", "mode", "match"),
    [
        ("ab" * 31, 0o600, "has 31 bytes; the link needs at least 32"),
        ("not hex", 0o600, "hex digits"),
        ("ab" * 32, 0o644, "readable by others"),
    ],
)
def test_a_short_malformed_or_exposed_key_file_is_refused_naming_it(tmp_path, text, mode, match):
    path = key_file(tmp_path, text, mode)
    with pytest.raises(LinkKeyError, match=match) as refused:
        load_key(path, environ={})
    assert str(path) in str(refused.value)
    with pytest.raises(LinkKeyError, match="cannot read"):
        load_key(tmp_path / "missing.key", environ={})
    with pytest.raises(LinkKeyError, match=f"\\${KEY_ENV} has 4 bytes"):
        load_key(environ={KEY_ENV: "abcdabcd"})


def test_a_key_file_is_checked_on_what_is_read_a_link_or_another_users_file_refused(tmp_path):
    key = secrets.token_bytes(32)
    path = key_file(tmp_path, key.hex())
    link = tmp_path / "via-link.key"
    link.symlink_to(path)
    with pytest.raises(LinkKeyError, match="symbolic link is refused") as refused:
        load_key(link, environ={})
    assert str(link) in str(refused.value)
    with pytest.raises(LinkKeyError, match="not a regular file"):
        load_key(tmp_path, environ={})  # a directory opens, and is refused on what was opened
    assert load_key(path, environ={}) == key
    if os.geteuid() == 0:  # root can give the file away: then it is another user's
        os.chown(path, 12345, -1)
        with pytest.raises(LinkKeyError, match="belongs to user 12345"):
            load_key(path, environ={})


def test_the_backend_and_the_emulator_refuse_to_start_without_a_key(monkeypatch):
    from minitaur_env.backends.hardware import HardwareBackend

    monkeypatch.delenv(KEY_FILE_ENV, raising=False)
    monkeypatch.delenv(KEY_ENV, raising=False)
    with pytest.raises(LinkKeyError, match="no key for the robot link"):
        HardwareBackend()
    with pytest.raises(LinkKeyError, match="has 4 bytes"):
        SessionServer(b"tiny", accept=ROBOT_TYPES, idle_s=1.0)


@pytest.mark.subprocess
def test_the_emulator_command_line_refuses_to_start_without_a_key():
    env = {name: value for name, value in os.environ.items() if name not in (KEY_FILE_ENV, KEY_ENV)}
    done = subprocess.run(
        [sys.executable, "-m", "minitaur_env.emulator", "--robot-port", "0", "--pose-port", "0"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "no key for the robot link" in done.stderr


def test_the_motion_capture_key_is_its_own_file_or_else_the_links(tmp_path):
    from minitaur_env.hardware.protocol import POSE_KEY_FILE_ENV, load_pose_key

    link, own = secrets.token_bytes(32), secrets.token_bytes(32)
    path = key_file(tmp_path, own.hex())
    assert load_pose_key(link, environ={}) == link
    assert load_pose_key(link, path, environ={}) == own
    assert load_pose_key(link, environ={POSE_KEY_FILE_ENV: str(path)}) == own
    path.chmod(0o640)
    with pytest.raises(LinkKeyError, match="motion-capture key file .* readable by others"):
        load_pose_key(link, path, environ={})
