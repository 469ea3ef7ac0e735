"""``python -m gcs_tools bench-mavlink``: how fast the autopilot's MAVLink edge answers, in real time.

Starts one emulated vehicle in real time (no lockstep) on free loopback ports and prints, never
asserts: the time to upload a long mission (target < 1 s for 500 items), the COMMAND_ACK latency
(target < 20 ms), and two baselines measured in the same run so the figures can be read against
the machine: a raw UDP echo through another process, and a PARAM_REQUEST_READ round trip through
the autopilot (its input is handled once per control tick).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gcs_tools.bench import follow, offboard, transfers
from gcs_tools.client import PlanItem, VehicleLink, connect, mavlink
from gcs_tools.sitl.launcher import Emulator, EmulatorOptions, free_port
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

_ECHO_SERVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    data, peer = s.recvfrom(2048)
    if data == b"stop":
        break
    s.sendto(data, peer)
"""


class OutOfTimeError(Exception):
    """The overall time bound was reached."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--items", type=int, default=500, help="mission items per upload (default 500)")
    parser.add_argument("--uploads", type=int, default=5, help="uploads to time (default 5)")
    parser.add_argument("--commands", type=int, default=200, help="commands / round trips to time (default 200)")
    parser.add_argument("--max-time", type=float, default=120.0, help="bound on the whole run, wall seconds")
    parser.add_argument("--controller", default="hybrid", help="the autopilot's controller (default hybrid)")
    parser.add_argument("--log-dir", type=Path, default=None, help="keep the processes' logs here")
    sub = parser.add_subparsers(dest="bench", metavar="transfers|offboard|follow", required=False)
    transfers.add_arguments(sub.add_parser("transfers", help="download speed of a log and a file (FTP), "
                                           "lockstep and real time"))
    offboard.add_arguments(sub.add_parser("offboard", help="offboard tracking per controller, setpoint latency, "
                                          "loop period error with a setpoint stream"))
    follow.add_arguments(sub.add_parser("follow", help="follow-me: tracking per controller in-process and on the "
                                        "processes, its CPU per tick"))




def _percentiles_ms(samples_s: list[float]) -> str:
    if not samples_s:
        return "no samples"
    ms = sorted(1000.0 * s for s in samples_s)
    p99 = ms[min(len(ms) - 1, math.ceil(0.99 * len(ms)) - 1)]
    return f"p50 {statistics.median(ms):7.3f} ms  p99 {p99:7.3f} ms  max {ms[-1]:7.3f} ms  (n={len(ms)})"


class _Bench:
    def __init__(self, deadline: float) -> None:
        self.deadline = deadline

    def check(self) -> None:
        if time.monotonic() > self.deadline:
            raise OutOfTimeError

    def udp_echo(self, n: int) -> list[float]:
        """Round trips of a 64-byte datagram through a separate Python process on loopback."""
        server = subprocess.Popen([sys.executable, "-c", _ECHO_SERVER], stdout=subprocess.PIPE, text=True)
        try:
            port = int(server.stdout.readline())
            samples = []
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.settimeout(1.0)
                payload = b"x" * 64
                for _ in range(n):
                    self.check()
                    t0 = time.perf_counter()
                    s.sendto(payload, ("127.0.0.1", port))
                    s.recvfrom(2048)
                    samples.append(time.perf_counter() - t0)
                s.sendto(b"stop", ("127.0.0.1", port))
            return samples
        finally:
            try:
                server.wait(2.0)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait(2.0)

    def param_read(self, link: VehicleLink, n: int) -> list[float]:
        samples = []
        for _ in range(n):
            self.check()
            t0 = time.perf_counter()
            link.param_get_index(0, timeout_s=1.0, retries=0)
            samples.append(time.perf_counter() - t0)
        return samples

    def command_ack(self, link: VehicleLink, n: int) -> tuple[list[float], int]:
        """SET_MESSAGE_INTERVAL(ATTITUDE, default): harmless, answered by the autopilot itself."""
        samples, refused = [], 0
        for _ in range(n):
            self.check()
            t0 = time.perf_counter()
            result = link.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
            samples.append(time.perf_counter() - t0)
            refused += result != 0
        return samples, refused

    def uploads(self, link: VehicleLink, items: list[PlanItem], n: int) -> list[float]:
        samples = []
        for _ in range(n):
            self.check()
            t0 = time.perf_counter()
            link.upload_mission(items, timeout_s=max(1.0, self.deadline - time.monotonic()))
            samples.append(time.perf_counter() - t0)
        return samples


def _grid_mission(count: int) -> list[PlanItem]:
    """``count`` waypoints on a 10 m grid around the default origin, 10 m up."""
    frame = LocalFrame(DEFAULT_ORIGIN)
    side = max(1, math.ceil(math.sqrt(count)))
    items = []
    for i in range(count):
        p = frame.geodetic_from_enu((10.0 * (i % side), 10.0 * (i // side), 10.0))
        items.append(PlanItem.waypoint(p.lat_deg, p.lon_deg, 10.0))
    return items


def run(args: argparse.Namespace) -> int:
    if getattr(args, "bench", None) == "transfers":
        return transfers.run(args)
    if getattr(args, "bench", None) == "offboard":
        return offboard.run(args)
    if getattr(args, "bench", None) == "follow":
        return follow.run(args)
    started = time.monotonic()
    bench = _Bench(started + args.max_time)
    print(f"bench-mavlink: {platform.python_implementation()} {platform.python_version()}, "
          f"{os.cpu_count()} cores, loopback UDP, autopilot in real time (no lockstep)")
    with tempfile.TemporaryDirectory(prefix="bench_mavlink_") as tmp:
        directory = Path(tmp)
        options = EmulatorOptions(lockstep=False, controller=args.controller, zenoh_base_port=free_port("tcp"),
                                  gcs_base_port=free_port("udp"), api_base_port=free_port("udp"),
                                  state_dir=directory / "state", log_dir=args.log_dir or directory / "logs", start="0,0,0")
        emulator = Emulator(options)
        try:
            emulator.start()
            print(f"  emulator ready in {emulator.wait_ready(20.0):.2f} s")
            with connect(emulator.mavlink_url(), system_id=Emulator.system_id(0), timeout_s=15.0) as link:
                link.wait_for("LOCAL_POSITION_NED", timeout_s=5.0, include_latest=True)
                print(f"  baseline: UDP echo via another process    {_percentiles_ms(bench.udp_echo(args.commands))}")
                print(f"  baseline: PARAM_REQUEST_READ round trip   {_percentiles_ms(bench.param_read(link, args.commands))}")
                acks, refused = bench.command_ack(link, args.commands)
                print(f"  COMMAND_ACK (SET_MESSAGE_INTERVAL)        {_percentiles_ms(acks)}   target p99 < 20 ms"
                      + (f"  ({refused} not ACCEPTED)" if refused else ""))
                times = bench.uploads(link, _grid_mission(args.items), args.uploads)
                print(f"  mission upload, {args.items} items              median {statistics.median(times):.3f} s  "
                      f"max {max(times):.3f} s  over {len(times)} runs   target < 1 s")
                per_item_ms = 1000.0 * statistics.median(times) / max(args.items, 1)
                print(f"  (= {per_item_ms:.2f} ms per item round trip)")
        except OutOfTimeError:
            print(f"  stopped: the run reached its bound of {args.max_time:g} s", file=sys.stderr)
            return 1
        except Exception as exc:  # a person at the terminal: say what failed, keep the figures printed so far
            print(f"  failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
        finally:
            emulator.stop()
    print(f"  total {time.monotonic() - started:.1f} s")
    return 0
