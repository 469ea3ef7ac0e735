"""The autopilot's typed parameter table: what PARAM_REQUEST_LIST / PARAM_READ / PARAM_SET serve.

Pure: no file I/O, no clock, no wire format. The MAVLink edge turns PARAM_SET into
:meth:`ParameterTable.set` and answers with PARAM_VALUE (``index_of``, ``len``) and, when a set is
refused, a STATUSTEXT carrying :attr:`SetResult.reason`; :mod:`fcu.storage` saves and loads
:meth:`ParameterTable.snapshot`.

Names follow PX4 (upper case, <= 16 characters, the MAVLink ``param_id`` size). Gains are generated
from the fields of the gain dataclasses of :mod:`fcu.core.controllers.gains` and keep their spec
ranges; the name is the controller prefix plus a fixed abbreviation of the field
(``PID_KP_XY``, ``GTC_K_POS``, ``SMC_C_POS``, ``HYB_K_ATT``), see :data:`GAIN_PREFIX` and
:data:`FIELD_ABBREVIATION`.

Values: INT32 parameters hold Python ints, REAL32 parameters Python floats. What goes on the wire
is float32, so a value arriving through :meth:`~ParameterTable.set` is rounded to float32 and the
range check is done at float32 precision (a ground station that sends the lower bound 0.01 sends
float32(0.01) < 0.01, and must not be refused; the value in force is then clamped into the range
so the gains dataclasses always stay within their specs). Starting values (the shipped tuned gains)
and values restored from the store are kept at full precision, so the vehicle flies exactly the
tuned gains until somebody changes them.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import re
import struct
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

from fcu.core.controllers.gains import GAIN_TYPES, load_gains
from quadrotor.disturbance import DEFAULT_FREQUENCY_RAD_S
from quadrotor.scenario import PAPER_MISSION

MAX_NAME_LENGTH = 16  # MAVLink param_id: char[16], no terminator when full
_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]*$")


class ParamType(enum.Enum):
    """The types of this table's values (the MAVLink edge announces them as PX4 does: INT32, REAL32)."""

    INT32 = "int32"
    REAL32 = "real32"


