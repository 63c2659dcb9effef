"""The hardware path over loopback: the wire protocol, the backend's control loop, and the emulated robot."""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
import select
import socket
import subprocess
import sys
import threading
import time
from multiprocessing import shared_memory
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import pytest

import minitaur_env  # noqa: F401
from minitaur_env.backends.hardware import (
    MANUAL_RESET_REQUEST,
    HardwareBackend,
    LinkLost,
    local_address_toward,
    manual_reset_pose,
)
from minitaur_env.hardware.emulator import NetworkFaults, RobotEmulator
from minitaur_env.hardware.link import PhaseLock, SeqLockBlock
from minitaur_env.hardware.protocol import (
    KEY_ENV,
    KEY_FILE_ENV,
    TAG_SIZE,
    Command,
    MessageType,
    Pose,
    ProtocolError,
    SessionClient,
    SessionServer,
    State,
    Status,
    decode,
    encode,
)
from minitaur_env.robot import torso_tilt

STAND = np.full(8, np.pi / 2)
#: The key of the tests that need no emulator (each emulator test gets its own: the ``link_key`` fixture).
KEY = secrets.token_bytes(32)


@pytest.fixture(autouse=True)
def link_key(tmp_path, monkeypatch) -> bytes:
    """A fresh random key for each test, in a file (mode 600) named by ``$MINITAUR_LINK_KEY_FILE``: every emulator
    (thread or process) and backend the test makes holds it, and nothing else does."""
    key = secrets.token_bytes(32)
    path = tmp_path / "link.key"
    path.write_text(key.hex())
    path.chmod(0o600)
    monkeypatch.setenv(KEY_FILE_ENV, str(path))
    monkeypatch.delenv(KEY_ENV, raising=False)
    return key


def hardware_backend(emu, **kwargs) -> HardwareBackend:
    """A backend talking to ``emu`` (an emulator, or the addresses of one in its own process)."""
    return HardwareBackend(robot_address=emu.robot_address, pose_address=emu.pose_address, **kwargs)


class EmulatorAddresses(NamedTuple):
    robot_address: tuple[str, int]
    pose_address: tuple[str, int]


@pytest.fixture
def emulator_process():
    """``python -m minitaur_env.emulator`` in its own process, as a robot would be: its robot and pose addresses
    (the key: the test's, through ``$MINITAUR_LINK_KEY_FILE``)."""
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "minitaur_env.emulator",
            "--key-file",
            os.environ[KEY_FILE_ENV],
            "--robot-port",
            "0",
            "--pose-port",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    for line in process.stdout:
        found = re.findall(r"udp://([\d.]+):(\d+)", line)
        if len(found) == 2:
            break
    yield EmulatorAddresses(*[(host, int(port)) for host, port in found])
    process.terminate()
    process.wait(timeout=10)
    process.stdout.close()


@pytest.fixture
def emulator(link_key):
    """An emulated robot holding the test's key, factory style: ``emulator(faults=..., watchdog_s=...)``."""
    made = []

    def _make(**kwargs):
        kwargs.setdefault("key", link_key)
        made.append(RobotEmulator(**kwargs).start())
        return made[-1]

    yield _make
    for emu in made:
        emu.stop()


def wait_for(condition, timeout_s: float = 5.0) -> None:
    """Until ``condition()`` holds or ``timeout_s`` has passed (the assertion after it says which): on a loaded
    machine the emulator's thread and the control process take their time."""
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)


def only_late_answers(rejected) -> bool:
    """Whether the workstation refused nothing but late answers: ``wrong_session``, states of a session it has just
    left, still on their way (on a loaded machine the emulator's thread may be late past ``REHELLO_S``, and the
    control process then opens a new session), and ``unsolicited``, the robot's answer to an earlier of those
    ``HELLO``s arriving after the first answer opened the session. Any other refusal means something it should not
    have received."""
    return set(rejected) <= {"wrong_session", "unsolicited"}


def hardware_env(emu, **kwargs):
    """``MinitaurReal-v0`` on ``emu`` (the key: the test's, through ``$MINITAUR_LINK_KEY_FILE``); ``operator`` and
    ``connect_timeout_s`` go to the backend."""
    options = dict(robot_address=emu.robot_address, pose_address=emu.pose_address, operator=kwargs.pop("operator", None))
    if "connect_timeout_s" in kwargs:
        options["connect_timeout_s"] = kwargs.pop("connect_timeout_s")
    return gym.make("MinitaurReal-v0", backend="hardware", backend_options=options, **kwargs)


class Peer:
    """A workstation of the test's own on loopback: a socket and a :class:`SessionClient` for one port of the
    robot. With the right key it is a second controller; with another, an outsider."""

    def __init__(self, key: bytes, address: tuple[str, int]) -> None:
        self.address, self.client = address, SessionClient(key, accept=(MessageType.STATE, MessageType.POSE))
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(0.01)

    def send(self, kind: MessageType, body=None) -> None:
        now = time.monotonic()
        data = self.client.hello(now) if kind == MessageType.HELLO else self.client.encode(kind, body, now)
        assert data is not None, "no session: connect() first"
        self.socket.sendto(data, self.address)

    def raw(self, data: bytes) -> None:
        self.socket.sendto(data, self.address)

    def receive(self, timeout_s: float = 0.2) -> int:
        """Take in what comes for ``timeout_s``; the number of messages accepted."""
        before, deadline = self.client.accepted, time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, _ = self.socket.recvfrom(2048)
            except socket.timeout:
                continue
            self.client.check(data, time.monotonic())
        return self.client.accepted - before

    def connect(self, timeout_s: float = 5.0) -> None:
        """HELLO until a WELCOME opens a session."""
        deadline = time.monotonic() + timeout_s
        while self.client.session is None and time.monotonic() < deadline:
            self.send(MessageType.HELLO)
            self.receive(0.1)
        assert self.client.session is not None, "no WELCOME"

    def close(self) -> None:
        self.socket.close()


def _retagged(data: bytes, key: bytes = KEY) -> bytes:
    """``data`` with its tag made valid again under ``key`` (an insider's malformed message)."""
    return data[:-TAG_SIZE] + hmac.new(key, data[:-TAG_SIZE], hashlib.sha256).digest()


# --- Protocol ---------------------------------------------------------------------------------------------------------


def test_every_message_type_survives_the_wire():
    state = State(np.arange(8.0), -np.arange(8.0), 0.1, -0.2, 1.5, -2.5, Status.WATCHDOG, 2**40 + 1)
    for kind, body in [
        (MessageType.COMMAND, Command(STAND, 0.5, 0.005)),
        (MessageType.STATE, state),
        (MessageType.POSE, Pose(1.0, -2.0, 0.15, 3.0)),
        (MessageType.ESTOP, None),
        (MessageType.HELLO, 2**63 + 5),
        (MessageType.CLEAR_ESTOP, None),
    ]:
        message = decode(KEY, encode(KEY, kind, 2**64 - 1, 2**64 - 2, 12.5, body))
        assert (message.type, message.session, message.sequence, message.timestamp) == (kind, 2**64 - 1, 2**64 - 2, 12.5)
        if isinstance(body, int):
            assert message.body == body
        elif body is not None:
            for field, value in vars(body).items():
                np.testing.assert_allclose(getattr(message.body, field), value, rtol=1e-6)


