"""``python -m fcu``: the autopilot process, against the vehicle on the bus, spoken to over MAVLink."""
# ruff: noqa: E402 (the BLAS threads are set before anything imports numpy)

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads (as the planner's worker runs: fcu/planner.py). The autopilot's
# matrices are small, and OpenBLAS's own threads spin on a 2-core machine: a 48-waypoint mission planned in a
# lockstep tick took 16 s of wall time against 1.7 s with one thread (loaded).
for _blas in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_blas, "1")

import argparse
import dataclasses
import functools
import json
import logging
import sys
import time
from pathlib import Path
from typing import NamedTuple

from bus.endpoints import endpoint_argument
from bus.process import (
    describe_instances,
    die_with_parent,
    log_vehicle,
    parse_instances,
    per_instance_path,
    pin_to_cpu,
    run_node,
    setup_logging,
    stop_on_signals,
)
from bus.session import VehicleKeys, client_config, loopback_config, open_session, zenoh_port
from bus.tick_phases import LOCKSTEP_SAMPLE_EVERY, TickPhases
from fcu import firmware
from fcu.core.autopilot import Autopilot
from fcu.core.controllers import CONTROLLER_NAMES, load_gains
from fcu.core.parameters import CONTROLLER_PARAM, CONTROLLERS, ParameterTable
from fcu.core.trajectory import MAX_TILT_DEG, TimeAllocation, feasibility, paper_trajectory
from fcu.flight_log import FlightLog
from fcu.mavlink.edge import MavlinkEdge
from fcu.mavlink.link import Endpoint, LinkError, SharedReceiver, UdpLinks, parse_endpoint
from fcu.node import LOCKSTEP_PHASES, AutopilotNode, AutopilotNodeSettings, VehicleAutopilot
from fcu.planner import MissionPlanner, VehiclePlans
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
    p.add_argument("--vehicles", default=None, metavar="I-J,K",
                   help="serve several vehicles in this one process (e.g. 0-7), one loop for all: each its own system "
                        "id, MAVLink ports, parameters and state directory; instead of --instance")
    p.add_argument("--zenoh-port", default=None, metavar="PORT[,PORT...]",
                   help="the vehicle process's port (default 17447 + the first instance); several: one per vehicle "
                        "process when the vehicles live in several")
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
    p.add_argument("--lockstep-link", choices=["local", "zenoh"], default="local",
                   help="lockstep: hand each tick over a unix socket when the other process is on this host "
                        "(bus/local_link.py; zenoh finds it and stays the fallback), or over zenoh only")
    p.add_argument("--gcs-port", default="14550", metavar="PORT[,PORT...]",
                   help="send to the ground station at 127.0.0.1:PORT (0: off); one port for every vehicle (as PX4 "
                        "SITL's instances share 14550) or one per vehicle")
    p.add_argument("--api-port", default=None, metavar="PORT[,PORT...]",
                   help="send to an API (MAVSDK) at 127.0.0.1:PORT (default 14540 + instance; 0: off); one port: the "
                        "first vehicle's, the others' following; or one per vehicle")
    p.add_argument("--mavlink", action="append", default=[], metavar="URL",
                   help="a further endpoint: udpin:127.0.0.1:PORT (listen) or udpout:127.0.0.1:PORT; repeatable; "
                        "with --vehicles PORT is the first vehicle's, the others' following")
    p.add_argument("--origin", type=parse_geo_point, default=DEFAULT_ORIGIN, metavar="LAT,LON,ALT",
                   help="geodetic point of the local frame's origin (default: PX4 SITL's, Zurich)")
    p.add_argument("--state-dir", type=Path, default=None,
                   help="parameters are kept here (default $XDG_STATE_HOME/quadsitl/<instance>); with --vehicles "
                        "DIR/<instance>, or {instance} where it says")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="flight logs served by log download and FTP (default <state dir>/log; {instance} as above)")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing: the 32-byte key as 64 hex digits (default <state dir>/signing.key if "
                        "present, e.g. set by SETUP_SIGNING); unsigned messages but HEARTBEAT/RADIO_STATUS are dropped")
    p.add_argument("--fly", choices=["paper"], default=None,
                   help="fly the paper's reference from vehicle time 0 at once, no arming (benchmarks, comparisons)")
    p.add_argument("--mission-planner", choices=["worker", "tick"], default="worker",
                   help="real time: plan mission paths in a worker process while the vehicle holds (worker, the "
                        "default), or in the loop's tick (tick: a long plan stalls the loop; for comparison)")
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


