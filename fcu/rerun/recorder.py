"""The autopilot's Rerun recorder: the tick's telemetry into a ring, a flusher thread, the sink process.

Logging never costs the control loop: at the position rate (100 Hz) the loop thread turns the
tick's telemetry snapshot (:class:`fcu.core.tick.Telemetry`) into one row of the flight sample
schema (:mod:`quadrotor.flight_sample`) and copies it into a preallocated ring (a few
microseconds); a flusher thread hands what accumulated every ``flush_period_s`` (0.2 s wall) as
raw bytes to the sink process (:mod:`fcu.rerun.sink`), which sends each batch, one chunk per
entity (:mod:`fcu.rerun.layout`). Each row carries the wall time it was taken: the viewer's
latency figure counts from it. A full ring drops its oldest row and counts it rather than block the loop;
nothing raised in here reaches the loop (errors are counted, logged once). This module does not
import Rerun: the autopilot's interpreter never pays for it.

The recorder reads the tick's snapshot and the parameter table (the disturbance it forwards),
nothing else of the autopilot. Several vehicles share one recording when every autopilot uses
the same recording id (``sitl`` passes one).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from fcu.core.navigator import ItemReached
from fcu.core.parameters import ParameterTable
from fcu.core.tick import PlannedReference, Telemetry, sample_of
from fcu.rerun import pipe
from fcu.rerun.ring import SampleRing
from fcu.rerun.spec import RerunSpec, new_recording_id
from fcu.rerun.viewer import WebViewer, rerun_environment
from quadrotor.disturbance import NO_DISTURBANCE, uniform_disturbance
from quadrotor.params import VehicleParams

log = logging.getLogger("fcu.rerun")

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

    def __init__(self, sink: BinaryIO, instance: int, params: ParameterTable, *, capacity: int = 8192,
                 flush_period_s: float = 0.2, on_close: Callable[[], None] | None = None, where: str = "") -> None:
        self.sink = sink
        self.instance = instance
        self.params = params
        self.where = where  # the sink, for a person: the file, the viewer's URL
        self.flush_period_s = flush_period_s
        self.stats = RecorderStats()
        self._ring = SampleRing(capacity, pipe.ROW_WIDTH)
        self._texts: deque[tuple[float, str, str]] = deque()  # (vehicle time [s], level, text); thread-safe
        self._plan: PlannedReference | None = None  # the latest planned reference, for the flusher
        self._plan_sent: PlannedReference | None = None
        self._last_overruns = 0
        self._disturbance_key: tuple[float, float] | None = None  # (SIM_DIST_AMP, SIM_DIST_FREQ) of _disturbance
        self._disturbance = NO_DISTURBANCE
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

    def record(self, telemetry: Telemetry, overruns: int = 0) -> None:
        """One position-rate sample (control thread): the tick's snapshot as a row into the ring, with the wall
        time it was taken (the viewer's latency is measured from it), a new plan noted."""
        try:
            log_time_s = time.time()
            t_s = telemetry.time_s
            self._ring.push((*sample_of(telemetry, self._forwarded_disturbance(t_s)), log_time_s))
            self.stats.samples += 1
            planned = telemetry.status.plan
            if self._plan is None or planned.source is not self._plan.source or planned.start_s != self._plan.start_s:
                self._plan = planned
            if overruns > self._last_overruns:
                self._texts.append((t_s, "WARN", f"Loop overruns: {overruns - self._last_overruns} more, "
                                                 f"{overruns} in all"))
                self._last_overruns = overruns
        except Exception:
            self._failed("recording a sample")

    def _forwarded_disturbance(self, t_s: float) -> tuple[float, float, float]:
        """Delta_1 (Eq. 30) as forwarded to the vehicle (AutopilotNode.forward_to_vehicle), evaluated by the one
        implementation; the Disturbance is rebuilt only when SIM_DIST_AMP / SIM_DIST_FREQ change."""
        key = (self.params.get("SIM_DIST_AMP"), self.params.get("SIM_DIST_FREQ"))
        if key != self._disturbance_key:
            self._disturbance_key, self._disturbance = key, uniform_disturbance(*key)
        return tuple(self._disturbance.linear(t_s))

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
                                         f"{self.params.controller_name}"))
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
        self.sink.write(pipe.message(kind, payload))

    def _flush(self) -> None:
        started = time.perf_counter()
        try:
            self._send_plan()
            rows = self._ring.take()
            if len(rows):
                self._send(pipe.ROWS, rows.tobytes())
                self.stats.sent += len(rows)
            texts = [self._texts.popleft() for _ in range(len(self._texts))]
            if texts:
                self._send(pipe.TEXTS, json.dumps(texts).encode())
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
        self._send(pipe.PLAN, json.dumps({"start_s": start_s, "strip": strip, "waypoints": waypoints,
                                          "end": end}).encode())


def make_recorder(spec: RerunSpec, instance: int, vehicle: VehicleParams, params: ParameterTable, *,
                  recording_id: str | None, home: Path, instances: Sequence[int] = (),
                  sink_ready_timeout_s: float = 20.0) -> tuple[FlightRecorder, WebViewer | None]:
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
    setup = pipe.SinkSetup(sink_spec, recording_id or new_recording_id(), instance, tuple(instances),
                           params.controller_name, vehicle.arm_length_m, vehicle.configuration,
                           vehicle.rotor_speed_min_rad_s, vehicle.rotor_speed_max_rad_s)
    process = subprocess.Popen([sys.executable, "-m", "fcu.rerun.sink"], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, env=rerun_environment(home), start_new_session=True)
    if hasattr(os, "sched_setaffinity"):  # not on the autopilot's pinned core (a lockstep pair's): any core
        os.sched_setaffinity(process.pid, range(os.cpu_count() or 1))
    process.stdin.write(pipe.message(pipe.SETUP, json.dumps(dataclasses.asdict(setup)).encode()))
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

    recorder = FlightRecorder(process.stdin, instance, params, on_close=stop, where=where)
    return recorder, viewer
