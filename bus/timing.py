"""Fixed-rate loops on the monotonic clock: absolute deadlines (no drift), overruns, jitter."""

from __future__ import annotations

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


class DeadlineScheduler:
    """Wakes at start + k * period. A tick that starts a full period late counts as an overrun
    and the schedule skips the missed deadlines instead of bursting to catch up.

    The figures are kept as they come, in O(1) per tick: a histogram of the period error (1 us bins to 20 ms,
    1 ms bins to 1 s) and the worst start. They used to be the last 100,000 values, whose percentiles another thread
    computed in numpy: those C calls (the list to an array 2-30 ms, the percentiles 10-100 ms on this loaded
    machine) held the GIL all along and made the loop's tick late every ``REPORT_PERIOD_S`` (docs/field-notes.md,
    "Real-time loops: stalls and priority").
    """

    def __init__(self, period_s: float) -> None:
        self.period = period_s
        self.next_deadline: float | None = None
        self.last_start: float | None = None
        self.ticks = 0
        self.overruns = 0
        self._error_counts = [0] * ERROR_BINS
        self._error_max_s = 0.0
        self._late_max_s = 0.0
        self._late_max_tick = 0
        self._late_max_at_s = 0.0
        self._late_starts = 0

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
        late = now - self.next_deadline
        if late > self.period:
            self.overruns += 1
            self.next_deadline += self.period * int(late / self.period)
        if late > self._late_max_s:
            self._late_max_s, self._late_max_tick, self._late_max_at_s = late, self.ticks, now
        if late > LATE_BOUND_S:
            self._late_starts += 1
        if self.last_start is not None:
            error = abs(now - self.last_start - self.period)
            self._error_counts[_error_bin(error)] += 1
            if error > self._error_max_s:
                self._error_max_s = error
        self.last_start = now
        self.next_deadline += self.period
        self.ticks += 1
        return now

    def report(self) -> JitterReport:
        """The figures so far. May be called from another thread than the loop's: the histogram is copied first
        (one short C call under the GIL), the rest is a few bytecodes per bin, so the loop thread gets the GIL
        back within a switch interval."""
        counts = list(self._error_counts)
        p50, p99 = _percentiles_ms(counts, (0.50, 0.99))
        return JitterReport(self.ticks, self.overruns, p50, p99, self._error_max_s * 1e3, self._late_max_s * 1e3,
                            self._late_max_tick, self._late_max_at_s, self._late_starts)


def _error_bin(error_s: float) -> int:
    if error_s < FINE_RANGE_S:
        return int(error_s / ERROR_BIN_S)
    return min(FINE_BINS + int((error_s - FINE_RANGE_S) / COARSE_BIN_S), ERROR_BINS - 1)


def _bin_value_ms(index: int) -> float:
    """A histogram bin's value: its middle, in ms."""
    if index < FINE_BINS:
        return (index + 0.5) * ERROR_BIN_S * 1e3
    return (FINE_RANGE_S + (index - FINE_BINS + 0.5) * COARSE_BIN_S) * 1e3


def _percentiles_ms(counts: list[int], quantiles: tuple[float, ...]) -> list[float]:
    """The ascending ``quantiles`` of the period error's histogram, each the middle of its bin, in ms (0 if
    empty). A loop in bytecode that stops at the last quantile (the loop's p99 is within its first few hundred
    bins): no long C call keeps the GIL from the loop thread."""
    total = sum(counts)
    if not total:
        return [0.0 for _ in quantiles]
    targets, found, running = [q * total for q in quantiles], [], 0
    for index, count in enumerate(counts):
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
