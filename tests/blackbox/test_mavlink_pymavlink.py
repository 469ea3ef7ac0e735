"""The autopilot's MAVLink edge, black box: what a ground station sees on the wire (pymavlink).

One emulator (``module_emulator_factory``) is shared by the ground tests (wire, streams, parameters,
the mission protocol: each test sets up what it needs and restores what it changes); it runs in
lockstep paced at real time, so stream rates (scheduled on vehicle time) can be measured at their
nominal values in wall time too. Every flight gets a fresh emulator (``emulator_factory``)
in lockstep as fast as possible.
"""

from __future__ import annotations

import importlib.metadata
import math
import re
import struct
import subprocess
from pathlib import Path

import pytest
from mavlink_helpers import (
    Session,
    collect,
    link_to,
    rate_hz,
    session_with_home,
    wait_position_ned,
    wait_until,
    wait_vehicle_time,
)

import fcu
from fcu.core.parameters import ParameterTable, ParamType
from gcs_tools.client import (
    PX4_LAND,
    PX4_LOITER,
    PX4_MISSION,
    PX4_POSCTL,
    PX4_RTL,
    PX4_TAKEOFF,
    CommandRejectedError,
    MavLandedState,
    MavResult,
    MissionError,
    MissionResult,
    MissionType,
    PlanItem,
    Px4Mode,
    connect,
    mavlink,
    paper_mission_items,
)
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

GROUND_START_ENU = (2.0, 3.0, 0.0)
GROUND_START_YAW_DEG = 30.0  # ENU, counter-clockwise from east: NED heading 60 deg
STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
           "HOME_POSITION", "SYS_STATUS", "EXTENDED_SYS_STATE", "MISSION_CURRENT", "POSITION_TARGET_LOCAL_NED")
FRAME = LocalFrame(DEFAULT_ORIGIN)


@pytest.fixture(scope="module")
def ground(module_emulator_factory) -> Session:
    start = ",".join(f"{v:g}" for v in (*GROUND_START_ENU, GROUND_START_YAW_DEG))
    vehicle = module_emulator_factory(speed=1.0, start=start, gcs_link=True)
    with link_to(vehicle) as link:
        link.wait_for("LOCAL_POSITION_NED", timeout_s=10.0)
        wait_vehicle_time(link, 1.0)  # past the start-up
        yield Session(vehicle, link)


def local_items(points_enu_m: list[tuple[float, float, float]], home_enu_m=(0.0, 0.0, 0.0)) -> list[PlanItem]:
    """NAV_WAYPOINTs (GLOBAL_RELATIVE_ALT_INT) through ENU points [m] around the default origin."""
    items = []
    for e, n, u in points_enu_m:
        p = FRAME.geodetic_from_enu((e, n, u))
        items.append(PlanItem.waypoint(p.lat_deg, p.lon_deg, u - home_enu_m[2]))
    return items


def assert_same_items(got: list[PlanItem], sent: list[PlanItem], int_form: bool = True) -> None:
    assert len(got) == len(sent)
    for i, (g, s) in enumerate(zip(got, sent)):
        assert g.same_as(s.quantized(int_form)), f"item {i}: sent {s}, got back {g}"


# ---- wire: heartbeat, version, streams -----------------------------------------------------------------


