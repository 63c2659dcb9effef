"""``python -m minitaur_env.emulator``: the emulated robot and motion capture (see :mod:`minitaur_env.hardware.emulator`)."""

from minitaur_env.hardware.emulator import main

if __name__ == "__main__":
    main()
