"""bus.timing.DeadlineScheduler: its figures name the late tick, and may be read from another thread while the
loop ticks (bus.process.run_node logs them from the main thread, off the loop); bus.timing.run_idle: a real-time
loop's idle work only within its slack (a fake clock)."""

from __future__ import annotations

import json
import textwrap
import threading
import time

from bus import timing
from bus.timing import DeadlineScheduler, run_idle


def test_the_report_names_the_tick_that_started_latest():
    # GIVEN a 2 ms loop WHEN its 30th tick is held up 10 ms
    scheduler = DeadlineScheduler(0.002)
    for k in range(60):
        scheduler.wait()
        if k == 29:
            time.sleep(0.010)
    report = scheduler.report()
    # THEN the latest start is the tick after it (the 31st, index 30), at least 8 ms late, and counted an overrun
    assert report.late_max_tick == 30
    assert report.late_max_ms >= 8.0
    assert report.late_starts >= 1  # later than 5 ms
    assert report.overruns >= 1


def test_the_report_can_be_read_from_another_thread_while_the_loop_ticks():
    # GIVEN a loop ticking on its own thread
    scheduler = DeadlineScheduler(0.0005)
    stop = threading.Event()
    loop = threading.Thread(target=lambda: [scheduler.wait() for _ in iter(stop.is_set, True)], daemon=True)
    loop.start()
    try:
        # WHEN another thread reads its figures again and again THEN every read is whole (no deque mutated while
        # read) and the tick count only grows
        seen = 0
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            report = scheduler.report()
            assert report.ticks >= seen
            seen = report.ticks
            time.sleep(0.0002)
    finally:
        stop.set()
        loop.join(2.0)
    assert seen > 100


class FakeClock:
    """time.monotonic and time.sleep of bus.timing on a clock the test moves: starts late by the test's choice."""

    def __init__(self) -> None:
        self.now = 100.0
        self.oversleep_s: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds + (self.oversleep_s.pop(0) if self.oversleep_s else 0.0)


def test_the_percentiles_of_the_period_error_come_from_its_histogram_to_a_microsecond(monkeypatch):
    # GIVEN a 2 ms loop whose ticks start 10 us late, except every 50th (2 %), which starts 300 us late
    clock = FakeClock()
    monkeypatch.setattr(time, "monotonic", clock.monotonic)
    monkeypatch.setattr(time, "sleep", clock.sleep)
    scheduler = DeadlineScheduler(0.002)
    scheduler.wait()
    for k in range(1, 1001):
        clock.oversleep_s.append(300e-6 if k % 50 == 0 else 10e-6)
        scheduler.wait()
    report = scheduler.report()
    # THEN the period errors are about 0 (the schedule keeps its deadlines) and, after a late tick, the 300 us late
    # start and the next one, 290 us early: p50 0 us, p99 the 290-300 us of those, exact maximum and latest tick
    assert report.ticks == 1001 and report.overruns == 0
    assert report.period_error_p50_ms < 0.002
    assert 0.289 <= report.period_error_p99_ms <= 0.301
    assert abs(report.period_error_max_ms - 0.290) < 1e-6
    assert abs(report.late_max_ms - 0.300) < 1e-6
    assert report.late_max_tick == 50
    assert abs(report.late_max_at_s - (100.0 + 50 * 0.002 + 0.300e-3)) < 1e-9  # its deadline + 300 us
    assert report.late_starts == 0  # none later than 5 ms


def test_a_p99_beyond_20_ms_is_read_to_the_millisecond_not_cut_off(monkeypatch):
    # GIVEN a loop whose every 10th tick starts 35 ms late (a loop overloaded: 10 % of the periods are 35 ms off)
    clock = FakeClock()
    monkeypatch.setattr(time, "monotonic", clock.monotonic)
    monkeypatch.setattr(time, "sleep", clock.sleep)
    scheduler = DeadlineScheduler(0.002)
    scheduler.wait()
    for k in range(1, 501):
        clock.oversleep_s.append(0.035 if k % 10 == 0 else 0.0)
        scheduler.wait()
    report = scheduler.report()
    # THEN its p99 is the 35 ms (within the 1 ms bins above 20 ms), not the end of the fine range
    assert 34.0 <= report.period_error_p99_ms <= 36.0
    assert report.late_starts == 50


class _FakeClock:
    """Monotonic time that moves only by what the work says it costs."""

    def __init__(self, now_s: float = 100.0) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def _slices(clock: _FakeClock, cost_s: float, pending: int, log: list, name: str):
    left = [pending]

    def work(until_s: float) -> bool:
        log.append((name, clock.now_s, until_s))
        clock.now_s += cost_s
        left[0] -= 1
        return left[0] > 0

    return work