def test_heartbeat_fields_and_rate(ground: Session) -> None:
    link = ground.link
    beats = collect(link, "HEARTBEAT", vehicle_window_s=4.5)
    assert len(beats) >= 3
    hb = beats[-1].msg
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (ground.system_id, 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # starts disarmed
    assert hb.system_status == mavlink.MAV_STATE_STANDBY  # on the ground
    assert hb.mavlink_version == 3
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
    assert Px4Mode.from_custom_mode(hb.custom_mode).main != 0
    assert 0.8 <= rate_hz(beats) <= 1.25  # 1 Hz of vehicle time
    assert 0.8 <= rate_hz(beats, "wall") <= 1.25  # and of wall time (paced at real time)


def test_frames_carry_consecutive_sequence_numbers(ground: Session) -> None:
    """Every frame takes the next sequence number (mod 256), so a ground station's loss figure is real: over
    4 s of streams on loopback pymavlink counts hundreds of frames and no gap."""
    received, lost = ground.link.sequence_counts()
    collect(ground.link, "HEARTBEAT", vehicle_window_s=4.0)
    received_after, lost_after = ground.link.sequence_counts()
    assert received_after - received > 300  # well past one wrap of the 8-bit counter
    assert lost_after == lost


def test_autopilot_version_capabilities(ground: Session) -> None:
    version = ground.link.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    caps = version.capabilities
    for bit in ("MISSION_INT", "COMMAND_INT", "MAVLINK2", "PARAM_FLOAT", "FTP", "MISSION_FENCE", "MISSION_RALLY"):
        assert caps & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{bit}"), f"{bit} not announced"
    encodings = caps & (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    assert encodings and encodings & (encodings - 1) == 0, "exactly one parameter encoding announced"


def test_autopilot_version_names_the_release_and_the_commit(ground: Session) -> None:
    # GIVEN the autopilot runs from this checkout (the package the test imports, as the emulator does)
    checkout = Path(fcu.__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(checkout), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    release = re.fullmatch(r"(\d+)\.(\d+)\.(\d+)", importlib.metadata.version("quadsitl"))
    assert release, "this test knows plain releases only: extend it for pre-releases"
    # WHEN a ground station asks for AUTOPILOT_VERSION
    version = ground.link.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    # THEN flight_sw_version is the package's version packed as PX4 packs it (major.minor.patch.type, type 255
    # for a release), and so is middleware_sw_version (PX4 sends the same)
    packed = (int(release[1]) << 24) | (int(release[2]) << 16) | (int(release[3]) << 8) | 255
    assert (version.flight_sw_version, version.middleware_sw_version) == (packed, packed)
    # AND the custom versions carry the commit as PX4 fills them: the first 16 hex digits as a uint64, its top
    # five bytes copied little-endian into bytes 3..7 (the first ten digits, reversed), bytes 0..2 zero
    expected = list(int(head[:16], 16).to_bytes(8, "little"))
    expected[:3] = [0, 0, 0]
    assert list(version.flight_custom_version) == expected, head
    assert list(version.middleware_custom_version) == expected, head
    assert bytes(version.flight_custom_version)[3:][::-1].hex() == head[:10]


def test_request_message_answers_exactly_once(ground: Session) -> None:
    link = ground.link
    with link.subscribe("AUTOPILOT_VERSION") as versions, link.subscribe("COMMAND_ACK") as acks:
        link.send(mavlink.MAVLink_command_long_message(ground.system_id, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                       mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        ack = acks.get(2.0, "COMMAND_ACK for REQUEST_MESSAGE")
        assert (ack.command, ack.result) == (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_ACCEPTED)
        versions.get(2.0, "AUTOPILOT_VERSION")
        wait_vehicle_time(link, 2.0)
        assert versions.drain() == []  # once, not a stream


def test_every_stream_arrives_with_the_start_state(ground: Session) -> None:
    link = ground.link
    for kind in STREAMS:
        link.wait_for(kind, timeout_s=5.0, include_latest=True)
    wait_until(link, lambda: link.latest("SERVO_OUTPUT_RAW") or link.latest("ACTUATOR_OUTPUT_STATUS"), 5.0,
               "SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS")
    e, n, u = GROUND_START_ENU
    start = FRAME.geodetic_from_enu(GROUND_START_ENU)
    heading_deg = 90.0 - GROUND_START_YAW_DEG
    # local position: NED of the start point from the local origin
    lp = link.latest("LOCAL_POSITION_NED")
    assert lp.x == pytest.approx(n, abs=0.1) and lp.y == pytest.approx(e, abs=0.1) and lp.z == pytest.approx(-u, abs=0.1)
    att = link.latest("ATTITUDE")
    assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05
    assert math.degrees(att.yaw) == pytest.approx(heading_deg, abs=1.0)
    gp = link.latest("GLOBAL_POSITION_INT")
    assert gp.lat / 1e7 == pytest.approx(start.lat_deg, abs=2e-6) and gp.lon / 1e7 == pytest.approx(start.lon_deg, abs=2e-6)
    assert gp.alt / 1000.0 == pytest.approx(start.alt_amsl_m, abs=0.2)
    assert gp.relative_alt / 1000.0 == pytest.approx(0.0, abs=0.2)
    assert gp.hdg / 100.0 == pytest.approx(heading_deg, abs=1.0)
    gps = link.latest("GPS_RAW_INT")
    assert gps.fix_type >= 3 and gps.lat != 0
    home = link.latest("HOME_POSITION")  # (set at arming: before that, it need not be the start point)
    home_geo = FRAME.geodetic_from_enu((home.y, home.x, -home.z))  # its local NED point, through the origin
    assert home.latitude / 1e7 == pytest.approx(home_geo.lat_deg, abs=2e-7)
    assert home.longitude / 1e7 == pytest.approx(home_geo.lon_deg, abs=2e-7)
    assert home.altitude / 1000.0 == pytest.approx(home_geo.alt_amsl_m, abs=0.01)
    assert link.latest("EXTENDED_SYS_STATE").landed_state == MavLandedState.ON_GROUND
    q = link.latest("ATTITUDE_QUATERNION")
    assert q.q1**2 + q.q2**2 + q.q3**2 + q.q4**2 == pytest.approx(1.0, abs=1e-3)


def test_default_rate_and_set_message_interval(ground: Session) -> None:
    link = ground.link
    msg_id = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert 40.0 <= rate_hz(collect(link, "LOCAL_POSITION_NED", 1.0), clock="own") <= 60.0  # 50 Hz default
    try:
        assert link.set_message_interval(msg_id, 100_000) == MavResult.ACCEPTED  # 10 Hz
        wait_vehicle_time(link, 0.2)
        assert 8.0 <= rate_hz(collect(link, "LOCAL_POSITION_NED", 1.5), clock="own") <= 12.0
        assert link.set_message_interval(msg_id, -1) == MavResult.ACCEPTED  # off
        wait_vehicle_time(link, 0.2)
        assert collect(link, "LOCAL_POSITION_NED", 0.5) == []
    finally:
        assert link.set_message_interval(msg_id, 0) == MavResult.ACCEPTED  # back to the default
    wait_vehicle_time(link, 0.2)
    assert 40.0 <= rate_hz(collect(link, "LOCAL_POSITION_NED", 1.0), clock="own") <= 60.0


def test_unknown_command_is_unsupported_both_forms(ground: Session) -> None:
    link = ground.link
    assert link.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == MavResult.UNSUPPORTED
    assert link.command(31010, use_int=True) == MavResult.UNSUPPORTED  # MAV_CMD_USER_1... range


def test_command_int_and_long_both_answered(ground: Session) -> None:
    link = ground.link
    msg_id = mavlink.MAVLINK_MSG_ID_HOME_POSITION
    assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id) == MavResult.ACCEPTED
    assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id, use_int=True) == MavResult.ACCEPTED


# ---- parameters --------------------------------------------------------------------------------------


def test_parameter_list_is_complete_and_consistent(ground: Session) -> None:
    params = ground.link.param_list()  # ProtocolError on a count or index inconsistency
    table = ParameterTable.with_gains()
    assert [p.index for p in params] == list(range(len(params)))
    assert all(p.count == len(params) for p in params)
    assert sorted(p.name for p in params) == sorted(table.names)
    wire_types = {ParamType.INT32: mavlink.MAV_PARAM_TYPE_INT32, ParamType.REAL32: mavlink.MAV_PARAM_TYPE_REAL32}
    for p in params:
        spec = table.spec(p.name)
        assert p.param_type == wire_types[spec.type], p.name
        if spec.type is ParamType.INT32:
            assert p.value == float(table.get(p.name)), p.name
    by_name = {p.name: p for p in params}
    assert by_name["MIS_DURATION"].value == pytest.approx(25.0)
    assert by_name["FCU_CONTROLLER"].value == 3.0  # hybrid


def test_int32_parameters_travel_in_the_announced_encoding(ground: Session) -> None:
    link = ground.link
    caps = link.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).capabilities
    raw = link.param_get("FCU_CONTROLLER").raw_value  # hybrid = 3
    if caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
        assert raw == struct.unpack("<f", struct.pack("<i", 3))[0]  # PX4: the int32's bytes
    else:
        assert raw == 3.0  # ArduPilot: the number cast to float


def test_param_set_and_read_back(ground: Session) -> None:
    link = ground.link
    old = link.param_get("MPC_XY_CRUISE").value
    try:
        result = link.param_set("MPC_XY_CRUISE", 7.25)
        assert result.accepted and result.value == 7.25
        assert link.param_get("MPC_XY_CRUISE").value == 7.25
        result = link.param_set("NAV_DLL_ACT", 1)
        assert result.accepted and result.value == 1.0 and result.param_type == mavlink.MAV_PARAM_TYPE_INT32
        assert link.param_get("NAV_DLL_ACT").value == 1.0
    finally:
        link.param_set("MPC_XY_CRUISE", old)
        link.param_set("NAV_DLL_ACT", 0)


def test_param_out_of_range_is_refused_keeping_the_old_value(ground: Session) -> None:
    link = ground.link
    old = link.param_get("MIS_TAKEOFF_ALT").value
    mark = len(link.statustexts())
    result = link.param_set("MIS_TAKEOFF_ALT", 1000.0)
    assert not result.accepted and result.value == old
    assert link.param_get("MIS_TAKEOFF_ALT").value == old
    link.wait_statustext("MIS_TAKEOFF_ALT: must be a number in [0.5, 100]", 2.0, after=mark)  # saying why


def test_param_of_the_wrong_type_is_refused(ground: Session) -> None:
    link = ground.link
    mark = len(link.statustexts())
    result = link.param_set("FCU_CONTROLLER", 1.0, param_type=mavlink.MAV_PARAM_TYPE_REAL32)  # it is INT32
    assert not result.accepted and result.value == 3.0 and result.param_type == mavlink.MAV_PARAM_TYPE_INT32
    link.wait_statustext("FCU_CONTROLLER: wrong type", 2.0, after=mark)
    mark = len(link.statustexts())
    result = link.param_set("FCU_CONTROLLER", 9)  # out of 0..3
    assert not result.accepted and result.value == 3.0
    link.wait_statustext("FCU_CONTROLLER: must be 0 pid, 1 geometric, 2 smc, 3 hybrid, got 9", 2.0, after=mark)
    result = link.param_set("MPC_XY_CRUISE", 5.0, param_type=mavlink.MAV_PARAM_TYPE_INT32)  # it is REAL32
    assert not result.accepted and result.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    assert link.param_get("FCU_CONTROLLER").value == 3.0


# ---- the mission protocol ----------------------------------------------------------------------------


def test_mission_round_trip_int(ground: Session) -> None:
    link = ground.link
    items = paper_mission_items()
    link.upload_mission(items)
    link.wait_for("MISSION_CURRENT", lambda m: m.total == len(items) and m.seq == 0, 2.0, include_latest=True)
    assert_same_items(link.download_mission(), items)


def test_mission_round_trip_legacy_float(ground: Session) -> None:
    link = ground.link
    items = local_items([(0, 0, 5), (10, 0, 5), (10, 10, 8)]) + [PlanItem.return_to_launch()]
    with link.subscribe(("MISSION_REQUEST", "MISSION_REQUEST_INT")) as requests:
        link.upload_mission(items, item_form="float")
        kinds = [s.msg.get_type() for s in requests.drain()]
    # after the first legacy MISSION_ITEM the autopilot asks in the legacy form (as PX4 does)
    assert kinds[1:] == ["MISSION_REQUEST"] * (len(items) - 1)
    got = link.download_mission(use_int=False)
    assert len(got) == len(items)
    for g, s in zip(got, items):
        assert (g.command, g.frame) == (s.command, s.frame)
        assert g.x == pytest.approx(s.x, abs=1e-5) and g.y == pytest.approx(s.y, abs=1e-5)
        assert g.z == pytest.approx(s.z, abs=1e-3)


def test_mission_upload_tolerates_duplicates_and_rerequests(ground: Session) -> None:
    link = ground.link
    items = local_items([(0, 0, 4), (5, 0, 4), (5, 5, 4)])
    sysid = ground.system_id

    def item(seq: int):
        return items[seq].to_message(seq, sysid, 1)

    kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
    with link.subscribe(kinds, lambda m: m.target_system == link.source_system) as sub:
        def expect(seq: int | None, what: str):
            """The next request for ``seq`` (None: the ACK), skipping stale re-requests of earlier items."""
            while True:
                m = sub.get(2.0, what)
                if m.get_type() == "MISSION_ACK":
                    assert seq is None, f"MISSION_ACK {m.type} while waiting for {what}"
                    return m
                assert seq is None or m.seq <= seq, f"asked for item {m.seq} while waiting for {what}"
                if m.seq == seq:
                    return m

        link.send(mavlink.MAVLink_mission_count_message(sysid, 1, len(items), 0))
        expect(0, "request of item 0")
        link.send(item(0))
        link.send(item(0))  # a duplicate is ignored
        expect(1, "request of item 1")
        link.send(item(2))  # out of order: not taken for item 1, which is asked for again
        expect(1, "re-request of item 1")
        link.send(item(1))
        expect(2, "request of item 2")
        expect(2, "re-request of item 2 after a silence (item timeout)")
        link.send(item(2))
        assert expect(None, "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert_same_items(link.download_mission(), items)


def test_mission_with_an_unsupported_command_is_refused_naming_the_item(ground: Session) -> None:
    link = ground.link
    stored = local_items([(0, 0, 3), (3, 0, 3)])
    link.upload_mission(stored)
    bad = local_items([(0, 0, 5), (1, 0, 5)])
    bad.insert(1, PlanItem(mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_FRAME_MISSION, 1, 1500))
    with pytest.raises(MissionError) as info:
        link.upload_mission(bad)
    assert info.value.result_code == MissionResult.UNSUPPORTED
    assert "item 1" in info.value.message
    assert_same_items(link.download_mission(), stored)  # the old mission stays


def test_mission_with_an_unsupported_frame_is_refused(ground: Session) -> None:
    link = ground.link
    bad = local_items([(0, 0, 5), (1, 0, 5), (2, 0, 5)])
    bad[2] = PlanItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_BODY_FRD, z=5.0)
    mark = len(link.statustexts())
    with pytest.raises(MissionError) as info:
        link.upload_mission(bad)
    assert info.value.result_code == MissionResult.UNSUPPORTED_FRAME
    link.wait_statustext(f"item 2: unsupported frame {mavlink.MAV_FRAME_BODY_FRD}", 2.0, after=mark)  # saying why


def test_local_frames_are_accepted(ground: Session) -> None:
    link = ground.link
    items = [PlanItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_LOCAL_NED, x=2.0, y=1.0, z=-4.0),
             PlanItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_LOCAL_ENU, x=1.0, y=2.0, z=4.0),
             PlanItem.change_speed(3.0)]
    link.upload_mission(items)
    assert_same_items(link.download_mission(), items)


