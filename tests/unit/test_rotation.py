"""Tests of quadrotor.rotation: Eq. 2 and 3 (Z-X-Y Euler angles), quaternions and the log map.

The reference for rotations is scipy.spatial.transform.Rotation (independent code). Its
quaternions are scalar-last (x, y, z, w); ours are (w, x, y, z), Hamilton, body to world.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from quadrotor.backend import BATCH, SCALAR
from quadrotor.rotation import (
    EulerZXY,
    Quat,
    body_rates_from_euler_rates,
    euler_zxy_from_rotation,
    is_rotation,
    log_map,
    quat_from_euler_zxy,
    quat_from_rotation,
    rotation_from_euler_zxy,
    rotation_from_quat,
    vee,
)
from quadrotor.vec import Mat3, Vec3

SETTINGS = settings(max_examples=150, deadline=None)

angle = st.floats(-math.pi, math.pi, allow_nan=False)
# Away from the Z-X-Y singularity at phi = +-90 deg (R32 = sin phi = +-1).
roll_away = st.floats(-math.radians(85.0), math.radians(85.0), allow_nan=False)
rate = st.floats(-5.0, 5.0, allow_nan=False)


def as_np(m: Mat3) -> np.ndarray:
    return np.array(m, dtype=float).reshape(3, 3)


def as_mat3(a: np.ndarray) -> Mat3:
    return Mat3(*np.asarray(a, dtype=float).ravel().tolist())


def wrap(a: float) -> float:
    """Angle to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def scipy_quat(q: Quat) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w])


rotvec_strategy = st.tuples(
    st.floats(-1.0, 1.0, allow_nan=False), st.floats(-1.0, 1.0, allow_nan=False), st.floats(-1.0, 1.0, allow_nan=False),
    st.floats(0.0, math.pi - 1e-3, allow_nan=False),
).filter(lambda t: math.hypot(t[0], t[1], t[2]) > 1e-3)  # fmt: skip


def rotvec_of(t: tuple) -> np.ndarray:
    """(direction, angle) -> rotation vector, angle in [0, pi - 1e-3] (away from the pi ambiguity)."""
    d = np.array(t[:3])
    return d / np.linalg.norm(d) * t[3]


# ----- Eq. 2 -------------------------------------------------------------------------------------


@SETTINGS
@given(angle, angle, angle)
def test_eq2_is_a_rotation(roll: float, pitch: float, yaw: float) -> None:
    # GIVEN any Z-X-Y angles
    # WHEN R is built from Eq. 2
    r = as_np(rotation_from_euler_zxy(EulerZXY(roll, pitch, yaw)))
    # THEN R is orthonormal with determinant +1
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    assert is_rotation(rotation_from_euler_zxy(EulerZXY(roll, pitch, yaw)))


@SETTINGS
@given(angle, angle, angle)
def test_eq2_equals_rz_rx_ry(roll: float, pitch: float, yaw: float) -> None:
    # GIVEN any Z-X-Y angles
    r = as_np(rotation_from_euler_zxy(EulerZXY(roll, pitch, yaw)))
    # THEN Eq. 2 is the product Rz(psi) Rx(phi) Ry(theta) (body to world) ...
    np.testing.assert_allclose(r, rz(yaw) @ rx(roll) @ ry(pitch), atol=1e-12)
    # ... which is scipy's intrinsic 'ZXY' sequence (independent implementation)
    np.testing.assert_allclose(r, Rotation.from_euler("ZXY", [yaw, roll, pitch]).as_matrix(), atol=1e-12)


def test_eq2_known_values() -> None:
    # GIVEN a pure yaw of 90 deg: body x (forward) points north (world y), body y (left) points west
    r = as_np(rotation_from_euler_zxy(EulerZXY(0.0, 0.0, math.pi / 2)))
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(r @ [0, 1, 0], [-1, 0, 0], atol=1e-15)
    # GIVEN a positive roll (right-handed about body x): the thrust axis tilts toward -y (world)
    r = as_np(rotation_from_euler_zxy(EulerZXY(0.1, 0.0, 0.0)))
    assert r[1, 2] == pytest.approx(-math.sin(0.1))
    # GIVEN a positive pitch (about body y): the thrust axis tilts toward +x
    r = as_np(rotation_from_euler_zxy(EulerZXY(0.0, 0.1, 0.0)))
    assert r[0, 2] == pytest.approx(math.sin(0.1))


