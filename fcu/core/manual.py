"""Manual control: MANUAL_CONTROL sticks, as PX4 reads them for a multicopter, to each manual mode's setpoint.

Sticks. MANUAL_CONTROL's x (pitch: forward +), y (roll: right +) and r (yaw: clockwise seen from
above +) are -1000..1000, z (throttle) 0..1000 with 500 the centre; PX4 reads them as x / 1000,
y / 1000, r / 1000 and z / 500 - 1, each -1..1 (:func:`sticks_from_manual_control`). Shaping as PX4's
``math::expo_deadzone``: a deadzone MPC_HOLD_DZ rescaled so the curve stays continuous, then the
expo curve (1 - e) x + e x^3 (MPC_XY_MAN_EXPO, MPC_Z_MAN_EXPO, MPC_YAW_EXPO); the tilt sticks of
ALTCTL and STABILIZED and STABILIZED's throttle are not shaped (PX4: "does not apply to manual
throttle and direct attitude piloting by stick").

Modes, each a pure function of (sticks, vehicle state, the previous :class:`ManualHold`, dt) returning
the setpoint and the next hold; a mode starts from ``ManualHold()``:

- :func:`position_mode` (POSCTL): a :class:`~fcu.core.setpoints.TrajectorySetpoint` for the setpoint
  shaper. Horizontal velocity in the heading frame up to MPC_VEL_MANUAL, climb rate up to
  MPC_Z_VEL_MAX_UP / _DN, yaw rate up to MPC_MAN_Y_MAX. Centred sticks brake (velocity 0, the shaper
  decelerates at its limits) and, once the vehicle is slower than MPC_HOLD_MAX_XY (MPC_HOLD_MAX_Z
  vertically), hold the point where it stops: where the shaper's reference came to rest when it is
  given (no step back), else the vehicle's position plus v|v| / (2 a), a the braking limit. A centred
  yaw stick holds the heading where the turn stops, the same way.
- :func:`altitude_mode` (ALTCTL): roll and pitch from the sticks (tilt up to MPC_MAN_TILT_MAX, the
  tilt vector's length limited, as PX4's), heading from the integrated yaw rate (smoothed by
  MPC_MAN_Y_TAU), and the vertical part of POSCTL (climb rate, altitude held when centred) for
  :func:`fcu.core.attitude_targets.altitude_hold_target`.
- :func:`stabilized_mode` (STABILIZED): roll, pitch and heading as ALTCTL, the throttle stick as the
  collective thrust on PX4's curve through MPC_THR_HOVER at centre (MPC_MANTHR_MIN at the bottom, 0 when
  landed, MPC_THR_MAX at the top): an :class:`~fcu.core.setpoints.AttitudeSetpoint`.

Frames: the world is ENU (yaw counter-clockwise from east), so a clockwise yaw stick is a negative yaw
rate and a right roll stick tilts towards the body's -y (FLU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fcu.core.attitude_targets import rotate_by, world_yaw_rate_in_body
from fcu.core.navigator import heading_rad
from fcu.core.setpoint_shaper import near_angle, yaw_rate_rad_s
from fcu.core.setpoints import XY, Accepted, AttitudeSetpoint, CheckResult, Rejected, TrajectorySetpoint
from fcu.core.trajectory import TrajectorySample
from quadrotor.rotation import Quat, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

# The shaper's reference counts as stopped below this speed [m/s, rad/s]: the hold is locked there.
REFERENCE_STOPPED = 0.01
STICK_FULL = 1000.0  # MANUAL_CONTROL x, y, r: -1000..1000; z: 0..1000
INVALID_AXIS = 32767  # INT16_MAX: MANUAL_CONTROL's "this axis is not given"; read as centred


class Sticks(NamedTuple):
    """Stick positions -1..1 as PX4 names them: pitch forward +, roll right +, yaw clockwise +, throttle up +."""

    pitch: float = 0.0
    roll: float = 0.0
    yaw: float = 0.0
    throttle: float = 0.0


def sticks_from_manual_control(x, y, z, r) -> CheckResult:
    """MANUAL_CONTROL's axes to :class:`Sticks`: Rejected if one is not a finite number; beyond its range it
    is clamped (named in ``clamped``); INT16_MAX (axis not given) reads as centred."""
    raw = {"x": x, "y": y, "z": z, "r": r}
    bad = [k for k, v in raw.items() if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)]
    if bad:
        return Rejected(f"MANUAL_CONTROL not finite in {', '.join(bad)}")
    clamped = []

    def axis(name: str, value: float, centre: float, half_span: float) -> float:
        if value == INVALID_AXIS:
            return 0.0
        stick = (value - centre) / half_span
        if abs(stick) > 1.0:
            clamped.append(name)
            stick = math.copysign(1.0, stick)
        return float(stick)

    sticks = Sticks(pitch=axis("x", x, 0.0, STICK_FULL), roll=axis("y", y, 0.0, STICK_FULL),
                    yaw=axis("r", r, 0.0, STICK_FULL), throttle=axis("z", z, STICK_FULL / 2.0, STICK_FULL / 2.0))
    return Accepted(sticks, tuple(clamped))


# ---- PX4's stick shaping (mathlib Functions.hpp) ------------------------------------------------

def deadzone(value: float, dz: float) -> float:
    """0 within +-dz, then linear and continuous up to +-1 (dz limited to 0.99, as PX4)."""
    x = min(max(value, -1.0), 1.0)
    d = min(max(dz, 0.0), 0.99)
    return 0.0 if abs(x) <= d else (x - math.copysign(d, x)) / (1.0 - d)


def expo(value: float, e: float) -> float:
    """(1 - e) x + e x^3 on x in -1..1: e = 0 linear, e = 1 cubic."""
    x = min(max(value, -1.0), 1.0)
    ec = min(max(e, 0.0), 1.0)
    return (1.0 - ec) * x + ec * x * x * x


def expo_deadzone(value: float, e: float, dz: float) -> float:
    return expo(deadzone(value, dz), e)


def throttle_curve(stick: float, hover: float, minimum: float, maximum: float) -> float:
    """PX4's stabilized throttle (MPC_THR_CURVE rescaled to MPC_THR_HOVER): -1 -> minimum, 0 -> hover,
    1 -> maximum, linear between; normalised thrust 0..1."""
    x = min(max(stick, -1.0), 1.0)
    if x <= 0.0:
        return minimum + (hover - minimum) * (x + 1.0)
    return hover + (maximum - hover) * x


# ---- settings and hold --------------------------------------------------------------------------

@dataclass(frozen=True)
class ManualSettings:
    """What the sticks command (SI, rad): PX4's parameters, read by :meth:`from_parameters`."""

    horizontal_speed_m_s: float = 10.0  # MPC_VEL_MANUAL (at most MPC_XY_VEL_MAX)
    up_speed_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    down_speed_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    horizontal_acceleration_m_s2: float = 3.0  # MPC_ACC_HOR: braking, for where the vehicle stops
    up_acceleration_m_s2: float = 4.0  # MPC_ACC_UP_MAX
    down_acceleration_m_s2: float = 3.0  # MPC_ACC_DOWN_MAX
    max_tilt_rad: float = math.radians(35.0)  # MPC_MAN_TILT_MAX
    max_yaw_rate_rad_s: float = math.radians(150.0)  # MPC_MAN_Y_MAX
    yaw_time_constant_s: float = 0.08  # MPC_MAN_Y_TAU
    deadzone: float = 0.1  # MPC_HOLD_DZ
    horizontal_expo: float = 0.6  # MPC_XY_MAN_EXPO
    vertical_expo: float = 0.6  # MPC_Z_MAN_EXPO
    yaw_expo: float = 0.6  # MPC_YAW_EXPO
    hold_max_horizontal_m_s: float = 0.8  # MPC_HOLD_MAX_XY (0: hold at any speed)
    hold_max_vertical_m_s: float = 0.6  # MPC_HOLD_MAX_Z (0: hold at any speed)
    hover_thrust: float = 0.5  # MPC_THR_HOVER
    max_thrust: float = 1.0  # MPC_THR_MAX
    min_thrust: float = 0.08  # MPC_MANTHR_MIN

    @classmethod
    def from_parameters(cls, params) -> ManualSettings:
        g = params.get
        return cls(min(g("MPC_VEL_MANUAL"), g("MPC_XY_VEL_MAX")), g("MPC_Z_VEL_MAX_UP"), g("MPC_Z_VEL_MAX_DN"),
                   g("MPC_ACC_HOR"), g("MPC_ACC_UP_MAX"), g("MPC_ACC_DOWN_MAX"), math.radians(g("MPC_MAN_TILT_MAX")),
                   math.radians(g("MPC_MAN_Y_MAX")), g("MPC_MAN_Y_TAU"), g("MPC_HOLD_DZ"), g("MPC_XY_MAN_EXPO"),
                   g("MPC_Z_MAN_EXPO"), g("MPC_YAW_EXPO"), g("MPC_HOLD_MAX_XY"), g("MPC_HOLD_MAX_Z"),
                   g("MPC_THR_HOVER"), g("MPC_THR_MAX"), g("MPC_MANTHR_MIN"))

    @property
    def yaw_acceleration_rad_s2(self) -> float:
        """How fast the smoothed yaw rate can change at full stick (where a released turn stops)."""
        return self.max_yaw_rate_rad_s / max(self.yaw_time_constant_s, 0.01)


