"""Tests of the autopilot core: mixer (Eq. 7), the hybrid's boundary layer (Eq. 19-23), the
desired attitude (Eq. 25, Lee et al.), the flatness feed-forward, the non-finite guard, and the
settings files (vehicle, gains).
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from fcu.core import trajectory
from fcu.core.controllers import CONTROLLER_NAMES, AttitudeTarget, Wrench, load_gains, make_controller
from fcu.core.controllers.base import SAFE_THRUST_FRACTION
from fcu.core.controllers.flatness import body_rates_from_flatness, rotation_des_lee, rotation_des_zxy
from fcu.core.controllers.gains import SlidingModeGains
from fcu.core.controllers.sliding_mode import BoundaryLayer, HybridController, SmcErlController
from fcu.core.mixer import Mixer
from fcu.core.trajectory import MinimumSnapTrajectory, TrajectorySample
from quadrotor import config
from quadrotor.backend import BATCH, SCALAR
from quadrotor.config import ConfigError
from quadrotor.params import allocation_matrix, load_vehicle
from quadrotor.rotation import Quat, euler_zxy_from_rotation, is_rotation, rotation_from_euler_zxy
from quadrotor.state import VehicleState
from quadrotor.vec import Mat3, Vec3

VEHICLE = load_vehicle()
HYBRID_GAINS: SlidingModeGains = load_gains("hybrid")
NAN, INF = math.nan, math.inf


@cache
def paper_trajectory() -> MinimumSnapTrajectory:
    return trajectory.paper_trajectory()


def as_np(m: Mat3) -> np.ndarray:
    return np.array(m, dtype=float).reshape(3, 3)


def as_mat3(a: np.ndarray) -> Mat3:
    return Mat3(*np.asarray(a, dtype=float).ravel().tolist())


def quat_of(r: np.ndarray) -> Quat:
    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return Quat(w, x, y, z)


def state_with_error(ref: TrajectorySample, e, e_dot, attitude: Quat = Quat(1.0, 0.0, 0.0, 0.0),
                     rates=(0.0, 0.0, 0.0)) -> VehicleState:
    """The vehicle at r = r_des - e, v = v_des - e_dot (e = desired - actual, Eq. 13)."""
    p = Vec3(*(r - x for r, x in zip(ref.position, e)))
    v = Vec3(*(r - x for r, x in zip(ref.velocity, e_dot)))
    return VehicleState(p, v, attitude, Vec3(*rates))


def batch_of(states: list[VehicleState]) -> VehicleState:
    """N single-vehicle states as one state of (N,) arrays."""
    return VehicleState(*(type(part)(*(np.array([float(s[i][j]) for s in states]) for j in range(len(part))))
                          for i, part in enumerate(states[0])))


def wrench_array(w: Wrench) -> np.ndarray:
    return np.array([np.asarray(w.thrust_n, dtype=float), *(np.asarray(c, dtype=float) for c in w.torque_nm)])


# ----- mixer (Eq. 7) -----------------------------------------------------------------------------


@pytest.mark.parametrize("configuration", ["plus", "cross"])
def test_mixer_inverts_eq7_when_unsaturated(configuration: str) -> None:
    # GIVEN the mixer of a plus or cross vehicle and wrenches near hover
    p = dataclasses.replace(VEHICLE, configuration=configuration)
    mixer = Mixer(p)
    rng = np.random.default_rng(11)
    for _ in range(50):
        u1 = rng.uniform(0.6, 1.4) * p.weight_n
        torque = rng.uniform(-1.0, 1.0, 3) * np.array([2e-3, 2e-3, 2e-4])
        # WHEN it is mixed
        cmd = mixer.mix(Wrench(u1, Vec3(*torque), True))
        # THEN Eq. 7 applied to the speeds gives the wrench back; nothing is clipped
        assert not cmd.saturated
        np.testing.assert_allclose(allocation_matrix(p) @ np.square(cmd.speed_rad_s), [u1, *torque], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(cmd.requested_rad_s, cmd.speed_rad_s, rtol=1e-15)


@pytest.mark.parametrize("configuration", ["plus", "cross"])
def test_mixer_clips_and_reports_when_saturated(configuration: str) -> None:
    # GIVEN the mixer of a plus or cross vehicle
    p = dataclasses.replace(VEHICLE, configuration=configuration)
    mixer = Mixer(p, mode="clip")
    lo, hi = p.rotor_speed_min_rad_s, p.rotor_speed_max_rad_s
    cases = [
        Wrench(3.0 * p.max_thrust_n, Vec3(0.0, 0.0, 0.0), True),  # more thrust than the rotors have
        Wrench(p.weight_n, Vec3(0.2, 0.0, 0.0), True),  # a roll torque asking for negative Omega^2
        Wrench(p.weight_n, Vec3(0.0, -0.2, 0.01), True),
        Wrench(-1.0, Vec3(0.0, 0.0, 0.0), True),  # negative thrust
    ]
    for w in cases:
        # WHEN it is mixed
        cmd = mixer.mix(w)
        # THEN the clip is reported, the speeds sent are inside the range, and the request shows what
        # Eq. 7 asked for (beyond the range)
        assert cmd.saturated
        assert all(lo <= s <= hi for s in cmd.speed_rad_s)
        assert any(r > hi or r < lo for r in cmd.requested_rad_s)
        for s, r in zip(cmd.speed_rad_s, cmd.requested_rad_s):
            assert s == pytest.approx(min(max(r, lo), hi), rel=1e-12, abs=1e-12)
    # and a full-thrust request puts every rotor at the maximum
    assert mixer.mix(cases[0]).speed_rad_s == pytest.approx((hi,) * 4, rel=1e-12)


def test_mixer_batch_matches_scalar() -> None:
    # GIVEN wrenches some of which saturate
    wrenches = [Wrench(VEHICLE.weight_n, Vec3(1e-3, -5e-4, 1e-4), True),
                Wrench(3.0 * VEHICLE.max_thrust_n, Vec3(0.0, 0.0, 0.0), True),
                Wrench(VEHICLE.weight_n, Vec3(0.2, 0.0, 0.0), True)]
    # WHEN mixed one by one (SCALAR) and at once (BATCH)
    scalar = [Mixer(VEHICLE, SCALAR).mix(w) for w in wrenches]
    batch = Mixer(VEHICLE, BATCH).mix(Wrench(np.array([w.thrust_n for w in wrenches]),
                                             Vec3(*(np.array([w.torque_nm[i] for w in wrenches]) for i in range(3))),
                                             True))
    # THEN they agree, with one saturation flag per vehicle
    assert list(batch.saturated) == [s.saturated for s in scalar] == [False, True, True]
    for k, s in enumerate(scalar):
        np.testing.assert_allclose([c[k] for c in batch.speed_rad_s], s.speed_rad_s, rtol=1e-14)
        np.testing.assert_allclose([c[k] for c in batch.requested_rad_s], s.requested_rad_s, rtol=1e-14)


# ----- the hybrid: boundary layer (Eq. 19) and its collapse to C S -------------------------------


def expected_h_inside_layer(ref: TrajectorySample, e, e_dot, c: float) -> np.ndarray:
    """docs/paper.md: inside the layer h = m (r_dd_des + 2 C e_dot + C^2 e + g e3) (gamma_2 = 0)."""
    m, g = VEHICLE.mass_kg, VEHICLE.gravity_m_s2
    return m * (np.array(ref.acceleration) + 2 * c * np.array(e_dot) + c * c * np.array(e) + [0.0, 0.0, g])


def test_inside_the_layer_the_hybrid_position_law_is_critically_damped_pd() -> None:
    # GIVEN the hybrid and a sequence of small errors, |S| = |e_dot + C e| below the layer
    # phi >= (F + eta)/(C - K) = 3.5/3 = 1.17 m/s
    c = HYBRID_GAINS.c_position
    ctrl = HybridController(VEHICLE, HYBRID_GAINS)
    traj = paper_trajectory()
    rng = np.random.default_rng(5)
    for k in range(20):
        ref = traj.sample(2.0 + 0.01 * k)
        e = rng.uniform(-0.1, 0.1, 3)
        e_dot = rng.uniform(-0.3, 0.3, 3)
        s = e_dot + c * e
        # WHEN the position loop runs
        target = ctrl.position_update(state_with_error(ref, e, e_dot), ref, 0.01)
        layer = ctrl.diagnostics().position_layer
        assert np.all(np.abs(s) < np.array(layer))  # inside the layer (checked, not assumed)
        # THEN the switching term plus K S is exactly C S: h = m (a_des + 2 C e_dot + C^2 e + g e3)
        np.testing.assert_allclose(target.thrust_vector_n, expected_h_inside_layer(ref, e, e_dot, c), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(ctrl.diagnostics().position_surface, s, rtol=1e-12, atol=1e-15)


def test_outside_the_layer_the_switching_term_saturates() -> None:
    # GIVEN the hybrid whose layer has settled at (F + eta)/(C - K)
    g = HYBRID_GAINS
    c, k = g.c_position, g.k_position
    steady = (g.bound_position + g.eta_position) / (c - k)
    ctrl = HybridController(VEHICLE, g)
    ref = paper_trajectory().sample(3.0)
    for _ in range(300):  # 3 s at 100 Hz: phi - steady decays as exp(-3 t)
        ctrl.position_update(state_with_error(ref, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ref, 0.01)
    phi = np.array(ctrl.diagnostics().position_layer)
    np.testing.assert_allclose(phi, steady, rtol=1e-3)
    # WHEN the error puts S_x beyond the layer (S = (3, -0.4, 0) against phi ~ 1.17)
    e, e_dot = np.array([0.5, -0.1, 0.0]), np.array([1.0, 0.0, 0.0])
    s = e_dot + c * e
    target = ctrl.position_update(state_with_error(ref, e, e_dot), ref, 0.01)
    # THEN h = m (a + C e_dot + K S + (C - K) phi sat(S / phi) + g e3) with sat = sign on x
    sat = np.clip(s / phi, -1.0, 1.0)
    assert sat[0] == 1.0
    m = VEHICLE.mass_kg
    expected = m * (np.array(ref.acceleration) + c * e_dot + k * s + (c - k) * phi * sat + [0, 0, VEHICLE.gravity_m_s2])
    np.testing.assert_allclose(target.thrust_vector_n, expected, rtol=1e-9)


def test_inside_the_layer_the_hybrid_attitude_law_is_critically_damped_pd() -> None:
    # GIVEN an attitude target and a vehicle slightly off it, |S_R| = |e_w + C_R e_R| < (F_R + eta_R)/(C_R - K_R)
    g = HYBRID_GAINS
    c = g.c_attitude
    ctrl = HybridController(VEHICLE, g)
    r_des = Rotation.from_euler("ZXY", [0.7, 0.2, -0.15]).as_matrix()
    r = r_des @ Rotation.from_rotvec([0.004, -0.003, 0.002]).as_matrix()
    omega_des, omega_dot_des = np.array([0.3, -0.2, 0.1]), np.array([1.0, 0.5, -0.3])
    omega = np.array([0.32, -0.17, 0.08])
    h = np.array([0.3, -0.2, 1.9])
    target = AttitudeTarget(Vec3(*h), as_mat3(r_des), euler_zxy_from_rotation(as_mat3(r_des)), Vec3(*omega_des),
                            Vec3(*omega_dot_des), True)
    state = VehicleState(Vec3(0.0, 0.0, 5.0), Vec3(0.0, 0.0, 0.0), quat_of(r), Vec3(*omega))
    # WHEN the attitude loop runs
    w = ctrl.attitude_update(state, target, 0.002)
    # THEN U2 = omega x I omega + I (omega_dot_des + 2 C_R e_w + C_R^2 e_R) (Eq. 24, 26 inside the layer),
    # with e_R = log(R^T R_des), e_w = R^T R_des omega_des - omega, and u1 = h . R e3 (Eq. 23)
    d_r = r.T @ r_des
    e_r = Rotation.from_matrix(d_r).as_rotvec()
    e_w = d_r @ omega_des - omega
    assert np.all(np.abs(e_w + c * e_r) < np.array(ctrl.diagnostics().attitude_layer))
    inertia = np.array(VEHICLE.inertia_kg_m2)
    expected = np.cross(omega, inertia * omega) + inertia * (d_r @ omega_dot_des + 2 * c * e_w + c * c * e_r)
    np.testing.assert_allclose(w.torque_nm, expected, rtol=1e-7)
    assert w.thrust_n == pytest.approx(h @ r[:, 2], rel=1e-12)
    assert w.valid


def test_boundary_layer_follows_eq19() -> None:
    # GIVEN a layer with C = 4, K = 1, eta = 0.5, F = 3 and a first surface value S0
    c, k, eta, f = 4.0, 1.0, 0.5, 3.0
    steady = (f + eta) / (c - k)
    layer = BoundaryLayer(c, k, eta, f, SCALAR)
    s0 = Vec3(3.0, -0.2, 0.0)
    dt = 0.01
    # WHEN it is advanced 300 times by dt
    phis, outs = [], []
    for _ in range(300):
        outs.append(layer.switching(s0, dt))
        phis.append(np.array(layer.phi))
    phis = np.array([[max(abs(x), steady) for x in s0]] + phis)
    # THEN phi(0) = max(|S0|, (F + eta)/(C - K)) per axis ...
    np.testing.assert_allclose(phis[0], [3.0, steady, steady])
    # ... it solves phi_dot = (K - C) phi + (F + eta) (checked against an ODE solver) ...
    t = dt * np.arange(len(phis))
    sol = solve_ivp(lambda _t, y: (k - c) * y + (f + eta), (0.0, t[-1]), phis[0], t_eval=t, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(phis, sol.y.T, rtol=1e-8)
    # ... and tends to (F + eta)/(C - K), not to zero
    np.testing.assert_allclose(phis[-1], steady, rtol=1e-3)
    # and the term it returns is (F + eta - phi_dot) sat(S/phi) = (C - K) phi sat(S/phi)
    np.testing.assert_allclose(outs[0], (c - k) * phis[0] * np.clip(np.array(s0) / phis[0], -1, 1), rtol=1e-12)


@pytest.mark.parametrize(
    "bad",
    [
        {"c_position": 1.0, "k_position": 1.0},
        {"c_position": 0.5, "k_position": 2.0},
        {"c_attitude": 5.0, "k_attitude": 5.0},
        {"c_position": np.array([4.0, 1.0]), "k_position": np.array([1.0, 2.0])},  # one of a population
    ],
    ids=["C=K position", "C<K position", "C=K attitude", "population"],
)
def test_hybrid_rejects_c_not_above_k(bad: dict) -> None:
    # GIVEN gains with C <= K in one loop
    gains = dataclasses.replace(HYBRID_GAINS, **bad)
    # WHEN the hybrid is built THEN a ValueError says C must exceed K (Eq. 19 would diverge)
    with pytest.raises(ValueError, match="C > K"):
        HybridController(VEHICLE, gains)
    # while plain SMC, with no boundary layer, accepts them
    SmcErlController(VEHICLE, gains)
    # AND a hybrid in flight given them refuses them and keeps its gains
    flying = HybridController(VEHICLE, HYBRID_GAINS)
    with pytest.raises(ValueError, match="C > K"):
        flying.set_gains(gains)
    assert flying.gains == HYBRID_GAINS


def test_a_hybrid_retuned_in_flight_flies_as_one_built_with_the_new_gains() -> None:
    # GIVEN a hybrid 2 s into the mission with the shipped gains, and new gains (every boundary-layer constant
    # changed: C, K, eta and F of both loops)
    traj = paper_trajectory()
    rng = np.random.default_rng(11)
    retuned = HybridController(VEHICLE, HYBRID_GAINS)
    for k in range(200):
        ref = traj.sample(0.01 * k)
        retuned.position_update(state_with_error(ref, rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.5, 0.5, 3)), ref, 0.01)
    new = dataclasses.replace(HYBRID_GAINS, c_position=1.5 * HYBRID_GAINS.c_position,
                              k_position=0.5 * HYBRID_GAINS.k_position, eta_position=3.0 * HYBRID_GAINS.eta_position,
                              bound_position=2.0 * HYBRID_GAINS.bound_position, eta_attitude=2.0 * HYBRID_GAINS.eta_attitude)
    # WHEN its gains are changed in flight, and a fresh hybrid with the new gains starts from the same layer width
    retuned.set_gains(new)
    phi_at_change = tuple(retuned._layer_position.phi)
    fresh = HybridController(VEHICLE, new)
    fresh._layer_position.phi = retuned._layer_position.phi
    # THEN both give the same thrust vector and layer from then on: nothing of the old gains is left
    for k in range(200, 300):
        ref = traj.sample(0.01 * k)
        state = state_with_error(ref, rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.5, 0.5, 3))
        a, b = retuned.position_update(state, ref, 0.01), fresh.position_update(state, ref, 0.01)
        np.testing.assert_array_equal(a.thrust_vector_n, b.thrust_vector_n)
    # AND the layer follows Eq. 19 with the new constants alone, from the width it had when the gains changed
    rate = new.c_position - new.k_position
    steady = (new.bound_position + new.eta_position) / rate
    expected = steady + (np.asarray(phi_at_change) - steady) * math.exp(-rate * 100 * 0.01)
    np.testing.assert_allclose(retuned.diagnostics().position_layer, expected, rtol=1e-9)


# ----- desired attitude: Eq. 25 and Lee et al. ---------------------------------------------------

YAWS_DEG = [0.0, 30.0, 90.0, 135.0, 170.0, -170.0, 180.0, 200.0, -400.0]
THRUSTS = [(0.0, 0.0, 1.8), (0.5, -0.3, 1.7), (-1.2, 0.4, 1.0), (0.3, 1.5, 0.9), (-0.8, -0.9, 2.5)]


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@pytest.mark.parametrize("yaw_deg", YAWS_DEG)
def test_eq25_rdes_has_thrust_axis_h_and_yaw_psi(yaw_deg: float) -> None:
    psi = math.radians(yaw_deg)
    for h in THRUSTS:
        # GIVEN a desired thrust vector h and yaw psi_des, WHEN R_des is built (Eq. 25)
        o = rotation_des_zxy(Vec3(*h), psi, SCALAR)
        r = as_np(o.attitude)
        # THEN it is a rotation whose third column is h/|h| and whose Z-X-Y yaw is psi_des
        assert is_rotation(o.attitude)
        np.testing.assert_allclose(r[:, 2], np.array(h) / np.linalg.norm(h), atol=1e-12)
        angles = euler_zxy_from_rotation(o.attitude)
        assert wrap(angles.yaw - psi) == pytest.approx(0.0, abs=1e-12)
        # and the angles it reports are those of the matrix (Eq. 2)
        np.testing.assert_allclose(as_np(rotation_from_euler_zxy(o.euler_zxy)), r, atol=1e-15)
        assert o.euler_zxy.roll == pytest.approx(angles.roll, abs=1e-12)
        assert o.euler_zxy.pitch == pytest.approx(angles.pitch, abs=1e-12)


@pytest.mark.parametrize("yaw_deg", YAWS_DEG)
def test_lee_rdes_is_a_rotation_with_b3_along_h_and_b1_from_the_heading(yaw_deg: float) -> None:
    psi = math.radians(yaw_deg)
    b1d = np.array([math.cos(psi), math.sin(psi), 0.0])
    for h in THRUSTS:
        # GIVEN a desired thrust vector h and the heading b1d = (cos psi, sin psi, 0)
        # WHEN Lee's R_d is built
        r = as_np(rotation_des_lee(Vec3(*h), psi, SCALAR))
        b1, b2, b3 = r[:, 0], r[:, 1], r[:, 2]
        # THEN it is a rotation with b3 = h/|h|
        assert is_rotation(as_mat3(r))
        np.testing.assert_allclose(b3, np.array(h) / np.linalg.norm(h), atol=1e-12)
        # and b1 is b1d projected on the plane normal to b3 (Lee 2010): b2 is normal to b1d, so
        # b2's horizontal projection is normal to the heading, and b1 points forward (b1 . b1d > 0).
        # Note: b1's *horizontal* projection is along b1d only when h lies in the vertical plane of
        # b1d (e.g. yaw 0, h = (0.3, 1.5, 0.9): b1_h = (0.99, -0.14), 8.4 deg off b1d = (1, 0)); "b1_h
        # along the heading" is the Z-Y-X yaw convention, not Lee's or the paper's Z-X-Y one.
        proj = b1d - (b1d @ b3) * b3
        np.testing.assert_allclose(b1, proj / np.linalg.norm(proj), atol=1e-12)
        assert abs(b2 @ b1d) < 1e-12
        assert b1 @ b1d > 0.0
        # so Lee's R_d has Z-X-Y yaw psi and equals Eq. 25's R_des for the same h and psi
        assert wrap(euler_zxy_from_rotation(as_mat3(r)).yaw - psi) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(r, as_np(rotation_des_zxy(Vec3(*h), psi, SCALAR).attitude), atol=1e-12)
    # GIVEN h tilted in the heading's vertical plane, THEN b1's horizontal projection is along the heading
    h = 1.9 * np.array([0.0, 0.0, 1.0]) + 0.7 * b1d
    b1 = as_np(rotation_des_lee(Vec3(*h), psi, SCALAR))[:, 0]
    np.testing.assert_allclose(b1[:2] / np.linalg.norm(b1[:2]), b1d[:2], atol=1e-12)


def test_desired_attitude_batch_matches_scalar() -> None:
    # GIVEN thrust vectors and yaws as (N,) arrays
    hs = np.array(THRUSTS, dtype=float)
    yaws = np.radians([0.0, 30.0, 170.0, -170.0, 200.0])
    zxy_b = rotation_des_zxy(Vec3(*hs.T), yaws, BATCH)
    lee_b = rotation_des_lee(Vec3(*hs.T), yaws, BATCH)
    # WHEN computed once per vehicle (SCALAR) THEN the numbers agree
    for k in range(len(yaws)):
        zxy_s = rotation_des_zxy(Vec3(*hs[k]), float(yaws[k]), SCALAR)
        lee_s = rotation_des_lee(Vec3(*hs[k]), float(yaws[k]), SCALAR)
        np.testing.assert_allclose([c[k] for c in zxy_b.attitude], zxy_s.attitude, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose([c[k] for c in lee_b], lee_s, rtol=1e-13, atol=1e-15)


# ----- flatness: omega_des and omega_dot_des against finite differences of R_des -----------------

FD_STEP_S = 1e-4  # central difference: truncation ~ h^2 |omega''| / 6 ~ 1e-8 * 10, rounding ~ eps / h ~ 1e-12
RATE_TOL = 1e-6  # rad/s (measured: 2e-9 on p, q)
FD_STEP_2_S = 1e-3  # second difference for omega_dot: truncation ~ 1e-6 * |omega'''|
ACC_TOL = 1e-5  # rad/s^2


def r_des_on_paper_trajectory(t: float):
    """R_des (Eq. 25) for zero feedback error: h = m (r_dd_des + g e3)."""
    ref = paper_trajectory().sample(t)
    m, g = VEHICLE.mass_kg, VEHICLE.gravity_m_s2
    h = Vec3(m * ref.acceleration.x, m * ref.acceleration.y, m * (ref.acceleration.z + g))
    return rotation_des_zxy(h, ref.yaw_rad, SCALAR), ref, math.sqrt(h.x**2 + h.y**2 + h.z**2) / m


def fd_body_rate(t: float) -> np.ndarray:
    """omega_hat = R^T R_dot by central difference."""
    r = as_np(r_des_on_paper_trajectory(t)[0].attitude)
    r_dot = (as_np(r_des_on_paper_trajectory(t + FD_STEP_S)[0].attitude)
             - as_np(r_des_on_paper_trajectory(t - FD_STEP_S)[0].attitude)) / (2 * FD_STEP_S)
    w = r.T @ r_dot
    return np.array([w[2, 1], w[0, 2], w[1, 0]])


SAMPLE_TIMES = np.linspace(0.3, 24.7, 61)  # across every segment, away from the rest at both ends


def predicted(t: float):
    o, ref, u = r_des_on_paper_trajectory(t)
    return body_rates_from_flatness(o.attitude, u, ref, SCALAR)


def test_flatness_roll_and_pitch_rates_match_the_rate_of_rdes() -> None:
    # GIVEN the paper trajectory (it has jerk and snap) and R_des built with zero feedback error
    worst = 0.0
    for t in SAMPLE_TIMES:
        # WHEN omega_des is predicted from jerk (Mellinger & Kumar) and measured as R^T R_dot
        p, q, _ = predicted(t).rate_rad_s
        fd = fd_body_rate(t)
        # THEN p and q agree
        worst = max(worst, abs(p - fd[0]), abs(q - fd[1]))
    assert worst < RATE_TOL


def test_flatness_yaw_rate_matches_the_rate_of_rdes() -> None:
    # GIVEN the paper trajectory and R_des with zero feedback error
    worst = 0.0
    for t in SAMPLE_TIMES:
        # WHEN omega_des is predicted and measured as R^T R_dot
        # THEN r agrees as well
        worst = max(worst, abs(predicted(t).rate_rad_s.z - fd_body_rate(t)[2]))
    assert worst < RATE_TOL, f"r off by {worst:.3g} rad/s"


def test_flatness_body_acceleration_matches_the_second_rate_of_rdes() -> None:
    # GIVEN the paper trajectory and R_des with zero feedback error
    worst = np.zeros(3)
    for t in SAMPLE_TIMES:
        # WHEN omega_dot_des is predicted and measured as the central difference of R^T R_dot
        fd = (fd_body_rate(t + FD_STEP_2_S) - fd_body_rate(t - FD_STEP_2_S)) / (2 * FD_STEP_2_S)
        worst = np.maximum(worst, np.abs(np.array(predicted(t).acceleration_rad_s2) - fd))
    # THEN they agree
    assert np.all(worst < ACC_TOL), f"omega_dot off by {worst} rad/s^2"


# ----- the non-finite guard ----------------------------------------------------------------------


def clean_inputs(k: int = 0):
    ref = paper_trajectory().sample(4.0)
    att = Quat(*(np.array([0.99, 0.05, -0.04, 0.1]) / np.linalg.norm([0.99, 0.05, -0.04, 0.1])))
    state = state_with_error(ref, (0.05 * (k + 1), -0.03, 0.02), (0.1, 0.05 * k, -0.1), att, (0.1, -0.2, 0.05))
    return state, ref


def corrupt_state(state: VehicleState, where: str, value: float) -> VehicleState:
    if where == "position":
        return state._replace(position_m=state.position_m._replace(y=value))
    if where == "attitude":
        return state._replace(attitude=state.attitude._replace(x=value))
    return state._replace(body_rate_rad_s=state.body_rate_rad_s._replace(z=value))


def corrupt_ref(ref: TrajectorySample, where: str, value: float) -> TrajectorySample:
    if where == "position":
        return ref._replace(position=ref.position._replace(x=value))
    if where == "acceleration":
        return ref._replace(acceleration=ref.acceleration._replace(z=value))
    return ref._replace(yaw_rad=value)


STATE_FAULTS = [("position", NAN), ("attitude", INF), ("rate", -INF)]
REF_FAULTS = [("position", NAN), ("acceleration", INF), ("yaw", NAN)]


def safe_thrust() -> float:
    return SAFE_THRUST_FRACTION * VEHICLE.weight_n


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
@pytest.mark.parametrize(("where", "value"), STATE_FAULTS)
def test_guard_replaces_a_non_finite_state_scalar(name: str, where: str, value: float) -> None:
    # GIVEN a controller and a state with a NaN or inf in it
    ctrl = make_controller(name, VEHICLE)
    state, ref = clean_inputs()
    bad = corrupt_state(state, where, value)
    # WHEN both loops run
    target = ctrl.position_update(bad, ref, 0.01)
    wrench = ctrl.attitude_update(bad, target, 0.002)
    # THEN the safe wrench comes out (finite, 90 % of the weight, no torque), flagged invalid and counted
    assert np.all(np.isfinite(wrench_array(wrench)))
    assert wrench.thrust_n == pytest.approx(safe_thrust()) and wrench.torque_nm == (0.0, 0.0, 0.0)
    assert not target.valid and not wrench.valid
    assert ctrl.faults == 2  # one per loop
    # and a clean update afterwards is the law's again
    wrench = ctrl.attitude_update(state, ctrl.position_update(state, ref, 0.01), 0.002)
    assert wrench.valid and ctrl.faults == 2


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
@pytest.mark.parametrize(("where", "value"), REF_FAULTS)
def test_guard_replaces_a_non_finite_reference_scalar(name: str, where: str, value: float) -> None:
    # GIVEN a controller, a good state and a reference with a NaN or inf in it
    ctrl = make_controller(name, VEHICLE)
    state, ref = clean_inputs()
    # WHEN both loops run
    target = ctrl.position_update(state, corrupt_ref(ref, where, value), 0.01)
    wrench = ctrl.attitude_update(state, target, 0.002)
    # THEN the safe target (level, yaw 0, 90 % of the weight) is flown: finite, invalid, counted once
    assert np.all(np.isfinite(wrench_array(wrench)))
    assert np.all(np.isfinite(np.array(target.thrust_vector_n)))
    assert not target.valid and not wrench.valid
    assert ctrl.faults == 1
    np.testing.assert_allclose(as_np(target.attitude), np.eye(3))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy on the NaN lanes
@pytest.mark.parametrize("name", CONTROLLER_NAMES)
@pytest.mark.parametrize(("where", "value"), STATE_FAULTS)
def test_guard_in_batch_replaces_only_the_bad_vehicle(name: str, where: str, value: float) -> None:
    # GIVEN three vehicles, the middle one with a NaN or inf in its state
    states = [clean_inputs(k)[0] for k in range(3)]
    ref = clean_inputs()[1]
    states[1] = corrupt_state(states[1], where, value)
    ctrl = make_controller(name, VEHICLE, ops=BATCH)
    # WHEN both loops run on the batch
    batch_state = batch_of(states)
    target = ctrl.position_update(batch_state, ref, 0.01)
    wrench = ctrl.attitude_update(batch_state, target, 0.002)
    # THEN the bad vehicle gets the finite safe wrench, flagged and counted once per loop ...
    out = wrench_array(wrench)
    assert np.all(np.isfinite(out))
    assert list(np.asarray(wrench.valid)) == [True, False, True]
    np.testing.assert_allclose(out[:, 1], [safe_thrust(), 0.0, 0.0, 0.0])
    assert ctrl.faults == 2
    # ... and the others get exactly what the law gives them alone
    for k in (0, 2):
        alone = make_controller(name, VEHICLE)
        w = alone.attitude_update(states[k], alone.position_update(states[k], ref, 0.01), 0.002)
        np.testing.assert_allclose(out[:, k], wrench_array(w), rtol=1e-12, atol=1e-15)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy on the NaN lanes
@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_guard_in_batch_with_a_bad_reference(name: str) -> None:
    # GIVEN three vehicles sharing a reference with a NaN in it
    states = [clean_inputs(k)[0] for k in range(3)]
    ref = corrupt_ref(clean_inputs()[1], "position", NAN)
    ctrl = make_controller(name, VEHICLE, ops=BATCH)
    # WHEN both loops run THEN every vehicle flies the finite safe target, counted per vehicle
    wrench = ctrl.attitude_update(batch_of(states), ctrl.position_update(batch_of(states), ref, 0.01), 0.002)
    assert np.all(np.isfinite(wrench_array(wrench)))
    assert not np.any(np.asarray(wrench.valid))
    assert ctrl.faults == 3




@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy on the NaN lanes
@pytest.mark.parametrize(
    "name",
    CONTROLLER_NAMES,
)
def test_guard_in_batch_recovers_after_a_glitch(name: str) -> None:
    # GIVEN three vehicles, the middle one with a NaN in its position at the first update only
    states = [clean_inputs(k)[0] for k in range(3)]
    ref = clean_inputs()[1]
    glitch = list(states)
    glitch[1] = corrupt_state(states[1], "position", NAN)
    ctrl = make_controller(name, VEHICLE, ops=BATCH)
    ctrl.attitude_update(batch_of(glitch), ctrl.position_update(batch_of(glitch), ref, 0.01), 0.002)
    assert ctrl.faults == 2
    # WHEN the next updates are clean
    for _ in range(3):
        wrench = ctrl.attitude_update(batch_of(states), ctrl.position_update(batch_of(states), ref, 0.01), 0.002)
    # THEN every vehicle is back on its law, as it is in SCALAR (test_guard_replaces_a_non_finite_state_scalar)
    assert list(np.asarray(wrench.valid)) == [True, True, True]
    assert ctrl.faults == 2


# ----- settings files ----------------------------------------------------------------------------


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


VEHICLE_TOML = config.to_toml(VEHICLE)


def vehicle_toml(**changes) -> str:
    """The shipped vehicle as TOML with fields replaced (value None: removed)."""
    lines = []
    for line in VEHICLE_TOML.splitlines():
        key = line.split("=")[0].strip()
        if key in changes:
            if changes[key] is not None:
                lines.append(f"{key} = {changes.pop(key)}")
            else:
                changes.pop(key)
        else:
            lines.append(line)
    lines += [f"{k} = {v}" for k, v in changes.items() if v is not None]
    return "\n".join(lines) + "\n"


def test_vehicle_file_round_trip(tmp_path: Path) -> None:
    # GIVEN the shipped vehicle written with to_toml, WHEN loaded THEN it is the same vehicle
    assert load_vehicle(write(tmp_path, "v.toml", VEHICLE_TOML)) == VEHICLE


@pytest.mark.parametrize(
    ("changes", "must_name"),
    [
        ({"mass_kg": None}, ["missing field 'mass_kg'", "[0.01, 100] kg"]),
        ({"mass_kg": '"heavy"'}, ["'mass_kg'", "[0.01, 100] kg", "'heavy'"]),
        ({"mass_kg": "1000.0"}, ["'mass_kg'", "[0.01, 100] kg", "1000"]),
        ({"mass_kg": "nan"}, ["'mass_kg'", "[0.01, 100] kg"]),
        ({"mass_kg": "true"}, ["'mass_kg'", "[0.01, 100] kg"]),
        ({"rotor_speed_max_rad_s": "-5.0"}, ["'rotor_speed_max_rad_s'", "[1, 100000] rad/s"]),
        ({"inertia_kg_m2": "[2.5e-4, 2.3e-4]"}, ["'inertia_kg_m2'", "list of 3 numbers", "[1e-07, 100]"]),
        ({"inertia_kg_m2": '[2.5e-4, "x", 3e-4]'}, ["'inertia_kg_m2'", "[1e-07, 100]", "'x'"]),
        ({"configuration": '"hex"'}, ["'configuration'", "one of 'plus', 'cross'", "'hex'"]),
        ({"masss_kg": "0.2"}, ["unknown field(s) masss_kg", "known: mass_kg"]),
        ({"rotor_speed_min_rad_s": "500.0"}, ["rotor_speed_min_rad_s", "rotor_speed_max_rad_s"]),
    ],
    ids=["missing", "string", "out-of-range", "nan", "bool", "negative", "short-list", "string-in-list",
         "bad-choice", "unknown", "min-above-max"],
)
def test_vehicle_file_errors_name_file_field_and_range(tmp_path: Path, changes: dict, must_name: list) -> None:
    # GIVEN a vehicle file with one bad field
    path = write(tmp_path, "bad_vehicle.toml", vehicle_toml(**changes))
    # WHEN it is loaded THEN a ConfigError names the file, the field and what is allowed
    with pytest.raises(ConfigError) as err:
        load_vehicle(path)
    message = str(err.value)
    assert str(path) in message
    for text in must_name:
        assert text in message, message


def test_vehicle_file_not_toml_or_absent(tmp_path: Path) -> None:
    # GIVEN a file that is not TOML, and a path with no file: WHEN loaded THEN ConfigError naming the file
    bad = write(tmp_path, "garbled.toml", "mass_kg = = 3\n")
    with pytest.raises(ConfigError, match="garbled.toml: not valid TOML"):
        load_vehicle(bad)
    with pytest.raises(ConfigError, match="nowhere.toml: no such file"):
        load_vehicle(tmp_path / "nowhere.toml")


GAINS_TOML = "[hybrid]\n" + config.to_toml(HYBRID_GAINS)


def gains_toml(**changes) -> str:
    lines = []
    for line in GAINS_TOML.splitlines():
        key = line.split("=")[0].strip()
        if key in changes:
            value = changes.pop(key)
            if value is not None:
                lines.append(f"{key} = {value}")
        else:
            lines.append(line)
    lines += [f"{k} = {v}" for k, v in changes.items() if v is not None]
    return "\n".join(lines) + "\n"


def test_gains_file_round_trip(tmp_path: Path) -> None:
    # GIVEN the shipped hybrid gains written as a [hybrid] table, WHEN loaded THEN the same gains
    assert load_gains("hybrid", write(tmp_path, "g.toml", GAINS_TOML)) == HYBRID_GAINS


@pytest.mark.parametrize(
    ("changes", "must_name"),
    [
        ({"c_position": None}, ["missing field 'c_position'", "[0.01, 50] 1/s"]),
        ({"c_position": '"fast"'}, ["'c_position'", "[0.01, 50] 1/s", "'fast'"]),
        ({"c_position": "80.0"}, ["'c_position'", "[0.01, 50] 1/s", "80"]),
        ({"eta_attitude": "-1.0"}, ["'eta_attitude'", "[0, 1000] rad/s^2"]),
        ({"c_postion": "4.0"}, ["unknown field(s) c_postion", "known: c_position"]),
    ],
    ids=["missing", "string", "out-of-range", "negative", "unknown"],
)
def test_gains_file_errors_name_file_table_field_and_range(tmp_path: Path, changes: dict, must_name: list) -> None:
    # GIVEN a gains file whose [hybrid] table has one bad field
    path = write(tmp_path, "bad_gains.toml", gains_toml(**changes))
    # WHEN it is loaded THEN a ConfigError names the file and table, the field and the allowed range
    with pytest.raises(ConfigError) as err:
        load_gains("hybrid", path)
    message = str(err.value)
    assert f"{path} [hybrid]" in message
    for text in must_name:
        assert text in message, message


def test_gains_file_without_the_table(tmp_path: Path) -> None:
    # GIVEN a gains file with no [pid] table, WHEN the PID gains are loaded THEN the error says so
    path = write(tmp_path, "only_hybrid.toml", GAINS_TOML)
    with pytest.raises(ConfigError, match=r"only_hybrid.toml: missing table \[pid\]"):
        load_gains("pid", path)


def test_shipped_gains_and_vehicle_load() -> None:
    # GIVEN the shipped files WHEN loaded THEN every controller builds (the hybrid's C > K holds)
    for name in CONTROLLER_NAMES:
        assert make_controller(name, VEHICLE).name == name


def _produced(p, speeds) -> tuple:
    """The wrench (u1, tx, ty, tz) the rotor speeds give (Eq. 7 forward)."""
    from quadrotor.params import allocation_matrix

    return tuple(float(v) for v in allocation_matrix(p) @ np.square(np.asarray(speeds, dtype=float)))


@pytest.mark.parametrize("configuration", ["plus", "cross"])
def test_desaturation_keeps_thrust_and_roll_pitch_ahead_of_yaw(configuration: str) -> None:
    p = dataclasses.replace(VEHICLE, configuration=configuration)
    mixer, clip = Mixer(p), Mixer(p, mode="clip")
    lo, hi = p.rotor_speed_min_rad_s, p.rotor_speed_max_rad_s
    # GIVEN nothing out of range THEN desaturation is Eq. 7 itself, bit for bit
    easy = Wrench(p.weight_n, Vec3(0.001, -0.002, 0.0005), True)
    assert mixer.mix(easy).speed_rad_s == clip.mix(easy).speed_rad_s and not mixer.mix(easy).saturated
    # GIVEN near-full thrust with a roll torque and a yaw torque that do not all fit
    w = Wrench(0.95 * p.max_thrust_n, Vec3(0.02, 0.0, 0.002), True)
    cmd = mixer.mix(w)
    u1, tx, ty, tz = _produced(p, cmd.speed_rad_s)
    assert cmd.saturated and all(lo <= s <= hi for s in cmd.speed_rad_s)
    # THEN the roll torque is delivered in full (thrust gave way), yaw only in part
    assert tx == pytest.approx(0.02, rel=1e-9) and ty == pytest.approx(0.0, abs=1e-12)
    assert u1 < w.thrust_n and 0.0 <= tz < 0.002
    # while clipping each rotor alone loses roll torque too
    assert _produced(p, clip.mix(w).speed_rad_s)[1] < 0.0199
    # GIVEN more roll and pitch than the range can hold THEN both are scaled alike (the direction is kept)
    big = Wrench(p.weight_n, Vec3(0.2, -0.1, 0.0), True)
    _, bx, by, _ = _produced(p, mixer.mix(big).speed_rad_s)
    assert by / bx == pytest.approx(-0.5, rel=1e-9) and abs(bx) < 0.2


def test_desaturation_gives_the_same_numbers_for_one_vehicle_and_a_batch() -> None:
    from quadrotor.backend import BATCH

    wrenches = [Wrench(0.95 * VEHICLE.max_thrust_n, Vec3(0.01, 0.002, 0.004), True),
                Wrench(VEHICLE.weight_n, Vec3(0.2, -0.1, 0.01), True),
                Wrench(VEHICLE.weight_n, Vec3(0.001, 0.0, 0.0), True),
                Wrench(-1.0, Vec3(0.0, 0.0, 0.0), True)]
    scalar = [Mixer(VEHICLE).mix(w).speed_rad_s for w in wrenches]
    batch = Mixer(VEHICLE, BATCH).mix(Wrench(np.array([w.thrust_n for w in wrenches]),
                                             Vec3(*(np.array([w.torque_nm[i] for w in wrenches]) for i in range(3))),
                                             np.ones(4, dtype=bool)))
    assert np.allclose(np.array(batch.speed_rad_s).T, np.array(scalar), rtol=1e-12, atol=1e-9)