def _command(targets=STAND, kp=0.5, timestamp=0.0) -> bytes:
    return encode(KEY, MessageType.COMMAND, 7, 1, timestamp, Command(np.asarray(targets, dtype=float), kp, 0.0))


@pytest.mark.parametrize(
    ("reason", "datagram"),
    [
        ("truncated", _command()[:10]),
        ("bad_length", _command()[:-5]),
        ("bad_length", _command() + b"\x00" * 100),
        ("bad_magic", _retagged(b"XXXX" + _command()[4:])),
        ("bad_version", _retagged(_command()[:4] + b"\x01" + _command()[5:])),
        ("unknown_type", _retagged(_command()[:5] + b"\x63" + _command()[6:])),
        ("bad_tag", _command()[:-1] + bytes([_command()[-1] ^ 1])),
        ("bad_tag", encode(secrets.token_bytes(32), MessageType.COMMAND, 7, 1, 0.0, Command(STAND, 0.5, 0.0))),
        ("non_finite", _command(np.r_[STAND[:7], np.nan])),
        ("non_finite", _command(timestamp=float("inf"))),
        ("out_of_range", _command(np.r_[STAND[:7], 9.0])),
        ("out_of_range", _command(kp=50.0)),
    ],
)
def test_malformed_messages_are_rejected_by_reason(reason, datagram):
    with pytest.raises(ProtocolError) as rejected:
        decode(KEY, datagram)
    assert rejected.value.reason == reason


def test_a_receiver_counts_what_it_does_not_act_on():
    server = SessionServer(KEY, accept=(MessageType.COMMAND,), idle_s=1.0)
    pose = encode(KEY, MessageType.POSE, 0, 1, 0.0, Pose(0.0, 0.0, 0.1, 0.0))
    assert server.check(pose, ("127.0.0.1", 1), 0.0) is None and server.check(_command()[:-1], ("127.0.0.1", 1), 0.0) is None
    assert server.rejected == {"unexpected_type": 1, "bad_length": 1} and server.accepted == 0


@pytest.mark.realtime
def test_the_emulated_robot_never_acts_on_a_bad_command(emulator, link_key):
    emu = emulator()
    controller = Peer(link_key, emu.robot_address)
    controller.connect()
    controller.send(MessageType.COMMAND, Command(STAND, 0.5, 0.005))
    wait_for(lambda: emu.commands.session is not None)  # the command bound the session
    good = controller.client.encode(MessageType.COMMAND, Command(STAND, 0.5, 0.005), 0.0)
    bad = [
        controller.client.encode(MessageType.COMMAND, Command(np.full(8, np.nan), 0.5, 0.005), 0.0),
        controller.client.encode(MessageType.COMMAND, Command(np.full(8, 7.0), 0.5, 0.005), 0.0),
        controller.client.encode(MessageType.COMMAND, Command(np.zeros(8), 5.0, 0.005), 0.0)[:-3],
        encode(
            secrets.token_bytes(32), MessageType.COMMAND, controller.client.session, 10**6, 0.0, Command(np.zeros(8), 5.0, 0.0)
        ),
    ]
    accepted = emu.commands.accepted
    controller.raw(good)
    wait_for(lambda: emu.commands.accepted == accepted + 1)
    for datagram in [*bad, good]:  # good again: a replay
        controller.raw(datagram)
    wait_for(lambda: emu.commands.rejected.total() == len(bad) + 1)  # the emulator's thread takes them in at its pace
    controller.close()
    assert emu.commands.accepted == accepted + 1
    assert emu.commands.rejected == {"non_finite": 1, "out_of_range": 1, "bad_length": 1, "bad_tag": 1, "stale_sequence": 1}
    np.testing.assert_allclose(emu.robot.motor_targets, STAND, rtol=1e-6)  # the good command, sent as f32


# --- Backend against the emulator -----------------------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.subprocess
def test_episodes_through_the_hardware_backend_match_the_sim(emulator_process):
    """The same commands through the network and in the simulator directly: the readings agree."""
    swing = [np.r_[np.full(4, 0.3 * np.sin(2 * np.pi * t / 50)), np.zeros(4)].astype(np.float32) for t in range(100)]
    options = emulator_process._asdict()
    envs = {
        "sim": gym.make("MinitaurReal-v0", episode_duration_s=2.0),
        "hardware": gym.make("MinitaurReal-v0", backend="hardware", backend_options=options, episode_duration_s=2.0),
    }
    readings = {}
    for name, env in envs.items():
        obs, _ = env.reset()
        frames, end = [], None
        for action in swing:
            obs, _, terminated, truncated, info = env.step(action)
            frames.append(obs[:12])  # the newest frame: 8 motor angles, roll, pitch, roll rate, pitch rate
            if terminated or truncated:
                end = info["truncation_reason"]
                break
        readings[name] = np.array(frames)
        assert end == "time_limit" and len(frames) == 100
        env.close()
    # The emulated robot lives in real time: when a command comes late, the robot held the last one for longer
    # than a period, which the simulator never does. The stated tolerance, once the first 10 steps (the
    # robot settling) are past: motor angles within 0.05 rad at the median and 0.12 rad at the 95th
    # percentile, roll and pitch within 0.05 rad at the 95th percentile.
    error = np.abs(readings["sim"] - readings["hardware"])[10:]
    assert np.median(error[:, :8]) < 0.05 and np.percentile(error[:, :8], 95) < 0.12
    assert np.percentile(error[:, 8:10], 95) < 0.05


@pytest.mark.realtime
def test_safe_sac_trains_through_the_hardware_backend(emulator):
    from sb3_safe import SafeSAC

    env = hardware_env(emulator(), episode_duration_s=1.0)
    model = SafeSAC("MlpPolicy", env, learning_starts=40, batch_size=16, gradient_steps=2, policy_kwargs=dict(net_arch=[16]))
    model.learn(120)
    assert model.num_timesteps == 120 and model.replay_buffer.size() == 120
    backend = env.unwrapped.backend
    assert backend.timing.ticks >= 120 and only_late_answers(backend.states.rejected)
    env.close()


@pytest.mark.realtime
def test_moderate_latency_jitter_and_loss_are_tolerated(emulator):
    emu = emulator(faults=NetworkFaults(latency_s=0.01, jitter_s=0.01, loss=0.05))
    env = hardware_env(emu, episode_duration_s=1.0)
    env.reset()
    for _ in range(50):
        _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
        if terminated or truncated:
            break
    assert info["truncation_reason"] == "time_limit"
    env.close()


