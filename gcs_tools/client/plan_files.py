"""Mission files: QGroundControl ``.plan`` (JSON), WPL 110 text, and a plain local-waypoint file.

Pure file formats, no link: each reader returns a :class:`Plan` (the items of
:class:`~gcs_tools.client.missions.PlanItem` and the planned home, if the file has one); each error
is a :class:`PlanFileError` that names the file, the line (or the item) and what is wrong.

- ``.plan``: ``mission.items[]`` of ``SimpleItem`` (command, frame, ``params[7]`` with lat/lon in
  degrees and NaN written as ``null``), ``mission.plannedHomePosition`` [lat, lon, alt AMSL].
  Complex items (surveys, corridor scans) are refused by index. ``geoFence``: ``polygons[]``
  (``{"inclusion": bool, "polygon": [[lat, lon], ...]}``, at least 3 vertices) and ``circles[]``
  (``{"inclusion": bool, "circle": {"center": [lat, lon], "radius": m}}``); ``rallyPoints.points[]``
  ``[lat, lon, alt above home]``, as QGroundControl writes them. They become the items of mission
  types 1 and 2 (:attr:`Plan.fence`, :attr:`Plan.rally`: NAV_FENCE_* with the vertex count or the
  radius in param1, NAV_RALLY_POINT), as QGroundControl uploads them.
- WPL 110 (QGroundControl and MAVProxy ``wp save``): ``QGC WPL 110`` then tab-separated
  ``INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 X Y Z AUTOCONTINUE``; line 0 is the home.
- Local waypoints, for scripts: one ``x y z [yaw_deg]`` per line (spaces or commas), metres in the
  local ENU frame and yaw counter-clockwise from east; ``#`` starts a comment. They become
  NAV_WAYPOINT items in MAV_FRAME_LOCAL_ENU.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client.missions import PlanItem
from quadrotor.geodesy import GeoPoint, heading_ned_from_yaw_enu_rad

WPL_HEADER = "QGC WPL 110"


class PlanFileError(ValueError):
    """A mission file that cannot be read: ``FILE:LINE: what``."""

    def __init__(self, path: str | Path, where: str, message: str) -> None:
        super().__init__(f"{path}:{where}: {message}")


@dataclass(frozen=True)
class Plan:
    items: tuple[PlanItem, ...]
    home: GeoPoint | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)  # what was read but not used
    fence: tuple[PlanItem, ...] = ()  # mission type 1 (a .plan's geoFence)
    rally: tuple[PlanItem, ...] = ()  # mission type 2 (a .plan's rallyPoints)
    has_fence_and_rally: bool = False  # a .plan: its (maybe empty) fence and rally points replace the vehicle's


FENCE_FRAME = mavlink.MAV_FRAME_GLOBAL  # what QGroundControl uploads fence items in
RALLY_FRAME = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT


def _number(value, path, where: str, what: str) -> float:
    if value is None:  # QGroundControl writes NaN as null
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanFileError(path, where, f"{what} must be a number, got {value!r}")
    return float(value)


# ---- QGroundControl .plan ---------------------------------------------------------------------


def read_plan(path: str | Path) -> Plan:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PlanFileError(path, str(exc.lineno), f"not JSON: {exc.msg}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan" or not isinstance(doc.get("mission"), dict):
        raise PlanFileError(path, "1", 'not a QGroundControl plan (needs "fileType": "Plan" and a "mission")')
    mission = doc["mission"]
    raw_items = mission.get("items", [])
    if not isinstance(raw_items, list):
        raise PlanFileError(path, "mission.items", "must be a list")
    items = []
    for index, raw in enumerate(raw_items):
        where = f"mission.items[{index}]"
        if not isinstance(raw, dict):
            raise PlanFileError(path, where, "must be an object")
        if raw.get("type") != "SimpleItem":
            raise PlanFileError(path, where, f"{raw.get('type', 'an untyped item')} "
                                f"({raw.get('complexItemType', 'complex')}) is not supported: only simple items")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanFileError(path, where, "params must be a list of 7 numbers")
        p = [_number(v, path, f"{where}.params[{i}]", f"param{i + 1}") for i, v in enumerate(params)]
        command = raw.get("command")
        frame = raw.get("frame")
        if not isinstance(command, int) or not isinstance(frame, int):
            raise PlanFileError(path, where, "command and frame must be integers")
        items.append(PlanItem(command, frame, *p, autocontinue=bool(raw.get("autoContinue", True))))
    home = None
    planned = mission.get("plannedHomePosition")
    if planned is not None:
        if not isinstance(planned, list) or len(planned) != 3:
            raise PlanFileError(path, "mission.plannedHomePosition", "must be [lat, lon, alt]")
        lat, lon, alt = (_number(v, path, "mission.plannedHomePosition", "a coordinate") for v in planned)
        home = _geo_point(path, "mission.plannedHomePosition", lat, lon, alt)
    return Plan(tuple(items), home, fence=_read_fence(path, doc.get("geoFence")),
                rally=_read_rally(path, doc.get("rallyPoints")), has_fence_and_rally=True)


def _lat_lon(path, where: str, value) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) < 2:
        raise PlanFileError(path, where, "must be [lat, lon]")
    lat, lon = (_number(v, path, where, "a coordinate") for v in value[:2])
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):  # also refuses NaN (null)
        raise PlanFileError(path, where, f"latitude/longitude out of range: {lat}, {lon}")
    return lat, lon


def _inclusion(path, where: str, area: dict) -> bool:
    inclusion = area.get("inclusion", True)
    if not isinstance(inclusion, bool):
        raise PlanFileError(path, f"{where}.inclusion", f"must be true or false, got {inclusion!r}")
    return inclusion


def _read_fence(path, section) -> tuple[PlanItem, ...]:
    if section is None:
        return ()
    if not isinstance(section, dict):
        raise PlanFileError(path, "geoFence", "must be an object")
    items: list[PlanItem] = []
    for index, area in enumerate(section.get("polygons") or []):
        where = f"geoFence.polygons[{index}]"
        if not isinstance(area, dict) or not isinstance(area.get("polygon"), list):
            raise PlanFileError(path, where, 'needs a "polygon" list of [lat, lon]')
        vertices = [_lat_lon(path, f"{where}.polygon[{i}]", v) for i, v in enumerate(area["polygon"])]
        if len(vertices) < 3:
            raise PlanFileError(path, where, f"a polygon needs at least 3 vertices, got {len(vertices)}")
        command = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if _inclusion(path, where, area)
                   else mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
        items += [PlanItem(command, FENCE_FRAME, p1=float(len(vertices)), x=lat, y=lon) for lat, lon in vertices]
    for index, area in enumerate(section.get("circles") or []):
        where = f"geoFence.circles[{index}]"
        circle = area.get("circle") if isinstance(area, dict) else None
        if not isinstance(circle, dict):
            raise PlanFileError(path, where, 'needs a "circle" with "center" and "radius"')
        lat, lon = _lat_lon(path, f"{where}.circle.center", circle.get("center"))
        radius = _number(circle.get("radius"), path, f"{where}.circle.radius", "radius")
        if not (math.isfinite(radius) and radius > 0.0):
            raise PlanFileError(path, f"{where}.circle.radius", f"must be > 0 m, got {radius}")
        command = (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if _inclusion(path, where, area)
                   else mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
        items.append(PlanItem(command, FENCE_FRAME, p1=radius, x=lat, y=lon))
    return tuple(items)


def _read_rally(path, section) -> tuple[PlanItem, ...]:
    if section is None:
        return ()
    if not isinstance(section, dict):
        raise PlanFileError(path, "rallyPoints", "must be an object")
    items = []
    for index, point in enumerate(section.get("points") or []):
        where = f"rallyPoints.points[{index}]"
        lat, lon = _lat_lon(path, where, point)
        if len(point) != 3:
            raise PlanFileError(path, where, "must be [lat, lon, alt]")
        alt = _number(point[2], path, where, "altitude")
        if not math.isfinite(alt):
            raise PlanFileError(path, where, "altitude must be a number")
        items.append(PlanItem(mavlink.MAV_CMD_NAV_RALLY_POINT, RALLY_FRAME, x=lat, y=lon, z=alt))
    return tuple(items)


def _fence_json(fence: Sequence[PlanItem]) -> dict:
    """QGroundControl's geoFence section of fence items (polygons: runs of their vertex count)."""
    polygons, circles = [], []
    index = 0
    while index < len(fence):
        item = fence[index]
        if item.command in (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION):
            circles.append({"circle": {"center": [item.x, item.y], "radius": item.p1},
                            "inclusion": item.command == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, "version": 1})
            index += 1
            continue
        count = max(int(item.p1), 1)
        polygons.append({"inclusion": item.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                         "polygon": [[v.x, v.y] for v in fence[index:index + count]], "version": 1})
        index += count
    return {"circles": circles, "polygons": polygons, "version": 2}


