"""The setpoint shaper: the latest trajectory setpoint turned into a reference the controllers can follow.

Offboard setpoints and stick commands arrive as steps: a position 50 m away, a velocity that jumps from 0
to 5 m/s, a yaw half a turn round. The paper's laws fed such a step ask for tilts beyond 80 degrees and
rotor speeds far outside their range. :class:`SetpointShaper` is a :class:`~fcu.core.loop.Reference`
(``sample(t_s)``, ``position_at(t_s)``) whose position, velocity, acceleration and jerk stay within
PX4's limits, with no step in position, velocity or acceleration, and which tracks a reachable setpoint
exactly (position, velocity and acceleration feed-forward all met once it has caught up).

Design. Jerk-limited, like PX4's own trajectory generators (VelocitySmoothing / PositionSmoothing), not
a linear filter: a critically damped filter slows down exponentially and never cruises, so a far
position would be approached at ever lower speed, and its peaks scale with the step, so no limit holds
by construction. Here the reference is a triple integrator driven by piecewise-constant jerk, one piece
per position tick (``dt_s``, 10 ms), in two parts:

1. A nominal law. A position target gives a velocity command along the way to it, at the speed limit
   but no faster than one can stop from within the distance left, jerk-limited braking:
   ``v_brake(d) = sqrt(A^4 / (4 J^2) + 2 A d) - A^2 / (2 J)`` (A the braking acceleration, a share
   :data:`BRAKING_SHARE` of the smaller limit, J the jerk limit), plus the setpoint's velocity. As the
   distance closes that command falls at ``v_brake'(d)`` times the closing speed: that deceleration is
   fed forward (with the setpoint's acceleration), or the velocity loop lags the curve and overshoots.
   The velocity loop compares where command and reference go once their accelerations are braked to
   zero (``v + a |a| / (2 J)``) and pushes along that error, no harder than the acceleration limit, than
   can be braked in time (``sqrt(2 s J |e|)``, s = :data:`VELOCITY_BRAKING_SHARE`) or than ``k_v |e|``.
   Then ``j = k_a (a_cmd - a)``, its norm limited to J. Near the target the loops are linear with a
   triple pole at ``-w`` (``k_a = 3 w``, ``k_v = w``, position gain ``w / 3`` = the slope of ``v_brake``
   at 0, ``w = 6 J / A``), so the reference settles without ringing.
2. A safety filter that makes the limits hold at every position tick whatever the nominal law asks. The
   state is kept where braking the acceleration to zero at the jerk limit keeps the velocity inside its
   limits: ``|v| <= V`` and ``|v + a |a| / (2 J)| <= V`` (the velocity where braking now ends; braking
   moves ``v`` along the straight segment between the two, inside the convex limit set). A nominal
   jerk that would break this at the end of the tick is blended towards braking (bisection) until it
   holds; exact braking (jerk -J along ``a``, switched off when ``a`` reaches zero inside the tick)
   always holds it. The acceleration stays inside its (convex) limits because each tick moves it
   towards a point inside them (``k_a dt <= 1``).

Measured (tests/unit/test_setpoint_shaper.py): no limit broken over random setpoint sequences; far
positions reached at the speed limit with no overshoot, except about 1 cm after a long descent at
MPC_Z_VEL_MAX_DN.

Horizontal (x, y: disc limits MPC_XY_VEL_MAX, MPC_ACC_HOR) and vertical (z: MPC_Z_VEL_MAX_UP / _DN,
MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX) are shaped apart, as PX4's limits are. Yaw is a double integrator:
a yaw setpoint is approached at MPC_YAWRAUTO_MAX with MPC_YAWRAUTO_ACC (the shorter way round, the
reference yaw stays continuous), a yaw rate alone is integrated, and a yaw rate given with a yaw moves
that yaw on (feed-forward), as a velocity moves a position.

A setpoint's velocity (and acceleration) describe how its position moves: between two setpoints the
target moves on with them (a 50 Hz stream of a moving point is tracked without lag), and a velocity
without a position is integrated. A new setpoint is used from the next position tick: at most one
position period after it arrived. Time is an argument; ``sample`` and ``position_at`` advance the state
to the time asked (non-decreasing), tick by tick on the grid started by :meth:`SetpointShaper.reset`.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from fcu.core.navigator import heading_rad
from fcu.core.setpoints import Accepted, CheckResult, TrajectoryLimits, TrajectorySetpoint, check_trajectory_setpoint
from fcu.core.trajectory import TrajectorySample
from quadrotor.rotation import euler_zxy_from_rotation, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

# Share of the acceleration limit the braking curve plans with: the rest absorbs the lag of the inner
# loops, so the reference reaches a far target without overshooting it.
BRAKING_SHARE = 0.7
VELOCITY_BRAKING_SHARE = 0.8
# Yaw: position gain near the target [1/s] (rate gain 4x: critically damped), braking share.
YAW_GAIN_1_S = 2.0
YAW_BRAKING_SHARE = 0.5
_BISECTIONS = 8
_EPS = 1e-12


@dataclass(frozen=True)
class ShaperLimits:
    """PX4's limits the reference keeps to (SI, rad). ``offboard`` / ``manual`` read them from parameters."""

    xy_speed_m_s: float = 12.0  # MPC_XY_VEL_MAX
    up_speed_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    down_speed_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    xy_acceleration_m_s2: float = 3.0  # MPC_ACC_HOR
    up_acceleration_m_s2: float = 4.0  # MPC_ACC_UP_MAX
    down_acceleration_m_s2: float = 3.0  # MPC_ACC_DOWN_MAX
    jerk_m_s3: float = 4.0  # MPC_JERK_AUTO (offboard), MPC_JERK_MAX (manual)
    yaw_rate_rad_s: float = math.radians(60.0)  # MPC_YAWRAUTO_MAX (offboard), MPC_MAN_Y_MAX (manual)
    yaw_acceleration_rad_s2: float = math.radians(20.0)  # MPC_YAWRAUTO_ACC

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            speed = name.endswith("speed_m_s") or name == "yaw_rate_rad_s"  # may be 0 (PX4: no motion that way)
            if not (math.isfinite(value) and (value >= 0.0 if speed else value > 0.0)):
                raise ValueError(f"ShaperLimits.{name} must be a {'non-negative' if speed else 'positive'} number, "
                                 f"got {value!r}")

    @classmethod
    def offboard(cls, params) -> ShaperLimits:
        """From a parameter table (anything with ``get(name)``): offboard and autonomous limits."""
        g = params.get
        return cls(g("MPC_XY_VEL_MAX"), g("MPC_Z_VEL_MAX_UP"), g("MPC_Z_VEL_MAX_DN"), g("MPC_ACC_HOR"),
                   g("MPC_ACC_UP_MAX"), g("MPC_ACC_DOWN_MAX"), g("MPC_JERK_AUTO"),
                   math.radians(g("MPC_YAWRAUTO_MAX")), math.radians(g("MPC_YAWRAUTO_ACC")))

    @classmethod
    def manual(cls, params) -> ShaperLimits:
        """Position mode: PX4's manual jerk (MPC_JERK_MAX) and yaw rate (MPC_MAN_Y_MAX, reached within
        MPC_MAN_Y_TAU: the yaw acceleration of PX4's first-order yaw filter at full stick)."""
        g = params.get
        yaw_rate = math.radians(g("MPC_MAN_Y_MAX"))
        tau = max(g("MPC_MAN_Y_TAU"), 0.01)  # 0: PX4's filter off; a step within a tick here
        return cls(g("MPC_XY_VEL_MAX"), g("MPC_Z_VEL_MAX_UP"), g("MPC_Z_VEL_MAX_DN"), g("MPC_ACC_HOR"),
                   g("MPC_ACC_UP_MAX"), g("MPC_ACC_DOWN_MAX"), g("MPC_JERK_MAX"), yaw_rate, max(yaw_rate / tau, 1e-3))

    def trajectory_limits(self) -> TrajectoryLimits:
        """What a setpoint may ask for before it is clamped (and reported)."""
        return TrajectoryLimits(self.xy_speed_m_s, self.up_speed_m_s, self.down_speed_m_s,
                                self.xy_acceleration_m_s2, self.up_acceleration_m_s2, self.down_acceleration_m_s2,
                                self.yaw_rate_rad_s)


