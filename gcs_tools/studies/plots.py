"""PNG figures of a controller comparison, laid out like the paper's Figs. 5-11 (case i) and 12-18 (case ii).

Matplotlib through its object API on the Agg canvas (``Figure`` + ``savefig``): no pyplot, no
global backend switch, nothing opens a window. All four controllers share each figure; where
overlaid lines would hide each other (angles, rates, rotor speeds), each controller gets its own
row of subplots with shared axes.

Per case, figure numbers offset from the case's first figure (5 for case i, 12 for case ii):

====  =====================================  ==========================
 +0   3D path vs the desired path            ``<case>_fig05_paths_3d.png``
 +1   x, y, z vs time (with desired)          ``..._positions.png``
 +2   Euler angles Z-X-Y (with desired)       ``..._euler_angles.png``
 +3   velocities (with desired)               ``..._velocities.png``
 +4   body rates p, q, r (with desired)       ``..._body_rates.png``
 +5   position error norm (linear and log)    ``..._position_error.png``
 +6   requested rotor speeds, design range    ``..._rotor_speeds.png``
====  =====================================  ==========================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fcu.core.trajectory import MinimumSnapTrajectory
from gcs_tools.studies.metrics import CONVERGENCE_THRESHOLD_M
from quadrotor.flight_sample import FlightTable
from quadrotor.params import RPM_PER_RAD_S

# Same colours as the Rerun recording (fcu.rerun.layout.CONTROLLER_COLORS): tab10.
CONTROLLER_COLORS: dict[str, str] = {"pid": "#1f77b4", "geometric": "#ff7f0e", "smc": "#2ca02c", "hybrid": "#d62728"}
CONTROLLER_LABELS: dict[str, str] = {"pid": "PID", "geometric": "GTC", "smc": "SMC (ERL)", "hybrid": "Hybrid"}
DESIRED_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.0}
DPI = 110


def _label(name: str) -> str:
    return CONTROLLER_LABELS.get(name, name)


def _color(name: str) -> str | None:
    return CONTROLLER_COLORS.get(name)


def _unwrap_deg(angles_rad: np.ndarray) -> np.ndarray:
    """(T, 3) Z-X-Y angles in degrees, yaw unwrapped so that a turn through 180 deg draws no jump."""
    out = np.array(angles_rad, dtype=float, copy=True)
    out[:, 2] = np.unwrap(out[:, 2])
    return np.degrees(out)


def _reference_m(rec: FlightTable, trajectory: MinimumSnapTrajectory | None) -> np.ndarray:
    """Desired position (T, 3) [m] at each recorded tick.

    From the trajectory when given: the record's ``position_des_m`` is the position loop's 100 Hz
    sample held between updates, so against it the error shows a sawtooth of up to |v| * 8 ms.
    """
    if trajectory is None:
        return rec.position_des_m
    return trajectory.sample_many(rec.t_s).position


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def plot_paths_3d(
    flights: Mapping[str, FlightTable], trajectory: MinimumSnapTrajectory, title: str, path: Path
) -> Path:
    """One 3D panel per controller: flown path (colour) against the desired path (dashed), waypoints."""
    names = list(flights)
    cols = 2 if len(names) > 1 else 1
    rows = math.ceil(len(names) / cols)
    fig = Figure(figsize=(6.0 * cols, 5.0 * rows), layout="constrained")
    waypoints = np.array(trajectory.waypoints_m)
    for i, name in enumerate(names):
        rec = flights[name]
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        ax.plot(*_reference_m(rec, trajectory).T, label="desired", **DESIRED_STYLE)
        ax.plot(*rec.position_m.T, color=_color(name), linewidth=1.4, label=_label(name))
        ax.scatter(*waypoints.T, color="black", s=14, depthshade=False)
        for k, w in enumerate(waypoints[:-1]):  # r9 = r1: label it once
            ax.text(w[0], w[1], w[2] + 1.0, f"r{k + 1}", fontsize=7)
        ax.scatter(*rec.position_m[0], color=_color(name), marker="^", s=30, depthshade=False, label="start")
        ax.set_xlabel("x east [m]")
        ax.set_ylabel("y north [m]")
        ax.set_zlabel("z up [m]")
        ax.set_title(_label(name))
        ax.view_init(elev=22, azim=-60)
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{title}: 3D trajectory tracking")
    return _save(fig, path)


def plot_positions(
    flights: Mapping[str, FlightTable], trajectory: MinimumSnapTrajectory | None, title: str, path: Path
) -> Path:
    """x, y, z against time, all controllers overlaid, desired dashed (position scale: tens of m)."""
    first = next(iter(flights.values()))
    return _plot_xyz(flights, lambda rec: rec.position_m, _reference_m(first, trajectory), "{axis} [m]",
                     f"{title}: position", path, linewidth=1.1)


def plot_velocities(
    flights: Mapping[str, FlightTable], trajectory: MinimumSnapTrajectory, title: str, path: Path
) -> Path:
    """Velocity components against time, overlaid, desired (from the trajectory) dashed."""
    first = next(iter(flights.values()))
    return _plot_xyz(flights, lambda rec: rec.velocity_m_s, trajectory.sample_many(first.t_s).velocity,
                     "v_{axis} [m/s]", f"{title}: linear velocity", path, linewidth=1.0)


def _plot_xyz(flights: Mapping[str, FlightTable], values, desired: np.ndarray, ylabel: str, title: str, path: Path,
              linewidth: float) -> Path:
    """Three stacked axes (x, y, z), every controller overlaid, the desired value dashed."""
    fig = Figure(figsize=(11.0, 8.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    first = next(iter(flights.values()))
    for j, axis in enumerate("xyz"):
        ax = axes[j]
        for name, rec in flights.items():
            ax.plot(rec.t_s, values(rec)[:, j], color=_color(name), linewidth=linewidth, label=_label(name))
        ax.plot(first.t_s, desired[:, j], label="desired", **DESIRED_STYLE)
        ax.set_ylabel(ylabel.format(axis=axis))
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=5, fontsize=8, loc="upper left")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    return _save(fig, path)


def _grid_per_controller(
    flights: Mapping[str, FlightTable],
    actual: Mapping[str, np.ndarray],
    desired: Mapping[str, np.ndarray] | None,
    column_labels: list[str],
    title: str,
    path: Path,
) -> Path:
    """Rows = controllers, columns = components; actual solid, desired dashed; y shared per column."""
    names = list(flights)
    ncols = len(column_labels)
    fig = Figure(figsize=(4.2 * ncols, 2.2 * len(names) + 0.8), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(names), ncols, sharex=True, sharey="col", squeeze=False))
    for i, name in enumerate(names):
        t = flights[name].t_s
        for j in range(ncols):
            ax = axes[i, j]
            ax.plot(t, actual[name][:, j], color=_color(name), linewidth=0.8, label="actual")
            if desired is not None:
                ax.plot(t, desired[name][:, j], label="desired", **{**DESIRED_STYLE, "linewidth": 0.8})
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(column_labels[j])
            if j == 0:
                ax.set_ylabel(_label(name), color=_color(name), fontweight="bold")
            if i == len(names) - 1:
                ax.set_xlabel("time [s]")
    axes[0, -1].legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    return _save(fig, path)


def plot_euler_angles(flights: Mapping[str, FlightTable], title: str, path: Path) -> Path:
    """Roll, pitch, yaw (Z-X-Y, Eq. 2) in degrees per controller, with the desired angles of Eq. 25."""
    actual = {n: _unwrap_deg(r.euler_zxy_rad) for n, r in flights.items()}
    desired = {n: _unwrap_deg(r.euler_zxy_des_rad) for n, r in flights.items()}
    return _grid_per_controller(flights, actual, desired, ["roll phi [deg]", "pitch theta [deg]", "yaw psi [deg]"],
                                f"{title}: Euler angles (Z-X-Y)", path)


def plot_body_rates(flights: Mapping[str, FlightTable], title: str, path: Path) -> Path:
    """Body rates p, q, r [rad/s] per controller, with the desired rates."""
    actual = {n: r.body_rate_rad_s for n, r in flights.items()}
    desired = {n: r.body_rate_des_rad_s for n, r in flights.items()}
    return _grid_per_controller(flights, actual, desired, ["p [rad/s]", "q [rad/s]", "r [rad/s]"],
                                f"{title}: body rates", path)


def plot_position_error(
    flights: Mapping[str, FlightTable], trajectory: MinimumSnapTrajectory | None, title: str, path: Path,
    convergence_time_s: Mapping[str, float] | None = None,
) -> Path:
    """|x_des - x| [m]: linear scale on top, log scale below with the 0.1 m convergence threshold.

    x_des is the trajectory at each tick when ``trajectory`` is given (see :func:`_reference_m`).
    """
    fig = Figure(figsize=(11.0, 7.5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    for name, rec in flights.items():
        e = np.linalg.norm(_reference_m(rec, trajectory) - rec.position_m, axis=1)
        top.plot(rec.t_s, e, color=_color(name), linewidth=1.1, label=_label(name))
        bottom.semilogy(rec.t_s, np.maximum(e, 1e-5), color=_color(name), linewidth=1.0)
        t_conv = (convergence_time_s or {}).get(name, math.nan)
        if math.isfinite(t_conv):
            for ax in (top, bottom):
                ax.axvline(t_conv, color=_color(name), linestyle=":", linewidth=1.0)
    bottom.axhline(CONVERGENCE_THRESHOLD_M, color="grey", linestyle="--", linewidth=1.0,
                   label=f"convergence threshold {CONVERGENCE_THRESHOLD_M:g} m")
    top.set_ylabel("|e| [m]")
    bottom.set_ylabel("|e| [m] (log)")
    bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3, which="both")
    top.legend(ncol=4, fontsize=8, loc="upper right")
    bottom.legend(fontsize=8, loc="lower left")
    note = " (dotted: convergence time)" if convergence_time_s else ""
    fig.suptitle(f"{title}: position error norm{note}")
    return _save(fig, path)


def plot_rotor_speeds(
    flights: Mapping[str, FlightTable], rotor_range_rad_s: tuple[float, float], title: str, path: Path,
    hover_rad_s: float | None = None,
) -> Path:
    """Rotor speeds Eq. 7 asked for (before clipping), one panel per controller, design range drawn.

    Negative values are signed square roots of a negative Omega^2 (the law asked for negative thrust).
    Right axis in rpm.
    """
    names = list(flights)
    lo, hi = rotor_range_rad_s
    fig = Figure(figsize=(11.0, 2.3 * len(names) + 0.8), layout="constrained")
    axes = fig.subplots(len(names), 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    rotor_colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd"]
    for ax, name in zip(axes, names):
        rec = flights[name]
        for k in range(4):
            ax.plot(rec.t_s, rec.rotor_speed_requested_rad_s[:, k], color=rotor_colors[k], linewidth=0.6,
                    label=f"Omega_{k + 1}")
        ax.axhspan(lo, hi, color="0.9", zorder=0)
        for bound, text in ((lo, "design min"), (hi, "design max")):
            ax.axhline(bound, color="red", linestyle="--", linewidth=1.0)
            ax.annotate(f"{text} {bound:.0f} rad/s", (1.0, bound), xycoords=("axes fraction", "data"),
                        xytext=(-4, 2), textcoords="offset points", fontsize=7, color="red", ha="right")
        if hover_rad_s is not None:
            ax.axhline(hover_rad_s, color="grey", linestyle=":", linewidth=0.8)
        clipped = float(np.sum(rec.saturated)) * (rec.t_s[1] - rec.t_s[0]) if len(rec.t_s) > 1 else 0.0
        ax.set_title(f"{_label(name)}: requested rotor speeds (clipped {clipped:.2f} s)", fontsize=9, loc="left")
        ax.set_ylabel("Omega [rad/s]")
        ax.secondary_yaxis("right", functions=(lambda w: w * RPM_PER_RAD_S, lambda r: r / RPM_PER_RAD_S)).set_ylabel(
            "[rpm]")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8, loc="lower right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: rotor speeds asked by Eq. 7 (shaded: design range)")
    return _save(fig, path)


def plot_case(
    flights: Mapping[str, FlightTable],
    trajectory: MinimumSnapTrajectory,
    rotor_range_rad_s: tuple[float, float],
    out_dir: Path,
    case_key: str,
    title: str,
    first_figure: int,
    *,
    convergence_time_s: Mapping[str, float] | None = None,
    hover_rad_s: float | None = None,
) -> list[Path]:
    """All seven figures of one case into ``out_dir``; returns their paths.

    ``first_figure`` is the paper's number of the case's 3D figure (5 for case i, 12 for case ii).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    def name(offset: int, what: str) -> Path:
        return out_dir / f"{case_key}_fig{first_figure + offset:02d}_{what}.png"

    return [
        plot_paths_3d(flights, trajectory, title, name(0, "paths_3d")),
        plot_positions(flights, trajectory, title, name(1, "positions")),
        plot_euler_angles(flights, title, name(2, "euler_angles")),
        plot_velocities(flights, trajectory, title, name(3, "velocities")),
        plot_body_rates(flights, title, name(4, "body_rates")),
        plot_position_error(flights, trajectory, title, name(5, "position_error"), convergence_time_s),
        plot_rotor_speeds(flights, rotor_range_rad_s, title, name(6, "rotor_speeds"), hover_rad_s),
    ]


