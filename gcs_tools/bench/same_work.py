"""The lockstep pair's work in one process, without the bus: the baseline of ``bench loop``'s bus cost.

``bench loop`` flies the paper's mission with the vehicle process and the autopilot process in lockstep. The
in-process runner (``gcs_tools.studies.closed_loop.fly``) flies the control laws alone: no supervisor,
navigator, MAVLink edge, vehicle node or flight log; the ratio to it mixes the bus with the work the two
processes do and it does not. :func:`same_work_flight` flies what the two processes do per vehicle, one after
the other in this one process:

- the vehicle: :class:`sim.node.SimulatedVehicle` (its ``advance``: the rotor watchdog, the motor failures and
  disturbances it takes, the physics, the battery, the seeded sensors), built from the vehicle process's own
  command line (``Emulator.command("sim", ...)``, parsed by ``python -m sim``'s parser) as ``sim.__main__.main``
  builds it;
- the autopilot: :class:`fcu.node.VehicleAutopilot` (``accept``, ``decide``, ``report``: the vehicle's health,
  MAVLink input and output, the core's tick, the flight log), its core built by ``fcu.__main__``'s own
  ``_build_vehicle`` from the autopilot process's command line, its :class:`fcu.mavlink.edge.MavlinkEdge` on
  a real :class:`fcu.mavlink.link.UdpLinks` of that command line's endpoints (``bench loop`` gives none:
  ``--gcs-port 0 --api-port 0``, so the edge packs no telemetry, as in the process) with its receiver thread
  running, and its :class:`fcu.flight_log.FlightLog` writing on its own thread, as ``fcu.__main__.main`` sets
  them up (no Rerun recorder: ``bench loop`` asks for none).

Stand-ins, and what is not the processes' work: the zenoh session is :class:`gcs_tools.bench.edge.ScriptedSession`
(a put is queued for the subscriber of its key in this process: the autopilot's disturbance and motor failure
samples reach the vehicle, rarely, as bytes); the tick's state and rotor command are handed over as Python
objects (``SimulatedVehicle.state_sample`` -> ``VehicleAutopilot.accept_sample``, ``decide(..., encode=False)``
-> ``SimulatedVehicle.take_rotor_sample``): no encode, decode, put, receive or wake-up per tick. The sensor sample
(100 Hz) is read by the vehicle after its tick's state (``SimulatedVehicle.before_command``, as the vehicle process
sends it after the state) and goes as the bytes the vehicle encodes to the autopilot in front of the next state
(``VehicleAutopilot.sensors_arrived``, as an autopilot process of several takes it from a batch), decoded at the
position tick that observes it: one encode and one decode every 5th tick. The two
nodes' own loops (the vehicle node's lockstep wait and pacing, the autopilot node's housekeeping every 10 ms of
wall time, its look for the local link and its busy signal's thread) are not flown: they are the bus's side of
the tick. The autopilot process runs one BLAS thread (fcu/__main__.py sets it before numpy loads); this process
has numpy's default, whatever it was started with (not measured to matter: a scripted flight plans nothing). The
process's
memory is as ``bus.process.run_node`` sets it up (``settle_memory``: frozen, no automatic collections; young
collections every 50 ms of wall time, here on the flight's own thread) and put back after the flight.

The flight is the lockstep pair's bit for bit (tests/unit/test_same_work.py against the in-process runner,
tests/blackbox/test_same_work_against_the_pair.py against the pair's trace). The wall time is counted as the
vehicle process counts ``lockstep_wall_s``: from the autopilot's first answer (tick 0 answered) to the vehicle's
last tick. The ticks are measured as the processes measure theirs with ``--stats`` (bus.tick_phases, every 7th
tick), one :class:`bus.tick_phases.TickPhases` for both sides (12 clock reads a measured tick, the pair's two
sides about 20).
"""

from __future__ import annotations

import dataclasses
import gc
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bus import wire
from bus.process import GIL_SWITCH_INTERVAL_S, YoungCollections, settle_memory
from bus.session import VehicleKeys
from bus.tick_phases import LOCKSTEP_SAMPLE_EVERY, NO_PHASES, TickPhases

# One tick of the flight in one process, in its order: the state taken and the vehicle's work before its command
# (before_command: its sensors on a sensor tick), the state accepted (accept), the autopilot's decide (edge_in,
# autopilot, encode: nothing encoded), the command taken by the vehicle, the autopilot's report (edge_out: the
# vehicle's health, the MAVLink output and the next tick's input), the vehicle's advance (node, physics, node).
SAME_WORK_PHASES = ("accept", "before_command", "edge_in", "autopilot", "encode", "take", "edge_out", "node",
                    "physics")


