"""Tests of the simulated vehicle (sim.dynamics, quadrotor.disturbance) and its parameters.

Eq. 1 (translation), 4 (rotation), 5-7 (rotor forces and torques), 11, 12 (disturbances),
30 (harmonic disturbance), the ground plane and the optional motor lag of docs/paper.md.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadrotor.backend import BATCH, SCALAR
from quadrotor.disturbance import Disturbance, Uncertainty, uniform_disturbance
from quadrotor.params import VehicleParams, allocation_matrix, load_vehicle
from quadrotor.rotation import QUAT_IDENTITY, Quat
from quadrotor.state import VehicleState, at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel, SimState

VEHICLE = load_vehicle()
DT = 1e-3  # s, the physics step of LoopRates


def hover_speed(p: VehicleParams = VEHICLE) -> float:
    return p.hover_rotor_speed_rad_s


def run(model: QuadrotorModel, state: SimState, command, duration_s: float, dt_s: float = DT, t0_s: float = 0.0):
    """Step ``model`` with a held command; returns the list of states (first = ``state``)."""
    states = [state]
    for k in range(round(duration_s / dt_s)):
        state = model.step(state, command, t0_s + k * dt_s, dt_s)
        states.append(state)
    return states


def flat(s: SimState) -> np.ndarray:
    v = s.vehicle
    return np.array([*v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s, *s.rotor_speed_rad_s], dtype=float)


def thrust_speed(fraction_of_weight: float, p: VehicleParams = VEHICLE) -> float:
    """Equal rotor speed giving ``fraction_of_weight`` of the weight in total."""
    return math.sqrt(fraction_of_weight * p.weight_n / (4.0 * p.thrust_coefficient))


# ----- parameters --------------------------------------------------------------------------------


def test_paper_vehicle_matches_paper_md_table() -> None:
    # GIVEN the shipped vehicle (docs/paper.md "Vehicle (Table 1 reconstruction)")
    p = VEHICLE
    # THEN hover is 2688 rpm and the range tops at 3801 rpm (m g / 2 per rotor: thrust/weight 2)
    assert p.hover_rotor_speed_rad_s * 60 / (2 * math.pi) == pytest.approx(2688, abs=2)
    assert p.rotor_speed_max_rad_s * 60 / (2 * math.pi) == pytest.approx(3801, abs=1)
    assert p.max_thrust_to_weight == pytest.approx(2.0, rel=1e-3)
    assert p.mass_kg == 0.18 and p.configuration == "plus" and p.motor_time_constant_s == 0.0


# ----- hover, free fall, ground ------------------------------------------------------------------


def test_hover_at_hover_speed_stays_put() -> None:
    # GIVEN the vehicle airborne at 10 m, level, at rest, all rotors at the hover speed
    model = QuadrotorModel(VEHICLE)
    state = model.initial_state(at_rest(Vec3(1.0, -2.0, 10.0)))
    assert not state.on_ground
    # WHEN it flies 5 s
    final = run(model, state, (hover_speed(),) * 4, 5.0)[-1]
    # THEN it has drifted less than 1 um and is still level and still
    drift = np.subtract(final.vehicle.position_m, (1.0, -2.0, 10.0))
    assert np.linalg.norm(drift) < 1e-6
    np.testing.assert_allclose(final.vehicle.attitude, QUAT_IDENTITY, atol=1e-12)
    np.testing.assert_allclose(final.vehicle.body_rate_rad_s, 0.0, atol=1e-12)


def test_free_fall_with_rotors_off_until_the_ground() -> None:
    # GIVEN the vehicle at rest at 10 m with the rotors off
    model = QuadrotorModel(VEHICLE)
    g = VEHICLE.gravity_m_s2
    states = run(model, model.initial_state(at_rest(Vec3(0.0, 0.0, 10.0))), (0.0,) * 4, 2.0)
    t_ground = math.sqrt(2 * 10.0 / g)  # 1.428 s
    for k, s in enumerate(states):
        t = k * DT
        z, vz = s.vehicle.position_m.z, s.vehicle.velocity_m_s.z
        if t < t_ground - DT:
            # THEN before the ground z = z0 - g t^2 / 2 (RK4 is exact on a quadratic)
            assert z == pytest.approx(10.0 - 0.5 * g * t * t, abs=1e-9)
            assert vz == pytest.approx(-g * t, abs=1e-9)
            assert not s.on_ground
        elif t > t_ground + DT:
            # THEN after it the vehicle lies on the ground, stopped
            assert z == 0.0 and vz == 0.0 and s.on_ground


def test_starts_landed_and_rests_with_thrust_below_weight() -> None:
    # GIVEN the vehicle on the ground (z = 0) at yaw 0.5 rad
    model = QuadrotorModel(VEHICLE)
    attitude = Quat(math.cos(0.25), 0.0, 0.0, math.sin(0.25))
    state = model.initial_state(at_rest(Vec3(3.0, 4.0, 0.0), attitude))
    assert state.on_ground
    # WHEN its rotors give 90 % of the weight, with a roll and a yaw torque on top
    w = thrust_speed(0.9)
    states = run(model, state, (w, w * 1.02, w, w * 0.97), 2.0)
    # THEN it does not sink or move: z == 0 exactly, same x, y, attitude, no velocity or rates
    for s in states:
        assert s.on_ground
        assert s.vehicle.position_m == (3.0, 4.0, 0.0)
        assert s.vehicle.velocity_m_s == (0.0, 0.0, 0.0)
        assert s.vehicle.body_rate_rad_s == (0.0, 0.0, 0.0)
        np.testing.assert_allclose(s.vehicle.attitude, attitude, atol=1e-15)


def test_lifts_off_above_weight() -> None:
    # GIVEN the vehicle on the ground
    model = QuadrotorModel(VEHICLE)
    g = VEHICLE.gravity_m_s2
    state = model.initial_state(at_rest(Vec3(0.0, 0.0, 0.0)))
    # WHEN its rotors give 120 % of the weight for 1 s
    states = run(model, state, (thrust_speed(1.2),) * 4, 1.0)
    # THEN it leaves the ground at once and climbs with a = 0.2 g
    assert not states[1].on_ground
    assert states[-1].vehicle.position_m.z == pytest.approx(0.5 * 0.2 * g * 1.0**2, rel=1e-9)


def test_lands_and_stops() -> None:
    # GIVEN the vehicle climbing for 1 s at 120 % of the weight, drifting sideways
    model = QuadrotorModel(VEHICLE)
    start = VehicleState(Vec3(0.0, 0.0, 0.0), Vec3(0.5, -0.2, 0.0), QUAT_IDENTITY, Vec3(0.0, 0.0, 0.0))
    climb = run(model, model.initial_state(start), (thrust_speed(1.2),) * 4, 1.0)
    assert climb[-1].vehicle.position_m.z > 0.9
    # WHEN the rotors are cut for 2 s
    fall = run(model, climb[-1], (0.0,) * 4, 2.0, t0_s=1.0)
    touchdown = next(i for i, s in enumerate(fall) if s.on_ground)
    # THEN it lands, stops (no bounce, no sliding) and stays there
    resting = fall[touchdown].vehicle
    assert resting.position_m.z == 0.0
    for s in fall[touchdown:]:
        assert s.on_ground
        assert s.vehicle.position_m == resting.position_m
        assert s.vehicle.velocity_m_s == (0.0, 0.0, 0.0)
    assert all(s.vehicle.position_m.z > 0.0 for s in fall[:touchdown])


# ----- rotors ------------------------------------------------------------------------------------


def test_rotor_command_outside_the_range_acts_like_the_limit() -> None:
    # GIVEN the vehicle airborne
    model = QuadrotorModel(VEHICLE)
    state = model.initial_state(at_rest(Vec3(0.0, 0.0, 50.0)))
    top, bottom = VEHICLE.rotor_speed_max_rad_s, VEHICLE.rotor_speed_min_rad_s
    # WHEN rotors are commanded above the maximum and below the minimum (negative)
    over = run(model, state, (1.5 * top, 10.0 * top, -100.0, top), 0.2)
    at_limits = run(model, state, (top, top, bottom, top), 0.2)
    # THEN the actual speeds are the limits and the flight is that of a command at the limits
    assert over[-1].rotor_speed_rad_s == (top, top, bottom, top)
    for a, b in zip(over, at_limits):
        np.testing.assert_array_equal(flat(a), flat(b))


@pytest.mark.parametrize("dt_s", [1e-3, 2.5e-4])
def test_motor_lag_is_first_order(dt_s: float) -> None:
    # GIVEN motors with a 50 ms time constant, at rest, airborne
    tau = 0.05
    model = QuadrotorModel(dataclasses.replace(VEHICLE, motor_time_constant_s=tau))
    state = model.initial_state(at_rest(Vec3(0.0, 0.0, 50.0)))
    command = (300.0, 200.0, 100.0, 1e6)  # the last is clipped to the maximum first
    # WHEN the command is held for tau and 3 tau
    states = run(model, state, command, 3 * tau, dt_s)
    at_tau = states[round(tau / dt_s)].rotor_speed_rad_s
    at_3tau = states[-1].rotor_speed_rad_s
    targets = np.minimum(command, VEHICLE.rotor_speed_max_rad_s)
    # THEN the speeds reach 1 - 1/e = 63.2 % of the step at tau and 95.0 % at 3 tau, whatever dt
    np.testing.assert_allclose(at_tau, targets * (1 - math.exp(-1)), rtol=1e-12)
    np.testing.assert_allclose(at_3tau, targets * (1 - math.exp(-3)), rtol=1e-12)
    # and never overshoot
    assert all(np.all(np.asarray(s.rotor_speed_rad_s) <= targets + 1e-9) for s in states)


def test_motor_lag_from_a_running_speed_down_to_a_lower_command() -> None:
    # GIVEN motors with a 20 ms lag, running at hover
    tau = 0.02
    model = QuadrotorModel(dataclasses.replace(VEHICLE, motor_time_constant_s=tau))
    w0 = hover_speed()
    state = SimState(at_rest(Vec3(0.0, 0.0, 50.0)), (w0,) * 4, False)
    # WHEN 100 rad/s is commanded for tau
    s = run(model, state, (100.0,) * 4, tau)[-1]
    # THEN w(tau) = c + (w0 - c) / e
    np.testing.assert_allclose(s.rotor_speed_rad_s, 100.0 + (w0 - 100.0) * math.exp(-1), rtol=1e-12)


def _eq5(p: VehicleParams, speeds) -> np.ndarray:
    """Eq. 5 and 6 written out: (U2x, U2y, U2z) from rotor speeds; cross uses arm l / sqrt(2) (docs/paper.md)."""
    f = [p.thrust_coefficient * w * w for w in speeds]
    tau = [p.torque_coefficient * w * w for w in speeds]
    c = 0.0 if p.configuration == "plus" else 1.0
    arm = p.arm_length_m if c == 0.0 else p.arm_length_m / math.sqrt(2.0)
    return np.array([
        arm * (c * (f[0] - f[2]) + f[1] - f[3]),
        arm * (c * (f[1] - f[3]) + f[2] - f[0]),
        tau[0] - tau[1] + tau[2] - tau[3],
    ])  # fmt: skip


# Patterns of +-d on Omega_i^2 that give one torque component only (Eq. 5) and its sign.
TORQUE_PATTERNS = [
    ("plus", 0, (0, +1, 0, -1)),  # roll: F2 > F4
    ("plus", 1, (-1, 0, +1, 0)),  # pitch: F3 > F1
    ("plus", 2, (+1, -1, +1, -1)),  # yaw: clockwise rotors 1, 3 faster -> counter-clockwise body
    ("cross", 0, (+1, +1, -1, -1)),
    ("cross", 1, (-1, +1, +1, -1)),
    ("cross", 2, (+1, -1, +1, -1)),
]


@pytest.mark.parametrize(("configuration", "axis", "pattern"), TORQUE_PATTERNS,
                         ids=[f"{c}-{'xyz'[a]}" for c, a, _ in TORQUE_PATTERNS])
def test_rotor_speed_differences_spin_the_body_as_eq5_says(configuration: str, axis: int, pattern: tuple) -> None:
    # GIVEN a hovering vehicle of this configuration, level and still
    p = dataclasses.replace(VEHICLE, configuration=configuration)
    model = QuadrotorModel(p)
    state = model.initial_state(at_rest(Vec3(0.0, 0.0, 50.0)))
    # WHEN Omega_i^2 = hover^2 + d * pattern_i (total thrust unchanged) is held for 20 ms
    d = 0.05 * hover_speed(p) ** 2
    speeds = tuple(math.sqrt(hover_speed(p) ** 2 + d * k) for k in pattern)
    torque = _eq5(p, speeds)
    assert torque[axis] > 0.0 and np.count_nonzero(np.abs(torque) > 1e-12) == 1
    final = run(model, state, speeds, 0.02)[-1]
    # THEN the body turns the positive way about that axis only, at U2 / I (Eq. 4: omega x I omega = 0
    # while one rate is non-zero), and the wrench is Eq. 7's
    omega = np.array(final.vehicle.body_rate_rad_s)
    expected = np.zeros(3)
    expected[axis] = torque[axis] / p.inertia_kg_m2[axis] * 0.02
    np.testing.assert_allclose(omega, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(model.wrench(speeds)[1:], torque, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(allocation_matrix(p) @ np.square(speeds), [4 * p.thrust_coefficient * hover_speed(p) ** 2, *torque],
                               rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(("configuration", "pattern"), [("plus", (-1, 0, +1, 0)), ("cross", (-1, +1, +1, -1))])
def test_rear_rotors_faster_moves_the_vehicle_forward(configuration: str, pattern: tuple) -> None:
    # GIVEN a hovering vehicle (paper section 2: plus moves along x with rotors 1, 3 different; cross
    # with (NW, SW) = rotors 2, 3 faster than (NE, SE) = rotors 1, 4)
    p = dataclasses.replace(VEHICLE, configuration=configuration)
    model = QuadrotorModel(p)
    d = 0.02 * hover_speed(p) ** 2
    speeds = tuple(math.sqrt(hover_speed(p) ** 2 + d * k) for k in pattern)
    # WHEN the rear rotors run faster for 50 ms, then all rotors equal for 250 ms
    s = run(model, model.initial_state(at_rest(Vec3(0.0, 0.0, 50.0))), speeds, 0.05)[-1]
    s = run(model, s, (hover_speed(p),) * 4, 0.25, t0_s=0.05)[-1]
    # THEN the nose went down (positive pitch) and the vehicle accelerates along +x, not along y
    assert s.vehicle.velocity_m_s.x > 0.05
    assert abs(s.vehicle.velocity_m_s.y) < 1e-9


# ----- disturbance and uncertainty ---------------------------------------------------------------


def test_eq30_disturbance_adds_a_sinusoid_to_the_acceleration() -> None:
    # GIVEN two hovering vehicles, one with Delta_1 = A sin(w t + phase) (Eq. 30) on the position states
    a, w, phase = Vec3(0.8, -0.5, 0.3), 1.7, 0.4
    clean = QuadrotorModel(VEHICLE)
    disturbed = QuadrotorModel(VEHICLE, Disturbance(a, Vec3(0.0, 0.0, 0.0), w, phase))
    state = clean.initial_state(at_rest(Vec3(0.0, 0.0, 50.0)))
    # WHEN both fly 3 s with the same rotor speeds
    T = 3.0
    s0 = run(clean, state, (hover_speed(),) * 4, T)[-1]
    s1 = run(disturbed, state, (hover_speed(),) * 4, T)[-1]
    # THEN the difference is the integral of A sin(w t + phase): once for velocity, twice for position
    dv = np.subtract(s1.vehicle.velocity_m_s, s0.vehicle.velocity_m_s)
    dp = np.subtract(s1.vehicle.position_m, s0.vehicle.position_m)
    amp = np.array(a)
    np.testing.assert_allclose(dv, amp * (math.cos(phase) - math.cos(w * T + phase)) / w, atol=1e-10)
    np.testing.assert_allclose(dp, amp * (T * math.cos(phase) - (math.sin(w * T + phase) - math.sin(phase)) / w) / w,
                               atol=1e-10)
    # and the attitude is untouched
    np.testing.assert_allclose(s1.vehicle.attitude, s0.vehicle.attitude, atol=1e-15)


def test_eq30_angular_disturbance_adds_to_the_body_rate() -> None:
    # GIVEN a hovering vehicle with Delta_2 = B sin(w t) on roll only (Eq. 12)
    b, w = 2.0, 3.0
    model = QuadrotorModel(VEHICLE, Disturbance(Vec3(0.0, 0.0, 0.0), Vec3(b, 0.0, 0.0), w, 0.0))
    # WHEN it flies 1 s
    T = 1.0
    s = run(model, model.initial_state(at_rest(Vec3(0.0, 0.0, 50.0))), (hover_speed(),) * 4, T)[-1]
    # THEN p = B (1 - cos w t) / w, q = r = 0 (gyroscopic terms vanish with one rate)
    np.testing.assert_allclose(s.vehicle.body_rate_rad_s, (b * (1 - math.cos(w * T)) / w, 0.0, 0.0), atol=1e-10)


def test_uniform_disturbance_has_the_requested_magnitude() -> None:
    # GIVEN case (ii)'s |Delta| <= 3, WHEN built THEN |A| = 3 on both the position and the attitude states
    d = uniform_disturbance(3.0)
    assert math.hypot(*d.linear_amplitude_m_s2) == pytest.approx(3.0)
    assert math.hypot(*d.angular_amplitude_rad_s2) == pytest.approx(3.0)
    assert math.hypot(*d.linear(math.pi / 2)) == pytest.approx(3.0)


def test_mass_and_inertia_uncertainty_change_the_response() -> None:
    # GIVEN a true vehicle 25 % heavier, with twice the inertia, flown at the nominal hover speed plus a roll torque
    unc = Uncertainty(mass_factor=1.25, inertia_factor=2.0)
    g = VEHICLE.gravity_m_s2
    d = 0.05 * hover_speed() ** 2
    speeds = (hover_speed(), math.sqrt(hover_speed() ** 2 + d), hover_speed(), math.sqrt(hover_speed() ** 2 - d))
    nominal = QuadrotorModel(VEHICLE)
    heavy = QuadrotorModel(VEHICLE, uncertainty=unc)
    start = nominal.initial_state(at_rest(Vec3(0.0, 0.0, 50.0)))
    # WHEN both fly 20 ms
    T = 0.02
    sn, sh = run(nominal, start, speeds, T)[-1], run(heavy, start, speeds, T)[-1]
    # THEN the heavy one sinks at g (1/1.25 - 1) (the nominal one holds) and rolls at half the rate
    assert sn.vehicle.position_m.z == pytest.approx(50.0, abs=1e-6)
    assert sh.vehicle.position_m.z - 50.0 == pytest.approx(0.5 * g * (1 / 1.25 - 1) * T**2, rel=1e-3)
    assert sh.vehicle.body_rate_rad_s.x == pytest.approx(0.5 * sn.vehicle.body_rate_rad_s.x, rel=1e-9)
    # and the model built from VehicleParams.with_uncertainty flies identically
    same = QuadrotorModel(VEHICLE.with_uncertainty(1.25, 2.0))
    np.testing.assert_array_equal(flat(run(same, start, speeds, T)[-1]), flat(sh))


# ----- integrator --------------------------------------------------------------------------------


def test_rk4_converges_with_order_4() -> None:
    # GIVEN a tumbling, accelerating vehicle (all three rates, gyroscopic coupling, unequal rotors,
    # time-varying disturbance on all states), airborne for the whole run
    dist = Disturbance(Vec3(0.5, -0.3, 0.2), Vec3(2.0, -1.0, 1.5), 3.0, 0.4)
    model = QuadrotorModel(VEHICLE, dist)
    q = np.array([0.9, 0.2, -0.3, 0.25])
    q /= np.linalg.norm(q)
    start = model.initial_state(VehicleState(Vec3(1.0, 2.0, 20.0), Vec3(1.0, -0.5, 0.3), Quat(*q), Vec3(3.0, -2.0, 4.0)))
    command = (330.0, 250.0, 300.0, 270.0)
    T = 0.5

    def final(dt: float) -> np.ndarray:
        return flat(run(model, start, command, T, dt)[-1])

    # WHEN it is integrated with halving steps against a 1/8192 s reference
    reference = final(T / 8192)
    errors = [np.abs(final(T / n) - reference).max() for n in (16, 32, 64, 128)]
    # THEN the error falls 16-fold per halving (order 4 measured 3.94 .. 3.99)
    orders = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert all(3.7 < o < 4.3 for o in orders), orders
    assert errors[-1] < 1e-6


# ----- SCALAR and BATCH --------------------------------------------------------------------------


def test_scalar_and_batch_give_identical_trajectories() -> None:
    # GIVEN three vehicles: one tumbling in the air, one landing (rotors cut at 0.3 m), one resting
    # on the ground with thrust below weight; each its own disturbance, and motor lag
    p = dataclasses.replace(VEHICLE, motor_time_constant_s=0.01)
    starts = [
        VehicleState(Vec3(0.0, 0.0, 20.0), Vec3(1.0, 0.0, 0.0), Quat(0.9, 0.3, -0.2, 0.1), Vec3(2.0, -1.0, 0.5)),
        VehicleState(Vec3(1.0, 2.0, 0.3), Vec3(0.2, 0.0, -1.0), QUAT_IDENTITY, Vec3(0.0, 0.0, 0.0)),
        at_rest(Vec3(-1.0, 0.0, 0.0), Quat(math.cos(0.3), 0.0, 0.0, math.sin(0.3))),
    ]
    starts[0] = starts[0]._replace(attitude=Quat(*(np.array(starts[0].attitude) / np.linalg.norm(starts[0].attitude))))
    commands = [(330.0, 250.0, 300.0, 270.0), (0.0, 0.0, 0.0, 0.0), (200.0, 210.0, 190.0, 200.0)]
    amps = [(0.5, -0.3, 0.2), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)]
    freqs, phases = [3.0, 1.0, 0.5], [0.4, 0.0, 1.0]
    scalar_runs = []
    for s0, cmd, amp, w, ph in zip(starts, commands, amps, freqs, phases):
        model = QuadrotorModel(p, Disturbance(Vec3(*amp), Vec3(*amp), w, ph), ops=SCALAR)
        scalar_runs.append([flat(s) for s in run(model, model.initial_state(s0), cmd, 0.6)])
    # WHEN the same three fly as one batch of (3,) arrays
    col = np.array  # components of the batch

    def stack(parts) -> tuple:
        return tuple(col([float(v) for v in comp]) for comp in zip(*parts))

    batch_start = VehicleState(*(type(part)(*stack([s[i] for s in starts])) for i, part in enumerate(starts[0])))
    batch_cmd = stack(commands)
    amp_b = Vec3(*stack(amps))
    model_b = QuadrotorModel(p, Disturbance(amp_b, amp_b, col(freqs), col(phases)), ops=BATCH)
    batch_run = run(model_b, model_b.initial_state(batch_start), batch_cmd, 0.6)
    # THEN every vehicle follows its scalar trajectory (to the last bits of numpy vs math sin/cos),
    # and the ground contact agrees
    for k, sb in enumerate(batch_run):
        b = np.array([np.asarray(c, dtype=float) for c in flat_parts(sb)])  # (17, 3)
        for i in range(3):
            np.testing.assert_allclose(b[:, i], scalar_runs[i][k], rtol=1e-12, atol=1e-12)
    assert list(batch_run[-1].on_ground) == [False, True, True]


def flat_parts(s: SimState) -> list:
    v = s.vehicle
    return [*v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s, *s.rotor_speed_rad_s]
