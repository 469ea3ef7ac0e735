"""``python -m gcs_tools COMMAND``: the ground-station tools and studies.

Each command lives in a module with ``add_arguments(parser)`` and ``run(args) -> int``, or, where
several share one (``module:name``), ``add_<name>_arguments`` and ``run_<name>``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "demo": ("gcs_tools.demo", "fly the paper's mission over MAVLink end to end (upload, arm, fly, land) and report"),
    "compare": ("gcs_tools.studies.compare", "fly the four controllers on the paper's mission and compare them"),
    "tune": ("gcs_tools.studies.tune", "tune each controller's gains by differential evolution (ITAE)"),
    "bench": ("gcs_tools.bench.speed", "benchmarks that print their figures"),
    "sitl": ("gcs_tools.sitl.command", "start emulated vehicles (vehicle + autopilot processes) until Ctrl-C"),
    "bench-handover": ("gcs_tools.bench.handover", "the floor of a lockstep hand-over: zenoh, unix sockets, shared memory (prints figures)"),
    "bench-planning": ("gcs_tools.bench.planning", "what planning a mission costs, and what it does to a real-time loop (prints figures)"),
    "bench-mavlink": ("gcs_tools.bench.mavlink", "time the autopilot's MAVLink answers in real time (prints figures)"),
    "bench-robustness": ("gcs_tools.bench.robustness", "flood, fuzz and lossy-link figures of the MAVLink edge"),
    "upload": ("gcs_tools.client.cli:upload", "upload a mission (.plan, WPL 110 or local x y z [yaw] lines)"),
    "download": ("gcs_tools.client.cli:download", "download the vehicle's mission (print it, or to .plan / WPL)"),
    "clear": ("gcs_tools.client.cli:clear", "clear the vehicle's mission"),
    "fly": ("gcs_tools.client.cli:fly", "upload, arm, fly the mission to its landing, print a summary"),
    "monitor": ("gcs_tools.client.cli:monitor", "a live terminal view of mode, position, attitude, errors, rotors"),
    "param": ("gcs_tools.client.cli:param", "parameters: list, get, set, save, load"),
    "paper-mission": ("gcs_tools.client.cli:paper_mission", "write the paper's mission as .plan and WPL"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_tools", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    # Import only the command asked for (each pulls in its own heavy libraries); all for help.
    wanted = [argv[0]] if argv and argv[0] in COMMANDS else list(COMMANDS)
    runners = {}
    for name, (target, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name in wanted:
            module_name, _, function = target.partition(":")
            module = importlib.import_module(module_name)
            getattr(module, f"add_{function}_arguments" if function else "add_arguments")(sub_parser)
            runners[name] = getattr(module, f"run_{function}" if function else "run")
    args = parser.parse_args(argv)
    try:
        return int(runners[args.command](args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
