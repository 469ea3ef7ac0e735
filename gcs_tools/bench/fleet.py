"""``python -m gcs_tools bench fleet``: many vehicles on one machine, printed, never asserted.

- real time, per N: N vehicles fly the paper's reference (``--fly paper``, from vehicle time 0, each
  with its MAVLink telemetry streaming to a port of its own) for ``--duration`` wall seconds,
  ``vehicles_per_process`` to a vehicle process and an autopilot process. Per N: the worst loop's
  (every vehicle and autopilot process's deadline scheduler) p99 period error, its latest start,
  the overruns in % of the ticks, the stale-state failsafes (an autopilot stopped commanding) and
  the lost-command stops (a vehicle's rotor watchdog), and the CPU time all processes spent per
  vehicle-tick. N holds when p99 < 1 ms, no tick started more than 5 ms late and no failsafe acted.
  The loops' figures are those of the measured seconds, the window (each process marks it on a signal ``SETTLE_S``
  after every process is ready, and again at its end: bus.timing.mark_window); the start-up before it (the processes starting,
  the vehicles' first ticks) is printed on a line of its own, not judged, and the whole life's beside it. The
  failsafes are counted from the start to the window's end (the start-up's share printed with it).
  Beside them, in the same run: a baseline (``python -m bus.timing``, a bare loop of the same period,
  scheduled as the loops are, that only waits), the machine's steal time and context switches
  (/proc/stat), and the loop threads' run-queue wait (ready, not running) and involuntary switches
  (/proc/PID/task): whether a late start is the machine's or ours. ``--sched both`` flies each N with
  the loops SCHED_FIFO and at normal priority (bus.process.realtime_scheduling), interleaved.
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
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bus.process import MARK_WINDOW_SIGNAL, RT_PRIORITY_ENV, thread_figures
from gcs_tools.sitl.launcher import DEFAULT_VEHICLES_PER_PROCESS, Emulator, EmulatorOptions, free_port
from gcs_tools.studies.closed_loop import flight_setup, fly
from quadrotor.rates import LoopRates
from quadrotor.scenario import CASE_I

P99_BOUND_MS = 1.0  # issue 15: each loop's p99 period error under 1 ms
LATE_BOUND_MS = 5.0  # and no tick later than 5 ms
READY_TIMEOUT_S = 60.0
# From the last process's READY to the window: an autopilot process says READY before its loop starts, which then
# takes its vehicles' first ticks one per loop tick and their first stream turns 10 ticks apart (0.1-0.2 s here).
SETTLE_S = 1.0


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
    parser.add_argument("--sched", choices=SCHED_CHOICES, default="default",
                        help=f"fleet: the real-time loops' priority: as {RT_PRIORITY_ENV} says (default: SCHED_FIFO "
                             "where permitted), normal (off), or both, interleaved per N")


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (all its threads) so far, from /proc; 0 once it has gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


SCHED_CHOICES = ("default", "off", "both")


def machine_counters() -> dict[str, int]:
    """/proc/stat so far: every core's jiffies (``total``) and the hypervisor's share of them (``steal``: the
    virtual CPU was ready but not run), and the context switches of the whole machine."""
    out = {"total": 0, "steal": 0, "context_switches": 0}
    with open("/proc/stat") as f:
        for line in f:
            name, *values = line.split()
            if name == "cpu":
                jiffies = [int(v) for v in values]
                out["total"], out["steal"] = sum(jiffies[:8]), jiffies[7] if len(jiffies) > 7 else 0
            elif name == "ctxt":
                out["context_switches"] = int(values[0])
    return out


def machine_figures(before: dict[str, int], after: dict[str, int], wall_s: float) -> dict[str, float]:
    """Steal time in % of all cores' time and context switches per second between two :func:`machine_counters`."""
    total = max(after["total"] - before["total"], 1)
    return {"steal_percent": 100.0 * (after["steal"] - before["steal"]) / total,
            "context_switches_per_s": (after["context_switches"] - before["context_switches"]) / wall_s}


def loop_thread_figures(before: dict | None, after: dict | None, wall_s: float,
                        period_s: float) -> dict[str, float] | None:
    """A loop thread's (bus.process.thread_figures) CPU time, run-queue wait and switches per (nominal) tick of
    ``period_s`` over ``wall_s``; None without both readings."""
    if before is None or after is None:
        return None
    ticks = max(wall_s / period_s, 1.0)
    return {"cpu_us_per_tick": 1e6 * (after["cpu_s"] - before["cpu_s"]) / ticks,
            "runqueue_wait_us_per_tick": 1e6 * (after["runqueue_wait_s"] - before["runqueue_wait_s"]) / ticks,
            "involuntary_switches_per_s": (after["involuntary_switches"] - before["involuntary_switches"]) / wall_s,
            "voluntary_switches_per_tick": (after["voluntary_switches"] - before["voluntary_switches"]) / ticks}