@dataclass(frozen=True)
class ManualHold:
    """What a manual mode carries from one call to the next: the position, altitude and heading held (None:
    not holding), and the smoothed yaw rate. ``ManualHold()`` on entering a mode."""

    position_xy_m: XY | None = None
    altitude_m: float | None = None
    yaw_rad: float | None = None  # held heading (POSCTL) or the heading setpoint (ALTCTL, STABILIZED)
    yaw_rate_rad_s: float = 0.0


class ManualOutput(NamedTuple):
    setpoint: object  # TrajectorySetpoint (POSCTL), AltitudeSetpoint (ALTCTL), AttitudeSetpoint (STABILIZED)
    hold: ManualHold


class AltitudeSetpoint(NamedTuple):
    """ALTCTL: the attitude from the sticks, its turn rate about the vertical, and the vertical setpoint (a
    TrajectorySetpoint with z only) for the shaper and :func:`~fcu.core.attitude_targets.altitude_hold_target`."""

    attitude: Quat
    yaw_rate_rad_s: float
    vertical: TrajectorySetpoint


def _stop_point(position: float, speed: float, acceleration: float) -> float:
    return position + speed * abs(speed) / (2.0 * acceleration)


def _holding(speed: float, threshold: float) -> bool:
    return threshold <= 0.0 or abs(speed) <= threshold