@pytest.mark.parametrize(
    ("faults", "reasons"),
    [
        (NetworkFaults(latency_s=0.15), ("stale_state",)),  # a round trip over 0.3 s
        (NetworkFaults(disconnect_after_s=1.0), ("stale_state", "stale_pose")),
    ],
)
@pytest.mark.realtime
def test_beyond_the_tolerated_link_the_episode_ends_safely_with_the_reason(emulator, faults, reasons):
    emu = emulator(faults=faults)
    env = hardware_env(emu, episode_duration_s=10.0)  # timeouts 0.2 s
    env.reset()
    for steps in range(1, 200):
        _, reward, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
        if terminated or truncated:
            break
    assert truncated and not terminated and reward == 0.0
    assert info["truncation_reason"] in reasons and info["human_effort"]["link_losses"] == 1
    assert "safety" in info and "task" in info  # the learner's buffer and the callbacks still get what they need
    env.close()


def hold_the_interpreter(duration_s: float) -> float:
    """Run Python code for ``duration_s`` without letting another thread of this process run, as a learner's long
    call does; the longest the interpreter was held, as a thread that wanted to run all along saw it (s)."""
    seen = [time.monotonic()]
    gaps = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            now = time.monotonic()
            gaps.append(now - seen[-1])
            seen.append(now)
            time.sleep(0.001)

    watcher = threading.Thread(target=watch)
    watcher.start()
    while len(seen) < 3:  # the watcher runs: it asks for the interpreter every millisecond
        time.sleep(0.001)
    switch_interval = sys.getswitchinterval()
    # A thread asking for the interpreter gets it after the switch interval (5 ms): longer than the hold, never.
    sys.setswitchinterval(10 * duration_s)
    try:
        time.sleep(0.005)  # a request made under the old interval is served now, not during the hold
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:  # time.monotonic keeps the interpreter
            pass
    finally:
        sys.setswitchinterval(switch_interval)
    while seen[-1] < deadline:  # until the watcher has run again, and seen the gap
        time.sleep(0.001)
    stop.set()
    watcher.join()
    return max(gaps)


@pytest.mark.realtime
@pytest.mark.subprocess
def test_the_control_loop_keeps_its_period_while_the_env_process_holds_the_interpreter(emulator_process):
    backend = hardware_backend(emulator_process)
    backend.apply_motor_targets(STAND)
    backend.advance()
    backend.reset_timing()
    held = hold_the_interpreter(0.5)
    timing = backend.timing
    backend.close()
    assert held >= 0.5  # the precondition: no other thread of this process ran for that long
    assert timing.ticks >= 0.7 * held / backend.control_period_s - 2  # a control thread would have stood still


@pytest.mark.realtime
@pytest.mark.subprocess
def test_the_next_tick_is_due_after_the_answer_and_on_the_loops_schedule(emulator_process):
    backend = hardware_backend(emulator_process, answer_target_s=None)  # ticks on their own clock
    try:
        ticks = []
        for _ in range(3):
            backend.apply_motor_targets(STAND)
            backend.advance()
            answered = time.monotonic()
            ticks.append(backend.next_tick)
            assert ticks[-1] > answered - backend.control_period_s  # the tick after the one that sent the command
        periods = np.diff(ticks) / backend.control_period_s
        assert np.all(np.round(periods) >= 1) and np.allclose(periods, np.round(periods), atol=1e-6)  # a fixed schedule
    finally:
        backend.close()


def loop_with_robot(
    lock: PhaseLock | None,
    robot_phase_s: float,
    robot_work_s: float | np.ndarray,
    ticks: int = 300,
    robot_period_s: float = 0.02,
    transit_s: float = 0.0002,
) -> tuple[np.ndarray, np.ndarray]:
    """The answer delay of each command of a loop that ticks every 20 ms (moved by ``lock``; ``None``: its own clock)
    to a robot that starts its periods at ``robot_phase_s`` plus whole ``robot_period_s``, applies the latest command
    that reached it before a start, and answers ``robot_work_s`` after the start; each way takes ``transit_s``. A
    command that a later one overtook before the robot's start is never answered (nan). As in ``ControlLoop.run``,
    each answer that comes in before the next tick moves that tick, never to before the answer. ``robot_work_s``: one
    for all, or each command's. The delays, and the times of the ticks."""
    tick, times, delays, answers = 0.0, [], [], []  # answers: [arrival, delay, command] in the order they come
    for command, work in enumerate(np.broadcast_to(robot_work_s, ticks)):
        times.append(tick)
        arrival = tick + transit_s
        start = robot_phase_s + np.ceil((arrival - robot_phase_s) / robot_period_s) * robot_period_s
        delays.append(start + work + transit_s - tick)
        if answers and answers[-1][0] == start + work + transit_s:  # overtaken: the robot applies this one
            delays[answers.pop()[2]] = np.nan
        answers.append((start + work + transit_s, delays[-1], command))
        next_tick = tick + 0.02
        while answers and answers[0][0] <= next_tick:
            at, delay, _ = answers.pop(0)
            if lock is not None:
                next_tick = max(next_tick + lock.shift(delay), at)
        tick = next_tick
    return np.array(delays), np.array(times)


WRITER_MID_WRITE = """
import os, sys, time
import numpy as np
from multiprocessing import resource_tracker, shared_memory
memory = shared_memory.SharedMemory(name=sys.argv[1])
resource_tracker.unregister(memory._name, "shared_memory")  # the test's to unlink, not this process's tracker's
block = np.ndarray((4,), dtype=np.float64, buffer=memory.buf)
os.sched_setaffinity(0, {int(sys.argv[2])})
block[0] += 1  # odd: a write under way
block[1] = 1.0  # mid-write, on the reader's core, with 100 ms of its own CPU time to go before it finishes
started = time.process_time()
while time.process_time() - started < 0.1:
    pass
block[0] += 1
del block
memory.close()
"""


@pytest.mark.realtime
@pytest.mark.subprocess
def test_a_real_time_reader_sleeps_while_a_writer_it_preempted_finishes_its_write():
    # Two processes on one core, the reader at SCHED_FIFO as the control process is: a reader that spins while the
    # block is odd keeps the writer off the core until Linux's real-time throttling, about a second later.
    if not hasattr(os, "sched_setaffinity"):
        pytest.skip("needs Linux CPU affinity")
    core = min(os.sched_getaffinity(0))
    memory = shared_memory.SharedMemory(create=True, size=4 * 8)
    values = np.ndarray((4,), dtype=np.float64, buffer=memory.buf)
    values[:] = 0.0
    block = SeqLockBlock(values, {"payload": slice(2, 4)})
    affinity, policy = os.sched_getaffinity(0), os.sched_getscheduler(0)
    writer = None
    try:
        os.sched_setaffinity(0, {core})
        writer = subprocess.Popen([sys.executable, "-c", WRITER_MID_WRITE, memory.name, str(core)])  # an ordinary one
        while values[1] == 0.0 and writer.poll() is None:  # until it is mid-write (this one sleeps: it runs)
            time.sleep(0.001)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except PermissionError:
            pytest.skip("SCHED_FIFO needs root or CAP_SYS_NICE")
        cpu_started = time.process_time()
        block.snapshot()  # waits for the writer to finish
        reader_cpu_s = time.process_time() - cpu_started
    finally:
        os.sched_setscheduler(0, policy, os.sched_param(0))
        os.sched_setaffinity(0, affinity)
        if writer is not None:
            writer.wait(timeout=30)
        del values, block
        memory.close()
        memory.unlink()
    assert writer.returncode == 0
    assert reader_cpu_s < 0.05  # it slept while the writer worked its 0.1 s (a spinning reader burns it all, and more)


