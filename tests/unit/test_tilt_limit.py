"""The tilt limit (fcu.core.controllers.tilt_limit, PX4's MPC_TILTMAX_AIR) and its place in every controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcu.core.controllers import CONTROLLER_NAMES, TiltLimit, make_controller
from fcu.core.controllers.tilt_limit import limit_horizontal_acceleration, limit_tilt
from fcu.core.parameters import ParameterTable
from fcu.core.trajectory import TrajectorySample
from quadrotor.backend import BATCH, SCALAR
from quadrotor.params import load_vehicle
from quadrotor.state import at_rest
from quadrotor.vec import Vec3

VEHICLE = load_vehicle()
LIMIT = TiltLimit(math.radians(45.0), 0.12 * VEHICLE.max_thrust_n)
ZERO = Vec3(0.0, 0.0, 0.0)


def tilt_deg(v: Vec3) -> float:
    return math.degrees(math.atan2(math.hypot(v.x, v.y), v.z))


def test_a_vector_within_the_limit_is_unchanged():
    h = Vec3(0.3, -0.4, 2.0)
    assert limit_tilt(h, LIMIT, SCALAR) == h


def test_a_steeper_vector_keeps_its_vertical_part_and_direction_and_is_tilted_to_the_limit():
    h = Vec3(3.0, 4.0, 2.0)  # 68 deg from vertical
    out = limit_tilt(h, LIMIT, SCALAR)
    assert out.z == h.z  # altitude first, as PX4
    assert tilt_deg(out) == pytest.approx(45.0)
    assert math.atan2(out.y, out.x) == pytest.approx(math.atan2(h.y, h.x))


def test_a_vector_pointing_down_becomes_the_minimum_thrust_at_the_limit_tilt_towards_its_horizontal_part():
    out = limit_tilt(Vec3(-1.0, 0.0, -0.5), LIMIT, SCALAR)
    assert math.hypot(*out) == pytest.approx(LIMIT.min_thrust_n)  # MPC_THR_MIN of the maximum
    assert tilt_deg(out) == pytest.approx(45.0) and out.x < 0.0


def test_batch_and_scalar_limits_agree():
    rng = np.random.default_rng(4)
    xs, ys, zs = rng.uniform(-5.0, 5.0, (3, 64))
    batch = limit_tilt(Vec3(xs, ys, zs), LIMIT, BATCH)
    for i in range(64):
        one = limit_tilt(Vec3(float(xs[i]), float(ys[i]), float(zs[i])), LIMIT, SCALAR)
        assert (batch.x[i], batch.y[i], batch.z[i]) == pytest.approx(tuple(one))


def test_the_pid_horizontal_acceleration_is_scaled_so_its_small_angle_tilt_stays_within_the_limit():
    ax, ay = limit_horizontal_acceleration(30.0, -40.0, 9.81, LIMIT, SCALAR)
    assert math.hypot(ax, ay) / 9.81 == pytest.approx(LIMIT.max_tilt_rad)
    assert math.atan2(ay, ax) == pytest.approx(math.atan2(-40.0, 30.0))
    assert limit_horizontal_acceleration(1.0, 2.0, 9.81, LIMIT, SCALAR) == (1.0, 2.0)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_every_controller_is_unlimited_by_default_and_limited_when_asked(name):
    # GIVEN a vehicle hovering 14 m behind a reference that moves away at 11 m/s
    state = at_rest(Vec3(0.0, 0.0, 2.0))
    far = TrajectorySample(Vec3(10.0, -10.0, 2.0), Vec3(8.0, -8.0, 0.0), ZERO, ZERO, ZERO, 0.3, 0.0, 0.0)
    # WHEN the position loop runs once, unlimited (the paper's law) and with MPC_TILTMAX_AIR 45 deg
    free = make_controller(name, VEHICLE)
    assert free.tilt_limit is None
    limited = make_controller(name, VEHICLE, tilt_limit=LIMIT)
    t_free = free.position_update(state, far, 0.01)
    t_limited = limited.position_update(state, far, 0.01)
    # THEN the unlimited desired attitude tilts beyond 45 deg, the limited one not, towards the same side
    tilt_free = math.degrees(math.acos(t_free.attitude.m33))
    tilt_limited = math.degrees(math.acos(t_limited.attitude.m33))
    assert tilt_free > 45.0 + 1.0
    assert tilt_limited <= 45.0 + 1e-9
    assert t_limited.attitude.m13 * t_free.attitude.m13 > 0.0 and t_limited.attitude.m23 * t_free.attitude.m23 > 0.0


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_a_limit_does_nothing_where_the_law_stays_within_it(name):
    state = at_rest(Vec3(0.0, 0.0, 2.0))
    near = TrajectorySample(Vec3(0.2, 0.1, 2.1), ZERO, ZERO, ZERO, ZERO, 0.0, 0.0, 0.0)
    free = make_controller(name, VEHICLE).position_update(state, near, 0.01)
    limited = make_controller(name, VEHICLE, tilt_limit=LIMIT).position_update(state, near, 0.01)
    assert limited == free


def test_the_limit_is_read_from_px4_parameters_and_refuses_angles_outside_px4_s_range():
    table = ParameterTable.with_gains()
    limit = TiltLimit.from_parameters(table, VEHICLE.max_thrust_n)
    assert limit == TiltLimit(math.radians(45.0), 0.12 * VEHICLE.max_thrust_n)
    with pytest.raises(ValueError, match="MPC_TILTMAX_AIR"):
        TiltLimit(math.radians(10.0), 1.0)
    with pytest.raises(ValueError, match="MPC_THR_MIN"):
        TiltLimit(math.radians(45.0), 0.0)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_a_limited_controller_gives_the_same_numbers_for_one_vehicle_and_for_a_batch(name):
    rng = np.random.default_rng(7)
    n = 16
    px, py = rng.uniform(-15.0, 15.0, (2, n))
    scalar_targets = []
    for i in range(n):
        c = make_controller(name, VEHICLE, tilt_limit=LIMIT)
        state = at_rest(Vec3(float(px[i]), float(py[i]), 2.0))
        scalar_targets.append(c.position_update(state, TrajectorySample(Vec3(0.0, 0.0, 2.0), Vec3(3.0, 0.0, 0.0), ZERO,
                                                                        ZERO, ZERO, 0.2, 0.0, 0.0), 0.01))
    batch = make_controller(name, VEHICLE, ops=BATCH, tilt_limit=LIMIT)
    arrays = at_rest(Vec3(0.0, 0.0, 0.0))
    state = type(arrays)(Vec3(px, py, np.full(n, 2.0)), *(type(part)(*(np.full(n, float(v)) for v in part))
                                                          for part in arrays[1:]))
    zeros = np.zeros(n)
    ref = TrajectorySample(Vec3(zeros, zeros, zeros + 2.0), Vec3(zeros + 3.0, zeros, zeros), Vec3(zeros, zeros, zeros),
                           Vec3(zeros, zeros, zeros), Vec3(zeros, zeros, zeros), zeros + 0.2, zeros, zeros)
    target = batch.position_update(state, ref, 0.01)
    for i, one in enumerate(scalar_targets):
        assert [c[i] for c in target.thrust_vector_n] == pytest.approx(list(one.thrust_vector_n))
        assert [c[i] for c in target.attitude] == pytest.approx(list(one.attitude))
