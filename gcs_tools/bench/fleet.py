"""``python -m gcs_tools bench fleet``: many vehicles on one machine, printed, never asserted.

- real time, per N: N vehicles fly the paper's reference (``--fly paper``, from vehicle time 0, each
  with its MAVLink telemetry streaming to a port of its own) for ``--duration`` wall seconds,
  ``vehicles_per_process`` to a vehicle process and an autopilot process. Per N: the worst loop's
  (every vehicle and autopilot process's deadline scheduler) p99 period error, its latest start,
  the overruns in % of the ticks, the stale-state failsafes (an autopilot stopped commanding) and
  the lost-command stops (a vehicle's rotor watchdog), and the CPU time all processes spent per
  vehicle-tick. N holds when p99 < 1 ms, no tick started more than 5 ms late and no failsafe acted.
- lockstep, per N: N vehicles in one vehicle process and one autopilot process, unpaced, the
  mission's first ``--lockstep-seconds``; vehicle-seconds per wall second, against the same flights
  in-process one after the other in the same run.

Every figure comes with ``os.getloadavg()``: on a machine shared with other work they are loaded figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import tempfile
import time
from pathlib import Path

from gcs_tools.sitl.launcher import DEFAULT_VEHICLES_PER_PROCESS, Emulator, EmulatorOptions, free_port
from gcs_tools.studies.closed_loop import flight_setup, fly
from quadrotor.scenario import CASE_I

P99_BOUND_MS = 1.0  # issue 15: each loop's p99 period error under 1 ms
LATE_BOUND_MS = 5.0  # and no tick later than 5 ms
READY_TIMEOUT_S = 60.0


DEFAULT_SIZES = "1,4,8,16,32"


def vehicle_counts(text: str) -> int | str:
    """``--vehicles``, shared with ``bench montecarlo``: one count (an int) or a comma-separated list (kept as text,
    for the fleet)."""
    try:
        return int(text) if "," not in text else ",".join(str(int(v)) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--vehicles wants a count or comma-separated counts, got {text!r}") from None


def add_fleet_arguments(parser: argparse.ArgumentParser) -> None:
    shared = parser._option_string_actions.get("--vehicles")  # bench montecarlo's (one count): the same option
    if shared is None:
        parser.add_argument("--vehicles", type=vehicle_counts, default=None,
                            help=f"fleet: comma-separated N flown in real time (default {DEFAULT_SIZES})")
    else:
        shared.type, shared.default = vehicle_counts, None
        shared.help += f"; fleet: comma-separated N flown in real time (default {DEFAULT_SIZES})"
    parser.add_argument("--duration", type=float, default=60.0, help="fleet: wall seconds of each real-time run")
    parser.add_argument("--vehicles-per-process", type=int, default=None,
                        help=f"fleet: vehicles per process pair (default {DEFAULT_VEHICLES_PER_PROCESS})")
    parser.add_argument("--lockstep-vehicles", default="1,4,16", help="fleet: comma-separated N flown in lockstep")
    parser.add_argument("--lockstep-seconds", type=float, default=10.0, help="fleet: vehicle seconds per lockstep run")


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (all its threads) so far, from /proc; 0 once it has gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def realtime_fleet(vehicles: int, seconds: float, per_process: int | None, controller: str = "hybrid") -> dict:
    """N vehicles in real time for ``seconds`` of wall time; the figures of every process's loop."""
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        options = EmulatorOptions(vehicles=vehicles, vehicles_per_process=per_process, controller=controller,
                                  scripted="paper", zenoh_base_port=free_port("tcp", vehicles), gcs_base_port=0,
                                  api_base_port=free_port("udp", vehicles), state_dir=directory / "state",
                                  log_dir=directory / "logs",
                                  sim_args=("--stats", str(directory / "sim-{instance}.json")),
                                  fcu_args=("--stats", str(directory / "fcu-{instance}.json")))
        emulator = Emulator(options)
        children_cpu = _children_cpu_s()
        try:
            emulator.start()
            emulator.wait_ready(READY_TIMEOUT_S)
            pids = [c.process.pid for c in emulator.children]
            cpu_before, wall_before = sum(_cpu_seconds(p) for p in pids), time.monotonic()
            time.sleep(seconds)
            cpu = sum(_cpu_seconds(p) for p in pids) - cpu_before
            wall = time.monotonic() - wall_before
            ended = datetime.datetime.now()
            load = os.getloadavg()
        finally:
            emulator.stop(grace_s=10.0)  # SIGTERM: each process writes its figures on the way out
        children_cpu = _children_cpu_s() - children_cpu
        loops = []
        vehicle_ticks = 0  # ticks the vehicle processes stepped, times their vehicles (a starved loop skips some)
        for path in sorted(directory.glob("*.json")):
            stats = json.loads(path.read_text())
            if "realtime" in stats:
                loops.append({"process": path.stem, **stats["realtime"]})
            if path.stem.startswith("sim-"):
                vehicle_ticks += stats["ticks"] * len(stats["vehicles"])
        # Failsafes from the log lines up to the end of the run: the stop itself (one process gone before the
        # other) would trip them too.
        state_losses = _log_lines(directory / "logs", "fcu-*.log", ": not commanding", ended)
        command_losses = _log_lines(directory / "logs", "sim-*.log", "rotors stopped", ended)
    expected = 2 * len(options.groups())
    worst_p99 = max((lp["period_error_p99_ms"] for lp in loops), default=float("nan"))
    latest = max((lp["late_max_ms"] for lp in loops), default=float("nan"))
    overruns = max((100.0 * lp["overruns"] / max(lp["ticks"], 1) for lp in loops), default=float("nan"))
    holds = (len(loops) == expected and worst_p99 < P99_BOUND_MS and latest <= LATE_BOUND_MS
             and state_losses == 0 and command_losses == 0)
    return {"vehicles": vehicles, "processes": len(emulator.children), "loops_reported": len(loops),
            "worst_p99_ms": worst_p99, "latest_start_ms": latest, "worst_overruns_percent": overruns,
            "stale_state_failsafes": state_losses, "lost_command_stops": command_losses,
            "cpu_us_per_vehicle_tick": 1e6 * cpu / (vehicles * wall * 500.0), "cpu_cores_used": cpu / wall,
            "cpu_us_per_stepped_vehicle_tick": 1e6 * children_cpu / max(vehicle_ticks, 1),
            "holds": holds, "loadavg": load, "loops": loops}


