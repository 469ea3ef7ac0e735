"""Live Rerun telemetry of the autopilot, and recordings to replay: ``--rerun off | save:FILE | connect:URL | serve``.

Logging never costs the control loop: at the position rate (100 Hz) the loop thread builds one
:class:`FlightSample` of floats and copies it into a preallocated ring of rows (a few
microseconds); a flusher thread hands what accumulated every ``flush_period_s`` (0.2 s wall) as
raw bytes to a sink process (``python -m fcu.rerun_log``), which sends each batch with
``send_columns``, one call per entity (0.17 us per scalar against 34 us per ``log`` call,
docs/field-notes.md). The sink is a process, not a thread, because building Rerun's columns is
Python work that holds the GIL for milliseconds per batch: measured in-process, it doubled the
500 Hz loop's p99 period error. A full ring drops its oldest row and counts it rather than block
the loop; nothing raised in here reaches the loop (errors are counted, logged once).

Entities, per vehicle under ``vehicle/<instance>/``, on the ``sim_time`` timeline (vehicle time):

- ``world/vehicle``           Transform3D: position [m, ENU] and attitude; ``world/vehicle/shape`` a
                              static quadrotor (arms, rotor discs, body axes)
- ``world/path``              Points3D: where the vehicle was (the 3D view shows all up to the cursor)
- ``world/desired``           Points3D: the reference position [m]
- ``world/desired_path``      LineStrips3D: the planned reference, sent when the plan changes
- ``world/waypoints``         Points3D with labels: the mission items (or the scripted waypoints)
- ``world/target``            Points3D: the item being flown to (else the plan's end point)
- ``error/position``          x_des - x per axis and |x_des - x| [m]
- ``error/velocity``          v_des - v per axis and the norm [m/s]
- ``euler``                   roll, pitch, yaw (Z-X-Y, Eq. 2) and the desired ones [deg]
- ``body_rate``               p, q, r and the desired ones [rad/s]
- ``rotors``                  Omega_1..4 sent and the design range [rad/s]
- ``wrench/thrust`` ``wrench/torque``   u1 [N] and U2 [N m]
- ``sliding/position`` ``sliding/attitude``   S and phi(t) per axis (Eq. 13, 19), SMC and hybrid only
- ``disturbance``             Delta_1 (Eq. 30) the autopilot forwards (SIM_DIST_AMP, SIM_DIST_FREQ)
  [m/s^2]; a vehicle started with its own ``--disturbance`` does not tell the autopilot
- ``log``                     TextLog: every STATUSTEXT (modes, arming, rejections, failsafes),
                              mission items reached, loop overruns, the recorder's own drops

Several vehicles share one recording when every autopilot uses the same recording id (``sitl``
passes one); each sends the same blueprint (3D view, error plots, rotor plots, the log) naming
all of them. ``serve`` starts the ``rerun`` CLI's web viewer bound to 127.0.0.1 in its own
process group, with its config, data and cache (and so its analytics state, disabled) in a
private directory, and ends the group on close.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from fcu.core.modes import Mode
from fcu.core.navigator import ItemReached
from quadrotor.rotation import euler_zxy_from_rotation, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import along_diagonal

log = logging.getLogger("fcu.rerun")

APPLICATION_ID = "quadsitl"
TIMELINE = "sim_time"  # as gcs_tools.studies.recording
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090

# ---- the spec ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RerunSpec:
    """Where the telemetry goes: ``off``, ``save`` (target: a .rrd path), ``connect`` (target: a viewer's
    gRPC URL) or ``serve`` (a web viewer started here on 127.0.0.1, gRPC and page ports)."""

    kind: str
    target: str = ""
    grpc_port: int = DEFAULT_GRPC_PORT
    web_port: int = DEFAULT_WEB_PORT

    @property
    def enabled(self) -> bool:
        return self.kind != "off"


def parse_spec(text: str) -> RerunSpec:
    """``off | save:FILE.rrd | connect:URL | serve[:GRPC_PORT[:WEB_PORT]]``; ValueError says what is allowed."""
    kind, _, rest = text.partition(":")
    if kind == "off" and not rest:
        return RerunSpec("off")
    if kind == "save" and rest:
        return RerunSpec("save", rest)
    if kind == "connect" and rest:
        if not _loopback_url(rest):
            raise ValueError(f"--rerun connect:{rest}: only a viewer on 127.0.0.1 or localhost is allowed")
        return RerunSpec("connect", rest)
    if kind == "serve":
        ports = [p for p in rest.split(":") if p] if rest else []
        try:
            numbers = [int(p) for p in ports]
        except ValueError:
            numbers = []
        if len(numbers) == len(ports) <= 2 and all(0 < n < 65536 for n in numbers):
            grpc, web = (numbers + [DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT][len(numbers):])[:2]
            return RerunSpec("serve", grpc_port=grpc, web_port=web)
    raise ValueError(f"--rerun {text!r}: expected off, save:FILE.rrd, connect:URL (e.g. "
                     f"connect:rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy) or serve[:GRPC_PORT[:WEB_PORT]]")


def _loopback_url(url: str) -> bool:
    host = url.split("://", 1)[-1].split("/", 1)[0].rsplit(":", 1)[0]
    return host in ("127.0.0.1", "localhost", "[::1]")


def grpc_url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def viewer_page_url(grpc_port: int, web_port: int) -> str:
    """The page to open in a browser: the web viewer, told where the data is."""
    return f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy"


def new_recording_id() -> str:
    return str(uuid.uuid4())


# ---- the web viewer ------------------------------------------------------------------------------


def rerun_cli() -> str:
    """The ``rerun`` CLI of this environment (next to the interpreter), else the one on PATH."""
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else (shutil.which("rerun") or "rerun")


class WebViewer:
    """``rerun --serve-web`` on 127.0.0.1 in its own process group, analytics off; a context manager.

    ``home`` keeps the CLI's config, data and cache (XDG dirs), so nothing lands in the user's home
    and ``rerun analytics disable`` is in force there before the viewer starts."""

    def __init__(self, grpc_port: int, web_port: int, home: Path) -> None:
        self.grpc_port, self.web_port, self.home = grpc_port, web_port, home
        self.process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return viewer_page_url(self.grpc_port, self.web_port)

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.grpc_port)

    def environment(self) -> dict[str, str]:
        env = dict(os.environ)
        for var, sub in (("XDG_CONFIG_HOME", "config"), ("XDG_DATA_HOME", "data"), ("XDG_CACHE_HOME", "cache")):
            path = self.home / sub
            path.mkdir(parents=True, exist_ok=True)
            env[var] = str(path)
        return env

    def start(self, timeout_s: float = 20.0) -> WebViewer:
        env = self.environment()
        subprocess.run([rerun_cli(), "analytics", "disable"], env=env, stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30, check=False)
        self.process = subprocess.Popen(
            [rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--port", str(self.grpc_port),
             "--web-viewer-port", str(self.web_port)],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while not (_listening(self.grpc_port) and _listening(self.web_port)):
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"the rerun web viewer did not start on 127.0.0.1:{self.grpc_port} / "
                                   f":{self.web_port} (ports in use?)")
            time.sleep(0.05)
        return self

    def stop(self, grace_s: float = 2.0) -> None:
        """End the viewer's whole process group (the CLI wrapper leaves its native child otherwise)."""
        process, self.process = self.process, None
        if process is None:
            return
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(process.pid, sig)
            except (ProcessLookupError, PermissionError):
                break
            try:
                process.wait(grace_s)
            except subprocess.TimeoutExpired:
                continue
            if sig == signal.SIGTERM:
                try:
                    os.killpg(process.pid, signal.SIGKILL)  # anything left in its group
                except (ProcessLookupError, PermissionError):
                    pass
            break

    def __enter__(self) -> WebViewer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _listening(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


# ---- the sample --------------------------------------------------------------------------------

_FIELDS = (
    "t_s", "mission_seq",
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz",
    "x_des_m", "y_des_m", "z_des_m", "vx_des_m_s", "vy_des_m_s", "vz_des_m_s",
    "roll_rad", "pitch_rad", "yaw_rad", "roll_des_rad", "pitch_des_rad", "yaw_des_rad",
    "p_rad_s", "q_rad_s", "r_rad_s", "p_des_rad_s", "q_des_rad_s", "r_des_rad_s",
    "rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s", "rotor4_rad_s",
    "thrust_n", "torque_x_nm", "torque_y_nm", "torque_z_nm",
    "s_pos_x", "s_pos_y", "s_pos_z", "phi_pos_x", "phi_pos_y", "phi_pos_z",
    "s_att_x", "s_att_y", "s_att_z", "phi_att_x", "phi_att_y", "phi_att_z",
    "dist_x_m_s2", "dist_y_m_s2", "dist_z_m_s2",
)
FlightSample = NamedTuple("FlightSample", [(name, float) for name in _FIELDS])
FlightSample.__doc__ = """One position-rate sample of a flight, plain floats (NaN where a value does not apply: on the
ground, or sliding terms of a controller without them); SI units as in the names, ENU/FLU, angles [rad]."""
COLUMN = {name: i for i, name in enumerate(_FIELDS)}
_NAN3 = (math.nan, math.nan, math.nan)
_NAN_SLIDING = (math.nan,) * 12
_GROUND_MODES = (Mode.DISARMED, Mode.IDLE)


def flight_sample(t_s: float, state: VehicleState, rotor_speed_rad_s: Sequence[float], autopilot) -> FlightSample:
    """The sample of this tick from the autopilot's loop (its last position-loop reference and target)."""
    loop = autopilot.loop
    flying = autopilot.supervisor.mode not in _GROUND_MODES
    ref = loop.reference if flying else None
    target = loop.target if flying else None
    wrench = loop.wrench if flying else None
    diag = loop.controller.diagnostics() if flying else None
    euler = euler_zxy_from_rotation(rotation_from_quat(state.attitude))
    params = autopilot.params
    amplitude = params.get("SIM_DIST_AMP")
    # Eq. 30 as forwarded to the vehicle (AutopilotNode.forward_to_vehicle): |A| / sqrt(3) on each axis, phase 0.
    dist = along_diagonal(amplitude).x * math.sin(params.get("SIM_DIST_FREQ") * t_s) if amplitude else 0.0
    return FlightSample(
        t_s, float(autopilot.navigator.current_seq), *state.position_m, *state.velocity_m_s, *state.attitude,
        *(ref.position if ref is not None else _NAN3), *(ref.velocity if ref is not None else _NAN3),
        *euler, *(target.euler_zxy if target is not None else _NAN3),
        *state.body_rate_rad_s, *(target.body_rate_rad_s if target is not None else _NAN3),
        *rotor_speed_rad_s,
        float(wrench.thrust_n) if wrench is not None else math.nan, *(wrench.torque_nm if wrench is not None else _NAN3),
        *((*diag.position_surface, *diag.position_layer, *diag.attitude_surface, *diag.attitude_layer)
          if diag is not None else _NAN_SLIDING),
        dist, dist, dist)


class SampleRing:
    """A preallocated ring of rows: ``push`` never blocks for long nor grows; when full it overwrites the
    oldest row and counts it in ``dropped``. ``take`` hands the rows since the last take, in order."""

    def __init__(self, capacity: int, width: int) -> None:
        self._rows = np.full((capacity, width), np.nan)
        self._capacity = capacity
        self._written = 0  # rows pushed, ever
        self._taken = 0  # rows taken or dropped, ever
        self.dropped = 0
        self.last_time_s = 0.0  # the first column of the latest row
        self._lock = threading.Lock()

    def push(self, row: Sequence[float]) -> None:
        with self._lock:
            self._rows[self._written % self._capacity] = row
            self.last_time_s = row[0]
            self._written += 1
            if self._written - self._taken > self._capacity:
                self._taken += 1
                self.dropped += 1

    def take(self) -> np.ndarray:
        with self._lock:
            start, stop = self._taken, self._written
            self._taken = stop
            idx = np.arange(start, stop) % self._capacity
            return self._rows[idx]  # fancy indexing copies


# ---- the recorder (in the autopilot process) --------------------------------------------------------

# Messages to the sink process on its stdin: kind (1 byte), payload length (u32), payload.
_HEADER = struct.Struct("<cI")
_SETUP, _ROWS, _TEXTS, _PLAN = b"S", b"R", b"T", b"P"
SAVE_COALESCE_S = 1.0  # a file is not watched live: rows go to it in batches of up to 1 s of wall time
_PATH_SAMPLES = 300  # points of a planned reference's line strip
_PATH_CHUNK = 25  # sampled this many at a time, the GIL given back in between


@dataclass
class RecorderStats:
    samples: int = 0  # pushed by the loop
    sent: int = 0  # handed to the sink process
    errors: int = 0  # exceptions caught (loop side and flusher side)
    flushes: int = 0
    flush_s_total: float = 0.0  # wall time of the flusher thread per batch, in this process [s]
    flush_s_max: float = 0.0


class FlightRecorder:
    """The autopilot's Rerun telemetry for one vehicle (see the module docstring); a context manager.

    Loop side: :meth:`record` (position rate), :meth:`text` (the edge's text sink), :meth:`events`.
    A flusher thread hands batches to ``sink`` (the sink process's stdin) every ``flush_period_s``;
    a blocked pipe blocks only that thread (the GIL is free meanwhile) and the ring then drops."""

    def __init__(self, sink: BinaryIO, instance: int, autopilot, *, capacity: int = 8192,
                 flush_period_s: float = 0.2, on_close: Callable[[], None] | None = None, where: str = "") -> None:
        self.sink = sink
        self.instance = instance
        self.autopilot = autopilot
        self.where = where  # the sink, for a person: the file, the viewer's URL
        self.flush_period_s = flush_period_s
        self.stats = RecorderStats()
        self._ring = SampleRing(capacity, len(_FIELDS))
        self._texts: deque[tuple[float, str, str]] = deque()  # (vehicle time [s], level, text); thread-safe
        self._plan: tuple[object, float] | None = None  # the latest planned reference, for the flusher
        self._plan_sent: tuple[object, float] | None = None
        self._last_overruns = 0
        self._error_logged = False
        self._drops_said = 0  # drops already told in the log
        self._on_close = on_close
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rerun-flush", daemon=True)
        self._started = False

    @property
    def dropped(self) -> int:
        return self._ring.dropped

    # ---- loop side (must never raise, must stay cheap) ---------------------------------------

    def record(self, t_s: float, state: VehicleState, rotor_speed_rad_s: Sequence[float], overruns: int = 0) -> None:
        """One position-rate sample (control thread): build it, copy it into the ring, note a new plan."""
        try:
            self._ring.push(flight_sample(t_s, state, rotor_speed_rad_s, self.autopilot))
            self.stats.samples += 1
            planned = self.autopilot.navigator.planned_reference
            if self._plan is None or planned[0] is not self._plan[0] or planned[1] != self._plan[1]:
                self._plan = planned
            if overruns > self._last_overruns:
                self._texts.append((t_s, "WARN", f"Loop overruns: {overruns - self._last_overruns} more, "
                                                 f"{overruns} in all"))
                self._last_overruns = overruns
        except Exception:
            self._failed("recording a sample")

    def text(self, t_s: float, severity: int, text: str) -> None:
        """The MAVLink edge's text sink: every STATUSTEXT (MAV_SEVERITY 0 emergency .. 7 debug)."""
        level = ("CRITICAL" if severity <= 2 else "ERROR" if severity == 3 else "WARN" if severity == 4
                 else "INFO" if severity <= 6 else "DEBUG")
        self._texts.append((t_s, level, text))

    def events(self, t_s: float, events: Sequence[object]) -> None:
        """The tick's events that send no STATUSTEXT: mission items reached."""
        for event in events:
            if isinstance(event, ItemReached):
                self._texts.append((t_s, "INFO", f"Mission item {event.seq} reached"))

    def _failed(self, what: str) -> None:
        self.stats.errors += 1
        if not self._error_logged:
            self._error_logged = True
            log.exception("rerun recorder: error %s (counted, logged once; the loop goes on)", what)

    # ---- lifetime ----------------------------------------------------------------------------

    def start(self) -> FlightRecorder:
        self._texts.append((0.0, "INFO", f"Recording vehicle {self.instance}, controller "
                                         f"{self.autopilot.loop.controller.name}"))
        self._started = True
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the flusher, hand over the rest, close the pipe (the sink then flushes and exits)."""
        self._stop.set()
        if self._started:
            self._thread.join(10.0)
        self._flush()
        try:
            self.sink.close()
        except OSError:
            self._failed("closing the pipe to the sink")
        if self._on_close is not None:
            self._on_close()
        s = self.stats
        log.info("rerun recorder: %d samples handed to the sink, %d dropped, %d errors; %d batches, "
                 "%.3f ms mean and %.3f ms max of this process's time per batch", s.sent, self.dropped, s.errors,
                 s.flushes, 1e3 * s.flush_s_total / max(s.flushes, 1), 1e3 * s.flush_s_max)

    def __enter__(self) -> FlightRecorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- flusher side ------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.wait(self.flush_period_s):
            self._flush()

    def _send(self, kind: bytes, payload: bytes) -> None:
        self.sink.write(_HEADER.pack(kind, len(payload)) + payload)

    def _flush(self) -> None:
        started = time.perf_counter()
        try:
            self._send_plan()
            rows = self._ring.take()
            if len(rows):
                self._send(_ROWS, rows.tobytes())
                self.stats.sent += len(rows)
            texts = [self._texts.popleft() for _ in range(len(self._texts))]
            if texts:
                self._send(_TEXTS, json.dumps(texts).encode())
            self.sink.flush()
        except (BrokenPipeError, ValueError):
            self._failed("handing a batch to the sink (it has gone)")
        except Exception:
            self._failed("handing a batch to the sink")
        if self.dropped > self._drops_said:
            self._texts.append((self._ring.last_time_s, "WARN", f"Rerun recorder: {self.dropped - self._drops_said} "
                                                                f"samples dropped (sink slower than the loop)"))
            if not self._drops_said:
                log.warning("rerun recorder: the sink is slower than the loop; oldest samples dropped (counted)")
            self._drops_said = self.dropped
        elapsed = time.perf_counter() - started
        s = self.stats
        s.flushes += 1
        s.flush_s_total += elapsed
        s.flush_s_max = max(s.flush_s_max, elapsed)

    def _send_plan(self) -> None:
        """A new planned reference: its line strip (sampled here, a chunk at a time), waypoints, passes."""
        plan = self._plan
        if plan is None or plan is self._plan_sent:
            return
        self._plan_sent = plan
        source, start_s = plan
        duration_s = float(getattr(source, "duration_s", 0.0))
        strip = []
        if duration_s > 0.0:
            for k in range(_PATH_SAMPLES):
                strip.append(tuple(source.position_at(duration_s * k / (_PATH_SAMPLES - 1))))
                if k % _PATH_CHUNK == 0:
                    time.sleep(0)  # let the control thread have the GIL
        passes = getattr(source, "passes", None)
        if passes is not None:
            waypoints = [(tuple(p.position_m), f"item {p.seq}", p.seq) for p in passes]
        elif hasattr(source, "waypoints_m"):
            waypoints = [(tuple(w), f"r{i + 1}", -1) for i, w in enumerate(source.waypoints_m)]
        else:
            waypoints = []
        end = tuple(source.position_at(duration_s))
        self._send(_PLAN, json.dumps({"start_s": start_s, "strip": strip, "waypoints": waypoints,
                                      "end": end}).encode())


# ---- the sink (its own process: all of Rerun's cost off the autopilot's interpreter) ------------

_AXIS_COLORS = [(214, 39, 40), (44, 160, 44), (31, 119, 180)]  # x / roll / p red, y green, z blue
_ROTOR_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189)]
_GREY = (120, 120, 120)
_DESIRED_RGB = (40, 40, 40)
_VEHICLE_COLORS = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (255, 127, 14), (148, 103, 189), (140, 86, 75)]

_DEG = math.degrees(1.0)
_LIGHT_AXIS_COLORS = [(240, 150, 150), (150, 210, 150), (150, 180, 230)]  # the desired / phi counterparts

# Plotted as they are: entity -> (first column, names, colours, unit conversion) per block of columns.
# Actual and desired (or S and phi) share an entity: one chunk per batch, fewer row ids in the file.
_SERIES: dict[str, tuple[tuple[str, tuple[str, ...], list, float], ...]] = {
    "euler": (("roll_rad", ("roll", "pitch", "yaw"), _AXIS_COLORS, _DEG),
              ("roll_des_rad", ("roll des", "pitch des", "yaw des"), _LIGHT_AXIS_COLORS, _DEG)),
    "body_rate": (("p_rad_s", ("p", "q", "r"), _AXIS_COLORS, 1.0),
                  ("p_des_rad_s", ("p des", "q des", "r des"), _LIGHT_AXIS_COLORS, 1.0)),
    "rotors": (("rotor1_rad_s", ("Omega_1", "Omega_2", "Omega_3", "Omega_4"), _ROTOR_COLORS, 1.0),),
    "wrench/thrust": (("thrust_n", ("u1",), [(0, 0, 0)], 1.0),),
    "wrench/torque": (("torque_x_nm", ("U2_x", "U2_y", "U2_z"), _AXIS_COLORS, 1.0),),
    "sliding/position": (("s_pos_x", ("S_x", "S_y", "S_z"), _AXIS_COLORS, 1.0),
                         ("phi_pos_x", ("phi_x", "phi_y", "phi_z"), _LIGHT_AXIS_COLORS, 1.0)),
    "sliding/attitude": (("s_att_x", ("S_phi", "S_theta", "S_psi"), _AXIS_COLORS, 1.0),
                         ("phi_att_x", ("phi_phi", "phi_theta", "phi_psi"), _LIGHT_AXIS_COLORS, 1.0)),
    "disturbance": (("dist_x_m_s2", ("Delta_1 x", "Delta_1 y", "Delta_1 z"), _AXIS_COLORS, 1.0),),
}


@dataclass(frozen=True)
class SinkSetup:
    """What the sink process needs besides the batches (sent once, first)."""

    spec: str  # "save:FILE" or "connect:URL"
    recording_id: str
    instance: int
    instances: tuple[int, ...]
    controller: str
    arm_length_m: float
    configuration: str  # "plus" or "cross"
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float


class RerunSink:
    """Sends the batches of one vehicle to a Rerun recording stream (see the module docstring's entities)."""

    def __init__(self, setup: SinkSetup, stream: rr.RecordingStream) -> None:
        self.setup = setup
        self.stream = stream
        self.root = f"vehicle/{setup.instance}"
        self._passes: dict[int, tuple[float, float, float]] = {}
        self._end: tuple[float, float, float] | None = None
        self.batches = 0
        self.rows = 0
        self.send_s_total = 0.0  # wall time spent in Rerun's calls for row batches [s]
        self.send_s_max = 0.0

    def send_static(self) -> None:
        s, stream, root = self.setup, self.stream, self.root
        stream.send_blueprint(blueprint(s.instances or (s.instance,)))
        color = _VEHICLE_COLORS[s.instance % len(_VEHICLE_COLORS)]
        arm = s.arm_length_m
        if s.configuration == "plus":  # rotors 1 and 3 on body x (quadrotor.params.allocation_matrix)
            corners = [(arm, 0.0, 0.0), (-arm, 0.0, 0.0), (0.0, arm, 0.0), (0.0, -arm, 0.0)]
        else:
            d = arm / math.sqrt(2.0)
            corners = [(d, d, 0.0), (-d, -d, 0.0), (d, -d, 0.0), (-d, d, 0.0)]
        stream.log(f"{root}/world/vehicle/shape/arms",
                   rr.LineStrips3D([[corners[0], corners[1]], [corners[2], corners[3]]], colors=[color], radii=0.015),
                   static=True)
        stream.log(f"{root}/world/vehicle/shape/rotors", rr.Points3D(corners, colors=[color], radii=0.35 * arm),
                   static=True)
        stream.log(f"{root}/world/vehicle/shape/axes",
                   rr.Arrows3D(vectors=[(1.5 * arm, 0, 0), (0, 1.5 * arm, 0), (0, 0, 1.5 * arm)], colors=_AXIS_COLORS),
                   static=True)
        stream.log(f"{root}/world/path", rr.Points3D.from_fields(colors=[color], radii=[0.03]), static=True)
        stream.log(f"{root}/world/desired", rr.Points3D.from_fields(colors=[_DESIRED_RGB], radii=[0.05]), static=True)
        stream.log(f"{root}/world/target", rr.Points3D.from_fields(colors=[(255, 200, 0)], radii=[0.15]), static=True)
        names = {
            "error/position": (("e_x", "e_y", "e_z", "|e|"), [*_AXIS_COLORS, color]),
            "error/velocity": (("e_vx", "e_vy", "e_vz", "|e_v|"), [*_AXIS_COLORS, color]),
        }
        for entity, blocks in _SERIES.items():
            names[entity] = (tuple(n for _, labels, _, _ in blocks for n in labels),
                             [c for _, _, colors, _ in blocks for c in colors])
        names["rotors"] = (names["rotors"][0] + ("design min", "design max"), names["rotors"][1] + [_GREY, _GREY])
        tag = f"{s.instance} "  # vehicles share the plots
        for entity, (labels, colors) in names.items():
            stream.log(f"{root}/{entity}", rr.SeriesLines(names=[tag + n for n in labels], colors=colors),
                       static=True)

    def send_rows(self, rows: np.ndarray) -> None:
        started = time.perf_counter()
        stream, root, c = self.stream, self.root, COLUMN
        t = rows[:, c["t_s"]]
        times = [rr.TimeColumn(TIMELINE, duration=t)]

        def block(first: str, width: int) -> np.ndarray:
            return rows[:, c[first]:c[first] + width]

        def scalars(entity: str, values: np.ndarray) -> None:
            rr.send_columns(f"{root}/{entity}", indexes=times, columns=rr.Scalars.columns(scalars=values),
                            recording=stream)

        position = block("x_m", 3)
        quat_wxyz = block("qw", 4)
        rr.send_columns(f"{root}/world/vehicle", indexes=times,
                        columns=rr.Transform3D.columns(translation=position, quaternion=quat_wxyz[:, [1, 2, 3, 0]]),
                        recording=stream)
        rr.send_columns(f"{root}/world/path", indexes=times, columns=rr.Points3D.columns(positions=position),
                        recording=stream)
        desired = block("x_des_m", 3)
        flying = np.isfinite(desired).all(axis=1)
        if flying.any():
            rr.send_columns(f"{root}/world/desired", indexes=[rr.TimeColumn(TIMELINE, duration=t[flying])],
                            columns=rr.Points3D.columns(positions=desired[flying]), recording=stream)
        if self._end is not None:  # the item flown to, else the plan's end point
            seq = rows[:, c["mission_seq"]]
            targets = np.array([self._passes.get(int(s), self._end) for s in seq], dtype=float)
            rr.send_columns(f"{root}/world/target", indexes=times, columns=rr.Points3D.columns(positions=targets),
                            recording=stream)
        error = desired - position
        velocity_error = block("vx_des_m_s", 3) - block("vx_m_s", 3)
        scalars("error/position", np.column_stack((error, np.linalg.norm(error, axis=1))))
        scalars("error/velocity", np.column_stack((velocity_error, np.linalg.norm(velocity_error, axis=1))))
        s = self.setup
        for entity, blocks in _SERIES.items():
            values = np.column_stack([block(first, len(labels)) * scale for first, labels, _, scale in blocks])
            if entity.startswith("sliding/"):
                if not np.isfinite(values).any():
                    continue  # a controller without sliding surfaces, or on the ground
                values[np.isinf(values)] = np.nan  # no boundary layer (inf) draws nothing
            if entity == "rotors":
                values = np.column_stack((values, np.full(len(t), s.rotor_speed_min_rad_s),
                                          np.full(len(t), s.rotor_speed_max_rad_s)))
            scalars(entity, values)
        elapsed = time.perf_counter() - started
        self.batches += 1
        self.rows += len(rows)
        self.send_s_total += elapsed
        self.send_s_max = max(self.send_s_max, elapsed)

    def send_plan(self, plan: dict) -> None:
        """A new planned reference: line strip and labelled waypoints at the vehicle time it starts."""
        stream, root = self.stream, self.root
        self._passes = {seq: tuple(p) for p, _, seq in plan["waypoints"] if seq >= 0}
        self._end = tuple(plan["end"])
        stream.set_time(TIMELINE, duration=plan["start_s"])
        if plan["strip"]:
            stream.log(f"{root}/world/desired_path", rr.LineStrips3D([plan["strip"]], colors=[_DESIRED_RGB], radii=0.02))
        else:
            stream.log(f"{root}/world/desired_path", rr.Clear(recursive=False))
        if plan["waypoints"]:
            stream.log(f"{root}/world/waypoints",
                       rr.Points3D([p for p, _, _ in plan["waypoints"]], labels=[label for _, label, _ in plan["waypoints"]],
                                   colors=[(255, 160, 0)], radii=0.12, show_labels=True))
        else:
            stream.log(f"{root}/world/waypoints", rr.Clear(recursive=False))

    def send_texts(self, texts: list) -> None:
        t = np.array([x[0] for x in texts], dtype=float)
        rr.send_columns(f"{self.root}/log", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                        columns=rr.TextLog.columns(text=[x[2] for x in texts], level=[x[1] for x in texts]),
                        recording=self.stream)

    def serve(self, pipe: BinaryIO, coalesce_s: float = 0.0) -> None:
        """Batches from ``pipe`` until it closes (the autopilot stopped or died). Rows are sent at most every
        ``coalesce_s`` of wall time: a file then holds fewer, larger chunks (each chunk costs about 1 kB)."""
        pending: list[np.ndarray] = []
        last_sent = time.monotonic()
        try:
            while (header := pipe.read(_HEADER.size)) and len(header) == _HEADER.size:
                kind, size = _HEADER.unpack(header)
                payload = pipe.read(size)
                if len(payload) < size:
                    break
                if kind == _ROWS:
                    pending.append(np.frombuffer(payload, dtype=np.float64).reshape(-1, len(_FIELDS)))
                elif kind == _TEXTS:
                    self.send_texts(json.loads(payload))
                elif kind == _PLAN:
                    self.send_plan(json.loads(payload))
                if pending and time.monotonic() - last_sent >= coalesce_s:
                    self.send_rows(np.concatenate(pending))
                    pending, last_sent = [], time.monotonic()
        finally:
            if pending:
                self.send_rows(np.concatenate(pending))


def _sink_main() -> int:
    """``python -m fcu.rerun_log``: the sink process, its setup as the first message on stdin."""
    from bus.process import die_with_parent, setup_logging

    pipe = sys.stdin.buffer
    kind, size = _HEADER.unpack(pipe.read(_HEADER.size))
    fields = json.loads(pipe.read(size))
    setup = SinkSetup(**{**fields, "instances": tuple(fields["instances"])})
    setup_logging("rerun-sink", setup.instance)
    # Its own session (a Ctrl-C for the autopilot does not cut the recording short): it ends at the pipe's
    # end, or on SIGTERM, also sent when the autopilot dies; both flush what arrived.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    die_with_parent()
    spec = parse_spec(setup.spec)
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=setup.recording_id)
    if spec.kind == "save":
        Path(spec.target).parent.mkdir(parents=True, exist_ok=True)
        stream.save(spec.target)
    else:
        stream.connect_grpc(spec.target)
    sink = RerunSink(setup, stream)
    sink.send_static()
    print("READY", flush=True)  # rerun imported and the sink open: the autopilot may start flying
    try:
        sink.serve(pipe, coalesce_s=SAVE_COALESCE_S if spec.kind == "save" else 0.0)
    finally:
        stream.flush()
        stream.disconnect()
        log.info("rerun sink: %d samples in %d batches, %.2f ms mean and %.2f ms max per batch in Rerun's calls "
                 "(in this process, not the autopilot's)", sink.rows, sink.batches,
                 1e3 * sink.send_s_total / max(sink.batches, 1), 1e3 * sink.send_s_max)
    return 0


# ---- the layout ----------------------------------------------------------------------------------


def blueprint(instances: Sequence[int]) -> rrb.Blueprint:
    """3D view and the log on the left, error and rotor plots in the middle, the rest in tabs on the right;
    every plot holds all ``instances`` (one entity subtree each), so vehicles compare side by side."""

    def contents(*subpaths: str) -> list[str]:
        return [f"+ /vehicle/{i}/{sub}" for i in instances for sub in subpaths]

    def plot(name: str, *subpaths: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents(*subpaths))

    everything_so_far = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                             end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="3D (ENU, m)", origin="/", contents=contents("world/**"),
                                  time_ranges=everything_so_far),
                rrb.TextLogView(name="Log", origin="/", contents=contents("log")),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                plot("Position error [m]", "error/position"),
                plot("Velocity error [m/s]", "error/velocity"),
                plot("Rotor speeds and design range [rad/s]", "rotors"),
            ),
            rrb.Tabs(
                plot("Euler angles vs desired [deg]", "euler"),
                plot("Body rates vs desired [rad/s]", "body_rate"),
                plot("Thrust u1 [N]", "wrench/thrust"),
                plot("Torques U2 [N m]", "wrench/torque"),
                plot("Position sliding surfaces S and layers phi", "sliding/position"),
                plot("Attitude sliding surfaces S and layers phi", "sliding/attitude"),
                plot("Disturbance Delta_1 [m/s^2]", "disturbance"),
            ),
            column_shares=[4, 3, 3],
        ),
        rrb.TimePanel(expanded=False),
        auto_views=False,
    )


