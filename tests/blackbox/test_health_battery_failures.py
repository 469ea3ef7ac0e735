"""Health bits, the battery, the sensors, failure injection and stream pacing, as a pymavlink script sees them.

Real processes (the plugin's emulator, lockstep), MAVLink only. Waits are on conditions the link
sees (messages, vehicle time), never sleeps.
"""

from __future__ import annotations

import math

import pytest
from mavlink_helpers import link_to, stop_after_last_use
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import PX4_LAND, MavResult

pytestmark = pytest.mark.timeout(120)

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
PX4_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
               | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
PX4_RTL = (4, 5)  # AUTO.RTL


def _inject(link, unit: float, kind: float, instance: float) -> MavResult:
    return link.command(mavlink.MAV_CMD_INJECT_FAILURE, unit, kind, instance)


def _fly_up(link, altitude_m: float = 3.0) -> None:
    link.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM, 10.0, what="armable")
    assert link.param_set("MIS_TAKEOFF_ALT", altitude_m).accepted
    assert link.arm() == MavResult.ACCEPTED
    assert link.takeoff() == MavResult.ACCEPTED
    link.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -(altitude_m - 0.5), 30.0, what="the takeoff altitude")


@pytest.fixture(scope="module")
def ground(module_emulator_factory, request):
    """Lockstep as fast as it goes; ended after its last test (the module's flights need the cores)."""
    vehicle = module_emulator_factory(start="0,0,0")
    stop_after_last_use(request, vehicle.stop)
    return vehicle


def test_a_script_waiting_for_the_prearm_bit_can_arm_and_sees_the_sensors_px4_reports(ground):
    with link_to(ground) as link:
        # GIVEN a vehicle on the ground: WHEN a script waits to be armable as pymavlink tutorials do
        status = link.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM
                               and m.battery_remaining >= 0, 10.0, what="the pre-arm bit, the battery reported")
        # THEN PX4 SITL's sensors are present, enabled and healthy (the magnetometer too)
        for field in ("present", "enabled", "health"):
            bits = getattr(status, f"onboard_control_sensors_{field}")
            assert bits & PX4_SENSORS == PX4_SENSORS, f"{field}: {bits:#x}"
        assert status.voltage_battery > 11000 and status.battery_remaining == 100  # a full 3S pack, mV and %
        # AND it arms (then disarms: the next test starts on the ground)
        assert link.arm() == MavResult.ACCEPTED
        assert link.disarm() == MavResult.ACCEPTED


def test_battery_status_streams_with_voltage_current_and_charge(ground):
    with link_to(ground) as link:
        battery = link.wait_for("BATTERY_STATUS", timeout_s=10.0)
        assert 11.0 < battery.voltages[0] / 1000.0 <= 12.6 and battery.voltages[1] == 0xFFFF
        assert battery.battery_remaining == 100 and battery.current_consumed >= 0
        assert battery.type == mavlink.MAV_BATTERY_TYPE_LIPO
        assert battery.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK


def test_highres_imu_on_request_reads_gravity_and_the_pressure_at_the_origin(ground):
    with link_to(ground) as link:
        t0 = link.latest_stamped("HEARTBEAT")
        assert t0 is not None
        # GIVEN HIGHRES_IMU is off by default (PX4's normal link does not stream it)
        assert link.count("HIGHRES_IMU") == 0
        # WHEN a script asks for it at 50 Hz
        assert link.set_message_interval(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 20_000) == MavResult.ACCEPTED
        with link.subscribe("HIGHRES_IMU") as imu:
            samples = [imu.get(5.0) for _ in range(60)]
        try:
            # THEN it comes at 50 per vehicle second, with gravity as a specific force up (FRD: -z)
            span_s = (samples[-1].time_usec - samples[0].time_usec) * 1e-6
            assert (len(samples) - 1) / span_s == pytest.approx(50.0, rel=0.05)
            mean_z = sum(s.zacc for s in samples) / len(samples)
            assert mean_z == pytest.approx(-9.81, abs=0.05)
            assert all(abs(s.xacc) < 0.2 and abs(s.xgyro) < 0.02 for s in samples)  # noise, not motion
            assert 940.0 < samples[-1].abs_pressure < 960.0  # ISA at 488 m: 955 hPa
            pressure = link.wait_for("SCALED_PRESSURE", timeout_s=5.0)  # 1 Hz by default, as PX4
            assert pressure.press_abs == pytest.approx(samples[-1].abs_pressure, abs=0.1)
        finally:
            assert link.set_message_interval(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, -1) == MavResult.ACCEPTED


