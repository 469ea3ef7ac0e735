"""Rerun recordings of flights: one entity subtree per flight, columns sent in batches.

Reusable beyond ``compare``: every function takes a :class:`rerun.RecordingStream` and an entity
path, and :func:`log_flight` takes a :class:`~gcs_tools.studies.closed_loop.FlightRecord`, which a live
telemetry buffer can fill just as well (send a slice of recent ticks at a time).

Entities under ``<root>`` (e.g. ``case_i/hybrid``):

- ``<root>/world/path``          LineStrips3D, static: the flown path [m, world ENU]
- ``<root>/world/desired_path``  LineStrips3D, static: the reference path [m]
- ``<root>/world/vehicle``       Points3D over time: where the vehicle is [m]
- ``<root>/error/norm``          Scalars: |x_des - x| [m]
- ``<root>/error/xyz``           Scalars: x_des - x per axis [m]
- ``<root>/euler/actual``        Scalars: roll, pitch, yaw (Z-X-Y, Eq. 2) [deg]
- ``<root>/euler/desired``       Scalars: desired roll, pitch, yaw [deg]
- ``<root>/body_rate/actual``    Scalars: p, q, r [rad/s]
- ``<root>/rotors/requested``    Scalars: Omega_1..4 asked by Eq. 7 before clipping [rad/s]
- ``<root>/rotors/sent``         Scalars: Omega_1..4 after clipping to the design range [rad/s]
- ``<root>/rotors/design_range`` Scalars: the range's lower and upper bound [rad/s]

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
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import rerun as rr

from gcs_tools.studies.closed_loop import FlightRecord

TIMELINE = "sim_time"
DEFAULT_APPLICATION_ID = "quadsitl_compare"
# Colours per controller (RGB 0-255), the same as the PNG plots (matplotlib's tab10).
CONTROLLER_COLORS_RGB: dict[str, tuple[int, int, int]] = {
    "pid": (31, 119, 180),
    "geometric": (255, 127, 14),
    "smc": (44, 160, 44),
    "hybrid": (214, 39, 40),
}
DESIRED_COLOR_RGB = (40, 40, 40)
_AXIS_COLORS = [(214, 39, 40), (44, 160, 44), (31, 119, 180)]  # x/roll/p red, y/pitch/q green, z/yaw/r blue
_ROTOR_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189)]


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


def _time(t_s: np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=np.asarray(t_s, dtype=float))


def log_series(
    stream: rr.RecordingStream,
    entity: str,
    t_s: np.ndarray,
    values: np.ndarray,
    names: list[str] | None = None,
    colors: list[tuple[int, int, int]] | None = None,
) -> None:
    """Time series ``values`` ((T,) or (T, k)) at times ``t_s`` [s] as Scalars, in one batch.

    ``names`` and ``colors`` (one per column) are logged once, statically, as SeriesLines.
    """
    values = np.asarray(values, dtype=float)
    if names is not None or colors is not None:
        stream.log(entity, rr.SeriesLines(names=names, colors=colors), static=True)
    rr.send_columns(entity, indexes=[_time(t_s)], columns=rr.Scalars.columns(scalars=values), recording=stream)


def log_path(
    stream: rr.RecordingStream, entity: str, positions_m: np.ndarray, color: tuple[int, int, int] | None = None,
    radius_m: float = 0.05,
) -> None:
    """A static 3D path (LineStrips3D) through ``positions_m`` ((T, 3), m, world ENU)."""
    stream.log(
        entity,
        rr.LineStrips3D([np.asarray(positions_m, dtype=float)], colors=color, radii=radius_m),
        static=True,
    )


def log_positions(
    stream: rr.RecordingStream, entity: str, t_s: np.ndarray, positions_m: np.ndarray,
    color: tuple[int, int, int] | None = None, radius_m: float = 0.25,
) -> None:
    """A moving point: ``positions_m`` ((T, 3), m) at ``t_s`` [s], one point per time, in one batch."""
    if color is not None:
        stream.log(entity, rr.Points3D.from_fields(colors=[color], radii=[radius_m]), static=True)
    rr.send_columns(
        entity, indexes=[_time(t_s)], columns=rr.Points3D.columns(positions=np.asarray(positions_m, dtype=float)),
        recording=stream,
    )


def log_flight(
    stream: rr.RecordingStream,
    entity: str,
    record: FlightRecord,
    *,
    rotor_range_rad_s: tuple[float, float] | None = None,
    color: tuple[int, int, int] | None = None,
    stride: int = 1,
    static_paths: bool = True,
    reference_position_m: np.ndarray | None = None,
) -> None:
    """Send one flight under ``entity`` (see the module docstring for the subtree).

    ``rotor_range_rad_s`` (min, max) adds the design range as two flat series; ``stride`` keeps
    every n-th tick (the record is at the attitude rate, 500 Hz); ``static_paths`` also logs the
    flown and desired paths as static line strips (turn it off when streaming slices live).
    ``reference_position_m`` ((T, 3), m, one row per record tick) replaces the record's
    ``position_des_m`` as the desired position, e.g. ``trajectory.sample_many(record.t_s).position``:
    the record holds the 100 Hz position-loop sample between updates.
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    sl = slice(None, None, stride)
    t = record.t_s[sl]
    if len(t) == 0:
        return
    des_all = record.position_des_m if reference_position_m is None else np.asarray(reference_position_m, dtype=float)
    pos, des = record.position_m[sl], des_all[sl]
    if static_paths:
        log_path(stream, f"{entity}/world/path", pos, color)
        log_path(stream, f"{entity}/world/desired_path", des, DESIRED_COLOR_RGB, radius_m=0.03)
    log_positions(stream, f"{entity}/world/vehicle", t, pos, color)
    error = des - pos
    log_series(stream, f"{entity}/error/norm", t, np.linalg.norm(error, axis=1), ["|e|"], [color or (0, 0, 0)])
    log_series(stream, f"{entity}/error/xyz", t, error, ["e_x", "e_y", "e_z"], _AXIS_COLORS)
    euler_names = ["roll", "pitch", "yaw"]
    log_series(stream, f"{entity}/euler/actual", t, np.degrees(_unwrap_yaw(record.euler_zxy_rad[sl])),
               euler_names, _AXIS_COLORS)
    log_series(stream, f"{entity}/euler/desired", t, np.degrees(_unwrap_yaw(record.euler_zxy_des_rad[sl])),
               [f"{n} desired" for n in euler_names], _AXIS_COLORS)
    log_series(stream, f"{entity}/body_rate/actual", t, record.body_rate_rad_s[sl], ["p", "q", "r"], _AXIS_COLORS)
    rotor_names = [f"Omega_{i}" for i in range(1, 5)]
    log_series(stream, f"{entity}/rotors/requested", t, record.rotor_speed_requested_rad_s[sl],
               [f"{n} requested" for n in rotor_names], _ROTOR_COLORS)
    log_series(stream, f"{entity}/rotors/sent", t, record.rotor_speed_rad_s[sl], rotor_names, _ROTOR_COLORS)
    if rotor_range_rad_s is not None:
        lo, hi = rotor_range_rad_s
        bounds = np.column_stack((np.full(len(t), float(lo)), np.full(len(t), float(hi))))
        log_series(stream, f"{entity}/rotors/design_range", t, bounds, ["design min", "design max"],
                   [(120, 120, 120), (120, 120, 120)])


def _unwrap_yaw(euler_rad: np.ndarray) -> np.ndarray:
    """Euler angles (T, 3) with yaw unwrapped, so that a turn through 180 deg draws no jump."""
    out = np.array(euler_rad, dtype=float, copy=True)
    if len(out):
        finite = np.isfinite(out[:, 2])
        out[finite, 2] = np.unwrap(out[finite, 2], period=2.0 * math.pi)
    return out


def flight_entity(case_key: str, controller: str) -> str:
    """Entity root of one flight of a comparison, e.g. ``case_i/hybrid``."""
    return f"{case_key}/{controller}"