@pytest.mark.parametrize("mission_type", [MissionType.FENCE, MissionType.RALLY])
def test_fence_and_rally_uploads_are_stored_apart_from_the_mission(ground: Session, mission_type: MissionType) -> None:
    # (tests/blackbox/test_fence_rally_and_items.py tests them in depth)
    link = ground.link
    p = FRAME.geodetic_from_enu((10.0, 10.0, 0.0))
    command = (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if mission_type == MissionType.FENCE
               else mavlink.MAV_CMD_NAV_RALLY_POINT)
    item = PlanItem(command, mavlink.MAV_FRAME_GLOBAL_INT, 50.0, x=p.lat_deg, y=p.lon_deg)
    link.upload_mission([item], mission_type=mission_type)
    try:
        (got,) = link.download_mission(mission_type)
        assert got.same_as(item.quantized())
    finally:
        link.clear_mission(mission_type)


def test_a_second_gcs_is_denied_while_an_upload_is_in_progress(ground: Session) -> None:
    first = ground.link
    first_items = local_items([(0, 0, 6), (6, 0, 6), (6, 6, 6)])
    first.upload_mission(local_items([(0, 0, 2)]))
    with connect(ground.gcs_url, system_id=ground.system_id, source_system=254, timeout_s=5.0) as second:
        sysid = ground.system_id
        kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        with first.subscribe(kinds, lambda m: m.target_system == first.source_system) as a, \
                second.subscribe("MISSION_ACK", lambda m: m.target_system == second.source_system) as b:
            first.send(mavlink.MAVLink_mission_count_message(sysid, 1, len(first_items), 0))
            assert a.get(2.0).seq == 0  # the first upload is under way
            second.send(mavlink.MAVLink_mission_count_message(sysid, 1, 5, 0))
            assert b.get(2.0, "MISSION_ACK for the second GCS").type == mavlink.MAV_MISSION_DENIED
            first.send(first_items[0].to_message(0, sysid, 1))  # the first goes on undisturbed
            while (m := a.get(2.0)).get_type() != "MISSION_ACK":
                first.send(first_items[m.seq].to_message(m.seq, sysid, 1))
            assert m.type == mavlink.MAV_MISSION_ACCEPTED
        assert_same_items(second.download_mission(), first_items)  # the second's upload never landed


