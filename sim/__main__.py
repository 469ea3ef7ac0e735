"""``python -m sim``: the vehicle process (the paper's quadrotor) on the zenoh bus."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
from pathlib import Path

import numpy as np

from bus.endpoints import endpoint_argument
from bus.process import (
    describe_instances,
    die_with_parent,
    parse_instances,
    per_instance_path,
    pin_to_cpu,
    run_node,
    setup_logging,
    stop_on_signals,
)
from bus.session import VehicleKeys, client_config, loopback_config, open_session, zenoh_port
from bus.tick_phases import LOCKSTEP_SAMPLE_EVERY, TickPhases
from quadrotor.config import ConfigError
from quadrotor.disturbance import Uncertainty, uniform_disturbance
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.rotation import EulerZXY, quat_from_euler_zxy
from quadrotor.scenario import CASE_II, PAPER_MISSION, SCENARIO_NAMES, Scenario, describe, scenario_named
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from sim.battery import BatteryModel, BatteryParams
from sim.dynamics import QuadrotorModel
from sim.node import LOCKSTEP_PHASES, SimulatedVehicle, VehicleNode, VehicleNodeSettings
from sim.sensors import SensorNoise, Sensors

log = logging.getLogger("sim")


def parse_start(text: str) -> tuple[Vec3, float]:
    """'paper' (r1 + (2, 2, 0), the paper's start) or 'x,y,z[,yaw_deg]' in metres, ENU."""
    if text == "paper":
        return PAPER_MISSION.start_position_m, 0.0
    parts = [float(v) for v in text.split(",")]
    if len(parts) not in (3, 4) or not all(math.isfinite(v) for v in parts):
        raise argparse.ArgumentTypeError(f"--start wants 'paper' or x,y,z[,yaw_deg], got {text!r}")
    return Vec3(*parts[:3]), math.radians(parts[3]) if len(parts) == 4 else 0.0


def _number(text: str, ok, wanted: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"wants {wanted}, got {text!r}")
    return value


def _non_negative(text: str) -> float:
    return _number(text, lambda v: v >= 0.0, "a finite number >= 0")


def _positive(text: str) -> float:
    return _number(text, lambda v: v > 0.0, "a finite number > 0")


def vehicle_scenario(args: argparse.Namespace) -> Scenario:
    """The case ``--disturbance`` names, with what ``--amplitude``, ``--frequency``, ``--mass-factor`` and
    ``--inertia-factor`` change in it."""
    case = scenario_named(args.disturbance)
    disturbance, uncertainty = case.disturbance, case.uncertainty
    if args.amplitude is not None or args.frequency is not None:
        amplitude = args.amplitude if args.amplitude is not None else math.hypot(*disturbance.linear_amplitude_m_s2)
        frequency = args.frequency if args.frequency is not None else disturbance.frequency_rad_s
        disturbance = uniform_disturbance(amplitude, frequency, disturbance.phase_rad)
    if args.mass_factor is not None or args.inertia_factor is not None:
        uncertainty = Uncertainty(
            args.mass_factor if args.mass_factor is not None else uncertainty.mass_factor,
            args.inertia_factor if args.inertia_factor is not None else uncertainty.inertia_factor,
        )
    return dataclasses.replace(case, disturbance=disturbance, uncertainty=uncertainty)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim", description=__doc__)
    p.add_argument("--instance", type=int, default=0, help="vehicle instance: zenoh keys quad/<i>/..., port base + i")
    p.add_argument("--vehicles", default=None, metavar="I-J,K",
                   help="step several vehicles in this one process (e.g. 0-7): each its own keys, port, model, "
                        "battery and watchdog, all on one clock; instead of --instance")
    p.add_argument("--zenoh-port", type=int, default=None,
                   help="listen port (default 17447 + instance); with --vehicles the first's, the others' following")
    zenoh = p.add_mutually_exclusive_group()
    zenoh.add_argument("--zenoh-config", type=Path, default=None, help="json5 zenoh config instead of the loopback default")
    zenoh.add_argument("--zenoh-router", type=endpoint_argument, default=None, metavar="tcp/ADDRESS:PORT",
                       help="a zenoh client of the router there (python -m bus.router) instead of the loopback default")
    p.add_argument("--vehicle", type=Path, default=None, help="vehicle TOML (default: the paper's)")
    p.add_argument("--start", type=parse_start, default=parse_start("paper"), help="'paper' or x,y,z[,yaw_deg]")
    p.add_argument("--disturbance", choices=SCENARIO_NAMES, default="none",
                   help="what the world does to the vehicle, the paper's case (quadrotor.scenario): case-ii = "
                        f"{describe(CASE_II).replace('%', '%%')}; none or case-i: nothing")
    p.add_argument("--amplitude", type=_non_negative, default=None,
                   help="|A| of Eq. 30 along (1,1,1)/sqrt(3) instead of the case's [m/s^2, rad/s^2]")
    p.add_argument("--frequency", type=_non_negative, default=None, help="w of Eq. 30 instead of the case's [rad/s]")
    p.add_argument("--mass-factor", type=_positive, default=None, help="true mass / nominal instead of the case's")
    p.add_argument("--inertia-factor", type=_positive, default=None, help="true inertia / nominal instead of the case's")
    p.add_argument("--physics-hz", type=float, default=1000.0)
    p.add_argument("--attitude-hz", type=float, default=500.0, help="autopilot tick rate (state published per tick)")
    p.add_argument("--lockstep", action="store_true", help="advance only when the autopilot has answered the tick")
    p.add_argument("--speed", type=float, default=0.0, help="lockstep pace, x real time (0: as fast as possible)")
    p.add_argument("--lockstep-link", choices=["local", "zenoh"], default="local",
                   help="lockstep: hand each tick over a unix socket when the other process is on this host "
                        "(bus/local_link.py; zenoh finds it and stays the fallback), or over zenoh only")
    p.add_argument("--command-timeout", type=float, default=0.05, help="vehicle seconds without a command before rotors stop")
    p.add_argument("--duration", type=float, default=None, help="exit at this vehicle time [s]")
    p.add_argument("--battery-capacity", type=_positive, default=BatteryParams.capacity_mah,
                   help="battery capacity [mAh] (3S LiPo)")
    p.add_argument("--battery-start", type=float, default=1.0, help="battery state of charge at start [0, 1]")
    p.add_argument("--sensor-noise", type=str, default=None,
                   help="ACCEL,GYRO,BARO noise standard deviations [m/s^2, rad/s, m] (default 0.02,0.002,0.05; 0,0,0 exact)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise generator")
    p.add_argument("--trace", type=Path, default=None,
                   help="write the state at every tick to this .npz on exit ({instance} in it: one per vehicle)")
    p.add_argument("--stats", type=Path, default=None, help="write loop figures as JSON here on exit")
    p.add_argument("--cpu", type=int, default=None, help="run on this core only (sitl pins a lockstep pair together)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        instances = parse_instances(args.vehicles) if args.vehicles is not None else (args.instance,)
    except ValueError as exc:
        build_parser().error(str(exc))
    label = describe_instances(instances)
    setup_logging("sim", label, args.verbose)
    die_with_parent()
    pin_to_cpu(args.cpu)
    stop = stop_on_signals()
    try:
        params = load_vehicle(args.vehicle)
        # The vehicle ticks at the autopilot's attitude rate; the position rate is not its business.
        rates = LoopRates(physics_hz=args.physics_hz, attitude_hz=args.attitude_hz, position_hz=args.attitude_hz)
        traces = {i: per_instance_path(args.trace, i, instances, "--trace") for i in instances}
    except (ConfigError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    try:
        battery_params = BatteryParams(capacity_mah=args.battery_capacity, start_soc=args.battery_start)
        BatteryModel(battery_params, params.torque_coefficient)
        noise = SensorNoise(**dict(zip(("accel_m_s2", "gyro_rad_s", "baro_m"),
                                       (float(x) for x in args.sensor_noise.split(","))))) \
            if args.sensor_noise else SensorNoise()
    except (ValueError, TypeError) as exc:
        log.error("%s", exc)
        return 2
    scenario = vehicle_scenario(args)
    position, yaw = args.start
    first_port = args.zenoh_port or zenoh_port(instances[0])
    ports = [first_port + (i - instances[0]) for i in instances]
    settings = VehicleNodeSettings(rates, args.lockstep, args.speed, args.command_timeout, duration_s=args.duration,
                                   local_link=args.lockstep_link == "local")
    config = client_config([args.zenoh_router]) if args.zenoh_router else \
        loopback_config([f"tcp/127.0.0.1:{port}" for port in ports], [])
    with open_session(config, args.zenoh_config) as session:
        vehicles = []
        for i in instances:  # each vehicle its own model, battery and noise generator: as many processes would be
            model = QuadrotorModel(params, scenario.disturbance, scenario.uncertainty)
            start = model.initial_state(at_rest(position, quat_from_euler_zxy(EulerZXY(0.0, 0.0, yaw))))
            sensors = Sensors(noise, np.random.default_rng(args.seed), params.gravity_m_s2)
            vehicles.append(SimulatedVehicle(model, start, session, VehicleKeys(i), settings,
                                             battery=BatteryModel(battery_params, params.torque_coefficient),
                                             sensors=sensors, trace_path=traces[i]))
        node = VehicleNode(vehicles, settings, stop, session)
        if args.stats is not None and args.lockstep:  # the lockstep tick's phases with the figures (bench loop)
            node.phases = TickPhases(LOCKSTEP_PHASES, LOCKSTEP_SAMPLE_EVERY)
        log.info("%s: %s", args.disturbance, describe(scenario))
        mode = "lockstep" + (f" x{args.speed:g}" if args.speed else " unpaced") if args.lockstep else "real time"
        listen = f"tcp/127.0.0.1:{ports[0]}" + (f"..{ports[-1]}" if len(ports) > 1 else "")
        zenoh = f"router:{args.zenoh_router}" if args.zenoh_router else args.zenoh_config or listen
        which = f"instance={instances[0]}" if len(instances) == 1 else f"vehicles={label}"
        keys = f"{VehicleKeys(instances[0]).prefix}/*" if len(instances) == 1 else f"quad/{{{label}}}/*"
        run_node(node.run, node.interrupt, node.ready, stop, lambda: f"sim {which} zenoh={zenoh} keys={keys} mode={mode}",
                 node.log_report)
    log.info("stopped at t = %.3f s (%d ticks, %d samples rejected)", node.time_s, node.tick, node.rejected)
    if args.stats is not None:
        Path(str(args.stats).replace("{instance}", label)).write_text(json.dumps(node.stats(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