@dataclasses.dataclass
class SameWorkRun:
    ticks: int  # ticks advanced (the vehicle's)
    wall_s: float  # from tick 0 answered to the last tick, as the vehicle process's lockstep_wall_s
    thread_cpu_s: float  # this thread's CPU time over the same span
    process_cpu_s: float  # the process's (the flight log's writer, the MAVLink receiver thread too)
    phases: dict  # bus.tick_phases report of SAME_WORK_PHASES
    final_state: object  # the vehicle's state after the last tick (quadrotor.state.VehicleState)


def _module_args(command: list[str], module: str) -> list[str]:
    """The arguments of a child's command line ``[python, -m, module, ...]``."""
    if command[1:3] != ["-m", module]:
        raise ValueError(f"not a python -m {module} command line: {command[:3]}")
    return command[3:]


def same_work_flight(options, *, state_dir: Path | None = None, trace_path: Path | None = None,
                     measure_phases: bool = True) -> SameWorkRun:
    """Fly vehicle 0 of the emulator ``options`` (gcs_tools.sitl.launcher.EmulatorOptions, lockstep) in this
    process, as its vehicle and autopilot processes would fly it (see the module doc). ``state_dir``: the
    autopilot's (default: a fresh temporary one, not the emulator's); ``trace_path``: the vehicle's trace there
    (``--trace``'s format, sim.node.read_trace), else the command line's ``--trace`` is ignored."""
    import fcu.__main__ as fcu_main
    import sim.__main__ as sim_main
    from fcu import firmware
    from fcu.flight_log import FlightLog
    from fcu.mavlink.edge import MavlinkEdge
    from fcu.node import AutopilotNodeSettings, VehicleAutopilot, _import_planning
    from gcs_tools.bench.edge import ScriptedSession
    from gcs_tools.sitl.launcher import Emulator
    from quadrotor.geodesy import LocalFrame
    from quadrotor.params import load_vehicle
    from quadrotor.rates import LoopRates
    from quadrotor.rotation import EulerZXY, quat_from_euler_zxy
    from quadrotor.state import at_rest
    from sim.battery import BatteryModel, BatteryParams
    from sim.dynamics import QuadrotorModel
    from sim.node import SimulatedVehicle, VehicleNodeSettings
    from sim.sensors import SensorNoise, Sensors

    if not options.lockstep or options.vehicles != 1:
        raise ValueError("the same work is that of a lockstep pair of one vehicle")
    emulator = Emulator(options)
    instance = options.first_instance
    sim_args = sim_main.build_parser().parse_args(_module_args(emulator.command("sim", instance), "sim"))
    fcu_args = fcu_main.build_parser().parse_args(_module_args(emulator.command("fcu", instance), "fcu"))
    session = ScriptedSession()
    keys = VehicleKeys(instance)
    with tempfile.TemporaryDirectory() as tmp:
        fcu_args.state_dir = Path(state_dir if state_dir is not None else tmp) / str(instance)
        fcu_args.log_dir = None  # <state dir>/log, as the process's default
        # The vehicle, as sim.__main__.main builds it.
        params = load_vehicle(sim_args.vehicle)
        rates = LoopRates(physics_hz=sim_args.physics_hz, attitude_hz=sim_args.attitude_hz,
                          position_hz=sim_args.attitude_hz)
        battery_params = BatteryParams(capacity_mah=sim_args.battery_capacity, start_soc=sim_args.battery_start)
        noise = SensorNoise(**dict(zip(("accel_m_s2", "gyro_rad_s", "baro_m"),
                                       (float(x) for x in sim_args.sensor_noise.split(","))))) \
            if sim_args.sensor_noise else SensorNoise()
        scenario = sim_main.vehicle_scenario(sim_args)
        position, yaw = sim_args.start
        settings = VehicleNodeSettings(rates, sim_args.lockstep, sim_args.speed, sim_args.command_timeout,
                                       duration_s=sim_args.duration, local_link=False)
        model = QuadrotorModel(params, scenario.disturbance, scenario.uncertainty)
        start = model.initial_state(at_rest(position, quat_from_euler_zxy(EulerZXY(0.0, 0.0, yaw))))
        sensors = Sensors(noise, np.random.default_rng(sim_args.seed), params.gravity_m_s2)
        vehicle = SimulatedVehicle(model, start, session, keys, settings,
                                   battery=BatteryModel(battery_params, params.torque_coefficient), sensors=sensors,
                                   trace_path=trace_path)
        # The autopilot, as fcu.__main__.main builds and serves it (one vehicle: not batched).
        autopilot_vehicle = load_vehicle(fcu_args.vehicle)
        autopilot_rates = LoopRates(physics_hz=fcu_args.attitude_hz, attitude_hz=fcu_args.attitude_hz,
                                    position_hz=fcu_args.position_hz)
        built = fcu_main._build_vehicle(fcu_args, instance, (instance,), autopilot_vehicle, autopilot_rates)
        version = firmware.detect()
        frame = LocalFrame(fcu_args.origin)
        node_settings = AutopilotNodeSettings(fcu_args.state_timeout, local_link=fcu_args.lockstep_link == "local")
        edge = MavlinkEdge(built.links, built.autopilot, frame, state_dir=built.state_dir,
                           signing_key_path=fcu_main.per_instance_path(fcu_args.signing_key, instance, (instance,),
                                                                       "--signing-key"),
                           firmware=version, log_dir=built.log_dir)
        served = VehicleAutopilot(built.autopilot, edge, session, keys, node_settings)
        edge.parameters.forward_to_vehicle = served.forward_to_vehicle
        edge.send_failure_to_vehicle = served.send_motor_failure
        flight_log = served.flight_log = FlightLog(built.log_dir, built.params, origin=frame.origin,
                                                   software_version=version.git_hash or version.text,
                                                   position_period_s=1.0 / autopilot_rates.position_hz).start()
        edge.text_sink = flight_log.text
        edge.load_stored(time.time())
        if fcu_args.controller is not None and built.params.controller_name != fcu_args.controller:
            raise ValueError(f"a fresh state directory starts on {built.params.controller_name}, "
                             f"not --controller {fcu_args.controller}")
        built.links.start()
        collector_was_on, switch_interval = gc.isenabled(), sys.getswitchinterval()
        # The memory and threads as bus.process.run_node sets them up before a process's loop starts: everything so
        # far frozen out of the collector's reach, no automatic collections (a full one stalls tens of ms; it fell
        # on a measured tick and made the autopilot's phase 100 us), the GIL's switch interval 0.5 ms.
        settle_memory()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        try:
            return _fly(vehicle, served, TickPhases(SAME_WORK_PHASES, LOCKSTEP_SAMPLE_EVERY) if measure_phases
                        else NO_PHASES, _import_planning)
        finally:
            sys.setswitchinterval(switch_interval)
            gc.unfreeze()
            if collector_was_on:
                gc.enable()
            served.close()
            vehicle.close()
            vehicle.write_trace()
            edge.save_signing_state(time.monotonic())
            built.links.close()
            flight_log.close()