def test_clear_all(ground: Session) -> None:
    link = ground.link
    link.upload_mission(local_items([(0, 0, 3), (3, 3, 3)]))
    link.clear_mission()
    link.wait_for("MISSION_CURRENT", lambda m: m.total == 0, 2.0, include_latest=True)
    assert link.download_mission() == []


def test_set_current_both_ways(ground: Session) -> None:
    link = ground.link
    link.upload_mission(paper_mission_items())
    assert link.set_current(3).seq == 3
    assert link.set_current(5, use_command=True).seq == 5
    streamed = collect(link, "MISSION_CURRENT", 2.0)
    assert streamed and {s.msg.seq for s in streamed} == {5}  # and the stream says so too
    with pytest.raises(CommandRejectedError):
        link.set_current(42, use_command=True)  # beyond the mission


def test_arm_and_disarm_on_the_ground(ground: Session) -> None:
    link = ground.link
    try:
        assert link.arm() == MavResult.ACCEPTED
        link.wait_armed(True, 2.0)
        assert link.disarm() == MavResult.ACCEPTED
        link.wait_armed(False, 2.0)
        assert link.arm(force=True) == MavResult.ACCEPTED
        link.wait_armed(True, 2.0)
        assert link.disarm(force=True) == MavResult.ACCEPTED
        link.wait_armed(False, 2.0)
    finally:
        link.disarm(force=True)


