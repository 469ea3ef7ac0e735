"""The sink process (``python -m fcu.rerun.sink``): the recorder's batches to a Rerun recording stream.

A process, not a thread of the autopilot, because building Rerun's columns is Python work that
holds the GIL for milliseconds per batch: measured in-process, it doubled the 500 Hz loop's p99
period error. Its setup comes first on stdin (:mod:`fcu.rerun.pipe`); it sends what arrives in
the layout of :mod:`fcu.rerun.layout` and ends when the pipe closes (the autopilot stopped or
died) or on SIGTERM, flushing what arrived either way.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import time
from pathlib import Path
from typing import BinaryIO

import numpy as np
import rerun as rr

from fcu.rerun import layout, pipe
from fcu.rerun.spec import APPLICATION_ID, parse_spec
from quadrotor.flight_sample import FlightTable

log = logging.getLogger("fcu.rerun")

SAVE_COALESCE_S = 1.0  # a file is not watched live: rows go to it in batches of up to 1 s of wall time


class RerunSink:
    """Sends the batches of one vehicle to a Rerun recording stream (the entities of :mod:`fcu.rerun.layout`)."""

    def __init__(self, setup: pipe.SinkSetup, stream: rr.RecordingStream) -> None:
        self.setup = setup
        self.stream = stream
        self.root = layout.vehicle_root(setup.instance)
        self._passes: dict[int, tuple[float, float, float]] = {}
        self._end: tuple[float, float, float] | None = None
        self._row_ids = layout.RowIds()
        self.batches = 0
        self.rows = 0
        self.send_s_total = 0.0  # wall time spent in Rerun's calls for row batches [s]
        self.send_s_max = 0.0

    def send_static(self) -> None:
        s, stream, root = self.setup, self.stream, self.root
        stream.send_blueprint(layout.blueprint([layout.vehicle_root(i) for i in s.instances or (s.instance,)]))
        color = layout.VEHICLE_COLORS[s.instance % len(layout.VEHICLE_COLORS)]
        layout.send_shape(stream, root, s.arm_length_m, s.configuration, color)
        layout.send_styles(stream, root, str(s.instance), color)

    def send_rows(self, rows: np.ndarray) -> None:
        """Rows of :data:`pipe.ROW_WIDTH`: flight samples and the wall time each was taken."""
        started = time.perf_counter()
        table, log_time_s = FlightTable(rows[:, :-1]), rows[:, -1]
        s = self.setup
        layout.send_samples(self.stream, self.root, table, (s.rotor_speed_min_rad_s, s.rotor_speed_max_rad_s),
                            log_time_s=log_time_s, row_ids=self._row_ids)
        if self._end is not None:  # the item flown to, else the plan's end point
            targets = np.array([self._passes.get(int(seq), self._end) for seq in table.mission_seq], dtype=float)
            layout.Rows(self.stream, table.t_s, log_time_s, self._row_ids).send(
                f"{self.root}/world/target", rr.Points3D.columns(positions=targets))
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
        layout.send_planned_path(stream, root, plan["start_s"], plan["strip"])
        if plan["waypoints"]:
            stream.log(f"{root}/world/waypoints",
                       rr.Points3D([p for p, _, _ in plan["waypoints"]], labels=[label for _, label, _ in plan["waypoints"]],
                                   colors=[layout.WAYPOINT_RGB], radii=0.12, show_labels=True))
        else:
            stream.log(f"{root}/world/waypoints", rr.Clear(recursive=False))

    def send_texts(self, texts: list) -> None:
        t = np.array([x[0] for x in texts], dtype=float)
        rr.send_columns(f"{self.root}/log", indexes=[rr.TimeColumn(layout.TIMELINE, duration=t)],
                        columns=rr.TextLog.columns(text=[x[2] for x in texts], level=[x[1] for x in texts]),
                        recording=self.stream)

    def serve(self, source: BinaryIO, coalesce_s: float = 0.0) -> None:
        """Batches from ``source`` until it closes. Rows are sent at most every ``coalesce_s`` of wall time: a
        file then holds fewer, larger chunks (each chunk costs about 1 kB)."""
        pending: list[np.ndarray] = []
        last_sent = time.monotonic()
        try:
            while (header := source.read(pipe.HEADER.size)) and len(header) == pipe.HEADER.size:
                kind, size = pipe.HEADER.unpack(header)
                payload = source.read(size)
                if len(payload) < size:
                    break
                if kind == pipe.ROWS:
                    pending.append(np.frombuffer(payload, dtype=np.float64).reshape(-1, pipe.ROW_WIDTH))
                elif kind == pipe.TEXTS:
                    self.send_texts(json.loads(payload))
                elif kind == pipe.PLAN:
                    self.send_plan(json.loads(payload))
                if pending and time.monotonic() - last_sent >= coalesce_s:
                    self.send_rows(np.concatenate(pending))
                    pending, last_sent = [], time.monotonic()
        finally:
            if pending:
                self.send_rows(np.concatenate(pending))


def main() -> int:
    """The sink process, its setup as the first message on stdin."""
    from bus.process import die_with_parent, setup_logging

    source = sys.stdin.buffer
    kind, size = pipe.HEADER.unpack(source.read(pipe.HEADER.size))
    fields = json.loads(source.read(size))
    setup = pipe.SinkSetup(**{**fields, "instances": tuple(fields["instances"])})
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
        sink.serve(source, coalesce_s=SAVE_COALESCE_S if spec.kind == "save" else 0.0)
    finally:
        stream.flush()
        stream.disconnect()
        log.info("rerun sink: %d samples in %d batches, %.2f ms mean and %.2f ms max per batch in Rerun's calls "
                 "(in this process, not the autopilot's)", sink.rows, sink.batches,
                 1e3 * sink.send_s_total / max(sink.batches, 1), 1e3 * sink.send_s_max)
    return 0


if __name__ == "__main__":
    sys.exit(main())