def start_baseline(seconds: float, period_s: float, stats: Path, environment: dict[str, str]) -> subprocess.Popen:
    """The bare loop (bus.timing.bare_loop) in a process of its own, for ``seconds``; its figures to ``stats``, its
    log lines beside them (``stats`` with ``.log``)."""
    with open(stats.with_suffix(".log"), "wb") if stats.parent.is_dir() else open(os.devnull, "wb") as log:
        return subprocess.Popen([sys.executable, "-m", "bus.timing", "--period-s", str(period_s), "--seconds",
                                 str(seconds), "--stats", str(stats)], env={**os.environ, **environment},
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log,
                                start_new_session=True)


def end_baseline(process: subprocess.Popen, stats: Path, timeout_s: float) -> dict | None:
    """Its figures once it has finished (None if it failed); killed with its group if it overstays."""
    try:
        process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(5.0)
    try:
        return json.loads(stats.read_text())
    except (OSError, ValueError):
        return None


def realtime_fleet(vehicles: int, seconds: float, per_process: int | None, controller: str = "hybrid",
                   environment: dict[str, str] | None = None) -> dict:
    """N vehicles in real time for ``seconds`` of wall time; the figures of every process's loop, beside a bare
    loop's and the machine's over the same seconds. ``environment``: added to the processes' (the scheduling)."""
    environment = dict(environment or {})
    period_s = LoopRates().attitude_dt_s
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        options = EmulatorOptions(vehicles=vehicles, vehicles_per_process=per_process, controller=controller,
                                  scripted="paper", zenoh_base_port=free_port("tcp", vehicles), gcs_base_port=0,
                                  api_base_port=free_port("udp", vehicles), state_dir=directory / "state",
                                  log_dir=directory / "logs",
                                  sim_args=("--stats", str(directory / "sim-{instance}.json")),
                                  fcu_args=("--stats", str(directory / "fcu-{instance}.json")))
        emulator = Emulator(options, environment)
        baseline, baseline_stats = None, directory / "bare-loop.out"  # not *.json: those are the loops
        children_cpu = _children_cpu_s()
        try:
            emulator.start()
            emulator.wait_ready(READY_TIMEOUT_S)
            time.sleep(SETTLE_S)  # every autopilot's loop ticking all its vehicles: then the window opens
            pids = [c.process.pid for c in emulator.children]
            baseline = start_baseline(seconds, period_s, baseline_stats, environment)
            threads_before = {pid: thread_figures(pid) for pid in pids}
            machine_before = machine_counters()
            cpu_before, wall_before = sum(_cpu_seconds(p) for p in pids), time.monotonic()
            mark_windows(pids)  # the loops' measuring window opens (bus.timing.mark_window)
            opened = datetime.datetime.now()
            time.sleep(seconds)
            mark_windows(pids)  # and closes
            cpu = sum(_cpu_seconds(p) for p in pids) - cpu_before
            wall = time.monotonic() - wall_before
            machine = machine_figures(machine_before, machine_counters(), wall)
            threads = [loop_thread_figures(threads_before[pid], thread_figures(pid), wall, period_s) for pid in pids]
            ended = datetime.datetime.now()
            load = os.getloadavg()
        finally:
            emulator.stop(grace_s=10.0)  # SIGTERM: each process writes its figures on the way out
            # the emulator's processes alone (reaped by the stop), before the bare loop is reaped
            children_cpu = _children_cpu_s() - children_cpu
            bare = end_baseline(baseline, baseline_stats, 10.0) if baseline is not None else None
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
        startup_failsafes = (_log_lines(directory / "logs", "fcu-*.log", ": not commanding", opened),
                             _log_lines(directory / "logs", "sim-*.log", "rotors stopped", opened))
        # bus.process.realtime_scheduling's lines: loops running SCHED_FIFO, loops put back to normal priority
        fifo_loops = _log_lines(directory / "logs", "*.log", "SCHED_FIFO priority", ended)
        demoted_loops = _log_lines(directory / "logs", "*.log", "loop put back to normal priority", ended)
    expected = 2 * len(options.groups())
    window = [window_figures(lp) for lp in loops]
    startup = [lp["startup"] for lp in loops if lp.get("startup")]
    worst_p99 = max((w["period_error_p99_ms"] for w in window), default=float("nan"))
    latest = max((w["late_max_ms"] for w in window), default=float("nan"))
    worst = max(window, key=lambda w: w["late_max_ms"], default=None)
    worst_startup = max(startup, key=lambda w: w["late_max_ms"], default=None)
    late_at_s = {"loops": worst["late_max_at_s"] - wall_before if worst else None,
                 "startup": worst_startup["late_max_at_s"] - wall_before if worst_startup else None,
                 "bare": bare["late_max_at_s"] - wall_before if bare else None}
    overruns = max((100.0 * w["overruns"] / max(w["ticks"], 1) for w in window), default=float("nan"))
    holds = (len(loops) == expected and worst_p99 < P99_BOUND_MS and latest <= LATE_BOUND_MS
             and state_losses == 0 and command_losses == 0)
    first_start = min((lp["first_start_s"] for lp in loops if lp.get("first_start_s") is not None), default=None)
    return {"vehicles": vehicles, "processes": len(emulator.children), "loops_reported": len(loops),
            "worst_p99_ms": worst_p99, "latest_start_ms": latest, "worst_overruns_percent": overruns,
            "windowed_loops": sum(lp.get("window") is not None for lp in loops),
            "life_worst_p99_ms": max((lp["period_error_p99_ms"] for lp in loops), default=float("nan")),
            "life_latest_start_ms": max((lp["late_max_ms"] for lp in loops), default=float("nan")),
            "startup_latest_start_ms": worst_startup["late_max_ms"] if worst_startup else float("nan"),
            "startup_worst_p99_ms": max((w["period_error_p99_ms"] for w in startup), default=float("nan")),
            "startup_late_starts": sum(w["late_starts"] for w in startup),
            "startup_ticks": sum(w["ticks"] for w in startup),
            "startup_late_log": late_log(loops, "startup", wall_before),
            "window_late_log": late_log(loops, "window", wall_before),
            "startup_s": wall_before - first_start if first_start is not None else float("nan"),
            "stale_state_failsafes": state_losses, "lost_command_stops": command_losses,
            "startup_stale_state_failsafes": startup_failsafes[0], "startup_lost_command_stops": startup_failsafes[1],
            "cpu_us_per_vehicle_tick": 1e6 * cpu / (vehicles * wall * 500.0), "cpu_cores_used": cpu / wall,
            "cpu_us_per_stepped_vehicle_tick": 1e6 * children_cpu / max(vehicle_ticks, 1),
            "holds": holds, "loadavg": load, "loops": loops, "baseline": bare, **machine,
            "late_starts": sum(w["late_starts"] for w in window), "latest_start_at_s": late_at_s,
            "fifo_loops": fifo_loops, "demoted_loops": demoted_loops,
            "loop_threads": [t for t in threads if t is not None],
            "sched": environment.get(RT_PRIORITY_ENV, "default")}


