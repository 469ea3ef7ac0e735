"""Where a lockstep tick's time goes, phase by phase, on the loop thread of each process.

A node marks the start of its tick and then the end of each phase; the loop thread's CPU time since
the last mark is added to that phase. CPU time, not wall time: a lockstep pair shares one core, and
a thread preempted by its peer would otherwise count the peer's work as its own. Beside the phases
the report gives the whole process's CPU time (zenoh's own threads and the others besides the loop)
and the wall time, from the first tick on. Read together (``bench loop``), the two processes split a
tick into compute, encoding, the transport and what no thread spends (the hand-overs between them).

Off unless asked for (``--stats``): the nodes start with :data:`NO_PHASES`, whose marks do nothing.
A CPU clock read is a system call (``clock_gettime`` of a CPU clock has no vDSO path): 0.8 us each on this
VM, measured (``timeit time.thread_time()``), and a lockstep tick marked 17 of them on its two sides, 14 us
of a 115 us tick. So the processes measure a sample of the ticks (:data:`LOCKSTEP_SAMPLE_EVERY`, every 7th:
coprime with the 5 ticks of the position and sensor rates and the 10-tick stream grid, so the sample meets
every phase of those cycles equally) and the report scales the sums to every tick; the other ticks' marks
cost a method call each and no clock read. The split is then that of a measured tick, its ~9 clock reads a
side included (its process CPU and wall time too, from its start to the next), while the lockstep's wall time
(x real time) is every tick's.
"""

from __future__ import annotations

import time

LOCKSTEP_SAMPLE_EVERY = 7  # the nodes' --stats: one tick in this many measured (see above)


class TickPhases:
    """Loop-thread CPU time per named phase [s], summed over ticks; ``ticks`` counts :meth:`start` calls.

    ``every``: only every ``every``-th tick is measured (the first, then one in ``every``): its phases, and its
    process CPU time and wall time from its start to the next start; :meth:`report` scales the sample's sums to
    all the ticks. A measured tick is consistent in itself (its phases and its process CPU include its own clock
    reads), the unmeasured ones pay none."""

    def __init__(self, phases: tuple[str, ...], every: int = 1) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.phases = phases
        self.every = every
        self._index = {name: i for i, name in enumerate(phases)}
        self._totals = [0.0] * len(phases)
        self._last = 0.0
        self._on = False  # this tick is measured
        self.ticks = 0
        self.measured = 0  # ticks measured
        self._opened = (0.0, 0.0)  # (wall, process CPU) at the measured tick's start
        self._closed = 0  # measured ticks whose next start came
        self._wall_s = self._process_cpu_s = 0.0  # summed over those

    def fresh(self) -> TickPhases:
        """An empty one for the same phases (counting starts again)."""
        return TickPhases(self.phases, self.every)

    def start(self, index: int | None = None) -> None:
        """A tick begins now: the next :meth:`lap` measures from here (if this tick is one of the sample).
        ``index``: the tick's number, if the caller knows it (the lockstep's tick, so that the vehicle and the
        autopilot measure the same ticks); else the count of starts."""
        if index is None:
            index = self.ticks
        self.ticks += 1
        measure = not index % self.every
        if self._on:  # the measured tick before ends here
            now = (time.perf_counter(), time.process_time())
            self._wall_s += now[0] - self._opened[0]
            self._process_cpu_s += now[1] - self._opened[1]
            self._closed += 1
            self._opened = now
        elif measure:
            self._opened = (time.perf_counter(), time.process_time())
        self._on = measure
        if measure:
            self.measured += 1
            self._last = time.thread_time()

    def lap(self, phase: str) -> None:
        """``phase`` ended now: the loop thread's CPU time since the last mark is its."""
        index = self._index[phase]  # an unknown phase is an error on every tick
        if self._on:
            now = time.thread_time()
            self._totals[index] += now - self._last
            self._last = now

    def report(self) -> dict:
        """Ticks, loop-thread CPU per phase [s], and from the first tick's start to the latest's (``ticks - 1``
        ticks) the process's CPU time, all threads, and the wall time [s]; from a sample (``every`` > 1) the
        sample's sums scaled to all the ticks (``measured`` says how many were measured)."""
        scale = self.ticks / self.measured if self.measured else 0.0
        span = (self.ticks - 1) / self._closed if self._closed else 0.0
        return {"ticks": self.ticks, "measured": self.measured, "every": self.every,
                "thread_cpu_s": {name: scale * total for name, total in zip(self.phases, self._totals)},
                "process_cpu_s": span * self._process_cpu_s, "wall_s": span * self._wall_s}


class _NoPhases:
    """Marks that measure nothing (phases not asked for)."""

    def fresh(self) -> _NoPhases:
        return self

    def start(self, index: int | None = None) -> None:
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
