"""The flight log: one ULog per flight in ``<log dir>/<YYYY-MM-DD>/<HH_MM_SS>.ulg``, as PX4's logger writes it.

When (SDLOG_MODE, PX4's values): -1 never; 0 (default) from arming until disarm; 1 from the start of
the process until the first disarm, then from arming until disarm; 2 from the start until the process
stops. The mode is read when a log would start. Date and time in the name are UTC at the start (a
second log in the same second gets ``_1``, ``_2``, ...).

What (PX4's topic and field names, NED/FRD as PX4 logs them; converted by :mod:`quadrotor.geodesy`), from
the tick's telemetry snapshot (:class:`fcu.core.tick.Telemetry`) and the vehicle's battery sample:

=================================  =======  ============================================================
topic                              rate     fields
=================================  =======  ============================================================
vehicle_local_position             50 Hz    x, y, z, vx, vy, vz [m, m/s, NED], heading [rad], ref_lat/lon/alt,
                                            *_valid (the state estimate's validity), xy_global, z_global
vehicle_attitude                   50 Hz    q (w, x, y, z: FRD body to NED)
vehicle_angular_velocity           50 Hz    xyz [rad/s, FRD]
vehicle_local_position_setpoint    20 Hz    x, y, z, vx, vy, vz (the reference flown, NED; in flight only)
actuator_outputs                   20 Hz    noutputs = 4, output[16]: the rotor speeds sent [rad/s]
vehicle_status                      5 Hz    nav_state (PX4's NAVIGATION_STATE_*), arming_state (1 disarmed,
                                            2 armed), failsafe; also at once when one changes
battery_status                      5 Hz    voltage_v, current_a, discharged_mah, remaining, warning, connected
=================================  =======  ============================================================

plus the parameters at the start ('P'), the STATUSTEXTs as logged strings ('L', their MAV_SEVERITY as
PX4's log level) and a dropout ('O') wherever samples were lost. About 9 kB per second of flight.

Cost to the control loop: :meth:`FlightLog.record` (the node calls it at the position rate) appends a
reference to the immutable snapshot to a bounded deque (no copy, no lock, no I/O). Who converts, packs
(:mod:`fcu.ulog`) and writes: in lockstep and in-process, a writer thread that wakes every ``WRITE_PERIOD_S``
of wall time, giving the GIL back every few samples; in real time the loop thread itself, in its slack
(:meth:`FlightLog.hand_to_loop`, then :meth:`FlightLog.write_some` slices from :func:`bus.timing.run_idle`),
while the writer thread sleeps without waking: a Python thread that takes the GIL while the SCHED_FIFO loop
lets it go in a send and is then preempted holding it made the loop's ticks late (docs/field-notes.md,
"Real-time loops: no other Python thread while the loop ticks (issue 15)"). One drain either way, under one
lock: the files are the same. A full deque (a disk slower than the flight) drops the sample and counts it; the
writer notes the gap as a dropout. A log is written in ``<log dir>.writing/`` and moved into the
log directory when it ends, so log download (LOG_REQUEST_LIST) lists only finished logs; one left there
by a killed process is moved in at the next start.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

from fcu import ulog
from fcu.core.parameters import ParameterTable, ParamType
from fcu.core.tick import Telemetry
from fcu.ulog import Field, Topic
from quadrotor.geodesy import GeoPoint, attitude_ned, ned_from_enu, rates_frd

log = logging.getLogger("fcu.flight_log")

WRITE_PERIOD_S = 0.05  # wall time between the writer's turns
YIELD_EVERY = 16  # samples packed between two yields of the GIL
SLICE_ITEMS = 2  # queued items converted and written per slice of the loop's slack (about 25 us each)
# A log's start (header, formats, 100 parameters: 0.4 ms of CPU) and end (sync, fsync, move: 0.2 ms of CPU, 0.5-1.5 ms
# of wall time on this VM's disk) wait for a slack this long, or at most LONG_SLICE_DEFERRALS slices.
LONG_SLICE_S = 0.0015
LONG_SLICE_DEFERRALS = 100
CAPACITY = 4096  # samples queued at most (41 s of flight at the position rate)
FLUSH_PERIOD_S = 0.5  # wall time between flushes of the open file
OUTPUTS = 16  # actuator_outputs.output[16], as PX4's

# PX4's vehicle_status.nav_state for each mode (by name, so modes added later map when PX4 has them).
NAV_STATES = {
    "DISARMED": 4, "IDLE": 4, "HOLD": 4,  # on the ground PX4 SITL sits in AUTO_LOITER
    "MISSION": 3, "RTL": 5, "TAKEOFF": 17, "LAND": 18, "OFFBOARD": 14, "POSCTL": 2, "ALTCTL": 1, "STABILIZED": 15,
    "ORBIT": 21, "FOLLOW": 19, "FOLLOW_TARGET": 19, "TERMINATION": 13, "TERMINATED": 13,
}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2

F, B, Q = "float", "bool", "uint64_t"
TIMESTAMP = Field(Q, "timestamp")
LOCAL_POSITION = Topic("vehicle_local_position", [
    TIMESTAMP, *(Field(F, n) for n in ("x", "y", "z", "vx", "vy", "vz", "heading")),
    Field("double", "ref_lat"), Field("double", "ref_lon"), Field(F, "ref_alt"),
    *(Field(B, n) for n in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid", "xy_global", "z_global"))])
ATTITUDE = Topic("vehicle_attitude", [TIMESTAMP, Field(F, "q", 4)])
ANGULAR_VELOCITY = Topic("vehicle_angular_velocity", [TIMESTAMP, Field(F, "xyz", 3)])
SETPOINT = Topic("vehicle_local_position_setpoint", [TIMESTAMP, *(Field(F, n) for n in ("x", "y", "z", "vx", "vy",
                                                                                        "vz"))])
ACTUATOR_OUTPUTS = Topic("actuator_outputs", [TIMESTAMP, Field("uint32_t", "noutputs"), Field(F, "output", OUTPUTS)])
STATUS = Topic("vehicle_status", [TIMESTAMP, Field("uint8_t", "nav_state"), Field("uint8_t", "arming_state"),
                                  Field(B, "failsafe")])
BATTERY = Topic("battery_status", [TIMESTAMP, *(Field(F, n) for n in ("voltage_v", "current_a", "discharged_mah",
                                                                     "remaining")),
                                   Field("uint8_t", "warning"), Field(B, "connected")])
# Each topic's interval [s] of vehicle time; its message id is its index.
TOPICS: tuple[tuple[Topic, float], ...] = (
    (LOCAL_POSITION, 0.02), (ATTITUDE, 0.02), (ANGULAR_VELOCITY, 0.02), (SETPOINT, 0.05), (ACTUATOR_OUTPUTS, 0.05),
    (STATUS, 0.2), (BATTERY, 0.2))


def _us(time_s: float) -> int:
    return max(0, round(time_s * 1e6))


# ---- when a log starts and ends (SDLOG_MODE) ------------------------------------------------------------

def log_starts(mode: int, armed: bool, at_start: bool) -> bool:
    """Whether a log opens now, with no log open: SDLOG_MODE ``mode``, armed or not, at the start of the process
    (the first sample) or not. -1 never; 0 at arming; 1 and 2 at the start, and 1 at arming after that."""
    return mode >= 0 and (armed or (at_start and mode in (1, 2)))


def log_ends(mode: int, armed: bool, armed_in_log: bool) -> bool:
    """Whether the open log, opened under SDLOG_MODE ``mode``, ends now: 0 at disarm, 1 at the first disarm
    after an arm, 2 (and -1) only when the process stops."""
    return not armed and (mode == 0 or (mode == 1 and armed_in_log))


# ---- the rows of each topic, from the snapshot -----------------------------------------------------------

class _Sample(NamedTuple):
    telemetry: Telemetry
    sensors: Any  # the vehicle's latest bus.wire.SensorSample, or None
    battery_warning: int  # fcu.core.battery_monitor.BatteryWarning
    dropped_before: int  # samples dropped before this one was queued (a gap is a dropout)


def _local_position(s: _Sample, origin: GeoPoint | None) -> tuple:
    t = s.telemetry
    x, y, z = ned_from_enu(t.state.position_m)
    vx, vy, vz = ned_from_enu(t.state.velocity_m_s)
    (_, _, heading), _ = attitude_ned(t.state)
    valid = t.state_valid
    ref = (origin.lat_deg, origin.lon_deg, origin.alt_amsl_m) if origin is not None else (math.nan,) * 3
    return (_us(t.time_s), x, y, z, vx, vy, vz, heading, *ref, valid, valid, valid, valid, origin is not None,
            origin is not None)


def _attitude(s: _Sample, origin) -> tuple:
    _, q = attitude_ned(s.telemetry.state)
    return (_us(s.telemetry.time_s), *q)


def _angular_velocity(s: _Sample, origin) -> tuple:
    return (_us(s.telemetry.time_s), *rates_frd(s.telemetry.state))


def _setpoint(s: _Sample, origin) -> tuple | None:
    ref = s.telemetry.reference
    if ref is None or not s.telemetry.status.flying:
        return None
    return (_us(s.telemetry.time_s), *ned_from_enu(ref.position), *ned_from_enu(ref.velocity))


def _actuator_outputs(s: _Sample, origin) -> tuple:
    speeds = tuple(s.telemetry.rotor_speed_rad_s)
    return (_us(s.telemetry.time_s), len(speeds), *speeds, *(0.0,) * (OUTPUTS - len(speeds)))


def _status(s: _Sample, origin) -> tuple:
    status = s.telemetry.status
    return (_us(s.telemetry.time_s), NAV_STATES.get(status.mode.name, 0),
            ARMING_STATE_ARMED if status.armed else ARMING_STATE_DISARMED, bool(status.failsafe))


def _battery(s: _Sample, origin) -> tuple | None:
    b = s.sensors
    if b is None or not b.battery_present:
        return None
    return (_us(s.telemetry.time_s), b.battery_voltage_v, b.battery_current_a, b.battery_consumed_mah, b.battery_soc,
            int(s.battery_warning), True)


_ROWS = (_local_position, _attitude, _angular_velocity, _setpoint, _actuator_outputs, _status, _battery)


# ---- the file ----------------------------------------------------------------------------------------------

class _OpenLog:
    """One ULog being written (by whoever holds the writing lock): the file, each topic's next due time, what was said."""

    def __init__(self, staging: Path, final: Path, file: BinaryIO, start_s: float) -> None:
        self.staging, self.final, self.file = staging, final, file
        self.due_s = [start_s] * len(TOPICS)
        self.last_status: tuple | None = None  # vehicle_status's fields (no timestamp) last written
        self.dropped_seen = 0
        self.bytes = 0
        self.flushed_wall_s = time.monotonic()

    def write(self, data: bytes) -> None:
        self.file.write(data)
        self.bytes += len(data)


