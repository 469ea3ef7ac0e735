"""``python -m gcs_tools bench montecarlo [--vehicles N]``: the held-out Monte Carlo on 1 process, a pool and a
local Dask cluster, in the same run, printed, never asserted.

Each executor flies the same N vehicles with every controller, in the same chunks (so the same
tasks): wall time, vehicles per second, the CPU time of this process and of its children (the
pool's and the cluster's workers, counted once they are gone), whether the figures are the same
as on 1 process, and the load average before and after (on a shared machine the wall times are
loaded figures: the CPU times are the ones to compare designs by). The cluster's start-up and
close are timed apart from its flights: a study pays them once.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from typing import Any

from gcs_tools.studies import montecarlo
from gcs_tools.studies.parallel import DEFAULT_WORKERS, DaskCluster, Executor, InProcess, ProcessPool, opened

DEFAULT_VEHICLES = 10_000
DEFAULT_FLIGHT_S = 2.0  # of the 25 s mission: the lift-off and the first leg (the whole mission: --flight-seconds 25)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", type=int, default=DEFAULT_VEHICLES,
                        help=f"montecarlo: held-out vehicles, each flown by every controller (default {DEFAULT_VEHICLES})")
    parser.add_argument("--flight-seconds", type=float, default=DEFAULT_FLIGHT_S,
                        help=f"montecarlo: seconds of the mission each vehicle flies (default {DEFAULT_FLIGHT_S:g})")
    parser.add_argument("--chunk-size", type=int, default=montecarlo.DEFAULT_CHUNK_SIZE,
                        help=f"montecarlo: vehicles per batch flight (default {montecarlo.DEFAULT_CHUNK_SIZE})")
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS,
                        help=f"montecarlo: the pool's processes and the cluster's workers (default {DEFAULT_WORKERS})")
    parser.add_argument("--no-dask", action="store_true", help="montecarlo: leave the Dask cluster out")


def _cpu_s() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def _figures(result: montecarlo.MonteCarloResult) -> str:
    """The summary without its wall times, as text (NaN and inf spelled out): equal text, equal figures."""
    doc = result.as_dict()
    for c in doc["controllers"].values():
        c.pop("wall_time_s")
    return json.dumps(doc, sort_keys=True)


def fly_on(executor: Executor, vehicles: int, flight_s: float, chunk_size: int) -> tuple[dict[str, Any], str]:
    """One Monte Carlo on ``executor``: its figures (wall, CPU, load) and its summary as text."""
    load_before = os.getloadavg()
    own0, children0 = _cpu_s()
    t0 = time.perf_counter()
    with opened(executor):
        t_flights = time.perf_counter()
        result = montecarlo.run_monte_carlo(vehicles, duration_s=flight_s, chunk_size=chunk_size, executor=executor,
                                            progress=False)
        flights_s = time.perf_counter() - t_flights
        t_close = time.perf_counter()
    close_s = time.perf_counter() - t_close
    wall_s = time.perf_counter() - t0
    own1, children1 = _cpu_s()
    return {
        "executor": str(executor), "vehicles": result.vehicles, "controllers": len(result.controllers),
        "chunks": result.chunks_total, "wall_s": wall_s, "flights_wall_s": flights_s,
        "start_s": t_flights - t0, "close_s": close_s, "vehicles_per_s": result.vehicles / flights_s,
        "cpu_s_this_process": own1 - own0, "cpu_s_children": children1 - children0,
        "loadavg_before": load_before, "loadavg_after": os.getloadavg(),
    }, _figures(result)


def run(args: argparse.Namespace) -> int:
    if args.vehicles < 1 or args.chunk_size < 1 or args.workers < 1 or not args.flight_seconds > 0:
        print("bench montecarlo: --vehicles, --chunk-size, --workers and --flight-seconds must be positive")
        return 2
    executors: list[Executor] = [InProcess(), ProcessPool(args.workers)]
    if not args.no_dask:
        executors.append(DaskCluster(None, args.workers))
    rows, summaries = [], []
    for executor in executors:
        row, summary = fly_on(executor, args.vehicles, args.flight_seconds, args.chunk_size)
        rows.append(row)
        summaries.append(summary)
    for row, summary in zip(rows, summaries):
        row["same_figures_as_one_process"] = summary == summaries[0]
    if args.json:
        print(json.dumps({"vehicles": args.vehicles, "flight_s": args.flight_seconds, "chunk_size": args.chunk_size,
                          "cpu_count": os.cpu_count(), "runs": rows}, indent=2))
        return 0
    print(f"Monte Carlo benchmark: {args.vehicles} held-out vehicles x {rows[0]['controllers']} controllers, "
          f"{args.flight_seconds:g} s flights, chunks of {args.chunk_size} ({rows[0]['chunks']} per controller), "
          f"{os.cpu_count()} cores")
    base = rows[0]["flights_wall_s"]
    for row in rows:
        print(f"  {row['executor']:<45} {row['flights_wall_s']:8.1f} s wall = {row['vehicles_per_s']:7.1f} vehicles/s "
              f"({base / row['flights_wall_s']:.2f}x of 1 process); start {row['start_s']:.1f} s, close "
              f"{row['close_s']:.1f} s; CPU {row['cpu_s_this_process']:.1f} s here + {row['cpu_s_children']:.1f} s "
              f"in workers; same figures as 1 process: {'yes' if row['same_figures_as_one_process'] else 'NO'}; "
              f"loadavg {_load(row['loadavg_before'])} -> {_load(row['loadavg_after'])}")
    return 0


def _load(load: tuple[float, float, float]) -> str:
    return "/".join(f"{v:.1f}" for v in load)