def _log_lines(log_dir: Path, pattern: str, text: str, until: datetime.datetime) -> int:
    """Log lines (bus.process.setup_logging's format) containing ``text`` written before ``until``."""
    count = 0
    for path in log_dir.glob(pattern):
        for line in path.read_text(errors="replace").splitlines():
            if text in line:
                try:
                    stamp = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
                except ValueError:
                    continue
                count += stamp <= until
    return count


def lockstep_fleet(vehicles: int, seconds: float, controller: str = "hybrid", pinned: bool = True) -> dict:
    """N vehicles in one vehicle process and one autopilot process, unpaced lockstep, on one clock; the two
    processes on one core (``pinned``, as sitl puts a lockstep pair of one vehicle) or wherever the OS puts them
    (as sitl leaves a pair of several)."""
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        options = EmulatorOptions(vehicles=vehicles, vehicles_per_process=vehicles, lockstep=True,
                                  pin_lockstep_pairs=pinned, controller=controller,
                                  sim_args=("--stats", str(directory / "sim-{instance}.json"),
                                            *(("--cpu", "0") if pinned and vehicles > 1 else ())),
                                  fcu_args=("--cpu", "0") if pinned and vehicles > 1 else (), scripted="paper", duration_s=seconds,
                                  zenoh_base_port=free_port("tcp", vehicles), gcs_base_port=0, api_base_port=0,
                                  state_dir=directory / "state", log_dir=directory / "logs")
        children_cpu = _children_cpu_s()
        with Emulator(options) as emulator:
            emulator.wait_ready(READY_TIMEOUT_S)
            for c in emulator.children:
                if c.name == "sim":
                    c.process.wait(60.0 + 10.0 * vehicles * seconds)
        children_cpu = _children_cpu_s() - children_cpu  # both processes, start-up included, once reaped
        stats = json.loads(next(directory.glob("sim-*.json")).read_text())
    wall = stats["lockstep_wall_s"]  # from every autopilot's first answer to the last tick
    in_process = fly(controller, dataclasses.replace(flight_setup(CASE_I), duration_s=seconds),
                     measure=False).wall_time_s * vehicles
    return {"vehicles": vehicles, "pinned": pinned, "vehicle_s": vehicles * seconds, "wall_s": wall,
            "vehicle_s_per_wall_s": vehicles * seconds / wall,
            "in_process_vehicle_s_per_wall_s": vehicles * seconds / in_process,
            "cpu_us_per_vehicle_tick": 1e6 * children_cpu / (vehicles * stats["ticks"]), "loadavg": os.getloadavg()}