def _vertical(sticks: Sticks, state: VehicleState, hold: ManualHold, s: ManualSettings,
              reference: TrajectorySample | None):
    """Climb rate from the throttle stick, or the altitude held: (position_z, velocity_z, altitude held)."""
    climb = expo_deadzone(sticks.throttle, s.vertical_expo, s.deadzone)
    if climb != 0.0:
        return None, climb * (s.up_speed_m_s if climb > 0.0 else s.down_speed_m_s), None
    if hold.altitude_m is not None:
        return hold.altitude_m, None, hold.altitude_m
    z, vz = state.position_m.z, state.velocity_m_s.z
    if not _holding(vz, s.hold_max_vertical_m_s):
        return None, 0.0, None  # brake first
    if reference is not None:
        if abs(reference.velocity.z) > REFERENCE_STOPPED:
            return None, 0.0, None
        return reference.position.z, None, reference.position.z
    braking = s.down_acceleration_m_s2 if vz > 0.0 else s.up_acceleration_m_s2
    held = _stop_point(z, vz, braking)
    return held, None, held


def _yaw_stick_rate(sticks: Sticks, s: ManualSettings) -> float:
    """World yaw rate [rad/s, ENU] the yaw stick asks for (clockwise stick: negative)."""
    return -expo_deadzone(sticks.yaw, s.yaw_expo, s.deadzone) * s.max_yaw_rate_rad_s


def position_mode(sticks: Sticks, state: VehicleState, hold: ManualHold, settings: ManualSettings = ManualSettings(),
                  reference: TrajectorySample | None = None) -> ManualOutput:
    """POSCTL (module docstring): the setpoint for the shaper and the next hold. ``reference``: the shaper's
    latest sample, so a hold begins where the reference stopped."""
    s = settings
    forward = expo_deadzone(sticks.pitch, s.horizontal_expo, s.deadzone)
    right = expo_deadzone(sticks.roll, s.horizontal_expo, s.deadzone)
    size = math.hypot(forward, right)
    if size > 1.0:  # diagonal full stick: full speed, not sqrt(2) of it
        forward, right = forward / size, right / size
    heading = heading_rad(state)
    position_xy = velocity_xy = None
    held_xy = None
    if forward != 0.0 or right != 0.0:
        c, sn = math.cos(heading), math.sin(heading)
        ahead, left = forward * s.horizontal_speed_m_s, -right * s.horizontal_speed_m_s  # heading frame, FLU
        velocity_xy = (c * ahead - sn * left, sn * ahead + c * left)
    elif hold.position_xy_m is not None:
        position_xy = held_xy = hold.position_xy_m
    else:
        v = state.velocity_m_s
        if not _holding(math.hypot(v.x, v.y), s.hold_max_horizontal_m_s):
            velocity_xy = (0.0, 0.0)  # brake first
        elif reference is not None:
            if math.hypot(reference.velocity.x, reference.velocity.y) > REFERENCE_STOPPED:
                velocity_xy = (0.0, 0.0)
            else:
                position_xy = held_xy = (reference.position.x, reference.position.y)
        else:
            a = s.horizontal_acceleration_m_s2
            p = state.position_m
            position_xy = held_xy = (_stop_point(p.x, v.x, a), _stop_point(p.y, v.y, a))
    position_z, velocity_z, held_z = _vertical(sticks, state, hold, s, reference)
    rate = _yaw_stick_rate(sticks, s)
    yaw = yaw_rate = held_yaw = None
    if rate != 0.0:
        yaw_rate = rate
    elif hold.yaw_rad is not None:
        yaw = held_yaw = hold.yaw_rad
    elif reference is not None:
        if abs(reference.yaw_rate_rad_s) > REFERENCE_STOPPED:
            yaw_rate = 0.0
        else:
            yaw = held_yaw = reference.yaw_rad
    else:
        turning = yaw_rate_rad_s(state)
        yaw = held_yaw = near_angle(heading + turning * abs(turning) / (2.0 * s.yaw_acceleration_rad_s2), heading)
    setpoint = TrajectorySetpoint(position_xy_m=position_xy, position_z_m=position_z, velocity_xy_m_s=velocity_xy,
                                  velocity_z_m_s=velocity_z, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate)
    return ManualOutput(setpoint, ManualHold(held_xy, held_z, held_yaw, 0.0))