# ---- flights (a fresh emulator each) -------------------------------------------------------------------


@pytest.fixture
def flight(emulator_factory) -> Session:
    with session_with_home(emulator_factory(start="0,0,0")) as session:
        yield session


def home_amsl_m(session: Session) -> float:
    return session.link.latest("HOME_POSITION").altitude / 1000.0


def test_takeoff_hold_land_and_auto_disarm(flight: Session) -> None:
    link = flight.link
    assert link.arm() == MavResult.ACCEPTED
    link.wait_armed(True, 2.0)
    assert link.takeoff(home_amsl_m(flight) + 4.0) == MavResult.ACCEPTED
    link.wait_mode(PX4_TAKEOFF, 2.0)
    link.wait_landed_state(MavLandedState.IN_AIR, MavLandedState.TAKEOFF, timeout_s=5.0)
    wait_position_ned(link, (0.0, 0.0, -4.0), 0.3, timeout_s=10.0)
    link.wait_mode(PX4_LOITER, 5.0)  # takeoff done: hold
    assert link.latest("HEARTBEAT").system_status == mavlink.MAV_STATE_ACTIVE
    mark = len(link.statustexts())
    assert link.disarm() == MavResult.DENIED  # not in the air
    link.wait_statustext("Disarm denied: in air", 2.0, after=mark)  # saying why
    assert link.is_armed()
    mark = len(link.statustexts())
    assert link.land() == MavResult.ACCEPTED
    link.wait_mode(PX4_LAND, 2.0)
    link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=15.0)
    link.wait_armed(False, 5.0)
    # events go out at once, not at the next stream's turn
    landed = link.wait_statustext("landed", 1.0, after=mark)
    disarmed = link.wait_statustext("disarm", 1.0, after=mark)
    assert 1.0 <= disarmed.vehicle_s - landed.vehicle_s <= 3.5  # COM_DISARM_LAND = 2 s
    assert abs(link.latest("LOCAL_POSITION_NED").z) < 0.2
    assert link.latest("HEARTBEAT").system_status == mavlink.MAV_STATE_STANDBY


