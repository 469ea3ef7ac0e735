"""The page a researcher reads: every table, verdict and figure of a comparison, as HTML, JSON and text.

:func:`build` turns a :class:`~gcs_tools.studies.study.Study` into a :class:`Page` of sections, each
with paragraphs, tables (cells already formatted) and figures; :func:`write_html` writes it as one
self-contained file (the PNGs embedded as data URIs, no script, no external resource: it opens
offline, and can be mailed), :func:`as_dict` gives the same content for ``--json`` and
:func:`render_text` for the terminal. One page model, three renderings, so they cannot disagree.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fcu.core.controllers.hybrid_integral import NAME as HYBRID_INTEGRAL
from gcs_tools.studies import sweeps as sw
from gcs_tools.studies.claim_figures import LOST_ERROR_M, MIN_SETTLED_S, TRANSIENT_S
from gcs_tools.studies.compare import (
    CASES,
    CONVERGENCE_THRESHOLD_M,
    convergence_text,
    format_case,
    format_claims,
    format_feasibility,
)
from gcs_tools.studies.conditions import PAPER_DISTRIBUTION
from gcs_tools.studies.montecarlo import FIGURES, format_monte_carlo
from gcs_tools.studies.verdicts import BASELINE, format_verdicts, verdict_cell
from quadrotor.params import RPM_PER_RAD_S
from quadrotor.scenario import CASE_II_AMPLITUDE

LABELS = {"pid": "PID", "geometric": "GTC", "smc": "SMC (ERL)", "hybrid": "Hybrid",
          HYBRID_INTEGRAL: "Hybrid + integral (not in the paper)"}


@dataclass(frozen=True)
class Table:
    key: str
    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Section:
    key: str
    title: str
    text: tuple[str, ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[str, ...] = ()  # file names of PNGs written next to the page


@dataclass(frozen=True)
class Page:
    title: str
    intro: tuple[str, ...]
    sections: tuple[Section, ...]


# ----- cells --------------------------------------------------------------------------------

def num(v: Any, digits: int = 3) -> str:
    """A number as a cell: '-' for NaN, 'never' for +inf."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "never" if v > 0 else "-inf"
    return f"{v:.{digits}f}"


def pct(v: float) -> str:
    return "-" if math.isnan(v) else f"{100.0 * v:.0f} %"


def _label(name: str) -> str:
    return LABELS.get(name, name)


def _table(key: str, title: str, columns: Sequence[str], rows: Iterable[Sequence[Any]], notes: Sequence[str] = ()) -> Table:
    return Table(key, title, tuple(columns), tuple(tuple(str(c) for c in r) for r in rows), tuple(notes))


# ----- the page -----------------------------------------------------------------------------

def build(study: Any) -> Page:
    """The page of ``study`` (a ``gcs_tools.studies.study.Study``)."""
    o = study.options
    intro = [
        f"Four controllers of Alqudsi, Kassem and El-Bayoumi (PID, GTC, SMC with ERL, the hybrid) on the paper's "
        f"mission ({study.trajectory.duration_s:g} s, {o.allocation} time allocation), window flown "
        f"{study.window_s:g} s, mixer {o.mixer_mode}; the claims judged as docs/paper.md \"Claims to reproduce\" says.",
        "Verdicts: holds or fails when every reading that bears on a claim agrees with the main one, depends "
        "otherwise (the readings that flip it are named); margins say how far the deciding figure is from flipping.",
    ]
    if study.interrupted:
        intro.append("INTERRUPTED: this page covers what finished; not flown: " + ", ".join(study.not_flown))
    for w in study.feasibility_warnings:
        intro.append(f"WARNING: {w}")
    sections = [_verdicts_section(study)]
    sections += [_case_section(study, case.key) for case, _ in CASES if study.cases[case.key].controllers]
    sections += [s for s in (_held_out_section(study), _sweeps_section(study), _decomposition_section(study),
                             _sliding_section(study), _ablation_section(study), _tuning_section(study)) if s is not None]
    sections.append(_run_section(study))
    return Page("quadsitl: the four controllers compared", tuple(intro), tuple(sections))


