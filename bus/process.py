"""What both processes do alike: logging, signals, the ready line, dying with their parent."""

from __future__ import annotations

import ctypes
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
