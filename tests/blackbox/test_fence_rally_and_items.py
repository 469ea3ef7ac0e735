"""Geofence, rally points, the mission items PX4 accepts, RTL parameters and the legacy mission form, black box.

Real clients only: MAVSDK 4.1 (Geofence, MissionRaw rally points, Mission with gimbal and camera
actions, Action's return altitude), a pymavlink script that speaks only the legacy MISSION_REQUEST /
MISSION_ITEM form, and the package's client for flights and bad input. Each flight gets a fresh emulator
in lockstep as fast as possible; the ground tests share one per client.
"""

from __future__ import annotations

import math
import time

import pytest
from mavlink_helpers import Session, link_to, session_with_home, stop_after_last_use, wait_position_ned, wait_until
from mavsdk.asyncio.plugins.action import ActionError
from mavsdk.asyncio.plugins.geofence import Circle, FenceType, GeofenceAsync, GeofenceData, Point, Polygon
from mavsdk.asyncio.plugins.mission import MissionItem, MissionPlan
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from pymavlink import mavutil
from test_mavlink_mavsdk import first, waypoint, with_drone, with_home

from gcs_tools.client import (
    PX4_LAND,
    PX4_LOITER,
    PX4_RTL,
    MavLandedState,
    MavResult,
    MissionError,
    MissionResult,
    MissionType,
    PlanItem,
    mavlink,
)
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

FRAME = LocalFrame(DEFAULT_ORIGIN)
pytestmark = pytest.mark.timeout(90)


def geo(east_m: float, north_m: float):
    return FRAME.geodetic_from_enu((east_m, north_m, 0.0))


def circle_item(east_m: float, north_m: float, radius_m: float, inclusion: bool = True) -> PlanItem:
    p = geo(east_m, north_m)
    command = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if inclusion else mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    return PlanItem(command, mavlink.MAV_FRAME_GLOBAL_INT, p1=radius_m, x=p.lat_deg, y=p.lon_deg)


def polygon_items(corners_enu_m, inclusion: bool = True, count: int | None = None) -> list[PlanItem]:
    command = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if inclusion
               else mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
    n = len(corners_enu_m) if count is None else count
    return [PlanItem(command, mavlink.MAV_FRAME_GLOBAL_INT, p1=float(n), x=geo(e, nn).lat_deg, y=geo(e, nn).lon_deg)
            for e, nn in corners_enu_m]


def rally_item(east_m: float, north_m: float, alt_m: float = 10.0) -> PlanItem:
    p = geo(east_m, north_m)
    return PlanItem(mavlink.MAV_CMD_NAV_RALLY_POINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=p.lat_deg,
                    y=p.lon_deg, z=alt_m)


def waypoint_item(east_m: float, north_m: float, up_m: float) -> PlanItem:
    p = geo(east_m, north_m)
    return PlanItem.waypoint(p.lat_deg, p.lon_deg, up_m)


SQUARE = ((-40.0, -40.0), (40.0, -40.0), (40.0, 40.0), (-40.0, 40.0))


# ---- ground: the package's client ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ground(module_emulator_factory, request) -> Session:
    """Lockstep as fast as it goes; ended after its last test (the module's flights need the cores)."""
    with session_with_home(module_emulator_factory(start="0,0,0")) as session:
        stop_after_last_use(request, session.vehicle.stop)
        yield session


@pytest.fixture
def flight(emulator_factory) -> Session:
    """A fresh emulator (lockstep, as fast as possible) at the origin and a link to it."""
    with session_with_home(emulator_factory(start="0,0,0")) as session:
        yield session


def test_capabilities_announce_fence_and_rally(ground: Session) -> None:
    version = ground.link.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY


