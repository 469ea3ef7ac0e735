"""What both processes do alike: logging, signals, the ready line, dying with their parent."""

from __future__ import annotations

import ctypes
import gc
import logging
import signal
import sys
import threading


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

