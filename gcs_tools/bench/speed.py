"""``python -m gcs_tools bench core``: figures of the pure core, printed, never asserted.

- single: one vehicle in-process, the 25 s paper mission (case ii) at 1 kHz physics, 500 Hz
  attitude, 100 Hz position; wall time and times faster than real time, best of ``--repeat``.
  Baseline measured in the same run: the same flight on the numpy backend with N = 1.
- batch: vehicle-steps per second (one physics step plus the controllers at their rates) for
  N vehicles on the numpy backend.
- memory: peak resident memory of a process flying 10,000 vehicles (the batch path keeps no
  per-tick history).
- physics: the closed loop alone with the compiled physics step and mixer (sim/_cdynamics.c,
  fcu/core/_cmixer.c) and with the Python reference (python_reference() of each), in the same run; and
  each alone: the mission's recorded rotor commands replayed through QuadrotorModel.advance, its recorded
  wrenches through Mixer.mix, CPU time (thread_time) per vehicle-tick.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

from bus import wire
from bus.local_link import RING_ENV
from fcu.core.controllers.base import Wrench
from gcs_tools.bench import hosts, orbit
from gcs_tools.bench import montecarlo as montecarlo_bench
from gcs_tools.sitl.launcher import free_port
from gcs_tools.studies.closed_loop import flight_setup, fly
from quadrotor.backend import BATCH
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import CASE_II, PAPER_MISSION
from quadrotor.vec import Vec3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("suite", choices=["core", "loop", "hosts", "flightlog", "orbit", "montecarlo", "fleet", "edge"],
                        help="core: the pure core; loop: the two processes; hosts: the link through a zenoh router; "
                             "flightlog: the flight log's cost; orbit: DO_ORBIT per controller; montecarlo: the "
                             "held-out Monte Carlo on 1 process, a pool and a local Dask cluster; fleet: many vehicles "
                             "(gcs_tools/bench/fleet.py); edge: the autopilot's per-tick CPU, MAVLink edge and core "
                             "(gcs_tools/bench/edge.py)")
    parser.add_argument("--flightlog-seconds", type=float, default=60.0, help="flightlog: vehicle seconds flown")
    parser.add_argument("--realtime-seconds", type=float, default=60.0, help="loop: length of the real-time run")
    parser.add_argument("--controller", default="hybrid")
    parser.add_argument("--repeat", type=int, default=3, help="single-vehicle runs (best is reported)")
    parser.add_argument("--batch-sizes", default="1000,10000", help="comma-separated N for the batch figure")
    parser.add_argument("--batch-seconds", type=float, default=2.0, help="simulated seconds per batch run")
    parser.add_argument("--memory-vehicles", type=int, default=10_000)
    parser.add_argument("--lockstep-only", action="store_true", help="loop: the lockstep figures only (no real-time runs)")
    parser.add_argument("--lockstep-runs", type=int, default=5,
                        help="loop: flights of the pair as sitl runs it, each against the same work in one process "
                             "flown beside it (the first also split per tick); every one printed, and the median")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    hosts.add_arguments(parser)
    orbit.add_arguments(parser)
    montecarlo_bench.add_arguments(parser)
    from gcs_tools.bench.fleet import add_fleet_arguments

    add_fleet_arguments(parser)
    from gcs_tools.bench import edge

    edge.add_arguments(parser)


def single_vehicle(controller: str, repeat: int) -> dict:
    scenario = flight_setup(CASE_II)
    flight_s = scenario.flight_time_s
    walls = [fly(controller, scenario).wall_time_s for _ in range(max(1, repeat))]
    loop_only = min(fly(controller, scenario, measure=False).wall_time_s for _ in range(max(1, repeat)))
    baseline = fly(controller, dataclasses.replace(scenario, duration_s=2.0), ops=BATCH, batch_size=1).wall_time_s
    baseline_full = baseline * flight_s / 2.0
    best = min(walls)
    return {
        "mission_s": flight_s,
        "wall_s_best": best,
        "wall_s_median": statistics.median(walls),
        "realtime_factor_best": flight_s / best,
        "realtime_factor_median": flight_s / statistics.median(walls),
        "closed_loop_only_wall_s_best": loop_only,
        "closed_loop_only_realtime_factor": flight_s / loop_only,
        "numpy_n1_wall_s_extrapolated": baseline_full,
        "speedup_over_numpy_n1": baseline_full / best,
    }


def physics(controller: str, repeat: int) -> dict:
    """The compiled physics step and mixer against the Python reference, measured in the same run, interleaved.

    The closed loop alone (``fly(..., measure=False)``) compiled and all in Python, best of ``repeat``; then
    each alone: the case (ii) mission's rotor commands (recorded) replayed through ``advance`` (one 500 Hz
    tick: 2 RK4 steps at 1 kHz) and its wrenches through ``Mixer.mix``, on each path, the CPU time per
    vehicle-tick, best of ``repeat``. The replays must give the recorded flight (``replay_equal``): the
    physics its final state bit for bit, the mixer every recorded command.
    """
    from fcu.core import mixer
    from sim import dynamics

    scenario = flight_setup(CASE_II)
    flight_s = scenario.flight_time_s
    compiled_walls, python_walls, compiled_cpus, python_cpus = [], [], [], []
    for _ in range(max(1, repeat)):
        started = time.thread_time()
        compiled_walls.append(fly(controller, scenario, measure=False).wall_time_s)
        compiled_cpus.append(time.thread_time() - started)
        with dynamics.python_reference(), mixer.python_reference():
            started = time.thread_time()
            python_walls.append(fly(controller, scenario, measure=False).wall_time_s)
            python_cpus.append(time.thread_time() - started)
    flight = fly(controller, scenario, record=True)
    commands = [tuple(row) for row in flight.record.vector("rotor_speed_rad_s").tolist()]
    rates = LoopRates()
    substeps, dt_phys, dt_att = rates.physics_steps_per_attitude, rates.physics_dt_s, rates.attitude_dt_s

    def replay(model: dynamics.QuadrotorModel, advance) -> tuple[float, bool]:
        state = model.initial_state(scenario.start)
        started = time.thread_time()
        for k, command in enumerate(commands):
            state = advance(state, command, k * dt_att, substeps, dt_phys)
        cpu = time.thread_time() - started
        return cpu / len(commands), state.vehicle == flight.final_state

    wrenches = [Wrench(u1, Vec3(*torque), True) for u1, torque in zip(
        flight.record.thrust_n.tolist(), flight.record.vector("torque_nm").tolist())]

    def replay_mixer(mix) -> tuple[float, bool]:
        started = time.thread_time()
        speeds = [mix(w).speed_rad_s for w in wrenches]
        cpu = time.thread_time() - started
        return cpu / len(wrenches), speeds == commands

    cpu = {"compiled": [], "python": [], "mixer_compiled": [], "mixer_python": []}
    equal = True
    for _ in range(max(1, repeat)):
        vehicle = load_vehicle()
        model = dynamics.QuadrotorModel(vehicle, scenario.disturbance, scenario.uncertainty)
        the_mixer = mixer.Mixer(vehicle)
        for name, advance in (("compiled", model.advance), ("python", model.advance_python)):
            per_tick, same = replay(model, advance)
            cpu[name].append(per_tick)
            equal = equal and same
        for name, mix in (("mixer_compiled", the_mixer.mix), ("mixer_python", the_mixer.mix_python)):
            per_tick, same = replay_mixer(mix)
            cpu[name].append(per_tick)
            equal = equal and same
    c_wall, py_wall = min(compiled_walls), min(python_walls)
    return {
        "compiled_built": dynamics.COMPILED_PHYSICS,
        "compiled_mixer_built": mixer.COMPILED_MIXER,
        "closed_loop_compiled_wall_s_best": c_wall,
        "closed_loop_compiled_realtime_factor": flight_s / c_wall,
        "closed_loop_python_wall_s_best": py_wall,
        "closed_loop_python_realtime_factor": flight_s / py_wall,
        "closed_loop_speedup": py_wall / c_wall,
        "closed_loop_compiled_cpu_s_best": min(compiled_cpus),  # thread_time of the flight (setup included)
        "closed_loop_python_cpu_s_best": min(python_cpus),
        "physics_cpu_us_per_tick_compiled": 1e6 * min(cpu["compiled"]),
        "physics_cpu_us_per_tick_python": 1e6 * min(cpu["python"]),
        "mixer_cpu_us_per_tick_compiled": 1e6 * min(cpu["mixer_compiled"]),
        "mixer_cpu_us_per_tick_python": 1e6 * min(cpu["mixer_python"]),
        "replay_ticks": len(commands),
        "replay_equal": equal,
        "loadavg": os.getloadavg(),
    }


def batch(controller: str, sizes: list[int], seconds: float) -> list[dict]:
    scenario = dataclasses.replace(flight_setup(CASE_II), duration_s=seconds)
    rows = []
    for n in sizes:
        wall = fly(controller, scenario, ops=BATCH, batch_size=n).wall_time_s
        steps = round(seconds * 1000.0)
        rows.append({"vehicles": n, "simulated_s": seconds, "wall_s": wall, "vehicle_steps_per_s": n * steps / wall})
    return rows


def memory(controller: str, vehicles: int) -> dict:
    """Peak RSS of a child process before and after flying ``vehicles`` for 0.5 s (its own ru_maxrss)."""
    code = (
        "import dataclasses, resource\n"
        "from gcs_tools.studies.closed_loop import flight_setup, fly\n"
        "from quadrotor.scenario import CASE_II\n"
        "from quadrotor.backend import BATCH\n"
        "s = dataclasses.replace(flight_setup(CASE_II), duration_s=0.5)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
        f"fly({controller!r}, s, ops=BATCH, batch_size={vehicles})\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=600).stdout
    before, after = (int(v) for v in out.split())
    return {"vehicles": vehicles, "peak_rss_mb": after / 1024.0, "before_flight_rss_mb": before / 1024.0}


def run(args: argparse.Namespace) -> int:
    if args.suite == "loop":
        return run_loop(args)
    if args.suite == "hosts":
        return hosts.run(args)
    if args.suite == "flightlog":
        from gcs_tools.bench.flight_log import run_flight_log
        return run_flight_log(args)
    if args.suite == "orbit":
        return orbit.run(args)
    if args.suite == "montecarlo":  # --vehicles is shared with the fleet's list (gcs_tools/bench/fleet.py)
        if isinstance(args.vehicles, str):
            print("bench montecarlo: --vehicles is one count")
            return 2
        args.vehicles = montecarlo_bench.DEFAULT_VEHICLES if args.vehicles is None else args.vehicles
        return montecarlo_bench.run(args)
    if args.suite == "fleet":
        from gcs_tools.bench.fleet import run_fleet

        return run_fleet(args)
    if args.suite == "edge":
        from gcs_tools.bench import edge

        return edge.run(args)
    sizes = [int(v) for v in args.batch_sizes.split(",") if v]
    started = time.perf_counter()
    result = {
        "controller": args.controller,
        "single": single_vehicle(args.controller, args.repeat),
        "physics": physics(args.controller, args.repeat),
        "batch": batch(args.controller, sizes, args.batch_seconds),
        "memory": memory(args.controller, args.memory_vehicles),
    }
    result["bench_wall_s"] = time.perf_counter() - started
    result["own_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    s = result["single"]
    print(f"core benchmark, controller {args.controller}, paper mission case (ii), physics 1 kHz / attitude 500 Hz / position 100 Hz")
    print(f"  single vehicle: {s['mission_s']:.0f} s mission in {s['wall_s_best']:.3f} s wall (best of {args.repeat}; "
          f"median {s['wall_s_median']:.3f} s) = {s['realtime_factor_best']:.1f}x real time "
          f"(median {s['realtime_factor_median']:.1f}x; target >= 50x), with the online metrics of compare")
    print(f"    closed loop alone (autopilot + vehicle, no metrics): {s['closed_loop_only_wall_s_best']:.3f} s = "
          f"{s['closed_loop_only_realtime_factor']:.1f}x real time")
    print(f"    baseline, same run: numpy backend with N = 1 takes {s['numpy_n1_wall_s_extrapolated']:.2f} s "
          f"-> the float path is {s['speedup_over_numpy_n1']:.1f}x faster")
    p = result["physics"]
    built = "" if p["compiled_built"] and p["compiled_mixer_built"] else \
        " (an extension not built, or QUADSITL_PURE_PYTHON set: that one is Python on both sides)"
    print(f"  physics step and mixer compiled against the Python reference, same run{built} "
          f"(load {p['loadavg'][0]:.2f}):")
    print(f"    closed loop alone: {p['closed_loop_compiled_wall_s_best']:.3f} s = "
          f"{p['closed_loop_compiled_realtime_factor']:.1f}x real time compiled, "
          f"{p['closed_loop_python_wall_s_best']:.3f} s = {p['closed_loop_python_realtime_factor']:.1f}x all "
          f"Python: {p['closed_loop_speedup']:.2f}x (CPU {p['closed_loop_compiled_cpu_s_best']:.3f} s against "
          f"{p['closed_loop_python_cpu_s_best']:.3f} s: {p['closed_loop_python_cpu_s_best'] / p['closed_loop_compiled_cpu_s_best']:.2f}x)")
    print(f"    replayed from the mission's record ({p['replay_ticks']} ticks), CPU per vehicle-tick: physics (2 RK4 "
          f"steps) {p['physics_cpu_us_per_tick_compiled']:.2f} us in C, {p['physics_cpu_us_per_tick_python']:.2f} us "
          f"in Python ({p['physics_cpu_us_per_tick_python'] / p['physics_cpu_us_per_tick_compiled']:.1f}x); mixer "
          f"{p['mixer_cpu_us_per_tick_compiled']:.2f} us in C, {p['mixer_cpu_us_per_tick_python']:.2f} us in Python; "
          f"{'both bit for bit the flight' if p['replay_equal'] else 'NOT the flight (a bug)'}")
    for row in result["batch"]:
        print(f"  batch N = {row['vehicles']:>6}: {row['vehicle_steps_per_s'] / 1e6:.2f} M vehicle-steps/s "
              f"({row['simulated_s']:.1f} s simulated in {row['wall_s']:.2f} s; target >= 1 M at N = 1000)")
    m = result["memory"]
    print(f"  memory: {m['vehicles']} vehicles peak RSS {m['peak_rss_mb']:.0f} MB, of which "
          f"{m['peak_rss_mb'] - m['before_flight_rss_mb']:.0f} MB for the flight (target < 1024 MB)")
    return 0


# ----- bench loop: the two processes over zenoh -----------------------------------------------

# The autopilot's side of a round trip: it answers each sample with one of the given size, as the autopilot
# answers a state (152 B) with rotors (48 B), by a blocking recv and an express put as the nodes do.
PONG = """
import json, sys, time, zenoh
from bus.session import loopback_config
port, warm_up, n, size = (int(a) for a in sys.argv[1:5])
answer = bytes(size)
with zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config([f"tcp/127.0.0.1:{port}"], [])))) as s:
    pub = s.declare_publisher("bench/pong", express=True)
    sub = s.declare_subscriber("bench/ping")
    print("READY", flush=True)
    for i in range(warm_up + n):
        if i == warm_up:
            cpu = time.process_time()
        sub.recv()
        pub.put(answer)
    print(time.process_time() - cpu, flush=True)  # this process's CPU (all threads) for the n rounds