def test_a_short_mission_flies_to_its_end(flight: Session) -> None:
    link = flight.link
    assert link.param_set("MIS_DURATION", 0.0).accepted  # from the cruise speed, not the paper's 25 s
    p1, p2 = FRAME.geodetic_from_enu((8.0, 0.0, 0.0)), FRAME.geodetic_from_enu((8.0, 8.0, 0.0))
    home = FRAME.geodetic_from_enu((0.0, 0.0, 0.0))
    items = [PlanItem.takeoff(home.lat_deg, home.lon_deg, 4.0), PlanItem.change_speed(4.0),
             PlanItem.waypoint(p1.lat_deg, p1.lon_deg, 4.0), PlanItem.waypoint(p2.lat_deg, p2.lon_deg, 5.0),
             PlanItem.land(p2.lat_deg, p2.lon_deg)]
    link.upload_mission(items)
    with link.subscribe("MISSION_ITEM_REACHED") as reached:
        assert link.arm() == MavResult.ACCEPTED
        assert link.start_mission() == MavResult.ACCEPTED
        link.wait_mode(PX4_MISSION, 2.0)
        link.wait_landed_state(MavLandedState.IN_AIR, timeout_s=10.0)
        link.wait_for("MISSION_CURRENT", lambda m: m.seq == len(items) - 1, 15.0, what="the last item current")
        link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=15.0)
        link.wait_armed(False, 5.0)
        seqs = [s.msg.seq for s in reached.drain()]
    wait_position_ned(link, (8.0, 8.0, 0.0), 1.0, timeout_s=2.0)  # landed at the last point
    assert seqs == list(range(len(items))), "MISSION_ITEM_REACHED for every item, in order"
    link.wait_for("MISSION_CURRENT", lambda m: m.mission_state == mavlink.MISSION_STATE_COMPLETE, 3.0,
                  include_latest=True, what="MISSION_CURRENT saying MISSION_STATE_COMPLETE")  # MAVSDK needs it


