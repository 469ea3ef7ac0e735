"""One Rerun layout for every flight: entity paths, colours, series, the blueprint.

The autopilot's live telemetry (the sink process, one subtree ``vehicle/<i>`` per vehicle) and the
in-process studies' recordings (``gcs_tools.studies.recording``, one subtree per case and
controller, e.g. ``case_i/hybrid``) both send rows of the flight sample schema
(:class:`quadrotor.flight_sample.FlightTable`) through :func:`send_samples`, under a root:

- ``world/vehicle``           Transform3D: position [m, ENU] and attitude; ``world/vehicle/shape`` a
                              static quadrotor (arms, rotor discs, body axes)
- ``world/path``              Points3D: where the vehicle was (the 3D view shows all up to the cursor)
- ``world/desired``           Points3D: the reference position [m]
- ``world/desired_path``      LineStrips3D: the planned reference (:func:`send_planned_path`)
- ``world/waypoints``         Points3D with labels, ``world/target`` the item flown to (the sink)
- ``error/position``          x_des - x per axis and |x_des - x| [m]
- ``error/velocity``          v_des - v per axis and the norm [m/s] (where the producer records v_des)
- ``euler``                   roll, pitch, yaw (Z-X-Y, Eq. 2) and the desired ones [deg]
- ``body_rate``               p, q, r and the desired ones [rad/s]
- ``rotors``                  Omega_1..4 sent and the design range [rad/s]
- ``rotors/requested``        Omega_1..4 as Eq. 7 asked, before the mixer's limits [rad/s]
- ``wrench/thrust`` ``wrench/torque``   u1 [N] and U2 [N m]
- ``sliding/position`` ``sliding/attitude``   S and phi(t) per axis (Eq. 13, 19), SMC and hybrid only
- ``disturbance``             Delta_1 (Eq. 30) [m/s^2]
- ``log``                     TextLog (the sink: STATUSTEXTs, items reached, overruns, drops)

The timeline is ``sim_time``, vehicle time as a duration [s]. Live rows also carry ``log_time``
(the timeline Rerun's own ``log`` calls get): the wall-clock time the autopilot took each sample;
their row ids carry it too, so the viewer's latency figure (now minus the row id's time) counts
from the sample, not from when the sink got round to sending it. Cost: one ``send_columns`` (or
one chunk) per entity and batch (0.17 us per scalar against 34 us per ``log`` call,
docs/field-notes.md).
"""

from __future__ import annotations

import math
import secrets
from collections.abc import Iterable, Sequence

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import Chunk

from quadrotor.flight_sample import VECTORS, FlightTable

TIMELINE = "sim_time"
LOG_TIMELINE = "log_time"  # Rerun's name for the wall-clock time of a log call
ROW_ID_COLUMN = "rerun.controls.RowId"

RGB = tuple[int, int, int]
AXIS_COLORS: list[RGB] = [(214, 39, 40), (44, 160, 44), (31, 119, 180)]  # x / roll / p red, y green, z blue
LIGHT_AXIS_COLORS: list[RGB] = [(240, 150, 150), (150, 210, 150), (150, 180, 230)]  # desired / phi counterparts
ROTOR_COLORS: list[RGB] = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189)]
LIGHT_ROTOR_COLORS: list[RGB] = [(150, 190, 225), (255, 195, 140), (150, 210, 150), (200, 180, 220)]
GREY: RGB = (120, 120, 120)
DESIRED_RGB: RGB = (40, 40, 40)
TARGET_RGB: RGB = (255, 200, 0)
WAYPOINT_RGB: RGB = (255, 160, 0)
VEHICLE_COLORS: list[RGB] = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (255, 127, 14), (148, 103, 189),
                             (140, 86, 75)]
# Per controller, the same as the PNG plots (matplotlib's tab10, gcs_tools.studies.plots).
CONTROLLER_COLORS: dict[str, RGB] = {"pid": (31, 119, 180), "geometric": (255, 127, 14), "smc": (44, 160, 44),
                                     "hybrid": (214, 39, 40)}

_DEG = math.degrees(1.0)