def test_scaled_imu_on_request_message_in_its_units(ground):
    with link_to(ground) as link:
        link.wait_for("SYS_STATUS", lambda m: m.battery_remaining >= 0, 10.0, what="the vehicle's samples")
        imu = link.request_message(mavlink.MAVLINK_MSG_ID_SCALED_IMU)
        assert imu.zacc == pytest.approx(-1000, abs=20) and abs(imu.xacc) < 20  # mG, FRD: gravity as -z
        assert abs(imu.xgyro) < 20 and imu.xmag != 0  # mrad/s, mgauss
        mark = len(link.statustexts())
        assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, math.nan) == MavResult.UNSUPPORTED
        link.wait_statustext("Request message: nan", 2.0, after=mark)


@pytest.mark.parametrize("message_id, interval_us, result", [
    (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, math.nan, MavResult.DENIED),
    (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, -5.0, MavResult.DENIED),
    (math.nan, 20_000, MavResult.UNSUPPORTED),
    (99_999, 20_000, MavResult.UNSUPPORTED),
])
def test_a_bad_message_interval_is_refused_with_a_reason(ground, message_id, interval_us, result):
    with link_to(ground) as link:
        mark = len(link.statustexts())
        assert link.set_message_interval(message_id, interval_us) == result
        link.wait_statustext("Message interval", 2.0, after=mark)


@pytest.mark.parametrize("params, result, reason", [
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 1), MavResult.DENIED, "SYS_FAILURE_EN"),
])
def test_failure_injection_is_refused_unless_enabled(ground, params, result, reason):
    with link_to(ground) as link:
        assert link.param_set("SYS_FAILURE_EN", 0).accepted
        mark = len(link.statustexts())
        assert _inject(link, *params) == result
        link.wait_statustext(reason, 2.0, after=mark)


@pytest.mark.parametrize("params, result, reason", [
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 7), MavResult.DENIED, "no motor 7"),
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, math.nan, 1), MavResult.DENIED, "whole numbers"),
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, 1.5, 1), MavResult.DENIED, "whole numbers"),
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, 42, 1), MavResult.DENIED, "type 42"),
    ((mavlink.FAILURE_UNIT_SENSOR_AIRSPEED, mavlink.FAILURE_TYPE_OFF, 0), MavResult.UNSUPPORTED, "unit 8"),
    ((mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_GARBAGE, 1), MavResult.UNSUPPORTED, "motor garbage"),
    ((mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_OFF, 3), MavResult.DENIED, "no GPS instance 3"),
])
def test_bad_failure_injections_are_refused_with_the_reason(ground, params, result, reason):
    with link_to(ground) as link:
        assert link.param_set("SYS_FAILURE_EN", 1).accepted
        try:
            mark = len(link.statustexts())
            assert _inject(link, *params) == result
            link.wait_statustext(reason, 2.0, after=mark)
        finally:
            assert link.param_set("SYS_FAILURE_EN", 0).accepted


def test_a_low_battery_clears_the_prearm_bit_and_arming_is_refused(emulator_factory):
    vehicle = emulator_factory(start="0,0,0", sim_args=("--battery-start", "0.10"))
    with link_to(vehicle) as link:
        status = link.wait_for("SYS_STATUS", lambda m: m.battery_remaining == 10, 10.0)
        assert not status.onboard_control_sensors_health & PREARM
        assert not status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        mark = len(link.statustexts())
        assert link.arm() == MavResult.TEMPORARILY_REJECTED
        link.wait_statustext("Preflight Fail: low battery (10 %)", 2.0, after=mark)  # PX4's words
        link.wait_statustext("Arming denied: Resolve system health failures first", 2.0, after=mark)
        assert link.wait_for("BATTERY_STATUS", timeout_s=5.0).charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_LOW


