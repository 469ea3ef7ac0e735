"""Fixed-rate loops on the monotonic clock: absolute deadlines (no drift), overruns, jitter."""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class JitterReport:
    ticks: int
    overruns: int  # ticks started more than one period late (their deadlines were skipped)
    period_error_p50_ms: float  # |actual period - nominal|, to 1 us below 20 ms, to 1 ms above (DeadlineScheduler)
    period_error_p99_ms: float
    period_error_max_ms: float  # exact
    late_max_ms: float  # worst start after its deadline (exact)
    late_max_tick: int = 0  # which tick that was (0 = the loop's first)
    late_max_at_s: float = 0.0  # when it started (time.monotonic: one clock for every process of the machine)
    late_starts: int = 0  # ticks started more than LATE_BOUND_S after their deadline
    # The first LATE_LOG_MAX of those: (monotonic start s, ms late, tick); late_starts counts them all.
    late_start_log: tuple[tuple[float, float, int], ...] = ()
    first_start_s: float | None = None  # the first tick's (monotonic); None before it
    # The measuring window (mark_window: a bench's SIGUSR1 to the process, bus.process.run_node): the figures of
    # the ticks before it (the loop's start-up) and of those in it, each counted on its own. None: not marked.
    startup: JitterReport | None = None
    window: JitterReport | None = None
    window_from_s: float | None = None  # its first tick's start (monotonic)
    window_to_s: float | None = None  # the first tick's after it; None: still open (the window runs to the end)

    def line(self) -> str:
        return (f"{self.ticks} ticks, {self.overruns} overruns, period error p50 {self.period_error_p50_ms:.3f} ms "
                f"p99 {self.period_error_p99_ms:.3f} ms max {self.period_error_max_ms:.3f} ms, "
                f"latest start {self.late_max_ms:.3f} ms (tick {self.late_max_tick}), {self.late_starts} starts "
                f"later than {LATE_BOUND_S * 1e3:g} ms")


LATE_BOUND_S = 0.005  # issue 15: no tick later than 5 ms
ERROR_BIN_S = 1e-6  # the period error's histogram: 1 us bins up to FINE_RANGE_S,
FINE_RANGE_S = 0.020
COARSE_BIN_S = 1e-3  # then 1 ms bins up to 1 s; longer errors share the last bin (the maximum is kept exactly)
FINE_BINS = round(FINE_RANGE_S / ERROR_BIN_S)
ERROR_BINS = FINE_BINS + round((1.0 - FINE_RANGE_S) / COARSE_BIN_S)


LATE_LOG_MAX = 32  # the starts later than LATE_BOUND_S a report lists (each segment's first ones; all are counted)

_window_marks: list[float] = []  # this process's measuring window: when it was opened and when closed (monotonic)


def mark_window(now_s: float | None = None) -> None:
    """Open this process's measuring window (the first call) or close it (the second; later calls do nothing). Each
    :class:`DeadlineScheduler` of the process then counts its ticks from its next one on apart: the ticks before
    the window (the loop's start-up), those in it, those after it; its report gives each. One list append: safe in
    a signal handler (bus.process.run_node: SIGUSR1, sent by ``bench fleet`` once every loop flies and again at the
    end of its measured seconds)."""
    if len(_window_marks) < 2:
        _window_marks.append(time.monotonic() if now_s is None else now_s)


class _Tally:
    """The figures of one run of a loop's ticks (its start-up, its window, after it): a histogram of the period
    error, the worst start, the starts later than LATE_BOUND_S (the first LATE_LOG_MAX of them kept)."""

    __slots__ = ("ticks", "overruns", "error_counts", "error_max_s", "late_max_s", "late_max_tick", "late_max_at_s",
                 "late_starts", "late_log", "first_start_s")

    def __init__(self) -> None:
        self.ticks = self.overruns = self.late_starts = self.late_max_tick = 0
        self.error_counts = [0] * ERROR_BINS
        self.error_max_s = self.late_max_s = self.late_max_at_s = 0.0
        self.late_log: list[tuple[float, float, int]] = []
        self.first_start_s: float | None = None