def test_fence_and_rally_round_trip_and_are_kept_apart_from_the_mission(ground: Session) -> None:
    link = ground.link
    # GIVEN a mission, a fence (inclusion square, exclusion circle) and two rally points uploaded
    mission = [waypoint_item(0.0, 0.0, 5.0), waypoint_item(10.0, 0.0, 5.0)]
    fence = polygon_items(SQUARE) + [circle_item(20.0, 20.0, 5.0, inclusion=False)]
    rally = [rally_item(30.0, 0.0), rally_item(-30.0, 10.0)]
    link.upload_mission(mission)
    link.upload_mission(fence, MissionType.FENCE)
    link.upload_mission(rally, MissionType.RALLY)
    # THEN each type downloads as sent, the mission untouched by the others
    for sent, mission_type in ((mission, MissionType.MISSION), (fence, MissionType.FENCE), (rally, MissionType.RALLY)):
        got = link.download_mission(mission_type)
        assert len(got) == len(sent)
        for g, s in zip(got, sent):
            assert g.same_as(s.quantized()), f"type {mission_type}: sent {s}, got {g}"
    # AND clearing the fence leaves the rally points and the mission
    link.clear_mission(MissionType.FENCE)
    assert link.download_mission(MissionType.FENCE) == []
    assert len(link.download_mission(MissionType.RALLY)) == 2 and len(link.download_mission()) == 2
    link.clear_mission(MissionType.RALLY)
    link.clear_mission()


BAD_UPLOADS = [
    # (what, mission type, items, MAV_MISSION_RESULT, words of the STATUSTEXT)
    ("a polygon of 2 vertices", MissionType.FENCE, polygon_items(SQUARE[:2]), MissionResult.ERROR, "3+ vertices"),
    ("vertex counts that disagree", MissionType.FENCE, polygon_items(SQUARE[:3], count=4) + [circle_item(0, 0, 5)],
     MissionResult.ERROR, "does not close"),
    ("a NaN latitude", MissionType.FENCE, [PlanItem(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                                                    mavlink.MAV_FRAME_GLOBAL, p1=10.0, x=math.nan, y=8.5)],
     MissionResult.INVALID_PARAM5_X, "latitude"),
    ("a longitude out of range", MissionType.RALLY, [PlanItem(mavlink.MAV_CMD_NAV_RALLY_POINT, mavlink.MAV_FRAME_GLOBAL,
                                                              x=47.4, y=190.0, z=10.0)],
     MissionResult.INVALID_PARAM6_Y, "longitude"),
    ("a waypoint in a fence", MissionType.FENCE, [waypoint_item(0.0, 0.0, 5.0)], MissionResult.UNSUPPORTED,
     "not a fence item"),
    ("a fence item in a mission", MissionType.MISSION, [waypoint_item(0.0, 0.0, 5.0), circle_item(0, 0, 5)],
     MissionResult.ERROR, "fence/rally item"),
    ("a jump to a missing item", MissionType.MISSION,
     [waypoint_item(0.0, 0.0, 5.0), PlanItem(mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_FRAME_MISSION, p1=9.0, p2=1.0)],
     MissionResult.INVALID_PARAM1, "jump to a missing item 9"),
    ("a zero radius", MissionType.FENCE, [circle_item(0, 0, 0.0)], MissionResult.INVALID_PARAM1, "radius"),
]


@pytest.mark.parametrize(("what", "mission_type", "items", "result", "words"), BAD_UPLOADS,
                         ids=[b[0] for b in BAD_UPLOADS])
def test_bad_input_is_refused_with_the_result_code_and_a_statustext_nothing_stored_half(
        ground: Session, what, mission_type, items, result, words) -> None:
    link = ground.link
    # GIVEN something good stored of that type
    good = {MissionType.FENCE: polygon_items(SQUARE), MissionType.RALLY: [rally_item(5.0, 5.0)],
            MissionType.MISSION: [waypoint_item(0.0, 0.0, 4.0)]}[mission_type]
    link.upload_mission(good, mission_type)
    # WHEN the bad upload is sent (legacy float items where the INT form cannot carry a NaN)
    form = "float" if any(not math.isfinite(i.x) for i in items) else "auto"
    with pytest.raises(MissionError) as refused:
        link.upload_mission(items, mission_type, item_form=form)
    # THEN MISSION_ACK carries PX4's result, a STATUSTEXT says why, and the good one is still what is stored
    assert refused.value.result == result, str(refused.value)
    assert words in str(refused.value)
    stored = link.download_mission(mission_type)
    assert len(stored) == len(good) and all(g.same_as(s.quantized()) for g, s in zip(stored, good))
    link.clear_mission(mission_type)