def to_float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (what a PARAM_VALUE carries), as a Python float."""
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:  # beyond float32's range: what a float32 cast gives
        return math.copysign(math.inf, value)


@dataclass(frozen=True, kw_only=True)
class ParamSpec:
    """One parameter: its name, type, default, inclusive range [low, high] and unit.

    ``choices`` labels the values 0..n-1 of an enumerated INT32 parameter, or the values ``enum_values``
    (ascending) where PX4's enumeration has gaps (NAV_RCL_ACT: 1, 2, 3, 5, 6). ``on_ground_only``
    parameters are refused while in the air; ``to_vehicle`` parameters are forwarded to the
    simulated vehicle (not used by the autopilot itself).
    """

    name: str
    type: ParamType
    default: float
    low: float
    high: float
    unit: str = ""
    description: str = ""
    on_ground_only: bool = False
    to_vehicle: bool = False
    choices: tuple[str, ...] = ()
    enum_values: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if len(self.name) > MAX_NAME_LENGTH or not _NAME_RE.match(self.name):
            raise ValueError(f"parameter name {self.name!r}: must be upper case A-Z, 0-9, _ and <= 16 characters")
        if not self.low <= self.default <= self.high:
            raise ValueError(f"{self.name}: default {self.default!r} outside [{self.low:g}, {self.high:g}]")
        values = self.allowed_values
        if self.enum_values and (len(self.enum_values) != len(self.choices) or list(values) != sorted(set(values))
                                 or self.default not in values):
            raise ValueError(f"{self.name}: enum_values must be ascending, one per choice, and hold the default")
        if self.choices and (self.type is not ParamType.INT32 or (self.low, self.high) != (values[0], values[-1])):
            raise ValueError(f"{self.name}: choices need an INT32 parameter with range {values[0]}..{values[-1]}")

    @property
    def allowed_values(self) -> tuple[int, ...]:
        """The values of an enumerated parameter (empty when it is not one)."""
        return self.enum_values or tuple(range(len(self.choices)))

    def describe_range(self) -> str:
        if self.choices:
            return ", ".join(f"{i} {label}" for i, label in zip(self.allowed_values, self.choices))
        unit = f" {self.unit}" if self.unit else ""
        kind = "an integer" if self.type is ParamType.INT32 else "a number"
        return f"{kind} in [{self.low:g}, {self.high:g}]{unit}"


@dataclass(frozen=True)
class SetResult:
    """The answer to a set: ``value`` is the value now in force (the old one when refused);
    ``reason`` is empty when accepted, else one line for a STATUSTEXT."""

    name: str
    accepted: bool
    value: float
    reason: str = ""


class ParamError(ValueError):
    """A value that cannot be used for a parameter (wrong type, not finite, out of range...)."""


# ---------------------------------------------------------------------------------------------
# The table's contents

CONTROLLERS = ("pid", "geometric", "smc", "hybrid")  # FCU_CONTROLLER value = index
CONTROLLER_PARAM = "FCU_CONTROLLER"
GAIN_PREFIX = {"pid": "PID", "geometric": "GTC", "smc": "SMC", "hybrid": "HYB"}
FIELD_ABBREVIATION = {
    # PidGains
    "kp_xy": "KP_XY", "kd_xy": "KD_XY", "ki_xy": "KI_XY",
    "kp_z": "KP_Z", "kd_z": "KD_Z", "ki_z": "KI_Z",
    "kp_attitude": "KP_ATT", "kd_attitude": "KD_ATT",
    "kp_yaw": "KP_YAW", "kd_yaw": "KD_YAW",
    "integral_limit_m_s": "I_LIM", "max_tilt_rad": "TILT_MAX",
    # GeometricGains
    "k_position": "K_POS", "k_velocity": "K_VEL", "k_rotation": "K_ROT", "k_angular_velocity": "K_ANGVEL",
    # SlidingModeGains (k_position shared with GeometricGains)
    "c_position": "C_POS", "eta_position": "ETA_POS", "bound_position": "F_POS",
    "c_attitude": "C_ATT", "k_attitude": "K_ATT", "eta_attitude": "ETA_ATT", "bound_attitude": "F_ATT",
}
# The hybrid's C > K (both loops): the boundary layer of Eq. 19 settles at (F + eta)/(C - K).
HYBRID_C_GT_K = (("HYB_C_POS", "HYB_K_POS"), ("HYB_C_ATT", "HYB_K_ATT"))
LINK_LOSS_ACTIONS = ("continue", "hold", "rtl", "land")
# COM_OBL_RC_ACT (PX4 commander): the mode taken when the offboard setpoints stop for COM_OF_LOSS_T.
OFFBOARD_LOSS_ACTIONS = ("position", "altitude", "stabilized", "return", "land", "hold", "terminate", "disarm")
# NAV_RCL_ACT (PX4 commander): what losing the sticks for COM_RC_LOSS_T in a manual mode does; PX4's values.
# PX4 1.14+ commander_params.c: @value 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm, @min 1 @max 6.
MANUAL_LOSS_ACTION_VALUES = (1, 2, 3, 5, 6)
MANUAL_LOSS_ACTIONS = ("hold", "return", "land", "terminate", "disarm")
# GF_ACTION (PX4 navigator): PX4's values; 4 (terminate) terminates only when CBRK_FLIGHTTERM is 0, else it lands.
GEOFENCE_ACTION_VALUES = (0, 1, 2, 3, 4, 5)
GEOFENCE_ACTIONS = ("none", "warning", "hold", "return", "terminate", "land")
# CBRK_FLIGHTTERM (PX4's circuit breaker): this value disables flight termination (PX4's default); 0 enables it.
FLIGHT_TERMINATION_DISABLED = 121212
# RTL_TYPE (PX4 navigator): the destinations offered here (no mission landing patterns, no battery estimate).
RTL_TYPE_VALUES = (0, 1, 5)
RTL_TYPES = ("home or rally point", "rally point, else home", "rally point only")


def gain_param_name(controller: str, field_name: str) -> str:
    """The parameter name of gain ``field_name`` of ``controller`` (e.g. ``GTC_K_POS``)."""
    return f"{GAIN_PREFIX[controller]}_{FIELD_ABBREVIATION.get(field_name, field_name.upper())}"


def _gain_specs(controller: str, gains: Any) -> list[ParamSpec]:
    cls = GAIN_TYPES[controller]
    if not isinstance(gains, cls):
        raise TypeError(f"starting gains of {controller!r} must be {cls.__name__}, got {type(gains).__name__}")
    specs = []
    for f in dataclasses.fields(cls):
        low, high = f.metadata.get("low"), f.metadata.get("high")
        if low is None or high is None:
            raise ValueError(f"{cls.__name__}.{f.name}: a parameter needs a bounded spec range")
        specs.append(ParamSpec(
            name=gain_param_name(controller, f.name), type=ParamType.REAL32, default=float(getattr(gains, f.name)),
            low=float(low), high=float(high), unit=f.metadata.get("unit", ""),
            description=f"{controller} gain {f.name}"))
    return specs


def _other_specs() -> list[ParamSpec]:
    R, I = ParamType.REAL32, ParamType.INT32
    return [
        ParamSpec(name="MIS_TAKEOFF_ALT", type=R, default=2.5, low=0.5, high=100.0, unit="m",
                  description="Takeoff altitude above home (also a takeoff command without an altitude)"),
        ParamSpec(name="MPC_XY_CRUISE", type=R, default=5.0, low=0.5, high=20.0, unit="m/s",
                  description="Horizontal cruise speed between mission items"),
        ParamSpec(name="MIS_DURATION", type=R, default=PAPER_MISSION.duration_s, low=0.0, high=3600.0, unit="s",
                  description="Duration of the mission trajectory; 0 = from the cruise speed (25 s: the paper)"),
        ParamSpec(name="NAV_ACC_RAD", type=R, default=2.0, low=0.05, high=200.0, unit="m",
                  description="Acceptance radius of a mission item"),
        ParamSpec(name="COM_DL_LOSS_T", type=R, default=10.0, low=1.0, high=300.0, unit="s",
                  description="Ground-station link loss timeout (no HEARTBEAT for this long)"),
        ParamSpec(name="NAV_DLL_ACT", type=I, default=0, low=0, high=len(LINK_LOSS_ACTIONS) - 1,
                  choices=LINK_LOSS_ACTIONS, description="Action on ground-station link loss"),
        ParamSpec(name="COM_DISARM_LAND", type=R, default=2.0, low=-1.0, high=20.0, unit="s",
                  description="Auto-disarm this long after landing; <= 0 disables it"),
        ParamSpec(name="SIM_DIST_AMP", type=R, default=0.0, low=0.0, high=20.0, unit="m/s^2, rad/s^2",
                  to_vehicle=True,
                  description="Disturbance |A| of Eq. 30 on every state (quadrotor.disturbance.uniform_disturbance)"),
        ParamSpec(name="SIM_DIST_FREQ", type=R, default=DEFAULT_FREQUENCY_RAD_S, low=0.0, high=20.0, unit="rad/s", to_vehicle=True,
                  description="Disturbance frequency w of Eq. 30"),
    ] + _offboard_and_manual_specs() + _health_specs() + _geofence_and_return_specs() \
        + _logging_specs() + _follow_target_specs()  # appended: indices stay


# SDLOG_MODE (PX4 logger): when a flight log is written; PX4's values. 3 (by an AUX1 RC channel) is refused:
# there are no RC channels here.
SDLOG_MODE_VALUES = (-1, 0, 1, 2)
SDLOG_MODES = ("disabled", "from arming until disarm", "from start until disarm", "from start until shutdown")


def _logging_specs() -> list[ParamSpec]:
    """The flight log (fcu.flight_log): PX4's SDLOG_MODE, its default and values."""
    return [
        ParamSpec(name="SDLOG_MODE", type=ParamType.INT32, default=0, low=SDLOG_MODE_VALUES[0],
                  high=SDLOG_MODE_VALUES[-1], choices=SDLOG_MODES, enum_values=SDLOG_MODE_VALUES,
                  description="When a flight log (ULog) is written (taken at the next log start)"),
    ]


