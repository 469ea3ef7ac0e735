"""The pure pieces of health, battery, sensors and failure injection: the battery model, the sensor model,
the motor failures the vehicle applies, the battery monitor, the injected state faults and the motor
failure detector, SYS_STATUS's bits, MAV_CMD_INJECT_FAILURE's decoding, the wire (the pre-arm checks:
test_arming_checks.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from bus import wire
from fcu.core import battery_monitor as bm
from fcu.core.arming_checks import ArmingCheck, ArmingFailure
from fcu.core.injected_failures import (
    Fault,
    InjectedFailures,
    MotorFailureDetector,
    StateFaults,
    attitude_failed,
)
from fcu.mavlink import health
from fcu.mavlink.failure_injection import inject
from fcu.mavlink.telemetry import STREAMS, StreamTable, pressure_pa
from fcu.mavlink.vocabulary import MavResult
from quadrotor.params import load_vehicle
from quadrotor.rotation import EulerZXY, quat_from_euler_zxy
from quadrotor.state import VehicleState, at_rest
from quadrotor.vec import Vec3
from sim.battery import BatteryModel, BatteryParams, open_circuit_voltage_v, rotor_shaft_power_w
from sim.failures import MotorFailures, checked_factors
from sim.sensors import SensorNoise, Sensors, specific_force_flu

VEHICLE = load_vehicle()
HOVER = (VEHICLE.hover_rotor_speed_rad_s,) * 4


# ---- the battery (sim/battery.py) ------------------------------------------------------------------

def _hover(model: BatteryModel, seconds: float, dt_s: float = 0.002):
    state = model.initial_state()
    for _ in range(round(seconds / dt_s)):
        state = model.step(state, HOVER, dt_s)
    return state


def test_a_full_pack_at_rest_shows_its_open_circuit_voltage():
    model = BatteryModel(BatteryParams(), VEHICLE.torque_coefficient)
    state = model.initial_state()
    assert state.voltage_v == pytest.approx(3 * 4.20) and state.soc == 1.0 and state.consumed_mah == 0.0
    assert open_circuit_voltage_v(0.5) == pytest.approx(3.84) and open_circuit_voltage_v(0.25) == pytest.approx(3.75)
    assert open_circuit_voltage_v(-1.0) == pytest.approx(3.27) and open_circuit_voltage_v(2.0) == pytest.approx(4.2)


def test_hover_draws_the_rotors_power_and_the_voltage_sags_under_load():
    # GIVEN the paper's vehicle hovering on the default 3S 1000 mAh pack
    model = BatteryModel(BatteryParams(), VEHICLE.torque_coefficient)
    shaft_w = rotor_shaft_power_w(HOVER, VEHICLE.torque_coefficient)
    assert shaft_w == pytest.approx(4 * VEHICLE.torque_coefficient * VEHICLE.hover_rotor_speed_rad_s ** 3)
    state = _hover(model, 60.0)
    # THEN the electrical power is the shaft power over the drive efficiency plus the avionics
    assert state.voltage_v * state.current_a == pytest.approx(shaft_w / 0.7 + 2.0, rel=1e-6)
    # AND the charge used is the current integrated (about 1.6 A for a minute: 26 mAh)
    assert state.consumed_mah == pytest.approx(26.0, abs=1.0)
    assert state.soc == pytest.approx(1.0 - state.consumed_mah / 1000.0)
    # AND the terminal voltage is below the open circuit's by the ohmic and polarisation drops
    emf = 3 * open_circuit_voltage_v(state.soc)
    assert emf - state.voltage_v == pytest.approx(3 * (state.current_a * 0.015 + state.polarisation_v), rel=1e-6)
    assert 0.0 < state.polarisation_v < state.current_a * 0.010


def test_the_battery_is_deterministic_and_stops_at_empty():
    params = BatteryParams(capacity_mah=5.0)
    a = _hover(BatteryModel(params, VEHICLE.torque_coefficient), 20.0)
    b = _hover(BatteryModel(params, VEHICLE.torque_coefficient), 20.0)
    assert a == b  # bit for bit
    assert a.soc == 0.0 and a.consumed_mah > 5.0 and a.voltage_v >= 0.0


@pytest.mark.parametrize("field, value", [("cells", 0), ("capacity_mah", 0.0), ("start_soc", 1.5),
                                          ("drive_efficiency", math.nan), ("r0_ohm_per_cell", -1.0)])
def test_bad_battery_parameters_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        BatteryParams(**{field: value})


# ---- the sensors (sim/sensors.py) ------------------------------------------------------------------

def test_at_rest_the_accelerometer_reads_gravity_up_in_the_body():
    level = at_rest((0.0, 0.0, 0.0))
    assert specific_force_flu(level, level, 0.002, 9.81) == pytest.approx((0.0, 0.0, 9.81))
    rolled = at_rest((0.0, 0.0, 0.0), quat_from_euler_zxy(EulerZXY(math.radians(30.0), 0.0, 0.0)))
    f = specific_force_flu(rolled, rolled, 0.002, 9.81)
    assert math.hypot(*f) == pytest.approx(9.81) and f[2] == pytest.approx(9.81 * math.cos(math.radians(30.0)))


def test_free_fall_reads_zero_and_a_climb_reads_more_than_gravity():
    before = VehicleState(Vec3(0, 0, 5), Vec3(0, 0, 0), at_rest((0, 0, 0)).attitude, Vec3(0, 0, 0))
    falling = before._replace(velocity_m_s=Vec3(0, 0, -9.81 * 0.002))
    assert specific_force_flu(before, falling, 0.002, 9.81) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    climbing = before._replace(velocity_m_s=Vec3(0, 0, 2.0 * 0.002))
    assert specific_force_flu(before, climbing, 0.002, 9.81)[2] == pytest.approx(11.81)


def test_sensor_noise_is_seeded_and_of_the_size_asked():
    state = at_rest((0.0, 0.0, 0.0))
    def readings(seed):
        s = Sensors(SensorNoise(accel_m_s2=0.1, gyro_rad_s=0.01, baro_m=0.5), np.random.default_rng(seed), 9.81)
        return [s.read(state, state, 0.002) for _ in range(2000)]
    a, b = readings(7), readings(7)
    assert a == b and a != readings(8)
    assert np.std([r.specific_force_m_s2[0] for r in a]) == pytest.approx(0.1, rel=0.1)
    assert np.std([r.body_rate_rad_s[2] for r in a]) == pytest.approx(0.01, rel=0.1)
    assert np.std([r.baro_altitude_m for r in a]) == pytest.approx(0.5, rel=0.1)
    exact = Sensors(SensorNoise(accel_m_s2=0, gyro_rad_s=0, baro_m=0), np.random.default_rng(0), 9.81)
    assert exact.read(state, state, 0.002).specific_force_m_s2 == pytest.approx((0, 0, 9.81))
    with pytest.raises(ValueError, match="baro_m"):
        SensorNoise(baro_m=-1.0)


# ---- motor failures as the vehicle applies them (sim/failures.py) ----------------------------------

def test_a_motor_at_half_thrust_turns_at_sqrt_half_and_off_stops():
    failures = MotorFailures((0.5, 1.0, 0.0, 1.0))
    speeds = failures.apply(HOVER)
    assert speeds[0] ** 2 == pytest.approx(0.5 * HOVER[0] ** 2) and speeds[1] == HOVER[1] and speeds[2] == 0.0
    assert MotorFailures().apply(HOVER) is HOVER  # healthy: the very same command (lockstep stays bit for bit)
    with pytest.raises(ValueError, match="motor 2"):
        checked_factors((1.0, 1.5, 1.0, 1.0))
    with pytest.raises(ValueError, match="motor 1"):
        checked_factors((math.nan, 1.0, 1.0, 1.0))


# ---- the wire: the new kinds -----------------------------------------------------------------------

def test_sensor_and_failure_samples_round_trip_and_bad_ones_are_refused():
    data = wire.encode_sensors(7, 1.5, (12.1, 1.6, 26.0, 0.97), Vec3(0.1, -0.2, 9.8), Vec3(0.01, 0.0, -0.01), 3.2)
    s = wire.decode_sensors(data)
    assert (s.seq, s.time_s, s.battery_voltage_v, s.battery_soc, s.baro_altitude_m) == (7, 1.5, 12.1, 0.97, 3.2)
    assert s.specific_force_m_s2 == (0.1, -0.2, 9.8) and s.battery_present
    assert not wire.decode_sensors(wire.encode_sensors(1, 0.0, None, Vec3(0, 0, 0), Vec3(0, 0, 0), 0.0)).battery_present
    f = wire.decode_failure(wire.encode_failure(3, 2.0, (0.0, 1.0, 0.5, 1.0)))
    assert f.motor_thrust_factor == (0.0, 1.0, 0.5, 1.0)
    with pytest.raises(wire.WireError, match="outside"):
        wire.decode_failure(wire.encode_failure(3, 2.0, (2.0, 1.0, 1.0, 1.0)))
    with pytest.raises(wire.WireError, match="non-finite"):
        wire.decode_sensors(wire.encode_sensors(1, 0.0, (math.nan, 0, 0, 1), Vec3(0, 0, 0), Vec3(0, 0, 0), 0.0))
    with pytest.raises(wire.WireError, match="expected a SENSORS"):
        wire.decode_sensors(wire.encode_failure(3, 2.0, (1.0, 1.0, 1.0, 1.0)) + bytes(56))


# ---- the battery monitor (fcu/core/battery_monitor.py) ---------------------------------------------

def _run(levels, action=bm.LowBatteryAction.RETURN_THEN_LAND, flying=True):
    monitor, out = bm.BatteryMonitor(), []
    for remaining in levels:
        decision = bm.step(monitor, remaining, flying, bm.BatteryThresholds(action=action))
        monitor = decision.monitor
        out.append((decision.monitor.warning, decision.announce, decision.action))
    return out


def test_levels_rise_at_the_thresholds_and_never_fall():
    out = _run([0.5, 0.149, 0.2, 0.069, 0.049, 0.3])
    assert [level for level, _, _ in out] == [bm.BatteryWarning.NONE, bm.BatteryWarning.LOW, bm.BatteryWarning.LOW,
                                              bm.BatteryWarning.CRITICAL, bm.BatteryWarning.EMERGENCY,
                                              bm.BatteryWarning.EMERGENCY]
    # each level announced once, with COM_LOW_BAT_ACT = 3's action: return at critical, land at emergency
    assert [action for _, _, action in out] == [bm.FailsafeAction.NONE, bm.FailsafeAction.NONE, bm.FailsafeAction.NONE,
                                                bm.FailsafeAction.RETURN, bm.FailsafeAction.LAND, bm.FailsafeAction.NONE]
    assert [text is not None for _, text, _ in out] == [False, True, False, True, True, False]
    assert out[3][1] == "Critical battery level: 7 % remaining, returning"


@pytest.mark.parametrize("action, critical, emergency", [
    (bm.LowBatteryAction.WARNING, bm.FailsafeAction.NONE, bm.FailsafeAction.NONE),
    (bm.LowBatteryAction.LAND, bm.FailsafeAction.LAND, bm.FailsafeAction.LAND),
    (bm.LowBatteryAction.RETURN_THEN_LAND, bm.FailsafeAction.RETURN, bm.FailsafeAction.LAND),
])
def test_com_low_bat_act_as_px4(action, critical, emergency):
    assert bm.failsafe_action(bm.BatteryWarning.LOW, action) is bm.FailsafeAction.NONE
    assert bm.failsafe_action(bm.BatteryWarning.CRITICAL, action) is critical
    assert bm.failsafe_action(bm.BatteryWarning.EMERGENCY, action) is emergency


def test_on_the_ground_a_level_is_announced_without_an_action_and_bad_values_are_ignored():
    out = _run([0.06], flying=False)
    assert out[0][0] is bm.BatteryWarning.CRITICAL and out[0][2] is bm.FailsafeAction.NONE and out[0][1]
    monitor = bm.BatteryMonitor(bm.BatteryWarning.LOW, 0.12)
    for bad in (math.nan, -0.1, 1.5):
        decision = bm.step(monitor, bad, True, bm.BatteryThresholds())
        assert decision == bm.BatteryDecision(monitor, None, bm.FailsafeAction.NONE)  # the last good value kept


# ---- injected state faults and the motor failure detector ------------------------------------------

def _state(x: float, z: float = 3.0) -> VehicleState:
    return VehicleState(Vec3(x, 0.0, z), Vec3(1.0, 0.0, 0.5), at_rest((0, 0, 0)).attitude, Vec3(0.0, 0.0, 0.0))


def test_gps_off_freezes_the_horizontal_state_keeps_the_height_and_is_not_valid():
    faults = StateFaults()
    faults.apply(InjectedFailures(), _state(0.0), 0.0, True)
    given, valid = faults.apply(InjectedFailures(gps=Fault.OFF), _state(1.0), 0.01, True)
    given, valid = faults.apply(InjectedFailures(gps=Fault.OFF), _state(2.0, z=4.0), 0.02, True)
    assert given.position_m == (1.0, 0.0, 4.0) and not valid
    given, valid = faults.apply(InjectedFailures(gps=Fault.STUCK), _state(3.0), 0.03, True)
    assert given.position_m[0] == 3.0 and valid  # a new fault freezes where it began, and is believed
    given, _ = faults.apply(InjectedFailures(gps=Fault.STUCK), _state(4.0), 0.04, True)
    assert given.position_m[0] == 3.0
    given, valid = faults.apply(InjectedFailures(), _state(5.0), 0.05, True)
    assert given.position_m[0] == 5.0 and valid  # OK: the true state again


def test_a_delayed_state_is_the_one_of_half_a_second_ago_and_imu_off_is_not_valid():
    faults = StateFaults(delay_s=0.5)
    failures = InjectedFailures(imu=Fault.DELAYED)
    given = None
    for i in range(200):
        t = i * 0.01
        given, valid = faults.apply(failures, _state(t), t, True)
        assert valid
    assert given.position_m[0] == pytest.approx(1.99 - 0.5, abs=0.011)
    _, valid = faults.apply(InjectedFailures(imu=Fault.OFF), _state(9.0), 2.0, True)
    assert not valid


def test_a_motor_below_its_command_in_flight_is_detected_once_and_its_recovery_said():
    detector = MotorFailureDetector()
    top = VEHICLE.rotor_speed_max_rad_s
    command = HOVER
    events = []
    for i in range(100):  # 0.2 s with motor 2 at half speed
        events += detector.update(command, (HOVER[0], HOVER[1] * 0.5, HOVER[2], HOVER[3]), top, True, i * 0.002)
    assert [(e.motor, e.failed) for e in events] == [(2, True)] and detector.any_failed
    # a motor asked to stop is not judged: no recovery from a zero command
    assert detector.update((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), top, True, 0.3) == []
    assert [(e.motor, e.failed) for e in detector.update(command, HOVER, top, True, 0.31)] == [(2, False)]
    # on the ground nothing is judged; a command above the top speed is judged against the top speed
    assert MotorFailureDetector().update(command, (0, 0, 0, 0), top, False, 0.0) == []
    fresh = MotorFailureDetector()
    assert all(fresh.update((2 * top,) * 4, (top,) * 4, top, True, i * 0.01) == [] for i in range(50))


def test_attitude_failure_is_px4s_roll_or_pitch_beyond_the_limit():
    assert not attitude_failed(math.radians(59.0), 0.0, 60, 60)
    assert attitude_failed(math.radians(61.0), 0.0, 60, 60) and attitude_failed(0.0, math.radians(-61.0), 60, 60)
    assert not attitude_failed(math.radians(61.0), 0.0, 90, 60)


# ---- SYS_STATUS's bits and the pre-arm check (fcu/mavlink/health.py) -------------------------------

def test_a_healthy_vehicle_reports_px4s_sensors_and_is_armable():
    h = health.HealthInputs(state_valid=True, battery_present=True)
    bits = health.sensor_bits(h)
    wanted = health.SENSORS | health.BATTERY | health.PREARM
    assert bits.present & wanted == wanted and bits.enabled == bits.present and bits.health == bits.present
    assert bits.present & mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG


LOW_BATTERY = ArmingFailure(ArmingCheck.LOW_BATTERY, "12 %")
NO_ESTIMATE = ArmingFailure(ArmingCheck.STATE_ESTIMATE)


@pytest.mark.parametrize("changes, cleared", [
    (dict(state_valid=False, arming_failures=(NO_ESTIMATE,)), health.AHRS | health.GPS | health.CONTROL | health.PREARM),
    (dict(arming_failures=(ArmingFailure(ArmingCheck.NOT_LANDED),)), health.PREARM),
    (dict(battery_warning=bm.BatteryWarning.LOW, arming_failures=(LOW_BATTERY,)), health.BATTERY | health.PREARM),
    (dict(failures=InjectedFailures(gps=Fault.OFF), arming_failures=(ArmingFailure(ArmingCheck.GPS),)),
     health.GPS | health.PREARM),
    (dict(arming_failures=(ArmingFailure(ArmingCheck.GEOFENCE),)), health.PREARM),
    (dict(failures=InjectedFailures(imu=Fault.OFF)), health.GYRO | health.ACCEL | health.AHRS),
    (dict(motor_failed=True), health.MOTORS),
])
def test_each_fault_clears_its_bits_and_the_prearm_bit_follows_the_cores_checks(changes, cleared):
    h = health.HealthInputs(state_valid=True, battery_present=True)._replace(**changes)
    bits = health.sensor_bits(h)
    assert bits.health & cleared == 0
    assert bits.health | cleared == bits.present  # nothing else cleared


# ---- MAV_CMD_INJECT_FAILURE (fcu/mavlink/failure_injection.py) -------------------------------------

MOTOR, GPS, OFF, SLOW, OK = (mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_UNIT_SENSOR_GPS,
                             mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_SLOW, mavlink.FAILURE_TYPE_OK)


def test_injections_change_only_what_they_name_and_ok_ends_them():
    none = InjectedFailures()
    one = inject(none, True, MOTOR, SLOW, 2)
    assert one.result is MavResult.ACCEPTED and one.failures.motor_thrust_factor == (1.0, 0.5, 1.0, 1.0)
    every = inject(one.failures, True, MOTOR, OFF, 0)
    assert every.failures.motor_thrust_factor == (0.0, 0.0, 0.0, 0.0)
    assert inject(every.failures, True, MOTOR, OK, 0).failures == none
    gps = inject(none, True, GPS, mavlink.FAILURE_TYPE_STUCK, 0)
    assert gps.failures == InjectedFailures(gps=Fault.STUCK) and "GPS stuck" in gps.text
    signal = inject(none, True, mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, OFF, 0)
    assert signal.failures.telemetry_off


@pytest.mark.parametrize("enabled, params, result, reason", [
    (False, (MOTOR, OFF, 1), MavResult.DENIED, "SYS_FAILURE_EN"),
    (True, (MOTOR, OFF, 5), MavResult.DENIED, "no motor 5"),
    (True, (MOTOR, OFF, -1), MavResult.DENIED, "no motor -1"),
    (True, (MOTOR, math.nan, 1), MavResult.DENIED, "whole numbers"),
    (True, (math.inf, OFF, 1), MavResult.DENIED, "whole numbers"),
    (True, (MOTOR, 99, 1), MavResult.DENIED, "type 99"),
    (True, (mavlink.FAILURE_UNIT_SENSOR_BARO, OFF, 0), MavResult.UNSUPPORTED, "unit 3"),
    (True, (MOTOR, mavlink.FAILURE_TYPE_STUCK, 1), MavResult.UNSUPPORTED, "motor stuck"),
    (True, (GPS, mavlink.FAILURE_TYPE_GARBAGE, 0), MavResult.UNSUPPORTED, "GPS garbage"),
    (True, (GPS, OFF, 2), MavResult.DENIED, "no GPS instance 2"),
])
def test_bad_injections_are_refused_with_the_reason_and_change_nothing(enabled, params, result, reason):
    current = InjectedFailures(gps=Fault.DELAYED)
    outcome = inject(current, enabled, *params)
    assert outcome.result is result and reason in outcome.text and outcome.failures is current


# ---- streams ---------------------------------------------------------------------------------------

def test_sensor_streams_are_off_until_asked_and_battery_and_pressure_stream_as_px4():
    table = StreamTable()
    rates = {s.message_id: s.default_hz for s in STREAMS}
    assert rates[mavlink.MAVLINK_MSG_ID_BATTERY_STATUS] == 0.5 and rates[mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE] == 1.0
    for off in (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_SCALED_IMU):
        assert table.interval_s[off] is None
        assert table.set_interval(off, 20_000) and table.interval_s[off] == pytest.approx(0.02)
        assert table.set_interval(off, 0) and table.interval_s[off] is None  # 0: back to its default, off


def test_pressure_is_the_standard_atmospheres():
    assert pressure_pa(0.0) == pytest.approx(101325.0)
    assert pressure_pa(488.0) == pytest.approx(95_500.0, rel=0.002)


# ---- the parameters (PX4's names, defaults and ranges) ---------------------------------------------

def test_the_battery_and_failure_parameters_take_px4s_values_and_refuse_others():
    from fcu.core.parameters import ParameterTable

    table = ParameterTable.with_gains()
    assert [table.get(n) for n in ("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR", "COM_LOW_BAT_ACT",
                                   "SYS_FAILURE_EN", "FD_FAIL_R", "MAV_WALL_CAP")] == [0.15, 0.07, 0.05, 0, 0, 60, 0]
    assert bm.BatteryThresholds.from_parameters(table) == bm.BatteryThresholds()
    for name, bad in (("COM_LOW_BAT_ACT", 1), ("COM_LOW_BAT_ACT", 4), ("BAT_LOW_THR", 0.6), ("BAT_CRIT_THR", math.nan),
                      ("SYS_FAILURE_EN", 2), ("FD_FAIL_R", 30), ("MAV_WALL_CAP", -1)):
        result = table.set(name, bad, on_ground=True)
        assert not result.accepted and result.reason, (name, bad)
    assert table.set("COM_LOW_BAT_ACT", 3, on_ground=True).accepted
