"""``python -m gcs_tools bench-planning``: what planning a mission costs, and what it does to a real-time loop.

1. Plan CPU (time.thread_time, this thread) of ``fcu.core.mission.plan_path`` for the paper's mission and for
   lawnmower missions of 10, 40 and 100 waypoints, with MIS_DURATION 0 (segment times from the speeds) and
   > 0 (the snap-optimal split, bounded at ``SNAP_OPTIMAL_MAX_SEGMENTS`` segments a piece), and beside them
   what the navigator plans in a tick: a reposition (point_to_point) and an orbit. ``--unbounded`` adds the
   snap-optimal split of the 40-waypoint mission without the bound (tens of seconds).
2. A 2 ms loop in this process (a thread waking at its deadlines, as the autopilot's) while a mission of
   pieces of 16, 16 and 8 segments is planned: in the loop's tick, in a Python thread, in the planner's worker
   process (fcu/planner.py). Its latest start and the starts later than 5 ms.
3. A real autopilot in real time (``sitl``'s processes, ``--stats``): a 40-waypoint mission (pieces of 16, 16
   and 8 segments, MIS_DURATION set) uploaded by pymavlink and started; the autopilot loop's latest start, when it was
   (from the mission start) and the rotor watchdog's stops, with ``--mission-planner tick`` (the plan in the
   loop's tick, as before) and ``worker`` (the default).

Printed, never asserted; the load average beside the figures (2 cores, other work on them).
"""

from __future__ import annotations

import os

# One BLAS thread, as the planner's worker runs (fcu/planner.py): set before numpy loads. With more, a large
# solve's threads spin on this 2-core machine and this thread's CPU time says nothing of theirs.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from fcu.core.mission import SNAP_OPTIMAL_MAX_SEGMENTS, LegKind, MissionLeg, PathSettings, PlanRequest  # noqa: E402
from fcu.core.navigator import point_to_point  # noqa: E402
from fcu.core.orbit import Orbit, OrbitReference  # noqa: E402
from quadrotor.scenario import PAPER_MISSION  # noqa: E402
from quadrotor.vec import Vec3  # noqa: E402

SPACING_M = 8.0
ALTITUDE_M = 3.0
LATE_BOUND_MS = 5.0


def load() -> str:
    return "load " + "/".join(f"{v:.2f}" for v in os.getloadavg())


def paper_legs() -> list[MissionLeg]:
    return [MissionLeg(i, LegKind.WAYPOINT, p, yaw_rad=math.radians(y))
            for i, (p, y) in enumerate(zip(PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_deg, strict=True))]


def lawnmower_m(count: int) -> list[Vec3]:
    """``count`` points [m, ENU] at ALTITUDE_M: rows of 10 along east, SPACING_M apart, the first above home."""
    points = []
    for k in range(count):
        row, col = divmod(k, 10)
        east = SPACING_M * (col if row % 2 == 0 else 9 - col)
        points.append(Vec3(east, SPACING_M * row, ALTITUDE_M))
    return points


def lawnmower_legs(count: int, hold_every: int = 0) -> list[MissionLeg]:
    """Waypoint legs through :func:`lawnmower_m`; a 1 s hold every ``hold_every`` legs ends a piece there."""
    return [MissionLeg(i, LegKind.WAYPOINT, p, hold_s=1.0 if hold_every and (i + 1) % hold_every == 0 else 0.0)
            for i, p in enumerate(lawnmower_m(count))]


def plan_cpu_ms(request: PlanRequest, repeats: int) -> tuple[float, tuple[str, ...]]:
    """The least CPU [ms] of ``repeats`` plans (the least: other work on the machine only adds), and its notes."""
    best, notes = math.inf, ()
    for _ in range(repeats):
        started = time.thread_time()
        path = request.plan()
        best = min(best, time.thread_time() - started)
        notes = path.notes
    return 1e3 * best, notes