def write_plan(path: str | Path, items: Sequence[PlanItem], home: GeoPoint | None = None, *,
               fence: Sequence[PlanItem] = (), rally: Sequence[PlanItem] = ()) -> None:
    """A QGroundControl plan of the mission ``items``, the ``fence`` items and the ``rally`` points."""
    def finite_or_null(v: float):
        return v if math.isfinite(v) else None

    doc = {
        "fileType": "Plan", "version": 1, "groundStation": "quadsitl",
        "geoFence": _fence_json(fence),
        "rallyPoints": {"points": [[r.x, r.y, r.z] for r in rally], "version": 2},
        "mission": {
            "version": 2, "firmwareType": mavlink.MAV_AUTOPILOT_PX4, "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "cruiseSpeed": 5, "hoverSpeed": 5,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, home.alt_amsl_m] if home else None,
            "items": [
                {"type": "SimpleItem", "autoContinue": item.autocontinue, "command": item.command,
                 "doJumpId": i + 1, "frame": item.frame,
                 "params": [finite_or_null(v) for v in (item.p1, item.p2, item.p3, item.p4, item.x, item.y, item.z)]}
                for i, item in enumerate(items)
            ],
        },
    }
    Path(path).write_text(json.dumps(doc, indent=4) + "\n")


def _geo_point(path, where: str, lat: float, lon: float, alt: float) -> GeoPoint:
    try:
        return GeoPoint(lat, lon, alt)
    except ValueError as exc:
        raise PlanFileError(path, where, str(exc)) from None


