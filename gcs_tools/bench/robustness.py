"""Robustness figures for the autopilot's MAVLink edge: floods, bad input, lossy links (issue #6).

``python -m gcs_tools bench-robustness`` starts its own emulators on free loopback ports and prints:

- flood: the real-time attitude loop's period error p50 / p99 / max [ms] (``--stats``) with a hovering
  vehicle, without and then with 10,000 MAVLink messages per second into the autopilot's port (a mix
  of PARAM_REQUEST_READ, COMMAND_LONG with an unknown id, HEARTBEAT and garbage), in the same run;
  ATTITUDE rate and the longest HEARTBEAT gap at the client during each;
- fuzz: how many random / truncated / bit-flipped / bad-CRC frames per second the autopilot takes in;
- lossy: mission upload time through :mod:`gcs_tools.sitl.udp_proxy` at 0 / 10 / 20 % loss each way.

The pieces are a library too (the robustness tests use them): :func:`fuzz_frames` builds bad frames
from valid ones of every message type, :class:`Flooder` sends a paced mix on its own thread,
:class:`HeartbeatWatch` measures the longest gap between the autopilot's heartbeats, and
:func:`flying_emulator` starts a real-time emulator and hovers it. Everything is sent to 127.0.0.1 only.
"""

from __future__ import annotations

import argparse
import json
import random
import re
import signal
import socket
import statistics
import struct
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

LOOPBACK = "127.0.0.1"
FUZZ_SYSTEM_ID = 254  # a ground station other than the client's 255, so its replies are told apart
FUZZ_COMPONENT_ID = 191
# Messages whose random contents could change the autopilot's state legitimately (a signing key, a
# mission, a parameter, a command): kept out of the random-payload pool; the structured fuzz covers them.
STATEFUL_MESSAGE_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_SETUP_SIGNING, mavlink.MAVLINK_MSG_ID_MISSION_COUNT,
    mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, mavlink.MAVLINK_MSG_ID_PARAM_SET,
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT,
    mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
})
CORRUPTIONS = ("truncated", "bit_flip", "bad_crc", "garbage", "spliced", "bad_length")


# ---- frames --------------------------------------------------------------------------------------


def frame_v2(msg_id: int, payload: bytes, *, seq: int = 0, system_id: int = FUZZ_SYSTEM_ID,
             component_id: int = FUZZ_COMPONENT_ID) -> bytes:
    """A MAVLink 2 frame of ``payload`` with the CRC the dialect expects (trailing zeros trimmed, as senders do)."""
    cls = mavlink.mavlink_map[msg_id]
    payload = payload.rstrip(b"\x00") or b"\x00"
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, system_id, component_id,
                         msg_id & 0xFFFF, msg_id >> 16)
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def random_valid_frames(rng: random.Random, count: int,
                        exclude: frozenset[int] = STATEFUL_MESSAGE_IDS) -> list[bytes]:
    """``count`` well-formed frames (right length, right CRC) of every message type of the common dialect
    but ``exclude``, with random payload bytes: NaN and huge floats, any enum value, any target."""
    ids = sorted(i for i in mavlink.mavlink_map if i not in exclude)
    out = []
    for k in range(count):
        msg_id = ids[k % len(ids)]
        size = mavlink.mavlink_map[msg_id].unpacker.size
        out.append(frame_v2(msg_id, rng.randbytes(size), seq=k, system_id=rng.randrange(1, 256),
                            component_id=rng.randrange(256)))
    return out


def corrupt(frame: bytes, rng: random.Random, how: str | None = None) -> bytes:
    """``frame`` damaged one way (``how``, default a random one of :data:`CORRUPTIONS`)."""
    how = how or rng.choice(CORRUPTIONS)
    data = bytearray(frame)
    if how == "truncated":
        return bytes(data[:rng.randrange(1, len(data))])
    if how == "bit_flip":
        for _ in range(rng.randrange(1, 4)):
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
        return bytes(data)
    if how == "bad_crc":
        data[-1] ^= rng.randrange(1, 256)
        return bytes(data)
    if how == "garbage":  # random bytes, often with a start marker so the parser tries to read a frame
        junk = bytearray(rng.randbytes(rng.randrange(1, 300)))
        for _ in range(rng.randrange(0, 4)):
            junk[rng.randrange(len(junk))] = rng.choice((0xFD, 0xFE))
        return bytes(junk)
    if how == "spliced":  # the head of one frame followed by the tail of itself shifted: misaligned frames
        cut = rng.randrange(1, len(data))
        return bytes(data[:cut] + data[rng.randrange(len(data)):])
    if how == "bad_length":  # a length byte that disagrees with the bytes that follow
        data[1] = rng.randrange(256)
        return bytes(data)
    raise ValueError(f"unknown corruption {how!r}; known: {CORRUPTIONS}")