def test_rtl_returns_home_and_lands(emulator_factory) -> None:
    # GIVEN a vehicle standing away from the local origin: home is where it arms
    start_enu = (3.0, -4.0, 0.0)
    with link_to(emulator_factory(start="3,-4,0")) as link:
        home_ned = (start_enu[1], start_enu[0], 0.0)
        wait_position_ned(link, home_ned, 0.1, timeout_s=5.0)
        assert link.arm() == MavResult.ACCEPTED
        assert link.takeoff() == MavResult.ACCEPTED  # NaN altitude: MIS_TAKEOFF_ALT (2.5 m)
        home = link.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        home_geo = FRAME.geodetic_from_enu(start_enu)
        assert (home.latitude / 1e7, home.longitude / 1e7) == pytest.approx((home_geo.lat_deg, home_geo.lon_deg),
                                                                          abs=2e-7), "home is set at arming"
        assert (home.x, home.y) == pytest.approx(home_ned[:2], abs=0.05)
        wait_position_ned(link, (*home_ned[:2], -2.5), 0.3, timeout_s=10.0)
        # WHEN it is sent elsewhere with DO_REPOSITION (COMMAND_INT, relative altitude), then RTL (a short one
        # for this small flight: 10 m up, no descent phase, no delay)
        for name, value in (("RTL_RETURN_ALT", 10.0), ("RTL_DESCEND_ALT", 10.0), ("RTL_LAND_DELAY", 0.0)):
            assert link.param_set(name, value).accepted
        target = FRAME.geodetic_from_enu((12.0, 6.0, 0.0))
        assert link.reposition(target.lat_deg, target.lon_deg, 5.0) == MavResult.ACCEPTED
        wait_position_ned(link, (6.0, 12.0, -5.0), 0.5, timeout_s=20.0)
        assert link.rtl() == MavResult.ACCEPTED
        link.wait_mode(PX4_RTL, 2.0)
        # THEN it lands at home and disarms
        link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=30.0)
        wait_position_ned(link, home_ned, 0.5, timeout_s=2.0)
        link.wait_armed(False, 5.0)