"""

STATE_BYTES, ROTORS_BYTES = wire.STATE_SIZE, wire.ROTORS_SIZE


def zenoh_round_trip(rounds: int = 3000, same_core: bool = True) -> dict:
    """Ping-pong between this process and a child over loopback TCP with the lockstep's sizes (a state out,
    rotors back); both on core 0 when ``same_core`` (as sitl pins a lockstep pair), else where the OS puts
    them. Median and p99 wall time per round, and the CPU time of both processes per round (all threads)."""
    previous = os.sched_getaffinity(0)
    if same_core:
        os.sched_setaffinity(0, {0})  # the child inherits it
    try:
        return _round_trip(rounds)
    finally:
        os.sched_setaffinity(0, previous)


def _round_trip(rounds: int) -> dict:
    import json as _json

    import zenoh

    from bus.session import loopback_config

    port = free_port("tcp")
    warm_up = 200
    child = subprocess.Popen([sys.executable, "-c", PONG, str(port), str(warm_up), str(rounds), str(ROTORS_BYTES)],
                             stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        child.stdout.readline()
        config = zenoh.Config.from_json5(_json.dumps(loopback_config([], [f"tcp/127.0.0.1:{port}"])))
        with zenoh.open(config) as session:
            pub = session.declare_publisher("bench/ping", express=True)
            sub = session.declare_subscriber("bench/pong")
            time.sleep(0.3)
            payload = bytes(STATE_BYTES)
            times = []
            for i in range(rounds + warm_up):
                if i == warm_up:
                    cpu0 = time.process_time()
                t0 = time.perf_counter()
                pub.put(payload)
                sub.recv()
                if i >= warm_up:
                    times.append(time.perf_counter() - t0)
            own_cpu = time.process_time() - cpu0
        child_cpu = float(child.stdout.readline())
        times.sort()
        return {"rounds": rounds, "bytes_out": STATE_BYTES, "bytes_back": ROTORS_BYTES,
                "median_us": 1e6 * times[len(times) // 2], "p99_us": 1e6 * times[int(0.99 * len(times))],
                "mean_us": 1e6 * sum(times) / len(times), "cpu_us_per_round": 1e6 * (own_cpu + child_cpu) / rounds}
    finally:
        child.kill()
        child.wait()


# zenoh's runtime pools (rx, tx, net, acc, app) folded into one worker thread each side: a variant bench loop
# measures beside the default (zenoh reads ZENOH_RUNTIME when a process first opens a session).
ONE_WORKER_RUNTIME = ("(rx: (handover: app), net: (handover: app), acc: (handover: app), app: (worker_threads: 1), "
                      "tx: (worker_threads: 1))")


def lockstep_flight(controller: str, duration_s: float, pinned: bool = False,
                    environment: dict[str, str] | None = None, link: str = "local") -> dict:
    """The mission flown by the two processes in unpaced lockstep (the pair on one core when ``pinned``, else
    where the OS puts them, spinning on the local link before they block, as sitl runs them; with
    ``environment`` added to theirs, the ticks handed over ``link``: local or zenoh), against, in the same run:

    - the same work in this process (gcs_tools/bench/same_work.py: the vehicle node's and the autopilot process's
      per-vehicle code, built from the pair's own command lines, one after the other, the samples handed over as
      objects: no encode/decode, no transport), flown just before and just after the pair, the faster of the two:
      ``bus_cost_ratio_same_work_measured`` (wall time), ``bus_cost_ratio_same_work_cpu`` (CPU time);
    - the in-process runner (``fly``: the control laws alone), with the online metrics of compare, as the issue
      first measured it, and the closed loop alone: ``bus_cost_ratio`` and ``bus_cost_ratio_loop_only``;

    with both processes' per-tick phases (bus.tick_phases) and the same work's."""
    from gcs_tools.bench.same_work import same_work_flight
    from gcs_tools.sitl.launcher import Emulator, EmulatorOptions

    scenario = dataclasses.replace(flight_setup(CASE_II), duration_s=duration_s)
    in_process = fly(controller, scenario).wall_time_s
    loop_only = fly(controller, scenario, measure=False).wall_time_s
    with tempfile.TemporaryDirectory() as tmp:
        sim_stats, fcu_stats = Path(tmp) / "sim.json", Path(tmp) / "fcu.json"
        options = EmulatorOptions(lockstep=True, controller=controller, disturbance=CASE_II.name, duration_s=duration_s,
                                  zenoh_base_port=free_port("tcp"), sim_args=("--stats", str(sim_stats)),
                                  fcu_args=("--stats", str(fcu_stats), "--lockstep-link", link), log_dir=Path(tmp),
                                  scripted="paper",
                                  gcs_base_port=0, api_base_port=0, state_dir=Path(tmp), pin_lockstep_pairs=pinned)
        # Flown just before the pair and just after (each with its own state directory, not the pair's); the faster of
        # the two is the baseline: on a shared machine a slice of other sessions' load falls on one flight or another.
        same_works = [same_work_flight(options)]
        with Emulator(options, environment) as emulator:
            emulator.wait_ready(30.0)
            next(c for c in emulator.children if c.name == "sim").process.wait(600)
            emulator.stop(grace_s=20.0)  # the autopilot writes its figures on the way out
        same_works.append(same_work_flight(options))
        same_work = min(same_works, key=lambda run: run.wall_s)
        vehicle = json.loads(sim_stats.read_text())
        autopilot = json.loads(fcu_stats.read_text()) if fcu_stats.exists() else {}
    # From the autopilot's first answer (the vehicle waits at t = 0 until then) to the end.
    wall = vehicle["lockstep_wall_s"]
    ticks = round(duration_s * 500.0)
    # CPU time, less loaded than wall time on a shared machine: both processes' (every thread) against the same work's
    # process, each from its measured ticks (bus.tick_phases, every 7th, scaled to all): a measured tick carries its
    # clock reads (about 20 on the pair's two sides, 12 in the same work: 0.8 us each), so like is set against like.
    phases = [vehicle.get("lockstep_phases"), autopilot.get("lockstep_phases")]
    pair_cpu = sum(ph["process_cpu_s"] for ph in phases) if all(phases) else float("nan")
    same_work_cpu = same_work.phases["process_cpu_s"] if same_work.phases else float("nan")
    return {"mission_s": duration_s, "wall_s": wall, "realtime_factor": duration_s / wall,
            "in_process_wall_s": in_process, "in_process_realtime_factor": duration_s / in_process,
            "in_process_loop_only_wall_s": loop_only, "in_process_loop_only_realtime_factor": duration_s / loop_only,
            "same_work_wall_s": same_work.wall_s, "same_work_realtime_factor": duration_s / same_work.wall_s,
            "same_work_thread_cpu_s": same_work.thread_cpu_s, "same_work_process_cpu_s": same_work.process_cpu_s,
            "same_work_phases": same_work.phases, "same_work_walls_s": [run.wall_s for run in same_works],
            "bus_cost_ratio_same_work_measured": wall / same_work.wall_s,
            "pair_process_cpu_s": pair_cpu, "same_work_measured_process_cpu_s": same_work_cpu,
            "bus_cost_ratio_same_work_cpu": pair_cpu / same_work_cpu,
            "bus_cost_ratio": wall / in_process, "bus_cost_ratio_loop_only": wall / loop_only,
            "bus_overhead_per_tick_us": 1e6 * (wall - in_process) / ticks,
            "bus_overhead_per_tick_same_work_us": 1e6 * (wall - same_work.wall_s) / ticks,
            "vehicle_phases": vehicle.get("lockstep_phases"), "autopilot_phases": autopilot.get("lockstep_phases"),
            "vehicle_spin": vehicle.get("vehicles", {}).get("0", {}).get("local_link_spin"),
            "autopilot_spin": autopilot.get("local_link_spin"),
            "hand_over": autopilot.get("lockstep_link", "zenoh"), "local_link_ticks": autopilot.get("local_link_ticks", 0),
            "ticks": ticks}


def tick_breakdown(lockstep: dict, round_trip: dict) -> dict | None:
    """One lockstep tick [us], from the CPU time the two processes spent in it (bus.tick_phases: on one core
    they take turns, so the tick is their CPU time plus the time neither runs):

    - compute: the vehicle's physics and its node's work, the autopilot's tick and its MAVLink edge;
    - encode/decode: the two samples, each way;
    - transport: both puts, both receives and every other thread of the two processes (zenoh's own);
      against it ``round_trip``, the bare round trip of that hand-over (zenoh, or the local link) with the same
      sizes, measured in the same run;
    - wake-up: the wall time in which neither process ran (the hand-overs; under load, other processes);
    - rest: the vehicle's pacing (none unpaced).
    """
    v, a = lockstep.get("vehicle_phases"), lockstep.get("autopilot_phases")
    if not v or not a or v["ticks"] < 2 or a["ticks"] < 2:
        return None

    def per_tick(phases: dict) -> tuple[dict, float]:
        loop = {k: 1e6 * x / phases["ticks"] for k, x in phases["thread_cpu_s"].items()}
        return loop, 1e6 * phases["process_cpu_s"] / (phases["ticks"] - 1) - sum(loop.values())

    vl, v_other = per_tick(v)
    al, a_other = per_tick(a)
    tick = 1e6 * v["wall_s"] / (v["ticks"] - 1)
    out = {
        "tick_us": tick,
        "compute_vehicle_physics_us": vl["physics"],
        "compute_vehicle_node_us": vl["node"] + vl.get("before_command", 0.0),
        "compute_autopilot_us": al["autopilot"], "compute_edge_us": al["edge_in"] + al["edge_out"],
        "encode_decode_us": vl["encode"] + vl["decode"] + al["decode"] + al["encode"],
        # The tick's critical path runs through each side's chain from the sample's arrival to its answer's put; what
        # each does after its put runs beside the other's chain (the vehicle's before_command, the autopilot's
        # report: edge_out). Loop-thread CPU per tick, a lower bound of that path (the hand-overs come on top).
        "vehicle_chain_us": vl["decode"] + vl["node"] + vl["physics"] + vl["encode"] + vl["put"],
        "vehicle_beside_us": vl.get("before_command", 0.0),
        "autopilot_chain_us": al["decode"] + al["edge_in"] + al["autopilot"] + al["encode"] + al["put"],
        "autopilot_beside_us": al["edge_out"],
        "transport_puts_us": vl["put"] + al["put"], "transport_receives_and_threads_us": vl["exchange"] + v_other + a_other,
        "rest_us": vl["pace"],
        "round_trip_us": round_trip["mean_us"], "round_trip_cpu_us": round_trip["cpu_us_per_round"],
    }
    out["compute_us"] = sum(out[k] for k in ("compute_vehicle_physics_us", "compute_vehicle_node_us",
                                             "compute_autopilot_us", "compute_edge_us"))
    out["transport_us"] = out["transport_puts_us"] + out["transport_receives_and_threads_us"]
    out["wake_up_us"] = tick - out["compute_us"] - out["encode_decode_us"] - out["transport_us"] - out["rest_us"]
    # The same work without the bus, derived from the pair's own phases (a measured tick over its compute phases);
    # the measured one is lockstep["bus_cost_ratio_same_work_measured"] (the same work flown in one process).
    out["bus_cost_ratio_same_work"] = tick / out["compute_us"] if out["compute_us"] > 0 else float("nan")
    out["same_work"] = same_work_tick(lockstep)
    return out


def same_work_tick(lockstep: dict) -> dict | None:
    """The same work in one process (gcs_tools/bench/same_work.py), per tick [us]: the whole flight's wall time
    over its ticks, and a measured tick's loop-thread CPU split as :func:`tick_breakdown` splits the pair's."""
    phases = lockstep.get("same_work_phases")
    if not phases or phases["ticks"] < 2:
        return None
    per = {k: 1e6 * x / phases["ticks"] for k, x in phases["thread_cpu_s"].items()}
    out = {"tick_wall_us": 1e6 * lockstep["same_work_wall_s"] / lockstep["ticks"],
           "measured_tick_us": 1e6 * phases["wall_s"] / (phases["ticks"] - 1),
           "compute_vehicle_physics_us": per["physics"],
           "compute_vehicle_node_us": per["node"] + per.get("before_command", 0.0),
           "compute_autopilot_us": per["autopilot"], "compute_edge_us": per["edge_in"] + per["edge_out"],
           "hand_over_us": per["accept"] + per["take"] + per["encode"]}
    out["compute_us"] = sum(out[k] for k in ("compute_vehicle_physics_us", "compute_vehicle_node_us",
                                             "compute_autopilot_us", "compute_edge_us"))
    return out


def realtime_flight(controller: str, seconds: float, rerun: bool = False) -> dict:
    """Both processes in real time for ``seconds``: the autopilot's period error and lateness; with
    ``rerun`` the autopilot also records its telemetry (``--rerun save:...``), and the recording's size
    and the recorder's flush cost (from its log line) come back too."""
    from gcs_tools.sitl.launcher import Emulator, EmulatorOptions

    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "fcu.json"
        rrd = Path(tmp) / "bench.rrd"
        options = EmulatorOptions(controller=controller, zenoh_base_port=free_port("tcp"), duration_s=seconds,
                                  fcu_args=("--stats", str(stats)), log_dir=Path(tmp), scripted="paper",
                                  gcs_base_port=0, api_base_port=0, state_dir=Path(tmp),
                                  rerun=f"save:{rrd}" if rerun else None)
        with Emulator(options) as emulator:
            emulator.wait_ready(30.0)
            next(c for c in emulator.children if c.name == "sim").process.wait(seconds + 60)
            emulator.stop(grace_s=20.0)  # the autopilot writes its figures after its recorder has closed
        result = json.loads(stats.read_text()).get("realtime", {})
        if rerun and result:
            result["rrd_bytes"] = rrd.stat().st_size if rrd.exists() else 0
            result["rrd_bytes_per_flight_s"] = result["rrd_bytes"] / seconds
            lines = (Path(tmp) / "fcu-0.log").read_text().splitlines()
            result["recorder"] = [ln.split(" INFO ", 1)[-1] for ln in lines if " INFO rerun " in ln]
        return result


def bare_scheduler(seconds: float) -> dict:
    """Baseline: the same deadline scheduler at 500 Hz doing nothing, in this process: what the
    machine itself allows (sleep overshoot, the hypervisor's own stalls)."""
    from bus.timing import DeadlineScheduler

    scheduler = DeadlineScheduler(0.002)
    for _ in range(round(seconds * 500)):
        scheduler.wait()
    return dataclasses.asdict(scheduler.report())


def run_loop(args: argparse.Namespace) -> int:
    result = {"controller": args.controller, "loadavg_before": os.getloadavg()}
    result["lockstep"] = lockstep_flight(args.controller, PAPER_MISSION.duration_s)
    # This VM's own speed moves by half from one flight to the next: the main line's figures are flown again
    # and each is printed with its own baseline, and the median of them (the first split above).
    more = [lockstep_flight(args.controller, PAPER_MISSION.duration_s) for _ in range(max(args.lockstep_runs, 1) - 1)]
    result["lockstep_runs"] = [{k: run[k] for k in ("realtime_factor", "same_work_realtime_factor",
                                                    "bus_cost_ratio_same_work_measured", "bus_cost_ratio")}
                               for run in (result["lockstep"], *more)]
    result["lockstep_runs_loadavg"] = os.getloadavg()
    result["zenoh_round_trip_same_core"] = zenoh_round_trip(same_core=True)
    result["zenoh_round_trip_any_core"] = zenoh_round_trip(same_core=False)
    from gcs_tools.bench.handover import measure

    result["local_link_round_trip_same_core"] = measure(("local_link",), 3000, pinned=True)["local_link"]
    result["local_link_round_trip_any_core"] = measure(("local_link",), 3000, pinned=False)["local_link"]
    with mock.patch.dict(os.environ, {RING_ENV: "0"}):  # this process's server and its child client alike
        result["local_link_socket_round_trip_any_core"] = measure(("local_link",), 3000, pinned=False)["local_link"]
    result["lockstep_tick"] = tick_breakdown(result["lockstep"], result["local_link_round_trip_any_core"])
    result["lockstep_variants"] = {}
    for name, kwargs, round_trip in (
            (f"the local link's messages on its socket ({RING_ENV}=0: spinning, no shared-memory rings)",
             {"environment": {RING_ENV: "0"}}, result["local_link_socket_round_trip_any_core"]),
            ("the pair pinned to one core (no spin: they take turns, a wake-up per hand-over)", {"pinned": True},
             result["local_link_round_trip_same_core"]),
            ("the hand-over over zenoh (--lockstep-link zenoh), as before the local link", {"link": "zenoh"},
             result["zenoh_round_trip_any_core"]),
            (f"ZENOH_RUNTIME={ONE_WORKER_RUNTIME}", {"environment": {"ZENOH_RUNTIME": ONE_WORKER_RUNTIME}},
             result["zenoh_round_trip_same_core"])):
        flight = lockstep_flight(args.controller, PAPER_MISSION.duration_s, **kwargs)
        result["lockstep_variants"][name] = {"lockstep": flight, "tick": tick_breakdown(flight, round_trip)}
    result["loadavg_after_lockstep"] = os.getloadavg()
    if not args.lockstep_only:
        result["realtime"] = realtime_flight(args.controller, args.realtime_seconds)
        result["realtime_rerun"] = realtime_flight(args.controller, args.realtime_seconds, rerun=True)
        result["realtime_baseline_idle_loop"] = bare_scheduler(min(args.realtime_seconds, 20.0))
        result["loadavg_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    ls, rt = result["lockstep"], result.get("realtime")
    rtt, rtt_any = result["zenoh_round_trip_same_core"], result["zenoh_round_trip_any_core"]
    load = " ".join(f"{x:.2f}" for x in result["loadavg_before"])
    print(f"loop benchmark, controller {args.controller}: vehicle and autopilot processes over zenoh (loopback TCP); "
          f"loadavg {load} (2 cores: figures under load are loaded figures)")
    spin = ls.get("vehicle_spin") or {}
    print(f"  lockstep, unpaced, as sitl runs a pair (unpinned; a read spins up to {spin.get('spin_max_us', 0):.0f} us "
          f"before it blocks, the vehicle's reads answered while spinning: {spin.get('spun_reads', 0)}, spins missed: "
          f"{spin.get('spin_misses', 0)}): {ls['mission_s']:.0f} s mission in {ls['wall_s']:.2f} s = "
          f"{ls['realtime_factor']:.1f}x real time (target >= 20x; PX4 SITL documents 6-10x); hand-over: "
          f"{ls['hand_over']} ({ls['local_link_ticks']} of {ls['ticks']} ticks on the local link, "
          f"{'in its shared-memory rings' if spin.get('ring_connections') else 'on its socket'})")
    print(f"    the same work in one process, same run (the vehicle node's and the autopilot process's per-vehicle "
          f"code, built from the pair's command lines, the samples handed over as objects: "
          f"gcs_tools/bench/same_work.py): {ls['same_work_wall_s']:.2f} s = {ls['same_work_realtime_factor']:.1f}x "
          f"real time (CPU {ls['same_work_thread_cpu_s']:.2f} s loop thread, {ls['same_work_process_cpu_s']:.2f} s "
          f"process), the faster of two flown just before and after the pair ("
          f"{' s, '.join(f'{w:.2f}' for w in ls['same_work_walls_s'])} s)")
    print(f"    the bus costs {ls['bus_cost_ratio_same_work_measured']:.2f}x the same work in one process (measured, "
          f"target <= 1.5x, goal 1.25x): {ls['bus_overhead_per_tick_same_work_us']:.0f} us more per tick; in CPU "
          f"time {ls['bus_cost_ratio_same_work_cpu']:.2f}x (the pair's two processes {ls['pair_process_cpu_s']:.2f} s "
          f"against {ls['same_work_measured_process_cpu_s']:.2f} s, each from its measured ticks; the pair's spins on "
          f"the local link included)")
    print(f"    in-process runner, same run (fly(): the control laws alone, no supervisor, navigator, MAVLink edge, "
          f"vehicle node or flight log): {ls['in_process_wall_s']:.2f} s = {ls['in_process_realtime_factor']:.1f}x "
          f"with compare's metrics, {ls['in_process_loop_only_wall_s']:.2f} s = "
          f"{ls['in_process_loop_only_realtime_factor']:.1f}x the closed loop alone; the bus and the processes' own "
          f"work cost {ls['bus_cost_ratio']:.2f}x the in-process runner's flight, "
          f"{ls['bus_cost_ratio_loop_only']:.2f}x its closed loop alone")
    runs = result["lockstep_runs"]
    if len(runs) > 1:
        def column(key: str, unit: str = "x") -> str:
            values = [r[key] for r in runs]
            return f"{', '.join(f'{v:.2f}' if unit == 'x ratio' else f'{v:.1f}' for v in values)} (median " \
                   f"{statistics.median(values):{'.2f' if unit == 'x ratio' else '.1f'}}x)"
        print(f"    {len(runs)} flights of the pair, this one first, each with the same work beside it (load after "
              f"{result['lockstep_runs_loadavg'][0]:.2f}): x real time {column('realtime_factor')}; the same work "
              f"{column('same_work_realtime_factor')}; the bus against it {column('bus_cost_ratio_same_work_measured', 'x ratio')}"
              f"; against the in-process runner {column('bus_cost_ratio', 'x ratio')}")
    b = result["lockstep_tick"]
    if b is not None:
        print(f"    per measured tick (every {ls['vehicle_phases'].get('every', 1)}th, its clock reads included: "
              f"bus.tick_phases) {b['tick_us']:.0f} us: compute {b['compute_us']:.0f} (vehicle physics "
              f"{b['compute_vehicle_physics_us']:.0f}, vehicle node {b['compute_vehicle_node_us']:.0f}, autopilot "
              f"{b['compute_autopilot_us']:.0f}, MAVLink edge {b['compute_edge_us']:.0f}), encode/decode "
              f"{b['encode_decode_us']:.0f}, transport {b['transport_us']:.0f} (puts {b['transport_puts_us']:.0f}, "
              f"receives and the transport's threads {b['transport_receives_and_threads_us']:.0f}; the bare round trip "
              f"of that hand-over {b['round_trip_us']:.0f} wall, {b['round_trip_cpu_us']:.0f} CPU), wake-up "
              f"{b['wake_up_us']:.0f}, rest {b['rest_us']:.0f} (CPU time of the loop threads and processes; on two "
              f"cores they overlap: a negative wake-up is that overlap, the receives include the spins)")
        print(f"    derived from the pair's own phases (a measured tick over its compute phases, not flown): "
              f"{b['bus_cost_ratio_same_work']:.2f}x")
        print(f"    the tick's critical path, loop-thread CPU: the vehicle's chain {b['vehicle_chain_us']:.0f} us (decode, "
              f"node, physics, encode, put) and the autopilot's {b['autopilot_chain_us']:.0f} (decode, edge_in, autopilot, "
              f"encode, put), the hand-overs between them; beside the other's chain: the vehicle's work before its "
              f"command {b['vehicle_beside_us']:.0f}, the autopilot's report {b['autopilot_beside_us']:.0f} (edge_out)")
        w = b["same_work"]
        if w is not None:
            print(f"    the same work in one process per tick: {w['tick_wall_us']:.0f} us wall over the flight, a "
                  f"measured tick {w['measured_tick_us']:.0f} us: compute {w['compute_us']:.0f} (vehicle physics "
                  f"{w['compute_vehicle_physics_us']:.0f}, vehicle node {w['compute_vehicle_node_us']:.0f}, autopilot "
                  f"{w['compute_autopilot_us']:.0f}, MAVLink edge {w['compute_edge_us']:.0f}), the objects handed "
                  f"over {w['hand_over_us']:.0f}")
    print(f"    zenoh round trip ({rtt['bytes_out']} B out, {rtt['bytes_back']} B back, two processes): median "
          f"{rtt['median_us']:.0f} us, p99 {rtt['p99_us']:.0f} us, CPU {rtt['cpu_us_per_round']:.0f} us per round on "
          f"one core; unpinned median {rtt_any['median_us']:.0f} us, p99 "
          f"{rtt_any['p99_us']:.0f} us")
    for where, ll in (("one core", result["local_link_round_trip_same_core"]),
                      ("two cores, spinning, in its rings", result["local_link_round_trip_any_core"]),
                      ("two cores, spinning, on its socket", result["local_link_socket_round_trip_any_core"])):
        print(f"    local link round trip (bus.local_link, same sizes, {where}): median {ll['median_us']:.0f} us, p99 "
              f"{ll['p99_us']:.0f} us, CPU {ll['cpu_us_per_round']:.0f} us per round")
    for name, variant in result["lockstep_variants"].items():
        v, t = variant["lockstep"], variant["tick"]
        figures = (f"; per tick {t['tick_us']:.0f} us: compute {t['compute_us']:.0f}, encode/decode "
                   f"{t['encode_decode_us']:.0f}, transport {t['transport_us']:.0f}, wake-up {t['wake_up_us']:.0f}"
                   if t is not None else "")
        print(f"    variant, {name}: {v['realtime_factor']:.1f}x real time, the bus "
              f"{v['bus_cost_ratio_same_work_measured']:.2f}x the same work in one process of its run "
              f"({v['bus_cost_ratio']:.2f}x the in-process runner's flight), hand-over {v['hand_over']}{figures}")
    print(f"    loadavg after the lockstep figures: {' '.join(f'{x:.2f}' for x in result['loadavg_after_lockstep'])}")
    if rt:
        print(f"  real time, {args.realtime_seconds:g} s at 500 Hz (autopilot loop): period error p50 "
              f"{rt['period_error_p50_ms']:.3f} ms, p99 {rt['period_error_p99_ms']:.3f} ms (target < 0.5), max "
              f"{rt['period_error_max_ms']:.3f} ms; latest start {rt['late_max_ms']:.3f} ms (target < 2); "
              f"{rt['overruns']} overruns in {rt['ticks']} ticks")
        on = result["realtime_rerun"]
        if on:
            print(f"    with Rerun logging on (--rerun save:...), same run: p50 {on['period_error_p50_ms']:.3f} ms, "
                  f"p99 {on['period_error_p99_ms']:.3f} ms, max {on['period_error_max_ms']:.3f} ms; latest start "
                  f"{on['late_max_ms']:.3f} ms; {on['overruns']} overruns in {on['ticks']} ticks")
            print(f"      recording {on['rrd_bytes'] / 1024:.0f} KiB = {on['rrd_bytes_per_flight_s'] / 1024:.1f} KiB per "
                  f"flight second")
            for line in on["recorder"]:
                print(f"      {line}")
        base = result["realtime_baseline_idle_loop"]
        print(f"    baseline, same run: the scheduler alone, doing nothing: p99 {base['period_error_p99_ms']:.3f} ms, "
              f"max {base['period_error_max_ms']:.3f} ms, latest start {base['late_max_ms']:.3f} ms, "
              f"{base['overruns']} overruns in {base['ticks']} ticks")
        print(f"    loadavg at the end: {' '.join(f'{x:.2f}' for x in result['loadavg_after'])}")
    return 0