# Plotted as they are: entity -> blocks of (vector or column of the schema, names, colours, unit conversion).
# Actual and desired (or S and phi) share an entity: one chunk per batch, fewer row ids in the file.
SERIES: dict[str, tuple[tuple[str, tuple[str, ...], list, float], ...]] = {
    "euler": (("euler_zxy_rad", ("roll", "pitch", "yaw"), AXIS_COLORS, _DEG),
              ("euler_zxy_des_rad", ("roll des", "pitch des", "yaw des"), LIGHT_AXIS_COLORS, _DEG)),
    "body_rate": (("body_rate_rad_s", ("p", "q", "r"), AXIS_COLORS, 1.0),
                  ("body_rate_des_rad_s", ("p des", "q des", "r des"), LIGHT_AXIS_COLORS, 1.0)),
    "rotors": (("rotor_speed_rad_s", ("Omega_1", "Omega_2", "Omega_3", "Omega_4"), ROTOR_COLORS, 1.0),),
    "rotors/requested": (("rotor_speed_requested_rad_s", ("Omega_1 req", "Omega_2 req", "Omega_3 req", "Omega_4 req"),
                          LIGHT_ROTOR_COLORS, 1.0),),
    "wrench/thrust": (("thrust_n", ("u1",), [(0, 0, 0)], 1.0),),
    "wrench/torque": (("torque_nm", ("U2_x", "U2_y", "U2_z"), AXIS_COLORS, 1.0),),
    "sliding/position": (("position_surface", ("S_x", "S_y", "S_z"), AXIS_COLORS, 1.0),
                         ("position_layer", ("phi_x", "phi_y", "phi_z"), LIGHT_AXIS_COLORS, 1.0)),
    "sliding/attitude": (("attitude_surface", ("S_phi", "S_theta", "S_psi"), AXIS_COLORS, 1.0),
                         ("attitude_layer", ("phi_phi", "phi_theta", "phi_psi"), LIGHT_AXIS_COLORS, 1.0)),
    "disturbance": (("disturbance_m_s2", ("Delta_1 x", "Delta_1 y", "Delta_1 z"), AXIS_COLORS, 1.0),),
}
# entity -> (desired vector, actual vector, names)
ERRORS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "error/position": ("position_des_m", "position_m", ("e_x", "e_y", "e_z", "|e|")),
    "error/velocity": ("velocity_des_m_s", "velocity_m_s", ("e_vx", "e_vy", "e_vz", "|e_v|")),
}
_DRAWN_ONLY_WITH_VALUES = ("sliding/position", "sliding/attitude", "rotors/requested")  # else nothing to say


def vehicle_root(instance: int) -> str:
    return f"vehicle/{instance}"


def send_shape(stream: rr.RecordingStream, root: str, arm_length_m: float, configuration: str, color: RGB) -> None:
    """Static: the quadrotor drawn at ``world/vehicle`` (arms, rotor discs, body axes) and the point styles."""
    arm = arm_length_m
    if configuration == "plus":  # rotors 1 and 3 on body x (quadrotor.params.allocation_matrix)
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
               rr.Arrows3D(vectors=[(1.5 * arm, 0, 0), (0, 1.5 * arm, 0), (0, 0, 1.5 * arm)], colors=AXIS_COLORS),
               static=True)
    stream.log(f"{root}/world/path", rr.Points3D.from_fields(colors=[color], radii=[0.03]), static=True)
    stream.log(f"{root}/world/desired", rr.Points3D.from_fields(colors=[DESIRED_RGB], radii=[0.05]), static=True)
    stream.log(f"{root}/world/target", rr.Points3D.from_fields(colors=[TARGET_RGB], radii=[0.15]), static=True)


def send_styles(stream: rr.RecordingStream, root: str, label: str, color: RGB) -> None:
    """Static: the names and colours of every plotted series, prefixed with ``label`` (flights share plots)."""
    names: dict[str, tuple[tuple[str, ...], list]] = {
        entity: (labels, [*AXIS_COLORS, color]) for entity, (_, _, labels) in ERRORS.items()}
    for entity, blocks in SERIES.items():
        names[entity] = (tuple(n for _, labels, _, _ in blocks for n in labels),
                         [c for _, _, colors, _ in blocks for c in colors])
    names["rotors"] = (names["rotors"][0] + ("design min", "design max"), names["rotors"][1] + [GREY, GREY])
    tag = f"{label} "
    for entity, (labels, colors) in names.items():
        stream.log(f"{root}/{entity}", rr.SeriesLines(names=[tag + n for n in labels], colors=colors), static=True)


def send_planned_path(stream: rr.RecordingStream, root: str, start_s: float, strip: Sequence) -> None:
    """The planned reference as a line strip [m, ENU] from vehicle time ``start_s``; cleared when empty."""
    stream.set_time(TIMELINE, duration=start_s)
    if len(strip):
        stream.log(f"{root}/world/desired_path", rr.LineStrips3D([strip], colors=[DESIRED_RGB], radii=0.02))
    else:
        stream.log(f"{root}/world/desired_path", rr.Clear(recursive=False))


class RowIds:
    """Row ids stamped with given times: Rerun's TUID layout (nanoseconds since the Unix epoch, then a counter,
    both big-endian), the counter starting at random like the SDK's, so several sinks never collide."""

    def __init__(self) -> None:
        self._next = secrets.randbits(62)

    def stamped(self, unix_s: np.ndarray) -> pa.Array:
        n = len(unix_s)
        words = np.empty((n, 2), dtype=">u8")
        words[:, 0] = np.round(np.asarray(unix_s, dtype=float) * 1e9).astype(np.uint64)
        words[:, 1] = self._next + np.arange(n, dtype=np.uint64)
        self._next += n
        return pa.FixedSizeBinaryArray.from_buffers(pa.binary(16), n, [None, pa.py_buffer(words.tobytes())])


