"""Ground-station commands against a running vehicle: upload, download, clear, fly, monitor, param,
paper-mission (``python -m gcs_tools COMMAND``, also ``quad-gcs COMMAND``).

They connect like a MAVSDK script does: listen on ``--url`` (default ``udpin:127.0.0.1:14540``, the
API port the autopilot of instance 0 sends to; 14540 + i for instance i) and talk to the autopilot
that shows up there (``--sysid`` picks one). Exit codes: 0 done, 1 the vehicle refused or the
flight failed, 2 a file or argument is wrong, 3 no vehicle answered (or another program holds the
port), 130 interrupted.
"""

from __future__ import annotations

import argparse
import errno
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import (
    GLOBAL_AMSL_FRAMES,
    GLOBAL_RELATIVE_ALT_FRAMES,
    MavResult,
    MissionType,
    Px4Mode,
    is_armed,
)
from gcs_tools.client.link import LinkOpenError, LinkTimeoutError, MavlinkClientError
from gcs_tools.client.missions import MissionError, PlanItem
from gcs_tools.client.plan_files import PlanFileError, read_mission_file, write_mission_file
from gcs_tools.client.vehicle_link import VehicleLink, connect
from quadrotor.geodesy import DEFAULT_ORIGIN, GeoPoint, LocalFrame, heading_ned_from_yaw_enu_rad, parse_geo_point
from quadrotor.scenario import PAPER_MISSION

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_NO_VEHICLE = 0, 1, 2, 3
GLOBAL_ITEM_FRAMES = GLOBAL_AMSL_FRAMES | GLOBAL_RELATIVE_ALT_FRAMES  # items whose altitude we can place
DEFAULT_URL = "udpin:127.0.0.1:14540"


class CommandFailedError(Exception):
    """The vehicle refused or the operation failed: exit code 1 with this message."""


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default=DEFAULT_URL, help=f"where to listen for the autopilot (default {DEFAULT_URL})")
    parser.add_argument("--sysid", type=int, default=None, help="the autopilot's system id (default: the first heard)")
    parser.add_argument("--connect-timeout", type=float, default=10.0, help="seconds to wait for its heartbeat")


def _connect(args: argparse.Namespace) -> VehicleLink:
    try:
        return connect(args.url, system_id=args.sysid, timeout_s=args.connect_timeout)
    except LinkTimeoutError:
        who = f"system {args.sysid}" if args.sysid is not None else "an autopilot"
        raise LinkTimeoutError(
            f"no heartbeat from {who} on {args.url} within {args.connect_timeout:g} s. Is the emulator running "
            f"(python -m gcs_tools sitl)? Instance i sends to 127.0.0.1:14540 + i (and 14550 for QGroundControl); "
            f"another program listening on that port (QGroundControl, MAVSDK) takes the packets first.") from None


def _guarded(run_body):
    """Run a command body, turning the errors a person can act on into a message and an exit code."""
    def run(args: argparse.Namespace) -> int:
        try:
            return run_body(args)
        except PlanFileError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except LinkOpenError as exc:
            print(f"error: {exc}", file=sys.stderr)
            if exc.errno == errno.EADDRINUSE:
                print("Stop that program, or listen on another port with --url udpin:127.0.0.1:PORT and have the "
                      "autopilot send there too (python -m fcu --api-port PORT, or --mavlink udpout:127.0.0.1:PORT).",
                      file=sys.stderr)
            return EXIT_NO_VEHICLE
        except LinkTimeoutError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_NO_VEHICLE
        except (MissionError, CommandFailedError, MavlinkClientError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_REFUSED
    return run


# ---- upload / download / clear ----------------------------------------------------------------


def add_upload_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help=".plan (QGroundControl), WPL 110, or 'x y z [yaw_deg]' lines")
    add_connection_arguments(parser)


@_guarded
def run_upload(args: argparse.Namespace) -> int:
    plan = read_mission_file(args.file)
    for note in plan.notes:
        print(f"note: {note}")
    with _connect(args) as link:
        started = time.monotonic()
        link.upload_mission(plan.items)
        print(f"uploaded {len(plan.items)} items from {args.file} in {1000 * (time.monotonic() - started):.0f} ms")
        if plan.has_fence_and_rally:  # as QGroundControl: a plan's fence and rally points (empty: cleared) too
            link.upload_mission(plan.fence, MissionType.FENCE)
            link.upload_mission(plan.rally, MissionType.RALLY)
            print(f"uploaded the geofence ({len(plan.fence)} items) and {len(plan.rally)} rally points")
    return EXIT_OK