def plan_table(args: argparse.Namespace) -> None:
    print(f"1. plan CPU (time.thread_time, least of {args.repeats}; {load()}; snap-optimal bound "
          f"{SNAP_OPTIMAL_MAX_SEGMENTS} segments a piece)")
    origin = Vec3(0.0, 0.0, 0.0)
    cases = [("paper's mission (8 legs)", paper_legs(), PAPER_MISSION.waypoints_m[0], PAPER_MISSION.duration_s)]
    for n in (10, 40, 100):
        cases.append((f"{n} waypoints", lawnmower_legs(n), origin, 1.5 * n))
    cases.append(("40 waypoints, a hold every 16", lawnmower_legs(40, 16), origin, 60.0))
    for name, legs, start, duration in cases:
        cells = []
        for mis_duration in (0.0, duration):
            request = PlanRequest(1, tuple(legs), Vec3(*start), 0.0, (0.0, 0.0, 0.0),
                                  PathSettings(total_duration_s=mis_duration))
            ms, notes = plan_cpu_ms(request, args.repeats if mis_duration == 0.0 or len(legs) <= 20 else 1)
            cells.append(f"MIS_DURATION {mis_duration:5.1f} s: {ms:8.2f} ms" + (" (bounded)" if notes else ""))
        print(f"  {name:28s} " + "   ".join(cells))
    if args.unbounded:
        import fcu.core.mission as mission

        bound, mission.SNAP_OPTIMAL_MAX_SEGMENTS = mission.SNAP_OPTIMAL_MAX_SEGMENTS, 10**6
        try:
            request = PlanRequest(1, tuple(lawnmower_legs(40)), origin, 0.0, (0.0, 0.0, 0.0),
                                  PathSettings(total_duration_s=60.0))
            ms, _ = plan_cpu_ms(request, 1)
            print(f"  40 waypoints, snap-optimal without the bound: {ms:.0f} ms")
        finally:
            mission.SNAP_OPTIMAL_MAX_SEGMENTS = bound
    started = time.thread_time()
    for _ in range(args.repeats):
        point_to_point(origin, 0.0, Vec3(30.0, 40.0, 10.0), 1.0, 5.0, 1.5, math.radians(45.0))
    p2p_ms = 1e3 * (time.thread_time() - started) / args.repeats
    started = time.thread_time()
    for _ in range(args.repeats):
        OrbitReference(Orbit(Vec3(20.0, 0.0, 5.0), 10.0, 2.0), origin, 0.0, cruise_m_s=5.0, vertical_speed_m_s=1.5,
                       yaw_rate_rad_s=math.radians(45.0), acceleration_m_s2=3.0)
    orbit_ms = 1e3 * (time.thread_time() - started) / args.repeats
    print(f"  in the tick: a reposition (point_to_point) {p2p_ms:.3f} ms, an orbit's reference {orbit_ms:.3f} ms")


# ---- 2. a 2 ms loop beside the plan ----------------------------------------------------------------------


def _loop(period_s: float, seconds: float, at_tick, lateness: list[float]) -> None:
    start = time.monotonic()
    k = 0
    while True:
        deadline = start + k * period_s
        now = time.monotonic()
        if now < deadline:
            time.sleep(deadline - now)
            now = time.monotonic()
        lateness.append(now - deadline)
        if now - start > seconds:
            return
        at_tick(k)
        k = max(k + 1, int((now - start) / period_s) + 1)  # the next deadline after this start, late or not


def loop_beside_plan(args: argparse.Namespace) -> None:
    from fcu.planner import MissionPlanner

    request = PlanRequest(1, tuple(lawnmower_legs(40, 16)), Vec3(0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0),
                          PathSettings(total_duration_s=60.0))
    planner = MissionPlanner().start()
    try:
        planner.submit(0, request)  # the worker's imports and first plan out of the way
        while not planner.poll():
            time.sleep(0.01)
        print(f"2. a 2 ms loop thread while a mission of pieces of 16, 16 and 8 segments is planned (at 0.2 s of 2 s; none: no plan; "
              f"{load()})")
        for where in ("none", "tick", "thread", "worker"):
            lateness: list[float] = []
            done = threading.Event()

            def at_tick(k: int, where=where, done=done) -> None:
                if k == 100 and where != "none":
                    if where == "tick":
                        request.plan()
                        done.set()
                    elif where == "thread":
                        threading.Thread(target=lambda: (request.plan(), done.set()), daemon=True).start()
                    else:
                        planner.submit(0, request)
                if where == "worker" and k > 100 and not done.is_set() and planner.poll():
                    done.set()

            _loop(0.002, 2.0, at_tick, lateness)
            lateness.sort()
            late = [x for x in lateness if x > LATE_BOUND_MS / 1e3]
            print(f"  plan {where:6s}: latest start {1e3 * lateness[-1]:7.2f} ms, p99 {1e3 * lateness[int(0.99 * len(lateness))]:.3f} ms, "
                  f"{len(late)} starts later than {LATE_BOUND_MS:g} ms of {len(lateness)}"
                  + ("" if done.is_set() or where == "none" else " (the plan was not done within the run)"))
    finally:
        planner.close()