def answer_delays(*args, **kwargs) -> np.ndarray:
    """:func:`loop_with_robot`'s delays."""
    return loop_with_robot(*args, **kwargs)[0]


def test_a_robot_whose_work_grew_by_half_a_period_does_not_keep_the_ticks_stepping_back():
    work = np.where(np.arange(600) < 200, 0.002, 0.014)  # a loaded robot: 12 ms more from the 200th command on
    lock = PhaseLock(0.02, target_s=0.004)
    delays, times = loop_with_robot(lock, robot_phase_s=0.01, robot_work_s=work, ticks=600)
    assert lock.jumps >= 1
    assert np.mean(np.diff(times[-200:])) == pytest.approx(0.02, abs=1e-5)  # back at the control period
    assert np.all(np.isfinite(delays[-100:]))


@pytest.mark.parametrize("robot_work_s", [0.0015, 0.003])
def test_the_phase_lock_brings_the_answer_to_its_target_from_any_phase(robot_work_s):
    late = 0.02 - 0.005  # an answer after this leaves the policy less than the backend's decision time
    unlocked_late = 0
    for phase in np.linspace(0.0, 0.02, 41)[:-1]:
        unlocked = answer_delays(None, phase, robot_work_s)
        unlocked_late += unlocked[0] > late
        locked = answer_delays(PhaseLock(0.02, target_s=0.004, slew_s=0.0005), phase, robot_work_s)
        assert np.all(np.abs(locked[60:] - 0.004) <= 0.0005 + 1e-9), phase  # 20 ms of phase at 0.5 ms a tick
        assert np.all(np.abs(np.diff(locked[:60])) < 0.01), phase  # never across the robot's period start
    assert unlocked_late >= 10  # a quarter of the phases and more: the case the lock is for


def test_a_robot_slower_than_the_target_raises_it_a_margin_at_each_late_answer():
    lock = PhaseLock(0.02, target_s=0.004, slew_s=0.0005, margin_s=0.001)
    delays = answer_delays(lock, robot_phase_s=0.009, robot_work_s=0.006)
    jumps = np.flatnonzero(np.diff(delays) > 0.01)  # the ticks crossed the robot's period start
    assert jumps.size == lock.jumps == 3  # 5, 6 and then 7 ms: above the robot's 6 ms and the transit
    assert lock.target_s == pytest.approx(0.007)
    assert np.all(np.abs(delays[jumps[-1] + 60 :] - lock.target_s) <= 0.0005)


def test_a_raised_target_comes_back_down_at_the_cost_of_a_few_late_answers_in_about_hold_answers():
    lock = PhaseLock(0.02, target_s=0.004, margin_s=0.001, hold_answers=100)
    delays = answer_delays(lock, robot_phase_s=0.009, robot_work_s=0.006, ticks=2000)
    assert 0.006 < lock.target_s <= 0.007 + 1e-12  # tried lower, and back above the robot's work
    assert 3 + 5 <= lock.jumps <= 3 + 2000 // 100  # it tries again after each hold
    assert np.mean(delays > 0.015) <= 3 * lock.jumps / 2000 <= 0.07  # the crossing answer, and a tick or two back


def test_the_phase_lock_follows_a_robot_whose_clock_runs_slow():
    lock = PhaseLock(0.02, target_s=0.004, slew_s=0.0005, gain=0.25)
    delays = answer_delays(lock, robot_phase_s=0.01, robot_work_s=0.002, ticks=1000, robot_period_s=0.0202)
    assert np.all(np.abs(delays[100:] - 0.004) <= 0.2e-3 / 0.25 + 1e-6)  # 0.2 ms a tick, a quarter taken up
    assert lock.jumps == 0
    unlocked = answer_delays(None, robot_phase_s=0.01, robot_work_s=0.002, ticks=1000, robot_period_s=0.0202)
    assert np.nanmax(unlocked) - np.nanmin(unlocked) > 0.015  # unlocked, the answer sweeps the whole period


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (dict(target_s=0.0), "target_s"),
        (dict(target_s=0.02), "target_s"),
        (dict(target_s=0.004, slew_s=0.0), "slew_s"),
        (dict(target_s=0.004, slew_s=0.005), "slew_s"),
        (dict(target_s=0.004, margin_s=-0.001), "margin_s"),
        (dict(target_s=0.004, gain=0.0), "gain"),
        (dict(target_s=0.004, hold_answers=0), "hold_answers"),
        (dict(target_s=0.01, max_target_s=0.005), "target_s"),
    ],
)
def test_the_phase_lock_refuses_bad_settings_by_name(arguments, message):
    with pytest.raises(ValueError, match=message):
        PhaseLock(0.02, **arguments)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (dict(answer_target_s=0.016), "answer_target_s"),
        (dict(answer_target_s="4 ms"), "answer_target_s"),
        (dict(phase_slew_s=0.01), "phase_slew_s"),
    ],
)
def test_the_backend_refuses_a_phase_lock_that_leaves_no_decision_time(options, message):
    with pytest.raises(ValueError, match=message):
        HardwareBackend(**options)


@pytest.mark.realtime
def test_the_ticks_lock_onto_a_robot_whose_clock_runs_slow(emulator):
    emu = emulator(clock_rate=0.99)  # its periods start 1 % later each: a whole period in 100 of the loop's
    in_time = {}
    for answer_target_s in (0.004, None):
        backend = hardware_backend(emu, answer_target_s=answer_target_s)
        try:
            delays = []
            for _ in range(250):
                backend.apply_motor_targets(STAND)
                backend.advance()
                delays.append(backend.answer_delay_s)
        finally:
            backend.close()
        late = backend.control_period_s - backend.decision_time_s
        in_time[answer_target_s] = np.mean(np.asarray(delays[100:]) <= late)
    assert in_time[0.004] >= 0.9  # the lock keeps the robot's answer early in the period
    assert in_time[None] <= 0.85  # on its own clock, the answer comes late for a quarter of the steps and more


@pytest.mark.realtime
@pytest.mark.subprocess
def test_the_control_process_stops_when_the_env_process_dies(emulator_process):
    robot, pose = emulator_process
    script = (
        "import os, sys; from minitaur_env.backends.hardware import HardwareBackend\n"
        "if __name__ == '__main__':\n"
        f"    backend = HardwareBackend(robot_address={robot!r}, pose_address={pose!r})\n"
        "    print(backend._process.pid, flush=True); os._exit(1)  # no close(): a crash\n"
    )
    crashed = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    pid = int(crashed.stdout.readline())
    crashed.wait(timeout=60)
    crashed.stdout.close()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and process_running(pid):
        time.sleep(0.05)
    assert not process_running(pid)  # it does not go on commanding the robot