def add_download_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, nargs="?", default=None, help="write it here (.plan, else WPL 110)")
    add_connection_arguments(parser)


@_guarded
def run_download(args: argparse.Namespace) -> int:
    with _connect(args) as link:
        items = link.download_mission()
        fence = link.download_mission(MissionType.FENCE)
        rally = link.download_mission(MissionType.RALLY)
        home = _home(link)
    if args.file is None:
        titled = bool(fence or rally)  # a mission alone is listed as before, one line per item
        for title, of_type in (("mission", items), ("geofence", fence), ("rally points", rally)):
            if titled and (of_type or title == "mission"):
                print(f"{title}:")
            for i, item in enumerate(of_type):
                print(f"{i:4d} cmd {item.command:3d} frame {item.frame} params {item.p1:g} {item.p2:g} {item.p3:g} "
                      f"{item.p4:g}  x {item.x:.7f} y {item.y:.7f} z {item.z:.2f}")
    else:
        write_mission_file(args.file, items, home, fence=fence, rally=rally)
        kept = " (the geofence and rally points: only in a .plan)" if args.file.suffix != ".plan" else ""
        print(f"downloaded {len(items)} items, {len(fence)} fence items and {len(rally)} rally points "
              f"to {args.file}{kept}")
    return EXIT_OK


def _home(link: VehicleLink) -> GeoPoint | None:
    try:
        m = link.wait_for("HOME_POSITION", timeout_s=2.5, include_latest=True)
    except LinkTimeoutError:
        return None
    return GeoPoint(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)


add_clear_arguments = add_connection_arguments


@_guarded
def run_clear(args: argparse.Namespace) -> int:
    with _connect(args) as link:
        link.clear_mission(MissionType.ALL)
    print("mission, geofence and rally points cleared")
    return EXIT_OK


# ---- fly --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FlightSummary:
    vehicle_time_s: float
    wall_time_s: float
    reached: tuple[int, ...]
    item_count: int
    tracking: str | None  # the autopilot's own "Mission tracking: ..." report
    telemetry_rms_m: float | None  # |position - target| from telemetry pairs
    telemetry_max_m: float | None
    servo_max_us: int  # the highest rotor output seen, 1000-2000 (2000 = top speed)
    events: tuple[str, ...]

    def lines(self) -> list[str]:
        out = [f"flight: {self.vehicle_time_s:.1f} s of vehicle time in {self.wall_time_s:.1f} s wall "
               f"({self.vehicle_time_s / max(self.wall_time_s, 1e-9):.1f}x real time)",
               f"mission items reached: {list(self.reached)} ({len(self.reached)} of {self.item_count})",
               f"autopilot (every position tick): {self.tracking or 'no tracking report'}"]
        if self.telemetry_rms_m is not None:
            out.append(f"ground station (telemetry pairs): RMS {self.telemetry_rms_m:.3f} m, "
                       f"max {self.telemetry_max_m:.3f} m")
        out.append(f"highest rotor output: {self.servo_max_us} us of 1000-2000 (2000 = the rotor's top speed)")
        out.append("events: " + " | ".join(self.events))
        return out


TELEMETRY_HZ = 100.0  # asked for during a flight, per vehicle second (as PX4 paces streams in lockstep)


def fly_mission(link: VehicleLink, items: list[PlanItem] | None, *, timeout_s: float = 300.0,
                progress: bool = True) -> tuple[FlightSummary, list]:
    """Upload ``items`` (None: fly the stored mission), arm, start the mission, follow it until the vehicle
    has landed and disarmed. Returns the summary and the telemetry messages it kept (positions, targets)."""
    link.wait_for("HEARTBEAT", lambda m: m.system_status != mavlink.MAV_STATE_CRITICAL, 10.0,
                  what="a heartbeat that is not CRITICAL (the autopilot has no vehicle state yet)")
    if items is not None:
        link.upload_mission(items)
    else:
        items = link.download_mission()
    count = len(items)
    if count == 0:
        raise CommandFailedError("no mission on the vehicle: give a file to upload")
    for message_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED):
        link.set_message_interval(message_id, 1e6 / TELEMETRY_HZ)
    texts_from = len(link.statustexts())
    started = time.monotonic()
    kinds = ["LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "MISSION_ITEM_REACHED", "SERVO_OUTPUT_RAW",
             "HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_CURRENT"]
    with link.subscribe(kinds) as track:
        for what, result in (("arm", link.arm()), ("mission start", link.start_mission())):
            if result != MavResult.ACCEPTED:
                reasons = [t.text for t in link.statustexts()[texts_from:]]
                raise CommandFailedError(f"{what} refused ({result.name}): {'; '.join(reasons) or 'no reason given'}")
        messages = _follow(track, items, count, started + timeout_s, progress)
    wall = time.monotonic() - started
    return _summary(messages, [t.text for t in link.statustexts()[texts_from:]], count, wall), messages


