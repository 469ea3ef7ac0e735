"""The compiled modules (everything else is in pyproject.toml): ``sim._cdynamics``, the vehicle's physics step
(sim/dynamics.py), ``fcu.core._cmixer``, the autopilot's mixer (fcu/core/mixer.py), and ``bus._cring``, the
local lockstep link's shared-memory rings (bus/local_link.py; without it the link is its unix socket alone).

``optional=True``: where they cannot be built (no C compiler, no Python headers) pip installs the package
without them and both run in Python (the reference), with the same numbers.
The flags keep the C's arithmetic that of the Python bit for bit: no fused multiply-add contracted from
``a * b + c`` (-ffp-contract=off), no fast-math reassociation, and sin / cos / atan2 called in libm as
CPython's math module calls them (no builtin folding into sincos).
"""

from setuptools import Extension, setup

BIT_EXACT_FLAGS = ["-fno-fast-math", "-ffp-contract=off", "-fno-builtin-sin", "-fno-builtin-cos", "-fno-builtin-atan2"]

setup(ext_modules=[
    Extension(name, [source], optional=True, extra_compile_args=BIT_EXACT_FLAGS)
    for name, source in (("sim._cdynamics", "sim/_cdynamics.c"), ("fcu.core._cmixer", "fcu/core/_cmixer.c"),
                         ("bus._cring", "bus/_cring.c"))
])