def stick_attitude(sticks: Sticks, yaw_rad: float, max_tilt_rad: float) -> Quat:
    """The attitude the roll and pitch sticks ask for at heading ``yaw_rad``: PX4's tilt vector (roll, pitch)
    times the maximum tilt, its length limited to it, as a rotation about the heading frame's axes (a
    right roll tilts the thrust to the right, a forward pitch forwards)."""
    tilt_x, tilt_y = sticks.roll * max_tilt_rad, sticks.pitch * max_tilt_rad  # about body x (roll), y (pitch)
    size = math.hypot(tilt_x, tilt_y)
    if size > max_tilt_rad:
        tilt_x, tilt_y = tilt_x * max_tilt_rad / size, tilt_y * max_tilt_rad / size
    heading = Quat(math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))
    return rotate_by(heading, Vec3(tilt_x, tilt_y, 0.0))


def _heading_setpoint(sticks: Sticks, state: VehicleState, hold: ManualHold, dt_s: float, s: ManualSettings,
                      smoothed: bool) -> tuple[float, float]:
    """The heading setpoint integrated from the yaw stick's rate (smoothed by MPC_MAN_Y_TAU if asked):
    (heading, yaw rate)."""
    rate = _yaw_stick_rate(sticks, s)
    if smoothed and s.yaw_time_constant_s > 0.0:
        rate = hold.yaw_rate_rad_s + (rate - hold.yaw_rate_rad_s) * dt_s / (s.yaw_time_constant_s + dt_s)
    heading = hold.yaw_rad if hold.yaw_rad is not None else heading_rad(state)
    return heading + rate * dt_s, rate


def altitude_mode(sticks: Sticks, state: VehicleState, hold: ManualHold, dt_s: float,
                  settings: ManualSettings = ManualSettings(), reference: TrajectorySample | None = None) -> ManualOutput:
    """ALTCTL (module docstring); call at the position rate, ``dt_s`` its period; ``reference`` as for
    :func:`position_mode` (its vertical part)."""
    s = settings
    heading, rate = _heading_setpoint(sticks, state, hold, dt_s, s, smoothed=True)
    attitude = stick_attitude(sticks, heading, s.max_tilt_rad)
    position_z, velocity_z, held_z = _vertical(sticks, state, hold, s, reference)
    vertical = TrajectorySetpoint(position_z_m=position_z, velocity_z_m_s=velocity_z)
    return ManualOutput(AltitudeSetpoint(attitude, rate, vertical), ManualHold(None, held_z, heading, rate))


def stabilized_mode(sticks: Sticks, state: VehicleState, hold: ManualHold, dt_s: float,
                    settings: ManualSettings = ManualSettings(), landed: bool = False) -> ManualOutput:
    """STABILIZED (module docstring); ``landed``: the minimum throttle is 0 on the ground, as PX4's."""
    s = settings
    heading, rate = _heading_setpoint(sticks, state, hold, dt_s, s, smoothed=False)
    attitude = stick_attitude(sticks, heading, s.max_tilt_rad)
    thrust = throttle_curve(sticks.throttle, s.hover_thrust, 0.0 if landed else s.min_thrust, s.max_thrust)
    body_rate = world_yaw_rate_in_body(rotation_from_quat(attitude), rate)
    return ManualOutput(AttitudeSetpoint(thrust, attitude, body_rate), ManualHold(None, None, heading, rate))