# ---- 3. a real autopilot in real time ----------------------------------------------------------------------


def sitl_mission(args: argparse.Namespace, planner: str) -> None:
    from gcs_tools.client import PlanItem, connect
    from gcs_tools.sitl.launcher import Emulator, EmulatorOptions, free_port
    from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

    frame = LocalFrame(DEFAULT_ORIGIN)
    with tempfile.TemporaryDirectory(prefix="bench_planning_") as tmp:
        directory = Path(tmp)
        stats = directory / "fcu.json"
        options = EmulatorOptions(lockstep=False, zenoh_base_port=free_port("tcp"), gcs_base_port=0,
                                  api_base_port=free_port("udp"), state_dir=directory / "state",
                                  log_dir=directory / "logs", start="0,0,0",
                                  fcu_args=("--stats", str(stats), "--mission-planner", planner))
        emulator = Emulator(options)
        try:
            emulator.start()
            emulator.wait_ready(30.0)
            with connect(emulator.mavlink_url(), system_id=Emulator.system_id(0), timeout_s=15.0) as link:
                link.wait_for("LOCAL_POSITION_NED", timeout_s=10.0, include_latest=True)
                assert link.param_set("MIS_DURATION", 60.0).accepted
                items = []
                for i, (e, n, u) in enumerate(lawnmower_m(40)):
                    p = frame.geodetic_from_enu((e, n, u))
                    items.append(PlanItem.waypoint(p.lat_deg, p.lon_deg, u, hold_s=1.0 if (i + 1) % 16 == 0 else 0.0))
                link.upload_mission(items)
                link.arm()
                started = time.monotonic()
                link.start_mission()
                time.sleep(args.fly_s)
                reached = link.latest("MISSION_CURRENT")
        finally:
            emulator.stop()
        logs = "\n".join(p.read_text(errors="replace") for p in sorted((directory / "logs").glob("*.log")))
        if not stats.exists():
            print(f"  --mission-planner {planner}: no --stats written")
            return
        figures = json.loads(stats.read_text())
    rt = figures.get("realtime", {})
    at = rt.get("late_max_at_s", 0.0) - started
    planned = [line.split("mission planned", 1)[1].strip() for line in logs.splitlines() if "mission planned" in line]
    print(f"  --mission-planner {planner:6s}: latest start {rt.get('late_max_ms', math.nan):8.2f} ms at "
          f"{at:+.2f} s from the mission start, {rt.get('late_starts', 0)} starts later than {LATE_BOUND_MS:g} ms, "
          f"p99 {rt.get('period_error_p99_ms', math.nan):.3f} ms, overruns {rt.get('overruns')}; rotor watchdog "
          f"stops {logs.count('rotors stopped')}, stale-state stops {figures.get('state_losses')}; MISSION_CURRENT "
          f"{reached.seq if reached is not None else None} after {args.fly_s:g} s"
          + (f"; planned {planned[0]}" if planned else ""))
    scheduling = [line.split("real-time loop:", 1)[1].strip().split(" (")[0] for line in logs.splitlines()
                  if "real-time loop:" in line and "priority" in line]
    print(f"     the autopilot's loop thread: {scheduling[0] if scheduling else 'scheduling not logged'}")
    plans = figures.get("mission_planner")
    if plans and plans["delivered_at_s"]:
        print(f"     the plan delivered at {plans['delivered_at_s'][0] - started:+.2f} s from the mission start, "
              f"{plans['delivery_max_ms']:.2f} ms on the loop thread to take it")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=5, help="plans per case (the least CPU is printed)")
    parser.add_argument("--unbounded", action="store_true", help="also the 40-waypoint snap-optimal split unbounded")
    parser.add_argument("--fly-s", type=float, default=8.0, help="seconds flown after the mission start (part 3)")
    parser.add_argument("--only", choices=["plans", "loop", "sitl"], default=None)


def run(args: argparse.Namespace) -> int:
    if args.only in (None, "plans"):
        plan_table(args)
    if args.only in (None, "loop"):
        loop_beside_plan(args)
    if args.only in (None, "sitl"):
        print(f"3. a real autopilot in real time, a 40-waypoint mission (pieces of 16, 16 and 8 segments, MIS_DURATION 60 s) "
              f"started over MAVLink ({load()})")
        for planner in ("tick", "worker"):
            sitl_mission(args, planner)
            print(f"     ({load()})")
    return 0