def _children_cpu_s() -> float:
    """User + system CPU time of this process's children that have ended (resource.RUSAGE_CHILDREN)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def cost_breakdown(controller: str = "hybrid", ticks: int = 5000) -> dict:
    """CPU time per vehicle-tick of each piece, in this process (time.process_time: every thread): the vehicle's
    step (float backend; and the numpy batch for N vehicles), the autopilot's tick, the MAVLink edge's input and
    output (telemetry at its default rates, sent to a socket), the wire encoding, and a state sample through
    zenoh over loopback TCP (put and blocking receive, both sessions here). The paper's reference is flown."""
    import socket

    import numpy as np
    import zenoh

    from bus import wire
    from bus.session import loopback_config
    from fcu.core.autopilot import Autopilot
    from fcu.core.parameters import ParameterTable
    from fcu.core.tick import TickInput
    from fcu.core.trajectory import TimeAllocation, paper_trajectory
    from fcu.mavlink.edge import MavlinkEdge
    from fcu.mavlink.link import Endpoint, UdpLinks
    from quadrotor.backend import BATCH
    from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame
    from quadrotor.params import load_vehicle
    from quadrotor.rates import LoopRates
    from quadrotor.scenario import CASE_II, PAPER_MISSION
    from quadrotor.state import VehicleState, at_rest
    from sim.dynamics import QuadrotorModel

    vehicle = load_vehicle()
    rates = LoopRates(physics_hz=500.0, attitude_hz=500.0, position_hz=100.0)
    autopilot = Autopilot(vehicle, ParameterTable.with_gains(None, controller), rates)
    autopilot.fly_scripted(paper_trajectory(TimeAllocation.SNAP_OPTIMAL))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    links = UdpLinks([Endpoint("udpout", sink.getsockname()[1])], 1)
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        edge = MavlinkEdge(links, autopilot, LocalFrame(DEFAULT_ORIGIN), state_dir=Path(tmp))
        model = QuadrotorModel(vehicle, CASE_II.disturbance, CASE_II.uncertainty)
        state = model.initial_state(at_rest(PAPER_MISSION.start_position_m))
        spent = dict.fromkeys(("edge_input", "autopilot_tick", "edge_output", "dynamics_step", "wire"), 0.0)
        clock = time.process_time
        for k in range(ticks):
            t = k * rates.attitude_dt_s
            c0 = clock()
            gcs = edge.handle_input(t, time.monotonic())
            c1 = clock()
            result = autopilot.tick(TickInput(state.vehicle, t, bool(state.on_ground), True, gcs.requests,
                                              gcs.gcs_link_lost))
            c2 = clock()
            edge.handle_output(time.monotonic(), result, 0.1)
            c3 = clock()
            state = model.advance(state, result.rotor_speed_rad_s, t, 2, 0.001)
            c4 = clock()
            wire.decode_rotors(wire.encode_rotors(k, t, result.rotor_speed_rad_s))
            wire.decode_state(wire.encode_state(k, t, state.vehicle, state.rotor_speed_rad_s, False, False))
            c5 = clock()
            for name, dt in zip(spent, (c1 - c0, c2 - c1, c3 - c2, c4 - c3, c5 - c4), strict=True):
                spent[name] += dt
            try:
                while True:
                    sink.recv(65535)
            except BlockingIOError:
                pass
        out.update({f"{name}_us": 1e6 * v / ticks for name, v in spent.items()})
    links.close()
    sink.close()
    port = free_port("tcp")
    payload = bytes(152)
    with zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config([f"tcp/127.0.0.1:{port}"], [])))) as a, \
            zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config([], [f"tcp/127.0.0.1:{port}"])))) as b:
        subscriber = b.declare_subscriber("bench/state", zenoh.handlers.FifoChannel(16))
        publisher = a.declare_publisher("bench/state", express=True)
        time.sleep(0.5)
        for _ in range(200):
            publisher.put(payload)
            subscriber.recv()
        c0 = clock()
        for _ in range(ticks):
            publisher.put(payload)
            subscriber.recv()
        out["zenoh_sample_us"] = 1e6 * (clock() - c0) / ticks
    for n in (8, 32):
        batch_model = QuadrotorModel(vehicle, CASE_II.disturbance, CASE_II.uncertainty, BATCH)
        start = at_rest(PAPER_MISSION.start_position_m)
        start = VehicleState(*(type(part)(*(np.full(n, float(v)) for v in part)) for part in start))
        batch_state = batch_model.initial_state(start)
        command = tuple(np.full(n, 900.0) for _ in range(4))
        with np.errstate(all="ignore"):
            c0 = clock()
            for k in range(500):
                batch_state = batch_model.advance(batch_state, command, k * 0.002, 2, 0.001)
        out[f"numpy_step_n{n}_us"] = 1e6 * (clock() - c0) / 500
    return out