def test_gf_action_terminate_is_offered_and_rtl_parameters_have_px4_sitl_values(ground: Session) -> None:
    link = ground.link
    assert link.param_get("GF_ACTION").value == 2.0  # PX4's default, hold
    # terminate is offered (it terminates only with CBRK_FLIGHTTERM 0, else lands: test_modes); 6 is no value
    assert link.param_set("GF_ACTION", 4).accepted
    assert link.param_set("GF_ACTION", 2).accepted
    assert not link.param_set("GF_ACTION", 6).accepted
    assert link.param_get("RTL_RETURN_ALT").value == 30.0
    assert link.param_get("RTL_DESCEND_ALT").value == 5.0
    assert link.param_get("RTL_LAND_DELAY").value == 5.0
    assert not link.param_set("RTL_TYPE", 2).accepted  # a mission-path return: not offered


def test_a_mission_outside_the_fence_is_stored_but_not_started_as_px4(ground: Session) -> None:
    link = ground.link
    link.upload_mission([circle_item(0.0, 0.0, 20.0)], MissionType.FENCE)
    texts_from = len(link.statustexts())
    link.upload_mission([waypoint_item(0.0, 0.0, 5.0), waypoint_item(30.0, 0.0, 5.0)])
    assert "Geofence violation for waypoint 1" in link.wait_statustext("Geofence", 2.0, after=texts_from).text
    assert link.arm() == MavResult.ACCEPTED
    texts_from = len(link.statustexts())
    assert link.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == MavResult.DENIED
    assert "waypoint 1" in link.wait_statustext("Mission denied", 2.0, after=texts_from).text
    link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    link.clear_mission(MissionType.FENCE)
    link.clear_mission()


def test_arming_inside_an_exclusion_area_is_refused_as_px4s_geofence_check(ground: Session) -> None:
    link = ground.link
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    # GIVEN a vehicle on the ground inside an exclusion circle, GF_ACTION hold (PX4's default)
    link.upload_mission([circle_item(0.0, 0.0, 5.0, inclusion=False)], MissionType.FENCE)
    try:
        # THEN SYS_STATUS's pre-arm bit clears (the same check that refuses arming)
        link.wait_for("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & prearm, 5.0,
                      what="the pre-arm bit cleared")
        # WHEN asked to arm THEN refused for now, in PX4's words, and it stays disarmed
        texts_from = len(link.statustexts())
        assert link.arm() == MavResult.TEMPORARILY_REJECTED
        link.wait_statustext("Geofence: approaching or outside geofence", 2.0, after=texts_from)
        link.wait_statustext("Arming denied: Resolve system health failures first", 2.0, after=texts_from)
        assert not link.is_armed()
        # WHEN GF_ACTION is none THEN PX4 does not check the fence: armable, and it arms
        assert link.param_set("GF_ACTION", 0).accepted
        link.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm, 5.0, what="armable")
        assert link.arm() == MavResult.ACCEPTED
        assert link.disarm() == MavResult.ACCEPTED
    finally:
        assert link.param_set("GF_ACTION", 2).accepted
        link.clear_mission(MissionType.FENCE)
    link.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm, 5.0, what="armable again")


def test_a_reposition_outside_the_fence_is_refused_as_px4(ground: Session) -> None:
    link = ground.link
    link.upload_mission([circle_item(0.0, 0.0, 10.0)], MissionType.FENCE)
    try:
        texts_from = len(link.statustexts())
        target = geo(50.0, 0.0)
        assert link.reposition(target.lat_deg, target.lon_deg, 4.0) == MavResult.DENIED
        link.wait_statustext("Reposition is outside geofence", 2.0, after=texts_from)
    finally:
        link.clear_mission(MissionType.FENCE)


# ---- the legacy form: a pymavlink script that knows only MISSION_REQUEST / MISSION_ITEM ------------------------