def fuzz_frames(rng: random.Random, count: int, *, pool_size: int = 4000, valid_share: float = 0.05) -> list[bytes]:
    """``count`` datagrams: mostly corrupted frames (:func:`corrupt`) of a pool of valid ones of every
    message type, and ``valid_share`` of the valid ones themselves (random contents, right CRC)."""
    pool = random_valid_frames(rng, pool_size)
    out = []
    for _ in range(count):
        frame = rng.choice(pool)
        out.append(frame if rng.random() < valid_share else corrupt(frame, rng))
    return out


def flood_mix(rng: random.Random, count: int, system_id: int, param_names: Sequence[str]) -> list[bytes]:
    """The flood's datagrams, a quarter each: PARAM_REQUEST_READ of a real parameter, COMMAND_LONG with an
    unknown command id (31999), a ground-station HEARTBEAT, and garbage bytes."""
    encoder = mavlink.MAVLink(None, FUZZ_SYSTEM_ID, FUZZ_COMPONENT_ID)
    out = []
    for k in range(count):
        kind = k % 4
        if kind == 0:
            name = rng.choice(param_names).encode()
            out.append(mavlink.MAVLink_param_request_read_message(system_id, 1, name, -1).pack(encoder))
        elif kind == 1:
            out.append(mavlink.MAVLink_command_long_message(system_id, 1, 31999, 0, 1, 2, 3, 4, 5, 6, 7)
                       .pack(encoder))
        elif kind == 2:
            out.append(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                         mavlink.MAV_STATE_ACTIVE, 3).pack(encoder))
        else:
            out.append(rng.randbytes(rng.randrange(8, 64)))
    return out


@dataclass(frozen=True)
class SendResult:
    datagrams: int
    bytes_sent: int
    seconds: float
    send_errors: int  # ENOBUFS / EAGAIN: the kernel buffer was full, the datagram was not sent

    @property
    def datagrams_per_s(self) -> float:
        return self.datagrams / self.seconds if self.seconds > 0 else 0.0


def send_all(frames: Sequence[bytes], address: tuple[str, int], *, batch: int = 500, pause_s: float = 0.002,
             deadline_s: float = 60.0) -> SendResult:
    """Send every datagram to ``address`` (loopback only) as fast as a bounded loop allows: ``batch`` at a
    time, ``pause_s`` between batches so the receiver's socket buffer is not simply overrun; stops at
    ``deadline_s`` [s] wall."""
    if address[0] != LOOPBACK:
        raise ValueError(f"only {LOOPBACK} is allowed, not {address[0]}")
    sent = nbytes = errors = 0
    started = time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LOOPBACK, 0))
        for start in range(0, len(frames), batch):
            if time.monotonic() - started > deadline_s:
                break
            for frame in frames[start:start + batch]:
                try:
                    sock.sendto(frame, address)
                    sent += 1
                    nbytes += len(frame)
                except OSError:
                    errors += 1
            time.sleep(pause_s)
    return SendResult(sent, nbytes, time.monotonic() - started, errors)


class Flooder:
    """Sends ``frames`` round-robin to ``address`` at ``rate_msgs_s`` on its own thread (batches every
    ``batch_period_s`` on absolute deadlines, so the rate holds); a context manager."""

    def __init__(self, frames: Sequence[bytes], address: tuple[str, int], rate_msgs_s: float = 10_000.0,
                 batch_period_s: float = 0.005) -> None:
        if address[0] != LOOPBACK:
            raise ValueError(f"only {LOOPBACK} is allowed, not {address[0]}")
        self.frames = list(frames)
        self.address = address
        self.rate_msgs_s = rate_msgs_s
        self.batch_period_s = batch_period_s
        self.sent = 0
        self.send_errors = 0
        self.started_s = self.stopped_s = 0.0
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((LOOPBACK, 0))
        self._thread = threading.Thread(target=self._run, name="flooder", daemon=True)

    def __enter__(self) -> Flooder:
        self.started_s = time.monotonic()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.stopped_s = time.monotonic()
        self._sock.close()

    @property
    def achieved_rate_msgs_s(self) -> float:
        end = self.stopped_s or time.monotonic()
        return self.sent / (end - self.started_s) if end > self.started_s else 0.0

    def _run(self) -> None:
        i, n = 0, len(self.frames)
        due = time.monotonic()
        owed = 0.0
        while not self._stop.is_set():
            owed += self.rate_msgs_s * self.batch_period_s
            for _ in range(int(owed)):
                try:
                    self._sock.sendto(self.frames[i % n], self.address)
                    self.sent += 1
                except OSError:
                    self.send_errors += 1
                i += 1
            owed -= int(owed)
            due += self.batch_period_s
            delay = due - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -1.0:  # far behind (a stalled machine): do not burst to catch up
                due = time.monotonic()