# ----- beyond the paper's figures -------------------------------------------------------------

_LOOP_LABELS = {"position": "position loop (S_P, phi_P) [m/s]", "attitude": "attitude loop (S_R, phi_R) [rad/s]"}
_AXIS_COLORS = ("#d62728", "#2ca02c", "#1f77b4")


def _label_any(name: str) -> str:
    return "Hybrid + integral (not in the paper)" if name == "hybrid_integral" else _label(name)


def plot_sliding(flights: Mapping[str, FlightTable], title: str, path: Path) -> Path:
    """The sliding variables per controller and loop: S against phi (phase portrait, the layer |S| = phi
    dashed) and |S|, phi over time (log scale; shaded where S is outside the layer). SMC has no layer
    (phi = inf): only its |S| is drawn."""
    names = list(flights)
    fig = Figure(figsize=(12.0, 2.6 * 2 * len(names) + 0.8), layout="constrained")
    axes = fig.subplots(2 * len(names), 2, squeeze=False, gridspec_kw={"width_ratios": [1, 2]})
    for i, name in enumerate(names):
        rec = flights[name]
        for j, loop in enumerate(("position", "attitude")):
            portrait, series = axes[2 * i + j]
            s = np.asarray(getattr(rec, f"{loop}_surface"))
            phi = np.asarray(getattr(rec, f"{loop}_layer"))
            has_layer = bool(np.all(np.isfinite(phi)))
            t = rec.t_s
            for k, axis in enumerate("xyz"):
                color = _AXIS_COLORS[k]
                series.semilogy(t, np.maximum(np.abs(s[:, k]), 1e-6), color=color, linewidth=0.7, label=f"|S_{axis}|")
                if has_layer:
                    series.semilogy(t, phi[:, k], color=color, linestyle="--", linewidth=0.9, label=f"phi_{axis}")
                    portrait.plot(s[:, k], phi[:, k], color=color, linewidth=0.7, label=axis)
                    outside = np.abs(s[:, k]) > phi[:, k]
                    if np.any(outside):
                        series.fill_between(t, 1e-6, 1e6, where=outside, color=color, alpha=0.12, linewidth=0)
            if has_layer:
                top = float(np.nanmax(phi)) * 1.05
                reach = max(float(np.nanmax(np.abs(s))) * 1.1, 1e-3)
                portrait.plot([-top, 0.0, top], [top, 0.0, top], color="grey", linestyle="--", linewidth=0.8,
                              label="|S| = phi")
                portrait.set_xlim(-reach, reach)  # zoomed on S: a wide, steady layer would squeeze it to a dot
                portrait.set_ylim(0.0, top)
                portrait.set_xlabel("S")
                portrait.set_ylabel("phi")
                portrait.legend(fontsize=7, loc="lower right")
            else:
                portrait.text(0.5, 0.5, "no boundary layer\n(sign(S): phi = inf)", ha="center", va="center",
                              transform=portrait.transAxes)
                portrait.set_xticks([])
                portrait.set_yticks([])
            highest = [10.0, 2.0 * float(np.nanmax(np.abs(s)))] + ([1.5 * float(np.nanmax(phi))] if has_layer else [])
            series.set_ylim(1e-5, max(h for h in highest if np.isfinite(h)))  # the layer's width in view
            series.set_title(f"{_label_any(name)}: {_LOOP_LABELS[loop]}", fontsize=9, loc="left")
            series.grid(alpha=0.3, which="both")
            series.legend(ncol=6, fontsize=7, loc="upper right")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: sliding variables (shaded: S outside the boundary layer, the switching term saturated)")
    return _save(fig, path)


