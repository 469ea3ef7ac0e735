"""Fixed-rate loops on the monotonic clock: absolute deadlines (no drift), overruns, jitter."""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JitterReport:
    ticks: int
    overruns: int  # ticks started more than one period late (their deadlines were skipped)
    period_error_p50_ms: float  # |actual period - nominal|
    period_error_p99_ms: float
    period_error_max_ms: float
    late_max_ms: float  # worst start after its deadline
    late_max_tick: int = 0  # which tick that was (of the last ``history`` ticks: 0 = the oldest kept)

    def line(self) -> str:
        return (f"{self.ticks} ticks, {self.overruns} overruns, period error p50 {self.period_error_p50_ms:.3f} ms "
                f"p99 {self.period_error_p99_ms:.3f} ms max {self.period_error_max_ms:.3f} ms, "
                f"latest start {self.late_max_ms:.3f} ms")


class DeadlineScheduler:
    """Wakes at start + k * period. A tick that starts a full period late counts as an overrun
    and the schedule skips the missed deadlines instead of bursting to catch up."""

    def __init__(self, period_s: float, history: int = 100_000) -> None:
        self.period = period_s
        self.next_deadline: float | None = None
        self.last_start: float | None = None
        self.ticks = 0
        self.overruns = 0
        self._period_errors: deque[float] = deque(maxlen=history)
        self._lateness: deque[float] = deque(maxlen=history)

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
        self._lateness.append(max(late, 0.0))
        if self.last_start is not None:
            self._period_errors.append(abs(now - self.last_start - self.period))
        self.last_start = now
        self.next_deadline += self.period
        self.ticks += 1
        return now

    def report(self) -> JitterReport:
        """The figures so far. May be called from another thread than the loop's: the histories are copied
        first (one C call each, under the GIL), so the loop's appends never meet a half-read deque."""
        period_errors, lateness_s = list(self._period_errors), list(self._lateness)
        errors = np.asarray(period_errors) * 1e3 if period_errors else np.zeros(1)
        lateness = np.asarray(lateness_s) if lateness_s else np.zeros(1)
        worst = int(np.argmax(lateness))
        return JitterReport(self.ticks, self.overruns, float(np.percentile(errors, 50)),
                            float(np.percentile(errors, 99)), float(errors.max()), float(lateness[worst]) * 1e3,
                            worst)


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
