"""Where a lockstep tick's time goes, phase by phase, on the loop thread of each process.

A node marks the start of its tick and then the end of each phase; the loop thread's CPU time since
the last mark is added to that phase. CPU time, not wall time: a lockstep pair shares one core, and
a thread preempted by its peer would otherwise count the peer's work as its own. Beside the phases
the report gives the whole process's CPU time (zenoh's own threads and the others besides the loop)
and the wall time, from the first tick on. Read together (``bench loop``), the two processes split a
tick into compute, encoding, the transport and what no thread spends (the hand-overs between them).

Off unless asked for (``--stats``): the nodes start with :data:`NO_PHASES`, whose marks do nothing;
a thread CPU clock read costs about 0.25 us, a dozen per tick.
"""

from __future__ import annotations

import time


class TickPhases:
    """Loop-thread CPU time per named phase [s], summed over ticks; ``ticks`` counts :meth:`start` calls."""

    def __init__(self, phases: tuple[str, ...]) -> None:
        self.phases = phases
        self._index = {name: i for i, name in enumerate(phases)}
        self._totals = [0.0] * len(phases)
        self._last = 0.0
        self.ticks = 0
        self._first = self._latest = (0.0, 0.0)  # (wall, process CPU) at the first and the latest start

    def fresh(self) -> TickPhases:
        """An empty one for the same phases (counting starts again)."""
        return TickPhases(self.phases)

    def start(self) -> None:
        """A tick begins now: the next :meth:`lap` measures from here."""
        self._latest = (time.perf_counter(), time.process_time())
        if not self.ticks:
            self._first = self._latest
        self.ticks += 1
        self._last = time.thread_time()

    def lap(self, phase: str) -> None:
        """``phase`` ended now: the loop thread's CPU time since the last mark is its."""
        now = time.thread_time()
        self._totals[self._index[phase]] += now - self._last
        self._last = now

    def report(self) -> dict:
        """Ticks, loop-thread CPU per phase [s], and from the first tick's start to the latest's (``ticks - 1``
        ticks) the process's CPU time, all threads, and the wall time [s]."""
        (wall0, cpu0), (wall1, cpu1) = self._first, self._latest
        return {"ticks": self.ticks, "thread_cpu_s": dict(zip(self.phases, self._totals)),
                "process_cpu_s": cpu1 - cpu0, "wall_s": wall1 - wall0}


class _NoPhases:
    """Marks that measure nothing (phases not asked for)."""

    def fresh(self) -> _NoPhases:
        return self

    def start(self) -> None:
        pass

    def lap(self, phase: str) -> None:
        pass


NO_PHASES = _NoPhases()


class SharesPhases:
    """For a node serving several vehicles: its ``phases`` (a :class:`TickPhases`, or :data:`NO_PHASES`: not
    measured) is the one object every vehicle in ``self.vehicles`` marks its part of the tick in."""

    vehicles: list
    _phases: TickPhases | _NoPhases = NO_PHASES

    @property
    def phases(self) -> TickPhases | _NoPhases:
        return self._phases

    @phases.setter
    def phases(self, phases: TickPhases | _NoPhases) -> None:
        self._phases = phases
        for v in self.vehicles:
            v.phases = phases
