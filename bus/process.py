"""What both processes do alike: logging, signals, the ready line, dying with their parent."""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from bus.timing import mark_window

log = logging.getLogger(__name__)


def parse_instances(text: str) -> tuple[int, ...]:
    """``--vehicles``: "0-7", "0,2,5" or "0-3,8" -> the instances, ascending, each once (ValueError otherwise)."""
    instances: set[int] = set()
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last) if dash else int(first)
        except ValueError:
            raise ValueError(f"--vehicles wants instances like 0-7 or 0,2,5, got {text!r}") from None
        if lo < 0 or hi < lo:
            raise ValueError(f"--vehicles: {part.strip()!r} is not a range of instances >= 0")
        instances.update(range(lo, hi + 1))
    return tuple(sorted(instances))


def describe_instances(instances: tuple[int, ...]) -> str:
    """The inverse of :func:`parse_instances`, shortest form: (0, 1, 2, 5) -> "0-2,5"."""
    parts, start = [], None
    for k, i in enumerate(instances):
        if start is None:
            start = i
        if k + 1 == len(instances) or instances[k + 1] != i + 1:
            parts.append(str(i) if start == i else f"{start}-{i}")
            start = None
    return ",".join(parts)


def per_instance_path(path: Path | None, instance: int, instances: tuple[int, ...], option: str) -> Path | None:
    """A path option of a process with several vehicles: "{instance}" in it is replaced; with several vehicles
    it must be there (one file each), with one it may be left out."""
    if path is None:
        return None
    text = str(path)
    if "{instance}" not in text and len(instances) > 1:
        raise ValueError(f"{option} {text}: with several vehicles the path needs {{instance}} (one file each)")
    return Path(text.replace("{instance}", str(instance)))


_log_context = threading.local()  # the vehicle the loop thread is serving now (a process of several)


class _VehicleField(logging.Filter):
    """Fills ``%(vehicle)s``: the vehicle being served on this thread, else the process's instances."""

    def __init__(self, label: str) -> None:
        super().__init__()
        self.label = label

    def filter(self, record: logging.LogRecord) -> bool:
        record.vehicle = getattr(_log_context, "vehicle", self.label)
        return True


def setup_logging(name: str, instance: int | str, verbose: bool = False) -> None:
    """Log lines ``<time> <name>[<instance>] LEVEL message``; in a process of several vehicles the instance is
    the one the loop serves at the time (:func:`log_vehicle`), else all of them ("0-7")."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {name}[%(vehicle)s] %(levelname)s %(message)s")
    for handler in logging.getLogger().handlers:
        handler.addFilter(_VehicleField(str(instance)))


class log_vehicle:  # noqa: N801 (used as a function: ``with log_vehicle(i): ...``)
    """Within it, this thread's log lines name vehicle ``instance``."""

    __slots__ = ("instance", "_before")

    def __init__(self, instance: int) -> None:
        self.instance = instance

    def __enter__(self) -> None:
        self._before = getattr(_log_context, "vehicle", None)
        _log_context.vehicle = str(self.instance)

    def __exit__(self, *exc) -> None:
        if self._before is None:
            del _log_context.vehicle
        else:
            _log_context.vehicle = self._before


def set_log_vehicle(instance: int | None) -> None:
    """This thread's log lines name vehicle ``instance`` from now on (None: the process's instances)."""
    if instance is None:
        _log_context.__dict__.pop("vehicle", None)
    else:
        _log_context.vehicle = str(instance)


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM: the loops finish their tick and exit cleanly."""
    stop = threading.Event()

    def handler(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def die_with_parent() -> None:
    """Linux: get SIGTERM when the parent (a launcher) dies, so that no process is orphaned."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def announce_ready(what: str) -> None:
    """One line on stdout that a launcher waits for."""
    print(f"READY {what}", flush=True)


def settle_memory() -> None:
    """Before the loops start: freeze everything allocated so far (modules, the trajectory,
    numpy) out of the cyclic garbage collector's reach, and stop its automatic runs. Its full
    collections walk hundreds of thousands of objects and stalled the 2 ms loop for up to 30 ms
    (measured); the loops allocate no reference cycles. :func:`collect_young` keeps whatever
    cycles other code makes from piling up, in small steps."""
    gc.collect()
    gc.freeze()
    gc.disable()
    np.percentile(np.zeros(2), 50)  # numpy's first percentile costs 8 ms (measured): not in a loop's report


def collect_young() -> None:
    """A short collection of the youngest generation (call every few tens of ms: what a loop
    thread allocated in that time is a few thousand objects, well under a millisecond)."""
    gc.collect(0)