def _verdicts_section(study: Any) -> Section:
    table = study.verdicts
    main = _table("claims", "The paper's claims", ("case", "claim", "verdict", "main reading", "flipped by", "rule"),
                  [(v.case, v.claim, v.overall, verdict_cell(v.main), ", ".join(v.flips) or "-", v.main.rule)
                   for v in table.rows],
                  ["main reading: " + BASELINE.description + "; cell: verdict (margin: positive holds by that much)"])
    others = [r for r in table.readings if r is not BASELINE]
    readings = _table("readings", "Each claim under each reading", ("claim", "main reading", *(r.label for r in others)),
                      [(f"{v.case}: {v.claim}", verdict_cell(v.main), *(verdict_cell(v.cells.get(r.key)) for r in others))
                       for v in table.rows],
                      [f"{r.label}: {r.description}" for r in others] + ["n/a: the reading does not change this claim's "
                                                                        "figures"])
    reasons = _table("reasons", "Why (main reading)", ("case", "claim", "verdict", "figures"),
                     [(c.case, c.claim, c.verdict.value, c.reason) for c in study.claims])
    return Section("verdicts", "Verdicts", (), (main, readings, reasons))


def _case_section(study: Any, key: str) -> Section:
    case = study.cases[key]
    rr = study.rotor_range
    air = study.group("air")
    air_index = 0 if key == "case_i" else 1
    tracking = _table(
        f"{key}_tracking", f"{case.title}: tracking",
        ("controller", "convergence [s]", "RMS after conv. [m]", "max after 3 s [m]", "at turns [m]",
         "steady state max [m]", "steady state [% |A|]", "steady state RMS [m]", "ITAE [m s^2]",
         *(f"conv. {t:g} m [s]" for t in (0.02, 0.05, 0.2))),
        [(_label(n), convergence_text(f, case.window_s), num(f.metrics.rms_error_after_convergence_m, 4),
          num(f.max_error_after_transient_m), num(f.max_error_at_turns_m), num(f.metrics.steady_state_error_m),
          num(f.metrics.steady_state_percent_of(CASE_II_AMPLITUDE), 1), num(f.steady_state_rms_m),
          num(f.metrics.itae_m_s2, 2), *(num(f.convergence_time_by_threshold_s.get(t, math.nan), 2) for t in (0.02, 0.05, 0.2)))
         for n, f in case.controllers.items()],
        [f"convergence: the error stays below {CONVERGENCE_THRESHOLD_M:g} m to the end; 'unsettled (t)': below only in "
         f"the last {MIN_SETTLED_S:g} s or less, which is no convergence; steady state: over the second half; "
         f"% |A|: of |A| = {CASE_II_AMPLITUDE:g}" + (" (case (i) is undisturbed: a scale only)" if not case.disturbed else "")])
    rows = []
    for n, f in case.controllers.items():
        m = f.metrics
        air_hi, air_clip = "-", "-"
        if air is not None and n in air.figures:
            am, _ = air.figures[n].at(air_index)
            air_hi, air_clip = num(am.rotor_speed_max_rad_s, 1), num(am.time_clipped_s)
        rows.append((_label(n), num(m.rotor_speed_max_rad_s, 1), num(float(m.rotor_speed_max_rad_s) * RPM_PER_RAD_S, 0),
                     num(m.rotor_speed_min_rad_s, 1), num(m.time_clipped_s), num(f.rotor_speed_max_after_transient_rad_s, 1),
                     num(f.time_clipped_after_transient_s), air_hi, air_clip, num(m.rotor_speed_change_rad_s_per_ms),
                     num(m.body_rate_variation_rad_s, 1)))
    rotors = _table(
        f"{key}_rotors", f"{case.title}: rotor speeds with and without the lift-off, chattering",
        ("controller", "highest requested [rad/s]", "[rpm]", "lowest requested [rad/s]", "clipped [s]",
         "highest after 3 s [rad/s]", "clipped after 3 s [s]", "highest, air start [rad/s]", "clipped, air start [s]",
         "mean |dOmega| [rad/s per ms]", "TV(p,q,r) [rad/s]"),
        rows,
        [f"design range {rr.min_rad_s:.0f} .. {rr.max_rad_s:.2f} rad/s; requested = what Eq. 7 asks before the range is "
         f"met; 'after 3 s' leaves out the lift-off phase; 'air start' flies the same case started hovering in the air "
         f"(no lift-off at all)"])
    figures = tuple(p.name for p in _paper_figures(study, key))
    return Section(key, f"{case.title}: {_describe(key)}", (), (tracking, rotors), figures)


