"""What a recorded flight's error is made of, and when the hybrid's boundary layer acts.

- :func:`decompose_error`: the tracking error per axis, e = r_des - r, after the transient, split
  by least squares into a constant (the bias: what a constant force leaves, here the 10 % mass
  error the controllers do not know), a sinusoid at the disturbance's frequency (the periodic part
  Eq. 30 forces) and the rest (the turns of the reference, the lift-off's tail, chattering).
- :func:`layer_activity`: per sliding loop (position, attitude) and axis, how long the surface S
  is outside the boundary layer |S| <= phi (Eq. 19) and the last time it is. Inside the layer the
  hybrid is exactly a critically damped PD with C^2 and 2C (docs/paper.md "Resolving the
  equations"); outside, its switching term (eta - phi_dot + F) sat(S/phi) is saturated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_tools.studies.claim_figures import TRANSIENT_S

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class AxisError:
    axis: str
    bias_m: float  # the constant of the fit
    periodic_amplitude_m: float  # amplitude of the sinusoid at the disturbance frequency (0 without one)
    rest_rms_m: float  # RMS of what is left
    total_rms_m: float  # RMS of the error itself


def decompose_error(t_s: np.ndarray, error_m: np.ndarray, frequency_rad_s: float | None,
                    from_s: float = TRANSIENT_S) -> tuple[AxisError, ...]:
    """Per axis of ``error_m`` ((T, 3), m) over ``t_s >= from_s``: bias + A sin(w t) + B cos(w t) + rest
    (least squares; without a frequency, bias + rest)."""
    keep = np.asarray(t_s) >= from_s
    t, e = np.asarray(t_s)[keep], np.asarray(error_m)[keep]
    if len(t) < 3:
        nan = math.nan
        return tuple(AxisError(a, nan, nan, nan, nan) for a in AXES)
    columns = [np.ones_like(t)]
    if frequency_rad_s:
        columns += [np.sin(frequency_rad_s * t), np.cos(frequency_rad_s * t)]
    basis = np.column_stack(columns)
    coeffs, *_ = np.linalg.lstsq(basis, e, rcond=None)
    rest = e - basis @ coeffs
    out = []
    for k, axis in enumerate(AXES):
        periodic = float(math.hypot(coeffs[1, k], coeffs[2, k])) if frequency_rad_s else 0.0
        out.append(AxisError(axis, float(coeffs[0, k]), periodic, float(np.sqrt(np.mean(rest[:, k] ** 2))),
                             float(np.sqrt(np.mean(e[:, k] ** 2)))))
    return tuple(out)


@dataclass(frozen=True)
class LayerActivity:
    loop: str  # "position" or "attitude"
    axis: str
    outside_fraction: float  # share of the ticks with |S| > phi
    outside_s: float  # time with |S| > phi [s]
    last_outside_s: float  # the last tick with |S| > phi [s]; NaN if never
    phi_final: float  # the layer's width at the end (its steady value (F + eta)/(C - K) once settled)


def layer_activity(record: Any) -> tuple[LayerActivity, ...]:
    """From a flight record with sliding surfaces and layers (the hybrid's); empty without a layer."""
    t = np.asarray(record.t_s)
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    out = []
    for loop in ("position", "attitude"):
        s = np.asarray(getattr(record, f"{loop}_surface"))
        phi = np.asarray(getattr(record, f"{loop}_layer"))
        if not np.all(np.isfinite(phi)):
            return ()
        for k, axis in enumerate(AXES):
            outside = np.abs(s[:, k]) > phi[:, k]
            last = float(t[outside][-1]) if np.any(outside) else math.nan
            out.append(LayerActivity(loop, axis, float(np.mean(outside)), float(np.sum(outside)) * dt, last,
                                     float(phi[-1, k])))
    return tuple(out)