COLLECT_PERIOD_S = 0.05  # between two young collections
COLLECT_SLACK_S = 0.0006  # a real-time loop collects only with this much of its slack left,
COLLECT_OVERDUE_S = 1.0  # or when none ran for this long (a loop without that slack: the garbage not piling up)


class YoungCollections:
    """Who runs the young collections: the main thread (run_node), or a real-time loop in its slack (:meth:`idle`,
    a bus.timing.IdleWork) while it has taken them over (:attr:`by_loop`): then no other Python thread takes the GIL
    for them while the loop ticks."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.by_loop = False
        self.last_s = clock()
        self.collections = 0

    def due(self) -> bool:
        return self.clock() - self.last_s >= COLLECT_PERIOD_S

    def collect(self) -> None:
        collect_young()
        self.collections += 1
        self.last_s = self.clock()

    def idle(self, until_s: float) -> bool:
        """One young collection if one is due and ``COLLECT_SLACK_S`` of the slack is left (or it is overdue); never
        more pending."""
        now = self.clock()
        if now - self.last_s >= COLLECT_PERIOD_S and (now + COLLECT_SLACK_S < until_s
                                                      or now - self.last_s >= COLLECT_OVERDUE_S):
            self.collect()
        return False


YOUNG_COLLECTIONS = YoungCollections()
MAIN_PERIOD_S = 0.02  # the main thread's turns (signals, ready line, collections, watchdog)
MAIN_PERIOD_LOOP_COLLECTS_S = 0.1  # ... while a real-time loop runs the collections



GIL_SWITCH_INTERVAL_S = 0.0005


REPORT_PERIOD_S = 10.0


MARK_WINDOW_SIGNAL = signal.SIGUSR1  # to a process once its run_node has started: see bus.timing.mark_window


def _mark_window(signum, frame) -> None:
    mark_window()


LOOP_THREAD_NAME = "loop"  # the real-time / lockstep loop's thread, by this name in /proc/PID/task/*/comm too


def run_node(run: Callable[[], None], interrupt: Callable[[], None], ready: threading.Event, stop: threading.Event,
             ready_line: Callable[[], str], report: Callable[[], None] | None = None) -> None:
    """Run a process's loop (``run``) on its own thread until it returns.

    The main thread stays free for the signal handlers: on ``stop`` it wakes the loop
    (``interrupt``), it prints the ready line once ``ready`` is set, it runs the young
    garbage collections (see :func:`settle_memory`) and, every ``REPORT_PERIOD_S``, ``report`` (the loop's
    jitter line, off the loop thread). ``MARK_WINDOW_SIGNAL`` opens, then closes, the loops' measuring window
    (bus.timing.mark_window: ``bench fleet`` judges the seconds it measures apart from the start-up). The loop raises its own priority in real time
    (:func:`realtime_scheduling`); a runaway is put back to normal priority from here (SIGXCPU, and
    :class:`RealtimeWatchdog`).
    """
    settle_memory()
    signal.signal(MARK_WINDOW_SIGNAL, _mark_window)
    # A thread holding the GIL (the MAVLink receiver under a flood) can delay the loop thread's wake-up
    # by one switch interval: 5 ms by default, more than two attitude periods. 0.5 ms bounds that.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    watch_realtime_runaways()
    watchdog = RealtimeWatchdog()
    runner = threading.Thread(target=named_thread(run), name=LOOP_THREAD_NAME, daemon=True)
    runner.start()
    announced = False
    last_report = time.monotonic()
    young = YOUNG_COLLECTIONS
    while runner.is_alive():
        if stop.is_set():
            interrupt()
        if not announced and ready.is_set():
            announced = True
            announce_ready(ready_line())
        if not young.by_loop and young.due():
            young.collect()
        if report is not None and time.monotonic() - last_report >= REPORT_PERIOD_S:
            report()
            last_report = time.monotonic()
        watchdog.check(time.monotonic())
        runner.join(MAIN_PERIOD_LOOP_COLLECTS_S if young.by_loop else MAIN_PERIOD_S)


def named_thread(run: Callable[[], None]) -> Callable[[], None]:
    """``run``, first naming its OS thread after its Python thread (Linux ``comm``, 15 bytes): tools outside
    (``top -H``, ``/proc/PID/task``, the fleet benchmark) then find the loop thread."""

    def named() -> None:
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(15, threading.current_thread().name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
        except OSError:
            pass
        run()

    return named


# ---- real-time priority (PX4 SITL spawns its tasks SCHED_FIFO where allowed) ----------------------------------

RT_PRIORITY_ENV = "QUADSITL_RT_PRIORITY"  # unset: DEFAULT_RT_PRIORITY; "off" (or 0): normal priority; 1-99
DEFAULT_RT_PRIORITY = 10  # above every normal thread, below the kernel's threaded interrupts (50)
# A real-time thread that runs this long without blocking is a runaway (a tick takes < 2 ms and then sleeps):
# RLIMIT_RTTIME's soft limit sends SIGXCPU (the main thread puts the loop back to normal priority), the hard
# one SIGKILL (if the main thread could not run: a process pinned to one core). The kernel's own RT throttling
# (sched_rt_runtime_us) is left as the machine has it.
RT_RUNAWAY_SOFT_S = 0.5
RT_RUNAWAY_HARD_S = 2.0
# A runaway that blocks now and then (a Python loop waiting for the GIL blocks each switch interval) escapes
# RLIMIT_RTTIME: the main thread also puts back a SCHED_FIFO thread that ran this share of a core over a second.
RT_RUNAWAY_CPU_SHARE = 0.9
RT_WATCH_PERIOD_S = 1.0
# A SCHED_FIFO thread waits in the run queue only for other real-time work: more than this share of the time, and
# the machine has more real-time loops than cores (many tests at once); this one goes back to normal priority
# rather than starve the machine's normal tasks.
RT_CONTENDED_SHARE = 0.2

_realtime_threads: set[int] = set()  # native ids of this process's threads running SCHED_FIFO


def realtime_priority(environ: Mapping[str, str] = os.environ) -> int | None:
    """The SCHED_FIFO priority asked for by ``QUADSITL_RT_PRIORITY`` (None: off). ValueError if unreadable."""
    text = environ.get(RT_PRIORITY_ENV, "").strip().lower()
    if text == "":
        return DEFAULT_RT_PRIORITY
    if text in ("off", "no", "false", "0"):
        return None
    try:
        priority = int(text)
    except ValueError:
        priority = -1
    if not 1 <= priority <= 99:
        raise ValueError(f"{RT_PRIORITY_ENV}={text!r}: a SCHED_FIFO priority 1-99, or off")
    return priority


def kernel_rt_throttling() -> str:
    """The kernel's RT throttling as read from /proc/sys/kernel (default: 950000 us of every 1000000 us)."""
    try:
        runtime = int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text())
        period = int(Path("/proc/sys/kernel/sched_rt_period_us").read_text())
    except (OSError, ValueError):
        return "unknown"
    if runtime < 0 or runtime >= period:
        return f"off (sched_rt_runtime_us {runtime} of {period})"
    return f"{runtime} of every {period} us"


