"""The compiled physics step (sim/_cdynamics.c) against the Python reference (QuadrotorModel.advance_python).

Bit for bit: every float compared by its 64 bits (so a -0.0 for a 0.0 is a failure), over random states,
commands inside and outside the rotor range, step counts, dt, disturbances (Eq. 30), uncertainties, motor
lag on and off, on the ground, touching down and resting; and the paper's mission, cases (i) and (ii),
flown in-process on both paths (the compiled mixer too, where built) to the same flight table. Skipped, saying so, where the extension is not
built (setup.py, optional); in CI (CI=true), whose ./run builds it, its absence fails instead.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from compiled_helpers import extension_or_skip
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fcu.core.mixer as mixer
import sim.dynamics as dynamics
from gcs_tools.studies.closed_loop import flight_setup, fly
from quadrotor.backend import BATCH
from quadrotor.disturbance import EXACT_MODEL, NO_DISTURBANCE, Disturbance, Uncertainty, uniform_disturbance
from quadrotor.params import load_vehicle
from quadrotor.rotation import Quat
from quadrotor.scenario import CASE_I, CASE_II
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel, SimState

VEHICLE = load_vehicle()
LAGGED = dataclasses.replace(VEHICLE, motor_time_constant_s=0.02)
HOVER = VEHICLE.hover_rotor_speed_rad_s
OMEGA_MAX = VEHICLE.rotor_speed_max_rad_s


def _compiled_or_skip():
    return extension_or_skip(dynamics._compiled, "sim._cdynamics")


def bits(state: SimState) -> tuple:
    """Every number of ``state`` as its 64 bits, and the ground flag."""
    v = state.vehicle
    numbers = (*v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s, *state.rotor_speed_rad_s)
    return tuple(struct.pack("<d", float(x)) for x in numbers) + (bool(state.on_ground),)


def c_and_python(model: QuadrotorModel, reference: QuadrotorModel, state, command, t_s, steps, dt_s):
    """(the C's result, the Python's): the C called directly, so a fallback to the Python cannot pass for it."""
    c = model._c_advance
    assert c is not None, "the model should step in C"
    last_dt, alpha = model._lag_alpha
    if dt_s != last_dt:
        alpha = model._motor_lag_alpha(dt_s)
    out = c(state, command, t_s, steps, dt_s, alpha, model._c_constants, model._c_disturbance)
    return out, reference.advance_python(state, command, t_s, steps, dt_s)


# ----- random states, commands, steps, disturbances --------------------------------------------------------

unit = st.floats(-1.0, 1.0, allow_nan=False)
speeds = st.floats(-0.5 * OMEGA_MAX, 1.5 * OMEGA_MAX, allow_nan=False)  # below 0, inside, above the range


@st.composite
def quaternions(draw) -> Quat:
    q = draw(st.tuples(unit, unit, unit, unit).filter(lambda q: math.fsum(x * x for x in q) > 0.01))
    return Quat(*q)


@st.composite
def vectors(draw, bound: float) -> Vec3:
    return Vec3(*draw(st.tuples(*(st.floats(-bound, bound, allow_nan=False),) * 3)))


@st.composite
def disturbances(draw) -> Disturbance:
    kind = draw(st.sampled_from(["none", "uniform", "any"]))
    if kind == "none":
        return NO_DISTURBANCE
    if kind == "uniform":
        return uniform_disturbance(draw(st.floats(0.0, 5.0)), draw(st.floats(0.0, 10.0)), draw(st.floats(-4.0, 4.0)))
    return Disturbance(draw(vectors(5.0)), draw(vectors(5.0)), draw(st.floats(-10.0, 10.0)),
                       draw(st.floats(-1e3, 1e3)))


@st.composite
def models(draw) -> tuple[QuadrotorModel, QuadrotorModel]:
    params = draw(st.sampled_from([VEHICLE, LAGGED, dataclasses.replace(VEHICLE, configuration="cross")]))
    uncertainty = draw(st.sampled_from([EXACT_MODEL, Uncertainty(1.1, 1.1)])
                       | st.builds(Uncertainty, st.floats(0.5, 2.0), st.floats(0.5, 2.0)))
    disturbance = draw(disturbances())
    return QuadrotorModel(params, disturbance, uncertainty), QuadrotorModel(params, disturbance, uncertainty)


@st.composite
def states(draw) -> SimState:
    where = draw(st.sampled_from(["air", "ground", "touching down", "low"]))
    position = draw(vectors(50.0))
    velocity = draw(vectors(20.0))
    if where == "ground":  # resting on z = 0, perhaps still
        position, velocity = Vec3(position.x, position.y, 0.0), draw(st.sampled_from([Vec3(0.0, 0.0, 0.0), velocity]))
    elif where == "touching down":  # just above the ground, sinking
        position = Vec3(position.x, position.y, draw(st.floats(0.0, 0.05)))
        velocity = Vec3(velocity.x, velocity.y, -abs(velocity.z) - 0.1)
    elif where == "low":
        position = Vec3(position.x, position.y, draw(st.floats(-0.01, 0.5)))
    rates = draw(vectors(10.0))
    rotors = draw(st.tuples(*(st.floats(0.0, OMEGA_MAX),) * 4))
    on_ground = draw(st.booleans()) if where != "air" else False
    return SimState(VehicleState(position, velocity, draw(quaternions()), rates), rotors, on_ground)


commands = st.one_of(
    st.tuples(speeds, speeds, speeds, speeds),
    st.tuples(*(st.floats(0.8 * HOVER, 1.2 * HOVER),) * 4),  # near hover
    st.tuples(*(st.floats(0.0, 0.9 * HOVER),) * 4),  # thrust below weight: stays resting
)
dts = st.sampled_from([1e-3, 2e-3, 5e-4]) | st.floats(1e-5, 0.02)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pair=models(), state=states(), command=commands, t_s=st.floats(0.0, 100.0), steps=st.integers(1, 6), dt_s=dts)
def test_compiled_advance_equals_python_bit_for_bit(pair, state, command, t_s, steps, dt_s) -> None:
    _compiled_or_skip()
    model, reference = pair
    # WHEN the C and the Python advance the same state with the same command
    out, expected = c_and_python(model, reference, state, command, t_s, steps, dt_s)
    # THEN the C covered it (finite inputs) and every bit is the Python's
    assert out is not None
    assert bits(out) == bits(expected)
    assert type(out) is SimState and type(out.vehicle) is VehicleState
    assert type(out.vehicle.position_m) is Vec3 and type(out.vehicle.attitude) is Quat
    assert type(out.on_ground) is bool and type(out.rotor_speed_rad_s) is tuple


def test_a_flight_of_ticks_stays_bit_for_bit_through_lift_off_and_touch_down() -> None:
    _compiled_or_skip()
    # GIVEN a lagged, disturbed vehicle on the ground, the C and the Python each stepping their own state
    for params in (VEHICLE, LAGGED):
        model, reference = (QuadrotorModel(params, uniform_disturbance(2.0), Uncertainty(1.1, 1.1)) for _ in range(2))
        start = model.initial_state(VehicleState(Vec3(1.0, -2.0, 0.0), Vec3(0.0, 0.0, 0.0), Quat(1.0, 0.0, 0.0, 0.0),
                                                 Vec3(0.0, 0.0, 0.0)))
        c_state = py_state = start
        phases = {"rested": 0, "flew": 0, "landed": 0}
        # WHEN it rests, lifts off, climbs and drops back (1.6 s of 2 ms ticks)
        for k in range(800):
            command = (0.5 * HOVER,) * 4 if k < 100 else (1.3 * HOVER,) * 4 if k < 300 else (0.2 * HOVER,) * 4
            c_state = model.advance(c_state, command, k * 2e-3, 2, 1e-3)
            py_state = reference.advance_python(py_state, command, k * 2e-3, 2, 1e-3)
            # THEN each tick is the Python's, bit for bit
            assert bits(c_state) == bits(py_state), f"tick {k}"
            phases["rested" if k < 100 else "flew" if not c_state.on_ground else "landed"] += 1
        assert phases["flew"] > 0 and phases["landed"] > 0 and start.on_ground


# ----- what the C leaves to the Python --------------------------------------------------------------------


def test_what_the_c_does_not_cover_runs_in_python_with_the_same_outcome() -> None:
    c = _compiled_or_skip()
    model, reference = QuadrotorModel(VEHICLE), QuadrotorModel(VEHICLE)
    state = model.initial_state(VehicleState(Vec3(0.0, 0.0, 1.0), Vec3(0.0, 0.0, 0.0), Quat(1.0, 0.0, 0.0, 0.0),
                                             Vec3(0.0, 0.0, 0.0)))
    args = (model._lag_alpha[1], model._c_constants, model._c_disturbance)
    # GIVEN a NaN command (a non-finite result), no step, a zero quaternion, a state of arrays
    nan_command = (math.nan, HOVER, HOVER, HOVER)
    assert c.advance(state, nan_command, 0.0, 2, 1e-3, *args) is None
    assert bits(model.advance(state, nan_command, 0.0, 2, 1e-3)) == bits(reference.advance_python(state, nan_command,
                                                                                                   0.0, 2, 1e-3))
    assert c.advance(state, (HOVER,) * 4, 0.0, 0, 1e-3, *args) is None
    assert model.advance(state, (HOVER,) * 4, 0.0, 0, 1e-3) == state
    zero_q = state._replace(vehicle=state.vehicle._replace(attitude=Quat(0.0, 0.0, 0.0, 0.0)))
    assert c.advance(zero_q, (HOVER,) * 4, 0.0, 1, 1e-3, *args) is None
    with pytest.raises(ZeroDivisionError):  # THEN the Python raises what it always did
        model.advance(zero_q, (HOVER,) * 4, 0.0, 1, 1e-3)
    # AND Eq. 30 at an infinite time is math.sin's ValueError, from the Python
    disturbed = QuadrotorModel(VEHICLE, uniform_disturbance(3.0))
    assert disturbed._c_advance is not None
    with pytest.raises(ValueError):
        disturbed.advance(state, (HOVER,) * 4, math.inf, 1, 1e-3)


def test_small_ints_are_taken_as_the_python_takes_them() -> None:
    _compiled_or_skip()
    model, reference = QuadrotorModel(VEHICLE, uniform_disturbance(3.0)), QuadrotorModel(VEHICLE, uniform_disturbance(3.0))
    state = SimState(VehicleState(Vec3(0, 0, 0), Vec3(0, 0, 0), Quat(1, 0, 0, 0), Vec3(0, 0, 0)), (0, 0, 0, 0), True)
    out, expected = c_and_python(model, reference, state, (300, 300, 300, 300), 0, 2, 1e-3)
    assert out is not None and bits(out) == bits(expected)


def test_the_batch_backend_and_other_disturbances_step_in_python() -> None:
    _compiled_or_skip()
    assert QuadrotorModel(VEHICLE, ops=BATCH)._c_advance is None

    @dataclasses.dataclass(frozen=True)
    class Gusty(Disturbance):  # not Eq. 30: its accelerations are its own
        pass

    gusty = QuadrotorModel(VEHICLE, Gusty(Vec3(1.0, 0.0, 0.0)))
    assert gusty._c_advance is None
    gusty.set_disturbance(uniform_disturbance(1.0))
    assert gusty._c_advance is not None and gusty._c_disturbance is not None
    gusty.set_disturbance(NO_DISTURBANCE)
    assert gusty._c_advance is not None and gusty._c_disturbance is None


# ----- the paper's mission on both paths -------------------------------------------------------------------


@pytest.mark.parametrize("case", [CASE_I, CASE_II], ids=["case-i", "case-ii"])
def test_the_papers_mission_flies_the_same_flight_table_on_both_paths(case, monkeypatch) -> None:
    _compiled_or_skip()
    setup = flight_setup(case)
    python_steps = []
    reference = QuadrotorModel.advance_python

    def counted(self, *args):
        python_steps.append(1)
        return reference(self, *args)

    monkeypatch.setattr(QuadrotorModel, "advance_python", counted)
    # WHEN the whole mission is flown with the C step (and mixer, where built), then all in Python
    compiled = fly("hybrid", setup, vehicle=VEHICLE, record=True)
    c_fallbacks = len(python_steps)
    with dynamics.python_reference(), mixer.python_reference():
        python = fly("hybrid", setup, vehicle=VEHICLE, record=True)
    # THEN the C stepped every tick, and the flight tables are the same, bit for bit
    assert c_fallbacks == 0 and len(python_steps) > 10_000
    assert compiled.record.rows.shape == python.record.rows.shape
    assert compiled.record.rows.tobytes() == python.record.rows.tobytes()
    assert bits(SimState(compiled.final_state, (0.0,) * 4, False)) == bits(SimState(python.final_state, (0.0,) * 4,
                                                                                    False))


# ----- in use when built -----------------------------------------------------------------------------------


def test_the_extension_is_in_use_when_built() -> None:
    _compiled_or_skip()
    # GIVEN the built module, THEN a one-vehicle model steps through it
    assert dynamics.COMPILED_PHYSICS
    assert QuadrotorModel(VEHICLE)._c_advance is dynamics._compiled.advance
    assert Path(dynamics._compiled.__file__).parent == Path(dynamics.__file__).parent


def test_quadsitl_pure_python_selects_the_reference() -> None:
    _compiled_or_skip()
    code = "import sim.dynamics as d; from quadrotor.params import load_vehicle; " \
           "print(d.COMPILED_PHYSICS, d.QuadrotorModel(load_vehicle())._c_advance)"
    env = {**os.environ, "QUADSITL_PURE_PYTHON": "1", "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["False", "None"]