def _distance_to_item_m(item: PlanItem | None, position) -> float | None:
    """Straight-line distance [m] from GLOBAL_POSITION_INT ``position`` to a global-frame ``item`` (None for
    items without a position of their own: DO commands, RTL, local frames)."""
    if item is None or item.frame not in GLOBAL_ITEM_FRAMES or position is None:
        return None
    here = GeoPoint(position.lat * 1e-7, position.lon * 1e-7, position.alt * 1e-3)
    altitude = item.z + (here.alt_amsl_m - position.relative_alt * 1e-3 if item.frame in GLOBAL_RELATIVE_ALT_FRAMES else 0.0)
    return math.hypot(*LocalFrame(here).enu_from_geodetic(GeoPoint(item.x, item.y, altitude)))


def _follow(track, items: list[PlanItem] | None, count: int, deadline: float, progress: bool) -> list:
    """Collect telemetry until a heartbeat says disarmed after the flight; meanwhile a progress bar of the
    items reached, with the mode, the distance to the item flown to and the tracking error."""
    from tqdm import tqdm

    messages: list = []
    bar = tqdm(total=count, unit="item", disable=not progress, leave=False, dynamic_ncols=True)
    target = position = None
    current, mode = 0, "?"
    armed_seen = False
    try:
        while time.monotonic() < deadline:
            stamped = track.poll(min(1.0, max(deadline - time.monotonic(), 0.0)))
            if stamped is None:
                continue
            m = stamped.msg
            kind = m.get_type()
            if kind == "HEARTBEAT":
                armed = is_armed(m.base_mode)
                armed_seen |= armed
                mode = Px4Mode.from_custom_mode(m.custom_mode).name
                if armed_seen and not armed:
                    return messages
                continue
            if kind in ("GLOBAL_POSITION_INT", "MISSION_CURRENT"):
                position = m if kind == "GLOBAL_POSITION_INT" else position
                current = m.seq if kind == "MISSION_CURRENT" else current
                continue
            messages.append(m)
            if kind == "MISSION_ITEM_REACHED":
                bar.update(1)
            elif kind == "POSITION_TARGET_LOCAL_NED":
                target = m
            elif kind == "LOCAL_POSITION_NED" and target is not None and progress:
                item = items[current] if items is not None and current < len(items) else None
                distance = _distance_to_item_m(item, position)
                to_next = f"item {current} in {distance:.1f} m, " if distance is not None else f"item {current}, "
                bar.set_postfix_str(f"{mode}, {to_next}t {m.time_boot_ms / 1000:.1f} s, "
                                    f"error {math.dist((m.x, m.y, m.z), (target.x, target.y, target.z)):.2f} m")
        raise LinkTimeoutError("the flight did not end (landed and disarmed) in time")
    finally:
        bar.close()


PAIR_TOLERANCE_MS = 2  # a position and a target this close in vehicle time are compared (one attitude tick)


def telemetry_pairs(messages: list) -> list[tuple]:
    """(LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED) pairs of the same instant, in time order. Each stream is
    paced on its own (and, with MAV_WALL_CAP, capped per wall second), so they are matched by the nearest time."""
    import bisect

    targets = sorted((m.time_boot_ms, i, m) for i, m in enumerate(messages)
                     if m.get_type() == "POSITION_TARGET_LOCAL_NED")
    times = [t for t, _, _ in targets]
    pairs = []
    for m in sorted((m for m in messages if m.get_type() == "LOCAL_POSITION_NED"), key=lambda m: m.time_boot_ms):
        k = bisect.bisect_left(times, m.time_boot_ms)
        near = [j for j in (k - 1, k) if 0 <= j < len(times)]
        if near:
            j = min(near, key=lambda j: abs(times[j] - m.time_boot_ms))
            if abs(times[j] - m.time_boot_ms) <= PAIR_TOLERANCE_MS:
                pairs.append((m, targets[j][2]))
    return pairs