@SETTINGS
@given(roll_away, angle, angle)
def test_euler_round_trip_away_from_roll_90(roll: float, pitch: float, yaw: float) -> None:
    # GIVEN Z-X-Y angles with |phi| < 90 deg (the inverse is singular at phi = +-90 deg)
    # WHEN R is built (Eq. 2) and the angles extracted again
    back = euler_zxy_from_rotation(rotation_from_euler_zxy(EulerZXY(roll, pitch, yaw)))
    # THEN the same angles come back (theta and psi modulo 2 pi)
    assert back.roll == pytest.approx(roll, abs=1e-9)
    assert wrap(back.pitch - pitch) == pytest.approx(0.0, abs=1e-9)
    assert wrap(back.yaw - yaw) == pytest.approx(0.0, abs=1e-9)


# ----- Eq. 3 -------------------------------------------------------------------------------------


@SETTINGS
@given(roll_away, angle, angle, rate, rate, rate)
def test_eq3_matches_numerical_derivative_of_r(roll, pitch, yaw, droll, dpitch, dyaw) -> None:
    # GIVEN angles and Euler rates
    e = np.array([roll, pitch, yaw])
    de = np.array([droll, dpitch, dyaw])
    h = 1e-6

    def r_at(t: float) -> np.ndarray:
        return as_np(rotation_from_euler_zxy(EulerZXY(*(e + t * de))))

    # WHEN omega_hat = R^T R_dot is formed with a central difference (error ~ h^2 |R'''| + eps/h ~ 1e-10)
    omega_hat = r_at(0.0).T @ (r_at(h) - r_at(-h)) / (2.0 * h)
    omega_fd = np.array([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
    # THEN Eq. 3 gives the same body rates (p, q, r)
    omega = np.array(body_rates_from_euler_rates(EulerZXY(*e), Vec3(*de)))
    np.testing.assert_allclose(omega, omega_fd, atol=1e-7 * (1.0 + np.abs(de).max()))
    # and omega_hat is skew (R stays a rotation along the path)
    np.testing.assert_allclose(omega_hat, -omega_hat.T, atol=1e-7 * (1.0 + np.abs(de).max()))


def test_eq3_known_values() -> None:
    # GIVEN level attitude: body rates equal Euler rates
    assert body_rates_from_euler_rates(EulerZXY(0.0, 0.0, 0.3), Vec3(0.1, 0.2, 0.3)) == pytest.approx((0.1, 0.2, 0.3))
    # GIVEN pitch 90 deg: a yaw rate is all body roll rate, p = -c_phi s_theta psi_dot (Euler rates are singular here)
    p, q, r = body_rates_from_euler_rates(EulerZXY(0.0, math.pi / 2, 0.0), Vec3(0.0, 0.0, 1.0))
    assert (p, q, r) == pytest.approx((-1.0, 0.0, 0.0), abs=1e-15)


# ----- quaternions -------------------------------------------------------------------------------


@SETTINGS
@given(rotvec_strategy)
def test_quaternion_rotation_round_trip(t: tuple) -> None:
    # GIVEN a rotation away from angle pi, as a quaternion from scipy
    sp = Rotation.from_rotvec(rotvec_of(t))
    x, y, z, w = sp.as_quat()
    q = Quat(w, x, y, z) if w >= 0.0 else Quat(-w, -x, -y, -z)
    # WHEN it is turned into a matrix
    r = rotation_from_quat(q)
    # THEN it is scipy's matrix (same convention: Hamilton, body to world)
    np.testing.assert_allclose(as_np(r), sp.as_matrix(), atol=1e-14)
    # WHEN the matrix is turned back into a quaternion
    q2 = quat_from_rotation(r)
    # THEN it is the same unit quaternion with w >= 0 (Shepperd's pivot keeps full precision)
    assert q2.w >= 0.0
    assert math.fsum(c * c for c in q2) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(q2, q, atol=1e-12)
    np.testing.assert_allclose(as_np(rotation_from_quat(q2)), sp.as_matrix(), atol=1e-12)


@SETTINGS
@given(roll_away, angle, angle)
def test_quat_from_euler_matches_scipy(roll: float, pitch: float, yaw: float) -> None:
    # GIVEN Z-X-Y angles, WHEN converted to a quaternion
    q = quat_from_euler_zxy(EulerZXY(roll, pitch, yaw))
    # THEN it is the same rotation as scipy's 'ZXY' (up to the sign of the quaternion)
    ref = Rotation.from_euler("ZXY", [yaw, roll, pitch])
    assert Rotation.from_quat(scipy_quat(q)).approx_equal(ref, atol=1e-7)


@pytest.mark.parametrize(
    "r",
    [
        pytest.param(Rotation.from_rotvec([0.3, 0.0, 0.0]).as_matrix(), id="Rx(0.3)"),
        pytest.param(np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), id="pi-about-(1,-1,0)"),
    ],
)
def test_quat_from_rotation_is_accurate_to_rounding(r: np.ndarray) -> None:
    # GIVEN an exact rotation matrix
    assert is_rotation(as_mat3(r))
    # WHEN it goes to a quaternion and back
    back = as_np(rotation_from_quat(quat_from_rotation(as_mat3(r))))
    # THEN it is the same matrix to rounding
    np.testing.assert_allclose(back, r, atol=1e-12)


# ----- log map -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rotvec", "what"),
    [
        ([0.3, 0.0, 0.0], "0.3 rad about x"),
        ([0.0, -1.2, 0.0], "1.2 rad about -y"),
        ([0.0, 0.0, 2.5], "2.5 rad about z"),
        (list(np.array([1.0, 2.0, -2.0]) / 3.0 * 1.0), "1 rad about (1, 2, -2)/3"),
    ],
)
def test_log_map_of_known_rotations(rotvec: list, what: str) -> None:
    # GIVEN a rotation of known angle and axis (Rodrigues via scipy)
    r = Rotation.from_rotvec(rotvec).as_matrix()
    # WHEN its log is taken
    v = np.array(log_map(as_mat3(r)))
    # THEN it is the axis times the angle
    np.testing.assert_allclose(v, rotvec, atol=1e-12, err_msg=what)


