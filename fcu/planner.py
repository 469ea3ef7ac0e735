"""Mission paths planned off the autopilot's loop thread: a worker process of the autopilot process.

Planning a mission (``fcu.core.mission.plan_path``) may take far longer than a real-time tick of 2 ms: the
snap-optimal time split of the paper's 8 legs 16-30 ms of CPU, a piece of 20 segments 0.2 s
(``python -m gcs_tools bench-planning``). The navigator asks for the path as a value
(:class:`~fcu.core.mission.PlanRequest`, :attr:`Autopilot.pending_plan`) and holds at rest meanwhile; the node
hands each request to a :class:`MissionPlanner` and delivers the path when it comes back
(:class:`VehiclePlans`, once a real-time tick). In lockstep the core plans in its tick, as ever.

Why a process, not a thread: a Python thread planning holds the GIL for up to the switch interval (5 ms) at a
time, and the loop thread waits for it at every switch (``bench-planning`` prints the loop's latest start with
the plan inline, in a thread and in the worker). The worker runs with one BLAS thread (OPENBLAS_NUM_THREADS=1:
with more, a 40-leg solve spun 115 ms of CPU against 5 ms with one) at a lower priority (nice 10), so the
loop's processes come first.

The worker is started when a vehicle first holds a mission in real time (at its upload, so that the worker's
imports, seconds of CPU under load, are done before the mission is started; an autopilot with no mission never
starts one), niced before its imports. It is this process's child, in its process group (a launcher's kill of the group ends it), told to
end with it (PR_SET_PDEATHSIG) and ending at the end of its request pipe. One that dies is started again, with
what it was planning; after ``MAX_RESTARTS`` the plans are made inline on the loop thread, said in the log.
"""

from __future__ import annotations

import fcntl
import logging
import os
import pickle
import struct
import subprocess
import sys
import time
from typing import NamedTuple

from fcu.core.mission import MissionPath, PlanRequest

log = logging.getLogger("fcu")

MAX_RESTARTS = 3  # a worker that died this often: the plans are made inline from then on
WORKER_NICE = 10
PIPE_BYTES = 1 << 20  # each pipe's size asked for (/proc/sys/fs/pipe-max-size is 1 MiB by default)
_HEADER = struct.Struct("<Q")  # a frame: its payload's length, then the pickled payload
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
MAV_SEVERITY_ERROR, MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 3, 4, 6
# The worker's command: niced before it imports numpy and scipy (a second of CPU), then worker_main.
_WORKER_START = (f"import os, signal, sys; os.nice({WORKER_NICE}); signal.signal(signal.SIGINT, signal.SIG_IGN); "
                 "import scipy.optimize; from fcu.planner import worker_main; "
                 "sys.exit(worker_main(int(sys.argv[1]), int(sys.argv[2])))")


class Planned(NamedTuple):
    """A request's outcome: its path, or the ValueError planning raised; the CPU time it took [s]."""

    key: int  # the vehicle instance it is for
    request: PlanRequest
    path: MissionPath | None
    error: str | None
    cpu_s: float
    inline: bool


def plan(request: PlanRequest) -> tuple[MissionPath | None, str | None, float]:
    """(path, None, CPU s) or (None, the ValueError's text, CPU s): what planning ``request`` gives."""
    started = time.thread_time()
    try:
        path = request.plan()
    except ValueError as exc:
        return None, f"{exc}", time.thread_time() - started
    return path, None, time.thread_time() - started