def _summary(messages: list, texts: list[str], count: int, wall_s: float) -> FlightSummary:
    reached = tuple(m.seq for m in messages if m.get_type() == "MISSION_ITEM_REACHED")
    actual = {m.time_boot_ms: m for m in messages if m.get_type() == "LOCAL_POSITION_NED"}
    errors = [math.dist((a.x, a.y, a.z), (r.x, r.y, r.z)) for a, r in telemetry_pairs(messages)]
    servo = [max(m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw)
             for m in messages if m.get_type() == "SERVO_OUTPUT_RAW"]
    tracking = next((t for t in texts if t.startswith("Mission tracking")), None)
    return FlightSummary(
        vehicle_time_s=max(actual) / 1000.0 - min(actual) / 1000.0 if actual else 0.0, wall_time_s=wall_s,
        reached=reached, item_count=count, tracking=tracking,
        telemetry_rms_m=math.sqrt(sum(e * e for e in errors) / len(errors)) if errors else None,
        telemetry_max_m=max(errors) if errors else None, servo_max_us=max(servo, default=0),
        events=tuple(t for t in texts if not t.startswith("Mission tracking")))


def add_fly_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, nargs="?", default=None, help="upload this first (else fly the stored one)")
    parser.add_argument("--timeout", type=float, default=300.0, help="give up after this many wall seconds")
    add_connection_arguments(parser)


@_guarded
def run_fly(args: argparse.Namespace) -> int:
    items = list(read_mission_file(args.file).items) if args.file is not None else None
    with _connect(args) as link:
        summary, _ = fly_mission(link, items, timeout_s=args.timeout, progress=sys.stderr.isatty())
    print("\n".join(summary.lines()))
    return EXIT_OK if len(summary.reached) == summary.item_count else EXIT_REFUSED


# ---- monitor ----------------------------------------------------------------------------------


def add_monitor_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--once", action="store_true", help="print one view and exit")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--period", type=float, default=0.5, help="refresh every PERIOD seconds")
    add_connection_arguments(parser)


def monitor_view(link: VehicleLink) -> list[str]:
    """The lines of one monitor view from the latest telemetry."""
    hb, pos, target = link.latest("HEARTBEAT"), link.latest("LOCAL_POSITION_NED"), link.latest(
        "POSITION_TARGET_LOCAL_NED")
    att, rotors, ext = link.latest("ATTITUDE"), link.latest("ACTUATOR_OUTPUT_STATUS"), link.latest("EXTENDED_SYS_STATE")
    mode = link.mode()
    landed = {0: "?", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}.get(ext.landed_state, "?") if ext \
        else "?"
    lines = [f"mode {mode.name if mode else '?'}   {'ARMED' if link.is_armed() else 'disarmed'}   {landed}   "
             f"status {hb.system_status if hb else '?'}"]
    if pos is not None:
        # ENU for a person: x east = NED y, y north = NED x, z up = -NED z
        lines.append(f"position ENU [m]  x {pos.y:8.2f}  y {pos.x:8.2f}  z {-pos.z:8.2f}   t {pos.time_boot_ms / 1000:8.2f} s")
        if target is not None:
            lines.append(f"error [m]         x {target.y - pos.y:8.3f}  y {target.x - pos.x:8.3f}  "
                         f"z {pos.z - target.z:8.3f}  |e| {math.dist((pos.x, pos.y, pos.z), (target.x, target.y, target.z)):.3f}")
    if att is not None:
        lines.append(f"attitude NED [deg] roll {math.degrees(att.roll):7.2f} pitch {math.degrees(att.pitch):7.2f} "
                     f"yaw {math.degrees(att.yaw):7.2f}")
    if rotors is not None:
        lines.append("rotors [rad/s]    " + "  ".join(f"{w:7.1f}" for w in rotors.actuator[:4]))
    texts = link.statustexts()
    if texts:
        lines.append(f"last message: {texts[-1].text}")
    return lines


@_guarded
def run_monitor(args: argparse.Namespace) -> int:
    with _connect(args) as link:
        link.wait_for("LOCAL_POSITION_NED", timeout_s=5.0, include_latest=True)
        tty = sys.stdout.isatty()
        ends = None if args.duration is None else time.monotonic() + args.duration
        while True:
            lines = monitor_view(link)
            if tty:
                print("\x1b[H\x1b[2J" + "\n".join(lines), flush=True)
            else:
                print("\n".join(lines) + "\n", flush=True)
            if args.once or (ends is not None and time.monotonic() >= ends):
                return EXIT_OK
            time.sleep(args.period)


# ---- param ------------------------------------------------------------------------------------