def mark_windows(pids: list[int]) -> None:
    """Open (the first call) or close (the second) the measuring window of each process (bus.process.run_node's
    MARK_WINDOW_SIGNAL; sent once the processes are ready, when their run_node has its handler)."""
    for pid in pids:
        try:
            os.kill(pid, MARK_WINDOW_SIGNAL)
        except ProcessLookupError:
            pass


def window_figures(loop: dict) -> dict:
    """A loop's (bus.timing.JitterReport as a dict) figures over the measuring window; its whole life's, the
    stricter, where it has none (its process never got the mark)."""
    return loop.get("window") or loop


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
    for k, n in enumerate(_sizes(args.vehicles)):
        for environment in _schedulings(args.sched, k):
            row = realtime_fleet(n, args.duration, per, args.controller, environment)
            result["realtime"].append(row)
            if row["holds"] and n > largest:
                largest = n
            print(f"    N = {n:>3} ({row['processes']} processes{_sched_label(environment, row)}), the {args.duration:g} "
                  f"s window{_windowed(row)}: worst loop p99 "
                  f"{row['worst_p99_ms']:.3f} ms, latest start {row['latest_start_ms']:.1f} ms, overruns "
                  f"{row['worst_overruns_percent']:.2f} %, stale-state failsafes {row['stale_state_failsafes']}, "
                  f"lost-command stops {row['lost_command_stops']}; CPU {row['cpu_us_per_vehicle_tick']:.0f} us per "
                  f"vehicle-tick ({row['cpu_cores_used']:.2f} cores; {row['cpu_us_per_stepped_vehicle_tick']:.0f} us "
                  f"per vehicle-tick stepped, start-up included): {'holds' if row['holds'] else 'does not hold'}; "
                  f"load {_load(row['loadavg'])}", flush=True)
            if row["window_late_log"]:
                print(f"          in the window:{_listed(row['window_late_log'])[1:]}", flush=True)
            print(f"          {startup_line(row)}", flush=True)
            print(f"          {baseline_line(row)}", flush=True)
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