# ---- small vectors as tuples (1 for z, 2 for x, y) ------------------------------------------------

Vector = tuple[float, ...]


def _add(a: Vector, b: Vector) -> Vector:
    return tuple(map(operator.add, a, b))


def _sub(a: Vector, b: Vector) -> Vector:
    return tuple(map(operator.sub, a, b))


def _scale(s: float, a: Vector) -> Vector:
    return tuple([s * x for x in a])


_norm = math.hypot  # a vector's length: _norm(*v)


class _Disc:
    """Horizontal limit: |v| <= radius."""

    def __init__(self, radius: float) -> None:
        self.radius = radius

    def contains(self, v: Vector) -> bool:
        return _norm(*v) <= self.radius * (1.0 + 1e-12) + _EPS

    def project(self, v: Vector) -> Vector:
        n = _norm(*v)
        return v if n <= self.radius else _scale(self.radius / n, v)

    def reach(self, unit: Vector) -> float:
        """The largest s with s * unit inside."""
        return self.radius

    def smallest_reach(self) -> float:
        return self.radius


class _Interval:
    """Vertical limit: low <= v <= high (low < 0 < high)."""

    def __init__(self, low: float, high: float) -> None:
        self.low, self.high = low, high

    def contains(self, v: Vector) -> bool:
        return self.low * (1.0 + 1e-12) - _EPS <= v[0] <= self.high * (1.0 + 1e-12) + _EPS

    def project(self, v: Vector) -> Vector:
        return (min(max(v[0], self.low), self.high),)

    def reach(self, unit: Vector) -> float:
        return self.high if unit[0] > 0.0 else -self.low

    def smallest_reach(self) -> float:
        return min(self.high, -self.low)