def process_running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as status:
            return "\tZ" not in next(line for line in status if line.startswith("State:"))
    except FileNotFoundError:
        return False


def shared_memory_names() -> set[str]:
    """The named shared-memory blocks of the machine, less POSIX semaphores (``sem.*``): other processes on the
    machine (a learner's ``multiprocessing``) make and remove those at any time, and the backend makes none."""
    return {name for name in os.listdir("/dev/shm") if not name.startswith("sem.")}


def open_descriptors() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.realtime
@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="counts descriptors in /proc (Linux)")
def test_making_and_closing_the_backend_leaves_no_descriptor_process_or_shared_memory_behind(emulator):
    emu = emulator()
    before, shared_before = open_descriptors(), shared_memory_names()
    for _ in range(20):
        backend = hardware_backend(emu)
        pid = backend._process.pid
        backend.close()
        backend.close()  # a second close does nothing
        assert not os.path.exists(f"/proc/{pid}")  # stopped and reaped, not left a zombie
    assert open_descriptors() == before
    assert shared_memory_names() == shared_before
    with pytest.raises(RuntimeError, match="closed"):
        backend.read_state()


#: A user's script as the README shows it: no ``if __name__ == "__main__":`` guard, and no close() either.
SCRIPT_WITHOUT_MAIN_GUARD = """\
import gymnasium as gym
import numpy as np

import minitaur_env

options = dict(robot_address={robot!r}, pose_address={pose!r})
env = gym.make("MinitaurReal-v0", backend="hardware", backend_options=options)
env.reset()
for _ in range(5):
    env.step(np.zeros(8, dtype=np.float32))
print(env.unwrapped.backend._process.pid, env.unwrapped.backend.timing.ticks)
"""


