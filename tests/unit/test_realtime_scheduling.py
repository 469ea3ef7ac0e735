"""bus.process.realtime_scheduling: the real-time loop's thread runs SCHED_FIFO where the system permits (as PX4
SITL spawns its tasks), falls back to normal priority with a log line where not, can be turned off, and a runaway is
put back to normal priority."""

from __future__ import annotations

import logging
import os
import threading
import time

import pytest

from bus import process
from bus.process import DEFAULT_RT_PRIORITY, RT_PRIORITY_ENV, realtime_priority, realtime_scheduling

linux_only = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling calls")


def fifo_permitted() -> bool:
    """Whether this process may make a thread SCHED_FIFO (root or CAP_SYS_NICE / RLIMIT_RTPRIO), tried on a thread."""
    permitted: list[bool] = []

    def attempt() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            permitted.append(True)
        except OSError:
            permitted.append(False)

    thread = threading.Thread(target=attempt)
    thread.start()
    thread.join()
    return permitted[0]


def on_a_thread(body):
    """``body()``'s result, run on a thread of its own (the scheduling calls change the calling thread)."""
    out: list = []
    thread = threading.Thread(target=lambda: out.append(body()))
    thread.start()
    thread.join(10.0)
    return out[0]


def policy() -> int:
    return os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK


def test_the_priority_is_the_default_unless_the_environment_says_otherwise():
    assert realtime_priority({}) == DEFAULT_RT_PRIORITY
    assert realtime_priority({RT_PRIORITY_ENV: "30"}) == 30
    for off in ("off", "0", "no", "OFF"):
        assert realtime_priority({RT_PRIORITY_ENV: off}) is None
    for wrong in ("100", "-3", "high"):
        with pytest.raises(ValueError, match=RT_PRIORITY_ENV):
            realtime_priority({RT_PRIORITY_ENV: wrong})