class Piece(NamedTuple):
    """Constant jerk for a while, within one tick."""

    duration_s: float
    jerk: Vector


class _Tick(NamedTuple):
    """One position tick of an axis group: its start state and its jerk pieces."""

    t0_s: float
    position: Vector
    velocity: Vector
    acceleration: Vector
    pieces: tuple[Piece, ...]


def _integrate(p: Vector, v: Vector, a: Vector, j: Vector, t: float) -> tuple[Vector, Vector, Vector]:
    """State after ``t`` seconds of constant jerk ``j`` (exact)."""
    t2, t3 = t * t / 2.0, t * t * t / 6.0
    if len(p) == 2:  # unrolled: the hot path of every tick
        (p0, p1), (v0, v1), (a0, a1), (j0, j1) = p, v, a, j
        return ((p0 + v0 * t + a0 * t2 + j0 * t3, p1 + v1 * t + a1 * t2 + j1 * t3),
                (v0 + a0 * t + j0 * t2, v1 + a1 * t + j1 * t2), (a0 + j0 * t, a1 + j1 * t))
    (p0,), (v0,), (a0,), (j0,) = p, v, a, j
    return (p0 + v0 * t + a0 * t2 + j0 * t3,), (v0 + a0 * t + j0 * t2,), (a0 + j0 * t,)


def _evaluate(tick: _Tick, t: float) -> tuple[Vector, Vector, Vector, Vector]:
    """Position, velocity, acceleration and jerk ``t`` seconds into ``tick`` (past its end: its last piece)."""
    p, v, a = tick.position, tick.velocity, tick.acceleration
    elapsed = 0.0
    for i, piece in enumerate(tick.pieces):
        last = i == len(tick.pieces) - 1
        if t <= elapsed + piece.duration_s or last:
            p, v, a = _integrate(p, v, a, piece.jerk, t - elapsed)
            return p, v, a, piece.jerk
        p, v, a = _integrate(p, v, a, piece.jerk, piece.duration_s)
        elapsed += piece.duration_s
    return p, v, a, _scale(0.0, a)