@pytest.mark.realtime
@pytest.mark.subprocess
@pytest.mark.parametrize("fed", ["file", "stdin"])
def test_a_script_with_no_main_guard_drives_the_hardware_backend(emulator, tmp_path, fed):
    emu = emulator()
    script = SCRIPT_WITHOUT_MAIN_GUARD.format(robot=emu.robot_address, pose=emu.pose_address)
    path = tmp_path / "walk.py"
    path.write_text(script)
    command = [sys.executable, str(path)] if fed == "file" else [sys.executable, "-"]
    # This checkout's package, wherever the script lives and whatever the installed one is.
    environment = dict(os.environ, PYTHONPATH=str(Path(minitaur_env.__file__).resolve().parents[1]))
    done = subprocess.run(
        command,
        input=script if fed == "stdin" else None,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=environment,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "bootstrapping" not in done.stderr and "Traceback" not in done.stderr, done.stderr
    pid, ticks = (int(word) for word in done.stdout.split()[-2:])
    assert ticks >= 5  # it stepped the env: each step waits for a tick
    wait_for(lambda: not process_running(pid))
    assert not process_running(pid)  # the script's exit stopped the control process


@pytest.mark.realtime
def test_the_watchdog_relaxes_the_robot_when_commands_stop(emulator):
    emu = emulator(watchdog_s=0.1)
    backend = hardware_backend(emu, bind_address="127.0.0.2")  # loopback's other address
    assert emu.commands.client[0] == "127.0.0.2"  # the control process listens where it was told, not everywhere
    backend.apply_motor_targets(STAND)
    backend.advance()  # from now on the control process sends these targets every tick
    wait_for(lambda: emu.robot.motor_model.kp == 0.5 and not emu.status & Status.WATCHDOG)
    assert not emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.5
    backend.close()  # the workstation goes away
    wait_for(lambda: emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0)
    assert emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0


@pytest.mark.realtime
def test_the_emergency_stop_needs_the_key_and_is_cleared_only_by_the_operator(emulator, link_key):
    emu = emulator()
    env = hardware_env(emu)
    backend = env.unwrapped.backend
    env.reset()
    env.step(np.zeros(8, dtype=np.float32))
    outsider, insider = Peer(secrets.token_bytes(32), emu.robot_address), Peer(link_key, emu.robot_address)
    outsider.raw(encode(outsider.client.key, MessageType.ESTOP, emu.commands.session, 10**9, 0.0))
    wait_for(lambda: emu.commands.rejected["bad_tag"] == 1)
    assert emu.commands.rejected == {"bad_tag": 1} and not emu.status & Status.ESTOP  # no key, no stop

    backend.emergency_stop()
    wait_for(lambda: emu.status & Status.ESTOP and emu.robot.motor_model.kp == 0.0)
    assert emu.status & Status.ESTOP and emu.robot.motor_model.kp == 0.0
    _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert truncated and info["truncation_reason"] == "estop"
    outsider.raw(encode(outsider.client.key, MessageType.CLEAR_ESTOP, emu.commands.session, 10**9 + 1, 0.0))
    insider.connect()  # a second key holder: it may stop the robot, not release it
    insider.send(MessageType.CLEAR_ESTOP)
    wait_for(lambda: emu.commands.rejected == {"bad_tag": 2, "not_controller": 1})
    assert emu.commands.rejected == {"bad_tag": 2, "not_controller": 1} and emu.status & Status.ESTOP  # latched

    with pytest.raises(RuntimeError, match="operator hook"):  # nobody to ask: the reset says so
        env.reset()
    assert env.unwrapped.human_effort.link_losses == 2 and emu.status & Status.ESTOP
    requests = []
    backend.operator = requests.append  # the operator confirms at once
    _, info = env.reset()
    assert len(requests) == 1 and requests[0].startswith("the robot is emergency-stopped")
    assert info["link_restores"] == 1 and info["human_effort"]["link_losses"] == 3
    assert not emu.status & Status.ESTOP and not backend.estopped
    for _ in range(10):
        _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
        assert not truncated, info.get("truncation_reason")
    wait_for(lambda: emu.robot.motor_model.kp == 0.5)
    assert emu.robot.motor_model.kp == 0.5  # commanded again
    outsider.close()
    insider.close()
    env.close()


def link_lost(backend: HardwareBackend) -> bool:
    """Whether the backend's reading is stale now."""
    try:
        backend.read_state()
    except LinkLost:
        return True
    return False


@pytest.mark.realtime
def test_the_robot_latches_an_emergency_stop_until_its_controller_clears_it(emulator, link_key):
    emu = emulator()
    controller = Peer(link_key, emu.robot_address)
    controller.connect()
    controller.send(MessageType.COMMAND, Command(STAND, 0.5, 0.005))
    controller.send(MessageType.ESTOP)
    wait_for(lambda: emu.status & Status.ESTOP)
    lean = np.r_[STAND[:7], 2.0]
    for _ in range(3):
        controller.send(MessageType.COMMAND, Command(lean, 0.5, 0.005))
    wait_for(lambda: emu.ignored["estopped"] == 3)
    assert emu.ignored == {"estopped": 3} and emu.status & Status.ESTOP  # refused, and still stopped
    assert emu.robot.motor_model.kp == 0.0 and not np.allclose(emu.robot.motor_targets, lean)
    controller.send(MessageType.CLEAR_ESTOP)
    wait_for(lambda: not emu.status & Status.ESTOP)
    controller.send(MessageType.COMMAND, Command(lean, 0.5, 0.005))
    wait_for(lambda: np.allclose(emu.robot.motor_targets, lean, rtol=1e-6))
    np.testing.assert_allclose(emu.robot.motor_targets, lean, rtol=1e-6)  # commanded again
    assert emu.commands.rejected.total() == 0
    controller.close()


class Relay:
    """A man in the middle on loopback between the backend and the robot: it forwards both ways and records every
    datagram the backend sends, as anyone on the robot's network could."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target, self.recorded, self._controller = target, [], None
        self.front, self.back = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        for sock in (self.front, self.back):
            sock.bind(("127.0.0.1", 0))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._forward, daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        return self.front.getsockname()

    def _forward(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.01)
            for sock in ready:
                try:
                    data, sender = sock.recvfrom(2048)
                except OSError:  # the robot's port is closed (a restart): ICMP says so
                    continue
                if sock is self.front:
                    self._controller = sender
                    self.recorded.append(data)
                    self.back.sendto(data, self.target)
                elif self._controller is not None:
                    self.front.sendto(data, self._controller)

    def replay(self, data: bytes) -> None:
        """Send ``data`` to the robot from the address the robot knows the controller by."""
        self.back.sendto(data, self.target)

    def recorded_of(self, *kinds: MessageType) -> list[bytes]:
        return [data for data in self.recorded if data[5] in kinds]  # byte 5: the type

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.front.close()
        self.back.close()


@pytest.fixture
def relay():
    """A :class:`Relay` to a target, factory style; closed after the test."""
    made = []
    yield lambda target: made.append(Relay(target)) or made[-1]
    for each in made:
        each.close()


@pytest.mark.realtime
def test_an_outsider_cannot_use_the_link_while_the_controller_works(emulator, relay, link_key):
    emu = emulator()
    middle = relay(emu.robot_address)
    options = dict(robot_address=middle.address, pose_address=emu.pose_address)
    env = gym.make("MinitaurReal-v0", backend="hardware", backend_options=options, episode_duration_s=1.0)
    env.reset()
    recorded = middle.recorded_of(MessageType.COMMAND, MessageType.SUBSCRIBE)
    assert recorded, "the relay recorded nothing of the controller's"
    wrong_key = secrets.token_bytes(32)
    outsider, insider = Peer(wrong_key, emu.robot_address), Peer(link_key, emu.robot_address)
    insider.connect()  # a second key holder, once the controller has bound the robot
    stiff = Command(np.zeros(8), 5.0, 0.5)
    gains, sent = [], 0
    for step in range(60):
        session = emu.commands.session
        outsider.raw(encode(wrong_key, MessageType.COMMAND, session, 10**9 + 2 * step, 0.0, stiff))  # bad_tag
        outsider.raw(encode(wrong_key, MessageType.ESTOP, session, 10**9 + 2 * step + 1, 0.0))  # bad_tag
        outsider.raw(b"MNTR\x01" + bytes(60))  # the old protocol's: bad_version
        outsider.raw(recorded[step % len(recorded)])  # a replay from elsewhere: not_controller
        middle.replay(recorded[step % len(recorded)])  # from the controller's own address: stale_sequence
        insider.send(MessageType.COMMAND, stiff)  # authentic, but not the controller: not_controller
        sent += 1
        _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
        gains.append(emu.robot.motor_model.kp)
        if terminated or truncated:
            break
    assert info["truncation_reason"] == "time_limit" and step == 49  # the controller worked throughout
    assert set(gains) <= {0.0, 0.5} and gains[-1] == 0.5  # its gains (or relaxed, between episodes), never 5
    expected = {"bad_tag": 2 * sent, "bad_version": sent, "not_controller": 2 * sent, "stale_sequence": sent}
    wait_for(lambda: emu.commands.rejected == expected)
    assert emu.commands.rejected == expected and not emu.status & Status.ESTOP
    backend = env.unwrapped.backend
    assert only_late_answers(backend.states.rejected) and only_late_answers(backend.poses.rejected)

    env.close()  # the controller leaves; the recordings go on being replayed
    rejected = emu.commands.rejected.total()

    def replayed_and_relaxed() -> bool:
        for datagram in recorded:
            middle.replay(datagram)
            outsider.raw(datagram)
        time.sleep(0.02)
        return emu.commands.rejected.total() >= rejected + 10 * len(recorded) and emu.robot.motor_model.kp == 0.0

    wait_for(replayed_and_relaxed)  # replaying all along, until the robot has refused many and relaxed
    assert emu.commands.rejected.total() >= rejected + 10 * len(recorded)
    assert emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0  # relaxed, not held stiff
    assert emu.commands.session is None  # released (the BYE), and no replay took the session again
    outsider.close()
    insider.close()


@pytest.mark.realtime
def test_a_robot_restart_between_episodes_asks_the_operator_and_training_goes_on(emulator, relay):
    emu = emulator()
    ports = dict(robot_port=emu.robot_address[1], pose_port=emu.pose_address[1])
    middle = relay(emu.robot_address)
    requests, restarted = [], []

    def operator(request):  # the person restarts the robot
        requests.append(request)
        restarted.append(emulator(**ports))

    options = dict(robot_address=middle.address, pose_address=emu.pose_address, operator=operator)
    env = gym.make("MinitaurReal-v0", backend="hardware", backend_options=options, episode_duration_s=0.3)
    env.reset()
    for _ in range(15):
        env.step(np.zeros(8, dtype=np.float32))
    old_boot = middle.recorded_of(MessageType.COMMAND, MessageType.SUBSCRIBE)
    emu.stop()  # the robot goes down between episodes
    wait_for(lambda: link_lost(env.unwrapped.backend))
    assert link_lost(env.unwrapped.backend)
    _, info = env.reset()  # SB3's automatic reset: no traceback, the operator asked, the reset goes on
    assert len(requests) == 1 and requests[0].startswith("the link to the robot is lost (stale_state")
    assert info["link_restores"] == 1 and info["link_restore_time_s"] > 0
    assert info["human_effort"]["link_losses"] == 1 and info["human_effort"]["link_restore_time_s"] > 0
    for _ in range(15):
        _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert truncated and info["truncation_reason"] == "time_limit"  # the restarted robot took over, no lockout
    robot = restarted[0]
    before = robot.commands.rejected["wrong_session"]  # the controller's own, sent before its next HELLO
    assert set(robot.commands.rejected) <= {"wrong_session"}
    for datagram in old_boot:
        middle.replay(datagram)  # the old boot's sessions: unknown to the new one
    wait_for(lambda: robot.commands.rejected["wrong_session"] == before + len(old_boot))
    assert robot.commands.rejected == {"wrong_session": before + len(old_boot)}
    env.close()


@pytest.mark.realtime
def test_a_link_that_stays_lost_ends_the_reset_after_bounded_restorations(emulator):
    emu = emulator()
    requests = []
    env = hardware_env(emu, operator=requests.append, connect_timeout_s=0.3, episode_duration_s=0.3)
    env.reset()
    emu.stop()  # and nobody brings it back
    wait_for(lambda: link_lost(env.unwrapped.backend))
    with pytest.raises(RuntimeError, match="stayed lost after 3 restorations"):
        env.reset()
    assert len(requests) == 3 and env.unwrapped.human_effort.link_losses == 4
    env.close()


def test_the_control_process_listens_on_the_interface_toward_the_robot():
    assert local_address_toward(("127.0.0.1", 9870)) == "127.0.0.1"


def test_a_manual_reset_request_reads_back_as_the_pose_it_asks_for():
    request = MANUAL_RESET_REQUEST.format(x=-1.234, y=0.5, yaw_deg=-90.4)
    assert request == "put the robot upright at x=-1.23 m, y=0.50 m, facing -90 deg"
    position, yaw = manual_reset_pose(request)
    assert position == (-1.23, 0.5) and yaw == pytest.approx(-np.pi / 2)
    assert manual_reset_pose("the link to the robot is lost (stale_pose): check the robot, then confirm") is None


@pytest.mark.realtime
def test_a_manual_reset_asks_the_operator_and_counts_their_time(emulator):
    emu = emulator()
    requests = []

    def operator(request):
        requests.append(request)
        time.sleep(0.2)
        emu.place((0.5, -0.25), 0.0)

    # What is tested is the operator's part, not the link's timing: on a loaded machine the emulator's thread may fall
    # behind the 0.2 s a reading may age by default while the person places the robot.
    backend = hardware_backend(emu, operator=operator, state_timeout_s=2.0, pose_timeout_s=2.0)
    spent = backend.manual_reset((0.5, -0.25), 0.0)
    assert requests == ["put the robot upright at x=0.50 m, y=-0.25 m, facing 0 deg"] and spent >= 0.2
    # The pose streams in at the emulator's pace: wait for one taken after the placing.
    wait_for(lambda: np.allclose(backend.read_state().position[:2], (0.5, -0.25), atol=0.02))
    np.testing.assert_allclose(backend.read_state().position[:2], (0.5, -0.25), atol=0.02)
    backend.close()
    without = hardware_backend(emu)
    with pytest.raises(RuntimeError, match="operator"):
        without.manual_reset((0.0, 0.0), 0.0)
    without.close()


@pytest.mark.realtime
def test_the_stand_up_controller_runs_through_the_hardware_backend(emulator):
    emu = emulator()
    env = hardware_env(emu, episode_duration_s=3.0)
    env.reset()
    for steps in range(150):
        if steps < 10:
            with emu._lock:  # a shove from the side, as in the sim tests (tests/conftest.py: tip_over)
                emu.robot.push((0.0, 120.0, 0.0))
        _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated, "the push did not knock the robot over"
    _, reset_info = env.reset()
    assert reset_info["reset_kind"] == "stand_up" and reset_info["human_effort"]["stand_ups"] == 1
    state = env.unwrapped.backend.read_state()
    assert abs(state.roll) < np.pi / 6 and abs(state.pitch) < np.pi / 12
    env.close()


@pytest.mark.realtime
@pytest.mark.subprocess
def test_the_training_script_drives_the_hardware_backend_and_logs_the_loop_timing(emulator, tmp_path):
    import pandas as pd

    from train.train import TrainConfig, TrainingRun

    emu = emulator()
    (robot_host, robot_port), (pose_host, pose_port) = emu.robot_address, emu.pose_address
    config = TrainConfig(
        backend="hardware",
        robot_address=f"{robot_host}:{robot_port}",
        pose_address=f"{pose_host}:{pose_port}",
        steps=120,
        episode_s=1.0,
        learning_starts=40,
        net_arch=(16,),
        batch_size=16,
    )
    run = TrainingRun(config, out=tmp_path).learn(progress_bar=False)
    run.close()
    assert run.model.num_timesteps == 120
    progress = pd.read_csv(run.folder / "logs" / "segment0" / "progress.csv")  # the multi-task level
    logged = {"hardware/period_error_p99_ms", "hardware/deadline_misses", "hardware/round_trip_ms"}
    assert logged | {"hardware/answer_delay_ms", "hardware/answer_target_ms"} <= set(progress.columns)
    assert progress["hardware/round_trip_ms"].dropna().between(0, 200).all()
    assert progress["hardware/answer_delay_ms"].dropna().between(0, 200).all()
    assert progress["hardware/answer_target_ms"].dropna().between(4, 15).all()  # the lock's, from its default up
    with pytest.raises(ValueError, match="eval_every"):
        TrainConfig(backend="hardware", eval_every=100)
    with pytest.raises(ValueError, match="robot_address"):
        TrainConfig(backend="hardware", robot_address="no-port")


def test_the_timing_callback_validates_its_period():
    from sb3_safe.common.callbacks import ControlTimingCallback

    with pytest.raises(ValueError, match="every"):
        ControlTimingCallback(every=0)


def control_socket_addresses(pid: int) -> list[str]:
    """The local IPv4 addresses the UDP sockets of process ``pid`` are bound to (from ``/proc``, Linux)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    addresses = []
    with open(f"/proc/{pid}/net/udp") as table:
        next(table)
        for line in table:
            fields = line.split()
            if fields[9] in inodes:
                host = bytes.fromhex(fields[1].split(":")[0])[::-1]  # little-endian hex of the address
                addresses.append(socket.inet_ntoa(host))
    return addresses


@pytest.mark.realtime
@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="reads the sockets in /proc (Linux)")
def test_a_default_backend_never_listens_on_every_interface(emulator):
    backend = hardware_backend(emulator())  # no bind_address: the interface toward the robot
    try:
        addresses = control_socket_addresses(backend._process.pid)
    finally:
        backend.close()
    assert addresses == ["127.0.0.1"]  # one socket, on loopback (toward the robot), not 0.0.0.0