def _geofence_and_return_specs() -> list[ParamSpec]:
    """Geofence and return mode: PX4's names and units (navigator's geofence_params, rtl_params); the RTL
    defaults are PX4 SITL's, 30 m, 5 m, 5 s, the upper bounds PX4's older ones
    (docs/field-notes.md "Geofence, rally points and the legacy form (PX4)")."""
    R, I = ParamType.REAL32, ParamType.INT32
    return [
        ParamSpec(name="GF_ACTION", type=I, default=2, low=GEOFENCE_ACTION_VALUES[0], high=GEOFENCE_ACTION_VALUES[-1],
                  choices=GEOFENCE_ACTIONS, enum_values=GEOFENCE_ACTION_VALUES,
                  description="Geofence violation action (4 terminate: only with CBRK_FLIGHTTERM 0, else land)"),
        ParamSpec(name="CBRK_FLIGHTTERM", type=I, default=FLIGHT_TERMINATION_DISABLED, low=0,
                  high=FLIGHT_TERMINATION_DISABLED, unit="",
                  description="Circuit breaker for flight termination: 121212 disables it (DO_FLIGHTTERMINATION "
                              "refused, GF_ACTION terminate lands), 0 enables it"),
        ParamSpec(name="MC_ORBIT_RAD_MAX", type=R, default=1000.0, low=1.0, high=10000.0, unit="m",
                  description="Maximum radius of orbit (DO_ORBIT)"),
        ParamSpec(name="GF_MAX_HOR_DIST", type=R, default=0.0, low=0.0, high=10000.0, unit="m",
                  description="Maximum horizontal distance from home; 0 disables it"),
        ParamSpec(name="GF_MAX_VER_DIST", type=R, default=0.0, low=0.0, high=10000.0, unit="m",
                  description="Maximum height above home; 0 disables it"),
        ParamSpec(name="RTL_RETURN_ALT", type=R, default=30.0, low=0.0, high=150.0, unit="m",
                  description="Return altitude above the destination (climbed to unless higher)"),
        ParamSpec(name="RTL_DESCEND_ALT", type=R, default=5.0, low=0.0, high=100.0, unit="m",
                  description="Altitude above the destination the return descends to before the delay"),
        ParamSpec(name="RTL_LAND_DELAY", type=R, default=5.0, low=-1.0, high=300.0, unit="s",
                  description="Wait at RTL_DESCEND_ALT before landing; -1: wait for ever"),
        ParamSpec(name="RTL_TYPE", type=I, default=0, low=RTL_TYPE_VALUES[0], high=RTL_TYPE_VALUES[-1],
                  choices=RTL_TYPES, enum_values=RTL_TYPE_VALUES,
                  description="Return destination: nearest of home and the rally points, or a rally point"),
    ]