def braking_speed_m_s(distance_m: float, acceleration_m_s2: float, jerk_m_s3: float) -> float:
    """The speed from which a stop within ``distance_m`` is possible, braking at ``acceleration_m_s2``
    reached at ``jerk_m_s3`` (the stopping distance v^2 / (2 A) + v A / (2 J) solved for v)."""
    a, j = acceleration_m_s2, jerk_m_s3
    lead = a * a / (2.0 * j)
    return math.sqrt(lead * lead + 2.0 * a * max(distance_m, 0.0)) - lead


class _AxisGroup:
    """One group of axes (x, y or z) shaped together under its limit sets."""

    def __init__(self, speed: _Disc | _Interval, acceleration: _Disc | _Interval, jerk_m_s3: float,
                 dt_s: float) -> None:
        self.speed, self.acceleration, self.jerk = speed, acceleration, jerk_m_s3
        self.dt = dt_s
        # Triple pole at -w (module docstring), no faster than one jerk step per tick can follow (k_a dt <= 1).
        self.w = min(6.0 * jerk_m_s3 / (BRAKING_SHARE * acceleration.smallest_reach()), 1.0 / (3.0 * dt_s))
        self.k_a, self.k_v, self.k_p = 3.0 * self.w, self.w, self.w / 3.0

    def stop_velocity(self, v: Vector, a: Vector) -> Vector:
        """Where the velocity ends if the acceleration is braked to zero now at the jerk limit."""
        return _add(v, _scale(_norm(*a) / (2.0 * self.jerk), a))

    def safe(self, v: Vector, a: Vector) -> bool:
        return (self.acceleration.contains(a) and self.speed.contains(v)
                and self.speed.contains(self.stop_velocity(v, a)))

    def nominal_jerk(self, p: Vector, v: Vector, a: Vector, target_p: Vector | None, target_v: Vector | None,
                     target_a: Vector | None) -> Vector:
        """Part 1 of the module docstring: the jerk the three loops ask for."""
        zero = _scale(0.0, v)
        v_cmd: Vector | None = target_v
        a_ff = target_a if target_a is not None else zero
        if target_p is not None:
            e = _sub(target_p, p)
            distance = _norm(*e)
            v_cmd = target_v if target_v is not None else zero
            if distance > _EPS:
                unit = _scale(1.0 / distance, e)
                brake = BRAKING_SHARE * self.acceleration.smallest_reach()
                limit = self.speed.reach(unit)
                curve = braking_speed_m_s(distance, brake, self.jerk)
                linear = self.k_p * distance
                speed = min(limit, curve, linear)
                v_cmd = _add(v_cmd, _scale(speed, unit))
                # The command falls as the distance does (d/dt = -closing speed): that slope is the
                # deceleration to feed forward, or the velocity loop lags the braking curve and overshoots.
                if speed < limit:
                    closing = max(sum(vi * ui for vi, ui in zip(_sub(v, target_v or zero), unit)), 0.0)
                    slope = self.k_p if linear <= curve else brake / (curve + brake * brake / (2.0 * self.jerk))
                    a_ff = _add(a_ff, _scale(-slope * closing, unit))
        elif target_v is None and target_a is None:
            v_cmd = zero  # nothing asked: stop
        a_cmd = a_ff
        if v_cmd is not None:
            v_cmd = self.speed.project(v_cmd)
            # The velocity error between where command and reference go once their accelerations are braked to
            # zero at the jerk limit, and no more push than can be braked within what is left of it.
            error = _sub(self.stop_velocity(v_cmd, a_ff), self.stop_velocity(v, a))
            size = _norm(*error)
            if size > _EPS:
                unit = _scale(1.0 / size, error)
                push = min(self.acceleration.reach(unit), math.sqrt(VELOCITY_BRAKING_SHARE * 2.0 * self.jerk * size),
                           self.k_v * size)
                a_cmd = _add(a_cmd, _scale(push, unit))
        a_cmd = self.acceleration.project(a_cmd)
        j = _scale(self.k_a, _sub(a_cmd, a))
        n = _norm(*j)
        return j if n <= self.jerk else _scale(self.jerk / n, j)

    def step(self, t0_s: float, p: Vector, v: Vector, a: Vector, target_p: Vector | None, target_v: Vector | None,
             target_a: Vector | None) -> _Tick:
        """The next tick from state (p, v, a): the nominal jerk, kept safe (module docstring, part 2)."""
        dt = self.dt
        j = self.nominal_jerk(p, v, a, target_p, target_v, target_a)
        if not self.safe(v, a):  # outside the limits (a reset from a fast vehicle): the nominal law brings it in
            return _Tick(t0_s, p, v, a, (Piece(dt, j),))

        def safe_after(jerk: Vector) -> bool:
            _, v1, a1 = _integrate(p, v, a, jerk, dt)
            return self.safe(v1, a1)

        if safe_after(j):
            return _Tick(t0_s, p, v, a, (Piece(dt, j),))
        brake = self._braking(a)
        low, high = 0.0, 1.0  # blend share of braking: low unsafe, high safe (1 = exact braking)
        for _ in range(_BISECTIONS):
            mid = 0.5 * (low + high)
            if safe_after(_blend(j, brake[0].jerk, mid)):
                high = mid
            else:
                low = mid
        if high < 1.0:
            return _Tick(t0_s, p, v, a, (Piece(dt, _blend(j, brake[0].jerk, high)),))
        return _Tick(t0_s, p, v, a, brake)

    def _braking(self, a: Vector) -> tuple[Piece, ...]:
        """Jerk -J along ``a`` until it is zero, then none: the velocity stays on its way to stop_velocity."""
        n = _norm(*a)
        if n <= _EPS:
            return (Piece(self.dt, _scale(0.0, a)),)
        jerk = _scale(-self.jerk / n, a)
        t_zero = n / self.jerk
        if t_zero >= self.dt:
            return (Piece(self.dt, jerk),)
        return (Piece(t_zero, jerk), Piece(self.dt - t_zero, _scale(0.0, a)))