def _paper_figures(study: Any, key: str) -> list[Path]:
    return [Path(f"{key}_fig{first + k:02d}_{what}.png") for case, first in CASES if case.key == key
            for k, what in enumerate(("paths_3d", "positions", "euler_angles", "velocities", "body_rates",
                                      "position_error", "rotor_speeds"))]


def _describe(key: str) -> str:
    from gcs_tools.studies.compare import CASE_DESCRIPTIONS

    return CASE_DESCRIPTIONS.get(key, "")


def _held_out_section(study: Any) -> Section | None:
    mc = study.monte_carlo
    if mc is None or not mc.controllers:
        return None
    nominal = study.cases["case_ii"].controllers
    rows = []
    for n, s in mc.controllers.items():
        q = s.figures
        nom = nominal.get(n)
        rows.append((_label(n), s.vehicles, pct(s.converged_fraction), pct(s.lost_fraction), pct(s.clipped_fraction),
                     pct(s.clipped_after_transient_fraction),
                     *(f"{num(q[k].median)} / {num(q[k].p95)} / {num(q[k].worst)}"
                       for k in ("steady_state_error_m", "max_error_m", "itae_m_s2", "rotor_speed_max_rad_s")),
                     num(nom.metrics.steady_state_error_m) if nom else "-"))
    d = _distribution_text(mc)
    table = _table("held_out", "Held-out conditions beside the nominal case (ii)",
                   ("controller", "vehicles", "converged", "lost", "clipped", "clipped after 3 s",
                    "steady state [m] median / p95 / worst", "max error [m]", "ITAE [m s^2]", "highest request [rad/s]",
                    "nominal case (ii) steady state [m]"),
                   rows, [d, f"lost: not finite, or farther than {LOST_ERROR_M:g} m from the reference after {TRANSIENT_S:g} s; "
                             "clipped: some rotor request outside the design range"])
    text = (f"{mc.vehicles} of {mc.requested} vehicles flown by every controller (seed {mc.seed}); the tuner never saw "
            "them (its training set has its own seed)." + (" INTERRUPTED." if mc.interrupted else ""),)
    return Section("held_out", "Out of sample: the held-out set", text, (table,), ("held_out_distribution.png",))


def _distribution_text(mc: Any) -> str:
    d = PAPER_DISTRIBUTION
    return (f"conditions drawn at random: direction on the sphere (Delta_1 and Delta_2 apart), frequency "
            f"{d.frequency_rad_s[0]:g}-{d.frequency_rad_s[1]:g} rad/s (log-uniform), phase, |A| uniform up to "
            f"{d.amplitude_max:g}, mass and inertia 1 +- {d.parameter_error:g}; {mc.window_s:g} s flights from the ground")


def _sweeps_section(study: Any) -> Section | None:
    if not study.sweeps:
        return None
    tables = []
    for key, unit, title in (("frequency", "rad/s", "Frequency sweep (|A| = 3 along the diagonal, case (ii) otherwise)"),
                             ("amplitude", "", "Amplitude sweep (w = 1 rad/s, case (ii) otherwise)")):
        if key not in study.sweeps:
            continue
        sweeps = study.sweeps[key]
        values = [p.value for p in sweeps[0].points]
        rows = [(_label(s.controller), sw.describe_breaking_point(s, unit or "m/s^2"),
                 *(num(p.max_error_m) + ("*" if p.breaks else "") for p in s.points)) for s in sweeps]
        tables.append(_table(f"sweep_{key}", title, ("controller", "breaking point", *(f"{v:g}" for v in values)), rows,
                             [f"cells: max error after {TRANSIENT_S:g} s [m]; *: the point breaks; {sw.RULE}"]))
    return Section("sweeps", "Sweeps and breaking points", (), tuple(tables), ("sweep_frequency.png", "sweep_amplitude.png"))