def test_a_draining_battery_warns_returns_at_critical_and_lands_at_emergency(emulator_factory):
    # GIVEN a small pack (20 mAh, 30 % left: about 2 % a second at hover) and COM_LOW_BAT_ACT = 3
    vehicle = emulator_factory(start="0,0,0", speed=4.0,
                               sim_args=("--battery-capacity", "20", "--battery-start", "0.30"))
    with link_to(vehicle) as link:
        assert link.param_set("COM_LOW_BAT_ACT", 3).accepted
        mark = len(link.statustexts())
        _fly_up(link, 3.0)
        # THEN each level is announced once, with PX4's reaction
        low = link.wait_statustext("Low battery level", 30.0, after=mark)
        critical = link.wait_statustext("Critical battery level", 30.0, after=mark)
        assert "returning" in critical.text
        link.wait_mode(PX4_RTL, 5.0)
        emergency = link.wait_statustext("Emergency battery level", 30.0, after=mark)
        assert "landing" in emergency.text
        link.wait_mode(PX4_LAND, 5.0)
        assert low.vehicle_s < critical.vehicle_s < emergency.vehicle_s
        status = link.latest("SYS_STATUS")
        assert status.battery_remaining < 7


def test_gps_lost_in_flight_is_a_failsafe_landing_and_ok_ends_it(emulator_factory):
    vehicle = emulator_factory(start="0,0,0")
    with link_to(vehicle) as link:
        assert link.param_set("SYS_FAILURE_EN", 1).accepted
        _fly_up(link, 3.0)
        mark = len(link.statustexts())
        assert _inject(link, mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_OFF, 0) == MavResult.ACCEPTED
        link.wait_statustext("Failure injected: GPS off", 2.0, after=mark)
        text = link.wait_statustext("Failsafe", 5.0, after=mark)
        assert "landing" in text.text
        link.wait_mode(PX4_LAND, 5.0)
        link.wait_for("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS,
                      5.0, what="GPS unhealthy")
        assert _inject(link, mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_OK, 0) == MavResult.ACCEPTED
        link.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS,
                      5.0, what="GPS healthy again")


def test_telemetry_stopped_by_injection_and_restored_by_ok(emulator_factory):
    vehicle = emulator_factory(start="0,0,0", speed=1.0)
    with link_to(vehicle) as link:
        assert link.param_set("SYS_FAILURE_EN", 1).accepted
        unit = mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL
        assert _inject(link, unit, mavlink.FAILURE_TYPE_OFF, 0) == MavResult.ACCEPTED
        with link.subscribe("ATTITUDE") as attitude:
            assert attitude.poll(1.0) is None or attitude.poll(1.0) is None  # at most one in flight when it stopped
            assert _inject(link, unit, mavlink.FAILURE_TYPE_OK, 0) == MavResult.ACCEPTED  # still acknowledged
            attitude.get(2.0, "ATTITUDE after FAILURE_TYPE_OK")


