"""Rerun recordings of flights: one entity subtree per flight, in the autopilot's layout, sent in batches.

Every function takes a :class:`rerun.RecordingStream`; a flight is a
:class:`~quadrotor.flight_sample.FlightTable` (the in-process record, or any table of the flight
sample schema) sent under a root (e.g. ``case_i/hybrid``) with the entity paths, colours and
blueprint of the autopilot's live telemetry (:mod:`fcu.rerun.layout`: ``world/vehicle``,
``world/path``, ``world/desired_path``, ``error/position``, ``euler``, ``rotors``,
``rotors/requested``, ``sliding/*``, ...), so a study and a flight over MAVLink read alike.

The timeline is ``sim_time``, a duration in seconds of vehicle time.

Network and analytics: :func:`open_recording` builds its own ``RecordingStream`` (no global
state, no viewer spawned) and saves to a file, which needs no network. Checked on rerun-sdk
0.41: writing a file this way creates no analytics config or queue (``~/.config/rerun``,
``~/.local/share/rerun``); the CLI/viewer would, so run ``rerun analytics disable`` once before
opening a recording in it (or point XDG_CONFIG_HOME at a temporary directory).

Cost: ``send_columns`` is about 0.17 us per scalar against 34 us for one ``log`` call
(docs/field-notes.md "Rerun"); nothing here logs per sample in a loop.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import rerun as rr

from fcu.rerun import layout
from quadrotor.flight_sample import FlightTable
from quadrotor.params import VehicleParams

DEFAULT_APPLICATION_ID = "quadsitl_compare"


@contextmanager
def open_recording(path: str | Path, application_id: str = DEFAULT_APPLICATION_ID) -> Iterator[rr.RecordingStream]:
    """A recording stream saving to ``path`` (.rrd); flushed and closed on exit.

    The stream is local (not rerun's global one), so several recordings can be written one after
    another in the same process (tests, batch studies).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stream = rr.RecordingStream(application_id)
    stream.save(path)
    try:
        yield stream
    finally:
        stream.flush()
        stream.disconnect()


def send_layout(stream: rr.RecordingStream, roots: Sequence[str]) -> None:
    """The blueprint of :mod:`fcu.rerun.layout`, every plot holding all ``roots`` (e.g. the flights of a case)."""
    stream.send_blueprint(layout.blueprint(roots))


def log_flight(stream: rr.RecordingStream, root: str, record: FlightTable, vehicle: VehicleParams, *,
               label: str | None = None, color: tuple[int, int, int] | None = None, stride: int = 1) -> None:
    """Send one flight under ``root``: the vehicle's shape, the series' names (prefixed with ``label``, default
    the root), the flown reference as the planned path, and every ``stride``-th row (the in-process record is
    at the attitude rate, 500 Hz) with yaw unwrapped (a turn through 180 deg draws no jump)."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    rows = np.array(record.rows[::stride])  # a copy: the yaw is unwrapped in it
    if len(rows) == 0:
        return
    table = FlightTable(rows, record.columns)
    color = color or (0, 0, 0)
    layout.send_shape(stream, root, vehicle.arm_length_m, vehicle.configuration, color)
    layout.send_styles(stream, root, label or root, color)
    if table.has("position_des_m"):
        desired = table.position_des_m
        layout.send_planned_path(stream, root, float(table.t_s[0]), desired[np.isfinite(desired).all(axis=1)])
    _unwrap_yaw(table)
    layout.send_samples(stream, root, table, (vehicle.rotor_speed_min_rad_s, vehicle.rotor_speed_max_rad_s))


def _unwrap_yaw(table: FlightTable) -> None:
    """Unwrap the yaw columns of ``table`` in place (its rows are this module's copy)."""
    for name in ("yaw_rad", "yaw_des_rad"):
        if table.has(name):
            yaw = table.column(name)
            finite = np.isfinite(yaw)
            yaw[finite] = np.unwrap(yaw[finite], period=2.0 * math.pi)


def flight_entity(case_key: str, controller: str) -> str:
    """Entity root of one flight of a comparison, e.g. ``case_i/hybrid``."""
    return f"{case_key}/{controller}"
