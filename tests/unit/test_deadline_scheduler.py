"""bus.timing.DeadlineScheduler: its figures name the late tick, and may be read from another thread while the
loop ticks (bus.process.run_node logs them from the main thread, off the loop); bus.timing.run_idle: a real-time
loop's idle work only within its slack (a fake clock)."""

from __future__ import annotations

import threading
import time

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