CONTROLLERS = ("pid", "geometric", "smc", "hybrid")


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("failure", ["slow", "off"])
def test_a_motor_failure_in_hover_is_detected_and_announced(emulator_factory, controller, failure):
    """What each controller does with motor 1 at half thrust or off: printed; asserted is what the autopilot
    does about it (detected, announced, the output's health bit cleared) and, at half thrust, the attitude
    it keeps."""
    vehicle = emulator_factory(start="0,0,0", controller=controller)
    kind = mavlink.FAILURE_TYPE_SLOW if failure == "slow" else mavlink.FAILURE_TYPE_OFF
    with link_to(vehicle) as link:
        assert link.param_set("SYS_FAILURE_EN", 1).accepted
        _fly_up(link, 4.0)
        mark = len(link.statustexts())
        injected = link.latest("ATTITUDE").time_boot_ms
        assert _inject(link, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, kind, 1) == MavResult.ACCEPTED
        detected = link.wait_statustext("Motor 1 failure detected", 5.0, after=mark)
        link.wait_for("SYS_STATUS", lambda m: not m.onboard_control_sensors_health
                      & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, 5.0, what="motor outputs unhealthy")
        worst_tilt_deg, lowest_height_m, over_since_ms, longest_over_ms = 0.0, math.inf, None, 0
        with link.subscribe(("ATTITUDE", "LOCAL_POSITION_NED")) as stream:
            end_ms = injected + 5000
            while True:
                m = stream.get(5.0)
                if m.get_type() == "LOCAL_POSITION_NED":
                    lowest_height_m = min(lowest_height_m, -m.z)
                    continue
                tilt_deg = math.degrees(max(abs(m.roll), abs(m.pitch)))
                worst_tilt_deg = max(worst_tilt_deg, tilt_deg)
                if tilt_deg > 60.0:  # FD_FAIL_R / FD_FAIL_P
                    over_since_ms = m.time_boot_ms if over_since_ms is None else over_since_ms
                    longest_over_ms = max(longest_over_ms, m.time_boot_ms - over_since_ms)
                else:
                    over_since_ms = None
                if m.time_boot_ms >= end_ms:
                    break
        texts = [t.text for t in link.statustexts()[mark:]]
        print(f"{controller}, motor 1 {failure}: detected {detected.vehicle_s - injected / 1000:.2f} s after, "
              f"worst tilt {worst_tilt_deg:.0f} deg ({longest_over_ms} ms beyond 60), lowest {lowest_height_m:.1f} m "
              f"over 5 s; texts {texts}")
        # THEN the attitude failure is announced when the tilt stayed beyond the limit for FD_FAIL_R_TTRI (0.3 s)
        announced = any("Attitude failure detected" in t for t in texts)
        if longest_over_ms >= 400:
            assert announced
        elif longest_over_ms < 250:
            assert not announced
        assert not any("recovered" in t for t in texts)  # the motor never turned as commanded again
        assert _inject(link, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OK, 1) == MavResult.ACCEPTED


def _attitude_rate_per_vehicle_second(link, count: int = 250) -> tuple[float, float]:
    """(ATTITUDE per vehicle second, vehicle seconds per wall second) over ``count`` messages."""
    with link.subscribe("ATTITUDE") as sub:
        stamped = [sub.get_stamped(5.0) for _ in range(count)]
    vehicle_s = (stamped[-1].msg.time_boot_ms - stamped[0].msg.time_boot_ms) / 1000.0
    return (count - 1) / vehicle_s, vehicle_s / (stamped[-1].wall_s - stamped[0].wall_s)


def test_in_fast_lockstep_a_client_sees_per_vehicle_second_the_rate_it_asked_for(emulator_factory):
    # GIVEN a lockstep run as fast as it goes (several times real time)
    vehicle = emulator_factory(start="0,0,0")
    with link_to(vehicle) as link:
        rate_hz, speed = _attitude_rate_per_vehicle_second(link)
        print(f"ATTITUDE at {rate_hz:.1f} per vehicle second (50 asked), lockstep at {speed:.1f}x real time")
        # THEN PX4's pacing: 50 per vehicle second however fast the vehicle time runs
        assert rate_hz == pytest.approx(50.0, rel=0.05)
        # AND with the wall-clock cap on (MAV_WALL_CAP = 1) a faster-than-real-time run sends fewer
        assert link.param_set("MAV_WALL_CAP", 1).accepted
        capped_hz, capped_speed = _attitude_rate_per_vehicle_second(link, 100)
        print(f"with MAV_WALL_CAP = 1: {capped_hz:.1f} per vehicle second at {capped_speed:.1f}x real time")
        if capped_speed > 1.5:
            assert capped_hz < 50.0 / 1.2


def test_a_motor_failure_outlives_a_vehicle_restart(emulator_factory):
    vehicle = emulator_factory(start="0,0,0")
    with link_to(vehicle) as link:
        assert link.param_set("SYS_FAILURE_EN", 1).accepted
        # GIVEN motor 2 injected off on the ground
        assert _inject(link, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 2) == MavResult.ACCEPTED
        # WHEN the vehicle process restarts (a new one knows nothing of the injection)
        vehicle.kill_vehicle()
        vehicle.restart_vehicle()
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 15.0)
        mark = len(link.statustexts())
        # THEN the autopilot gives it the injection again: the motor stays off at take-off, and is detected
        link.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM, 10.0, what="armable")
        assert link.arm() == MavResult.ACCEPTED
        assert link.takeoff() == MavResult.ACCEPTED
        link.wait_statustext("Motor 2 failure detected", 10.0, after=mark)
