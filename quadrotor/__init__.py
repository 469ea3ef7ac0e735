"""The quadrotor both processes agree on: frames, rotations, parameters, rotor geometry.

Pure code, no I/O. Every function here works on plain floats (one vehicle, fast) and on numpy
arrays of shape (N,) (N vehicles at once): the arithmetic is the same, only the elementary
functions come from a :class:`~quadrotor.backend.Backend`.
"""
