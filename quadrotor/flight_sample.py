"""One sample schema for every record of a flight: named float columns, and tables read by name.

The autopilot's Rerun recorder (a row at the position rate), the in-process studies' flight record
(a row per attitude tick) and the vehicle process's trace (``python -m sim --trace``, a row per
tick) all write rows of :class:`FlightSample` (or a named subset of its columns, like the trace);
readers take a :class:`FlightTable` and ask for columns and vectors by name, never by index.

Units and frames are in the names: SI, world ENU, body FLU, angles [rad], vehicle time [s]. A
value that does not apply is NaN (on the ground there is no reference; PID and the geometric law
have no sliding surface); a boundary layer that does not exist (plain SMC) is inf.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np


class FlightSample(NamedTuple):
    """One instant of a flight, plain floats (see the module docstring for units and NaN)."""

    t_s: float  # vehicle time
    mission_seq: float  # the mission item flown to
    x_m: float  # position, world ENU
    y_m: float
    z_m: float
    vx_m_s: float  # velocity, world ENU
    vy_m_s: float
    vz_m_s: float
    qw: float  # attitude quaternion, body FLU -> world ENU
    qx: float
    qy: float
    qz: float
    x_des_m: float  # the reference position the sample is compared with
    y_des_m: float
    z_des_m: float
    vx_des_m_s: float  # the reference velocity
    vy_des_m_s: float
    vz_des_m_s: float
    roll_rad: float  # Z-X-Y Euler angles (Eq. 2)
    pitch_rad: float
    yaw_rad: float
    roll_des_rad: float  # of the desired attitude (Eq. 25)
    pitch_des_rad: float
    yaw_des_rad: float
    p_rad_s: float  # body rates, FLU
    q_rad_s: float
    r_rad_s: float
    p_des_rad_s: float
    q_des_rad_s: float
    r_des_rad_s: float
    rotor1_rad_s: float  # rotor speeds sent to the vehicle
    rotor2_rad_s: float
    rotor3_rad_s: float
    rotor4_rad_s: float
    rotor1_req_rad_s: float  # rotor speeds the law asked for (Eq. 7), before the mixer's limits
    rotor2_req_rad_s: float
    rotor3_req_rad_s: float
    rotor4_req_rad_s: float
    saturated: float  # 1.0 when a request left the rotor range, else 0.0
    thrust_n: float  # u1 (Eq. 23)
    torque_x_nm: float  # U2 (Eq. 24), body
    torque_y_nm: float
    torque_z_nm: float
    s_pos_x: float  # sliding surface S of the position loop (Eq. 13)
    s_pos_y: float
    s_pos_z: float
    phi_pos_x: float  # its boundary layer phi (Eq. 19)
    phi_pos_y: float
    phi_pos_z: float
    s_att_x: float  # sliding surface of the attitude loop
    s_att_y: float
    s_att_z: float
    phi_att_x: float
    phi_att_y: float
    phi_att_z: float
    dist_x_m_s2: float  # Delta_1, the linear disturbance (Eq. 30)
    dist_y_m_s2: float
    dist_z_m_s2: float


COLUMNS: tuple[str, ...] = FlightSample._fields
COLUMN: dict[str, int] = {name: i for i, name in enumerate(COLUMNS)}

# Named vectors: consecutive columns read together.
VECTORS: dict[str, tuple[str, ...]] = {
    "position_m": ("x_m", "y_m", "z_m"),
    "velocity_m_s": ("vx_m_s", "vy_m_s", "vz_m_s"),
    "attitude_wxyz": ("qw", "qx", "qy", "qz"),
    "position_des_m": ("x_des_m", "y_des_m", "z_des_m"),
    "velocity_des_m_s": ("vx_des_m_s", "vy_des_m_s", "vz_des_m_s"),
    "euler_zxy_rad": ("roll_rad", "pitch_rad", "yaw_rad"),
    "euler_zxy_des_rad": ("roll_des_rad", "pitch_des_rad", "yaw_des_rad"),
    "body_rate_rad_s": ("p_rad_s", "q_rad_s", "r_rad_s"),
    "body_rate_des_rad_s": ("p_des_rad_s", "q_des_rad_s", "r_des_rad_s"),
    "rotor_speed_rad_s": ("rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s", "rotor4_rad_s"),
    "rotor_speed_requested_rad_s": ("rotor1_req_rad_s", "rotor2_req_rad_s", "rotor3_req_rad_s", "rotor4_req_rad_s"),
    "torque_nm": ("torque_x_nm", "torque_y_nm", "torque_z_nm"),
    "position_surface": ("s_pos_x", "s_pos_y", "s_pos_z"),
    "position_layer": ("phi_pos_x", "phi_pos_y", "phi_pos_z"),
    "attitude_surface": ("s_att_x", "s_att_y", "s_att_z"),
    "attitude_layer": ("phi_att_x", "phi_att_y", "phi_att_z"),
    "disturbance_m_s2": ("dist_x_m_s2", "dist_y_m_s2", "dist_z_m_s2"),
}
# The vehicle's state as the trace and the wire carry it: time, position, velocity, attitude, body rates.
STATE_COLUMNS: tuple[str, ...] = ("t_s", *VECTORS["position_m"], *VECTORS["velocity_m_s"], *VECTORS["attitude_wxyz"],
                                  *VECTORS["body_rate_rad_s"])

NAN3 = (math.nan, math.nan, math.nan)
NAN4 = (math.nan, math.nan, math.nan, math.nan)


class FlightTable:
    """Rows of :class:`FlightSample` (or of a named subset of its columns) as one (T, W) float array.

    ``table.column("z_m")`` is a (T,) view, ``table.vector("position_m")`` (T, k); both also as attributes
    (``table.t_s``, ``table.position_m``). ``table.saturated`` is boolean."""

    def __init__(self, rows: np.ndarray, columns: Sequence[str] = COLUMNS) -> None:
        rows = np.asarray(rows, dtype=float)
        columns = tuple(columns)
        unknown = [c for c in columns if c not in COLUMN]
        if unknown:
            raise ValueError(f"not columns of the flight sample schema: {', '.join(unknown)}")
        rows = rows.reshape(-1, len(columns)) if rows.size == 0 else rows
        if rows.ndim != 2 or rows.shape[1] != len(columns):
            raise ValueError(f"rows of shape {rows.shape} for {len(columns)} columns")
        self.rows = rows
        self.columns = columns
        self._index = {name: i for i, name in enumerate(columns)}

    @classmethod
    def of_samples(cls, samples: Iterable[Sequence[float]], columns: Sequence[str] = COLUMNS) -> FlightTable:
        return cls(np.array(list(samples), dtype=float).reshape(-1, len(tuple(columns))), columns)

    @classmethod
    def from_npz(cls, path: str | Path, key: str) -> FlightTable:
        """A table saved with :meth:`save_npz` (rows under ``key``, column names under ``key + '_columns'``)."""
        with np.load(path) as data:
            return cls(data[key], [str(c) for c in data[f"{key}_columns"]])

    def npz_arrays(self, key: str) -> dict[str, np.ndarray]:
        """The arrays :meth:`from_npz` reads back, for ``np.savez(path, **table.npz_arrays(key), ...)``."""
        return {key: self.rows, f"{key}_columns": np.array(self.columns)}

    def __len__(self) -> int:
        return len(self.rows)

    def has(self, name: str) -> bool:
        return name in self._index or (name in VECTORS and all(c in self._index for c in VECTORS[name]))

    def column(self, name: str) -> np.ndarray:
        try:
            return self.rows[:, self._index[name]]
        except KeyError:
            raise KeyError(f"column {name!r} is not in this table ({', '.join(self.columns)})") from None

    def vector(self, name: str) -> np.ndarray:
        names = VECTORS[name]
        first = self._index.get(names[0])
        if first is not None and self.columns[first:first + len(names)] == names:
            return self.rows[:, first:first + len(names)]  # consecutive: a view
        return np.column_stack([self.column(c) for c in names])

    @property
    def saturated(self) -> np.ndarray:
        return self.column("saturated") > 0.5

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("_"):
            raise AttributeError(name)
        if name in VECTORS:
            return self.vector(name)
        if name in COLUMN:
            return self.column(name)
        raise AttributeError(f"{type(self).__name__} has no column or vector {name!r}")