class Rows:
    """How one batch of rows goes out: on ``sim_time``, and when their log times are known (live rows) also on
    ``log_time``, as chunks whose row ids carry those times."""

    def __init__(self, stream: rr.RecordingStream, t_s: np.ndarray, log_time_s: np.ndarray | None = None,
                 row_ids: RowIds | None = None) -> None:
        self.stream, self.t_s, self.log_time_s = stream, t_s, log_time_s
        self.row_ids = row_ids if row_ids is not None or log_time_s is None else RowIds()

    def send(self, entity: str, columns: Iterable, rows: np.ndarray | None = None) -> None:
        """``columns`` (an archetype's ``.columns(...)``) at every row, or at the rows where ``rows`` is True."""
        t = self.t_s if rows is None else self.t_s[rows]
        indexes = [rr.TimeColumn(TIMELINE, duration=t)]
        if self.log_time_s is None:
            rr.send_columns(entity, indexes=indexes, columns=columns, recording=self.stream)
            return
        log = self.log_time_s if rows is None else self.log_time_s[rows]
        indexes.append(rr.TimeColumn(LOG_TIMELINE, timestamp=log))
        batch = Chunk.from_columns(entity, indexes, columns).to_record_batch()
        i = batch.schema.get_field_index(ROW_ID_COLUMN)
        # An identified chunk (row ids and chunk id present) is kept as it is: the row ids go out as stamped.
        self.stream.send_chunks(Chunk.from_record_batch(batch.set_column(i, batch.schema.field(i),
                                                                         self.row_ids.stamped(log))))


def send_samples(stream: rr.RecordingStream, root: str, table: FlightTable,
                 rotor_range_rad_s: tuple[float, float], *, log_time_s: np.ndarray | None = None,
                 row_ids: RowIds | None = None) -> None:
    """One batch of rows as columns, one chunk per entity (the entities of the module docstring whose vectors
    ``table`` holds); ``log_time_s``: the wall-clock time [s, Unix] each row was taken (live telemetry)."""
    t = table.t_s
    out = Rows(stream, t, log_time_s, row_ids)

    def scalars(entity: str, values: np.ndarray) -> None:
        out.send(f"{root}/{entity}", rr.Scalars.columns(scalars=values))

    position = table.position_m
    if table.has("attitude_wxyz"):
        quat_wxyz = table.attitude_wxyz
        out.send(f"{root}/world/vehicle",
                 rr.Transform3D.columns(translation=position, quaternion=quat_wxyz[:, [1, 2, 3, 0]]))
    out.send(f"{root}/world/path", rr.Points3D.columns(positions=position))
    if table.has("position_des_m"):
        desired = table.position_des_m
        flying = np.isfinite(desired).all(axis=1)
        if flying.any():
            out.send(f"{root}/world/desired", rr.Points3D.columns(positions=desired[flying]), rows=flying)
    for entity, (desired_name, actual_name, _) in ERRORS.items():
        if table.has(desired_name) and table.has(actual_name):
            error = table.vector(desired_name) - table.vector(actual_name)
            scalars(entity, np.column_stack((error, np.linalg.norm(error, axis=1))))
    for entity, blocks in SERIES.items():
        if not all(table.has(vector) for vector, _, _, _ in blocks):
            continue
        values = np.column_stack([_block(table, name) * scale for name, _, _, scale in blocks])
        if entity in _DRAWN_ONLY_WITH_VALUES:
            if not np.isfinite(values).any():
                continue  # a controller without sliding surfaces, or on the ground
            values[np.isinf(values)] = np.nan  # no boundary layer (inf) draws nothing
        if entity == "rotors":
            lo, hi = rotor_range_rad_s
            values = np.column_stack((values, np.full(len(t), float(lo)), np.full(len(t), float(hi))))
        scalars(entity, values)


def _block(table: FlightTable, name: str) -> np.ndarray:
    """A vector (T, k) or a single column (T, 1) of the schema, by name."""
    return table.vector(name) if name in VECTORS else table.column(name)[:, None]


def blueprint(roots: Sequence[str]) -> rrb.Blueprint:
    """3D view and the log on the left, error and rotor plots in the middle, the rest in tabs on the right;
    every plot holds all ``roots`` (one entity subtree each), so vehicles or controllers compare side by side."""

    def contents(*subpaths: str) -> list[str]:
        return [f"+ /{root}/{sub}" for root in roots for sub in subpaths]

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
                plot("Rotor speeds requested by Eq. 7 [rad/s]", "rotors/requested"),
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