def test_a_float_only_pymavlink_script_uploads_and_downloads_in_the_legacy_form(emulator_factory) -> None:
    vehicle = emulator_factory(start="0,0,0")
    # the script is the only client on the port
    script = mavutil.mavlink_connection(vehicle.mavlink_url, source_system=255, source_component=190)
    try:
        script.wait_heartbeat(timeout=10)
        target = (script.target_system, script.target_component)
        points = [(0.0, 0.0, 5.0), (10.0, 0.0, 5.0), (10.0, 10.0, 8.0)]
        # WHEN it uploads as the old tutorials do: COUNT, then answers each MISSION_REQUEST with a MISSION_ITEM
        script.mav.mission_count_send(*target, len(points))
        seqs = []
        ack = None
        deadline = time.monotonic() + 10.0
        while ack is None and time.monotonic() < deadline:
            m = script.recv_match(type=["MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=1.0)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                ack = m
                break
            seqs.append(m.seq)
            e, n, u = points[m.seq]
            p = geo(e, n)
            script.mav.mission_item_send(*target, m.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                         0, 0, 0, math.nan, p.lat_deg, p.lon_deg, u)
        # THEN it is asked in its form and the upload is accepted
        assert ack is not None and ack.type == MissionResult.ACCEPTED, f"upload: requests {seqs}, ack {ack}"
        assert seqs[-1] == len(points) - 1 and sorted(set(seqs)) == list(range(len(points)))
        # AND a download with MISSION_REQUEST is answered with MISSION_ITEMs, in degrees
        script.mav.mission_request_list_send(*target)
        count = script.recv_match(type="MISSION_COUNT", blocking=True, timeout=5.0)
        assert count is not None and count.count == len(points)
        for seq, (e, n, u) in enumerate(points):
            script.mav.mission_request_send(*target, seq)
            item = script.recv_match(type=["MISSION_ITEM", "MISSION_ITEM_INT"], blocking=True, timeout=5.0)
            assert item is not None and item.get_type() == "MISSION_ITEM" and item.seq == seq
            p = geo(e, n)
            assert (item.x, item.y, item.z) == pytest.approx((p.lat_deg, p.lon_deg, u), abs=1e-5)
        script.mav.mission_ack_send(*target, MissionResult.ACCEPTED)
    finally:
        script.close()


# ---- MAVSDK: Geofence, MissionRaw rally points, a mission with gimbal and camera items ----------------------


@pytest.fixture(scope="module")
def mavsdk_ground(module_emulator_factory, request):
    vehicle = with_home(module_emulator_factory(start="0,0,0"))
    stop_after_last_use(request, vehicle.stop)  # as ground's
    return vehicle


def test_mavsdk_geofence_upload_download_clear(mavsdk_ground: Session) -> None:
    square = Polygon([Point(geo(e, n).lat_deg, geo(e, n).lon_deg) for e, n in SQUARE], FenceType.INCLUSION)
    hole = Circle(Point(geo(10.0, 10.0).lat_deg, geo(10.0, 10.0).lon_deg), 5.0, FenceType.EXCLUSION)

    async def body(d):
        fence = GeofenceAsync(d.system)
        try:
            await fence.upload_geofence(GeofenceData([square], [hole]))
            got = await fence.download_geofence()
            assert len(got.polygons) == 1 and len(got.circles) == 1
            assert got.polygons[0].fence_type == FenceType.INCLUSION and got.circles[0].fence_type == FenceType.EXCLUSION
            lat, lon = got.polygons[0].points[2].latitude_deg, got.polygons[0].points[2].longitude_deg
            assert (lat, lon) == pytest.approx((geo(40.0, 40.0).lat_deg, geo(40.0, 40.0).lon_deg), abs=1e-6)
            assert got.circles[0].radius == pytest.approx(5.0)
            await fence.clear_geofence()
            cleared = await fence.download_geofence()
            assert not cleared.polygons and not cleared.circles
        finally:
            fence.destroy()

    with_drone(mavsdk_ground, body)


def test_mavsdk_is_armable_follows_the_geofence_check(mavsdk_ground: Session) -> None:
    outside = Polygon([Point(geo(e, n).lat_deg, geo(e, n).lon_deg) for e, n in ((20, 20), (40, 20), (40, 40))],
                      FenceType.INCLUSION)

    async def body(d):
        fence = GeofenceAsync(d.system)
        try:
            # GIVEN an inclusion fence that leaves the vehicle out THEN MAVSDK says it is not armable
            await fence.upload_geofence(GeofenceData([outside], []))
            await first(d.telemetry.subscribe_health(), lambda h: not h.is_armable, 5.0, "not armable")
            with pytest.raises(ActionError):  # WHEN it arms anyway THEN refused
                await d.action.arm()
            # WHEN the fence is cleared THEN armable again, and it arms
            await fence.clear_geofence()
            await first(d.telemetry.subscribe_health(), lambda h: h.is_armable, 5.0, "armable")
            await d.action.arm()
            await d.action.disarm()
        finally:
            fence.destroy()

    with_drone(mavsdk_ground, body)


def test_mavsdk_mission_raw_rally_points_and_return_altitude(mavsdk_ground: Session) -> None:
    def raw(seq: int, east_m: float, north_m: float) -> RawItem:
        p = geo(east_m, north_m)
        return RawItem(seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_RALLY_POINT, 0, 1,
                       0.0, 0.0, 0.0, 0.0, round(p.lat_deg * 1e7), round(p.lon_deg * 1e7), 10.0, MissionType.RALLY)

    async def body(d):
        await d.mission_raw.upload_rally_points([raw(0, 30.0, 0.0), raw(1, -20.0, 15.0)])
        got = await d.mission_raw.download_rallypoints()
        assert [(i.command, i.x, i.y) for i in got] == [(mavlink.MAV_CMD_NAV_RALLY_POINT, r.x, r.y)
                                                        for r in (raw(0, 30.0, 0.0), raw(1, -20.0, 15.0))]
        # the MAVSDK take-off example reads the return altitude (RTL_RETURN_ALT) and stops when it is unknown
        assert await d.action.get_return_to_launch_altitude() == pytest.approx(30.0)

    with_drone(mavsdk_ground, body)


def test_mavsdk_mission_with_gimbal_and_camera_items_is_flown_to_its_end(emulator_factory) -> None:
    vehicle = emulator_factory(start="0,0,0")
    with link_to(vehicle) as link:
        link.wait_for("HOME_POSITION", timeout_s=10.0, include_latest=True)
        assert link.param_set("MIS_DURATION", 0.0).accepted
    # MAVSDK is the only ground station on the API port from now on
    items = [waypoint((0.0, 0.0, 4.0)), waypoint((6.0, 0.0, 4.0)), waypoint((6.0, 6.0, 4.0))]
    items[0].gimbal_pitch_deg, items[0].gimbal_yaw_deg = -45.0, 30.0
    items[1].camera_action = MissionItem.CameraAction.TAKE_PHOTO
    items[1].gimbal_pitch_deg = -90.0
    items[2].camera_action = MissionItem.CameraAction.START_VIDEO

    async def body(d):
        await d.mission.upload_mission(MissionPlan(items))  # was refused whole: a gimbal item
        await first(d.telemetry.subscribe_health_all_ok(), lambda ok: True, 5.0, "health")
        await d.action.arm()
        await d.mission.start_mission()
        await first(d.mission.subscribe_mission_progress(), lambda p: p.current == p.total, 40.0,
                    "mission progress to its end")
        assert await d.mission.is_mission_finished()

    with_drone(vehicle, body, bound_s=60.0)


# ---- flights: breaches with each GF_ACTION, RTL to the nearest rally point ---------------------------------


def takeoff_and_fly_out(session: Session, action: int, **params: float) -> None:
    """Armed, a mission from home east to (30, 0, 4) started, the inclusion circle of 12 m around home uploaded
    once in the air: the mission crosses the fence at 12 m east."""
    link = session.link
    for name, value in {"GF_ACTION": action, "MIS_DURATION": 0.0, "MPC_XY_CRUISE": 4.0, **params}.items():
        assert link.param_set(name, value).accepted, name
    link.upload_mission([waypoint_item(0.0, 0.0, 4.0), waypoint_item(30.0, 0.0, 4.0)])
    assert link.arm() == MavResult.ACCEPTED
    assert link.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == MavResult.ACCEPTED
    wait_position_ned(link, (None, None, -3.5), 0.6, timeout_s=20.0)
    link.upload_mission([circle_item(0.0, 0.0, 12.0)], MissionType.FENCE)


def east_m(link) -> float:
    return link.wait_for("LOCAL_POSITION_NED", timeout_s=2.0).y


@pytest.mark.parametrize(("action", "mode"), [(2, PX4_LOITER), (3, PX4_RTL), (5, PX4_LAND)],
                         ids=["hold", "return", "land"])
def test_a_fence_breach_takes_gf_action(flight: Session, action, mode) -> None:
    link = flight.link
    texts_from = len(link.statustexts())
    takeoff_and_fly_out(flight, action, RTL_RETURN_ALT=5.0, RTL_DESCEND_ALT=3.0, RTL_LAND_DELAY=0.0)
    # WHEN the mission carries it across the fence THEN the breach is said and GF_ACTION's mode taken
    text = link.wait_statustext("Geofence breached", 30.0, after=texts_from)
    assert "outside the inclusion fence" in text.text
    link.wait_mode(mode, 3.0)
    breached_east = east_m(link)
    assert 11.5 < breached_east < 14.0, breached_east
    if action == 2:  # hold: it stops near where it left the fence
        wait_until(link, lambda: abs(link.latest("LOCAL_POSITION_NED").vy) < 0.1, 20.0, "stopped")
        assert east_m(link) < 17.0
    elif action == 3:  # return: home, and lands there
        link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=40.0)
        wait_position_ned(link, (0.0, 0.0, None), 1.0, timeout_s=5.0)
    else:  # land: where it was
        link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=40.0)
        assert 11.0 < east_m(link) < 18.0


