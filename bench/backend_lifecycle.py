"""File descriptors and child processes left behind by making and closing the hardware backend.

An emulated robot serves on loopback (in this process) with a fresh random link key; ``--cycles`` hardware
backends are made and closed against it, one after another. The script prints the process's open descriptors
(``/proc/self/fd``) before and after, and whether every control process was reaped.

Usage::

    python -m bench.backend_lifecycle [--cycles 20]
"""

from __future__ import annotations

import argparse
import os
import secrets

from minitaur_env.backends.hardware import HardwareBackend
from minitaur_env.hardware.emulator import RobotEmulator
from minitaur_env.hardware.protocol import KEY_ENV


def open_descriptors() -> int:
    return len(os.listdir("/proc/self/fd"))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=20)
    args = parser.parse_args(argv)
    if args.cycles < 1:
        parser.error(f"--cycles must be positive, got {args.cycles}")
    key = secrets.token_bytes(32)
    os.environ[KEY_ENV] = key.hex()  # the backend's key, as an operator would set it; this process only
    emulator = RobotEmulator(key=key).start()
    try:
        before, children = open_descriptors(), []
        for _ in range(args.cycles):
            backend = HardwareBackend(emulator.robot_address, emulator.pose_address)
            children.append(backend._process.pid)  # noqa: SLF001 (the control process, to check it was reaped)
            backend.close()
        after = open_descriptors()
    finally:
        emulator.stop()
    left = [pid for pid in children if os.path.exists(f"/proc/{pid}")]
    print(f"open descriptors before: {before}, after {args.cycles} backends made and closed: {after}")
    print(f"control processes still there: {len(left)} of {len(children)}")


if __name__ == "__main__":
    main()