@contextmanager
def realtime_scheduling(environ: Mapping[str, str] = os.environ) -> Iterator[int | None]:
    """Within it, the calling thread runs SCHED_FIFO at :func:`realtime_priority` (threads and processes it
    starts do not inherit it: SCHED_RESET_ON_FORK), guarded against a runaway by RLIMIT_RTTIME; back to
    normal priority on the way out. Where that is not permitted (no CAP_SYS_NICE, RLIMIT_RTPRIO 0) or turned
    off, the thread runs as it is, with a log line. Yields the priority, or None."""
    try:
        priority = realtime_priority(environ)
    except ValueError as error:
        log.warning("real-time loop: %s; normal priority", error)
        priority = None
    if priority is None:
        log.info("real-time loop: normal priority (%s=off)", RT_PRIORITY_ENV)
        yield None
        return
    tid = threading.get_native_id()
    try:
        _limit_realtime_runaways()
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except (OSError, AttributeError) as error:
        log.warning("real-time loop: SCHED_FIFO %d not permitted (%s): normal priority", priority, error)
        yield None
        return
    _realtime_threads.add(tid)
    log.info("real-time loop: SCHED_FIFO priority %d (off: %s=off; a runaway goes back to normal priority after "
             "%g s without blocking or %.0f %% of a core over %g s, is killed after %g s without blocking; kernel RT "
             "throttling %s)", priority, RT_PRIORITY_ENV, RT_RUNAWAY_SOFT_S, 100 * RT_RUNAWAY_CPU_SHARE,
             RT_WATCH_PERIOD_S, RT_RUNAWAY_HARD_S, kernel_rt_throttling())
    try:
        yield priority
    finally:
        _realtime_threads.discard(tid)
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def _limit_realtime_runaways() -> None:
    import resource

    def lower(ours: float, theirs: int) -> int:  # never raise a limit set from outside
        return int(ours * 1e6) if theirs == resource.RLIM_INFINITY else min(int(ours * 1e6), theirs)

    current_soft, current_hard = resource.getrlimit(resource.RLIMIT_RTTIME)
    hard = lower(RT_RUNAWAY_HARD_S, current_hard)
    resource.setrlimit(resource.RLIMIT_RTTIME, (min(lower(RT_RUNAWAY_SOFT_S, current_soft), hard), hard))