@pytest.mark.parametrize("action", [1, 0], ids=["warning", "none"])
def test_a_fence_warning_only_warns_and_none_does_nothing(flight: Session, action) -> None:
    link = flight.link
    texts_from = len(link.statustexts())
    takeoff_and_fly_out(flight, action)
    if action == 1:
        assert "GF_ACTION warning" in link.wait_statustext("Geofence breached", 30.0, after=texts_from).text
    # THEN the mission goes on to its end beyond the fence, with no failsafe (and GF_ACTION 0: not a word)
    wait_position_ned(link, (0.0, 30.0, -4.0), 1.0, timeout_s=30.0)
    texts = [t.text for t in link.statustexts()[texts_from:]]
    assert not any("Failsafe: geofence" in t for t in texts)
    assert action == 1 or not any("Geofence breached" in t for t in texts), texts


def test_rtl_returns_to_the_nearest_rally_point(flight: Session) -> None:
    link = flight.link
    for name, value in {"RTL_RETURN_ALT": 6.0, "RTL_DESCEND_ALT": 3.0, "RTL_LAND_DELAY": 1.0}.items():
        assert link.param_set(name, value).accepted
    # GIVEN rally points at (25, 5) and (-30, 0); the vehicle flown to (20, 0)
    link.upload_mission([rally_item(25.0, 5.0), rally_item(-30.0, 0.0)], MissionType.RALLY)
    assert link.arm() == MavResult.ACCEPTED and link.takeoff() == MavResult.ACCEPTED
    wait_position_ned(link, (None, None, -2.5), 0.3, timeout_s=15.0)
    target = geo(20.0, 0.0)
    assert link.reposition(target.lat_deg, target.lon_deg, 4.0) == MavResult.ACCEPTED
    wait_position_ned(link, (0.0, 20.0, -4.0), 0.6, timeout_s=20.0)
    # WHEN it returns THEN it lands at the nearer rally point (25, 5), not at home
    assert link.rtl() == MavResult.ACCEPTED
    link.wait_mode(PX4_RTL, 2.0)
    link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=40.0)
    wait_position_ned(link, (5.0, 25.0, None), 1.0, timeout_s=5.0)