class MissionPlanner:
    """Plans requests in a worker process (or inline, ``worker=False``); :meth:`poll` gives what is done.

    Both pipes are non-blocking on this side: a request the pipe cannot take yet waits in a buffer, a result is
    read as far as it has come. The loop thread never waits for the worker (a blocking read of a result longer
    than the pipe would wait for the worker, at nice 10, to be scheduled again to write the rest)."""

    def __init__(self, worker: bool = True) -> None:
        self.use_worker = worker
        self._process: subprocess.Popen | None = None
        self._to_worker: int | None = None  # fd, non-blocking
        self._from_worker: int | None = None  # fd, non-blocking
        self._outgoing = bytearray()  # request frames not written yet
        self._incoming = bytearray()  # result bytes read, not a whole frame yet
        self._tickets = 0
        self._in_flight: dict[int, tuple[int, PlanRequest]] = {}  # ticket -> (key, request)
        self._done: list[Planned] = []  # inline plans, handed out at the next poll
        self.restarts = 0
        self.planned = 0

    def start(self) -> MissionPlanner:
        """Start the worker now (else at the first request): it imports numpy and scipy meanwhile (a second or
        two of CPU at nice 10), which its first plan waits for, the loop does not."""
        if self.use_worker and self._process is None:
            self._spawn()
        return self

    def _spawn(self) -> None:
        to_worker_r, to_worker_w = os.pipe()
        from_worker_r, from_worker_w = os.pipe()
        for fd in (to_worker_w, from_worker_r):
            try:  # room for a long mission's request or path at once (Linux; the default is 64 KiB)
                fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
            except (OSError, AttributeError):
                pass
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-c", _WORKER_START, str(to_worker_r), str(from_worker_w)],
                pass_fds=(to_worker_r, from_worker_w), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                env={**os.environ, **WORKER_ENV})
        except BaseException:
            os.close(to_worker_w)
            os.close(from_worker_r)
            raise
        finally:
            os.close(to_worker_r)
            os.close(from_worker_w)
        os.set_blocking(to_worker_w, False)
        os.set_blocking(from_worker_r, False)
        self._to_worker, self._from_worker = to_worker_w, from_worker_r
        log.info("mission planner: worker process %d", self._process.pid)

    @property
    def started(self) -> bool:
        """The worker runs, or none is used (inline): nothing left to start."""
        return self._process is not None or not self.use_worker

    @property
    def busy(self) -> bool:
        return bool(self._in_flight or self._done)

    def submit(self, key: int, request: PlanRequest) -> None:
        """Plan ``request`` for vehicle ``key``: in the worker, or at once inline when there is none."""
        if not self.use_worker:
            path, error, cpu_s = plan(request)
            self._done.append(Planned(key, request, path, error, cpu_s, True))
            return
        if self._process is None:
            self._spawn()
        self._tickets += 1
        self._in_flight[self._tickets] = (key, request)
        self._outgoing += _frame(pickle.dumps((self._tickets, request), pickle.HIGHEST_PROTOCOL))
        try:
            self._flush()
        except OSError as exc:  # the worker is gone: started again with what it had
            self._worker_lost(f"{type(exc).__name__}: {exc}")

    def _flush(self) -> None:
        while self._outgoing:
            try:
                written = os.write(self._to_worker, self._outgoing)
            except BlockingIOError:
                return
            del self._outgoing[:written]

    def poll(self) -> list[Planned]:
        """The plans done since the last poll (never waits for one)."""
        out, self._done = self._done, []
        if self._from_worker is None or not self._in_flight:
            return out
        try:
            self._flush()
            while True:
                try:
                    chunk = os.read(self._from_worker, PIPE_BYTES)
                except BlockingIOError:
                    break
                if not chunk:
                    raise EOFError("the worker's end of the pipe closed")
                self._incoming += chunk
            while len(self._incoming) >= _HEADER.size:
                (size,) = _HEADER.unpack_from(self._incoming)
                if len(self._incoming) < _HEADER.size + size:
                    break
                payload = bytes(self._incoming[_HEADER.size:_HEADER.size + size])
                del self._incoming[:_HEADER.size + size]
                ticket, path, error, cpu_s = pickle.loads(payload)
                key, request = self._in_flight.pop(ticket)
                out.append(Planned(key, request, path, error, cpu_s, False))
                self.planned += 1
        except (EOFError, OSError) as exc:
            self._worker_lost(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
            out += self._done
            self._done = []
        return out

    def _worker_lost(self, why: str) -> None:
        code = self._process.poll() if self._process is not None else None
        self._close_worker()
        pending = list(self._in_flight.values())
        self._in_flight.clear()
        if self.restarts >= MAX_RESTARTS:
            log.error("mission planner worker lost (%s, exit code %s) after %d restarts: planning inline on the "
                      "loop thread from now on", why, code, self.restarts)
            self.use_worker = False
        else:
            self.restarts += 1
            log.warning("mission planner worker lost (%s, exit code %s): started again (%d)", why, code,
                        self.restarts)
            self._spawn()
        for key, request in pending:
            self.submit(key, request)

    def _close_worker(self) -> None:
        for fd in (self._to_worker, self._from_worker):
            if fd is not None:
                os.close(fd)
        self._to_worker = self._from_worker = None
        self._outgoing.clear()
        self._incoming.clear()
        process, self._process = self._process, None
        if process is not None:
            if process.poll() is None:
                process.terminate()  # the end of its pipe ends it too
            try:
                process.wait(0.5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(2.0)

    def close(self) -> None:
        """End the worker (the end of its pipe ends it; terminated if it does not)."""
        self._close_worker()
        self._in_flight.clear()

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None


def _frame(payload: bytes) -> bytes:
    return _HEADER.pack(len(payload)) + payload


def _read_exactly(fd: int, size: int) -> bytes:
    out = bytearray()
    while len(out) < size:
        chunk = os.read(fd, size - len(out))
        if not chunk:
            raise EOFError
        out += chunk
    return bytes(out)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


class VehiclePlans:
    """The node's hook: each vehicle's mission requests to the planner, the plans back to their navigators.

    ``service`` once a real-time tick: cheap when nothing is asked for (one attribute read per vehicle)."""

    def __init__(self, planner: MissionPlanner, vehicles) -> None:
        self.planner = planner
        self._vehicles = {v.instance: v for v in vehicles}
        self._submitted: dict[int, PlanRequest] = {}  # the latest request handed to the planner per vehicle
        self.delivered = 0
        self.dropped = 0  # plans come back for a request overtaken by a newer one
        self.failed = 0
        self.delivery_max_ms = 0.0  # the longest poll and hand-over of finished plans on the loop thread
        self.delivered_at_s: list[float] = []  # time.monotonic() of each delivery (the latest few)

    def set_off_tick(self, on: bool) -> None:
        """Real time (on): plans off the tick (the worker started at the first mission held); lockstep (off): in the tick."""
        for v in self._vehicles.values():
            v.autopilot.plan_off_tick(on)

    def service(self) -> None:
        planner = self.planner
        if not planner.started and any(v.autopilot.has_mission for v in self._vehicles.values()):
            planner.start()  # at the upload, not the start: the worker's imports (seconds under load) are done by then
        if planner.busy:
            started = time.perf_counter()
            finished = planner.poll()
            for done in finished:
                self._deliver(done)
            if finished:  # timed only when a plan came back: the rest of the ticks pay nothing for it
                self.delivery_max_ms = max(self.delivery_max_ms, 1e3 * (time.perf_counter() - started))
                self.delivered_at_s = [*self.delivered_at_s[-9:], time.monotonic()]
        for instance, v in self._vehicles.items():
            request = v.autopilot.pending_plan
            if request is not None and self._submitted.get(instance) is not request:
                self._submitted[instance] = request
                planner.submit(instance, request)

    def _deliver(self, done: Planned) -> None:
        v = self._vehicles[done.key]
        where = "inline" if done.inline else "off the loop"
        if done.error is not None:
            if v.autopilot.plan_failed(done.request):
                self.failed += 1
                self._say(v, MAV_SEVERITY_ERROR, f"Mission plan failed: {done.error}")
            else:
                self.dropped += 1
            return
        if not v.autopilot.deliver_plan(done.request, done.path):
            self.dropped += 1
            log.info("vehicle %d: a mission plan overtaken by a newer request dropped", v.instance)
            return
        self.delivered += 1
        log.info("vehicle %d: mission planned %s in %.1f ms CPU (%d legs, %.1f s)", v.instance, where,
                 1e3 * done.cpu_s, len(done.request.legs), done.path.duration_s)
        for note in done.path.notes:
            self._say(v, MAV_SEVERITY_WARNING, f"Mission: {note}")

    @staticmethod
    def _say(v, severity: int, text: str) -> None:
        if v.edge is not None:  # a STATUSTEXT for the ground station, and the log line
            v.edge.statustext(severity, text)
        else:
            log.warning("vehicle %d: %s", v.instance, text)

    def stats(self) -> dict:
        return {"delivered": self.delivered, "dropped": self.dropped, "failed": self.failed,
                "restarts": self.planner.restarts, "worker": self.planner.use_worker,
                "delivery_max_ms": self.delivery_max_ms, "delivered_at_s": self.delivered_at_s}


def worker_main(requests_fd: int, results_fd: int) -> int:
    """The worker: each request read from ``requests_fd``, its plan written to ``results_fd``; ends at EOF."""
    from bus.process import die_with_parent

    die_with_parent()
    while True:
        try:
            (size,) = _HEADER.unpack(_read_exactly(requests_fd, _HEADER.size))
            ticket, request = pickle.loads(_read_exactly(requests_fd, size))
        except (EOFError, OSError, KeyboardInterrupt):
            return 0
        path, error, cpu_s = plan(request)
        try:
            _write_all(results_fd, _frame(pickle.dumps((ticket, path, error, cpu_s), pickle.HIGHEST_PROTOCOL)))
        except OSError:
            return 0