# ---- making one from the flags --------------------------------------------------------------------


def make_recorder(spec: RerunSpec, instance: int, autopilot, *, recording_id: str | None, home: Path,
                  instances: Sequence[int] = (), sink_ready_timeout_s: float = 20.0,
                  ) -> tuple[FlightRecorder, WebViewer | None]:
    """The recorder for ``--rerun``, not yet started, and its sink process; ``serve`` starts the web viewer
    first (stopped by the recorder's close). The sink process ends when the recorder closes its pipe."""
    viewer = None
    if spec.kind == "save":
        sink_spec, where = f"save:{Path(spec.target).resolve()}", spec.target
    elif spec.kind == "connect":
        sink_spec, where = f"connect:{spec.target}", spec.target
    elif spec.kind == "serve":
        viewer = WebViewer(spec.grpc_port, spec.web_port, home).start()
        sink_spec, where = f"connect:{viewer.grpc_url}", viewer.url
    else:
        raise ValueError(f"no sink for --rerun {spec.kind}")
    v = autopilot.vehicle
    setup = SinkSetup(sink_spec, recording_id or new_recording_id(), instance, tuple(instances),
                      autopilot.loop.controller.name, v.arm_length_m, v.configuration, v.rotor_speed_min_rad_s,
                      v.rotor_speed_max_rad_s)
    process = subprocess.Popen([sys.executable, "-m", "fcu.rerun_log"], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, env=WebViewer(0, 0, home).environment(),
                               start_new_session=True)
    if hasattr(os, "sched_setaffinity"):  # not on the autopilot's pinned core (a lockstep pair's): any core
        os.sched_setaffinity(process.pid, range(os.cpu_count() or 1))
    payload = json.dumps(dataclasses.asdict(setup)).encode()
    process.stdin.write(_HEADER.pack(_SETUP, len(payload)) + payload)
    process.stdin.flush()
    # Wait for it (importing rerun takes 0.3-0.5 s of CPU that would otherwise compete with the first ticks).
    ready = threading.Thread(target=process.stdout.readline, daemon=True)
    ready.start()
    ready.join(sink_ready_timeout_s)
    if ready.is_alive() or process.poll() is not None:
        process.kill()
        process.wait(5.0)
        if viewer is not None:
            viewer.stop()
        raise RuntimeError(f"the Rerun sink process did not start within {sink_ready_timeout_s:g} s "
                           f"(exit code {process.poll()})")

    def stop() -> None:
        try:
            process.wait(20.0)  # it flushes the recording first
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5.0)
        if viewer is not None:
            viewer.stop()

    recorder = FlightRecorder(process.stdin, instance, autopilot, on_close=stop, where=where)
    return recorder, viewer


if __name__ == "__main__":
    sys.exit(_sink_main())
