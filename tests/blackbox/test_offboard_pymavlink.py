"""Offboard from a pymavlink stream, as a ROS node or a hand-written script sends it: PX4's entry rule, the
loss of the stream, global setpoints, echoes, and bad input, against the real processes.

Real-time lockstep (``speed=1``) so a wall-clock stream is a vehicle-time stream. Every wait is bounded and
judged on telemetry (vehicle time from time_boot_ms).
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from mavlink_helpers import collect, rate_hz, wait_position_ned
from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink import setpoint_decoding as sd
from gcs_tools.client import MavResult, connect
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

pytestmark = [pytest.mark.timeout(120), pytest.mark.emulator(start="0,0,0", lockstep=True, speed=1.0)]
OFFBOARD = 6
POSITION_ONLY = sd.VELOCITY_IGNORE | sd.ACCELERATION_IGNORE | sd.YAW_RATE
ALTITUDE_M = 2.0


def position_target(system_id: int, north: float, east: float, down: float, *, target_system: int | None = None,
                    mask: int = POSITION_ONLY):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, system_id if target_system is None else target_system, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
        north, east, down, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Stream:
    """A setpoint sent at ``rate_hz`` (wall) from a thread until stopped; ``last_vehicle_s``: the vehicle time
    the link had seen when the last one went out."""

    def __init__(self, link, message, rate_hz: float = 50.0) -> None:
        self.link, self.message, self.period_s = link, message, 1.0 / rate_hz
        self.last_vehicle_s: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.link.send(self.message)
            self.last_vehicle_s = self.link.vehicle_time_s()
            time.sleep(self.period_s)

    def stop(self) -> float | None:
        self._stop.set()
        self._thread.join(2.0)
        return self.last_vehicle_s


def test_offboard_entry_loss_and_bad_input(emulator):
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        sid = emulator.system_id
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 10.0)
        assert link.param_set("COM_OBL_RC_ACT", 4).accepted  # land
        # GIVEN no setpoints WHEN the switch to Offboard is asked THEN refused, saying why (PX4's answer)
        texts = len(link.statustexts())
        assert link.set_px4_mode(OFFBOARD) == MavResult.TEMPORARILY_REJECTED
        assert "no offboard setpoints" in link.wait_statustext("Switching to OFFBOARD", 3.0, after=texts).text
        # a stream for another system is not a stream for us
        foreign = Stream(link, position_target(sid, 0.0, 0.0, -ALTITUDE_M, target_system=sid + 1))
        time.sleep(0.3)
        assert link.set_px4_mode(OFFBOARD) == MavResult.TEMPORARILY_REJECTED
        foreign.stop()
        # WHEN a stream of ours runs THEN Offboard is selected, arming enters it and the setpoint takes off
        stream = Stream(link, position_target(sid, 0.0, 0.0, -ALTITUDE_M))
        try:
            time.sleep(0.2)
            assert link.set_px4_mode(OFFBOARD) == MavResult.ACCEPTED
            link.wait_for("HEARTBEAT", lambda m: (m.custom_mode >> 16) & 0xFF == OFFBOARD, 3.0, include_latest=True)
            assert link.arm() == MavResult.ACCEPTED
            wait_position_ned(link, (0.0, 0.0, -ALTITUDE_M), 0.1, 15.0)
            # POSITION_TARGET_LOCAL_NED echoes the reference: at the setpoint once settled
            target = link.wait_for("POSITION_TARGET_LOCAL_NED", lambda m: abs(m.z + ALTITUDE_M) < 0.01, 5.0,
                                   what="the echoed target at the setpoint")
            assert (target.x, target.y) == pytest.approx((0.0, 0.0), abs=0.01) and target.type_mask == 0
            assert link.wait_for("ATTITUDE_TARGET", None, 3.0).thrust == pytest.approx(0.5, abs=0.05)
            # bad input: NaN setpoints are ignored and counted, said at most once a second; it holds on
            texts = len(link.statustexts())
            for _ in range(100):
                link.send(position_target(sid, math.nan, 0.0, -5.0))
                time.sleep(0.005)
            said = [t for t in link.statustexts()[texts:] if t.text.startswith("Setpoint ignored")]
            assert 1 <= len(said) <= 2 and "not finite" in said[0].text
            time.sleep(0.5)
            wait_position_ned(link, (0.0, 0.0, -ALTITUDE_M), 0.1, 2.0)
            # a flood of 1,000 setpoints a second keeps the loop's timing: ATTITUDE stays at 50 Hz of vehicle time
            flood = Stream(link, position_target(sid, 0.0, 0.0, -ALTITUDE_M), rate_hz=1000.0)
            try:
                attitude = collect(link, "ATTITUDE", 2.0)
            finally:
                flood.stop()
            assert rate_hz(attitude, "own") == pytest.approx(50.0, rel=0.1)
            # a global setpoint: 3 m east, 3 m above home
            east = LocalFrame(DEFAULT_ORIGIN).geodetic_from_enu((3.0, 0.0, 0.0))
            stream.message = mavlink.MAVLink_set_position_target_global_int_message(
                0, sid, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY, round(east.lat_deg * 1e7),
                round(east.lon_deg * 1e7), 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            wait_position_ned(link, (0.0, 3.0, -3.0), 0.1, 15.0)
            echo = link.wait_for("POSITION_TARGET_GLOBAL_INT", None, 3.0)
            assert echo.lat_int == pytest.approx(round(east.lat_deg * 1e7), abs=2)
            # WHEN the stream stops mid-flight THEN COM_OBL_RC_ACT (land) after COM_OF_LOSS_T (1 s), within a
            # position tick (10 ms) plus the telemetry's granularity (50 Hz)
            with link.subscribe("HEARTBEAT", lambda m: (m.custom_mode >> 24) == 6) as landing:
                last_s = stream.stop()
                stamped = landing.poll(5.0)
        finally:
            stream.stop()
        assert stamped is not None, "not in AUTO.LAND after the stream stopped"
        after_s = stamped.vehicle_s - last_s
        print(f"stream stopped -> AUTO.LAND {after_s * 1000:.0f} ms later (vehicle time)")
        assert 1.0 - 0.05 <= after_s <= 1.0 + 0.01 + 0.05
        texts = [t.text for t in link.statustexts()]
        assert sum("Failsafe: offboard setpoints lost, land" in t for t in texts) == 1
