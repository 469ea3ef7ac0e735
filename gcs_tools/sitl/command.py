"""``python -m gcs_tools sitl``: start vehicle and autopilot processes, say where they listen, stop on Ctrl-C."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from pathlib import Path

from bus.endpoints import endpoint_argument
from fcu.core.controllers import CONTROLLER_NAMES
from gcs_tools.sitl.launcher import DEFAULT_VEHICLES_PER_PROCESS, Emulator, EmulatorOptions
from quadrotor.scenario import CASE_II, SCENARIO_NAMES, describe


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", type=int, default=1, help="instances 0..N-1 (zenoh port 17447 + i)")
    parser.add_argument("--vehicles-per-process", type=int, default=None,
                        help="vehicles one vehicle process and one autopilot process serve (default "
                             f"{DEFAULT_VEHICLES_PER_PROCESS}; 1: a pair of processes per vehicle)")
    parser.add_argument("--lockstep", action="store_true", help="vehicles advance only when the autopilot answered")
    parser.add_argument("--speed", type=float, default=0.0, help="lockstep pace, x real time (0: as fast as possible)")
    parser.add_argument("--controller", choices=CONTROLLER_NAMES, default=None,
                        help="the controller at start (default: each autopilot's stored FCU_CONTROLLER, else hybrid)")
    parser.add_argument("--disturbance", choices=SCENARIO_NAMES, default="none",
                        help=f"the vehicles' case (quadrotor.scenario): case-ii = {describe(CASE_II).replace('%', '%%')}")
    parser.add_argument("--duration", type=float, default=None, help="stop after this much vehicle time [s]")
    parser.add_argument("--ready-timeout", type=float, default=10.0)
    parser.add_argument("--zenoh-router", type=endpoint_argument, default=None, metavar="tcp/ADDRESS:PORT",
                        help="vehicles and autopilots as zenoh clients of the router there (python -m bus.router), "
                             "e.g. on another host, instead of the loopback links")
    parser.add_argument("--rerun", default="off", metavar="SPEC",
                        help="telemetry of every vehicle in one Rerun recording: off, save:FILE.rrd (one file per "
                             "vehicle, FILE-<i>.rrd when several; open them together), connect:URL, or serve (one "
                             "web viewer on 127.0.0.1 for all; serve:GRPC_PORT:WEB_PORT)")


def _rerun_option(spec_text: str, vehicles: int) -> tuple[str | None, object]:
    """The autopilots' --rerun and the spec (``serve``: one viewer started here, each autopilot connects)."""
    if spec_text == "off":
        return None, None
    from fcu.rerun.spec import grpc_url, parse_spec

    spec = parse_spec(spec_text)
    if spec.kind == "save" and vehicles > 1:
        path = Path(spec.target)
        return f"save:{path.with_name(f'{path.stem}-{{instance}}{path.suffix}')}", spec
    if spec.kind == "serve":
        return f"connect:{grpc_url(spec.grpc_port)}", spec
    return spec_text, spec


def run(args: argparse.Namespace) -> int:
    try:
        rerun, spec = _rerun_option(args.rerun, args.vehicles)
    except ValueError as exc:
        print(f"sitl: {exc}", file=sys.stderr)
        return 2
    if args.vehicles < 1 or (args.vehicles_per_process is not None and args.vehicles_per_process < 1):
        print("sitl: --vehicles and --vehicles-per-process must be at least 1", file=sys.stderr)
        return 2
    options = EmulatorOptions(vehicles=args.vehicles, vehicles_per_process=args.vehicles_per_process,
                              lockstep=args.lockstep, speed=args.speed,
                              controller=args.controller, disturbance=args.disturbance, duration_s=args.duration,
                              rerun=rerun, zenoh_router=args.zenoh_router)
    with contextlib.ExitStack() as stack:
        if spec is not None and spec.kind == "serve":
            from fcu.__main__ import default_state_dir
            from fcu.rerun.viewer import WebViewer

            home = default_state_dir(0).parent / "rerun-viewer"  # its config (analytics off), data, cache
            try:
                viewer = stack.enter_context(WebViewer(spec.grpc_port, spec.web_port, home))
            except RuntimeError as exc:
                print(f"sitl: {exc}", file=sys.stderr)
                return 1
            print(f"sitl: Rerun web viewer on 127.0.0.1: open {viewer.url}", flush=True)
        return _run(args, options)


def _run(args: argparse.Namespace, options: EmulatorOptions) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    emulator = Emulator(options)
    started = time.monotonic()
    emulator.start()
    try:
        try:
            emulator.wait_ready(args.ready_timeout)
        except TimeoutError as exc:
            print(f"sitl: {exc}", file=sys.stderr)
            return 1
        print(f"sitl: {args.vehicles} vehicle(s) ready in {time.monotonic() - started:.2f} s")
        for child in emulator.children:
            which = ",".join(str(i) for i in child.instances)
            print(f"  {child.name}[{which}] pid {child.process.pid}: {child.ready_line}")
        print("Ctrl-C stops everything.", flush=True)
        sims = [c for c in emulator.children if c.name == "sim"]
        while not stop.is_set():
            failed = [c for c in emulator.children if c.process.poll() not in (None, 0)]
            if failed:
                names = ", ".join(f"{c.name}[{c.instance}] (exit {c.process.returncode})" for c in failed)
                print(f"sitl: {names} failed; stopping", file=sys.stderr)
                return 1
            if all(c.process.poll() is not None for c in sims):
                print("sitl: every vehicle finished its flight")
                break
            stop.wait(0.1)
        return 0
    finally:
        exits = emulator.stop(grace_s=15.0 if options.rerun else 1.0)  # a recorder flushes before its fcu exits
        print(f"sitl: stopped {len(exits)} processes in {max(exits.values(), default=0.0):.2f} s", flush=True)