def _report_of(tallies: list[_Tally]) -> JitterReport:
    """The figures of ``tallies`` together (a loop's whole life: all of them). Each histogram copied first (one short
    C call under the GIL each), the rest a few bytecodes per bin up to the p99."""
    counts = [list(t.error_counts) for t in tallies]
    p50, p99 = _percentiles_ms(counts, (0.50, 0.99))
    worst = max(tallies, key=lambda t: t.late_max_s)
    late_log = tuple(entry for t in tallies for entry in t.late_log)[:LATE_LOG_MAX]
    first = next((t.first_start_s for t in tallies if t.first_start_s is not None), None)
    return JitterReport(sum(t.ticks for t in tallies), sum(t.overruns for t in tallies), p50, p99,
                        max(t.error_max_s for t in tallies) * 1e3, worst.late_max_s * 1e3, worst.late_max_tick,
                        worst.late_max_at_s, sum(t.late_starts for t in tallies), late_log, first)


class DeadlineScheduler:
    """Wakes at start + k * period. A tick that starts a full period late counts as an overrun
    and the schedule skips the missed deadlines instead of bursting to catch up.

    The figures are kept as they come, in O(1) per tick: a histogram of the period error (1 us bins to 20 ms,
    1 ms bins to 1 s) and the worst start. They used to be the last 100,000 values, whose percentiles another thread
    computed in numpy: those C calls (the list to an array 2-30 ms, the percentiles 10-100 ms on this loaded
    machine) held the GIL all along and made the loop's tick late every ``REPORT_PERIOD_S`` (docs/field-notes.md,
    "Real-time loops: stalls and priority"). Once the process's measuring window is marked (:func:`mark_window`),
    the ticks before it, in it and after it are kept apart (a tally each), so that a report gives the window's
    figures and the start-up's beside the whole life's.
    """

    def __init__(self, period_s: float) -> None:
        self.period = period_s
        self.next_deadline: float | None = None
        self.last_start: float | None = None
        self.ticks = 0
        self.overruns = 0
        self._tallies = [_Tally()]  # [start-up, window, after]: one per mark seen
        self._tally = self._tallies[0]
        self._bounds_s: list[float] = []  # the first tick's start of each tally after the first

    def wait(self, wake: threading.Event | None = None, wake_margin_s: float = 0.0007) -> float | None:
        """Sleep until the next deadline; return the monotonic time the tick starts. With ``wake``, return
        None at once when it is set before the deadline (cleared; the tick is still to come), unless the
        deadline is less than ``wake_margin_s`` away: work done then would make the tick late."""
        now = time.monotonic()
        if self.next_deadline is None:
            self.next_deadline = now
        delay = self.next_deadline - now
        if delay > 0.0:
            if wake is None or delay < wake_margin_s:
                time.sleep(delay)
            elif wake.wait(delay):
                wake.clear()
                return None
            now = time.monotonic()
        t = self._tally
        if len(self._tallies) <= len(_window_marks):  # the window opened or closed: this tick starts a tally
            t = self._next_tally(now)
        late = now - self.next_deadline
        if late > self.period:
            self.overruns += 1
            t.overruns += 1
            self.next_deadline += self.period * int(late / self.period)
        if late > t.late_max_s:
            t.late_max_s, t.late_max_tick, t.late_max_at_s = late, self.ticks, now
        if late > LATE_BOUND_S:
            t.late_starts += 1
            if len(t.late_log) < LATE_LOG_MAX:
                t.late_log.append((now, late * 1e3, self.ticks))
        if self.last_start is not None:
            error = abs(now - self.last_start - self.period)
            t.error_counts[_error_bin(error)] += 1
            if error > t.error_max_s:
                t.error_max_s = error
        if t.first_start_s is None:
            t.first_start_s = now
        self.last_start = now
        self.next_deadline += self.period
        self.ticks += 1
        t.ticks += 1
        return now

    def _next_tally(self, now: float) -> _Tally:
        while len(self._tallies) <= len(_window_marks):  # a loop started after the window opened: no start-up
            self._tallies.append(_Tally())
            self._bounds_s.append(now)
        self._tally = self._tallies[-1]
        return self._tally

    def report(self) -> JitterReport:
        """The figures so far; with the window marked, the start-up's and the window's in it too. May be called from
        another thread than the loop's: the histograms are copied first (one short C call under the GIL each), the
        rest is a few bytecodes per bin, so the loop thread gets the GIL back within a switch interval."""
        tallies, bounds = list(self._tallies), list(self._bounds_s)
        life = _report_of(tallies)
        if len(tallies) == 1:
            return life
        return dataclasses.replace(life, startup=_report_of(tallies[:1]), window=_report_of(tallies[1:2]),
                                   window_from_s=bounds[0], window_to_s=bounds[1] if len(bounds) > 1 else None)


def _error_bin(error_s: float) -> int:
    if error_s < FINE_RANGE_S:
        return int(error_s / ERROR_BIN_S)
    return min(FINE_BINS + int((error_s - FINE_RANGE_S) / COARSE_BIN_S), ERROR_BINS - 1)


