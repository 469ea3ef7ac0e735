"""Follow-me as a user's script does it: MAVSDK 4.1's FollowMe plugin, and FOLLOW_TARGET from pymavlink (the
target lost, bad input), against the real processes through the plugin's fixtures.

Lockstep paced at SPEED (3) times real time: MAVSDK sends FOLLOW_TARGET when told (and once a second of wall
time), and the scripts here tell it at 5 Hz of vehicle time (their wall period divided by SPEED), as a phone at
real time would. Under load the lockstep falls behind its pace unevenly (measured at real time: 31.6 s of
vehicle time in 38.6 s of wall, at times 0.6 s a second), so a target driven by the wall clock would jerk about
in vehicle time; the target is driven and judged on the vehicle's clock instead (``time_boot_ms``, read on the
emulator's second link). Every wait is bounded and on what the vehicle reports; each test judges by the
vehicle's telemetry, not by the script's exit.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavlink_helpers import link_to, wait_until, wait_vehicle_time
from mavsdk.asyncio.plugins.follow_me import Config, FollowMeAsync, FollowMeError, FollowMeResult, TargetLocation
from mavsdk.asyncio.plugins.telemetry import FlightMode
from pymavlink.dialects.v20 import common as mavlink
from test_mavlink_mavsdk import Drone, first
from test_offboard_mavsdk import fly

from gcs_tools.client import MavResult
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

SPEED = 3.0  # vehicle seconds per wall second (lockstep's pace; at most that under load)
pytestmark = [pytest.mark.timeout(240), pytest.mark.emulator(start="0,0,0", lockstep=True, speed=SPEED)]
FRAME = LocalFrame(DEFAULT_ORIGIN)
HEIGHT_M, DISTANCE_M = 10.0, 6.0
TARGET_SPEED_M_S = 2.0  # east; PX4 tracks a target's course from 1 m/s on
TARGET_START_ENU_M = (-10.0, 10.0)
SEND_PERIOD_S = 0.2  # vehicle time: a phone's GPS at 5 Hz (PX4's estimator fuses a position at most every 0.5 s)
SETTLE_S, JUDGED_S = 15.0, 10.0  # vehicle time: climbing to 10 m and catching up behind, then judged
# Over 10 s once settled, from LOCAL_POSITION_NED against the target at that message's vehicle time. The
# in-process closed loop keeps 0.3 m and 3 deg with 1 Hz samples (tests/unit/test_follow_target.py); here the
# samples come at 5 Hz, but each is read off the vehicle's clock a telemetry period or two before it arrives
# and is stamped (0.1 m at 2 m/s), and they arrive unevenly in vehicle time when the lockstep stalls under load
# (the estimator takes that for the target speeding up and slowing down). Measured: 0.04 m, 0.04 deg, 0.0 m at
# load 25 (judged from 25 s); 0.02 m, 0.04 deg, 0.0 m judged from 15 s on a quiet machine; 0.04 m, 0.04 deg,
# 0.0 m paced at 3x, at load 9-15. Hence 0.5 m, 5 deg (0.5 m at 6 m) and 0.3 m in height, well clear of all three.
DISTANCE_TOLERANCE_M, BEARING_TOLERANCE_DEG, HEIGHT_TOLERANCE_M = 0.5, 5.0, 0.3


def target_enu_m(t_s: float) -> tuple[float, float]:
    """The target ``t_s`` [s] of vehicle time into its drive: east, north [m]."""
    return TARGET_START_ENU_M[0] + TARGET_SPEED_M_S * t_s, TARGET_START_ENU_M[1]


def target_location(t_s: float) -> TargetLocation:
    """Where the target is at ``t_s`` of its drive, as MAVSDK takes it (no velocity: NaN, MAVSDK's default)."""
    p = FRAME.geodetic_from_enu((*target_enu_m(t_s), 0.0))
    return TargetLocation(latitude_deg=p.lat_deg, longitude_deg=p.lon_deg, absolute_altitude_m=p.alt_amsl_m,
                          velocity_x_m_s=math.nan, velocity_y_m_s=math.nan, velocity_z_m_s=math.nan)


@pytest.fixture
def vehicle_with_second_link(emulator_factory):
    return emulator_factory(start="0,0,0", lockstep=True, speed=SPEED, gcs_link=True)


def test_mavsdk_follow_me_follows_a_target_along_a_line_at_the_distance_and_height_set(vehicle_with_second_link):
    vehicle = vehicle_with_second_link

    async def body(d: Drone):
        follow = FollowMeAsync(d.system)
        # GIVEN MAVSDK's FollowMe: it reads the FLW_TGT_* parameters at start (PX4's FLW_TGT_MAX_VEL is 5 m/s,
        # MAVSDK's own default 8)
        await first(d.telemetry.subscribe_health_all_ok(), lambda ok: ok, 10.0, "health")
        deadline = time.monotonic() + 5.0
        while (await follow.get_config()).max_tangential_vel_m_s != 5.0:
            assert time.monotonic() < deadline, "FollowMe did not read FLW_TGT_MAX_VEL"
            await asyncio.sleep(0.1)
        # WHEN configured (6 m behind, 10 m up) THEN the vehicle's parameters say so
        await follow.set_config(Config(follow_height_m=HEIGHT_M, follow_distance_m=DISTANCE_M, responsiveness=0.1,
                                       altitude_mode=Config.FollowAltitudeMode.CONSTANT, max_tangential_vel_m_s=5.0,
                                       follow_angle_deg=180.0))
        assert await d.param.get_param_float("FLW_TGT_HT") == HEIGHT_M
        assert await d.param.get_param_float("FLW_TGT_DST") == DISTANCE_M
        # WHEN started disarmed THEN denied (follow-me cannot be armed in: PX4 refuses the arming; here the switch)
        with pytest.raises(FollowMeError) as refused:
            await asyncio.wait_for(follow.start(), 5.0)
        assert refused.value.result == FollowMeResult.COMMAND_DENIED
        # WHEN armed, taken off and started THEN in AUTO.FOLLOW_TARGET, the plugin active
        await asyncio.wait_for(d.action.arm(), 5.0)
        await asyncio.wait_for(d.action.takeoff(), 5.0)
        await d.wait_mode(FlightMode.HOLD, 20.0, "HOLD after the takeoff")
        await asyncio.wait_for(follow.start(), 5.0)
        await d.wait_mode(FlightMode.FOLLOW_ME, 5.0, "FOLLOW_ME")
        deadline = time.monotonic() + 5.0
        while not await follow.is_active():
            assert time.monotonic() < deadline, "FollowMe never saw AUTO.FOLLOW_TARGET"
            await asyncio.sleep(0.1)
        # WHEN the target drives east along a line (on the vehicle's clock), its position set at 5 Hz
        start_s = clock.vehicle_time_s()
        stop = asyncio.Event()

        async def drive():
            while not stop.is_set():
                await follow.set_target_location(target_location(clock.vehicle_time_s() - start_s))
                await asyncio.sleep(SEND_PERIOD_S / SPEED)  # the sender's own pace, as a phone's GPS

        task = asyncio.ensure_future(drive())
        worst = {"distance_m": 0.0, "bearing_deg": 0.0, "height_m": 0.0, "samples": 0, "vehicle_s": 0.0}

        def judge(_) -> bool:  # at each MAVSDK position: the second link's positions since, on their own clock
            for stamped in positions.drain():
                m = stamped.msg
                t = worst["vehicle_s"] = m.time_boot_ms / 1000.0 - start_s
                if SETTLE_S <= t <= SETTLE_S + JUDGED_S:
                    tx, ty = target_enu_m(t)
                    x, y, z = m.y, m.x, -m.z
                    worst["distance_m"] = max(worst["distance_m"], abs(math.hypot(x - tx, y - ty) - DISTANCE_M))
                    behind = math.degrees(math.remainder(math.atan2(y - ty, x - tx) - math.pi, math.tau))
                    worst["bearing_deg"] = max(worst["bearing_deg"], abs(behind))
                    worst["height_m"] = max(worst["height_m"], abs(z - HEIGHT_M))
                    worst["samples"] += 1
            return worst["vehicle_s"] > SETTLE_S + JUDGED_S

        try:
            with clock.subscribe("LOCAL_POSITION_NED") as positions:
                await first(d.telemetry.subscribe_position_velocity_ned(), judge, 120.0,
                            f"{SETTLE_S + JUDGED_S:g} s of following")
        except TimeoutError as slow:
            raise AssertionError(f"{slow}: {worst}") from None
        finally:
            stop.set()
            await asyncio.gather(task, return_exceptions=True)
        print(f"follow-me, worst over {worst['samples']} positions: {worst}")
        # THEN it kept 6 m behind the target, 10 m above home, facing it, in FOLLOW_ME throughout
        assert worst["samples"] > 0.8 * 50 * JUDGED_S  # LOCAL_POSITION_NED at 50 Hz of vehicle time
        assert worst["distance_m"] < DISTANCE_TOLERANCE_M, worst
        assert worst["bearing_deg"] < BEARING_TOLERANCE_DEG, worst
        assert worst["height_m"] < HEIGHT_TOLERANCE_M, worst
        heading = (await first(d.telemetry.subscribe_heading(), lambda h: True, 3.0, "heading")).heading_deg
        assert abs(math.remainder(heading - 90.0, 360.0)) < 10.0  # east, at the target ahead
        assert await asyncio.wait_for(d.telemetry.flight_mode(), 3.0) == FlightMode.FOLLOW_ME
        # WHEN stopped THEN MAVSDK switches to Hold, the plugin inactive
        await asyncio.wait_for(follow.stop(), 5.0)
        await d.wait_mode(FlightMode.HOLD, 5.0, "HOLD after follow-me")
        assert not await follow.is_active()

    with link_to(vehicle, vehicle.gcs_url) as clock:  # the vehicle's clock and positions, beside MAVSDK
        clock.wait_for("LOCAL_POSITION_NED", timeout_s=15.0, include_latest=True)
        fly(vehicle, body, 200.0)


def follow_target_message(east_m: float, north_m: float, alt_amsl_m: float | None = None,
                          lat_e7: int | None = None) -> mavlink.MAVLink_follow_target_message:
    """FOLLOW_TARGET at local ENU (east, north), position only, as a phone's app would send it."""
    p = FRAME.geodetic_from_enu((east_m, north_m, 0.0))
    nan3 = [math.nan] * 3
    return mavlink.MAVLink_follow_target_message(
        0, 1, round(p.lat_deg * 1e7) if lat_e7 is None else lat_e7, round(p.lon_deg * 1e7),
        p.alt_amsl_m if alt_amsl_m is None else alt_amsl_m, nan3, nan3, [1.0, math.nan, math.nan, math.nan], nan3,
        nan3, 0)


def test_follow_target_lost_holds_and_bad_follow_target_is_refused_with_a_statustext(emulator):
    with link_to(emulator) as link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, timeout_s=15.0,
                      include_latest=True)
        # GIVEN disarmed WHEN AUTO.FOLLOW_TARGET is asked for THEN TEMPORARILY_REJECTED with the reason
        assert link.set_px4_mode(4, 8) is MavResult.TEMPORARILY_REJECTED
        link.wait_statustext("not armed")
        # GIVEN hovering in follow-me with a target 10 m north, sent at 5 Hz for 4 s of vehicle time
        assert link.arm() is MavResult.ACCEPTED
        assert link.takeoff() is MavResult.ACCEPTED
        link.wait_mode((4, 3), timeout_s=20.0)
        assert link.set_px4_mode(4, 8) is MavResult.ACCEPTED
        link.wait_mode((4, 8))
        seen = len(link.statustexts())
        for _ in range(20):
            link.send(follow_target_message(0.0, 10.0))
            wait_vehicle_time(link, SEND_PERIOD_S)  # the sender's own pace (a phone's GPS), on the vehicle's clock
        link.wait_statustext("target found", after=seen)
        # WHEN bad samples arrive (NaN altitude, latitude 91 deg) THEN each is refused, said, and not used
        link.send(follow_target_message(50.0, 50.0, alt_amsl_m=math.nan))
        link.wait_statustext("FOLLOW_TARGET ignored: latitude, longitude and altitude must be finite", after=seen)
        link.send(follow_target_message(50.0, 50.0, lat_e7=910_000_000))
        link.wait_statustext("FOLLOW_TARGET ignored: latitude must be in", after=seen)
        # WHEN the samples stop THEN after 3 s of vehicle time the target is lost (said once), still FOLLOW_TARGET
        link.wait_statustext("target lost", timeout_s=10.0, after=seen)
        assert link.mode() == (4, 8)
        # AND the vehicle holds where it was following: 8 m (FLW_TGT_DST) from the last good target, not
        # towards the bad ones, and still there 5 s of vehicle time later
        wait_until(link, lambda: (m := link.latest("LOCAL_POSITION_NED")) is not None and abs(m.vx) + abs(m.vy) < 0.1,
                   20.0, "the vehicle at rest")
        held = link.latest("LOCAL_POSITION_NED")
        assert math.hypot(held.x - 10.0, held.y) == pytest.approx(8.0, abs=0.5)
        wait_vehicle_time(link, 5.0)
        later = link.latest("LOCAL_POSITION_NED")
        assert math.hypot(later.x - held.x, later.y - held.y) < 0.2 and link.mode() == (4, 8)