def test_idle_work_runs_only_within_the_slack_and_never_starts_after_its_end():
    # GIVEN slices of 30 us each, far more pending than fits, and 100 us of slack
    clock, log = _FakeClock(), []
    until_s = clock.now_s + 100e-6
    ran = run_idle([_slices(clock, 30e-6, 1000, log, "a"), _slices(clock, 30e-6, 1000, log, "b")], until_s, clock)
    # THEN every slice started before the end of the slack, in turn, and the last ran over by less than a slice
    assert ran == len(log) == 4 and [name for name, _, _ in log] == ["a", "b", "a", "b"]
    assert all(started < until_s for _, started, _ in log) and all(u == until_s for _, _, u in log)
    assert clock.now_s - until_s < 30e-6


def test_idle_work_stops_when_nothing_is_pending_and_runs_nothing_without_slack():
    clock, log = _FakeClock(), []
    ran = run_idle([_slices(clock, 1e-6, 2, log, "a"), _slices(clock, 1e-6, 3, log, "b")], clock.now_s + 1.0, clock)
    assert ran == 5 and [name for name, _, _ in log] == ["a", "b", "a", "b", "b"]  # each until done
    assert run_idle([_slices(clock, 1e-6, 9, log, "c")], clock.now_s, clock) == 0  # the deadline is here
    assert run_idle([], clock.now_s + 1.0, clock) == 0


def test_young_collections_in_the_slack_only_when_due_and_with_room_left(monkeypatch):
    from bus import process

    clock = _FakeClock()
    collected = []
    monkeypatch.setattr(process, "collect_young", lambda: collected.append(clock.now_s))
    young = process.YoungCollections(clock)
    plenty_s = process.COLLECT_SLACK_S * 2
    assert young.idle(clock.now_s + plenty_s) is False and collected == []  # not due yet
    clock.now_s += process.COLLECT_PERIOD_S + 1e-6
    assert young.idle(clock.now_s + process.COLLECT_SLACK_S / 2) is False and collected == []  # too little slack
    assert young.idle(clock.now_s + plenty_s) is False and collected == [clock.now_s]
    assert young.idle(clock.now_s + plenty_s) is False and len(collected) == 1 == young.collections  # not due again
    clock.now_s += process.COLLECT_OVERDUE_S + 1e-6
    assert young.idle(clock.now_s) is False and len(collected) == 2  # overdue: collected even without the room


def _fake_loop(monkeypatch) -> FakeClock:
    clock = FakeClock()
    monkeypatch.setattr(time, "monotonic", clock.monotonic)
    monkeypatch.setattr(time, "sleep", clock.sleep)
    monkeypatch.setattr(timing, "_window_marks", [])  # this process's window: not yet marked
    return clock


def _ticks(scheduler: DeadlineScheduler, clock: FakeClock, count: int, late_s=lambda k: 0.0) -> list[float]:
    """``count`` ticks, the k-th (of the loop's life) starting ``late_s(k)`` after its deadline; their starts."""
    starts = []
    for _ in range(count):
        if scheduler.next_deadline is not None:  # the first tick does not sleep: its deadline is its start
            clock.oversleep_s.append(late_s(scheduler.ticks))
        starts.append(scheduler.wait())
    return starts


def test_the_window_has_figures_of_its_own_and_the_start_up_before_it_is_kept_apart(monkeypatch):
    # GIVEN a 2 ms loop whose start-up (ticks 0-99) has every 10th tick 0.4 ms late and tick 20 7.3 ms late, then a
    # window (ticks 100-499) where only tick 300 starts late, 3.3 ms, and after it (ticks 500-599) tick 550 8.3 ms
    clock = _fake_loop(monkeypatch)
    scheduler = DeadlineScheduler(0.002)
    _ticks(scheduler, clock, 100, lambda k: 0.0073 if k == 20 else 0.0004 if k % 10 == 5 else 0.0)
    timing.mark_window()
    window_starts = _ticks(scheduler, clock, 400, lambda k: 0.0033 if k == 300 else 0.0)
    timing.mark_window()
    after_starts = _ticks(scheduler, clock, 100, lambda k: 0.0083 if k == 550 else 0.0)
    report = scheduler.report()
    # THEN the window counts its 400 ticks alone: its latest start the 3.3 ms of tick 300, none later than 5 ms, its
    # p99 that of its 400 periods (two off, by 3.3 and 1.3 ms: under the p99), not the start-up's 0.4 ms ones
    window = report.window
    assert window.ticks == 400 and window.late_starts == 0 and window.late_start_log == () and window.overruns == 1
    assert abs(window.late_max_ms - 3.3) < 1e-6 and window.late_max_tick == 300
    assert window.period_error_p99_ms < 0.002 and abs(window.period_error_max_ms - 3.3) < 1e-6
    assert report.window_from_s == window_starts[0] == window.first_start_s
    assert report.window_to_s == after_starts[0]
    # AND the start-up's figures are there beside it: tick 20's 7.3 ms start, counted and listed with its time
    startup = report.startup
    assert startup.ticks == 100 and startup.late_starts == 1 and startup.overruns == 1
    assert abs(startup.late_max_ms - 7.3) < 1e-6 and startup.late_max_tick == 20
    ((at_s, late_ms, tick),) = startup.late_start_log
    assert tick == 20 and abs(late_ms - 7.3) < 1e-6 and at_s == startup.late_max_at_s
    assert abs(startup.period_error_p99_ms - 7.3) < 0.002  # the 7.3 ms one: 1 % of its 99 periods is one
    # AND the whole life's are all of them together: its latest start tick 550's 8.3 ms, after the window
    assert report.ticks == 600 and report.late_starts == 2 and report.overruns == 3
    assert abs(report.late_max_ms - 8.3) < 1e-6 and report.late_max_tick == 550
    assert [entry[2] for entry in report.late_start_log] == [20, 550]
    assert 0.39 <= report.period_error_p99_ms <= 0.41  # 5 periods off by 1.3-8.3 ms, 20 by 0.4 ms in 599