@pytest.mark.realtime
def test_clearing_the_emergency_stop_leaves_the_robot_relaxed_until_the_next_command(emulator):
    emu = emulator()
    backend = hardware_backend(emu)
    lean = np.r_[STAND[:7], 2.0]
    backend.apply_motor_targets(lean)
    backend.advance()
    wait_for(lambda: emu.robot.motor_model.kp == 0.5 and np.allclose(emu.robot.motor_targets, lean, rtol=1e-6))
    backend.emergency_stop()
    wait_for(lambda: emu.status & Status.ESTOP)
    applied = emu._command_sequence  # the last command the robot applied before the stop
    backend.clear_emergency_stop()
    assert not emu.status & Status.ESTOP
    accepted = emu.commands.accepted
    # Two SUBSCRIBEs (every 10 ticks) after the clearance: every tick between them has gone out, and no command
    # among them (the emulator takes datagrams in the order they come).
    wait_for(lambda: emu.commands.accepted >= accepted + 2 and emu.status & Status.WATCHDOG)
    assert emu.commands.accepted >= accepted + 2
    assert emu._command_sequence == applied  # nothing re-sent: the old leaning targets are not applied again
    assert emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0  # relaxed
    assert backend.motor_targets is None  # what commands it next starts from the relaxed legs, not from `lean`
    backend.apply_motor_targets(STAND)  # the next command, and only it, stiffens the robot again
    backend.advance()
    wait_for(lambda: emu.robot.motor_model.kp == 0.5)
    assert emu.robot.motor_model.kp == 0.5 and emu._command_sequence > applied
    backend.close()