# ---- watching the autopilot ----------------------------------------------------------------------


class HeartbeatWatch:
    """The longest wall-clock gap [s] between the autopilot's HEARTBEATs while it is open (counting from
    the start of the window and to its end, so silence at either end counts)."""

    def __init__(self, link) -> None:
        self._link = link
        self._sub = None
        self.opened_s = self.closed_s = 0.0
        self.arrivals_s: list[float] = []

    def __enter__(self) -> HeartbeatWatch:
        self._sub = self._link.subscribe("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
        self.opened_s = time.monotonic()
        return self

    def __exit__(self, *exc) -> None:
        self.closed_s = time.monotonic()
        self.arrivals_s = [s.wall_s for s in self._sub.drain()]
        self._sub.close()

    @property
    def count(self) -> int:
        return len(self.arrivals_s)

    @property
    def max_gap_s(self) -> float:
        times = [self.opened_s, *self.arrivals_s, self.closed_s]
        return max(b - a for a, b in zip(times, times[1:]))


def message_rate_hz(link, msg_type: str, window_s: float) -> float:
    """Messages of ``msg_type`` per wall second over the next ``window_s`` [s]."""
    with link.subscribe(msg_type) as sub:
        time.sleep(window_s)
        stamps = [s.wall_s for s in sub.drain()]
    if len(stamps) < 2:
        return 0.0
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


_FROM_PORT = re.compile(r"mavlink=\S*?\(from :(\d+)\)")


def autopilot_port(emulator) -> int:
    """The UDP port the autopilot sends from (and reads on) on its API link, from its READY line; the
    target of the fuzz and the flood. ``emulator``: a pytest-plugin vehicle or a launcher Emulator."""
    process = getattr(emulator, "process", emulator)
    for child in process.children:
        if child.name == "fcu" and child.ready_line:
            found = _FROM_PORT.search(child.ready_line)
            if found:
                return int(found.group(1))
    raise RuntimeError("no autopilot READY line with its MAVLink port")


def fcu_log(log_dir: Path) -> str:
    """The autopilot's log output so far."""
    return "\n".join(p.read_text(errors="replace") for p in sorted(Path(log_dir).glob("fcu-*.log")))


def crash_lines(log_text: str) -> list[str]:
    """Lines of an autopilot log that say it mishandled a message or crashed."""
    return [line for line in log_text.splitlines() if "Traceback" in line or "error handling" in line]


def stop_and_read_stats(vehicle, stats_path: Path, timeout_s: float = 5.0) -> dict:
    """SIGTERM the autopilot (a clean stop writes ``--stats``) and return the figures."""
    vehicle.kill_autopilot(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while not stats_path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    return json.loads(stats_path.read_text())


def hover(link, altitude_m: float = 2.0, timeout_s: float = 20.0) -> None:
    """Arm, take off (MIS_TAKEOFF_ALT) and wait until the vehicle is above ``altitude_m`` [m]."""
    link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, timeout_s=10.0)
    link.arm()
    link.takeoff()
    link.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -altitude_m, timeout_s=timeout_s)


@contextmanager
def flying_emulator(directory: Path, stats_path: Path | None = None, *, lockstep: bool = False,
                    ready_timeout_s: float = 20.0) -> Iterator[tuple[object, object]]:
    """A real-time emulator (on free loopback ports, ``--stats`` to ``stats_path``) with a client link and
    the vehicle hovering; both stopped on exit. Yields ``(vehicle, link)``."""
    from gcs_tools.client import connect
    from gcs_tools.sitl.pytest_plugin import start_emulator

    fcu_args = ("--stats", str(stats_path)) if stats_path is not None else ()
    vehicle = start_emulator(Path(directory), ready_timeout_s, lockstep=lockstep, fcu_args=fcu_args)
    try:
        with connect(vehicle.mavlink_url, system_id=vehicle.system_id, timeout_s=15.0) as link:
            hover(link)
            yield vehicle, link
    finally:
        vehicle.process.stop()


