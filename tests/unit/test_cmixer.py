"""The compiled mixer (fcu/core/_cmixer.c) against the Python reference (Mixer.mix_python), bit for bit.

Random wrenches inside and far outside what the rotors can give (Eq. 7, then the desaturation or the
clip), plus and cross configurations, a rotor range that starts above zero; every float compared by its
64 bits. Skipped, saying so, where the extension is not built (setup.py, optional); in CI (CI=true),
whose ./run builds it, its absence fails instead.
"""

from __future__ import annotations

import dataclasses
import math
import struct

from compiled_helpers import extension_or_skip
from hypothesis import given, settings
from hypothesis import strategies as st

import fcu.core.mixer as mixer
from fcu.core.controllers.base import Wrench
from fcu.core.mixer import Mixer, RotorCommand
from quadrotor.backend import BATCH
from quadrotor.params import load_vehicle
from quadrotor.vec import Vec3

VEHICLE = load_vehicle()
VEHICLES = (VEHICLE, dataclasses.replace(VEHICLE, configuration="cross"),
            dataclasses.replace(VEHICLE, rotor_speed_min_rad_s=100.0))
WEIGHT = VEHICLE.weight_n


def _compiled_or_skip():
    return extension_or_skip(mixer._compiled, "fcu.core._cmixer")


def bits(command: RotorCommand) -> tuple:
    return (tuple(struct.pack("<d", x) for x in (*command.speed_rad_s, *command.requested_rad_s)),
            type(command.saturated), command.saturated)


torques = st.floats(-0.2, 0.2, allow_nan=False) | st.floats(-1e-3, 1e-3) | st.sampled_from([0.0, -0.0])


@settings(max_examples=600, deadline=None)
@given(vehicle=st.sampled_from(VEHICLES), mode=st.sampled_from(["desaturate", "clip"]),
       thrust=st.floats(-0.5 * WEIGHT, 3.0 * WEIGHT, allow_nan=False), tx=torques, ty=torques, tz=torques)
def test_compiled_mix_equals_python_bit_for_bit(vehicle, mode, thrust, tx, ty, tz) -> None:
    c = _compiled_or_skip()
    m = Mixer(vehicle, mode=mode)
    wrench = Wrench(thrust, Vec3(tx, ty, tz), True)
    # WHEN the C and the Python mix the same wrench
    out = c.mix(wrench.thrust_n, wrench.torque_nm, m._c_constants)
    # THEN the C covered it and every bit is the Python's
    assert out is not None and type(out) is RotorCommand
    assert bits(out) == bits(m.mix_python(wrench))


def test_both_branches_are_exercised_and_the_rest_is_left_to_python() -> None:
    c = _compiled_or_skip()
    m = Mixer(VEHICLE)
    hover = Wrench(WEIGHT, Vec3(0.0, 0.0, 0.0), True)
    hard = Wrench(1.9 * WEIGHT, Vec3(0.05, -0.02, 0.01), True)
    assert m.mix(hover).saturated is False and m.mix(hard).saturated is True
    assert bits(m.mix(hard)) == bits(m.mix_python(hard))
    # GIVEN what the C does not take: a NaN thrust, an array thrust
    nan = Wrench(math.nan, Vec3(0.0, 0.0, 0.0), True)
    assert c.mix(nan.thrust_n, nan.torque_nm, m._c_constants) is None
    assert c.mix(object(), (0.0, 0.0, 0.0), m._c_constants) is None
    # THEN mix gives the Python's answer for it
    assert str(m.mix(nan)) == str(m.mix_python(nan))
    assert Mixer(VEHICLE, BATCH)._c_mix is None


def test_the_extension_is_in_use_when_built() -> None:
    _compiled_or_skip()
    assert mixer.COMPILED_MIXER and Mixer(VEHICLE)._c_mix is mixer._compiled.mix
    with mixer.python_reference():
        assert Mixer(VEHICLE)._c_mix is None