def _blend(a: Vector, b: Vector, share_b: float) -> Vector:
    return tuple((1.0 - share_b) * x + share_b * y for x, y in zip(a, b))


class _YawTick(NamedTuple):
    t0_s: float
    yaw_rad: float
    yaw_rate_rad_s: float
    yaw_acceleration_rad_s2: float


def near_angle(angle_rad: float, reference_rad: float) -> float:
    """``angle_rad`` shifted by whole turns to within pi of ``reference_rad`` (the shorter way round)."""
    return angle_rad + 2.0 * math.pi * round((reference_rad - angle_rad) / (2.0 * math.pi))


def yaw_rate_rad_s(state: VehicleState) -> float:
    """psi_dot from the body rates: Eq. 3 solved for it, psi_dot = (c_theta r - s_theta p) / c_phi."""
    e = euler_zxy_from_rotation(rotation_from_quat(state.attitude))
    p, _, r = state.body_rate_rad_s
    return (math.cos(e.pitch) * r - math.sin(e.pitch) * p) / max(math.cos(e.roll), 1e-6)


class SetpointShaper:
    """The position loop's :class:`~fcu.core.loop.Reference` in offboard and position mode (module docstring).

    Usage: ``reset(state, t_s)`` on entry, ``set_setpoint(setpoint, t_s)`` whenever one arrives (the answer
    says whether it was taken), ``sample(t_s)`` each position tick.
    """

    def __init__(self, limits: ShaperLimits = ShaperLimits(), dt_s: float = 0.01) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        self.dt_s = dt_s
        self.set_limits(limits)
        self.setpoint: TrajectorySetpoint | None = None
        self.setpoint_time_s = 0.0
        self.reset_to(0.0, Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0))

    def set_limits(self, limits: ShaperLimits) -> None:
        """New limits (parameters changed), from the next tick."""
        self.limits = limits
        l, dt = limits, self.dt_s
        self._xy = _AxisGroup(_Disc(l.xy_speed_m_s), _Disc(l.xy_acceleration_m_s2), l.jerk_m_s3, dt)
        self._z = _AxisGroup(_Interval(-l.down_speed_m_s, l.up_speed_m_s),
                             _Interval(-l.down_acceleration_m_s2, l.up_acceleration_m_s2), l.jerk_m_s3, dt)
        self._yaw_rate_gain = min(4.0 * YAW_GAIN_1_S, 1.0 / dt)

    # ---- entry and input -----------------------------------------------------------------------

    def reset(self, state: VehicleState, t_s: float, previous: TrajectorySample | None = None) -> None:
        """Start at the vehicle: its position, velocity, heading and yaw rate; the acceleration of the
        reference flown before (``previous``, none if not given), so the feed-forward has no step. The
        setpoint is forgotten: until one comes the reference stops where it can and holds."""
        yaw = heading_rad(state)
        if previous is not None:
            yaw = near_angle(yaw, previous.yaw_rad)
        acceleration = previous.acceleration if previous is not None else Vec3(0.0, 0.0, 0.0)
        rate = previous.yaw_rate_rad_s if previous is not None else yaw_rate_rad_s(state)
        self.reset_to(t_s, state.position_m, state.velocity_m_s, acceleration, yaw, rate)

    def reset_to(self, t_s: float, position_m: Vec3, velocity_m_s: Vec3, acceleration_m_s2: Vec3 = Vec3(0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, yaw_rate: float = 0.0) -> None:
        """Start from a given reference state at ``t_s`` (what :meth:`reset` does from the vehicle)."""
        p, v, a = position_m, velocity_m_s, acceleration_m_s2
        self.setpoint = None
        self._xy_tick = _Tick(t_s, (p[0], p[1]), (v[0], v[1]), (a[0], a[1]), (Piece(self.dt_s, (0.0, 0.0)),))
        self._z_tick = _Tick(t_s, (p[2],), (v[2],), (a[2],), (Piece(self.dt_s, (0.0,)),))
        self._yaw_tick = _YawTick(t_s, float(yaw_rad), float(yaw_rate), 0.0)
        self._planned = False  # the tick at t0 is planned at the first sample, with the setpoint known then

    def set_setpoint(self, setpoint: TrajectorySetpoint, t_s: float) -> CheckResult:
        """Take ``setpoint`` (arrived at vehicle time ``t_s``) from the next position tick, or refuse it and
        keep the last good one: :class:`~fcu.core.setpoints.Accepted` (what was clamped) or Rejected."""
        result = check_trajectory_setpoint(setpoint, self.limits.trajectory_limits())
        if isinstance(result, Accepted):
            self.setpoint, self.setpoint_time_s = result.setpoint, t_s
        return result

    # ---- the Reference protocol -------------------------------------------------------------------

    def sample(self, t_s: float) -> TrajectorySample:
        self._advance(t_s)
        dt_xy = t_s - self._xy_tick.t0_s
        p, v, a, j = _evaluate(self._xy_tick, dt_xy)
        pz, vz, az, jz = _evaluate(self._z_tick, t_s - self._z_tick.t0_s)
        y = self._yaw_tick
        ty = t_s - y.t0_s
        yaw = y.yaw_rad + y.yaw_rate_rad_s * ty + 0.5 * y.yaw_acceleration_rad_s2 * ty * ty
        rate = y.yaw_rate_rad_s + y.yaw_acceleration_rad_s2 * ty
        zero = Vec3(0.0, 0.0, 0.0)
        return TrajectorySample(Vec3(p[0], p[1], pz[0]), Vec3(v[0], v[1], vz[0]), Vec3(a[0], a[1], az[0]),
                                Vec3(j[0], j[1], jz[0]), zero, yaw, rate, y.yaw_acceleration_rad_s2)

    def position_at(self, t_s: float) -> Vec3:
        return self.sample(t_s).position

    # ---- ticks ------------------------------------------------------------------------------------

    def _advance(self, t_s: float) -> None:
        if not self._planned:
            self._plan(self._xy_tick.t0_s, self._xy_tick, self._z_tick, self._yaw_tick)
            self._planned = True
        while t_s >= self._xy_tick.t0_s + self.dt_s - 1e-9:
            t_next = self._xy_tick.t0_s + self.dt_s
            p, v, a, _ = _evaluate(self._xy_tick, self.dt_s)
            xy = _Tick(t_next, p, v, a, ())
            p, v, a, _ = _evaluate(self._z_tick, self.dt_s)
            z = _Tick(t_next, p, v, a, ())
            y = self._yaw_tick
            dt = self.dt_s
            yaw = _YawTick(t_next, y.yaw_rad + y.yaw_rate_rad_s * dt + 0.5 * y.yaw_acceleration_rad_s2 * dt * dt,
                           y.yaw_rate_rad_s + y.yaw_acceleration_rad_s2 * dt, 0.0)
            self._plan(t_next, xy, z, yaw)

    def _plan(self, t_s: float, xy: _Tick, z: _Tick, yaw: _YawTick) -> None:
        targets = self._targets(t_s)
        self._xy_tick = self._xy.step(t_s, xy.position, xy.velocity, xy.acceleration, *targets[0])
        self._z_tick = self._z.step(t_s, z.position, z.velocity, z.acceleration, *targets[1])
        self._yaw_tick = self._yaw_step(yaw, *targets[2])

    def _targets(self, t_s: float):
        """The setpoint moved on to ``t_s`` by its own velocity and acceleration: per group (position,
        velocity, acceleration) targets, and yaw (angle, rate)."""
        sp = self.setpoint
        if sp is None:
            return (None, None, None), (None, None, None), (None, None)
        tau = max(t_s - self.setpoint_time_s, 0.0)
        yaw = sp.yaw_rad
        if yaw is not None and sp.yaw_rate_rad_s is not None:
            yaw += sp.yaw_rate_rad_s * tau
        return (_moved(sp.position_xy_m, sp.velocity_xy_m_s, sp.acceleration_xy_m_s2, tau),
                _moved(_one(sp.position_z_m), _one(sp.velocity_z_m_s), _one(sp.acceleration_z_m_s2), tau),
                (yaw, sp.yaw_rate_rad_s))

    def _yaw_step(self, y: _YawTick, yaw_target: float | None, rate_target: float | None) -> _YawTick:
        l = self.limits
        rate_cmd = rate_target if rate_target is not None else 0.0  # a rate with a yaw is its feed-forward
        if yaw_target is not None:
            error = near_angle(yaw_target, y.yaw_rad) - y.yaw_rad
            speed = min(l.yaw_rate_rad_s, math.sqrt(2.0 * YAW_BRAKING_SHARE * l.yaw_acceleration_rad_s2 * abs(error)),
                        YAW_GAIN_1_S * abs(error))
            rate_cmd += math.copysign(speed, error)
        rate_cmd = min(max(rate_cmd, -l.yaw_rate_rad_s), l.yaw_rate_rad_s)
        accel = self._yaw_rate_gain * (rate_cmd - y.yaw_rate_rad_s)
        accel = min(max(accel, -l.yaw_acceleration_rad_s2), l.yaw_acceleration_rad_s2)
        return _YawTick(y.t0_s, y.yaw_rad, y.yaw_rate_rad_s, accel)


def _one(value: float | None) -> Vector | None:
    return None if value is None else (value,)


def _moved(position: Sequence[float] | None, velocity: Sequence[float] | None, acceleration: Sequence[float] | None,
           tau: float) -> tuple[Vector | None, Vector | None, Vector | None]:
    """Targets ``tau`` seconds after the setpoint: its position and velocity carried on by its own velocity
    and acceleration (where given)."""
    p = None if position is None else tuple(position)
    v = None if velocity is None else tuple(velocity)
    a = None if acceleration is None else tuple(acceleration)
    if v is None:
        return p, v, a
    a_moving = a if a is not None else _scale(0.0, v)
    if p is not None:
        p = tuple(pi + vi * tau + 0.5 * ai * tau * tau for pi, vi, ai in zip(p, v, a_moving))
    return p, _add(v, _scale(tau, a_moving)), a