@dataclass
class FlightLogStats:
    samples: int = 0  # handed to the writer
    dropped: int = 0  # not queued: the writer was behind
    logs: int = 0  # finished and moved into the log directory
    errors: int = 0  # exceptions caught (writer side); the open log is closed
    write_cpu_s: float = 0.0  # CPU time converting and writing [s]: the writer thread's and the loop's slices


class FlightLog:
    """The control thread's side (:meth:`record`, :meth:`text`) and the writer thread (see the module doc)."""

    def __init__(self, log_dir: Path, params: ParameterTable, *, origin: GeoPoint | None = None,
                 software_version: str = "", position_period_s: float = 0.01, capacity: int = CAPACITY) -> None:
        self.log_dir = Path(log_dir)
        self.staging_dir = self.log_dir.with_name(self.log_dir.name + ".writing")
        self.params = params
        self.origin = origin
        self.software_version = software_version
        self.position_period_s = position_period_s
        self.capacity = capacity
        self.stats = FlightLogStats()
        self._queue: deque = deque()  # ("start" | "stop" | "text", ...) or a _Sample; appended by the loop only
        self._recent_texts: deque = deque(maxlen=8)  # the last texts while no log is open
        self._open = False  # control thread: a log is open (its samples are queued)
        self._open_mode = 0  # SDLOG_MODE when it opened
        self._armed_in_log = False
        self._closing = False  # the last sample is queued; the stop goes with the next sample (or the close)
        self._at_start = True  # no sample seen yet
        self._started_cpu_s = 0.0
        self._stop = threading.Event()
        self._threaded = threading.Event()  # set: the writer thread writes; clear: the loop does (real time)
        self._threaded.set()
        self._writing = threading.Lock()  # one writer at a time (the thread's turn or a loop slice)
        self._thread_cpu_s = self._loop_cpu_s = 0.0
        self._long_deferred = 0  # slices a start or end of a log waited for a long enough slack
        self._thread = threading.Thread(target=self._run, name="flight-log", daemon=True)
        self._log: _OpenLog | None = None
        self._error_logged = False

    def start(self) -> FlightLog:
        self._thread.start()
        return self

    # ---- control thread ----------------------------------------------------------------------------------

    def record(self, telemetry: Telemetry, sensors: Any = None, battery_warning: int = 0) -> None:
        """The tick's snapshot (at the position rate, before the tick's STATUSTEXTs go out): opens and closes logs
        by SDLOG_MODE, queues the sample."""
        armed = telemetry.status.armed
        at_start, self._at_start = self._at_start, False
        if self._closing:  # the log ended at the last sample; the texts of that tick are in it
            self._queue.append(("stop", self.stats.dropped))
            self._open = self._closing = False
        if self._open:
            if log_ends(self._open_mode, armed, self._armed_in_log):  # this sample (the disarm) is its last
                self._queue.append(_Sample(telemetry, sensors, battery_warning, self.stats.dropped))
                self._closing = True
                return
            self._armed_in_log |= armed
        else:
            mode = int(self.params.get("SDLOG_MODE"))
            if not log_starts(mode, armed, at_start):
                return
            self._open, self._open_mode, self._armed_in_log = True, mode, armed
            self._queue.append(("start", telemetry.time_s, self.stats.dropped))
            since_s = telemetry.time_s - 2.0 * self.position_period_s  # the texts of the ticks since the last sample
            self._queue.extend(t for t in self._recent_texts if t[1] >= since_s)
            self._recent_texts.clear()
        if len(self._queue) >= self.capacity:
            self.stats.dropped += 1
            return
        self._queue.append(_Sample(telemetry, sensors, battery_warning, self.stats.dropped))
        self.stats.samples += 1

    def text(self, time_s: float, severity: int, text: str) -> None:
        """A STATUSTEXT (MAV_SEVERITY 0..7, PX4's log levels) into the open log; kept a moment when none is open
        (a log opens at the position tick after the arming, whose "Armed" went out before)."""
        if not self._open:
            self._recent_texts.append(("text", time_s, severity, text))
        elif len(self._queue) < self.capacity:
            self._queue.append(("text", time_s, severity, text))

    def close(self, timeout_s: float = 5.0) -> None:
        """Finish the open log (moved into the log directory) and stop the writer: everything queued is written
        (by the writer thread, or here if it never started)."""
        if self._open:
            self._queue.append(("stop", self.stats.dropped))
            self._open = self._closing = False
        self._stop.set()
        self._threaded.set()  # a writer thread parked for the loop wakes to write the rest
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        elif self._thread.ident is None:  # never started: written by the caller
            with self._writing:
                self._guard(self._drain)
                if self._log is not None:
                    self._guard(self._finish, self.stats.dropped)

    # ---- the loop's slack (real time) ----------------------------------------------------------------------

    def hand_to_loop(self) -> None:
        """From now on the loop writes (:meth:`write_some` in its slack); the writer thread finishes the turn it
        may be in and then sleeps until :meth:`hand_to_thread` or :meth:`close`, without waking."""
        self._threaded.clear()

    def hand_to_thread(self) -> None:
        """The writer thread writes again (lockstep)."""
        self._threaded.set()

    def write_some(self, until_s: float = math.inf, items: int = SLICE_ITEMS) -> bool:
        """One slice of the writing, on the caller's thread (a :data:`bus.timing.IdleWork`): up to ``items`` queued
        items converted and written, no yield of the GIL. True while more is queued and may go in this slack."""
        queue = self._queue
        if not queue:  # most ticks (a sample every 5): nothing to do, no clock read
            return False
        if not isinstance(queue[0], _Sample) and queue[0][0] in ("start", "stop"):
            if until_s - time.monotonic() < LONG_SLICE_S and self._long_deferred < LONG_SLICE_DEFERRALS:
                self._long_deferred += 1
                return False  # not in this slack
            self._long_deferred = 0
            items = 1
        if not self._writing.acquire(blocking=False):
            return False  # the writer thread's last turn: the next slack
        try:
            started = time.thread_time()
            self._guard(self._drain, items)
            self._loop_cpu_s += time.thread_time() - started
            self.stats.write_cpu_s = self._thread_cpu_s + self._loop_cpu_s
        finally:
            self._writing.release()
        return bool(self._queue)

    # ---- writing (the writer thread, or a slice of the loop's slack) ---------------------------------------

    def _run(self) -> None:
        self._started_cpu_s = time.thread_time()
        with self._writing:
            self._guard(self._recover)
        while True:
            self._threaded.wait()  # parked while the loop writes (no wake-ups)
            stopping = self._stop.wait(WRITE_PERIOD_S)
            if stopping or self._threaded.is_set():
                with self._writing:
                    self._guard(self._drain, None, YIELD_EVERY)
            if stopping:
                break
        with self._writing:
            if self._log is not None:
                self._guard(self._finish, self.stats.dropped)
        self._thread_cpu_s = time.thread_time() - self._started_cpu_s
        self.stats.write_cpu_s = self._thread_cpu_s + self._loop_cpu_s

    def _guard(self, work, *args) -> None:
        try:
            work(*args)
        except Exception:  # a failing disk must not end the writer: the open log is closed, the next may work
            self.stats.errors += 1
            if not self._error_logged:
                self._error_logged = True
                log.exception("flight log: writing failed (later errors are counted, not logged)")
            self._abandon()

    def _drain(self, limit: int | None = None, yield_every: int | None = None) -> None:
        """Up to ``limit`` queued items (None: all), giving the GIL back every ``yield_every`` (None: never); a
        limited drain stops before a log's start or end that is not its first item."""
        handled = 0
        queue = self._queue
        while queue and (limit is None or handled < limit):
            if limit is not None and handled and not isinstance(queue[0], _Sample) and queue[0][0] in ("start", "stop"):
                break
            item = queue.popleft()
            if isinstance(item, _Sample):
                if self._log is not None:
                    self._write_sample(self._log, item)
            elif item[0] == "start":
                self._begin(item[1], item[2])
            elif item[0] == "stop":
                self._finish(item[1])
            elif item[0] == "text" and self._log is not None:
                _, time_s, severity, text = item
                self._log.write(ulog.logged_string(_LEVELS.get(severity, "info"), _us(time_s), text))
            handled += 1
            if yield_every is not None and handled % yield_every == 0:
                time.sleep(0)  # the GIL back to the control loop
        if self._log is not None and time.monotonic() - self._log.flushed_wall_s > FLUSH_PERIOD_S:
            self._log.file.flush()
            self._log.flushed_wall_s = time.monotonic()
        if threading.current_thread() is self._thread:
            self._thread_cpu_s = time.thread_time() - self._started_cpu_s
            self.stats.write_cpu_s = self._thread_cpu_s + self._loop_cpu_s

    def _begin(self, start_s: float, dropped_before: int) -> None:
        if self._log is not None:
            self._finish(dropped_before)
        name = time.strftime("%Y-%m-%d/%H_%M_%S", time.gmtime())
        final = self.log_dir / f"{name}.ulg"
        suffix = 1
        while final.exists() or (self.staging_dir / final.relative_to(self.log_dir)).exists():
            final = self.log_dir / f"{name}_{suffix}.ulg"
            suffix += 1
        staging = self.staging_dir / final.relative_to(self.log_dir)
        staging.parent.mkdir(parents=True, exist_ok=True)
        file = open(staging, "wb", buffering=1 << 16)  # noqa: SIM115 - kept open for the whole flight
        self._log = open_log = _OpenLog(staging, final, file, start_s)
        open_log.dropped_seen = dropped_before
        open_log.write(ulog.header(_us(start_s)) + ulog.flag_bits())
        open_log.write(b"".join(ulog.format_message(topic) for topic, _ in TOPICS))
        open_log.write(ulog.info("sys_name", "quadsitl") + ulog.info("ver_hw", "SITL")
                       + ulog.info("ver_sw", self.software_version or "unknown")
                       + ulog.info("time_ref_utc", 0))
        for name in self.params.names:
            spec = self.params.spec(name)
            open_log.write(ulog.parameter(name, self.params.get(name), spec.type is ParamType.INT32))
        open_log.write(b"".join(ulog.add_logged(msg_id, topic) for msg_id, (topic, _) in enumerate(TOPICS)))
        log.info("flight log %s started", final)

    def _write_sample(self, open_log: _OpenLog, sample: _Sample) -> None:
        self._note_dropout(open_log, sample.dropped_before)
        t = sample.telemetry.time_s
        for msg_id, ((topic, period_s), row) in enumerate(zip(TOPICS, _ROWS)):
            due = open_log.due_s[msg_id]
            if topic is STATUS:  # at its rate, and at once when mode, arming or failsafe change
                values = row(sample, self.origin)
                if t + 1e-9 < due and values[1:] == open_log.last_status:
                    continue
                open_log.last_status = values[1:]
            else:
                if t + 1e-9 < due:
                    continue
                values = row(sample, self.origin)
                if values is None:  # nothing to say (no reference on the ground, no battery heard)
                    continue
            open_log.due_s[msg_id] = due + period_s if t - due < period_s else t + period_s
            open_log.write(ulog.data(msg_id, topic, values))

    def _finish(self, dropped_before: int) -> None:
        """End the open log; ``dropped_before``: the drop count when it ended (a last gap is a dropout)."""
        open_log, self._log = self._log, None
        if open_log is None:
            return
        self._note_dropout(open_log, dropped_before)
        open_log.write(ulog.sync())
        open_log.file.flush()
        os.fsync(open_log.file.fileno())
        open_log.file.close()
        self._move_in(open_log.staging, open_log.final)
        self.stats.logs += 1
        log.info("flight log %s written (%d bytes)", open_log.final, open_log.bytes)

    def _note_dropout(self, open_log: _OpenLog, dropped_before: int) -> None:
        if dropped_before > open_log.dropped_seen:  # samples lost since the last one written
            lost = dropped_before - open_log.dropped_seen
            open_log.dropped_seen = dropped_before
            open_log.write(ulog.dropout(round(lost * self.position_period_s * 1000.0)))

    def _abandon(self) -> None:
        """After a failure: close the open log as it is and move it in (a ULog is readable up to its end)."""
        open_log, self._log = self._log, None
        if open_log is None:
            return
        try:
            open_log.file.close()
            self._move_in(open_log.staging, open_log.final)
        except OSError:
            pass

    def _move_in(self, staging: Path, final: Path) -> None:
        final.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(staging, final)  # a rename on the same file system

    def _recover(self) -> None:
        """A log a killed process left half written: moved into the log directory as it is."""
        if not self.staging_dir.is_dir():
            return
        for path in sorted(self.staging_dir.rglob("*.ulg")):
            final = self.log_dir / path.relative_to(self.staging_dir)
            if not final.exists():
                self._move_in(path, final)
                log.warning("flight log %s was left unfinished by the last run: moved in as it is", final)


# MAV_SEVERITY (0 emergency .. 7 debug) is PX4's log level numbering.
_LEVELS = dict(enumerate(ulog.LOG_LEVELS))
