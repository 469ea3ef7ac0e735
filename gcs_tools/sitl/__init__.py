"""Emulators to test against: the vehicle + autopilot launcher, ``sitl``, the pytest fixture, a lossy UDP proxy."""
