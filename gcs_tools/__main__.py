"""``python -m gcs_tools COMMAND``: the ground-station tools and studies.

Each command lives in its own module with ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "demo": ("gcs_tools.demo", "fly the paper's mission over MAVLink end to end (upload, arm, fly, land) and report"),
    "compare": ("gcs_tools.compare", "fly the four controllers on the paper's mission and compare them"),
    "tune": ("gcs_tools.tune", "tune each controller's gains by differential evolution (ITAE)"),
    "bench": ("gcs_tools.bench", "benchmarks that print their figures"),
    "sitl": ("gcs_tools.sitl", "start emulated vehicles (vehicle + autopilot processes) until Ctrl-C"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_tools", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    # Import only the command asked for (each pulls in its own heavy libraries); all for help.
    wanted = [argv[0]] if argv and argv[0] in COMMANDS else list(COMMANDS)
    modules = {}
    for name, (module_name, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name in wanted:
            modules[name] = importlib.import_module(module_name)
            modules[name].add_arguments(sub_parser)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
