"""Outbound telemetry: what the vehicle looks like to a ground station, one builder per message.

The edge wraps the autopilot's telemetry snapshot (:class:`fcu.core.tick.Telemetry`, ENU/FLU, SI,
as the core knows it) in a :class:`VehicleView`; the builders here are
the only place that turns it into MAVLink's NED/FRD frames, degrees x 1e7, millimetres and
centidegrees. :class:`StreamTable` keeps each stream's interval on vehicle time (changed by
MAV_CMD_SET_MESSAGE_INTERVAL), as PX4 paces its streams on the lockstep clock: a client sees, per
vehicle second, the rates it asked for however fast the lockstep runs. With the wall-clock cap on
(parameter MAV_WALL_CAP = 1, off by default) a stream is also never sent faster than its interval in
wall time, so a lockstep run far faster than real time does not flood a slow ground station.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.battery_monitor import BatteryWarning
from fcu.core.modes import LandedState, Mode
from fcu.core.orbit import OrbitReference
from fcu.core.tick import Telemetry
from fcu.core.trajectory import TrajectorySample
from fcu.firmware import UNKNOWN, FirmwareVersion
from fcu.mavlink.health import HealthInputs, sensor_bits
from fcu.mavlink.mode_codec import MAV_LANDED_STATES, heartbeat_mode
from fcu.mavlink.setpoint_decoding import attitude_target_ned, global_target_int
from fcu.mavlink.vocabulary import pack_sw_version, px4_custom_version
from quadrotor.geodesy import (
    LocalFrame,
    attitude_ned,
    euler_ned,
    frd_from_flu,
    heading_ned_from_yaw_enu_rad,
    ned_frd_from_enu_flu,
    ned_from_enu,
    rates_frd,
)
from quadrotor.rotation import rotation_from_quat
from quadrotor.state import VehicleState

if TYPE_CHECKING:
    from bus.wire import SensorSample

# Capabilities we really have (AUTOPILOT_VERSION): no fence, no rally; offboard position and attitude targets.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE  # INT32 values travel bit for bit, as PX4's
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_FTP  # read-only: fcu.mavlink.ftp
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET  # fcu.mavlink.offboard
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE  # mission type 1: fcu.mavlink.fence_items
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY  # mission type 2
)


class VehicleView(NamedTuple):
    """One instant of the vehicle for telemetry: the autopilot's snapshot of a tick (ENU/FLU, SI), and what
    only the edge knows (the mission protocol's items, the node's loop load)."""

    telemetry: Telemetry
    reference: TrajectorySample | None  # the reference at the view's time (POSITION_TARGET; None on the ground)
    mission_seq: int  # MISSION_CURRENT: the protocol's current item, its item count and MISSION_STATE
    mission_total: int
    mission_state: int
    loop_load: float  # share of the tick budget the loop used [0, 1]
    rotor_speed_max_rad_s: float
    max_thrust_n: float = math.nan  # the vehicle's maximum collective thrust (ATTITUDE_TARGET's thrust 0..1)
    health: HealthInputs | None = None  # SYS_STATUS's sensor bits and the pre-arm check (None: from the state only)
    sensors: SensorSample | None = None  # the vehicle's latest battery, IMU and barometer sample

    # The snapshot's fields the builders read, by their own names.
    @property
    def time_s(self) -> float:  # vehicle time since the vehicle started
        return self.telemetry.time_s

    @property
    def state(self) -> VehicleState:
        return self.telemetry.state

    @property
    def state_valid(self) -> bool:
        return self.telemetry.state_valid

    @property
    def rotor_speed_rad_s(self) -> tuple[float, float, float, float]:
        return self.telemetry.rotor_speed_rad_s

    @property
    def mode(self) -> Mode:
        return self.telemetry.status.mode

    @property
    def landed_state(self) -> LandedState:
        return self.telemetry.status.landed_state

    @property
    def failsafe(self) -> bool:
        return self.telemetry.status.failsafe

    @property
    def home_m(self) -> tuple[float, float, float]:
        return self.telemetry.status.home_m

    @property
    def selected_mode(self) -> Mode | None:
        return self.telemetry.status.selected_mode


# The Earth's magnetic field at PX4's default origin (Zurich), NED [gauss] (WMM: 0.21 N, 0.01 E, 0.43 D):
# what the simulated magnetometer reads, rotated into the body.
MAG_FIELD_NED_GAUSS = (0.21, 0.01, 0.43)
SEA_LEVEL_PRESSURE_PA = 101325.0
SENSOR_TEMPERATURE_C = 20.0
UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF
CHARGE_STATES = {
    BatteryWarning.NONE: mavlink.MAV_BATTERY_CHARGE_STATE_OK,
    BatteryWarning.LOW: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
    BatteryWarning.CRITICAL: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
    BatteryWarning.EMERGENCY: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
}
HIGHRES_IMU_FIELDS = 0x1BFF  # acc, gyro, mag (0-8), abs_pressure (9), pressure_alt (11), temperature (12)


def pressure_pa(altitude_amsl_m: float) -> float:
    """The ISA (troposphere) static pressure at an altitude above mean sea level [Pa]."""
    return SEA_LEVEL_PRESSURE_PA * (1.0 - 2.25577e-5 * altitude_amsl_m) ** 5.25588


def magnetic_field_frd_gauss(state: VehicleState) -> tuple[float, float, float]:
    r = ned_frd_from_enu_flu(rotation_from_quat(state.attitude))  # FRD -> NED; its transpose takes NED to FRD
    n, e, d = MAG_FIELD_NED_GAUSS
    return (r.m11 * n + r.m21 * e + r.m31 * d, r.m12 * n + r.m22 * e + r.m32 * d, r.m13 * n + r.m23 * e + r.m33 * d)


def _ms(view: VehicleView) -> int:
    return int(view.time_s * 1000.0) & 0xFFFFFFFF


def _us(view: VehicleView) -> int:
    return int(view.time_s * 1e6)


class Builders:
    """One method per streamed message; ``frame`` links ENU to geodetic coordinates, ``firmware`` is what
    AUTOPILOT_VERSION says this autopilot is (:func:`fcu.firmware.detect`, at start)."""

    def __init__(self, frame: LocalFrame, firmware: FirmwareVersion = UNKNOWN) -> None:
        self.frame = frame
        self.firmware = firmware
        self._euler_of: VehicleState | None = None  # the state whose NED angles are _euler (several builders
        self._euler = (0.0, 0.0, 0.0)  # of one tick read them: computed once per state)

    def _euler_ned(self, state: VehicleState) -> tuple[float, float, float]:
        """(roll, pitch, yaw) [rad] of the FRD body in NED (:func:`quadrotor.geodesy.euler_ned`), once per state."""
        if state is not self._euler_of:
            self._euler = euler_ned(state)
            self._euler_of = state
        return self._euler

    def heartbeat(self, v: VehicleView) -> Any:
        if v.mode is Mode.TERMINATION:
            status = mavlink.MAV_STATE_FLIGHT_TERMINATION
        elif v.failsafe or not v.state_valid:
            status = mavlink.MAV_STATE_CRITICAL
        elif v.mode in (Mode.DISARMED, Mode.IDLE):
            status = mavlink.MAV_STATE_STANDBY
        else:
            status = mavlink.MAV_STATE_ACTIVE
        base_mode, custom_mode = heartbeat_mode(v.mode, v.selected_mode)
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode,
                                                 custom_mode, status, 3)

    def attitude(self, v: VehicleView) -> Any:
        roll, pitch, yaw = self._euler_ned(v.state)  # attitude_ned's angles, bit for bit, without its quaternion
        return mavlink.MAVLink_attitude_message(_ms(v), roll, pitch, yaw, *rates_frd(v.state))

    def attitude_quaternion(self, v: VehicleView) -> Any:
        _, q = attitude_ned(v.state)
        return mavlink.MAVLink_attitude_quaternion_message(_ms(v), *q, *rates_frd(v.state))

    def local_position_ned(self, v: VehicleView) -> Any:
        return mavlink.MAVLink_local_position_ned_message(_ms(v), *ned_from_enu(v.state.position_m),
                                                          *ned_from_enu(v.state.velocity_m_s))

    def _global(self, v: VehicleView):
        lat_deg, lon_deg, alt_amsl_m = self.frame.geodetic_tuple_from_enu(v.state.position_m)
        return round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_amsl_m * 1000.0)

    def global_position_int(self, v: VehicleView) -> Any:
        lat, lon, alt = self._global(v)
        relative_mm = round((v.state.position_m[2] - v.home_m[2]) * 1000.0)
        vn, ve, vd = ned_from_enu(v.state.velocity_m_s)
        heading = math.degrees(self._euler_ned(v.state)[2]) % 360.0
        return mavlink.MAVLink_global_position_int_message(_ms(v), lat, lon, alt, relative_mm, round(vn * 100),
                                                           round(ve * 100), round(vd * 100), round(heading * 100) % 36000)

    def gps_raw_int(self, v: VehicleView) -> Any:
        lat, lon, alt = self._global(v)
        vn, ve, _ = ned_from_enu(v.state.velocity_m_s)
        speed = math.hypot(vn, ve)
        course = math.degrees(math.atan2(ve, vn)) % 360.0 if speed > 0.1 else 0.0
        return mavlink.MAVLink_gps_raw_int_message(_us(v), mavlink.GPS_FIX_TYPE_3D_FIX, lat, lon, alt, 70, 100,
                                                   round(speed * 100), round(course * 100) % 36000, 16)

    def home_position(self, v: VehicleView) -> Any:
        lat_deg, lon_deg, alt_amsl_m = self.frame.geodetic_tuple_from_enu(v.home_m)
        x, y, z = ned_from_enu(v.home_m)
        return mavlink.MAVLink_home_position_message(round(lat_deg * 1e7), round(lon_deg * 1e7),
                                                     round(alt_amsl_m * 1000.0), x, y, z, (1.0, 0.0, 0.0, 0.0),
                                                     0.0, 0.0, 0.0, _us(v))

    def orbit_execution_status(self, v: VehicleView) -> Any:
        """ORBIT_EXECUTION_STATUS while orbiting, as PX4's orbit task publishes it: the signed radius (negative
        counter-clockwise), MAV_FRAME_GLOBAL, the centre's latitude / longitude (1e7 degrees) and AMSL altitude."""
        source = v.telemetry.status.plan.source
        if v.mode is not Mode.ORBIT or not isinstance(source, OrbitReference):
            return None
        orbit = source.orbit
        center = self.frame.geodetic_from_enu(orbit.center_m)
        return mavlink.MAVLink_orbit_execution_status_message(_us(v), orbit.signed_radius_m, mavlink.MAV_FRAME_GLOBAL,
                                                              round(center.lat_deg * 1e7), round(center.lon_deg * 1e7),
                                                              center.alt_amsl_m)

    def _health(self, v: VehicleView) -> HealthInputs:
        if v.health is not None:
            return v.health
        return HealthInputs(v.state_valid, v.telemetry.status.arming_failures)

    def sys_status(self, v: VehicleView) -> Any:
        bits = sensor_bits(self._health(v))
        load = max(0, min(1000, round(v.loop_load * 1000)))
        s = v.sensors
        if s is not None and s.battery_present:  # mV, cA, % as MAVLink wants them
            voltage, current, remaining = (min(UINT16_MAX - 1, round(s.battery_voltage_v * 1000)),
                                           round(s.battery_current_a * 100), round(s.battery_soc * 100))
        else:  # no battery heard: "not sent" as the spec says it
            voltage, current, remaining = UINT16_MAX, -1, -1
        return mavlink.MAVLink_sys_status_message(bits.present, bits.enabled, bits.health, load, voltage, current,
                                                  remaining, 0, 0, 0, 0, 0, 0)

    def battery_status(self, v: VehicleView) -> Any:
        """One LiPo pack: its voltage in cell 0 (cell voltages are not measured), current, charge used,
        remaining and PX4's warning level as the charge state; None until the vehicle reports a battery."""
        s = v.sensors
        if s is None or not s.battery_present:
            return None
        warning = v.health.battery_warning if v.health is not None else BatteryWarning.NONE
        voltages = [min(UINT16_MAX - 1, round(s.battery_voltage_v * 1000))] + [UINT16_MAX] * 9
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_MAX, voltages,
            round(s.battery_current_a * 100), round(s.battery_consumed_mah), -1, round(s.battery_soc * 100), 0,
            CHARGE_STATES[warning], [0, 0, 0, 0], mavlink.MAV_BATTERY_MODE_UNKNOWN, 0)

    def _pressure_pa(self, s: SensorSample) -> float:
        return pressure_pa(self.frame.origin.alt_amsl_m + s.baro_altitude_m)

    def highres_imu(self, v: VehicleView) -> Any:
        """The vehicle's accelerometer (specific force), gyroscope and barometer, FRD; the magnetometer from
        the attitude (the Earth's field at the origin). None until the vehicle reports its sensors."""
        s = v.sensors
        if s is None:
            return None
        ax, ay, az = frd_from_flu(s.specific_force_m_s2)
        gx, gy, gz = frd_from_flu(s.body_rate_rad_s)
        mx, my, mz = magnetic_field_frd_gauss(v.state)
        return mavlink.MAVLink_highres_imu_message(_us(v), ax, ay, az, gx, gy, gz, mx, my, mz,
                                                   self._pressure_pa(s) / 100.0, 0.0,
                                                   self.frame.origin.alt_amsl_m + s.baro_altitude_m,
                                                   SENSOR_TEMPERATURE_C, HIGHRES_IMU_FIELDS, 0)

    def scaled_imu(self, v: VehicleView) -> Any:
        """The same in SCALED_IMU's units: mG, mrad/s, mgauss, cdegC."""
        s = v.sensors
        if s is None:
            return None
        g = 9.80665
        acc = [round(a / g * 1000.0) for a in frd_from_flu(s.specific_force_m_s2)]
        gyro = [round(w * 1000.0) for w in frd_from_flu(s.body_rate_rad_s)]
        mag = [round(m * 1000.0) for m in magnetic_field_frd_gauss(v.state)]
        return mavlink.MAVLink_scaled_imu_message(_ms(v), *acc, *gyro, *mag, round(SENSOR_TEMPERATURE_C * 100))

    def scaled_pressure(self, v: VehicleView) -> Any:
        """The barometer's static pressure [hPa] at the origin's altitude plus the vehicle's height."""
        s = v.sensors
        if s is None:
            return None
        return mavlink.MAVLink_scaled_pressure_message(_ms(v), self._pressure_pa(s) / 100.0, 0.0,
                                                       round(SENSOR_TEMPERATURE_C * 100), 0)

    def extended_sys_state(self, v: VehicleView) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                          MAV_LANDED_STATES[v.landed_state])

    def mission_current(self, v: VehicleView) -> Any:
        return mavlink.MAVLink_mission_current_message(v.mission_seq, v.mission_total, v.mission_state)

    def position_target_local_ned(self, v: VehicleView) -> Any:
        ref = v.reference
        if ref is None:  # on the ground: the target is where the vehicle is
            p, vel, acc, yaw_enu, rate = v.state.position_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None, 0.0
        else:
            p, vel, acc, yaw_enu, rate = ref.position, ref.velocity, ref.acceleration, ref.yaw_rad, ref.yaw_rate_rad_s
        yaw = self._euler_ned(v.state)[2] if yaw_enu is None else heading_ned_from_yaw_enu_rad(yaw_enu)
        return mavlink.MAVLink_position_target_local_ned_message(_ms(v), mavlink.MAV_FRAME_LOCAL_NED, 0,
                                                                 *ned_from_enu(p), *ned_from_enu(vel),
                                                                 *ned_from_enu(acc), yaw, -rate)

    def position_target_global_int(self, v: VehicleView) -> Any:
        if v.reference is None:  # nothing tracked on the ground (nor while an attitude setpoint is flown)
            return None
        lat, lon, alt, t = global_target_int(v.reference, self.frame)
        return mavlink.MAVLink_position_target_global_int_message(_ms(v), mavlink.MAV_FRAME_GLOBAL_INT, t.type_mask,
                                                                  lat, lon, alt, *t.velocity_m_s,
                                                                  *t.acceleration_m_s2, t.yaw_rad, t.yaw_rate_rad_s)

    def attitude_target(self, v: VehicleView) -> Any:
        target = v.telemetry.attitude_target
        if target is None:
            return None
        h = target.thrust_vector_n
        thrust = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]) / v.max_thrust_n
        q, rates, thrust = attitude_target_ned(target.attitude, target.body_rate_rad_s, thrust)
        return mavlink.MAVLink_attitude_target_message(_ms(v), 0, q, *rates, thrust)

    def servo_output_raw(self, v: VehicleView) -> Any:
        top = v.rotor_speed_max_rad_s
        pwm = [1000 + round(1000.0 * max(0.0, min(1.0, w / top))) for w in v.rotor_speed_rad_s]
        return mavlink.MAVLink_servo_output_raw_message(_us(v) & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)

    def actuator_output_status(self, v: VehicleView) -> Any:
        return mavlink.MAVLink_actuator_output_status_message(_us(v), 4, [*v.rotor_speed_rad_s] + [0.0] * 28)

    def autopilot_version(self, system_id: int) -> Any:
        """As PX4 fills it: the version packed into flight_sw_version and middleware_sw_version, the commit
        into flight_custom_version and middleware_custom_version (zeros when unknown); no OS version."""
        fw = self.firmware
        version = pack_sw_version(fw.major, fw.minor, fw.patch, fw.firmware_type)
        commit = px4_custom_version(fw.git_hash)
        return mavlink.MAVLink_autopilot_version_message(CAPABILITIES, version, version, 0, 0, commit, commit,
                                                         [0] * 8, 0, 0, 0x5153_0000 + system_id)