def _decomposition_section(study: Any) -> Section | None:
    tables = []
    for case, _ in CASES:
        parts = study.decomposition.get(case.key) or {}
        if not parts:
            continue
        rows = [(_label(n), a.axis, num(a.bias_m, 4), num(a.periodic_amplitude_m, 4), num(a.rest_rms_m, 4), num(a.total_rms_m, 4))
                for n, axes in parts.items() for a in axes]
        tables.append(_table(f"{case.key}_error_axes", f"{case.title}: error per axis after {TRANSIENT_S:g} s",
                             ("controller", "axis", "bias [m]", "periodic at w [m]", "rest RMS [m]", "total RMS [m]"), rows,
                             ["e = r_des - r fitted by least squares as bias + a sin(w t) + b cos(w t) + rest; the bias is "
                              "what a constant force leaves (the +10 % mass the controllers do not know), the periodic part "
                              "what Eq. 30 forces at w"]))
    if not tables:
        return None
    return Section("error_axes", "Error per axis: bias, periodic part and the rest", (), tuple(tables))


def _sliding_section(study: Any) -> Section | None:
    tables, figures = [], []
    for case, _ in CASES:
        acts = study.layers.get(case.key) or {}
        if acts:
            rows = [(_label(n), a.loop, a.axis, num(a.outside_s, 2), pct(a.outside_fraction), num(a.last_outside_s, 2),
                     num(a.phi_final, 3)) for n, layer in acts.items() for a in layer]
            tables.append(_table(f"{case.key}_layer", f"{case.title}: when the boundary layer acts",
                                 ("controller", "loop", "axis", "S outside the layer [s]", "share of the flight",
                                  "last outside [s]", "phi at the end"), rows,
                                 ["inside the layer (|S| <= phi) the hybrid is exactly a critically damped PD (C^2, 2C); "
                                  "outside, its switching term is saturated"]))
        figures.append(f"{case.key}_sliding_variables.png")
    if not tables:
        return None
    return Section("sliding", "Sliding variables and the boundary layer", (), tuple(tables), tuple(figures))


def _ablation_section(study: Any) -> Section | None:
    ab = study.ablation
    if ab is None:
        return None
    names = ("pid", "hybrid")
    mc = study.monte_carlo
    rows = []
    for n, figs in [*((n, {k: study.cases[k].controllers.get(n) for k in ("case_i", "case_ii")}) for n in names),
                    (HYBRID_INTEGRAL, ab.figures)]:
        ii, i = figs.get("case_ii"), figs.get("case_i")
        if ii is None:
            continue
        bias = study.decomposition.get("case_ii", {}).get(n)
        held = mc.controllers.get(n) if mc else None
        rows.append((_label(n), convergence_text(i, study.window_s) if i else "-", num(ii.metrics.steady_state_error_m),
                     num(ii.steady_state_rms_m), num(bias[2].bias_m, 4) if bias else "-",
                     num(ii.max_error_after_transient_m), num(ii.metrics.rotor_speed_max_rad_s, 1),
                     f"{num(held.figures['steady_state_error_m'].median)} / {num(held.figures['steady_state_error_m'].p95)}"
                     if held else "-"))
    table = _table("ablation", "The hybrid with an integral term in its surface, beside PID and the hybrid",
                   ("controller", "case (i) convergence [s]", "case (ii) steady state max [m]", "steady state RMS [m]",
                    "z bias [m]", "max after 3 s [m]", "highest request [rad/s]", "held out steady state median / p95 [m]"),
                   rows, [f"NOT IN THE PAPER: S_I = e_dot + C e + K_I integral(e) in the position loop "
                          f"(fcu/core/controllers/hybrid_integral.py), the shipped hybrid gains and K_I = "
                          f"{study.ablation_gains.ki_position:.3g} 1/s^2 = "
                          f"{study.ablation_gains.ki_position / study.ablation_gains.c_position ** 2:.3g} C^2"])
    tables = [table]
    grid = _ablation_grid()
    if grid:
        tables.append(_table("ablation_grid", "The integral gain against the tuner's objective (training set)",
                             ("K_I / C^2", "K_I [1/s^2]", "objective", "mean ITAE [m s^2]", "mean time clipped [s]"),
                             [(f"{g['factor']:g}", num(g["ki_position"], 3), num(g["cost"], 2), num(g["mean_itae_m_s2"], 2),
                               num(g["mean_time_clipped_s"], 3)) for g in grid],
                             ["the hybrid's gains were tuned up to the rotor ceiling without an integrator: integral action "
                              "buys ITAE with clipping, so the objective's own minimum is K_I = 0 (no ablation); the "
                              "ablation flies K_I = C^2 / 4, the added pair critically damped (gcs_tools/studies/ablation.py)"]))
    return Section("ablation", "Ablation (not in the paper): how much of PID's advantage is its integrator", (),
                   tuple(tables))