@SETTINGS
@given(rotvec_strategy)
def test_log_map_matches_scipy_and_exp_log_is_identity(t: tuple) -> None:
    # GIVEN a rotation of angle in [0, pi - 1e-3]
    w = rotvec_of(t)
    r = Rotation.from_rotvec(w).as_matrix()
    # WHEN its log is taken
    v = np.array(log_map(as_mat3(r)))
    # THEN it is scipy's rotation vector, and exp(log R) = R
    np.testing.assert_allclose(v, Rotation.from_matrix(r).as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(Rotation.from_rotvec(v).as_matrix(), r, atol=1e-12)


@pytest.mark.parametrize("angle_rad", [0.0, 1e-12, 1e-9, 1e-7, 1e-6, 2e-6, 1e-5, 1e-3])
def test_log_map_small_angles(angle_rad: float) -> None:
    # GIVEN a small rotation about a generic axis (both sides of the 1e-6 rad series switch)
    axis = np.array([2.0, -1.0, 2.0]) / 3.0
    r = Rotation.from_rotvec(axis * angle_rad).as_matrix()
    # WHEN its log is taken
    v = np.array(log_map(as_mat3(r)))
    # THEN it is axis * angle to relative precision 1e-9 (no 0/0, no acos precision loss)
    np.testing.assert_allclose(v, axis * angle_rad, rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("delta", [1e-2, 1e-3, 1e-4])
def test_log_map_near_pi_is_accurate(delta: float) -> None:
    # GIVEN a rotation by pi - delta, delta >= 1e-4
    axis = np.array([1.0, -2.0, 0.5]) / math.sqrt(5.25)
    r = Rotation.from_rotvec(axis * (math.pi - delta)).as_matrix()
    # WHEN its log is taken
    v = np.array(log_map(as_mat3(r)))
    # THEN angle and axis are right to 1e-7 (the acos of (tr - 1)/2 near -1 costs digits: error ~ 1e-16/delta^2)
    np.testing.assert_allclose(v, axis * (math.pi - delta), atol=1e-7)


@pytest.mark.parametrize("delta", [1e-7, 1e-8, 0.0])
def test_log_map_at_and_next_to_pi(delta: float) -> None:
    # GIVEN a rotation by pi - delta with delta < 1e-6, including exactly pi
    axis = np.array([1.0, -2.0, 0.5]) / math.sqrt(5.25)
    if delta == 0.0:
        r = 2.0 * np.outer(axis, axis) - np.eye(3)  # exactly symmetric: R = 2 a a^T - I
    else:
        r = Rotation.from_rotvec(axis * (math.pi - delta)).as_matrix()
    # WHEN its log is taken
    v = np.array(log_map(as_mat3(r)))
    # THEN its magnitude is the angle and exp(log R) = R (to 1e-6: the axis is ill-conditioned here)
    assert np.linalg.norm(v) == pytest.approx(math.pi - delta, abs=1e-6)
    np.testing.assert_allclose(Rotation.from_rotvec(v).as_matrix(), r, atol=1e-6)


def test_vee_is_the_inverse_of_hat() -> None:
    # GIVEN a skew matrix hat(w), WHEN vee is applied THEN w comes back
    w = (0.3, -0.7, 1.1)
    hat = Mat3(0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0)
    assert vee(hat) == pytest.approx(w)


# ----- SCALAR and BATCH --------------------------------------------------------------------------


def test_scalar_and_batch_give_the_same_numbers() -> None:
    # GIVEN N random attitudes, Euler rates and rotations
    rng = np.random.default_rng(7)
    n = 64
    roll = rng.uniform(-1.4, 1.4, n)
    pitch = rng.uniform(-math.pi, math.pi, n)
    yaw = rng.uniform(-math.pi, math.pi, n)
    rates = rng.uniform(-3.0, 3.0, (3, n))
    rotvecs = Rotation.random(n, random_state=3).as_rotvec()
    rotvecs[:4] *= np.array([0.0, 1e-9, 1e-7, 1e-3])[:, None] / np.linalg.norm(rotvecs[:4], axis=1, keepdims=True)
    mats = Rotation.from_rotvec(rotvecs).as_matrix()
    batch_mat = Mat3(*(mats[:, i, j] for i in range(3) for j in range(3)))
    # WHEN each function runs once on (N,) arrays (BATCH) and N times on floats (SCALAR)
    e_b = EulerZXY(roll, pitch, yaw)
    outs_b = {
        "R": rotation_from_euler_zxy(e_b, BATCH),
        "euler": euler_zxy_from_rotation(rotation_from_euler_zxy(e_b, BATCH), BATCH),
        "eq3": body_rates_from_euler_rates(e_b, Vec3(*rates), BATCH),
        "quat": quat_from_rotation(batch_mat, BATCH),
        "log": log_map(batch_mat, BATCH),
    }
    for k in range(n):
        e = EulerZXY(float(roll[k]), float(pitch[k]), float(yaw[k]))
        m = as_mat3(mats[k])
        outs_s = {
            "R": rotation_from_euler_zxy(e, SCALAR),
            "euler": euler_zxy_from_rotation(rotation_from_euler_zxy(e, SCALAR), SCALAR),
            "eq3": body_rates_from_euler_rates(e, Vec3(*rates[:, k].tolist()), SCALAR),
            "quat": quat_from_rotation(m, SCALAR),
            "log": log_map(m, SCALAR),
        }
        # THEN vehicle k of the batch has the numbers of the k-th scalar call (math vs numpy
        # elementary functions may differ in the last bit)
        for name, scalar_out in outs_s.items():
            batch_out = [float(np.asarray(c)[k]) for c in outs_b[name]]
            np.testing.assert_allclose(batch_out, scalar_out, rtol=1e-13, atol=1e-15, err_msg=f"{name}[{k}]")


def _generic_quat(r: Mat3) -> tuple:
    from quadrotor.rotation import _quat_from_rotation

    return tuple(_quat_from_rotation(r, SCALAR))


@SETTINGS
@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=3), angle)
def test_the_scalar_quaternion_is_the_select_chains_bit_for_bit(axis: list[float], turn: float) -> None:
    # GIVEN a rotation about any axis by any angle (every pivot of Shepperd's method comes up)
    norm = math.sqrt(sum(a * a for a in axis))
    rotvec = [a / norm * turn for a in axis] if norm > 1e-6 else [0.0, 0.0, turn]
    r = as_mat3(Rotation.from_rotvec(rotvec).as_matrix())
    # WHEN the scalar path picks its pivot first and computes its candidate alone
    # THEN it is the backend-generic chain of selects over all four, to the last bit
    assert tuple(quat_from_rotation(r)) == _generic_quat(r)


@pytest.mark.parametrize("r", [
    Mat3(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),  # identity: pivot w
    Mat3(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),  # pi about x: pivot x
    Mat3(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0),  # pi about y
    Mat3(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0),  # pi about z
    Mat3(0.0, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0),  # ties between x and y
    Mat3(*(0.0,) * 9),  # not a rotation: every t is 1, the tie goes to w
])
def test_the_scalar_quaternion_breaks_ties_as_the_select_chain(r: Mat3) -> None:
    assert tuple(quat_from_rotation(r)) == _generic_quat(r)


def test_the_scalar_quaternion_of_a_nan_matrix_is_the_select_chains():
    r = Mat3(math.nan, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    assert [math.isnan(c) for c in quat_from_rotation(r)] == [math.isnan(c) for c in _generic_quat(r)]