# ---- the benchmark ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FloodFigures:
    baseline: dict  # the real-time loop's JitterReport fields without a flood
    flooded: dict  # with the flood
    flood_rate_msgs_s: float
    attitude_hz_baseline: float
    attitude_hz_flooded: float
    heartbeat_gap_baseline_s: float
    heartbeat_gap_flooded_s: float
    link_stats: dict  # the autopilot's MAVLink counters at the end of the flooded run
    flood_sent: int  # datagrams the flooder sent
    alive: bool  # the autopilot was still running when the flood ended
    crash_lines: tuple[str, ...]  # "Traceback" / "error handling" lines of the flooded run's log


def _jitter_since(stats_path: Path) -> dict:
    return json.loads(stats_path.read_text()).get("realtime", {})


def run_flood(directory: Path, *, rate_msgs_s: float = 10_000.0, duration_s: float = 10.0,
              seed: int = 6) -> FloodFigures:
    """Two real-time emulators one after the other (the loop's statistics cover a whole run): hover for
    ``duration_s`` without, then with, the flood; returns both runs' figures."""
    results = {}
    for phase in ("baseline", "flooded"):
        stats_path = directory / f"{phase}-stats.json"
        with flying_emulator(directory / phase, stats_path) as (vehicle, link):
            names = [p.name for p in link.param_list()]
            frames = flood_mix(random.Random(seed), 4000, vehicle.system_id, names)
            address = (LOOPBACK, autopilot_port(vehicle))
            rate = 0.0
            with HeartbeatWatch(link) as watch:
                if phase == "flooded":
                    with Flooder(frames, address, rate_msgs_s) as flood:
                        attitude_hz = message_rate_hz(link, "ATTITUDE", duration_s)
                    rate = flood.achieved_rate_msgs_s
                else:
                    attitude_hz = message_rate_hz(link, "ATTITUDE", duration_s)
            alive = all(c.process.poll() is None for c in vehicle.process.children if c.name == "fcu")
            stats = stop_and_read_stats(vehicle, stats_path)
            sent = flood.sent if phase == "flooded" else 0
            results[phase] = (stats.get("realtime", {}), attitude_hz, watch.max_gap_s, rate, stats.get("mavlink", {}),
                              sent, alive, tuple(crash_lines(fcu_log(vehicle.log_dir))))
    b, f = results["baseline"], results["flooded"]
    return FloodFigures(b[0], f[0], f[3], b[1], f[1], b[2], f[2], f[4], f[5], f[6] and b[6], f[7] + b[7])


def run_fuzz_throughput(directory: Path, *, frames: int = 100_000, seed: int = 6) -> tuple[SendResult, dict]:
    """Send ``frames`` fuzz datagrams into a hovering real-time autopilot; the send figures and its link stats."""
    stats_path = directory / "fuzz-stats.json"
    datagrams = fuzz_frames(random.Random(seed), frames)
    with flying_emulator(directory / "fuzz", stats_path) as (vehicle, _link):
        result = send_all(datagrams, (LOOPBACK, autopilot_port(vehicle)), batch=100, pause_s=0.003)
        time.sleep(0.5)
        stats = stop_and_read_stats(vehicle, stats_path)
    return result, stats