def _sizes(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def run_fleet(args: argparse.Namespace) -> int:
    args.vehicles = DEFAULT_SIZES if args.vehicles is None else str(args.vehicles)
    if not all(n >= 1 for n in _sizes(args.vehicles) + _sizes(args.lockstep_vehicles)):
        print("bench fleet: --vehicles and --lockstep-vehicles must be counts >= 1")
        return 2
    per = args.vehicles_per_process
    result = {"realtime": [], "lockstep": []}
    print(f"fleet benchmark, controller {args.controller}: the paper's reference flown by N vehicles at once, "
          f"{per or DEFAULT_VEHICLES_PER_PROCESS} vehicles per process pair, {os.cpu_count()} cores; "
          f"load average at start {_load()}", flush=True)
    print(f"  real time, {args.duration:g} s each (holds: every loop's p99 period error < {P99_BOUND_MS:g} ms, no "
          f"start later than {LATE_BOUND_MS:g} ms, no failsafe)", flush=True)
    cost = cost_breakdown(args.controller)
    result["cost_per_vehicle_tick"] = cost
    print(f"  CPU per vehicle-tick in-process (the work itself): dynamics step {cost['dynamics_step_us']:.0f} us "
          f"(numpy batch, all at once: {cost['numpy_step_n8_us']:.0f} us for N = 8, {cost['numpy_step_n32_us']:.0f} "
          f"us for N = 32), autopilot tick {cost['autopilot_tick_us']:.0f} us, MAVLink input "
          f"{cost['edge_input_us']:.0f} us and output {cost['edge_output_us']:.0f} us (telemetry at the default "
          f"rates), wire encode+decode {cost['wire_us']:.0f} us, a sample through zenoh (both ends) "
          f"{cost['zenoh_sample_us']:.0f} us; load {_load()}", flush=True)
    largest = 0
    for n in _sizes(args.vehicles):
        row = realtime_fleet(n, args.duration, per, args.controller)
        result["realtime"].append(row)
        if row["holds"] and n > largest:
            largest = n
        print(f"    N = {n:>3} ({row['processes']} processes): worst loop p99 {row['worst_p99_ms']:.3f} ms, latest "
              f"start {row['latest_start_ms']:.1f} ms, overruns {row['worst_overruns_percent']:.2f} %, stale-state "
              f"failsafes {row['stale_state_failsafes']}, lost-command stops {row['lost_command_stops']}; CPU "
              f"{row['cpu_us_per_vehicle_tick']:.0f} us per vehicle-tick ({row['cpu_cores_used']:.2f} cores; "
              f"{row['cpu_us_per_stepped_vehicle_tick']:.0f} us per vehicle-tick stepped, start-up included): "
              f"{'holds' if row['holds'] else 'does not hold'}; load {_load(row['loadavg'])}", flush=True)
    print(f"    largest N that holds: {largest if largest else 'none'}")
    print(f"  lockstep, unpaced, N vehicles in one vehicle process and one autopilot process, "
          f"{args.lockstep_seconds:g} s of the mission each", flush=True)
    for n in _sizes(args.lockstep_vehicles):
        for pinned in (True, False):
            row = lockstep_fleet(n, args.lockstep_seconds, args.controller, pinned)
            result["lockstep"].append(row)
            where = "the pair on one core" if pinned else "unpinned"
            print(f"    N = {n:>3}, {where}: {row['vehicle_s_per_wall_s']:.1f} vehicle-s per wall s "
                  f"({row['vehicle_s']:g} vehicle-s in {row['wall_s']:.2f} s; CPU {row['cpu_us_per_vehicle_tick']:.0f} us "
                  f"per vehicle-tick, start-up included); in-process, one after the other, same "
                  f"run: {row['in_process_vehicle_s_per_wall_s']:.1f}; load {_load(row['loadavg'])}", flush=True)
    result["largest_realtime_n"] = largest
    if args.json:
        print(json.dumps(result, indent=2))
    return 0


def _load(load: tuple[float, float, float] | None = None) -> str:
    one, five, fifteen = load or os.getloadavg()
    return f"{one:.1f} / {five:.1f} / {fifteen:.1f}"
