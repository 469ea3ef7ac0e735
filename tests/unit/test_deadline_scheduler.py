"""bus.timing.DeadlineScheduler: its figures name the late tick, and may be read from another thread while the
loop ticks (bus.process.run_node logs them from the main thread, off the loop)."""

from __future__ import annotations

import threading
import time

from bus.timing import DeadlineScheduler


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
