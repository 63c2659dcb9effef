"""The bridge to the real robot: the wire protocol and a PyBullet-backed emulator of the robot side.

The backend that speaks it is :class:`minitaur_env.backends.hardware.HardwareBackend`.
"""
