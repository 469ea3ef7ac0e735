"""Mission files: QGroundControl .plan, WPL 110 and local waypoints read, written and refused clearly."""

from __future__ import annotations

import json
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import PlanItem, paper_mission_items
from gcs_tools.client.plan_files import (
    PlanFileError,
    read_local_waypoints,
    read_mission_file,
    read_plan,
    read_wpl,
    write_mission_file,
)
from quadrotor.geodesy import DEFAULT_ORIGIN

QGC_PLAN = {
    "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
    "geoFence": {"circles": [], "polygons": [], "version": 2},
    "rallyPoints": {"points": [], "version": 2},
    "mission": {
        "version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 15, "hoverSpeed": 5,
        "plannedHomePosition": [47.397742, 8.545594, 488.0],
        "items": [
            {"type": "SimpleItem", "autoContinue": True, "command": 22, "doJumpId": 1, "frame": 3,
             "params": [0, 0, 0, None, 47.397742, 8.545594, 10], "AMSLAltAboveTerrain": None, "Altitude": 10,
             "AltitudeMode": 1},
            {"type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": 2, "frame": 3,
             "params": [2, 0, 0, None, 47.3979, 8.5459, 15], "AMSLAltAboveTerrain": None, "Altitude": 15,
             "AltitudeMode": 1},
            {"type": "SimpleItem", "autoContinue": True, "command": 20, "doJumpId": 3, "frame": 2,
             "params": [0, 0, 0, 0, 0, 0, 0]},
        ],
    },
}


def test_a_qgroundcontrol_plan_reads_with_nulls_as_nan_and_its_home(tmp_path):
    path = tmp_path / "m.plan"
    path.write_text(json.dumps(QGC_PLAN))
    plan = read_plan(path)
    assert [i.command for i in plan.items] == [22, 16, 20]
    assert plan.items[1].p1 == 2 and math.isnan(plan.items[1].p4) and plan.items[1].frame == 3
    assert (plan.items[1].x, plan.items[1].y, plan.items[1].z) == (47.3979, 8.5459, 15)
    assert plan.home.lat_deg == 47.397742 and plan.home.alt_amsl_m == 488.0


@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_the_paper_mission_round_trips_through_both_formats(tmp_path, suffix):
    items = paper_mission_items()
    path = tmp_path / f"paper{suffix}"
    write_mission_file(path, items, DEFAULT_ORIGIN)
    plan = read_mission_file(path)
    assert len(plan.items) == len(items)
    for got, want in zip(plan.items, items, strict=True):
        assert (got.command, got.frame) == (want.command, want.frame)
        assert got.x == pytest.approx(want.x, abs=1e-8) and got.y == pytest.approx(want.y, abs=1e-8)
        assert got.z == pytest.approx(want.z, abs=1e-6) and got.p4 == pytest.approx(want.p4, abs=1e-6)
    assert plan.home.lat_deg == pytest.approx(DEFAULT_ORIGIN.lat_deg)


@pytest.mark.parametrize(("text", "where", "what"), [
    ("{not json", ":1:", "not JSON"),
    ('{"fileType": "Fence"}', ":1:", "not a QGroundControl plan"),
    (json.dumps({**QGC_PLAN, "mission": {**QGC_PLAN["mission"], "items": [{"type": "ComplexItem",
                                                                            "complexItemType": "survey"}]}}),
     "mission.items[0]", "survey"),
    (json.dumps({**QGC_PLAN, "mission": {**QGC_PLAN["mission"], "items": [
        {"type": "SimpleItem", "command": 16, "frame": 3, "params": [0, 0, 0]}]}}), "mission.items[0]", "7 numbers"),
])
def test_a_broken_plan_says_where(tmp_path, text, where, what):
    path = tmp_path / "bad.plan"
    path.write_text(text)
    with pytest.raises(PlanFileError) as err:
        read_mission_file(path)
    assert where in str(err.value) and what in str(err.value) and str(path) in str(err.value)


def test_a_wpl_file_from_mavproxy_reads_and_a_bad_line_is_named(tmp_path):
    path = tmp_path / "m.txt"
    path.write_text("QGC WPL 110\n"
                    "0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1\n"
                    "1\t0\t3\t16\t0.0\t0.0\t0.0\t0.0\t47.3979\t8.5459\t15.0\t1\n")
    plan = read_wpl(path)
    assert len(plan.items) == 1 and plan.items[0].z == 15.0 and plan.home.alt_amsl_m == 488.0
    path.write_text(path.read_text() + "2\t0\t3\t16\t0\t0\t0\t0\tx\t8.5\t15\t1\n")
    with pytest.raises(PlanFileError, match=r":4: not a number"):
        read_wpl(path)