def add_param_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("list", help="all parameters with their values")
    get = sub.add_parser("get", help="one parameter")
    get.add_argument("name")
    set_ = sub.add_parser("set", help="set one parameter (the vehicle checks type and range)")
    set_.add_argument("name")
    set_.add_argument("value", type=float)
    save = sub.add_parser("save", help="all parameters to a file (QGroundControl .params format)")
    save.add_argument("file", type=Path)
    load = sub.add_parser("load", help="set every parameter of a file")
    load.add_argument("file", type=Path)
    for p in sub.choices.values():
        add_connection_arguments(p)


def _format_value(v) -> str:
    return str(int(v.value)) if v.param_type == mavlink.MAV_PARAM_TYPE_INT32 else f"{v.value:.9g}"


@_guarded
def run_param(args: argparse.Namespace) -> int:
    with _connect(args) as link:
        if args.action == "list":
            for v in link.param_list():
                print(f"{v.name:16s} {_format_value(v)}")
        elif args.action == "get":
            v = link.param_get(args.name.upper())
            print(f"{v.name} {_format_value(v)}")
        elif args.action == "set":
            return _set(link, args.name.upper(), args.value)
        elif args.action == "save":
            values = link.param_list()
            lines = ["# Onboard parameters (quadsitl)", "# Vehicle-Id Component-Id Name Value Type"]
            lines += [f"{link.target_system}\t{link.target_component}\t{v.name}\t{_format_value(v)}\t{v.param_type}"
                      for v in values]
            args.file.write_text("\n".join(lines) + "\n")
            print(f"saved {len(values)} parameters to {args.file}")
        elif args.action == "load":
            refused = 0
            for number, name, value in _read_params_file(args.file):
                if _set(link, name, value, quiet=True) != EXIT_OK:
                    print(f"{args.file}:{number}: {name} = {value:g} refused", file=sys.stderr)
                    refused += 1
            print(f"loaded {args.file}" + (f", {refused} refused" if refused else ""))
            return EXIT_REFUSED if refused else EXIT_OK
    return EXIT_OK


def _set(link: VehicleLink, name: str, value: float, quiet: bool = False) -> int:
    texts_from = len(link.statustexts())
    result = link.param_set(name, value)
    if result.accepted:
        if not quiet:
            print(f"{name} = {result.value:.9g}")
        return EXIT_OK
    reasons = [t.text for t in link.statustexts()[texts_from:]]
    if not quiet:
        print(f"error: {name} = {value:g} refused, still {result.value:.9g}: {'; '.join(reasons) or 'no reason'}",
              file=sys.stderr)
    return EXIT_REFUSED


def _read_params_file(path: Path) -> list[tuple[int, str, float]]:
    out = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) < 4:
            raise PlanFileError(path, str(number), "expected 'SYSID COMPID NAME VALUE [TYPE]'")
        try:
            out.append((number, fields[2], float(fields[3])))
        except ValueError:
            raise PlanFileError(path, str(number), f"value {fields[3]!r} is not a number") from None
    return out


# ---- paper-mission ----------------------------------------------------------------------------


def add_paper_mission_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--home", type=parse_geo_point, default=None, metavar="LAT,LON,ALT",
                        help="where r1 (the start and end) is; default: r1 of the emulator's default origin")
    parser.add_argument("--out", type=Path, default=Path("paper"), help="writes OUT.plan and OUT.waypoints")


def paper_mission_around(home: GeoPoint) -> list[PlanItem]:
    """The paper's r1..r9 as NAV_WAYPOINT items in GLOBAL_RELATIVE_ALT, r1 at ``home``."""
    frame = LocalFrame(home)
    r1 = PAPER_MISSION.home_m
    items = []
    for point, yaw_deg in zip(PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_deg, strict=True):
        geo = frame.geodetic_from_enu(tuple(p - o for p, o in zip(point, r1, strict=True)))
        heading = math.degrees(heading_ned_from_yaw_enu_rad(math.radians(yaw_deg)))
        items.append(PlanItem.waypoint(geo.lat_deg, geo.lon_deg, point[2] - r1[2], yaw_deg=heading))
    return items


def run_paper_mission(args: argparse.Namespace) -> int:
    home = args.home or LocalFrame(DEFAULT_ORIGIN).geodetic_from_enu(PAPER_MISSION.home_m)
    items = paper_mission_around(home)
    for suffix in (".plan", ".waypoints"):
        path = args.out.with_name(args.out.name + suffix)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_mission_file(path, items, home)
        print(f"wrote {path}")
    return EXIT_OK
