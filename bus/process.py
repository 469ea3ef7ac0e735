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


def setup_logging(name: str, instance: int, verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {name}[{instance}] %(levelname)s %(message)s")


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


def collect_young() -> None:
    """A short collection of the youngest generation (call every few tens of ms: what a loop
    thread allocated in that time is a few thousand objects, well under a millisecond)."""
    gc.collect(0)



GIL_SWITCH_INTERVAL_S = 0.0005


def run_node(run: Callable[[], None], interrupt: Callable[[], None], ready: threading.Event, stop: threading.Event,
             ready_line: Callable[[], str]) -> None:
    """Run a process's loop (``run``) on its own thread until it returns.

    The main thread stays free for the signal handlers: on ``stop`` it wakes the loop
    (``interrupt``), it prints the ready line once ``ready`` is set, and it runs the young
    garbage collections (see :func:`settle_memory`).
    """
    settle_memory()
    # A thread holding the GIL (the MAVLink receiver under a flood) can delay the loop thread's wake-up
    # by one switch interval: 5 ms by default, more than two attitude periods. 0.5 ms bounds that.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    runner = threading.Thread(target=run, name="loop", daemon=True)
    runner.start()
    announced = False
    last_collect = time.monotonic()
    while runner.is_alive():
        if stop.is_set():
            interrupt()
        if not announced and ready.is_set():
            announced = True
            announce_ready(ready_line())
        if time.monotonic() - last_collect > 0.05:
            collect_young()
            last_collect = time.monotonic()
        runner.join(0.02)


def pin_to_cpu(cpu: int | None) -> None:
    """Keep this process (and the threads it starts, zenoh's among them) on one core.

    In lockstep a vehicle and its autopilot hand each tick back and forth; on one core the
    hand-over needs no cross-core wake-up, which measured here makes the pair 1.7x faster."""
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu % (os.cpu_count() or 1)})
