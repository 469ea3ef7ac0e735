"""Independent flights on several cores or a cluster: THE one place flights are spread over processes.

A batch flight's cost is mostly Python per tick, so one process flies one controller's batch at a
time and a second core (or a cluster's worker) flies another's. Where the tasks run is an
:data:`Executor`, a value given to :func:`run_tasks`:

- :class:`InProcess`: everything in this process, one after another (tests, debugging);
- :class:`ProcessPool`: a multiprocessing pool on this machine (the default of the studies);
- :class:`DaskCluster`: Dask's distributed scheduler, the optional ``dask`` extra: the scheduler at
  an address (``--scheduler tcp://127.0.0.1:8786``, whose workers fly), or a ``LocalCluster`` of
  worker processes started on 127.0.0.1 (no dashboard) and closed when the run ends.

Every executor gives the same numbers: a task is a value (it pickles: a planned trajectory travels
as its recipe), its result depends on the task alone, and the results are keyed by task index
whatever order they finish in.

A pool or cluster lives for one :func:`run_tasks` call, or for a ``with opened(executor):`` block
whose calls all share it (the tuner: one batch per generation, the cluster started once).

Ctrl-C (KeyboardInterrupt) stops at once and returns what had finished. The pool's workers and
the local cluster's ignore SIGINT (a Ctrl-C in a terminal reaches the whole process group): this
process ends them, so none outlives it.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import closing, contextmanager
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_WORKERS = min(2, os.cpu_count() or 1)
DASK_EXTRA = "dask"  # pyproject.toml's optional extra: dask[distributed]
CLUSTERS = ("pool", "dask")  # --cluster: a multiprocessing pool, or a Dask LocalCluster
SCHEDULER_TIMEOUT_S = 10.0  # connecting to --scheduler
CLOSE_TIMEOUT_S = 10.0  # a local cluster's workers are killed past this (a flight does not stop for a close)


class ExecutorUnavailableError(RuntimeError):
    """The executor asked for cannot be had: its extra is missing, or its scheduler does not answer."""


class MissingExtraError(ExecutorUnavailableError):
    """The executor asked for needs an optional extra that is not installed."""


@dataclass(frozen=True)
class InProcess:
    """Every task in this process, in order."""

    @property
    def workers(self) -> int:
        return 1

    def __str__(self) -> str:
        return "this process"


@dataclass(frozen=True)
class ProcessPool:
    """A multiprocessing pool of ``processes`` on this machine (a single task runs in this process)."""

    processes: int = DEFAULT_WORKERS

    def __post_init__(self) -> None:
        if self.processes < 1:
            raise ValueError(f"a pool needs at least 1 process, got {self.processes}")

    @property
    def workers(self) -> int:
        return self.processes

    def __str__(self) -> str:
        return f"a pool of {self.processes} process{'es' if self.processes > 1 else ''}"


@dataclass(frozen=True)
class DaskCluster:
    """Dask's distributed scheduler at ``scheduler`` (its workers fly; ``local_workers`` is unused), or with
    ``scheduler=None`` a LocalCluster of ``local_workers`` single-threaded worker processes on 127.0.0.1."""

    scheduler: str | None = None
    local_workers: int = DEFAULT_WORKERS

    def __post_init__(self) -> None:
        if self.scheduler is None and self.local_workers < 1:
            raise ValueError(f"a local cluster needs at least 1 worker, got {self.local_workers}")

    @property
    def workers(self) -> int:
        """Workers to plan for (how many chunks to cut): the local cluster's, or the scheduler's once connected."""
        session = _OPEN.get(self)
        return session.workers if session is not None else self.local_workers

    def __str__(self) -> str:
        if self.scheduler is not None:
            return f"the Dask scheduler at {self.scheduler}"
        return f"a local Dask cluster of {self.local_workers} worker process{'es' if self.local_workers > 1 else ''}"


Executor = InProcess | ProcessPool | DaskCluster


@dataclass
class Finished(Generic[T, R]):
    """The tasks that finished (in the order they were given) and whether the run was interrupted."""

    results: dict[int, R]  # task index -> result
    interrupted: bool


def run_task(task: Any) -> Any:
    """For tasks that know how to run themselves (``task.run()``)."""
    return task.run()


def run_tasks(fn: Callable[[T], R], tasks: Sequence[T], *, executor: Executor = ProcessPool(), desc: str = "flights",
              progress: bool = True, label: Callable[[T], str] = str) -> Finished[T, R]:
    """``fn(task)`` for every task, on ``executor`` (``fn`` and the tasks must pickle).

    KeyboardInterrupt stops at once and returns the tasks that had finished (``interrupted``); an
    exception in a task stops the others and is raised here.
    """
    results: dict[int, R] = {}
    if not tasks:  # nothing to start a pool or a cluster for
        return Finished(results, False)
    bar = tqdm(total=len(tasks), desc=desc, unit="task", disable=not progress, leave=False, file=sys.stderr)
    try:
        if isinstance(executor, InProcess) or (isinstance(executor, ProcessPool) and
                                               (executor.processes <= 1 or len(tasks) <= 1)):
            for i, task in enumerate(tasks):
                bar.set_postfix_str(label(task))
                results[i] = fn(task)
                bar.update(1)
            return Finished(results, False)
        with opened(executor) as session, closing(session.map_unordered(fn, tasks, desc)) as finished:
            for i, result in finished:
                results[i] = result
                bar.update(1)
                bar.set_postfix_str(label(tasks[i]))
        return Finished(results, False)
    except KeyboardInterrupt:
        return Finished(results, True)
    finally:
        bar.close()


# ----- sessions: a pool or a cluster, for one call or a with block -----------------------------

_OPEN: dict[Any, Any] = {}  # executor -> its open session (inside ``opened``)


@contextmanager
def opened(executor: Executor) -> Iterator[Any]:
    """``executor``'s workers, kept for the block: every ``run_tasks`` on it inside shares them. Nested
    blocks share the outer one's; the outermost closes them (a local cluster: its processes gone)."""
    if isinstance(executor, InProcess):
        yield None
        return
    if executor in _OPEN:
        yield _OPEN[executor]
        return
    session = _PoolSession(executor) if isinstance(executor, ProcessPool) else _DaskSession(executor)
    _OPEN[executor] = session
    try:
        yield session
    finally:
        del _OPEN[executor]
        session.close()


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _indexed(fn_and_task: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    fn, i, task = fn_and_task
    return i, fn(task)


class _PoolSession:
    """A multiprocessing pool, started on first use; an interrupted or failed map ends it (a pool cannot
    cancel what it was handed) and the next map starts another."""

    def __init__(self, executor: ProcessPool) -> None:
        self.processes = executor.processes
        self.pool: Any = None

    @property
    def workers(self) -> int:
        return self.processes

    def map_unordered(self, fn: Callable[[Any], Any], tasks: Sequence[Any], desc: str) -> Iterator[tuple[int, Any]]:
        if self.pool is None:
            method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
            self.pool = multiprocessing.get_context(method).Pool(self.processes, initializer=_ignore_sigint)
        try:
            yield from self.pool.imap_unordered(_indexed, [(fn, i, t) for i, t in enumerate(tasks)])
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self.pool is not None:
            pool, self.pool = self.pool, None
            pool.terminate()
            pool.join()


class _DaskSession:
    """A Dask client: of the scheduler asked for, or of a LocalCluster started here (and closed here)."""

    def __init__(self, executor: DaskCluster) -> None:
        distributed = import_distributed()
        self.cluster: Any = None
        if executor.scheduler is not None:
            try:
                self.client = distributed.Client(executor.scheduler, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
            except OSError as exc:  # refused, timed out, no such host
                raise ExecutorUnavailableError(f"no Dask scheduler answered at {executor.scheduler} within "
                                          f"{SCHEDULER_TIMEOUT_S:g} s ({exc})") from exc
            return
        import logging

        self.cluster = distributed.LocalCluster(
            n_workers=executor.local_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, worker_dashboard_address=None, silence_logs=logging.ERROR,
            # no dashboard; the scheduler's HTTP routes (health, metrics) on a free loopback port, not 8787
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
        try:
            self.client = distributed.Client(self.cluster, set_as_default=False)
            self.client.run(_ignore_sigint)  # on each worker's event loop, its main thread
        except BaseException:
            self.cluster.close(timeout=CLOSE_TIMEOUT_S)
            raise

    @property
    def workers(self) -> int:
        return max(1, len(self.client.scheduler_info(n_workers=-1).get("workers", {})))

    def map_unordered(self, fn: Callable[[Any], Any], tasks: Sequence[Any], desc: str) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed

        futures = [self.client.submit(fn, task, pure=False, key=f"{desc.replace(' ', '-')}-{i}-{os.urandom(4).hex()}")
                   for i, task in enumerate(tasks)]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for future, result in as_completed(futures, with_results=True, loop=self.client.loop):
                yield index[future.key], result
        finally:  # interrupted, failed or done: nothing of this call is left running
            self.client.cancel(futures)

    def close(self) -> None:
        try:
            self.client.close(timeout=CLOSE_TIMEOUT_S)
        finally:
            if self.cluster is not None:
                self.cluster.close(timeout=CLOSE_TIMEOUT_S)


def import_distributed() -> Any:
    """Dask's ``distributed``, or :class:`MissingExtraError` naming the extra that brings it."""
    try:
        import distributed
    except ImportError as exc:
        raise MissingExtraError(f"Dask's distributed scheduler is not installed: it is the optional '{DASK_EXTRA}' extra "
                           f"(pip install 'quadsitl[{DASK_EXTRA}]', or pip install 'dask[distributed]')") from exc
    return distributed


# ----- the studies' command-line options ---------------------------------------------------

def add_executor_arguments(parser: argparse.ArgumentParser, default_workers: int = DEFAULT_WORKERS) -> None:
    """``--workers W``, ``--cluster pool|dask`` and ``--scheduler ADDRESS`` (read back by :func:`executor_from`)."""
    parser.add_argument("--workers", type=int, default=None, metavar="W",
                        help=f"processes flying at once (default {default_workers}; 1: all in this process)")
    parser.add_argument("--cluster", choices=CLUSTERS, default=None,
                        help="with --workers: a multiprocessing pool (default) or a local Dask cluster of W worker "
                             f"processes on 127.0.0.1 (the '{DASK_EXTRA}' extra)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="fly on the Dask scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786) and its workers "
                             f"(the '{DASK_EXTRA}' extra)")


def executor_from(args: argparse.Namespace, default_workers: int = DEFAULT_WORKERS) -> Executor:
    """The executor of the options of :func:`add_executor_arguments`; ValueError says what is wrong."""
    workers = default_workers if args.workers is None else args.workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if args.scheduler is not None:
        if args.cluster == "pool":
            raise ValueError("--scheduler flies on a Dask cluster: it does not go with --cluster pool")
        if args.workers is not None:
            raise ValueError("--scheduler flies on that scheduler's workers: --workers is for a cluster started here")
        if "://" not in args.scheduler:
            raise ValueError(f"--scheduler takes an address such as tcp://127.0.0.1:8786, got {args.scheduler!r}")
        import_distributed()
        return DaskCluster(args.scheduler)
    if args.cluster == "dask":
        import_distributed()
        return DaskCluster(None, workers)
    return InProcess() if workers == 1 else ProcessPool(workers)