# FLW_TGT_ALT_M (PX4's follow-target task): how the follow height is measured.
FOLLOW_ALTITUDE_MODES = ("2D tracking: above home", "2D + terrain: above the ground", "3D tracking: above the target")


def _follow_target_specs() -> list[ParamSpec]:
    """Follow-me (fcu.core.follow_target): PX4's FLW_TGT_* names, defaults, ranges and units (follow_target_params).
    PX4 gives FLW_TGT_HT and FLW_TGT_DST no upper bound: 100 m here, the most its RC adjustment allows
    (FOLLOW_HEIGHT_MAX, FOLLOW_DISTANCE_MAX). MAVSDK's FollowMe reads and sets all six."""
    R, I = ParamType.REAL32, ParamType.INT32  # noqa: E741
    return [
        ParamSpec(name="FLW_TGT_HT", type=R, default=8.0, low=8.0, high=100.0, unit="m",
                  description="Follow height above home (or the target, FLW_TGT_ALT_M 2)"),
        ParamSpec(name="FLW_TGT_DST", type=R, default=8.0, low=1.0, high=100.0, unit="m",
                  description="Horizontal distance to the target"),
        ParamSpec(name="FLW_TGT_FA", type=R, default=180.0, low=-180.0, high=180.0, unit="deg",
                  description="Follow angle: 0 in front of the target's course, clockwise; 180 behind"),
        ParamSpec(name="FLW_TGT_RS", type=R, default=0.1, low=0.0, high=1.0,
                  description="Responsiveness of the target estimator: lower follows faster, filters less"),
        ParamSpec(name="FLW_TGT_ALT_M", type=I, default=0, low=0, high=len(FOLLOW_ALTITUDE_MODES) - 1,
                  choices=FOLLOW_ALTITUDE_MODES, description="Altitude control mode"),
        ParamSpec(name="FLW_TGT_MAX_VEL", type=R, default=5.0, low=0.0, high=20.0, unit="m/s",
                  description="Maximum tangential velocity when circling to a new follow angle"),
    ]