def _fly(vehicle, served, phases, import_planning) -> SameWorkRun:
    """The lockstep ticks, one after the other: the state to the autopilot, its command to the vehicle."""
    duration = vehicle.settings.duration_s

    def hand_over(tick: int, phases) -> None:
        payload, vehicle.sensor_payload = vehicle.sensor_payload, None  # sent after the last state: before this one
        if payload is not None:
            served.sensors_arrived(payload)
        phases.start(tick)
        state = vehicle.state_sample()
        vehicle.before_command()  # its sensors on a sensor tick, after the state (the pair: as the autopilot decides)
        sample = served.accept_sample(state)
        phases.lap("accept")
        decided = served.decide(sample, encode=False)
        result = decided.result
        vehicle.take_rotor_sample(wire.RotorSample(sample.seq, sample.time_s, result.rotor_speed_rad_s,
                                                   result.safe_output))
        phases.lap("take")
        served.report(decided)

    # Tick 0: the autopilot's first answer, which the vehicle waits for as long as it takes (the lockstep autopilot
    # imports the mission planner's scipy first); not counted, as lockstep_wall_s does not count it.
    import_planning()
    hand_over(0, NO_PHASES)
    served.phases = vehicle.phases = phases
    # The young collections every COLLECT_PERIOD_S of wall time, as each process's main thread runs them in lockstep
    # (bus.process.run_node); here on the one thread, the clock looked at every 8th tick.
    young = YoungCollections()
    started = (time.perf_counter(), time.thread_time(), time.process_time())
    vehicle.advance()
    while not (duration is not None and vehicle.time_s >= duration - 1e-12):
        hand_over(vehicle.tick, phases)
        vehicle.advance()
        if not vehicle.tick & 7 and young.due():
            young.collect()
    wall, thread_cpu, process_cpu = (now - then for now, then in
                                     zip((time.perf_counter(), time.thread_time(), time.process_time()), started))
    served.phases = vehicle.phases = NO_PHASES
    report = phases.report() if phases is not NO_PHASES else {}
    return SameWorkRun(vehicle.tick, wall, thread_cpu, process_cpu, report, vehicle.state.vehicle)
