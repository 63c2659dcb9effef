"""The hardware path over loopback: the wire protocol, the backend's control loop, and the emulated robot."""

from __future__ import annotations

import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import pytest

import minitaur_env  # noqa: F401
from minitaur_env.backends.hardware import HardwareBackend
from minitaur_env.hardware.emulator import NetworkFaults, RobotEmulator
from minitaur_env.hardware.protocol import (
    Command,
    MessageChecker,
    MessageType,
    Pose,
    State,
    Status,
    decode,
    encode,
)

STAND = np.full(8, np.pi / 2)


def hardware_backend(emu, **kwargs) -> HardwareBackend:
    """A backend talking to ``emu`` (an emulator, or the addresses of one in its own process)."""
    return HardwareBackend(robot_address=emu.robot_address, pose_address=emu.pose_address, **kwargs)


class EmulatorAddresses(NamedTuple):
    robot_address: tuple[str, int]
    pose_address: tuple[str, int]


@pytest.fixture
def emulator_process():
    """``python -m minitaur_env.emulator`` in its own process, as a robot would be: its robot and pose addresses."""
    process = subprocess.Popen(
        [sys.executable, "-m", "minitaur_env.emulator", "--robot-port", "0", "--pose-port", "0"],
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
def emulator():
    """An emulated robot, factory style: ``emulator(faults=..., watchdog_s=...)``."""
    made = []

    def _make(**kwargs):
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


def hardware_env(emu, **kwargs):
    options = dict(robot_address=emu.robot_address, pose_address=emu.pose_address, operator=kwargs.pop("operator", None))
    return gym.make("MinitaurReal-v0", backend="hardware", backend_options=options, **kwargs)


# --- Protocol ---------------------------------------------------------------------------------------------------------


def test_every_message_type_survives_the_wire():
    state = State(np.arange(8.0), -np.arange(8.0), 0.1, -0.2, 1.5, -2.5, Status.WATCHDOG, 41)
    for kind, body in [
        (MessageType.COMMAND, Command(STAND, 0.5, 0.005)),
        (MessageType.STATE, state),
        (MessageType.POSE, Pose(1.0, -2.0, 0.15, 3.0)),
        (MessageType.ESTOP, None),
    ]:
        message = decode(encode(kind, 7, 12.5, body))
        assert (message.type, message.sequence, message.timestamp) == (kind, 7, 12.5)
        if body is not None:
            for field, value in vars(body).items():
                np.testing.assert_allclose(getattr(message.body, field), value, rtol=1e-6)


def _with_fixed_checksum(data: bytes) -> bytes:
    import zlib

    return data[:-4] + struct.pack("<I", zlib.crc32(data[:-4]))


@pytest.mark.parametrize(
    ("reason", "datagram"),
    [
        ("truncated", encode(MessageType.COMMAND, 1, 0.0, Command(STAND, 0.5, 0.0))[:10]),
        ("bad_length", encode(MessageType.COMMAND, 1, 0.0, Command(STAND, 0.5, 0.0))[:-5]),
        ("bad_magic", _with_fixed_checksum(b"XXXX" + encode(MessageType.ESTOP, 1, 0.0)[4:])),
        (
            "bad_version",
            _with_fixed_checksum(encode(MessageType.ESTOP, 1, 0.0)[:4] + b"\x09" + encode(MessageType.ESTOP, 1, 0.0)[5:]),
        ),
        ("bad_checksum", encode(MessageType.COMMAND, 1, 0.0, Command(STAND, 0.5, 0.0))[:-1] + b"\x00"),
        ("non_finite", encode(MessageType.COMMAND, 1, 0.0, Command(np.r_[STAND[:7], np.nan], 0.5, 0.0))),
        ("non_finite", encode(MessageType.COMMAND, 1, float("inf"), Command(STAND, 0.5, 0.0))),
        ("out_of_range", encode(MessageType.COMMAND, 1, 0.0, Command(np.r_[STAND[:7], 9.0], 0.5, 0.0))),
        ("out_of_range", encode(MessageType.COMMAND, 1, 0.0, Command(STAND, 50.0, 0.0))),
        ("unexpected_type", encode(MessageType.POSE, 1, 0.0, Pose(0.0, 0.0, 0.1, 0.0))),
    ],
)
def test_malformed_messages_are_rejected_and_counted_by_reason(reason, datagram):
    checker = MessageChecker(accept=(MessageType.COMMAND, MessageType.ESTOP))
    assert checker.check(datagram, "robot") is None
    assert checker.rejected == {reason: 1} and checker.accepted == 0


def test_replayed_and_reordered_messages_are_rejected():
    checker = MessageChecker(accept=(MessageType.COMMAND,))
    first, second = (encode(MessageType.COMMAND, n, 0.0, Command(STAND, 0.5, 0.0)) for n in (5, 6))
    assert checker.check(first, "a") is not None and checker.check(second, "a") is not None
    assert checker.check(second, "a") is None and checker.check(first, "a") is None  # replayed, then reordered
    assert checker.check(first, "b") is not None  # another sender has its own sequence
    assert checker.rejected == {"stale_sequence": 2} and checker.accepted == 3


@pytest.mark.realtime
def test_the_emulated_robot_never_acts_on_a_bad_command(emulator):
    emu = emulator()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = encode(MessageType.COMMAND, 1, 0.0, Command(STAND, 0.5, 0.005))
    bad = [
        encode(MessageType.COMMAND, 2, 0.0, Command(np.full(8, np.nan), 0.5, 0.005)),
        encode(MessageType.COMMAND, 3, 0.0, Command(np.full(8, 7.0), 0.5, 0.005)),
        good[:-3],
        good,  # a replay of sequence 1
    ]
    sender.sendto(good, emu.robot_address)
    wait_for(lambda: emu.commands.accepted == 1)  # so that the last of the bad ones is a replay of an accepted one
    assert emu.commands.accepted == 1
    for datagram in bad:
        sender.sendto(datagram, emu.robot_address)
    wait_for(lambda: emu.commands.rejected.total() == len(bad))  # the emulator's thread takes them in at its pace
    sender.close()
    assert emu.commands.accepted == 1
    assert emu.commands.rejected == {"non_finite": 1, "out_of_range": 1, "bad_length": 1, "stale_sequence": 1}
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
    assert backend.timing.ticks >= 120 and backend.states.rejected.total() == 0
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


def open_descriptors() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.realtime
@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="counts descriptors in /proc (Linux)")
def test_making_and_closing_the_backend_leaves_no_descriptor_process_or_shared_memory_behind(emulator):
    emu = emulator()
    before, shared_before = open_descriptors(), set(os.listdir("/dev/shm"))
    for _ in range(20):
        backend = hardware_backend(emu)
        pid = backend._process.pid
        backend.close()
        backend.close()  # a second close does nothing
        assert not os.path.exists(f"/proc/{pid}")  # stopped and reaped, not left a zombie
    assert open_descriptors() == before
    assert set(os.listdir("/dev/shm")) == shared_before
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
    backend = hardware_backend(emu)
    backend.apply_motor_targets(STAND)
    backend.advance()  # from now on the control process sends these targets every tick
    wait_for(lambda: emu.robot.motor_model.kp == 0.5 and not emu.status & Status.WATCHDOG)
    assert not emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.5
    backend.close()  # the workstation goes away
    wait_for(lambda: emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0)
    assert emu.status & Status.WATCHDOG and emu.robot.motor_model.kp == 0.0


