"""The one compiled module, ``sim._cdynamics`` (the vehicle's physics step; everything else is in pyproject.toml).

``optional=True``: where it cannot be built (no C compiler, no Python headers) pip installs the package
without it and the vehicle steps in Python (sim/dynamics.py, the reference), with the same numbers.
The flags keep the C's arithmetic that of the Python bit for bit: no fused multiply-add contracted from
``a * b + c`` (-ffp-contract=off), no fast-math reassociation, and sin / cos / atan2 called in libm as
CPython's math module calls them (no builtin folding into sincos).
"""

from setuptools import Extension, setup

BIT_EXACT_FLAGS = ["-fno-fast-math", "-ffp-contract=off", "-fno-builtin-sin", "-fno-builtin-cos", "-fno-builtin-atan2"]

setup(ext_modules=[Extension("sim._cdynamics", ["sim/_cdynamics.c"], optional=True, extra_compile_args=BIT_EXACT_FLAGS)])