def plot_sweeps(sweeps: Mapping[str, list], rotor_range_rad_s: tuple[float, float], out_dir: Path) -> list[Path]:
    """Per sweep (frequency, amplitude): max error after the transient and highest rotor request per controller,
    the breaking point marked (x)."""
    from gcs_tools.studies.sweeps import BREAK_ERROR_M

    out = []
    for key, xlabel, log_x in (("frequency", "disturbance frequency w [rad/s] (|A| = 3)", True),
                               ("amplitude", "disturbance amplitude |A| [m/s^2, rad/s^2] (w = 1 rad/s)", False)):
        if key not in sweeps or not any(math.isfinite(p.max_error_m) for s in sweeps[key] for p in s.points):
            continue  # nothing to draw (a window shorter than the transient)
        fig = Figure(figsize=(11.0, 7.0), layout="constrained")
        top, bottom = fig.subplots(2, 1, sharex=True)
        for sweep in sweeps[key]:
            x = [p.value for p in sweep.points]
            color = _color(sweep.controller) or ("#9467bd" if sweep.controller == "hybrid_integral" else None)
            style = "--" if sweep.controller == "hybrid_integral" else "-"
            top.plot(x, [max(p.max_error_m, 1e-4) for p in sweep.points], style, marker="o", markersize=3, color=color,
                     label=_label_any(sweep.controller))
            bottom.plot(x, [p.rotor_speed_max_rad_s for p in sweep.points], style, marker="o", markersize=3, color=color)
            b = sweep.breaking_point
            if b is not None:
                top.plot([b.value], [max(b.max_error_m, 1e-4)], "x", color=color, markersize=11, markeredgewidth=2)
        top.axhline(BREAK_ERROR_M, color="grey", linestyle="--", linewidth=1.0, label=f"{BREAK_ERROR_M:g} m")
        top.set_yscale("log")
        top.set_ylabel("max |e| after 3 s [m] (log)")
        bottom.axhline(rotor_range_rad_s[1], color="red", linestyle="--", linewidth=1.0, label="design max")
        bottom.set_ylabel("highest request after 3 s [rad/s]")
        bottom.set_xlabel(xlabel)
        for ax in (top, bottom):
            ax.grid(alpha=0.3, which="both")
            if log_x:
                ax.set_xscale("log")
        top.legend(fontsize=8, ncol=3)
        bottom.legend(fontsize=8)
        fig.suptitle(f"{key.capitalize()} sweep (x: breaking point - lost, clips or beyond {BREAK_ERROR_M:g} m, after 3 s)")
        out.append(_save(fig, Path(out_dir) / f"sweep_{key}.png"))
    return out


def plot_held_out(fleets: Mapping[str, object], path: Path) -> Path:
    """Distributions over the held-out vehicles: steady-state error and max error after 3 s (empirical CDFs)."""
    fig = Figure(figsize=(11.0, 4.5), layout="constrained")
    left, right = fig.subplots(1, 2, sharey=True)
    for name, fleet in fleets.items():
        color = _color(name) or "#9467bd"
        style = "--" if name == "hybrid_integral" else "-"
        for ax, values in ((left, fleet.metrics.steady_state_error_m), (right, fleet.claims.max_error_after_transient_m)):
            v = np.sort(np.asarray(values, dtype=float)[np.isfinite(values)])
            if len(v):
                ax.step(v, np.arange(1, len(v) + 1) / len(v), style, where="post", color=color, label=_label_any(name))
    left.set_xlabel("steady-state error (max over the second half) [m]")
    right.set_xlabel("max error after 3 s [m]")
    left.set_ylabel("share of held-out vehicles")
    for ax in (left, right):
        ax.set_xscale("log")
        ax.grid(alpha=0.3, which="both")
    left.legend(fontsize=8)
    fig.suptitle("Held-out conditions (out of sample): empirical distributions per controller")
    return _save(fig, path)
