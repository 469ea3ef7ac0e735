"""Studies on Dask's distributed scheduler (gcs_tools.studies.parallel): the same numbers as in this process
bit for bit, what finished kept on an interrupt, no worker process left, clear answers to bad options.

Needs the ``dask`` extra (``pip install -e '.[dask]'``): skipped without it, saying so, except in CI
(CI=true), whose .ci/run installs it: there a missing extra fails the test instead of hiding it. The
local clusters listen on 127.0.0.1 only, with no dashboard.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import time

import numpy as np
import pytest

from gcs_tools.studies import compare, parallel, tune
from gcs_tools.studies.conditions import held_out_set
from gcs_tools.studies.montecarlo import (
    PAPER_CONTROLLERS,
    collect_chunks,
    fly_conditions,
    monte_carlo_result,
    plan_chunks,
)

FLIGHT_S = 0.5  # per vehicle: into the lift-off, where the controllers differ most
HANG_S = 60.0  # a task that would outlast the test: an interrupt must not wait for it

pytestmark = pytest.mark.timeout(240)  # three local clusters start (a few seconds each on a loaded machine)


@pytest.fixture(scope="module")
def distributed():
    """Dask's distributed, with this module's tasks sent by value (the workers cannot import a test module)."""
    try:
        import cloudpickle
        import distributed
    except ImportError:
        if os.environ.get("CI") == "true":
            pytest.fail("Dask's distributed is not installed (CI installs the dask extra in .ci/run)")
        pytest.skip("Dask's distributed is not installed (pip install -e '.[dask]')")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield distributed
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _workers_alive() -> list[int]:
    """This process's Dask worker processes (spawned by a local cluster's nannies; multiprocessing's resource
    tracker, which lives as long as this process, is not one)."""
    import psutil

    return [p.pid for p in psutil.Process().children(recursive=True)
            if p.is_running() and "spawn_main" in " ".join(p.cmdline())]


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_monte_carlo_on_a_two_worker_cluster_gives_the_numbers_of_one_process(distributed):
    # GIVEN 64 held-out vehicles in 4 chunks of 16, every controller, flown in this process
    conditions = held_out_set(64, seed=11)
    alone = fly_conditions(conditions, PAPER_CONTROLLERS, duration_s=FLIGHT_S, chunk_size=16,
                           executor=parallel.InProcess(), progress=False)
    # WHEN the same chunks fly on a local cluster of 2 worker processes, started and closed by the run
    seen_workers: list[int] = []
    tasks_seen = {"n": 0}

    def label(task) -> str:  # called as each result arrives: the workers are up
        tasks_seen["n"] += 1
        if tasks_seen["n"] == 1:
            seen_workers.extend(_workers_alive())
        return str(task)

    tasks = plan_chunks(conditions, PAPER_CONTROLLERS, duration_s=FLIGHT_S, chunk_size=16)
    done = parallel.run_tasks(parallel.run_task, tasks, executor=parallel.DaskCluster(None, 2), progress=False,
                              label=label)
    clustered = collect_chunks(conditions, tasks, done.results, done.interrupted)
    # THEN it flew on 2 worker processes, which are gone once the run returns
    assert len(seen_workers) == 2 and os.getpid() not in seen_workers
    assert _workers_alive() == []
    # AND every figure of every vehicle is the same, bit for bit
    assert (clustered.chunks_done, clustered.chunks_total, clustered.interrupted) == (4, 4, False)
    assert alone.figures.keys() == clustered.figures.keys() == {s.name for s in PAPER_CONTROLLERS}
    for name, a in alone.figures.items():
        b = clustered.figures[name]
        for f in dataclasses.fields(a.metrics):
            assert _same_bits(getattr(a.metrics, f.name), getattr(b.metrics, f.name)), (name, f.name)
        for f in dataclasses.fields(a.claims):
            va, vb = getattr(a.claims, f.name), getattr(b.claims, f.name)
            pairs = [(va[k], vb[k]) for k in va] if isinstance(va, dict) else [(va, vb)]
            assert all(_same_bits(x, y) for x, y in pairs), (name, f.name)
    # AND so is the Monte Carlo summary (the wall times aside)
    summary = [monte_carlo_result(r, 11, FLIGHT_S).as_dict() for r in (alone, clustered)]
    for s in summary:
        for c in s["controllers"].values():
            c.pop("wall_time_s")
    assert json.dumps(summary[0], sort_keys=True) == json.dumps(summary[1], sort_keys=True)
    assert summary[0]["vehicles"] == 64


@pytest.fixture
def scheduler(distributed):
    """A scheduler and 2 workers already running (as ``--scheduler ADDRESS`` finds them), closed after."""
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40,
                                       scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close(timeout=parallel.CLOSE_TIMEOUT_S)
    assert _workers_alive() == []


def test_tuning_on_a_scheduler_gives_the_search_of_one_process(scheduler: str):
    # GIVEN a tiny tuning run (2 seeds in lockstep, population 5, 2 generations) in this process
    training = tune.Training.paper(2, airborne=True, duration_s=0.3)
    budget = tune.Budget(5, 2, (3, 4))
    alone = tune.tune(["geometric"], budget, training, progress=False, executor=parallel.InProcess())
    # WHEN the same run flies each generation's candidates on a running scheduler's 2 workers
    executor = parallel.DaskCluster(scheduler)
    clustered = tune.tune(["geometric"], budget, training, progress=False, executor=executor)
    # THEN every seed searched the same way: the same candidates, costs and best, generation by generation
    a, b = alone.results[0], clustered.results[0]
    assert a.status == b.status == "finished"
    for sa, sb in zip(a.seeds, b.seeds, strict=True):
        assert _same_bits(sa.best_x, sb.best_x) and sa.cost == sb.cost and sa.history == sb.history
        assert sa.evaluations == sb.evaluations == 15
    assert clustered.record()["executor"] == str(executor) and "tcp://127.0.0.1:" in str(executor)


@pytest.fixture
def ctrl_c_raises():
    """SIGINT raises KeyboardInterrupt here, as in a terminal, also when this run inherited it ignored (a job
    started in the background by a non-interactive shell: Python then leaves SIG_IGN in place, the Ctrl-C below
    would do nothing and the test would wait HANG_S for the long tasks)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_an_interrupt_on_a_cluster_keeps_what_finished_and_leaves_no_worker(distributed, ctrl_c_raises):
    # GIVEN two quick tasks and two that would run for a minute, on a local cluster of 2 workers
    tasks = [0.0, 0.0, HANG_S, HANG_S]  # seconds each task sleeps (a stand-in for a flight)
    arrived = {"n": 0}

    def ctrl_c_after_two(task: float) -> str:
        arrived["n"] += 1
        if arrived["n"] == 2:  # WHEN Ctrl-C (SIGINT) reaches this process once the quick ones are in
            signal.raise_signal(signal.SIGINT)
        return f"{task:g} s"

    started = time.monotonic()
    done = parallel.run_tasks(time.sleep, tasks, executor=parallel.DaskCluster(None, 2), progress=False,
                              label=ctrl_c_after_two)
    # THEN the run returns at once with the two that finished, says it was interrupted, and no worker is left
    assert done.interrupted and done.results == {0: None, 1: None}
    assert time.monotonic() - started < HANG_S / 2
    assert _workers_alive() == []


