"""``python -m bus.router``: a zenoh router for vehicles and autopilots on different hosts.

Both sides run as zenoh clients of this router (``--zenoh-router tcp/ADDRESS:PORT`` on ``python -m
sim`` and ``python -m fcu``, or ``gcs_tools sitl --zenoh-router``); it forwards their samples and
keeps no state of its own, so it can be killed and restarted while they run: the clients find it
again within 100 ms of its start (bus.session.client_config). It listens only where it is told,
never on every interface, with scouting off (bus.session.router_config).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

import zenoh

from bus.endpoints import check_endpoint
from bus.process import die_with_parent
from bus.session import router_config

log = logging.getLogger("router")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bus.router", description=__doc__.splitlines()[0])
    p.add_argument("--listen", action="append", default=[], metavar="tcp/ADDRESS:PORT",
                   help="listen here (repeatable): an address of this host the clients reach, never 0.0.0.0")
    p.add_argument("--zenoh-config", type=Path, default=None,
                   help="a json5 router config instead (its mode must be router; --listen is then not used)")
    return p


def open_router(listen: list[str], config_file: Path | None = None) -> zenoh.Session:
    if config_file is not None:
        if not config_file.is_file():
            raise FileNotFoundError(f"{config_file}: no such zenoh config file")
        config = zenoh.Config.from_file(str(config_file))
        if json.loads(config.get_json("mode") or "null") != "router":
            raise ValueError(f"{config_file}: mode must be \"router\"")
    else:
        config = zenoh.Config.from_json5(json.dumps(router_config([check_endpoint(e) for e in listen])))
    return zenoh.open(config)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s router %(levelname)s %(message)s")
    die_with_parent()
    if not args.listen and args.zenoh_config is None:
        log.error("give --listen tcp/ADDRESS:PORT (an address of this host the clients reach) or --zenoh-config")
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    started = time.monotonic()
    try:
        session = open_router(args.listen, args.zenoh_config)
    except (ValueError, OSError, zenoh.ZError) as exc:
        log.error("%s", exc)
        return 2
    with session:
        where = " ".join(args.listen) if args.listen else str(args.zenoh_config)
        # Who comes and goes, in the log (SessionInfo.transports() panics in this zenoh binding: events only).
        listener = session.info.declare_transport_events_listener(_log_transport_event)
        log.info("router %s open in %.1f ms", session.zid(), 1000 * (time.monotonic() - started))
        print(f"READY router listen={where}", flush=True)
        stop.wait()
        listener.undeclare()
    return 0


def _log_transport_event(event: zenoh.TransportEvent) -> None:
    t = event.transport
    change = "connected" if event.kind == zenoh.SampleKind.PUT else "gone"
    log.info("%s %s %s", t.whatami, t.zid, change)


if __name__ == "__main__":
    sys.exit(main())