def test_do_set_mode_is_reported_in_the_heartbeat(flight: Session) -> None:
    link = flight.link
    link.upload_mission(local_items([(0, 0, 3), (20, 0, 3), (20, 20, 3)]))
    assert link.arm() == MavResult.ACCEPTED
    assert link.set_px4_mode(*PX4_TAKEOFF) == MavResult.ACCEPTED
    link.wait_mode(PX4_TAKEOFF, 2.0)
    wait_position_ned(link, (None, None, -2.5), 0.3, timeout_s=10.0)
    assert link.set_px4_mode(*PX4_MISSION) == MavResult.ACCEPTED
    link.wait_mode(PX4_MISSION, 2.0)
    link.wait_for("LOCAL_POSITION_NED", lambda m: m.y > 3.0, 10.0, what="progress along the mission (east)")
    assert link.set_px4_mode(*PX4_LOITER) == MavResult.ACCEPTED
    link.wait_mode(PX4_LOITER, 2.0)
    held = link.latest("LOCAL_POSITION_NED")
    wait_vehicle_time(link, 3.0)
    now = link.latest("LOCAL_POSITION_NED")
    assert math.hypot(now.x - held.x, now.y - held.y) < 1.5  # holds (after braking)
    # DO_REPOSITION as COMMAND_LONG: altitude AMSL
    target = FRAME.geodetic_from_enu((-6.0, 4.0, 0.0))
    assert link.reposition(target.lat_deg, target.lon_deg, home_amsl_m(flight) + 4.0, relative_alt=False,
                           use_int=False) == MavResult.ACCEPTED
    wait_position_ned(link, (4.0, -6.0, -4.0), 0.5, timeout_s=15.0)
    # DO_REPOSITION as COMMAND_INT with latitude / longitude not set (INT32_MAX on the wire): a climb where it is
    assert link.reposition(math.nan, math.nan, 6.0) == MavResult.ACCEPTED
    wait_position_ned(link, (4.0, -6.0, -6.0), 0.5, timeout_s=15.0)
    # POSCTL flies the sticks: without MANUAL_CONTROL it is refused, saying why, and the vehicle holds on
    # (it is never accepted and flown as Hold)
    mark = len(link.statustexts())
    assert link.set_px4_mode(*PX4_POSCTL) == MavResult.TEMPORARILY_REJECTED
    assert "no manual control" in link.wait_statustext("Switching to POSCTL", 2.0, after=mark).text
    assert link.mode() == PX4_LOITER
    assert link.set_px4_mode(*PX4_LAND) == MavResult.ACCEPTED
    link.wait_mode(PX4_LAND, 2.0)
    link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=20.0)
    assert link.set_px4_mode(4, 99) in (MavResult.DENIED, MavResult.UNSUPPORTED, MavResult.FAILED)


def test_arming_is_refused_without_a_vehicle_state(emulator_factory) -> None:
    vehicle = emulator_factory(lockstep=False, start="0,0,0")
    with link_to(vehicle) as link:
        # GIVEN an autopilot that lost the vehicle's state (its heartbeat says so)
        vehicle.kill_vehicle()
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL, 3.0, include_latest=True,
                      what="HEARTBEAT with system_status CRITICAL without a vehicle")
        mark = len(link.statustexts())
        # WHEN asked to arm THEN it refuses for now (as PX4's pre-arm checks do), saying why, and stays disarmed
        assert link.arm() == MavResult.TEMPORARILY_REJECTED
        link.wait_statustext("Preflight Fail: No valid local position estimate", 2.0, after=mark)
        assert not link.is_armed()


def test_parameters_survive_a_restart(emulator) -> None:
    with link_to(emulator) as link:
        assert link.param_set("NAV_ACC_RAD", 1.5).accepted
        assert link.param_set("NAV_DLL_ACT", 2).accepted
    emulator.restart()  # both processes, the same state directory
    with link_to(emulator) as link:
        assert link.param_get("NAV_ACC_RAD").value == 1.5
        assert link.param_get("NAV_DLL_ACT").value == 2.0


def test_request_message_of_an_unknown_id_is_refused(ground: Session) -> None:
    with pytest.raises(CommandRejectedError):
        ground.link.request_message(mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION, timeout_s=1.0)