def test_the_cluster_workers_ignore_a_terminal_ctrl_c(distributed):
    # GIVEN a local cluster of 2 workers (a Ctrl-C in a terminal reaches the whole process group)
    executor = parallel.DaskCluster(None, 2)
    with parallel.opened(executor):
        workers = _workers_alive()
        assert len(workers) == 2
        # WHEN SIGINT reaches the workers
        for pid in workers:
            os.kill(pid, signal.SIGINT)
        # THEN they keep working (this process, which Ctrl-C interrupts, ends them)
        done = parallel.run_tasks(abs, [-1, -2, -3, -4], executor=executor, progress=False)
        assert done.results == {0: 1, 1: 2, 2: 3, 3: 4} and sorted(_workers_alive()) == sorted(workers)
    assert _workers_alive() == []


# ----- options and their errors (need no Dask) ------------------------------------------------

def _executor(*argv: str) -> parallel.Executor:
    parser = argparse.ArgumentParser()
    parallel.add_executor_arguments(parser)
    return parallel.executor_from(parser.parse_args(list(argv)))


def test_the_options_choose_the_executor_and_refuse_what_does_not_go_together():
    assert _executor() == parallel.ProcessPool(parallel.DEFAULT_WORKERS)
    assert _executor("--workers", "1") == parallel.InProcess()
    assert _executor("--workers", "3") == parallel.ProcessPool(3)
    for argv, words in ((("--workers", "0"), "--workers must be >= 1"),
                        (("--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"), "that scheduler's workers"),
                        (("--scheduler", "tcp://127.0.0.1:8786", "--cluster", "pool"), "--cluster pool"),
                        (("--scheduler", "127.0.0.1"), "an address such as tcp://")):
        with pytest.raises(ValueError, match=words):
            _executor(*argv)


def test_dask_options_without_the_extra_name_it(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture):
    # GIVEN no Dask installed (an import of distributed fails)
    monkeypatch.setitem(sys.modules, "distributed", None)
    for argv in (["--scheduler", "tcp://127.0.0.1:8786"], ["--cluster", "dask"]):
        # WHEN compare or tune is asked for a Dask cluster THEN it stops before flying, naming the extra
        parser = argparse.ArgumentParser()
        compare.add_arguments(parser)
        assert compare.run(parser.parse_args(["--duration", "0.1", *argv])) == 2
        assert "'dask' extra" in capsys.readouterr().err
        parser = argparse.ArgumentParser()
        tune.add_arguments(parser)
        assert tune.run(parser.parse_args(["--generations", "0", *argv])) == 2
        assert "'dask' extra" in capsys.readouterr().err
    # AND without a Dask option everything works as without the extra
    assert _executor("--workers", "2") == parallel.ProcessPool(2)


def test_a_scheduler_that_does_not_answer_gets_a_clear_error(distributed, tmp_path, capsys: pytest.CaptureFixture,
                                                            monkeypatch: pytest.MonkeyPatch):
    # GIVEN an address where no scheduler listens (a port just freed), and 2 s to wait for one instead of the
    # 10 s of parallel.SCHEDULER_TIMEOUT_S (the loopback refuses each attempt at once: the wait is all retries)
    from gcs_tools.sitl.launcher import free_port

    monkeypatch.setattr(parallel, "SCHEDULER_TIMEOUT_S", 2.0)
    address = f"tcp://127.0.0.1:{free_port('tcp')}"
    parser = argparse.ArgumentParser()
    compare.add_arguments(parser)
    # WHEN compare is pointed at it THEN it says so and stops (exit 2), writing nothing
    assert compare.run(parser.parse_args(["--duration", "0.1", "--scheduler", address, "--out", str(tmp_path)])) == 2
    assert f"no Dask scheduler answered at {address}" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
