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
from collections.abc import Callable
from pathlib import Path

import numpy as np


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



GIL_SWITCH_INTERVAL_S = 0.0005


REPORT_PERIOD_S = 10.0


def run_node(run: Callable[[], None], interrupt: Callable[[], None], ready: threading.Event, stop: threading.Event,
             ready_line: Callable[[], str], report: Callable[[], None] | None = None) -> None:
    """Run a process's loop (``run``) on its own thread until it returns.

    The main thread stays free for the signal handlers: on ``stop`` it wakes the loop
    (``interrupt``), it prints the ready line once ``ready`` is set, it runs the young
    garbage collections (see :func:`settle_memory`) and, every ``REPORT_PERIOD_S``, ``report`` (the loop's
    jitter line: its percentiles over up to 100,000 ticks took 0.4-8 ms, which on the loop thread made that
    tick late).
    """
    settle_memory()
    # A thread holding the GIL (the MAVLink receiver under a flood) can delay the loop thread's wake-up
    # by one switch interval: 5 ms by default, more than two attitude periods. 0.5 ms bounds that.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    runner = threading.Thread(target=run, name="loop", daemon=True)
    runner.start()
    announced = False
    last_collect = last_report = time.monotonic()
    while runner.is_alive():
        if stop.is_set():
            interrupt()
        if not announced and ready.is_set():
            announced = True
            announce_ready(ready_line())
        if time.monotonic() - last_collect > 0.05:
            collect_young()
            last_collect = time.monotonic()
        if report is not None and time.monotonic() - last_report >= REPORT_PERIOD_S:
            report()
            last_report = time.monotonic()
        runner.join(0.02)


def pin_to_cpu(cpu: int | None) -> None:
    """Keep this process (and the threads it starts, zenoh's among them) on one core.

    In lockstep a vehicle and its autopilot hand each tick back and forth; on one core the
    hand-over needs no cross-core wake-up, which measured here makes the pair 1.7x faster."""
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu % (os.cpu_count() or 1)})