def watch_realtime_runaways() -> None:
    """From the main thread: on SIGXCPU (RLIMIT_RTTIME's soft limit) every SCHED_FIFO thread of the process is put
    back to normal priority, with a log line."""
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "SIGXCPU"):
        signal.signal(signal.SIGXCPU, _demote_realtime_threads)


def _demote_realtime_threads(signum, frame) -> None:
    for tid in list(_realtime_threads):
        _demote(tid, f"ran {RT_RUNAWAY_SOFT_S:.1f} s without blocking (RLIMIT_RTTIME)")


def _demote(tid: int, why: str) -> bool:
    """Thread ``tid`` back to normal priority (a runaway), with an error line; False if it could not be done."""
    try:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        return False
    _realtime_threads.discard(tid)
    log.error("real-time loop put back to normal priority: %s", why)
    return True


def _thread_times_s(tid: int) -> tuple[float, float] | None:
    """A thread of this process's CPU time and run-queue wait so far, in s (/proc schedstat); None if gone."""
    try:
        on_cpu_ns, waiting_ns = Path(f"/proc/self/task/{tid}/schedstat").read_text().split()[:2]
        return int(on_cpu_ns) * 1e-9, int(waiting_ns) * 1e-9
    except (OSError, ValueError):
        return None


class RealtimeWatchdog:
    """Called from the main thread: every ``RT_WATCH_PERIOD_S`` it reads the CPU time and run-queue wait of this
    process's SCHED_FIFO threads and puts back to normal priority any that, since the last look, ran more than
    ``RT_RUNAWAY_CPU_SHARE`` of a core (a 500 Hz loop runs well under half of it, then sleeps) or waited for other
    real-time work more than ``RT_CONTENDED_SHARE`` of the time."""

    def __init__(self, times_s: Callable[[int], tuple[float, float] | None] = _thread_times_s) -> None:
        self.times_s = times_s
        self.last: dict[int, tuple[float, float, float]] = {}  # tid -> (monotonic, CPU s, wait s) at the last look
        self.next_check = 0.0

    def check(self, now: float) -> list[int]:
        """The threads put back this time (usually none)."""
        if now < self.next_check:
            return []
        self.next_check = now + RT_WATCH_PERIOD_S
        demoted = []
        for tid in list(_realtime_threads):
            times = self.times_s(tid)
            if times is None:
                continue
            seen = self.last.get(tid)
            self.last[tid] = (now, *times)
            if seen is None or now <= seen[0]:
                continue
            span = now - seen[0]
            running, waiting = (times[0] - seen[1]) / span, (times[1] - seen[2]) / span
            why = (f"ran {100 * running:.0f} % of a core for {span:.1f} s" if running > RT_RUNAWAY_CPU_SHARE else
                   f"waited {100 * waiting:.0f} % of {span:.1f} s for other real-time work (more real-time loops than "
                   "cores)" if waiting > RT_CONTENDED_SHARE else None)
            if why is not None and _demote(tid, why):
                demoted.append(tid)
        for tid in set(self.last) - _realtime_threads:
            del self.last[tid]
        return demoted


def thread_figures(pid: int, name: str = LOOP_THREAD_NAME) -> dict[str, float] | None:
    """CPU time, run-queue wait (ready but not running) and context switches so far of process ``pid``'s thread
    called ``name``, from /proc (schedstat, status); None if there is none."""
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            if (task / "comm").read_text().strip() != name:
                continue
            on_cpu_ns, waiting_ns, _ = (int(v) for v in (task / "schedstat").read_text().split())
            status = dict(line.split(":", 1) for line in (task / "status").read_text().splitlines() if ":" in line)
        except (OSError, ValueError):
            continue
        return {"cpu_s": on_cpu_ns * 1e-9, "runqueue_wait_s": waiting_ns * 1e-9,
                "voluntary_switches": int(status["voluntary_ctxt_switches"]),
                "involuntary_switches": int(status["nonvoluntary_ctxt_switches"])}
    return None


def pin_to_cpu(cpu: int | None) -> None:
    """Keep this process (and the threads it starts, zenoh's among them) on one core.

    In lockstep a vehicle and its autopilot hand each tick back and forth; on one core the
    hand-over needs no cross-core wake-up, which measured here makes the pair 1.7x faster."""
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu % (os.cpu_count() or 1)})
