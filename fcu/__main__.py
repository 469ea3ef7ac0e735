"""``python -m fcu``: the autopilot process, flying the paper's mission against the vehicle on the bus."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from bus.process import die_with_parent, pin_to_cpu, run_node, setup_logging, stop_on_signals
from bus.session import VehicleKeys, autopilot_config, open_session, zenoh_port
from fcu.core import paper_mission
from fcu.core.controllers import CONTROLLER_NAMES, load_gains, make_controller
from fcu.core.loop import ControlLoop
from fcu.core.mixer import Mixer
from fcu.core.trajectory import MAX_TILT_DEG, TimeAllocation, feasibility
from fcu.node import AutopilotNode, AutopilotNodeSettings
from quadrotor.config import ConfigError
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates

log = logging.getLogger("fcu")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fcu", description=__doc__)
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--zenoh-port", type=int, default=None, help="the vehicle's port (default 17447 + instance)")
    p.add_argument("--zenoh-config", type=Path, default=None, help="json5 zenoh config instead of the loopback default")
    p.add_argument("--vehicle", type=Path, default=None, help="the vehicle the controller assumes (TOML)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default="hybrid")
    p.add_argument("--gains", type=Path, default=None, help="gains TOML (table per controller; default: shipped)")
    p.add_argument("--allocation", choices=[a.value for a in TimeAllocation], default=TimeAllocation.SNAP_OPTIMAL.value)
    p.add_argument("--attitude-hz", type=float, default=500.0)
    p.add_argument("--position-hz", type=float, default=100.0)
    p.add_argument("--state-timeout", type=float, default=0.05, help="real time: state age before commands stop [s]")
    p.add_argument("--stats", type=Path, default=None, help="write loop figures (ticks, jitter) as JSON here on exit")
    p.add_argument("--cpu", type=int, default=None, help="run on this core only (sitl pins a lockstep pair together)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("fcu", args.instance, args.verbose)
    die_with_parent()
    pin_to_cpu(args.cpu)
    stop = stop_on_signals()
    try:
        vehicle = load_vehicle(args.vehicle)
        gains = load_gains(args.controller, args.gains)
        # The physics rate is the vehicle's business; the autopilot only needs its own two.
        rates = LoopRates(physics_hz=args.attitude_hz, attitude_hz=args.attitude_hz, position_hz=args.position_hz)
        controller = make_controller(args.controller, vehicle, gains)
    except (ConfigError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    trajectory = paper_mission.paper_trajectory(TimeAllocation(args.allocation))
    # A mission beyond the rotor range is flown anyway, but said so before the vehicle moves.
    report = feasibility(trajectory, vehicle.gravity_m_s2)
    for warning in report.violations(vehicle.max_thrust_to_weight, MAX_TILT_DEG):
        log.warning("mission: %s", warning)
    loop = ControlLoop(controller, Mixer(vehicle), rates)
    keys = VehicleKeys(args.instance)
    port = args.zenoh_port or zenoh_port(args.instance)
    with open_session(autopilot_config(args.instance, port), args.zenoh_config) as session:
        node = AutopilotNode(loop, trajectory, session, keys, AutopilotNodeSettings(args.state_timeout), stop)
        run_node(node.run, node.interrupt, node.ready, stop,
                 lambda: f"fcu instance={args.instance} controller={args.controller} vehicle=tcp/127.0.0.1:{port}")
    log.info("stopped after %d ticks (%d samples rejected)", node.ticks, node.rejected)
    if node.scheduler is not None:
        log.info("real-time loop: %s", node.scheduler.report().line())
    if args.stats is not None:
        args.stats.write_text(json.dumps(node.stats(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