def _ports(text: str | None, instances: tuple[int, ...], default, what: str) -> dict[int, int]:
    """``--gcs-port`` / ``--api-port``: per instance. One value: ``default(value, offset)``; a list: one each."""
    if text is None:
        return {i: default(None, i) for i in instances}
    try:
        values = [int(v) for v in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{what} {text!r}: ports are numbers") from None
    if len(values) == 1:
        return {i: default(values[0], i - instances[0]) for i in instances}
    if len(values) != len(instances):
        raise ValueError(f"{what} {text!r}: one port, or one per vehicle ({len(instances)})")
    return dict(zip(instances, values))


def endpoints(args: argparse.Namespace, instance: int, instances: tuple[int, ...] | None = None) -> list[Endpoint]:
    """Vehicle ``instance``'s MAVLink endpoints (of the process's ``instances``)."""
    instances = instances or (instance,)
    gcs = _ports(args.gcs_port, instances, lambda port, offset: port, "--gcs-port")
    api = _ports(args.api_port, instances,
                 lambda port, offset: 14540 + instances[0] + offset if port is None else (port and port + offset),
                 "--api-port")
    out = [Endpoint("udpout", port) for port in (gcs[instance], api[instance]) if port]
    for url in args.mavlink:
        endpoint = parse_endpoint(url)
        out.append(Endpoint(endpoint.mode, endpoint.port + instances.index(instance)))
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


def _start_recorder(args: argparse.Namespace, spec, autopilot: Autopilot, state_dir: Path, instance: int,
                    instances: tuple[int, ...]):
    """The running Rerun recorder of ``--rerun`` for vehicle ``instance`` (a ``serve`` viewer's page URL
    printed), or None."""
    if spec is None:
        return None
    from fcu.rerun.recorder import make_recorder

    if len(instances) > 1:
        if spec.kind == "serve":
            raise ValueError("serve starts one viewer per autopilot: with --vehicles start one (gcs_tools sitl "
                             "--rerun serve does) and connect to it")
        if spec.kind == "save":
            spec = dataclasses.replace(spec, target=str(per_instance_path(Path(spec.target), instance, instances,
                                                                          "--rerun save:")))
    recorder, viewer = make_recorder(spec, instance, autopilot.vehicle, autopilot.params,
                                     recording_id=args.rerun_recording_id, home=state_dir / "rerun",
                                     instances=args.rerun_instances or ())
    if viewer is not None:
        log.info("rerun web viewer: open %s", viewer.url)
    return recorder.start()


def _state_dir(args: argparse.Namespace, instance: int, instances: tuple[int, ...]) -> Path:
    if args.state_dir is None:
        return default_state_dir(instance)
    if len(instances) > 1 and "{instance}" not in str(args.state_dir):
        return args.state_dir / str(instance)
    return per_instance_path(args.state_dir, instance, instances, "--state-dir")


def _log_dir(args: argparse.Namespace, state_dir: Path, instance: int, instances: tuple[int, ...]) -> Path:
    if args.log_dir is None:
        return state_dir / "log"
    if len(instances) > 1 and "{instance}" not in str(args.log_dir):
        return args.log_dir / str(instance)
    return per_instance_path(args.log_dir, instance, instances, "--log-dir")


def _zenoh_ports(args: argparse.Namespace, instances: tuple[int, ...]) -> list[int]:
    """The vehicle processes' ports to connect to: one per process, not per vehicle (each endpoint of a peer
    already connected is retried for ever: docs/field-notes.md, "Zenoh")."""
    if args.zenoh_port is None:
        return [zenoh_port(instances[0])]
    try:
        return [int(v) for v in str(args.zenoh_port).split(",")]
    except ValueError:
        raise ValueError(f"--zenoh-port {args.zenoh_port!r}: ports are numbers") from None


def _both(first, second):
    """A STATUSTEXT sink that hands each text to two (the Rerun recorder and the flight log)."""
    def sink(time_s: float, severity: int, text: str) -> None:
        first(time_s, severity, text)
        second(time_s, severity, text)

    return sink


class _Vehicle(NamedTuple):
    """What main builds per vehicle before the session opens."""

    instance: int
    autopilot: Autopilot
    params: ParameterTable
    links: UdpLinks
    state_dir: Path
    log_dir: Path


def _build_vehicle(args: argparse.Namespace, instance: int, instances: tuple[int, ...], vehicle, rates) -> _Vehicle:
    start_controller = args.controller or "hybrid"
    gains = {start_controller: load_gains(start_controller, args.gains)} if args.gains else None
    params = ParameterTable.with_gains(gains, start_controller)
    state_dir = _state_dir(args, instance, instances)
    log_dir = _log_dir(args, state_dir, instance, instances)
    state_dir.mkdir(parents=True, exist_ok=True)
    links = UdpLinks(endpoints(args, instance, instances), system_id=1 + instance)
    autopilot = Autopilot(vehicle, params, rates, TimeAllocation(args.allocation))
    if args.fly == "paper":
        trajectory = paper_trajectory(TimeAllocation(args.allocation))
        if instance == instances[0]:  # a mission beyond the rotor range is flown anyway, but said so first
            for warning in feasibility(trajectory, vehicle.gravity_m_s2).violations(vehicle.max_thrust_to_weight,
                                                                                     MAX_TILT_DEG):
                log.warning("mission: %s", warning)
        autopilot.fly_scripted(trajectory)
    return _Vehicle(instance, autopilot, params, links, state_dir, log_dir)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        instances = parse_instances(args.vehicles) if args.vehicles is not None else (args.instance,)
    except ValueError as exc:
        build_parser().error(str(exc))
    label = describe_instances(instances)
    setup_logging("fcu", label, args.verbose)
    die_with_parent()
    pin_to_cpu(args.cpu)
    stop = stop_on_signals()
    built: list[_Vehicle] = []
    try:
        rerun_spec = _rerun_spec(args)
        vehicle = load_vehicle(args.vehicle)
        # The physics rate is the vehicle's business; the autopilot only needs its own two.
        rates = LoopRates(physics_hz=args.attitude_hz, attitude_hz=args.attitude_hz, position_hz=args.position_hz)
        ports = _zenoh_ports(args, instances)
        for i in instances:
            built.append(_build_vehicle(args, i, instances, vehicle, rates))
    except (ConfigError, ValueError, LinkError, OSError) as exc:
        log.error("%s", exc)
        for b in built:
            b.links.close()
        return 2
    version = firmware.detect()  # once, at start: AUTOPILOT_VERSION says which build this is
    log.info("quadsitl %s", version.describe())
    frame = LocalFrame(args.origin)
    settings = AutopilotNodeSettings(args.state_timeout, local_link=args.lockstep_link == "local")
    config = client_config([args.zenoh_router]) if args.zenoh_router else \
        loopback_config([], [f"tcp/127.0.0.1:{port}" for port in ports])
    recorders, flight_logs = [], []
    receiver = SharedReceiver() if len(instances) > 1 else None  # one MAVLink receiver thread for all
    planner: MissionPlanner | None = None
    with open_session(config, args.zenoh_config) as session:
        vehicles = []
        try:
            for b in built:
                with log_vehicle(b.instance):
                    edge = MavlinkEdge(b.links, b.autopilot, frame, state_dir=b.state_dir,
                                       signing_key_path=per_instance_path(args.signing_key, b.instance, (b.instance,),
                                                                          "--signing-key"),
                                       firmware=version, log_dir=b.log_dir)
                    served = VehicleAutopilot(b.autopilot, edge, session, VehicleKeys(b.instance), settings,
                                               batched=len(instances) > 1)
                    edge.parameters.forward_to_vehicle = served.forward_to_vehicle
                    edge.send_failure_to_vehicle = served.send_motor_failure
                    try:
                        recorder = _start_recorder(args, rerun_spec, b.autopilot, b.state_dir, b.instance, instances)
                    except (RuntimeError, OSError, ValueError) as exc:
                        log.error("--rerun %s: %s", args.rerun, exc)
                        return 2
                    if recorder is not None:
                        recorders.append(recorder)
                        served.recorder = recorder
                    # One ULog per flight (SDLOG_MODE) where log download serves them; the STATUSTEXTs go in it too.
                    flight_log = served.flight_log = FlightLog(b.log_dir, b.params, origin=frame.origin,
                                                               software_version=version.git_hash or version.text,
                                                               position_period_s=1.0 / rates.position_hz).start()
                    flight_logs.append(flight_log)
                    edge.text_sink = _both(recorder.text, flight_log.text) if recorder is not None else flight_log.text
                    try:
                        edge.load_stored(time.time())
                    except ValueError as exc:
                        log.error("%s", exc)
                        return 2
                    if args.controller is not None and b.params.controller_name != args.controller:  # the flag wins
                        b.params.set(CONTROLLER_PARAM, CONTROLLERS.index(args.controller), on_ground=True)
                        b.autopilot.apply_parameters()
                vehicles.append(served)
            node = AutopilotNode(vehicles, session, settings, stop)
            if args.mission_planner == "worker":
                planner = MissionPlanner()  # its worker started when a vehicle first holds a mission in real time
                node.plans = VehiclePlans(planner, vehicles)
            if args.stats is not None:  # the lockstep tick's phases with the figures (bench loop)
                node.phases = TickPhases(LOCKSTEP_PHASES, LOCKSTEP_SAMPLE_EVERY)
            for served in vehicles:
                served.edge.links.on_receive = functools.partial(node.wake, served)
                served.edge.links.start(receiver)
            where = f"router:{args.zenoh_router}" if args.zenoh_router else args.zenoh_config or \
                ",".join(f"tcp/127.0.0.1:{port}" for port in ports)
            run_node(node.run, node.interrupt, node.ready, stop, lambda: _ready_line(vehicles, where, label),
                     node.log_report)
        finally:
            if planner is not None:
                planner.close()
            for served in vehicles:
                served.edge.save_signing_state(time.monotonic())
            if receiver is not None:
                receiver.close()
            for b in built:
                b.links.close()
            for recorder in recorders:
                recorder.close()
            for flight_log in flight_logs:
                flight_log.close()
    log.info("stopped after %d ticks (%d samples rejected)", node.ticks, node.rejected)
    if node.scheduler is not None:
        log.info("real-time loop: %s", node.scheduler.report().line())
    if args.stats is not None:
        Path(str(args.stats).replace("{instance}", label)).write_text(json.dumps(node.stats(), indent=2))
    return 0


def _ready_line(vehicles: list[VehicleAutopilot], where: str, label: str) -> str:
    if len(vehicles) == 1:
        v = vehicles[0]
        return (f"fcu instance={v.instance} controller={v.autopilot.params.controller_name} vehicle={where} "
                f"mavlink={v.edge.links.describe()} sysid={1 + v.instance}"
                + (f" rerun={v.recorder.where}" if v.recorder is not None else ""))
    per_vehicle = " ".join(f"mavlink[{v.instance}]={v.edge.links.describe().replace('(from :', '(from:').replace(' ', ',')}"
                           for v in vehicles)
    return (f"fcu vehicles={label} controller={vehicles[0].autopilot.params.controller_name} vehicle={where} "
            f"sysid={1 + vehicles[0].instance}..{1 + vehicles[-1].instance} {per_vehicle}")


if __name__ == "__main__":
    sys.exit(main())