# ---- WPL 110 ----------------------------------------------------------------------------------


def read_wpl(path: str | Path) -> Plan:
    path = Path(path)
    lines = path.read_text().splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        raise PlanFileError(path, "1", f"not a WPL file (the first line must be {WPL_HEADER!r})")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split("\t") if "\t" in line else line.split()
        if len(fields) != 12:
            raise PlanFileError(path, str(number), f"expected 12 fields, got {len(fields)}")
        try:
            index, current, frame, command = (int(f) for f in fields[:4])
            values = [float(f) for f in fields[4:11]]
            autocontinue = int(fields[11])
        except ValueError as exc:
            raise PlanFileError(path, str(number), f"not a number: {exc}") from None
        rows.append((number, index, current, frame, command, values, autocontinue))
    for expected, (number, index, *_) in enumerate(rows):
        if index != expected:
            raise PlanFileError(path, str(number), f"index {index}, expected {expected}")
    if not rows:
        return Plan(())
    _, _, _, _, _, home_values, _ = rows[0]
    home = _geo_point(path, "2", home_values[4], home_values[5], home_values[6])
    items = tuple(PlanItem(command, frame, *values, autocontinue=bool(auto))
                  for _, _, _, frame, command, values, auto in rows[1:])
    return Plan(items, home)


def write_wpl(path: str | Path, items: Sequence[PlanItem], home: GeoPoint | None = None) -> None:
    def row(index: int, frame: int, command: int, values: Sequence[float], auto: bool) -> str:
        return "\t".join([str(index), "0", str(frame), str(command), *(f"{v:.8f}" for v in values), str(int(auto))])

    home = home or GeoPoint(0.0, 0.0, 0.0)
    lines = [WPL_HEADER, row(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT,
                             (0, 0, 0, 0, home.lat_deg, home.lon_deg, home.alt_amsl_m), True)]
    for i, item in enumerate(items, start=1):
        lines.append(row(i, item.frame, item.command, (item.p1, item.p2, item.p3, item.p4, item.x, item.y, item.z),
                         item.autocontinue))
    Path(path).write_text("\n".join(lines) + "\n")


# ---- plain local waypoints --------------------------------------------------------------------


def read_local_waypoints(path: str | Path) -> Plan:
    path = Path(path)
    items = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = [f for f in re.split(r"[,\s]+", text) if f]
        if len(fields) not in (3, 4):
            raise PlanFileError(path, str(number), f"expected 'x y z [yaw_deg]', got {len(fields)} fields")
        try:
            x, y, z, *yaw = (float(f) for f in fields)
        except ValueError as exc:
            raise PlanFileError(path, str(number), f"not a number: {exc}") from None
        if not all(math.isfinite(v) for v in (x, y, z, *yaw)):
            raise PlanFileError(path, str(number), "coordinates must be finite")
        heading = math.degrees(heading_ned_from_yaw_enu_rad(math.radians(yaw[0]))) if yaw else math.nan
        items.append(PlanItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_LOCAL_ENU, 0.0, 0.0, 0.0, heading,
                              x, y, z))
    if not items:
        raise PlanFileError(path, "1", "no waypoints")
    return Plan(tuple(items))


def read_mission_file(path: str | Path) -> Plan:
    """Any of the three formats, told apart by content (a JSON object, the WPL header, else local)."""
    path = Path(path)
    try:
        head = path.read_text()[:64].lstrip()
    except OSError as exc:
        raise PlanFileError(path, "0", exc.strerror or str(exc)) from None
    except UnicodeDecodeError:
        raise PlanFileError(path, "1", "not a text file") from None
    if head.startswith("{"):
        return read_plan(path)
    if head.startswith(WPL_HEADER):
        return read_wpl(path)
    return read_local_waypoints(path)


def write_mission_file(path: str | Path, items: Sequence[PlanItem], home: GeoPoint | None = None, *,
                       fence: Sequence[PlanItem] = (), rally: Sequence[PlanItem] = ()) -> None:
    """``.plan`` by extension (with the fence and rally points), else WPL 110 (the mission only)."""
    if Path(path).suffix == ".plan":
        write_plan(path, items, home, fence=fence, rally=rally)
    else:
        write_wpl(path, items, home)