def _schedulings(choice: str, k: int) -> list[dict[str, str]]:
    """The environments each N is flown with: ``both`` alternates which comes first from one N to the next."""
    if choice == "default":
        return [{}]
    if choice == "off":
        return [{RT_PRIORITY_ENV: "off"}]
    pair = [{}, {RT_PRIORITY_ENV: "off"}]
    return pair if k % 2 == 0 else pair[::-1]


def _sched_label(environment: dict[str, str], row: dict) -> str:
    if environment.get(RT_PRIORITY_ENV) == "off":
        return ", normal priority"
    demoted = f", {row['demoted_loops']} put back to normal priority" if row.get("demoted_loops") else ""
    return f", {row.get('fifo_loops', 0)} of {row['loops_reported']} loops SCHED_FIFO{demoted}"


def _windowed(row: dict) -> str:
    missing = row["loops_reported"] - row.get("windowed_loops", 0)
    return f" ({missing} loops without one: their whole life)" if missing else ""


def startup_line(row: dict) -> str:
    """The start-up, before the window (not judged, never hidden): from the first loop's first tick. Each start
    later than the bound with its loop, its time from the window's start and where it ended past a 100 ms boundary
    of CLOCK_MONOTONIC (the machine's pauses end at one such phase: docs/field-notes.md, "Real-time loops: stalls
    and priority")."""
    at = (row.get("latest_start_at_s") or {}).get("startup")
    return (f"start-up, the {row['startup_s']:.2f} s before the window (not judged): worst loop p99 "
            f"{row['startup_worst_p99_ms']:.3f} ms, latest start {row['startup_latest_start_ms']:.1f} ms{_at(at)}, "
            f"{row['startup_late_starts']} starts later than {LATE_BOUND_MS:g} ms in {row['startup_ticks']} "
            f"ticks{_listed(row.get('startup_late_log') or [])}; of the failsafes above, "
            f"{row.get('startup_stale_state_failsafes', 0)} stale-state and {row.get('startup_lost_command_stops', 0)} "
            f"lost-command in it; whole life: worst p99 {row['life_worst_p99_ms']:.3f} "
            f"ms, latest start {row['life_latest_start_ms']:.1f} ms")


LATE_LISTED = 4  # starts later than the bound listed on a line


def _listed(late: list) -> str:
    listed = "".join(f"; {name} {late_ms:.1f} ms late at {at_s:+.2f} s (tick {tick}, {phase_ms:.0f} ms past 100 ms)"
                     for name, at_s, late_ms, tick, phase_ms in late[:LATE_LISTED])
    return listed + (f"; {len(late) - LATE_LISTED} more listed" if len(late) > LATE_LISTED else "")


def late_log(loops: list[dict], part: str, origin_s: float) -> list[tuple[str, float, float, int, float]]:
    """The starts later than the bound that the loops' ``part`` (startup, window) lists, in time order: (process,
    s from ``origin_s``, ms late, tick, ms past a 100 ms boundary of CLOCK_MONOTONIC)."""
    out = [(lp["process"], at_s - origin_s, late_ms, tick, 1e3 * (at_s % 0.1))
           for lp in loops for at_s, late_ms, tick in (lp.get(part) or {}).get("late_start_log", [])]
    return sorted(out, key=lambda entry: entry[1])


def baseline_line(row: dict) -> str:
    """The same run's machine: the bare loop's figures, steal, context switches, the loop threads' waits."""
    bare = row.get("baseline")
    at = row.get("latest_start_at_s") or {}
    bare_text = (f"bare loop (same period, same run): p99 {bare['period_error_p99_ms']:.3f} ms, latest start "
                 f"{bare['late_max_ms']:.1f} ms{_at(at.get('bare'))}, overruns {bare['overruns']}, "
                 f"{bare['late_starts']} starts later than {LATE_BOUND_MS:g} ms (the loops: {row['late_starts']}, "
                 f"the latest{_at(at.get('loops'))})" if bare else "bare loop: no figures")
    threads = row.get("loop_threads") or []
    thread_text = ""
    if threads:
        wait = max(t["runqueue_wait_us_per_tick"] for t in threads)
        forced = max(t["involuntary_switches_per_s"] for t in threads)
        thread_text = (f"; loop threads: run-queue wait up to {wait:.1f} us per tick, involuntary switches up to "
                       f"{forced:.1f} per s")
    return (f"{bare_text}; machine: steal {row['steal_percent']:.2f} % of CPU time, "
            f"{row['context_switches_per_s']:.0f} context switches per s{thread_text}")


def _at(seconds: float | None) -> str:
    """When a worst start was, from the start of the measured seconds (the window; negative: before, at the start-up)."""
    return "" if seconds is None else f" at {seconds:+.3f} s"


def _load(load: tuple[float, float, float] | None = None) -> str:
    one, five, fifteen = load or os.getloadavg()
    return f"{one:.1f} / {five:.1f} / {fifteen:.1f}"