def test_a_loop_started_after_the_window_opened_has_no_start_up(monkeypatch):
    clock = _fake_loop(monkeypatch)
    timing.mark_window()
    scheduler = DeadlineScheduler(0.002)
    starts = _ticks(scheduler, clock, 50, lambda k: 0.006 if k == 1 else 0.0)  # its second tick late
    report = scheduler.report()
    assert report.startup.ticks == 0 and report.window.ticks == 50 and report.window_to_s is None
    assert report.window_from_s == starts[0] and report.window.late_starts == 1  # its start is in the window


def test_an_unmarked_loop_reports_its_whole_life_alone_and_lists_only_the_first_late_starts(monkeypatch):
    clock = _fake_loop(monkeypatch)
    scheduler = DeadlineScheduler(0.002)
    _ticks(scheduler, clock, 200, lambda k: 0.006 if k % 4 == 1 else 0.0)  # 50 starts 6 ms late
    report = scheduler.report()
    assert report.startup is None and report.window is None and report.window_from_s is None
    assert report.late_starts == 50 and len(report.late_start_log) == timing.LATE_LOG_MAX
    assert [tick for _, _, tick in report.late_start_log] == [4 * k + 1 for k in range(timing.LATE_LOG_MAX)]


def test_the_window_is_opened_once_and_closed_once(monkeypatch):
    _fake_loop(monkeypatch)
    for t in (1.0, 2.0, 3.0):
        timing.mark_window(t)
    assert timing._window_marks == [1.0, 2.0]


def test_a_process_marks_its_loops_window_on_the_signal(tmp_path):
    # GIVEN a process whose loop runs under bus.process.run_node (as the vehicle and autopilot processes' do)
    script = textwrap.dedent("""
        import dataclasses, json, sys, threading
        from bus.process import run_node, stop_on_signals
        from bus.timing import DeadlineScheduler
        stop, ready = stop_on_signals(), threading.Event()
        scheduler = DeadlineScheduler(0.002)
        def run():
            while not stop.is_set():
                scheduler.wait()
                ready.set()
        run_node(run, lambda: None, ready, stop, lambda: "test")
        print(json.dumps(dataclasses.asdict(scheduler.report())), flush=True)
    """)
    import os
    import signal
    import subprocess
    import sys

    from bus.process import MARK_WINDOW_SIGNAL

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "QUADSITL_RT_PRIORITY": "off"}
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env,
                             start_new_session=True)
    try:
        assert child.stdout.readline().startswith("READY")
        # WHEN it is signalled twice, 0.3 s apart, then stopped
        os.kill(child.pid, MARK_WINDOW_SIGNAL)
        time.sleep(0.3)
        os.kill(child.pid, MARK_WINDOW_SIGNAL)
        time.sleep(0.1)
        os.kill(child.pid, signal.SIGTERM)
        out, _ = child.communicate(timeout=10.0)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait(5.0)
    # THEN its report has the window between the two marks (about 150 ticks of 2 ms), the start-up before it
    report = json.loads(out.splitlines()[-1])
    assert child.returncode == 0
    assert 0.2 < report["window_to_s"] - report["window_from_s"] < 0.6
    assert 75 <= report["window"]["ticks"] <= 300 and report["startup"]["ticks"] >= 1
    assert report["ticks"] > report["window"]["ticks"] + report["startup"]["ticks"]  # and ticks after it
