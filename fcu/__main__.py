"""``python -m fcu``: the autopilot process, against the vehicle on the bus, spoken to over MAVLink."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

from bus.endpoints import endpoint_argument
from bus.process import die_with_parent, pin_to_cpu, run_node, setup_logging, stop_on_signals
from bus.session import VehicleKeys, autopilot_config, client_config, open_session, zenoh_port
from fcu import firmware
from fcu.core.autopilot import Autopilot
from fcu.core.controllers import CONTROLLER_NAMES, load_gains
from fcu.core.parameters import CONTROLLER_PARAM, CONTROLLERS, ParameterTable
from fcu.core.trajectory import MAX_TILT_DEG, TimeAllocation, feasibility, paper_trajectory
from fcu.flight_log import FlightLog
from fcu.mavlink.edge import MavlinkEdge
from fcu.mavlink.link import Endpoint, LinkError, UdpLinks, parse_endpoint
from fcu.node import AutopilotNode, AutopilotNodeSettings
from quadrotor.config import ConfigError
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame, parse_geo_point
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates

log = logging.getLogger("fcu")


def default_state_dir(instance: int) -> Path:
    base = os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state"
    return Path(base) / "quadsitl" / str(instance)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fcu", description=__doc__)
    p.add_argument("--instance", type=int, default=0, help="vehicle i: MAVLink system id 1 + i, zenoh port 17447 + i")
    p.add_argument("--zenoh-port", type=int, default=None, help="the vehicle's port (default 17447 + instance)")
    zenoh = p.add_mutually_exclusive_group()
    zenoh.add_argument("--zenoh-config", type=Path, default=None, help="json5 zenoh config instead of the loopback default")
    zenoh.add_argument("--zenoh-router", type=endpoint_argument, default=None, metavar="tcp/ADDRESS:PORT",
                       help="a zenoh client of the router there (python -m bus.router) instead of the loopback default")
    p.add_argument("--vehicle", type=Path, default=None, help="the vehicle the controller assumes (TOML)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default=None,
                   help="controller at start (default: the stored FCU_CONTROLLER, else hybrid)")
    p.add_argument("--gains", type=Path, default=None, help="gains TOML (table per controller; default: shipped)")
    p.add_argument("--allocation", choices=[a.value for a in TimeAllocation], default=TimeAllocation.SNAP_OPTIMAL.value)
    p.add_argument("--attitude-hz", type=float, default=500.0)
    p.add_argument("--position-hz", type=float, default=100.0)
    p.add_argument("--state-timeout", type=float, default=0.05, help="real time: state age before commands stop [s]")
    p.add_argument("--gcs-port", type=int, default=14550, help="send to the ground station at 127.0.0.1:PORT (0: off)")
    p.add_argument("--api-port", type=int, default=None, help="send to an API (MAVSDK) at 127.0.0.1:PORT "
                   "(default 14540 + instance; 0: off)")
    p.add_argument("--mavlink", action="append", default=[], metavar="URL",
                   help="a further endpoint: udpin:127.0.0.1:PORT (listen) or udpout:127.0.0.1:PORT; repeatable")
    p.add_argument("--origin", type=parse_geo_point, default=DEFAULT_ORIGIN, metavar="LAT,LON,ALT",
                   help="geodetic point of the local frame's origin (default: PX4 SITL's, Zurich)")
    p.add_argument("--state-dir", type=Path, default=None,
                   help="parameters are kept here (default $XDG_STATE_HOME/quadsitl/<instance>)")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="flight logs served by log download and FTP (default <state dir>/log)")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing: the 32-byte key as 64 hex digits (default <state dir>/signing.key if "
                        "present, e.g. set by SETUP_SIGNING); unsigned messages but HEARTBEAT/RADIO_STATUS are dropped")
    p.add_argument("--fly", choices=["paper"], default=None,
                   help="fly the paper's reference from vehicle time 0 at once, no arming (benchmarks, comparisons)")
    p.add_argument("--stats", type=Path, default=None, help="write loop figures (ticks, jitter) as JSON here on exit")
    p.add_argument("--rerun", default="off", metavar="SPEC",
                   help="live telemetry: off, save:FILE.rrd, connect:URL (a viewer's gRPC URL on 127.0.0.1), or serve "
                        "(start a web viewer on 127.0.0.1 and print its page's URL; serve:GRPC_PORT:WEB_PORT)")
    p.add_argument("--rerun-recording-id", default=None, metavar="ID",
                   help="share one Rerun recording with other autopilots (sitl gives all vehicles one id)")
    p.add_argument("--rerun-instances", default=None, metavar="I,J,...",
                   help="the vehicles of that shared recording, for its layout (default: this instance)")
    p.add_argument("--cpu", type=int, default=None, help="run on this core only (sitl pins a lockstep pair together)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def endpoints(args: argparse.Namespace) -> list[Endpoint]:
    out = []
    api_port = 14540 + args.instance if args.api_port is None else args.api_port
    for port in (args.gcs_port, api_port):
        if port:
            out.append(Endpoint("udpout", port))
    out += [parse_endpoint(url) for url in args.mavlink]
    return out


def _rerun_spec(args: argparse.Namespace):
    """The parsed ``--rerun`` (None when off: rerun is then not even imported, it costs 0.3 s at start)."""
    if args.rerun == "off":
        return None
    from fcu.rerun.spec import parse_spec

    instances = None
    if args.rerun_instances:
        instances = tuple(int(i) for i in args.rerun_instances.split(","))
    args.rerun_instances = instances
    return parse_spec(args.rerun)


def _start_recorder(args: argparse.Namespace, spec, autopilot: Autopilot, state_dir: Path):
    """The running Rerun recorder of ``--rerun`` (a ``serve`` viewer's page URL printed), or None."""
    if spec is None:
        return None
    from fcu.rerun.recorder import make_recorder

    recorder, viewer = make_recorder(spec, args.instance, autopilot.vehicle, autopilot.params,
                                     recording_id=args.rerun_recording_id, home=state_dir / "rerun",
                                     instances=args.rerun_instances or ())
    if viewer is not None:
        log.info("rerun web viewer: open %s", viewer.url)
    return recorder.start()


def _both(first, second):
    """A STATUSTEXT sink that hands each text to two (the Rerun recorder and the flight log)."""
    def sink(time_s: float, severity: int, text: str) -> None:
        first(time_s, severity, text)
        second(time_s, severity, text)

    return sink


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("fcu", args.instance, args.verbose)
    die_with_parent()
    pin_to_cpu(args.cpu)
    stop = stop_on_signals()
    state_dir = args.state_dir or default_state_dir(args.instance)
    try:
        rerun_spec = _rerun_spec(args)
        vehicle = load_vehicle(args.vehicle)
        start_controller = args.controller or "hybrid"
        gains = {start_controller: load_gains(start_controller, args.gains)} if args.gains else None
        params = ParameterTable.with_gains(gains, start_controller)
        # The physics rate is the vehicle's business; the autopilot only needs its own two.
        rates = LoopRates(physics_hz=args.attitude_hz, attitude_hz=args.attitude_hz, position_hz=args.position_hz)
        links = UdpLinks(endpoints(args), system_id=1 + args.instance)
        state_dir.mkdir(parents=True, exist_ok=True)
    except (ConfigError, ValueError, LinkError, OSError) as exc:
        log.error("%s", exc)
        return 2
    autopilot = Autopilot(vehicle, params, rates, TimeAllocation(args.allocation))
    if args.fly == "paper":
        trajectory = paper_trajectory(TimeAllocation(args.allocation))
        # A mission beyond the rotor range is flown anyway, but said so before the vehicle moves.
        for warning in feasibility(trajectory, vehicle.gravity_m_s2).violations(vehicle.max_thrust_to_weight,
                                                                                 MAX_TILT_DEG):
            log.warning("mission: %s", warning)
        autopilot.fly_scripted(trajectory)
    keys = VehicleKeys(args.instance)
    port = args.zenoh_port or zenoh_port(args.instance)
    frame = LocalFrame(args.origin)
    version = firmware.detect()  # once, at start: AUTOPILOT_VERSION says which build this is
    log.info("quadsitl %s", version.describe())
    with open_session(client_config([args.zenoh_router]) if args.zenoh_router else autopilot_config(args.instance, port),
                      args.zenoh_config) as session:
        log_dir = args.log_dir or state_dir / "log"
        edge = MavlinkEdge(links, autopilot, frame, state_dir=state_dir, signing_key_path=args.signing_key,
                           firmware=version, log_dir=log_dir)
        node = AutopilotNode(autopilot, edge, session, keys, AutopilotNodeSettings(args.state_timeout), stop)
        edge.parameters.forward_to_vehicle = node.forward_to_vehicle
        edge.send_failure_to_vehicle = node.send_motor_failure
        links.on_receive = node.wake
        try:
            recorder = _start_recorder(args, rerun_spec, autopilot, state_dir)
        except (RuntimeError, OSError, ValueError) as exc:
            log.error("--rerun %s: %s", args.rerun, exc)
            links.close()
            return 2
        if recorder is not None:
            node.recorder = recorder
        # One ULog per flight (SDLOG_MODE) where log download serves them; the STATUSTEXTs go in it too.
        flight_log = node.flight_log = FlightLog(log_dir, params, origin=frame.origin,
                                                 software_version=version.git_hash or version.text,
                                                 position_period_s=1.0 / rates.position_hz).start()
        edge.text_sink = _both(recorder.text, flight_log.text) if recorder is not None else flight_log.text
        try:
            edge.load_stored(time.time())
        except ValueError as exc:
            log.error("%s", exc)
            return 2
        if args.controller is not None and params.controller_name != args.controller:  # the flag wins
            params.set(CONTROLLER_PARAM, CONTROLLERS.index(args.controller), on_ground=True)
            autopilot.apply_parameters()
        links.start()
        where = f"router:{args.zenoh_router}" if args.zenoh_router else args.zenoh_config or f"tcp/127.0.0.1:{port}"
        try:
            run_node(node.run, node.interrupt, node.ready, stop,
                     lambda: f"fcu instance={args.instance} controller={params.controller_name} "
                             f"vehicle={where} mavlink={links.describe()} sysid={1 + args.instance}"
                             + (f" rerun={recorder.where}" if recorder is not None else ""))
        finally:
            edge.save_signing_state(time.monotonic())
            links.close()
            if recorder is not None:
                recorder.close()
            flight_log.close()
    log.info("stopped after %d ticks (%d samples rejected)", node.ticks, node.rejected)
    if node.scheduler is not None:
        log.info("real-time loop: %s", node.scheduler.report().line())
    if args.stats is not None:
        args.stats.write_text(json.dumps(node.stats(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
