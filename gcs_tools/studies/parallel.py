"""Independent flights on several cores: a pool of worker processes that Ctrl-C ends cleanly.

A batch flight's cost is mostly Python per tick, so one process flies one controller's batch at a
time and a second core flies another's. ``workers=1`` runs everything in this process (tests,
debugging). The workers ignore SIGINT: Ctrl-C reaches this process, which ends the pool (no
worker outlives it) and returns what had finished.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_WORKERS = min(2, os.cpu_count() or 1)


@dataclass
class Finished(Generic[T, R]):
    """The tasks that finished (in the order they were given) and whether the run was interrupted."""

    results: dict[int, R]  # task index -> result
    interrupted: bool


def run_task(task: Any) -> Any:
    """For tasks that know how to run themselves (``task.run()``)."""
    return task.run()


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _indexed(fn_and_task: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    fn, i, task = fn_and_task
    return i, fn(task)


def run_tasks(fn: Callable[[T], R], tasks: Sequence[T], *, workers: int = DEFAULT_WORKERS, desc: str = "flights",
              progress: bool = True, label: Callable[[T], str] = str) -> Finished[T, R]:
    """``fn(task)`` for every task, on ``workers`` processes (``fn`` and the tasks must pickle).

    KeyboardInterrupt stops at once and returns the tasks that had finished (``interrupted``).
    """
    results: dict[int, R] = {}
    bar = tqdm(total=len(tasks), desc=desc, unit="task", disable=not progress, leave=False, file=sys.stderr)
    try:
        if workers <= 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                bar.set_postfix_str(label(task))
                results[i] = fn(task)
                bar.update(1)
            return Finished(results, False)
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        pool = multiprocessing.get_context(method).Pool(min(workers, len(tasks)), initializer=_ignore_sigint)
        try:
            for i, result in pool.imap_unordered(_indexed, [(fn, i, t) for i, t in enumerate(tasks)]):
                results[i] = result
                bar.set_postfix_str(label(tasks[i]))
                bar.update(1)
            pool.close()
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.join()
        return Finished(results, False)
    except KeyboardInterrupt:
        return Finished(results, True)
    finally:
        bar.close()