@pytest.mark.realtime
def test_the_emergency_stop_relaxes_the_robot_and_refuses_commands(emulator):
    emu = emulator()
    env = hardware_env(emu)
    env.reset()
    env.step(np.zeros(8, dtype=np.float32))
    env.unwrapped.backend.emergency_stop()
    wait_for(lambda: emu.status & Status.ESTOP and emu.robot.motor_model.kp == 0.0)
    assert emu.status & Status.ESTOP and emu.robot.motor_model.kp == 0.0
    _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert truncated and info["truncation_reason"] == "estop"
    env.close()


@pytest.mark.realtime
def test_a_manual_reset_asks_the_operator_and_counts_their_time(emulator):
    emu = emulator()
    requests = []

    def operator(request):
        requests.append(request)
        time.sleep(0.2)
        emu.place((0.5, -0.25), 0.0)

    backend = hardware_backend(emu, operator=operator)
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
    assert {"hardware/period_error_p99_ms", "hardware/deadline_misses", "hardware/round_trip_ms"} <= set(progress.columns)
    assert progress["hardware/round_trip_ms"].dropna().between(0, 200).all()
    with pytest.raises(ValueError, match="eval_every"):
        TrainConfig(backend="hardware", eval_every=100)
    with pytest.raises(ValueError, match="robot_address"):
        TrainConfig(backend="hardware", robot_address="no-port")


def test_the_timing_callback_validates_its_period():
    from sb3_safe.common.callbacks import ControlTimingCallback

    with pytest.raises(ValueError, match="every"):
        ControlTimingCallback(every=0)
