"""Small fixed-size vectors and matrices whose entries are floats or (N,) arrays.

Plain tuples of components beat numpy for 3-vectors by an order of magnitude (docs/field-notes.md
"Cost of a control step in Python") and the same code runs on batches when the components are arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class Vec3(NamedTuple):
    x: float
    y: float
    z: float


class Mat3(NamedTuple):
    """Row-major 3x3 matrix: ``m12`` is row 1, column 2."""

    m11: float
    m12: float
    m13: float
    m21: float
    m22: float
    m23: float
    m31: float
    m32: float
    m33: float


ZERO3 = Vec3(0.0, 0.0, 0.0)
E3 = Vec3(0.0, 0.0, 1.0)
IDENTITY3 = Mat3(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def add(a: Vec3, b: Vec3) -> Vec3:
    return Vec3(a.x + b.x, a.y + b.y, a.z + b.z)


def sub(a: Vec3, b: Vec3) -> Vec3:
    return Vec3(a.x - b.x, a.y - b.y, a.z - b.z)


def scale(s, a: Vec3) -> Vec3:
    return Vec3(s * a.x, s * a.y, s * a.z)


def dot(a: Vec3, b: Vec3):
    return a.x * b.x + a.y * b.y + a.z * b.z


def cross(a: Vec3, b: Vec3) -> Vec3:
    return Vec3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x)


def mul(a: Vec3, b: Vec3) -> Vec3:
    """Component-wise product (diagonal matrix times vector)."""
    return Vec3(a.x * b.x, a.y * b.y, a.z * b.z)


def mat_vec(m: Mat3, v: Vec3) -> Vec3:
    return Vec3(
        m.m11 * v.x + m.m12 * v.y + m.m13 * v.z,
        m.m21 * v.x + m.m22 * v.y + m.m23 * v.z,
        m.m31 * v.x + m.m32 * v.y + m.m33 * v.z,
    )


def mat_t_mat(a: Mat3, b: Mat3) -> Mat3:
    """``a.T @ b``."""
    return Mat3(
        a.m11 * b.m11 + a.m21 * b.m21 + a.m31 * b.m31,
        a.m11 * b.m12 + a.m21 * b.m22 + a.m31 * b.m32,
        a.m11 * b.m13 + a.m21 * b.m23 + a.m31 * b.m33,
        a.m12 * b.m11 + a.m22 * b.m21 + a.m32 * b.m31,
        a.m12 * b.m12 + a.m22 * b.m22 + a.m32 * b.m32,
        a.m12 * b.m13 + a.m22 * b.m23 + a.m32 * b.m33,
        a.m13 * b.m11 + a.m23 * b.m21 + a.m33 * b.m31,
        a.m13 * b.m12 + a.m23 * b.m22 + a.m33 * b.m32,
        a.m13 * b.m13 + a.m23 * b.m23 + a.m33 * b.m33,
    )


def from_columns(c1: Vec3, c2: Vec3, c3: Vec3) -> Mat3:
    return Mat3(c1.x, c2.x, c3.x, c1.y, c2.y, c3.y, c1.z, c2.z, c3.z)


def column3(m: Mat3) -> Vec3:
    """Third column: for a body-to-world rotation, the body z axis in world coordinates."""
    return Vec3(m.m13, m.m23, m.m33)


def along_diagonal(magnitude):
    """A vector of length ``magnitude`` along (1, 1, 1)/sqrt(3), the same on every axis (the direction
    of :func:`quadrotor.disturbance.uniform_disturbance`)."""
    a = magnitude / math.sqrt(3.0)
    return Vec3(a, a, a)