def _ablation_grid() -> list[dict[str, Any]]:
    """The K_I grid of the shipped ablation's record (fcu/core/controllers/hybrid_integral_gains.json)."""
    import json
    from importlib import resources

    try:
        with resources.as_file(resources.files("fcu.core.controllers") / "hybrid_integral_gains.json") as path:
            return list(json.loads(Path(path).read_text()).get("grid", []))
    except (OSError, ValueError):
        return []


def _tuning_section(study: Any) -> Section | None:
    t = study.tuning
    if not t or not t.get("controllers"):
        return None
    rows = [(_label(n), c.get("status"), num(c.get("best_cost"), 4), ", ".join(num(x, 4) for x in c.get("seed_costs") or []),
             pct(c.get("relative_cost_spread") or math.nan), f"{c.get('converged_seeds')}/{c.get('seeds')}",
             c.get("evaluations"), "; ".join(c.get("near_bounds") or []) or "-")
            for n, c in t["controllers"].items()]
    text = (f"Shipped gains: fcu/core/controllers/default_gains.toml from the run of {t.get('date_utc')} "
            f"(tuning_record.json): population {t.get('population')}, {t.get('generations')} generations, seeds "
            f"{t.get('seeds')}, {t.get('evaluations_per_seed')} evaluations per seed for every controller; training set "
            f"{t.get('training')}; wall time {t.get('wall_time_s')} s.",) + ((f"Budget: {t['plan']}",) if t.get("plan") else ())
    table = _table("tuning", "Tuning", ("controller", "status", "best cost", "seeds' best costs", "spread", "converged seeds",
                                        "evaluations", "gains near a bound"), rows,
                   ["spread: (max - min) / min of the seeds' best costs; converged: the best cost fell by less than 1 % "
                    "over the last quarter of the generations"])
    return Section("tuning", "Where the gains come from", text, (table,))


def _run_section(study: Any) -> Section:
    w = study.wall
    rows = [(k.removesuffix("_s").replace("_", " "), num(v, 1)) for k, v in w.items()]
    return Section("run", "This run", (f"flown on {study.options.executor}, chunk size {study.options.chunk_size}, "
                                       f"held-out vehicles {study.options.monte_carlo} (seed {study.options.seed})",),
                   (_table("wall_time", "Wall time", ("part", "seconds"), rows),))


# ----- renderings ---------------------------------------------------------------------------