def _bin_value_ms(index: int) -> float:
    """A histogram bin's value: its middle, in ms."""
    if index < FINE_BINS:
        return (index + 0.5) * ERROR_BIN_S * 1e3
    return (FINE_RANGE_S + (index - FINE_BINS + 0.5) * COARSE_BIN_S) * 1e3


def _percentiles_ms(histograms: list[list[int]], quantiles: tuple[float, ...]) -> list[float]:
    """The ascending ``quantiles`` of the period error's ``histograms`` together, each the middle of its bin, in ms
    (0 if empty). A loop in bytecode that stops at the last quantile (the loop's p99 is within its first few
    hundred bins): no long C call keeps the GIL from the loop thread."""
    total = sum(sum(h) for h in histograms)
    if not total:
        return [0.0 for _ in quantiles]
    targets, found, running = [q * total for q in quantiles], [], 0
    columns = histograms[0] if len(histograms) == 1 else map(sum, zip(*histograms))
    for index, count in enumerate(columns):
        running += count
        while len(found) < len(targets) and running >= targets[len(found)]:
            found.append(_bin_value_ms(index))
        if len(found) == len(targets):
            break
    return found


# A slice of idle work: given the time [s, time.monotonic] the loop's slack ends, does one small piece of what is
# pending (a few flight-log samples, a young collection) and says whether more is pending.
IdleWork = Callable[[float], bool]
IDLE_MARGIN_S = 0.00025  # slices start only this long before the next deadline (a slice takes tens of us)


def run_idle(work: Sequence[IdleWork], until_s: float, clock: Callable[[], float] = time.monotonic) -> int:
    """A real-time loop's slack, after a tick's work: slices of ``work`` in turn while ``clock()`` is before
    ``until_s`` (the next deadline minus a margin), until none has more pending. A slice is never started after
    ``until_s``; each is small, so the next tick starts on time. Returns the slices run."""
    pending = list(work)
    slices = k = 0
    while pending and clock() < until_s:
        k %= len(pending)
        if pending[k](until_s):
            k += 1
        else:
            del pending[k]
        slices += 1
    return slices


class Pacer:
    """Lockstep pacing: vehicle time t may not run ahead of wall time by more than t / speed."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self.origin: float | None = None
        self.origin_vehicle_s = 0.0

    def restart(self, vehicle_time_s: float) -> None:
        self.origin = time.monotonic()
        self.origin_vehicle_s = vehicle_time_s

    def wait(self, vehicle_time_s: float) -> None:
        if self.speed <= 0.0:  # unpaced
            return
        if self.origin is None:
            self.restart(vehicle_time_s)
        due = self.origin + (vehicle_time_s - self.origin_vehicle_s) / self.speed
        delay = due - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)


def bare_loop(period_s: float, seconds: float) -> JitterReport:
    """The machine's own jitter, as a baseline beside the real-time loops: a thread set up as theirs (by
    bus.process: frozen garbage collector, switch interval, name, priority) that only waits for its deadlines."""
    from bus import process

    process.settle_memory()
    sys.setswitchinterval(process.GIL_SWITCH_INTERVAL_S)
    process.watch_realtime_runaways()
    scheduler = DeadlineScheduler(period_s)

    def loop() -> None:
        with process.realtime_scheduling():
            end = time.monotonic() + seconds
            while scheduler.wait() < end:
                pass

    runner = threading.Thread(target=process.named_thread(loop), name=process.LOOP_THREAD_NAME, daemon=True)
    runner.start()
    watchdog = process.RealtimeWatchdog()
    while runner.is_alive():
        watchdog.check(time.monotonic())
        runner.join(0.1)
    return scheduler.report()


def main(argv: list[str] | None = None) -> int:
    """``python -m bus.timing --period-s 0.002 --seconds 20 [--stats FILE]``: the bare loop, its figures as JSON."""
    import argparse
    import dataclasses
    import json
    import logging
    from pathlib import Path

    parser = argparse.ArgumentParser(prog="python -m bus.timing", description=bare_loop.__doc__)
    parser.add_argument("--period-s", type=float, default=0.002)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--stats", type=Path, help="write the figures here (JSON) instead of stdout")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s baseline %(levelname)s %(message)s")
    figures = json.dumps(dataclasses.asdict(bare_loop(args.period_s, args.seconds)))
    if args.stats is None:
        print(figures)
    else:
        args.stats.write_text(figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