@dataclass(frozen=True)
class StreamSpec:
    message_id: int
    default_hz: float  # 0: off until asked for (SET_MESSAGE_INTERVAL), as PX4's streams not configured
    build: str  # the Builders method


STREAMS: tuple[StreamSpec, ...] = (
    StreamSpec(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0, "heartbeat"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0, "attitude"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0, "local_position_ned"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 10.0, "attitude_quaternion"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0, "global_position_int"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 5.0, "gps_raw_int"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5, "home_position"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS, 2.0, "orbit_execution_status"),  # PX4: 2 Hz, orbiting
    StreamSpec(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0, "sys_status"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0, "extended_sys_state"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 1.0, "mission_current"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10.0, "position_target_local_ned"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT, 10.0, "position_target_global_int"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, 10.0, "attitude_target"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 10.0, "servo_output_raw"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 10.0, "actuator_output_status"),
    # PX4's rates on its normal and onboard links: BATTERY_STATUS 0.5 Hz, SCALED_PRESSURE 1 Hz; HIGHRES_IMU is
    # not on the normal link (50 Hz on the onboard one), SCALED_IMU only on USB: off here until asked for.
    StreamSpec(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 0.5, "battery_status"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE, 1.0, "scaled_pressure"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 0.0, "highres_imu"),
    StreamSpec(mavlink.MAVLINK_MSG_ID_SCALED_IMU, 0.0, "scaled_imu"),
)
MAX_STREAM_HZ = 100.0  # streams are served at the position-loop rate at most


