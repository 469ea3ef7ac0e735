"""The mixer (Eq. 7): wrench to rotor speeds, limited to the rotor range, with the limit reported.

Two ways to meet the rotor range when Eq. 7 asks for more than the rotors can give:

- ``clip``: each Omega_i^2 clipped on its own (the paper's plain saturation). Blind: clipping one
  rotor changes thrust, roll, pitch and yaw together.
- ``desaturate`` (default, as PX4's multirotor mixer): keep thrust and roll/pitch authority ahead
  of yaw. In Omega^2 space, per rotor i: s_i = a u1 + (b_i tx + c_i ty) + d_i tz.
  1. roll/pitch: if their spread across the rotors is wider than the range, scale the roll/pitch
     torques down until it fits (attitude is kept in proportion, never lost to one rotor);
  2. thrust: shift the collective (a u1) just enough to bring the roll/pitch mix inside the range
     (less thrust at the top, more at the bottom);
  3. yaw: add the largest share lambda in [0, 1] of the yaw torque that still fits;
  4. clip what rounding may leave.
  Where nothing leaves the range the result is Eq. 7's, bit for bit.

For one vehicle (the scalar backend) ``mix`` runs compiled when the C extension ``fcu.core._cmixer``
(``fcu/core/_cmixer.c``, built by pip from setup.py) is there: the same operations in the same order, so
the same rotor command bit for bit. The Python below stays the reference (``mix_python``) and the path for
the numpy backend and whatever the C leaves to it; ``QUADSITL_PURE_PYTHON=1`` selects it everywhere.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

import numpy as np

from fcu.core.controllers.base import Wrench
from quadrotor.backend import SCALAR, Backend
from quadrotor.compiled import extension_off, load_extension
from quadrotor.params import VehicleParams, allocation_matrix

MIXER_MODES = ("desaturate", "clip")


class RotorCommand(NamedTuple):
    speed_rad_s: tuple  # Omega_1..4 sent to the motors, inside [min, max]
    requested_rad_s: tuple  # what Eq. 7 asked for, sign(Omega^2) sqrt(|Omega^2|): may leave the range
    saturated: Any  # True where Eq. 7's request left the range (and was desaturated or clipped)


_compiled = load_extension("fcu.core._cmixer")
if _compiled is not None:
    _compiled.configure(RotorCommand)
COMPILED_MIXER = _compiled is not None  # the extension is built and selected: one-vehicle mixers run in C


def python_reference():
    """Mixers built inside this block mix in Python, the reference (as with QUADSITL_PURE_PYTHON=1)."""
    return extension_off(globals())


class Mixer:
    """Omega^2 = M7^-1 [u1; U2] (Eq. 7), then the rotor range met by ``mode`` (see the module)."""

    def __init__(self, vehicle: VehicleParams, ops: Backend = SCALAR, mode: str = "desaturate") -> None:
        if mode not in MIXER_MODES:
            raise ValueError(f"mixer mode {mode!r}: choose one of {', '.join(MIXER_MODES)}")
        self.ops = ops
        self.mode = mode
        inverse = np.linalg.inv(allocation_matrix(vehicle))
        self._inverse = tuple(tuple(float(v) for v in row) for row in inverse)
        if not np.allclose(inverse[:, 0], inverse[0, 0], rtol=1e-12, atol=0.0):
            raise ValueError("desaturation needs every rotor to share the collective thrust equally")
        self._sq_min = vehicle.rotor_speed_min_rad_s**2
        self._sq_max = vehicle.rotor_speed_max_rad_s**2
        self._c_mix = self._c_constants = None
        if ops is SCALAR and _compiled is not None and all(type(v) is float for v in (self._sq_min, self._sq_max)):
            self._c_constants = struct.pack(f"{_compiled.CONSTANTS}d", *(v for row in self._inverse for v in row),
                                            self._sq_min, self._sq_max, 1.0 if mode == "desaturate" else 0.0)
            self._c_mix = _compiled.mix

    def mix(self, wrench: Wrench) -> RotorCommand:
        """Eq. 7, then the rotor range met by the mode; compiled for one vehicle where built (``mix_python``)."""
        compiled = self._c_mix
        if compiled is not None:
            out = compiled(wrench.thrust_n, wrench.torque_nm, self._c_constants)
            if out is not None:
                return out
        return self.mix_python(wrench)

    def mix_python(self, wrench: Wrench) -> RotorCommand:
        """:meth:`mix` in Python, the reference (fcu/core/_cmixer.c mirrors it operation for operation)."""
        ops = self.ops
        u1 = wrench.thrust_n
        tx, ty, tz = wrench.torque_nm
        lo, hi = self._sq_min, self._sq_max
        (a1, b1, c1, d1), (a2, b2, c2, d2), (a3, b3, c3, d3), (a4, b4, c4, d4) = self._inverse
        s1 = a1 * u1 + b1 * tx + c1 * ty + d1 * tz
        s2 = a2 * u1 + b2 * tx + c2 * ty + d2 * tz
        s3 = a3 * u1 + b3 * tx + c3 * ty + d3 * tz
        s4 = a4 * u1 + b4 * tx + c4 * ty + d4 * tz
        signed_sqrt = ops.signed_sqrt  # the speed Eq. 7 asks for: negative where it asks for negative thrust
        requested = (signed_sqrt(s1), signed_sqrt(s2), signed_sqrt(s3), signed_sqrt(s4))
        clip, sqrt = ops.clip, ops.sqrt
        k1, k2, k3, k4 = clip(s1, lo, hi), clip(s2, lo, hi), clip(s3, lo, hi), clip(s4, lo, hi)
        either = ops.logical_or
        saturated = either(either(s1 != k1, s2 != k2), either(s3 != k3, s4 != k4))
        if self.mode == "desaturate" and (ops is not SCALAR or saturated):
            d = self._desaturate(a1 * u1, (b1 * tx + c1 * ty, b2 * tx + c2 * ty, b3 * tx + c3 * ty, b4 * tx + c4 * ty),
                                 (d1 * tz, d2 * tz, d3 * tz, d4 * tz))
            select = ops.select
            k1, k2, k3, k4 = (select(saturated, clip(di, lo, hi), ki) for di, ki in zip(d, (k1, k2, k3, k4)))
        return RotorCommand((sqrt(k1), sqrt(k2), sqrt(k3), sqrt(k4)), requested, saturated)

    def _desaturate(self, collective, roll_pitch: tuple, yaw: tuple) -> tuple:
        """Steps 1-3 of the module docstring, on Omega^2 [rad^2/s^2]; element-wise for batches."""
        ops = self.ops
        select, max_of, min_of = ops.select, ops.max_of, ops.min_of
        lo, hi = self._sq_min, self._sq_max
        width = hi - lo
        top, bottom = max_of(*roll_pitch), min_of(*roll_pitch)
        spread = top - bottom
        scale = select(spread > width, width / select(spread > width, spread, 1.0), 1.0)  # 1. roll/pitch fit
        top, bottom = collective + scale * top, collective + scale * bottom
        shift = select(top > hi, hi - top, select(bottom < lo, lo - bottom, 0.0))  # 2. thrust moves
        mixed = tuple(collective + shift + scale * rp for rp in roll_pitch)
        share = 1.0  # 3. the largest yaw share that fits every rotor
        for m, y in zip(mixed, yaw):
            room = select(y > 0.0, hi - m, lo - m)
            limit = select(y != 0.0, room / select(y != 0.0, y, 1.0), 1.0)
            share = min_of(share, limit)
        share = ops.clip(share, 0.0, 1.0)
        return tuple(m + share * y for m, y in zip(mixed, yaw))
