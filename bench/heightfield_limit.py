"""Where PyBullet crashes building a grooved terrain: the evidence behind ``terrain.MAX_HEIGHTFIELD_SAMPLES``.

PyBullet builds a doormat's heightfield of 1 cm cells over the workspace and 2 m around it, and a large one crashes
the process (a segmentation fault, no Python error). Each probe runs in a process of its own: it builds ``before``
flat worlds (``gym.make`` and ``close``), then the doormat over a square workspace of ``size`` m with the limit lifted,
and the script prints whether the process came back, with the heightfield's samples.

Usage::

    python -m bench.heightfield_limit [--probes 14:1 16:1 20:1 13:50 20:0 29:0]   # SIZE:BEFORE
"""

from __future__ import annotations

import argparse
import subprocess
import sys

PROBE = """
import gymnasium as gym
import minitaur_env, minitaur_env.terrain as terrain
terrain.MAX_HEIGHTFIELD_SAMPLES = 10**12  # lifted: the probe is whether PyBullet survives
for _ in range({before}):
    gym.make("MinitaurReal-v0").close()
gym.make("MinitaurReal-v0", terrain="doormat", workspace=({size}, {size})).close()
"""


def samples(size: float, cell_m: float = 0.01) -> int:
    """The heightfield's samples over a square workspace of ``size`` m and the 2 m around it each way."""
    side = int(round((size + 4.0) / cell_m)) + 1
    return side * side


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--probes", nargs="+", default=["14:1", "16:1", "20:1", "13:50", "20:0", "29:0"])
    args = parser.parse_args()
    print("| workspace (m) | worlds built before | samples | PyBullet |")
    print("|---|---|---|---|")
    for probe in args.probes:
        size, before = float(probe.split(":")[0]), int(probe.split(":")[1])
        result = subprocess.run([sys.executable, "-c", PROBE.format(size=size, before=before)], capture_output=True)
        outcome = "built" if result.returncode == 0 else f"crashed (exit {result.returncode})"
        print(f"| {size:g} x {size:g} | {before} | {samples(size):,} | {outcome} |", flush=True)


if __name__ == "__main__":
    main()
