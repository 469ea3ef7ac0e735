"""Tests of the report page (gcs_tools.studies.report), the sweeps' breaking points, the error decomposition,
the boundary layer's activity and the worker pool, on constructed inputs."""

from __future__ import annotations

import html
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest

from gcs_tools.studies import analysis, parallel, report
from gcs_tools.studies import sweeps as sw

PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 64


def page() -> report.Page:
    tables = (report.Table("t1", "Results <1>", ("controller", "error [m]"), (("PID & co", "0.123"), ("Hybrid", "never")),
                           ("a note",)),)
    return report.Page("A page", ("intro",), (report.Section("s1", "Section one", ("text",), tables, ("fig.png", "gone.png")),))


def test_html_is_self_contained_and_holds_every_cell():
    # GIVEN a page with a table and a figure WHEN rendered with the figure's bytes
    text = report.render_html(page(), {"fig.png": PNG})
    # THEN every cell and title is there, escaped; the figure is embedded as a data URI; nothing is fetched
    for cell in ("Results <1>", "PID & co", "0.123", "never", "a note", "controller", "error [m]"):
        assert html.escape(cell) in text
    assert text.count("data:image/png;base64,") == 1
    assert "gone.png" not in text  # a figure that was not written is left out, not linked
    assert not re.search(r"(src|href)=\"(?!data:|#)", text)
    assert "http" not in text and "<script" not in text and "<link" not in text


def test_json_holds_the_same_content():
    d = report.as_dict(page())
    t = d["sections"][0]["tables"][0]
    assert t["rows"] == [["PID & co", "0.123"], ["Hybrid", "never"]] and t["columns"] == ["controller", "error [m]"]
    assert d["sections"][0]["figures"] == ["fig.png", "gone.png"] and d["title"] == "A page"


def test_cells_say_never_and_nothing():
    assert report.num(math.inf) == "never" and report.num(math.nan) == "-" and report.num(0.12345) == "0.123"


def point(value: float, error: float, clipped: float = 0.0, lost: bool = False) -> sw.SweepPoint:
    return sw.SweepPoint(value, error, error, 380.0, clipped, lost)


@pytest.mark.parametrize(("points", "expected"), [
    ((point(0, 0.1), point(3, 0.4), point(6, 1.2), point(9, 0.3, lost=True)), (6, "> 1 m")),
    ((point(0, 0.1), point(3, 0.4, clipped=0.002), point(6, 1.2)), (3, "clips")),
    ((point(0, 0.1), point(3, 0.9, lost=True)), (3, "lost")),
    ((point(0, 0.1), point(3, 0.9)), None),
    ((point(0, math.nan), point(3, math.nan)), None),  # a window without a figure after the transient breaks nothing
])
def test_the_breaking_point_is_the_first_value_that_breaks(points, expected):
    sweep = sw.Sweep("amplitude", "pid", points)
    b = sweep.breaking_point
    assert (None if b is None else (b.value, b.breaks)) == expected


def test_the_error_splits_into_bias_periodic_part_and_rest():
    # GIVEN an error with a known bias, a sinusoid at w = 2 rad/s and a small other tone
    t = np.arange(0.0, 25.0, 0.002)
    z = -0.05 + 0.2 * np.sin(2.0 * t + 0.3) + 0.01 * np.sin(7.3 * t)
    error = np.column_stack((0.02 * np.ones_like(t), np.zeros_like(t), z))
    parts = analysis.decompose_error(t, error, 2.0)
    # THEN the fit finds each part
    x, _, zz = parts
    assert x.bias_m == pytest.approx(0.02) and x.periodic_amplitude_m == pytest.approx(0.0, abs=1e-12)
    assert zz.bias_m == pytest.approx(-0.05, abs=1e-3) and zz.periodic_amplitude_m == pytest.approx(0.2, abs=1e-3)
    assert zz.rest_rms_m == pytest.approx(0.01 / math.sqrt(2.0), rel=0.05)
    # AND without a frequency everything but the bias is the rest
    assert analysis.decompose_error(t, error, None)[2].periodic_amplitude_m == 0.0


def test_layer_activity_counts_the_time_outside_the_layer():
    # GIVEN S outside the layer (|S| > phi) for the first 1.0 s on x only
    t = np.arange(0.0, 4.0, 0.5)
    s = np.zeros((len(t), 3))
    s[:2, 0] = 2.0
    record = SimpleNamespace(t_s=t, position_surface=s, position_layer=np.ones((len(t), 3)),
                             attitude_surface=np.zeros((len(t), 3)), attitude_layer=np.ones((len(t), 3)))
    acts = {(a.loop, a.axis): a for a in analysis.layer_activity(record)}
    assert acts[("position", "x")].outside_s == 1.0 and acts[("position", "x")].last_outside_s == 0.5
    assert acts[("position", "y")].outside_fraction == 0.0 and math.isnan(acts[("position", "y")].last_outside_s)
    # AND a law without a layer (phi = inf, plain SMC) has no activity to report
    no_layer = SimpleNamespace(**{**vars(record), "position_layer": np.full((len(t), 3), np.inf)})
    assert analysis.layer_activity(no_layer) == ()


class _Task:
    def __init__(self, value: int, interrupt: bool = False) -> None:
        self.value, self.interrupt = value, interrupt

    def run(self) -> int:
        if self.interrupt:
            raise KeyboardInterrupt
        return self.value * self.value


def test_an_interrupt_keeps_the_tasks_that_finished():
    done = parallel.run_tasks(parallel.run_task, [_Task(2), _Task(3), _Task(4, interrupt=True), _Task(5)],
                              executor=parallel.InProcess(),
                              progress=False)
    assert done.interrupted and done.results == {0: 4, 1: 9}


def test_tasks_run_on_two_processes():
    done = parallel.run_tasks(parallel.run_task, [_Task(k) for k in range(5)], executor=parallel.ProcessPool(2),
                              progress=False)
    assert not done.interrupted and done.results == {k: k * k for k in range(5)}


def test_the_tasks_handed_to_workers_survive_pickling():
    # GIVEN the tasks compare hands to its worker processes (a planned trajectory does not pickle: the tasks
    # carry its recipe) WHEN pickled and unpickled as the pool does
    import pickle

    from gcs_tools.studies.compare import RecordTask
    from gcs_tools.studies.conditions import nominal
    from gcs_tools.studies.montecarlo import PAPER_CONTROLLERS, MissionReference, plan_chunks
    from gcs_tools.studies.study import FigureTask

    reference = MissionReference("snap_optimal", 25.0)
    tasks = [RecordTask(PAPER_CONTROLLERS[0], reference, 1.0), *plan_chunks(nominal(), PAPER_CONTROLLERS[:1]),
             FigureTask((("plot_sweeps", ({}, (0.0, 1.0), "/nowhere"), {}),), "sweeps")]
    for task in tasks:
        copy = pickle.loads(pickle.dumps(task))
        # THEN each arrives whole, and the reference plans the same trajectory
        assert copy == task or str(copy) == str(task)
    assert pickle.loads(pickle.dumps(reference)).trajectory().waypoint_times_s == reference.trajectory().waypoint_times_s