def as_dict(page: Page) -> dict[str, Any]:
    return {"title": page.title, "intro": list(page.intro), "sections": [
        {"key": s.key, "title": s.title, "text": list(s.text), "figures": list(s.figures),
         "tables": [{"key": t.key, "title": t.title, "columns": list(t.columns), "rows": [list(r) for r in t.rows],
                     "notes": list(t.notes)} for t in s.tables]} for s in page.sections]}


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:2em auto;max-width:1400px;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}h3{font-size:1.05em;margin-top:1.4em}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0;display:block;overflow-x:auto}
th,td{border:1px solid #ddd;padding:.25em .5em;text-align:left;vertical-align:top}th{background:#f4f4f4}
tr:nth-child(even) td{background:#fafafa}.note{font-size:.8em;color:#555;margin:.2em 0}
td.holds{background:#e6f4e6!important}td.fails{background:#fbe3e3!important}td.depends{background:#fff4d6!important}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}nav a{margin-right:1em}
"""


def _cell_class(text: str) -> str:
    """A verdict cell ("holds", "fails (-1.2 m)", "depends") is coloured; a rule ("holds if ...") is not."""
    for word in ("depends", "holds", "fails"):
        if text == word or text.startswith(word + " ("):
            return f' class="{word}"'
    return ""


def render_html(page: Page, images: dict[str, bytes] | None = None) -> str:
    """One self-contained page; ``images`` (file name -> PNG bytes) are embedded where the sections name them."""
    images = images or {}
    e = html.escape
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', f"<title>{e(page.title)}</title>",
           f"<style>{_CSS}</style></head><body>", f"<h1>{e(page.title)}</h1>"]
    out += [f"<p>{e(p)}</p>" for p in page.intro]
    out.append("<nav>" + "".join(f'<a href="#{e(s.key)}">{e(s.title.split(":")[0])}</a>' for s in page.sections) + "</nav>")
    for s in page.sections:
        out.append(f'<h2 id="{e(s.key)}">{e(s.title)}</h2>')
        out += [f"<p>{e(p)}</p>" for p in s.text]
        for t in s.tables:
            out.append(f'<h3 id="{e(t.key)}">{e(t.title)}</h3><table><thead><tr>'
                       + "".join(f"<th>{e(c)}</th>" for c in t.columns) + "</tr></thead><tbody>")
            for r in t.rows:
                out.append("<tr>" + "".join(f"<td{_cell_class(c)}>{e(c)}</td>" for c in r) + "</tr>")
            out.append("</tbody></table>")
            out += [f'<p class="note">{e(n)}</p>' for n in t.notes]
        for name in s.figures:
            if name in images:
                data = base64.b64encode(images[name]).decode("ascii")
                out.append(f'<figure><img alt="{e(name)}" src="data:image/png;base64,{data}">'
                           f"<figcaption class=\"note\">{e(name)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_html(page: Page, path: Path, images: Sequence[Path] = ()) -> Path:
    """The page as one file at ``path``, with the PNGs ``images`` (written next to it) embedded."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {p.name: p.read_bytes() for p in images if p.is_file()}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(render_html(page, data), encoding="utf-8")
    tmp.replace(path)
    return path


def render_table_text(t: Table) -> str:
    widths = [max([len(c)] + [len(r[i]) for r in t.rows]) for i, c in enumerate(t.columns)]
    lines = [t.title, "  " + "  ".join(c.ljust(w) for c, w in zip(t.columns, widths))]
    lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in t.rows]
    lines += [f"  ({n})" for n in t.notes]
    return "\n".join(lines)


# sections the text rendering prints from the page (the others have their own text form)
_TEXT_SECTIONS = ("sweeps", "error_axes", "sliding", "ablation", "tuning")


def render_text(study: Any, page: Page, outputs: Any, report_path: Path | None) -> str:
    """The terminal report: the cases and claims as before, every reading, then the page's other tables."""
    from gcs_tools.studies.compare import RotorRange

    rr: RotorRange = study.rotor_range
    parts = [format_feasibility(study.feasibility, study.vehicle, study.feasibility_warnings)]
    if page.intro[2:]:
        parts.append("\n".join(page.intro[2:]))
    parts += [format_case(study.cases[c.key], rr) for c, _ in CASES if study.cases[c.key].controllers]
    parts += [format_claims(study.claims), format_verdicts(study.verdicts)]
    if study.monte_carlo is not None:
        parts.append(format_monte_carlo(study.monte_carlo))
    for s in page.sections:
        if s.key in _TEXT_SECTIONS:
            parts.append(f"{s.title}\n" + "\n".join(s.text) + ("\n" if s.text else "")
                         + "\n\n".join(render_table_text(t) for t in s.tables))
    written = []
    if outputs.plots:
        written.append(f"figures: {len(outputs.plots)} PNG in {outputs.plots[0].parent}")
    if outputs.rerun:
        written.append(f"rerun: {outputs.rerun} (open with: rerun {outputs.rerun})")
    if report_path:
        written.append(f"report: {report_path}")
    if written:
        parts.append("Outputs: " + "; ".join(written))
    parts.append("Wall time: " + ", ".join(f"{k.removesuffix('_s').replace('_', ' ')} {v:.1f} s" for k, v in study.wall.items()))
    return "\n\n".join(parts)


__all__ = ["FIGURES", "Page", "Section", "Table", "as_dict", "build", "render_html", "render_text", "write_html"]