def _offboard_and_manual_specs() -> list[ParamSpec]:
    """Offboard, manual control and their limits: PX4's names, defaults, ranges and units (mc_pos_control,
    mc_att_control, commander), used by fcu.core.setpoint_shaper, fcu.core.manual and the tilt limit."""
    R, I = ParamType.REAL32, ParamType.INT32

    def real(name, default, low, high, unit, description):
        return ParamSpec(name=name, type=R, default=default, low=low, high=high, unit=unit, description=description)

    return [
        # Limits of the reference (setpoint shaper) and of the setpoints.
        real("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "Maximum horizontal velocity"),
        real("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Maximum ascent velocity (offboard, manual full stick)"),
        real("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Maximum descent velocity (offboard, manual full stick)"),
        real("MPC_ACC_HOR", 3.0, 2.0, 15.0, "m/s^2", "Horizontal acceleration (offboard, position mode)"),
        real("MPC_ACC_UP_MAX", 4.0, 2.0, 15.0, "m/s^2", "Maximum upwards acceleration"),
        real("MPC_ACC_DOWN_MAX", 3.0, 2.0, 15.0, "m/s^2", "Maximum downwards acceleration"),
        real("MPC_JERK_AUTO", 4.0, 1.0, 80.0, "m/s^3", "Jerk limit of offboard and autonomous references"),
        real("MPC_JERK_MAX", 8.0, 0.5, 500.0, "m/s^3", "Jerk limit in position mode"),
        real("MPC_YAWRAUTO_MAX", 60.0, 5.0, 360.0, "deg/s", "Maximum yaw rate of offboard and autonomous references"),
        real("MPC_YAWRAUTO_ACC", 20.0, 5.0, 360.0, "deg/s^2", "Maximum yaw acceleration of those references"),
        real("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "Maximum tilt of the thrust in flight over MAVLink"),
        real("MPC_THR_MIN", 0.12, 0.05, 0.5, "norm", "Minimum collective thrust under the tilt limit"),
        real("MPC_THR_HOVER", 0.5, 0.1, 0.8, "norm", "Hover thrust: centre throttle stick in stabilized mode"),
        real("MPC_THR_MAX", 1.0, 0.0, 1.0, "norm", "Maximum collective thrust in stabilized mode"),
        real("MPC_MANTHR_MIN", 0.08, 0.0, 1.0, "norm", "Minimum collective thrust in stabilized mode (in air)"),
        # Sticks.
        real("MPC_VEL_MANUAL", 10.0, 3.0, 20.0, "m/s", "Horizontal velocity at full stick in position mode"),
        real("MPC_MAN_TILT_MAX", 35.0, 1.0, 70.0, "deg", "Tilt at full stick in stabilized and altitude mode"),
        real("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s", "Yaw rate at full stick"),
        real("MPC_MAN_Y_TAU", 0.08, 0.0, 5.0, "s", "Time constant of the yaw stick (not in stabilized mode)"),
        real("MPC_HOLD_DZ", 0.1, 0.0, 1.0, "", "Stick deadzone (not for throttle and tilt in stabilized mode)"),
        real("MPC_XY_MAN_EXPO", 0.6, 0.0, 1.0, "", "Horizontal stick expo in position mode (0 linear, 1 cubic)"),
        real("MPC_Z_MAN_EXPO", 0.6, 0.0, 1.0, "", "Throttle stick expo in position and altitude mode"),
        real("MPC_YAW_EXPO", 0.6, 0.0, 1.0, "", "Yaw stick expo"),
        real("MPC_HOLD_MAX_XY", 0.8, 0.0, 3.0, "m/s", "Below this horizontal speed centred sticks hold the position"),
        real("MPC_HOLD_MAX_Z", 0.6, 0.0, 3.0, "m/s", "Below this vertical speed a centred throttle holds the altitude"),
        # Body-rate setpoints.
        real("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Maximum roll rate (rate setpoints beyond are clamped)"),
        real("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Maximum pitch rate"),
        real("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s", "Maximum yaw rate"),
        # Losing the setpoint stream or the sticks.
        real("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "Offboard setpoints older than this trigger COM_OBL_RC_ACT"),
        ParamSpec(name="COM_OBL_RC_ACT", type=I, default=0, low=0, high=len(OFFBOARD_LOSS_ACTIONS) - 1,
                  choices=OFFBOARD_LOSS_ACTIONS, description="Action on offboard loss"),
        real("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s", "No MANUAL_CONTROL for this long in a manual mode: NAV_RCL_ACT"),
        ParamSpec(name="NAV_RCL_ACT", type=I, default=2, low=MANUAL_LOSS_ACTION_VALUES[0],
                  high=MANUAL_LOSS_ACTION_VALUES[-1], choices=MANUAL_LOSS_ACTIONS, enum_values=MANUAL_LOSS_ACTION_VALUES,
                  description="Action on manual control loss"),
    ]


# COM_LOW_BAT_ACT (PX4 commander): 0 warn only, 2 land at the critical level, 3 return at critical and land at
# emergency; PX4's values (1 is unused there too).
LOW_BATTERY_ACTIONS = ("Warning", "Land", "Return at critical level, land at emergency level")
LOW_BATTERY_ACTION_VALUES = (0, 2, 3)


def _health_specs() -> list[ParamSpec]:
    """Battery failsafes, failure injection (PX4's names, defaults and ranges) and the stream wall-clock cap."""
    R, I = ParamType.REAL32, ParamType.INT32  # noqa: E741
    return [
        ParamSpec(name="BAT_LOW_THR", type=R, default=0.15, low=0.12, high=0.5, unit="norm",
                  description="Battery remaining below this: low-battery warning"),
        ParamSpec(name="BAT_CRIT_THR", type=R, default=0.07, low=0.05, high=0.25, unit="norm",
                  description="Battery remaining below this: critical (COM_LOW_BAT_ACT)"),
        ParamSpec(name="BAT_EMERGEN_THR", type=R, default=0.05, low=0.03, high=0.1, unit="norm",
                  description="Battery remaining below this: emergency (COM_LOW_BAT_ACT)"),
        ParamSpec(name="COM_LOW_BAT_ACT", type=I, default=0, low=LOW_BATTERY_ACTION_VALUES[0],
                  high=LOW_BATTERY_ACTION_VALUES[-1], choices=LOW_BATTERY_ACTIONS, enum_values=LOW_BATTERY_ACTION_VALUES,
                  description="Battery failsafe mode"),
        ParamSpec(name="SYS_FAILURE_EN", type=I, default=0, low=0, high=1, choices=("Disabled", "Enabled"),
                  description="Enable failure injection (MAV_CMD_INJECT_FAILURE)"),
        ParamSpec(name="FD_FAIL_R", type=I, default=60, low=60, high=180, unit="deg",
                  description="Roll beyond this for FD_FAIL_R_TTRI: attitude failure announced"),
        ParamSpec(name="FD_FAIL_P", type=I, default=60, low=60, high=180, unit="deg",
                  description="Pitch beyond this for FD_FAIL_P_TTRI: attitude failure announced"),
        ParamSpec(name="FD_FAIL_R_TTRI", type=R, default=0.3, low=0.02, high=5.0, unit="s",
                  description="Roll failure trigger time"),
        ParamSpec(name="FD_FAIL_P_TTRI", type=R, default=0.3, low=0.02, high=5.0, unit="s",
                  description="Pitch failure trigger time"),
        ParamSpec(name="MAV_WALL_CAP", type=I, default=0, low=0, high=1, choices=("Off", "On"),
                  description="Also cap each stream per wall second (a fast lockstep run); off: vehicle time only, as PX4"),
    ]


def default_specs(gains: Mapping[str, Any] | None = None, controller: str = "hybrid") -> list[ParamSpec]:
    """Every parameter, in table order: the controller selector, the gains of the four controllers
    (``gains[name]`` or the shipped defaults), then mission, failsafe and simulation settings."""
    gains = dict(gains or {})
    unknown = sorted(set(gains) - set(CONTROLLERS))
    if unknown:
        raise ValueError(f"unknown controller(s) {', '.join(unknown)}; known: {', '.join(CONTROLLERS)}")
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(CONTROLLERS)}")
    specs = [ParamSpec(name=CONTROLLER_PARAM, type=ParamType.INT32, default=CONTROLLERS.index(controller), low=0,
                       high=len(CONTROLLERS) - 1, choices=CONTROLLERS, on_ground_only=True,
                       description="Controller in use (switch on the ground only)")]
    for name in CONTROLLERS:
        specs += _gain_specs(name, gains[name] if name in gains else load_gains(name))
    return specs + _other_specs()


# ---------------------------------------------------------------------------------------------
# The table


class ParameterTable:
    """An ordered, typed parameter table with range-checked sets.

    GIVEN a table, WHEN ``set(name, value, on_ground=...)``, THEN either the value is in force and
    ``accepted``, or nothing changed and ``reason`` says why.
    """

    def __init__(self, specs: Iterable[ParamSpec]) -> None:
        self._specs: dict[str, ParamSpec] = {}
        for s in specs:
            if s.name in self._specs:
                raise ValueError(f"duplicate parameter {s.name}")
            self._specs[s.name] = s
        self._names = tuple(self._specs)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, float] = {n: self._typed(s, s.default) for n, s in self._specs.items()}
        problems = self._constraint_problems(self._values)
        if problems:
            raise ValueError("; ".join(problems))

    @classmethod
    def with_gains(cls, gains: Mapping[str, Any] | None = None, controller: str = "hybrid") -> ParameterTable:
        """The full table starting from ``gains`` (controller name -> gains dataclass; the shipped
        defaults of :func:`load_gains` for the ones not given) and ``controller`` in use."""
        return cls(default_specs(gains, controller))

    # --- index and lookup (PARAM_VALUE param_index / param_count) ---
    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def __len__(self) -> int:
        return len(self._names)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def index_of(self, name: str) -> int:
        return self._index[name]

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._names):
            raise IndexError(f"parameter index {index} outside 0..{len(self._names) - 1}")
        return self._names[index]

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def get(self, name: str) -> float:
        """The value in force (int for INT32, float for REAL32); KeyError for an unknown name."""
        return self._values[name]

    # --- setting ---
    def check(self, name: str, value: Any) -> float:
        """``value`` as it would be stored for ``name`` (typed, float32 for REAL32), or ParamError.
        Checks the parameter alone (not the air/ground state nor constraints across parameters)."""
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        return self._checked(spec, value, wire=True)

    def set(self, name: str, value: Any, *, on_ground: bool) -> SetResult:
        """Set ``name`` to ``value``; refused (old value kept) when unknown, wrong type, not finite,
        out of range, ground-only while in the air, or breaking a constraint between parameters."""
        spec = self._specs.get(name)
        if spec is None:
            return SetResult(name, False, math.nan, f"{name}: unknown parameter")
        old = self._values[name]
        try:
            new = self._checked(spec, value, wire=True)
        except ParamError as exc:
            return SetResult(name, False, old, str(exc))
        if spec.on_ground_only and not on_ground and new != old:
            return SetResult(name, False, old, f"{name}: can only be changed on the ground")
        candidate = {**self._values, name: new}
        problems = self._constraint_problems(candidate)
        if problems:
            return SetResult(name, False, old, f"{name}: refused, {problems[0]}")
        self._values[name] = new
        return SetResult(name, True, new)

    # --- typed views ---
    @property
    def controller_name(self) -> str:
        """The controller in use: one of :data:`CONTROLLERS`."""
        return CONTROLLERS[int(self._values[CONTROLLER_PARAM])]

    def gains_for(self, controller: str | None = None) -> Any:
        """The gains dataclass of ``controller`` (the one in use when None) from the current values."""
        controller = self.controller_name if controller is None else controller
        cls = GAIN_TYPES[controller]
        return cls(**{f.name: float(self._values[gain_param_name(controller, f.name)]) for f in dataclasses.fields(cls)})

    def forwarded_to_vehicle(self) -> dict[str, float]:
        """The parameters the vehicle (simulator) needs, name -> value (``SIM_DIST_*``)."""
        return {n: self._values[n] for n, s in self._specs.items() if s.to_vehicle}

    # --- store ---
    def snapshot(self) -> dict[str, float]:
        """All values, name -> value, in table order (what :func:`fcu.storage.save_params` writes)."""
        return dict(self._values)

    def restore(self, values: Mapping[str, Any]) -> list[str]:
        """Apply stored ``values`` (at start, on the ground). Unknown names and invalid values are
        skipped, so those parameters keep their current values; values that together break a
        constraint (hybrid C > K) are all skipped. Returns one warning per skipped entry."""
        warnings: list[str] = []
        candidate = dict(self._values)
        loaded: set[str] = set()
        for name, value in values.items():
            spec = self._specs.get(name)
            if spec is None:
                warnings.append(f"{name}: unknown parameter, ignored")
                continue
            try:
                candidate[name] = self._checked(spec, value, wire=False)
            except ParamError as exc:
                warnings.append(f"{exc}; keeping {self._values[name]!r}")
                continue
            loaded.add(name)
        for group in HYBRID_C_GT_K:
            if self._constraint_problems({**self._values, **{n: candidate[n] for n in group}}, [group]):
                for n in group:
                    if n in loaded:
                        warnings.append(f"{n}: stored {candidate[n]!r} breaks {group[0]} > {group[1]}; "
                                        f"keeping {self._values[n]!r}")
                    candidate[n] = self._values[n]
        self._values = candidate
        return warnings

    # --- internals ---
    @staticmethod
    def _typed(spec: ParamSpec, value: float) -> float:
        return int(value) if spec.type is ParamType.INT32 else float(value)

    @staticmethod
    def _checked(spec: ParamSpec, value: Any, *, wire: bool) -> float:
        name = spec.name
        if isinstance(value, bool) or not isinstance(value, Real):
            raise ParamError(f"{name}: must be {spec.describe_range()}, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: must be {spec.describe_range()}, got {value!r}")
        if spec.type is ParamType.INT32:
            if not isinstance(value, Integral) and not float(value).is_integer():
                raise ParamError(f"{name}: must be {spec.describe_range()}, got {value!r} (not an integer)")
            number: float = int(value)
            low, high = spec.low, spec.high
            if spec.choices and number not in spec.allowed_values:
                raise ParamError(f"{name}: must be {spec.describe_range()}, got {value!r}")
        elif wire:  # compare at float32 precision, then clamp into the range (module docstring)
            number = to_float32(float(value))
            low, high = to_float32(spec.low), to_float32(spec.high)
        else:
            number, low, high = float(value), spec.low, spec.high
        if not low <= number <= high:
            raise ParamError(f"{name}: must be {spec.describe_range()}, got {value!r}")
        return min(max(number, spec.low), spec.high) if spec.type is ParamType.REAL32 else number

    @staticmethod
    def _constraint_problems(values: Mapping[str, float], groups=HYBRID_C_GT_K) -> list[str]:
        return [f"hybrid needs {c} > {k} (got {values[c]:g} <= {values[k]:g}): the boundary layer of Eq. 19 "
                f"grows without bound" for c, k in groups if c in values and k in values and values[c] <= values[k]]