def test_local_waypoints_become_local_enu_items_with_ned_headings(tmp_path):
    path = tmp_path / "w.txt"
    path.write_text("# x y z yaw\n0 0 2\n10, 5, 3, 90  # north\n")
    plan = read_local_waypoints(path)
    assert [i.frame for i in plan.items] == [mavlink.MAV_FRAME_LOCAL_ENU] * 2
    assert math.isnan(plan.items[0].p4) and plan.items[1].p4 == pytest.approx(0.0, abs=1e-9)  # ENU 90 = north
    assert (plan.items[1].x, plan.items[1].y, plan.items[1].z) == (10.0, 5.0, 3.0)
    path.write_text("1 2\n")
    with pytest.raises(PlanFileError, match=r":1: expected 'x y z \[yaw_deg\]'"):
        read_local_waypoints(path)


def test_plan_items_are_plain_values():
    item = PlanItem.waypoint(47.0, 8.0, 10.0, yaw_deg=45.0)
    assert item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.p4 == 45.0


# ---- geoFence and rallyPoints, as QGroundControl writes them ---------------------------------------------

QGC_FENCE = {
    "circles": [{"circle": {"center": [47.3980, 8.5460], "radius": 25.5}, "inclusion": False, "version": 1}],
    "polygons": [{"inclusion": True, "version": 1,
                  "polygon": [[47.3970, 8.5440], [47.3970, 8.5470], [47.3990, 8.5470], [47.3990, 8.5440]]}],
    "version": 2,
}
QGC_RALLY = {"points": [[47.3985, 8.5450, 20.0], [47.3972, 8.5465, 15.0]], "version": 2}


def test_a_plans_fence_and_rally_points_become_the_items_qgroundcontrol_uploads(tmp_path):
    path = tmp_path / "f.plan"
    path.write_text(json.dumps({**QGC_PLAN, "geoFence": QGC_FENCE, "rallyPoints": QGC_RALLY}))
    plan = read_plan(path)
    # THEN the polygon is 4 vertex items carrying the count, then the circle with its radius; rally points
    assert [i.command for i in plan.fence] == [mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4 + [
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION]
    assert [i.p1 for i in plan.fence] == [4.0, 4.0, 4.0, 4.0, 25.5]
    assert (plan.fence[2].x, plan.fence[2].y) == (47.3990, 8.5470)
    assert [(r.command, r.x, r.y, r.z) for r in plan.rally] == [
        (mavlink.MAV_CMD_NAV_RALLY_POINT, 47.3985, 8.5450, 20.0), (mavlink.MAV_CMD_NAV_RALLY_POINT, 47.3972, 8.5465, 15.0)]
    assert plan.has_fence_and_rally
    # AND written back, the same sections come out
    out = tmp_path / "out.plan"
    write_mission_file(out, plan.items, plan.home, fence=plan.fence, rally=plan.rally)
    doc = json.loads(out.read_text())
    assert doc["geoFence"]["polygons"][0]["polygon"] == QGC_FENCE["polygons"][0]["polygon"]
    assert doc["geoFence"]["polygons"][0]["inclusion"] is True
    assert doc["geoFence"]["circles"][0]["circle"] == QGC_FENCE["circles"][0]["circle"]
    assert doc["geoFence"]["circles"][0]["inclusion"] is False
    assert doc["rallyPoints"]["points"] == QGC_RALLY["points"]
    again = read_plan(out)
    assert again.fence == plan.fence and again.rally == plan.rally


@pytest.mark.parametrize(("fence", "rally", "where", "what"), [
    ({"polygons": [{"inclusion": True, "polygon": [[47.4, 8.5], [47.41, 8.5]]}]}, None,
     "geoFence.polygons[0]", "at least 3 vertices"),
    ({"polygons": [{"inclusion": "yes", "polygon": [[47.4, 8.5], [47.41, 8.5], [47.41, 8.51]]}]}, None,
     "geoFence.polygons[0].inclusion", "true or false"),
    ({"circles": [{"circle": {"center": [47.4, 8.5], "radius": 0}, "inclusion": True}]}, None,
     "geoFence.circles[0].circle.radius", "> 0 m"),
    ({"circles": [{"circle": {"center": [95.0, 8.5], "radius": 5}, "inclusion": True}]}, None,
     "geoFence.circles[0].circle.center", "out of range"),
    (None, {"points": [[47.4, None, 10.0]]}, "rallyPoints.points[0]", "out of range"),
    (None, {"points": [[47.4, 8.5]]}, "rallyPoints.points[0]", "[lat, lon, alt]"),
])
def test_a_bad_fence_or_rally_point_in_a_plan_is_named(tmp_path, fence, rally, where, what):
    doc = dict(QGC_PLAN)
    if fence is not None:
        doc["geoFence"] = fence
    if rally is not None:
        doc["rallyPoints"] = rally
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match=rf"bad.plan:{where}: .*{what}".replace("[", r"\[").replace("]", r"\]")):
        read_plan(path)
