"""gcs_tools.bench.fleet's baseline beside the real-time loops: a bare loop in a process of its own (python -m
bus.timing), the machine's steal time and context switches, the loop threads' run-queue waits; their figures parse.
The loops judged over the measuring window, the start-up printed apart."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest

from bus.process import RT_PRIORITY_ENV
from bus.timing import JitterReport
from gcs_tools.bench.fleet import (
    _sched_label,
    _schedulings,
    baseline_line,
    end_baseline,
    late_log,
    loop_thread_figures,
    machine_counters,
    machine_figures,
    start_baseline,
    startup_line,
    window_figures,
)


def test_the_bare_loop_runs_in_its_own_process_and_its_figures_are_a_jitter_report(tmp_path: Path):
    # GIVEN the baseline process for 0.3 s at 2 ms (normal priority: the test asks the machine for nothing)
    stats = tmp_path / "baseline.json"
    process = start_baseline(0.3, 0.002, stats, {RT_PRIORITY_ENV: "off"})
    # WHEN it has finished THEN its figures read back as the loops' do, over about 150 ticks
    figures = end_baseline(process, stats, timeout_s=30.0)
    assert process.returncode == 0
    report = JitterReport(**figures)
    assert 100 <= report.ticks <= 160
    assert 0.0 <= report.period_error_p50_ms <= report.period_error_p99_ms <= report.period_error_max_ms


def test_a_baseline_that_left_no_figures_gives_none(tmp_path: Path):
    process = start_baseline(0.0, 0.002, tmp_path / "missing" / "baseline.json", {RT_PRIORITY_ENV: "off"})
    assert end_baseline(process, tmp_path / "missing" / "baseline.json", timeout_s=30.0) is None


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="Linux /proc")
def test_the_machine_counters_parse_from_proc_stat():
    before = machine_counters()
    after = machine_counters()
    assert before["total"] > 0 and 0 <= before["steal"] <= before["total"]
    assert after["context_switches"] >= before["context_switches"] > 0


def test_steal_is_a_share_of_all_cpu_time_and_switches_a_rate():
    figures = machine_figures({"total": 1000, "steal": 10, "context_switches": 500},
                              {"total": 1400, "steal": 14, "context_switches": 2500}, wall_s=2.0)
    assert figures == {"steal_percent": 1.0, "context_switches_per_s": 1000.0}


def test_a_loop_threads_waits_are_per_tick():
    before = {"cpu_s": 1.0, "runqueue_wait_s": 0.5, "voluntary_switches": 100, "involuntary_switches": 10}
    after = {"cpu_s": 1.2, "runqueue_wait_s": 0.6, "voluntary_switches": 2100, "involuntary_switches": 20}
    figures = loop_thread_figures(before, after, wall_s=2.0, period_s=0.002)  # 1000 ticks
    assert figures == pytest.approx({"cpu_us_per_tick": 200.0, "runqueue_wait_us_per_tick": 100.0,
                                     "involuntary_switches_per_s": 5.0, "voluntary_switches_per_tick": 2.0})
    assert loop_thread_figures(None, after, 2.0, 0.002) is None


def test_the_line_prints_the_baseline_beside_the_machine():
    bare = dataclasses.asdict(JitterReport(5000, 2, 0.01, 0.25, 3.9, 4.1, 17, 1012.5, 3))
    row = {"baseline": bare, "steal_percent": 0.5, "context_switches_per_s": 41000.0, "late_starts": 4,
           "latest_start_at_s": {"loops": 12.4961, "bare": 7.0963},
           "loop_threads": [{"runqueue_wait_us_per_tick": 1.5, "involuntary_switches_per_s": 0.4},
                            {"runqueue_wait_us_per_tick": 520.0, "involuntary_switches_per_s": 237.0}]}
    line = baseline_line(row)
    for text in ("p99 0.250 ms", "latest start 4.1 ms at +7.096 s", "overruns 2", "3 starts later than 5 ms",
                 "(the loops: 4, the latest at +12.496 s)", "steal 0.50 %", "41000 context switches",
                 "up to 520.0 us per tick", "up to 237.0 per s"):
        assert text in line
    assert "no figures" in baseline_line({**row, "baseline": None})


def test_both_schedulings_alternate_which_comes_first():
    assert _schedulings("default", 0) == [{}]
    assert _schedulings("off", 3) == [{RT_PRIORITY_ENV: "off"}]
    assert _schedulings("both", 0) == [{}, {RT_PRIORITY_ENV: "off"}]
    assert _schedulings("both", 1) == [{RT_PRIORITY_ENV: "off"}, {}]


def test_the_label_says_how_many_loops_ran_sched_fifo_and_how_many_were_put_back():
    assert _sched_label({RT_PRIORITY_ENV: "off"}, {}) == ", normal priority"
    assert _sched_label({}, {"fifo_loops": 2, "loops_reported": 2, "demoted_loops": 0}) == ", 2 of 2 loops SCHED_FIFO"
    assert _sched_label({}, {"fifo_loops": 2, "loops_reported": 2, "demoted_loops": 1}) == (
        ", 2 of 2 loops SCHED_FIFO, 1 put back to normal priority")


def _loop(name: str, startup: JitterReport, window: JitterReport | None) -> dict:
    life = dataclasses.replace(startup, ticks=startup.ticks + (window.ticks if window else 0),
                               late_start_log=startup.late_start_log + (window.late_start_log if window else ()))
    out = dataclasses.asdict(dataclasses.replace(life, startup=startup, window=window))
    return {"process": name, **out}


def test_a_loop_is_judged_by_its_window_and_by_its_whole_life_without_one():
    startup = JitterReport(500, 1, 0.01, 2.5, 7.2, 7.0, 40, 1000.08, 1, ((1000.08, 7.0, 40),), 999.0)
    window = JitterReport(10000, 0, 0.01, 0.09, 0.8, 1.2, 3000, 1006.0, 0, (), 1001.0)
    loop = _loop("sim-0-7", startup, window)
    assert window_figures(loop)["late_max_ms"] == 1.2 and window_figures(loop)["period_error_p99_ms"] == 0.09
    unmarked = {"process": "fcu-0-7", **dataclasses.asdict(startup)}  # a process that never got the mark
    assert window_figures(unmarked) is unmarked and window_figures(unmarked)["late_max_ms"] == 7.0


def test_the_late_starts_are_listed_in_time_order_from_the_window_start_with_their_phase():
    a = _loop("sim-0-7", JitterReport(1, 0, 0, 0, 0, 6.0, 9, 1000.0471, 1, ((1000.0471, 6.0, 9),)), None)
    b = _loop("fcu-0-7", JitterReport(1, 0, 0, 0, 0, 5.5, 2, 999.5225, 1, ((999.5225, 5.5, 2),)), None)
    listed = late_log([a, b], "startup", origin_s=1000.5)
    assert [(name, tick) for name, _, _, tick, _ in listed] == [("fcu-0-7", 2), ("sim-0-7", 9)]
    assert listed[0][1] == pytest.approx(-0.9775) and listed[1][4] == pytest.approx(47.1, abs=1e-6)
    assert late_log([a, b], "window", 1000.5) == []


def test_the_start_up_line_says_what_came_before_the_window_and_is_not_judged():
    row = {"startup_s": 2.31, "startup_worst_p99_ms": 2.5, "startup_latest_start_ms": 8.2, "startup_late_starts": 1,
           "startup_ticks": 2356, "life_worst_p99_ms": 2.5, "life_latest_start_ms": 8.2,
           "latest_start_at_s": {"startup": -0.384},
           "startup_late_log": [("sim-0-7", -0.384, 8.16, 945, 47.1)], "startup_stale_state_failsafes": 0,
           "startup_lost_command_stops": 8}
    line = startup_line(row)
    for text in ("the 2.31 s before the window (not judged)", "latest start 8.2 ms at -0.384 s",
                 "1 starts later than 5 ms in 2356 ticks", "sim-0-7 8.2 ms late at -0.38 s (tick 945, 47 ms past 100 ms)",
                 "of the failsafes above, 0 stale-state and 8 lost-command in it", "whole life: worst p99 2.500 ms"):
        assert text in line, text
    many = startup_line({**row, "startup_late_log": row["startup_late_log"] * 6})
    assert many.count("ms late at") == 4 and "2 more listed" in many