def run_lossy_uploads(directory: Path, *, losses: Sequence[float] = (0.0, 0.1, 0.2), repeats: int = 3,
                      seed: int = 6, settle_s: float = 0.3) -> tuple[dict[float, list[float]], list[str]]:
    """Upload the paper's mission (a different altitude each time) through the proxy at each loss (each
    way, with 5 % duplication and reordering), the client library's default retries; upload wall times
    [s] per loss (a failure as NaN) and the failures' messages. ``settle_s`` [s] between uploads lets
    late datagrams of the last one arrive."""
    from gcs_tools.client import MavlinkClientError, PlanItem, connect, paper_mission_items
    from gcs_tools.sitl.pytest_plugin import start_emulator
    from gcs_tools.sitl.udp_proxy import Impairment, UdpProxy

    base = paper_mission_items()
    times: dict[float, list[float]] = {}
    failures: list[str] = []
    for k, loss in enumerate(losses):
        impairment = Impairment(loss=loss, duplicate=0.05 if loss else 0.0, reorder=0.05 if loss else 0.0)
        with UdpProxy(to_client=impairment, to_vehicle=impairment, seed=seed + k) as proxy:
            vehicle = start_emulator(directory / f"lossy-{k}", lockstep=False,
                                     fcu_args=("--api-port", str(proxy.vehicle_port)))
            try:
                with connect(proxy.client_url, system_id=vehicle.system_id, timeout_s=15.0) as link:
                    for r in range(repeats):
                        items = [PlanItem.waypoint(p.x, p.y, p.z + 0.5 * (r + 1), yaw_deg=p.p4) for p in base]
                        started = time.monotonic()
                        try:
                            link.upload_mission(items)
                            times.setdefault(loss, []).append(time.monotonic() - started)
                        except MavlinkClientError as exc:
                            times.setdefault(loss, []).append(float("nan"))
                            failures.append(f"{loss:.0%} loss: {exc}")
                        time.sleep(settle_s)
            finally:
                vehicle.process.stop()
    return times, failures


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--flood-rate", type=float, default=10_000.0, help="flood messages per second (default 10000)")
    parser.add_argument("--flood-duration", type=float, default=10.0, help="seconds of hover per phase (default 10)")
    parser.add_argument("--fuzz-frames", type=int, default=100_000, help="fuzz datagrams (default 100000)")
    parser.add_argument("--repeats", type=int, default=5, help="lossy uploads per loss level (default 5)")
    parser.add_argument("--seed", type=int, default=6)
    parser.add_argument("--only", choices=("flood", "fuzz", "lossy"), action="append",
                        help="run only these parts (repeatable; default all)")


def _jitter_line(name: str, r: dict) -> str:
    if not r:
        return f"  {name:<9} no real-time loop figures"
    return (f"  {name:<9} period error p50 {r['period_error_p50_ms']:.3f} ms  p99 {r['period_error_p99_ms']:.3f} ms  "
            f"max {r['period_error_max_ms']:.3f} ms  ({r['ticks']} ticks, {r['overruns']} overruns)")


def run(args: argparse.Namespace) -> int:
    parts = args.only or ["flood", "fuzz", "lossy"]
    with tempfile.TemporaryDirectory(prefix="bench-robustness-") as tmp:
        directory = Path(tmp)
        if "flood" in parts:
            f = run_flood(directory, rate_msgs_s=args.flood_rate, duration_s=args.flood_duration, seed=args.seed)
            print(f"flood: {f.flood_rate_msgs_s:.0f} msg/s for {args.flood_duration:g} s into a hovering real-time "
                  f"autopilot (500 Hz attitude loop, target p99 < 1 ms)")
            print(_jitter_line("baseline", f.baseline))
            print(_jitter_line("flooded", f.flooded))
            print(f"  ATTITUDE at the client {f.attitude_hz_baseline:.1f} Hz -> {f.attitude_hz_flooded:.1f} Hz; "
                  f"longest HEARTBEAT gap {f.heartbeat_gap_baseline_s:.2f} s -> {f.heartbeat_gap_flooded_s:.2f} s")
            s = f.link_stats
            print(f"  autopilot link: {f.flood_sent} flood datagrams sent; received {s.get('received')} messages, "
                  f"bad frames {s.get('bad_frames')}, dropped (queue full) {s.get('dropped')}, sent {s.get('sent')}; "
                  f"alive {f.alive}, crash lines {len(f.crash_lines)}")
        if "fuzz" in parts:
            result, stats = run_fuzz_throughput(directory, frames=args.fuzz_frames, seed=args.seed)
            link = stats.get("mavlink", {})
            taken = link.get("received", 0) + link.get("bad_frames", 0)
            print(f"fuzz: {result.datagrams} datagrams in {result.seconds:.2f} s ({result.datagrams_per_s:.0f}/s sent, "
                  f"{result.send_errors} not sent); autopilot: {link.get('received')} messages + "
                  f"{link.get('bad_frames')} bad frames counted ({taken / result.seconds:.0f}/s), "
                  f"dropped {link.get('dropped')}")
            print(_jitter_line("fuzzed", stats.get("realtime", {})))
        if "lossy" in parts:
            times, failures = run_lossy_uploads(directory, repeats=args.repeats, seed=args.seed)
            print("lossy: the paper's mission (9 items) uploaded through the proxy (loss each way, 5 % dup, 5 % reorder)")
            for loss, values in times.items():
                ok = [v for v in values if v == v]
                median = f"{statistics.median(ok):.3f} s" if ok else "-"
                print(f"  loss {loss:4.0%}: median {median}, all {', '.join(f'{v:.3f}' for v in values)} s, "
                      f"{len(values) - len(ok)} failed")
            for failure in failures:
                print(f"  failed: {failure}")
    return 0
