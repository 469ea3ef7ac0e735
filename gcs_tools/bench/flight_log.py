"""``python -m gcs_tools bench flightlog``: what the flight log (fcu/flight_log.py) costs, printed, never asserted.

An in-process flight (the pure autopilot and vehicle model, as fast as they go: a lockstep run with no
pacing): arm, take off to 3 m, hover for ``--seconds`` of vehicle time, the tick's snapshot handed to the
flight log at the position rate as the node hands it. Measured in the same run, without the log, with it
written by its writer thread (lockstep, in-process) and written by the control thread in slices after each
tick (as the real-time loop does in its slack): the control thread's CPU time per tick and per ``record``
call, the writing's CPU time per second of flight, the samples dropped, the file's size per minute of flight. The machine's load average is
printed with the figures (the CPU times are the ones to decide on when it is loaded).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

from bus.timing import run_idle
from fcu.core.autopilot import Autopilot
from fcu.core.modes import Arm, Takeoff
from fcu.core.parameters import ParameterTable
from fcu.core.tick import TickInput
from fcu.flight_log import FlightLog
from quadrotor.geodesy import DEFAULT_ORIGIN
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel


def _flight(seconds: float, log_dir: Path | None, by_loop: bool = False) -> dict:
    rates = LoopRates()
    vehicle = load_vehicle()
    params = ParameterTable.with_gains()
    autopilot = Autopilot(vehicle, params, rates)
    model = QuadrotorModel(vehicle)
    sim = model.initial_state(at_rest(Vec3(0.0, 0.0, 0.0)))
    flight_log = None
    if log_dir is not None:
        flight_log = FlightLog(log_dir, params, origin=DEFAULT_ORIGIN, software_version="bench",
                               position_period_s=1.0 / rates.position_hz).start()
        if by_loop:
            flight_log.hand_to_loop()
    every = rates.attitude_ticks_per_position
    ticks = round(seconds * rates.attitude_hz)
    record_cpu_s: list[float] = []
    started_cpu, started_wall = time.thread_time(), time.perf_counter()
    t_s = 0.0
    for tick in range(ticks):
        requests = (Arm(),) if tick == 1 else (Takeoff(3.0),) if tick == 2 else ()
        result = autopilot.tick(TickInput(sim.vehicle, t_s, bool(sim.on_ground), True, requests))
        if flight_log is not None and tick % every == 0:
            before = time.thread_time()
            flight_log.record(result.telemetry)
            record_cpu_s.append(time.thread_time() - before)
        if by_loop:
            run_idle((flight_log.write_some,), math.inf)  # all the slack there is (the loop has 1-1.9 ms of 2)
        sim = model.advance(sim, result.rotor_speed_rad_s, t_s, rates.physics_steps_per_attitude, rates.physics_dt_s)
        t_s += rates.attitude_dt_s
    loop_cpu_s, wall_s = time.thread_time() - started_cpu, time.perf_counter() - started_wall
    out = {"vehicle_s": seconds, "ticks": ticks, "wall_s": wall_s, "realtime_factor": seconds / wall_s,
           "loop_cpu_us_per_tick": 1e6 * loop_cpu_s / ticks}
    if flight_log is not None:
        flight_log.close()
        (path,) = sorted(log_dir.rglob("*.ulg"))
        size = path.stat().st_size
        out |= {
            "record_calls": len(record_cpu_s),
            "record_cpu_us_mean": 1e6 * statistics.fmean(record_cpu_s),
            "record_cpu_us_p99": 1e6 * sorted(record_cpu_s)[int(0.99 * (len(record_cpu_s) - 1))],
            "writer_cpu_ms_per_flight_s": 1e3 * flight_log.stats.write_cpu_s / seconds,
            "dropped": flight_log.stats.dropped,
            "file_bytes": size,
            "kb_per_flight_minute": size / seconds * 60.0 / 1000.0,
        }
    return out


def run_flight_log(args: argparse.Namespace) -> int:
    seconds = args.flightlog_seconds
    load_before = os.getloadavg()
    without = _flight(seconds, None)
    with tempfile.TemporaryDirectory(prefix="quadsitl-bench-flightlog-") as tmp:
        with_log = _flight(seconds, Path(tmp) / "log")
        by_loop = _flight(seconds, Path(tmp) / "loop", by_loop=True)
    result = {"load_average": [*load_before, *os.getloadavg()], "without_log": without, "with_log": with_log,
              "written_by_the_loop": by_loop}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    w, n = with_log, without
    overhead = w["loop_cpu_us_per_tick"] - n["loop_cpu_us_per_tick"]
    print(f"flight log benchmark: a {seconds:.0f} s hover in-process, unpaced (load average "
          f"{load_before[0]:.1f} / {load_before[1]:.1f} / {load_before[2]:.1f} before, "
          f"{os.getloadavg()[0]:.1f} after; CPU times are thread_time)")
    print(f"  control thread: {n['loop_cpu_us_per_tick']:.1f} us CPU per 500 Hz tick without the log, "
          f"{w['loop_cpu_us_per_tick']:.1f} us with it ({overhead:+.1f} us; the writer thread shares the GIL)")
    print(f"  record() at 100 Hz: {w['record_cpu_us_mean']:.2f} us CPU mean, {w['record_cpu_us_p99']:.2f} us p99 "
          f"({w['record_calls']} calls)")
    print(f"  writer thread: {w['writer_cpu_ms_per_flight_s']:.2f} ms CPU per second of flight; "
          f"{w['dropped']} samples dropped at {w['realtime_factor']:.1f}x real time")
    b = by_loop
    print(f"  written by the control thread in its slack (real time's way; no writer thread running): "
          f"{b['loop_cpu_us_per_tick']:.1f} us CPU per tick ({b['loop_cpu_us_per_tick'] - n['loop_cpu_us_per_tick']:+.1f}"
          f" us), of it the writing {b['writer_cpu_ms_per_flight_s']:.2f} ms CPU per second of flight; "
          f"{b['dropped']} dropped")
    print(f"  file: {w['file_bytes'] / 1000:.0f} kB for {seconds:.0f} s = {w['kb_per_flight_minute']:.0f} kB per "
          f"minute of flight")
    return 0