@linux_only
def test_not_permitted_the_loop_runs_at_normal_priority_and_says_so(monkeypatch, caplog):
    # GIVEN a system that refuses SCHED_FIFO (as for a user without CAP_SYS_NICE)
    def refuse(pid, policy_, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(process, "_limit_realtime_runaways", lambda: None)

    def inside():
        with realtime_scheduling({}) as priority:
            return priority, policy()

    # WHEN a loop asks for it THEN it runs at normal priority, and a warning names the refusal
    with caplog.at_level(logging.INFO, logger="bus.process"):
        assert on_a_thread(inside) == (None, os.SCHED_OTHER)
    assert any("SCHED_FIFO 10 not permitted" in r.getMessage() and r.levelno == logging.WARNING
               for r in caplog.records)


@linux_only
def test_turned_off_nothing_is_asked_of_the_system(monkeypatch, caplog):
    def must_not_be_called(*args):
        raise AssertionError("sched_setscheduler called although turned off")

    monkeypatch.setattr(os, "sched_setscheduler", must_not_be_called)
    with caplog.at_level(logging.INFO, logger="bus.process"):
        assert on_a_thread(lambda: realtime_scheduling({RT_PRIORITY_ENV: "off"}).__enter__()) is None
    assert any("normal priority" in r.getMessage() for r in caplog.records)


@linux_only
def test_permitted_the_thread_runs_fifo_within_and_normal_after_and_its_children_do_not_inherit_it():
    if not fifo_permitted():
        pytest.skip("SCHED_FIFO not permitted here (the fallback is tested above)")

    def inside():
        with realtime_scheduling({RT_PRIORITY_ENV: "5"}) as priority:
            within = (priority, policy(), os.sched_getparam(0).sched_priority)
            child: list[int] = []
            spawned = threading.Thread(target=lambda: child.append(policy()))
            spawned.start()
            spawned.join()
        return within, child[0], policy()

    within, child, after = on_a_thread(inside)
    assert within == (5, os.SCHED_FIFO, 5)
    assert child == os.SCHED_OTHER  # SCHED_RESET_ON_FORK: a thread the loop starts is a normal one
    assert after == os.SCHED_OTHER


@linux_only
def test_a_runaway_is_put_back_to_normal_priority_by_sigxcpu(caplog):
    if not fifo_permitted():
        pytest.skip("SCHED_FIFO not permitted here")
    demoted = threading.Event()
    seen: list[int] = []

    def inside():
        with realtime_scheduling({}):
            tid = threading.get_native_id()
            # WHEN RLIMIT_RTTIME's soft limit fires (the handler the main thread installs, called as the signal would)
            process._demote_realtime_threads(0, None)
            seen.append(os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK)
            demoted.set()

    with caplog.at_level(logging.ERROR, logger="bus.process"):
        on_a_thread(inside)
    # THEN the thread runs at normal priority, with an error line
    assert demoted.is_set() and seen == [os.SCHED_OTHER]
    assert any("without blocking" in r.getMessage() for r in caplog.records)


def test_the_runaway_limit_never_raises_a_limit_set_from_outside(monkeypatch):
    resource = pytest.importorskip("resource")
    calls: list[tuple[int, int]] = []
    monkeypatch.setattr(resource, "getrlimit", lambda which: (50_000, 100_000))
    monkeypatch.setattr(resource, "setrlimit", lambda which, limits: calls.append(limits))
    process._limit_realtime_runaways()
    assert calls == [(50_000, 100_000)]


def test_the_loop_thread_is_found_by_its_name_with_its_cpu_and_waits():
    started, stop = threading.Event(), threading.Event()

    def body():
        time.sleep(0.001)  # blocks once: a voluntary switch
        started.set()
        stop.wait(10.0)

    thread = threading.Thread(target=process.named_thread(body), name="loop-probe")
    thread.start()
    try:
        started.wait(5.0)
        figures = process.thread_figures(os.getpid(), "loop-probe")
    finally:
        stop.set()
        thread.join(5.0)
    if not os.path.exists("/proc/self/task"):
        pytest.skip("no /proc")
    assert figures is not None
    assert set(figures) == {"cpu_s", "runqueue_wait_s", "voluntary_switches", "involuntary_switches"}
    assert figures["voluntary_switches"] >= 1  # it slept
    assert process.thread_figures(os.getpid(), "no-such-thread") is None


@linux_only
def test_the_watchdog_puts_back_a_fifo_thread_that_ran_most_of_a_core_or_waited_for_others(monkeypatch, caplog):
    # GIVEN three SCHED_FIFO threads (CPU time, run-queue wait as /proc would say): a loop using 40 % of a core and
    # waiting 1 % of the time, a runaway using 95 %, a loop among too many real-time loops, waiting 30 %
    loop, runaway, crowded = 1001, 1002, 1003
    monkeypatch.setattr(process, "_realtime_threads", {loop, runaway, crowded})
    demoted: list[tuple[int, int]] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda tid, policy_, param: demoted.append((tid, policy_)))
    times = {loop: (10.0, 1.0), runaway: (10.0, 1.0), crowded: (10.0, 1.0)}
    watchdog = process.RealtimeWatchdog(times_s=times.get)
    with caplog.at_level(logging.ERROR, logger="bus.process"):
        # WHEN it looks at t = 0 s, then (too soon) at 0.5 s, then at 1 s
        assert watchdog.check(0.0) == []
        times.update({loop: (10.2, 1.005), runaway: (10.475, 1.0), crowded: (10.2, 1.15)})
        assert watchdog.check(0.5) == []
        times.update({loop: (10.4, 1.01), runaway: (10.95, 1.0), crowded: (10.4, 1.3)})
        # THEN the runaway and the crowded one are put back to normal priority, with an error line each, and not
        # looked at again; the loop keeps its priority
        assert sorted(watchdog.check(1.0)) == [runaway, crowded]
    assert sorted(demoted) == [(runaway, os.SCHED_OTHER), (crowded, os.SCHED_OTHER)]
    assert process._realtime_threads == {loop}
    messages = [r.getMessage() for r in caplog.records]
    assert any("ran 95 % of a core" in m for m in messages)
    assert any("waited 30 % of 1.0 s for other real-time work" in m for m in messages)
    assert watchdog.check(2.0) == [] and set(watchdog.last) == {loop}