@pytest.mark.realtime
def test_restoring_a_lost_link_relaxes_the_robot_before_the_operator_is_asked(emulator):
    emu = emulator()
    relaxed_while_asked = []

    def operator(request):  # a person checks the robot: it must not be held stiff under their hands
        wait_for(lambda: emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0)
        relaxed_while_asked.append(bool(emu.status & Status.WATCHDOG) and emu.robot.motor_model.kp == 0.0)

    backend = hardware_backend(emu, operator=operator)
    backend.apply_motor_targets(STAND)
    backend.advance()
    wait_for(lambda: emu.robot.motor_model.kp == 0.5)
    assert emu.robot.motor_model.kp == 0.5  # commanded: the loop sends the targets every tick
    backend.restore_link(LinkLost("stale_pose", "motion-capture pose 0.3 s old"))  # the link is back at once
    assert relaxed_while_asked == [True]
    assert emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0  # and stays so until the next command
    assert backend.motor_targets is None  # the env's filter starts from the relaxed legs, not the old targets
    backend.close()


@pytest.mark.realtime
def test_a_closed_backend_releases_the_robot_for_the_next_controller_at_once(emulator):
    emu = emulator()  # watchdog 0.1 s, grace 1 s: without a release the next controller would wait 1.1 s
    first = hardware_backend(emu)
    first.apply_motor_targets(STAND)
    first.advance()
    first.close()  # the controller restarts: a new process, a new port
    wait_for(lambda: emu.commands.session is None)
    assert emu.commands.session is None and emu.status & Status.WATCHDOG  # released and relaxed at once
    second = hardware_backend(emu, connect_timeout_s=0.5)  # well inside the watchdog plus grace
    assert np.isfinite(second.read_state().roll)
    second.close()


@pytest.mark.realtime
def test_a_robot_held_by_another_controller_is_named_as_the_likely_cause(emulator, link_key):
    emu = emulator()
    holder = Peer(link_key, emu.robot_address)  # another key holder binds the robot and keeps it bound
    holder.connect()
    holder.send(MessageType.SUBSCRIBE)
    wait_for(lambda: emu.commands.client == holder.socket.getsockname())
    stop = threading.Event()

    def keep_bound() -> None:
        while not stop.is_set():
            holder.send(MessageType.SUBSCRIBE)
            stop.wait(0.1)

    keeper = threading.Thread(target=keep_bound)
    keeper.start()
    try:
        with pytest.raises(ConnectionError, match="answered the handshake .*may be bound to another controller"):
            hardware_backend(emu, connect_timeout_s=0.5)
    finally:
        stop.set()
        keeper.join()
        holder.close()
    outsider = emulator(key=secrets.token_bytes(32))  # a robot under another key: it never answers
    with pytest.raises(ConnectionError, match="no answer at all from the robot") as refused:
        hardware_backend(outsider, connect_timeout_s=0.3)
    assert "may be bound" not in str(refused.value)


@pytest.mark.realtime
def test_a_resumed_run_on_the_robot_recovers_a_robot_that_fell_while_the_trainer_was_down(emulator, tmp_path):
    emu = emulator()
    env = hardware_env(emu, episode_duration_s=1.0)
    env.reset()
    env.step(np.zeros(8, dtype=np.float32))
    assert env.unwrapped.save_resume_state(tmp_path) is False  # a real robot cannot be put back by a file
    saved = env.unwrapped.human_effort.stand_ups
    env.close()
    resumed = hardware_env(emu, episode_duration_s=1.0)  # the trainer comes back; the robot stood: nothing to do
    assert resumed.unwrapped.restore_resume_state(tmp_path) is False
    _, info = resumed.reset()
    assert info["reset_kind"] == "resume" and info["human_effort"]["stand_ups"] == saved
    resumed.close()
    with emu._lock:  # meanwhile the robot falls on its back (nobody commands it)
        sim = emu.robot._client
        on_its_back = sim.getQuaternionFromEuler([np.pi, 0, 0])
        sim.resetBasePositionAndOrientation(emu.robot.robot_id, [0.0, 0.0, 0.12], on_its_back)

    def at_rest_on_its_back() -> bool:  # not still rolling: which way a moving body settles depends on timing
        state = emu.robot.read_state()
        return torso_tilt(state.roll, state.pitch) > 2 * np.pi / 3 and abs(state.roll_rate) + abs(state.pitch_rate) < 0.05

    wait_for(at_rest_on_its_back)
    assert at_rest_on_its_back(), "the robot did not come to rest on its back"
    again = hardware_env(emu, episode_duration_s=1.0)
    again.unwrapped.restore_resume_state(tmp_path)
    _, info = again.reset()
    assert info["reset_kind"] == "stand_up" and info["human_effort"]["stand_ups"] == saved + 1
    assert info["reset_time_s"] > 0 and info["stand_up_attempts"] >= 1
    state = again.unwrapped.backend.read_state()
    assert abs(state.roll) < np.pi / 6 and abs(state.pitch) < np.pi / 12  # it starts the episode upright
    again.close()


@pytest.mark.realtime
def test_the_motion_capture_may_hold_a_key_of_its_own_that_cannot_command_the_robot(emulator, link_key, tmp_path):
    pose_key = secrets.token_bytes(32)
    path = tmp_path / "pose.key"
    path.write_text(pose_key.hex())
    path.chmod(0o600)
    emu = emulator(pose_key=pose_key)
    with pytest.raises(ConnectionError, match="no answer at all from the motion capture") as refused:
        hardware_backend(emu, connect_timeout_s=0.3)  # the link's key only: the motion capture does not answer
    assert "from the robot" not in str(refused.value)  # the robot did answer
    backend = hardware_backend(emu, pose_key_file=path)
    assert np.isfinite(backend.read_state().position).all()
    backend.close()
    mocap_host = Peer(pose_key, emu.robot_address)  # the motion-capture host's key, at the robot's port
    mocap_host.raw(encode(pose_key, MessageType.HELLO, 0, 1, 0.0, 7))
    mocap_host.raw(encode(pose_key, MessageType.COMMAND, emu.commands.session or 1, 2, 0.0, Command(STAND, 5.0, 0.5)))
    wait_for(lambda: emu.commands.rejected["bad_tag"] == 2)
    assert emu.commands.rejected["bad_tag"] == 2 and emu.robot.motor_model.kp != 5.0  # it commands nothing
    mocap_host.close()