def _default_interval_s(spec: StreamSpec) -> float | None:
    return 1.0 / spec.default_hz if spec.default_hz > 0 else None


PHASE_TICKS = 10  # vehicles take turns over this many ticks (the 50 Hz streams' interval at 500 Hz)


def stream_phase_s(system_id: int, tick_s: float) -> float:
    """The offset of a vehicle's stream grid: ``(system_id - 1) mod 10`` ticks. The vehicles of a fleet share
    one vehicle clock, so on one grid every vehicle's 50 Hz streams (and at whole seconds all of its streams)
    fell due in the same tick of the process serving them, a burst of 8 x 33 frames that overran the 2 ms tick;
    offset, they take turns. A vehicle's streams keep one grid among themselves (system id 1: the plain grid)."""
    return ((system_id - 1) % PHASE_TICKS) * tick_s


def first_turn_spacing_s(tick_s: float) -> float:
    """Between the first turns of two rates (:class:`StreamTable`): ``PHASE_TICKS`` ticks, so that every first
    turn falls on the vehicle's own ticks (its grid's offset), where no other vehicle's streams go."""
    return PHASE_TICKS * tick_s


class StreamTable:
    """Intervals and due times of the streams; vehicle time [s] and wall time [s] passed in. ``wall_cap``:
    also at most once per interval of wall time (MAV_WALL_CAP; off: PX4's lockstep pacing)."""

    def __init__(self, streams: tuple[StreamSpec, ...] = STREAMS, *, wall_cap: bool = False,
                 phase_s: float = 0.0, first_turn_spacing_s: float = 0.0) -> None:
        self.wall_cap = wall_cap
        self.phase_s = phase_s  # the grid's offset in vehicle time (see stream_phase_s)
        # Between the first turns of two rates [s of vehicle time] (_schedule_first_turns); 0: all at the first call
        self.first_turn_spacing_s = first_turn_spacing_s
        self.specs = {s.message_id: s for s in streams}
        self.interval_s: dict[int, float | None] = {s.message_id: _default_interval_s(s) for s in streams}
        # None: the first turn is not scheduled yet (it is, from the vehicle time of the next call to due)
        self._next_s: dict[int, float | None] = dict.fromkeys(self.specs)
        self._unscheduled = True  # some stream's first turn is still None
        self._next_wall_s: dict[float, float] = {}  # per interval: streams of one rate share their wall gate
        self._earliest_s = 0.0  # no stream is due before this vehicle time (most ticks stop here)

    def _schedule_first_turns(self, now_s: float) -> None:
        """The first turns from ``now_s`` (the vehicle's first tick, or its first after a restart): the streams of
        one rate together, each rate ``first_turn_spacing_s`` after the one before, in the table's order
        (HEARTBEAT's first), from the first instant at or after ``now_s`` that is the grid's offset plus a multiple
        of the spacing (with :func:`first_turn_spacing_s`, the vehicle's own ticks). All at once, a vehicle's first
        tick sent every stream (17 frames, and a fleet's vehicles starting in one tick twice or more that) on top
        of the tick's first-use work, and off its own ticks, into other vehicles' turns; after its first turn a
        stream is on its grid, at its rate."""
        spacing, phase = self.first_turn_spacing_s, self.phase_s
        first = now_s if spacing <= 0.0 else math.ceil((now_s - phase) / spacing - 1e-9) * spacing + phase
        groups: dict[float | None, int] = {}
        for message_id, interval in self.interval_s.items():
            if self._next_s[message_id] is None:
                group = groups.setdefault(interval, len(groups)) if interval is not None else 0
                self._next_s[message_id] = first + group * spacing
        self._unscheduled = False

    def knows(self, message_id: int) -> bool:
        return message_id in self.specs

    def set_interval(self, message_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops the stream, 0 restores its default, else the interval [us]
        (capped at ``MAX_STREAM_HZ``). False for a message that is not a stream here."""
        spec = self.specs.get(message_id)
        if spec is None or not math.isfinite(interval_us):
            return False
        if interval_us == -1:
            self.interval_s[message_id] = None
        elif interval_us == 0:
            self.interval_s[message_id] = _default_interval_s(spec)
        elif interval_us > 0:
            self.interval_s[message_id] = max(interval_us * 1e-6, 1.0 / MAX_STREAM_HZ)
        else:
            return False
        self._next_s[message_id] = 0.0
        self._earliest_s = 0.0
        return True

    def due(self, now_s: float, wall_s: float) -> list[StreamSpec]:
        """The streams to send now; each is then scheduled one interval later (on both clocks with the cap)."""
        if self._unscheduled:
            self._schedule_first_turns(now_s)
            self._earliest_s = min(self._next_s.values())
        if now_s < self._earliest_s - 1e-9:
            return []
        out = []
        earliest = math.inf
        next_s, next_wall_s, wall_cap = self._next_s, self._next_wall_s, self.wall_cap
        opened: set[float] = set()  # wall gates opened in this call (every stream of that rate may go)
        for message_id, interval in self.interval_s.items():
            if interval is None:
                continue
            due_s = next_s[message_id]
            if now_s >= due_s - 1e-9 and (not wall_cap or interval in opened or wall_s >= next_wall_s.get(interval, 0.0)):
                # on a grid of the interval in vehicle time: streams of one rate go out in the same tick, so
                # a position and its target describe the same instant
                phase = self.phase_s
                due_s = next_s[message_id] = (math.floor((now_s - phase) / interval + 1e-9) + 1) * interval + phase
                next_wall_s[interval] = wall_s + 0.9 * interval  # a little slack for real-time jitter
                opened.add(interval)
                out.append(self.specs[message_id])
            if due_s < earliest:
                earliest = due_s
        self._earliest_s = earliest
        return out

    def sent(self, message_id: int, now_s: float) -> None:
        """``message_id`` went out now outside its turn (a heartbeat on a mode change): its next turn is one
        interval from now, so the out-of-turn message does not add to its rate."""
        interval = self.interval_s.get(message_id)
        if interval is not None:
            self._next_s[message_id] = now_s + interval
            self._earliest_s = min(self._earliest_s, self._next_s[message_id])

    def restart(self) -> None:
        """Vehicle time went back (the vehicle restarted): every stream's first turn again, spread from the next
        tick on as at the start."""
        self._next_s = dict.fromkeys(self._next_s)
        self._unscheduled = True
        self._earliest_s = 0.0

