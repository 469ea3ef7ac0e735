"""Mission files: QGroundControl ``.plan`` (JSON), WPL 110 text, and a plain local-waypoint file.

Pure file formats, no link: each reader returns a :class:`Plan` (the items of
:class:`~gcs_tools.client.missions.PlanItem` and the planned home, if the file has one); each error
is a :class:`PlanFileError` that names the file, the line (or the item) and what is wrong.

- ``.plan``: ``mission.items[]`` of ``SimpleItem`` (command, frame, ``params[7]`` with lat/lon in
  degrees and NaN written as ``null``), ``mission.plannedHomePosition`` [lat, lon, alt AMSL].
  Complex items (surveys, corridor scans) are refused by index; fences and rally points are
  ignored with a note (the autopilot supports neither).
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
    notes: tuple[str, ...] = field(default_factory=tuple)  # what was read but not used (fences, rally)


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
    notes = []
    for key, label in (("geoFence", "geofence"), ("rallyPoints", "rally points")):
        section = doc.get(key) or {}
        if any(section.get(k) for k in ("polygons", "circles", "points")):
            notes.append(f"{label} in the file ignored: the autopilot supports none")
    return Plan(tuple(items), home, tuple(notes))


def write_plan(path: str | Path, items: Sequence[PlanItem], home: GeoPoint | None = None) -> None:
    def finite_or_null(v: float):
        return v if math.isfinite(v) else None

    doc = {
        "fileType": "Plan", "version": 1, "groundStation": "quadsitl",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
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


def write_mission_file(path: str | Path, items: Sequence[PlanItem], home: GeoPoint | None = None) -> None:
    """``.plan`` by extension, else WPL 110."""
    if Path(path).suffix == ".plan":
        write_plan(path, items, home)
    else:
        write_wpl(path, items, home)
