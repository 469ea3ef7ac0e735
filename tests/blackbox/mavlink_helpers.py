"""Shared pieces of the MAVLink black-box tests: free ports, an emulator with a connected link, waits.

Every emulator runs on its own free loopback ports (zenoh TCP, the two MAVLink UDP links) with its
own state and log directories, and is stopped (process groups) even when the test fails; the tails
of its logs are printed then, so a failure shows what the autopilot said.
"""

from __future__ import annotations

import math
import socket
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from gcs_tools.client import LinkTimeoutError, Stamped, VehicleLink, connect
from gcs_tools.sitl.launcher import Emulator, EmulatorOptions

T = TypeVar("T")

READY_TIMEOUT_S = 20.0
CONNECT_TIMEOUT_S = 15.0


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class EmulatorSession:
    """A running emulator (one vehicle, instance 0) and a link to it on the API port."""

    emulator: Emulator
    link: VehicleLink
    directory: Path

    @property
    def gcs_url(self) -> str:
        """pymavlink URL of the second link (the one QGroundControl would use)."""
        return f"udpin:127.0.0.1:{self.emulator.gcs_port(0)}"

    @property
    def system_id(self) -> int:
        return Emulator.system_id(0)

    def log_tail(self, lines: int = 30) -> str:
        out = []
        for path in sorted((self.directory / "logs").glob("*.log")):
            text = path.read_text(errors="replace").splitlines()[-lines:]
            out.append(f"--- {path.name} (last {len(text)} lines)\n" + "\n".join(text))
        return "\n".join(out)


def emulator_options(directory: Path, *, lockstep: bool = True, speed: float = 0.0, start: str | None = None,
                     **options) -> EmulatorOptions:
    """Options for one vehicle on free ports with its state and logs under ``directory``."""
    return EmulatorOptions(vehicles=1, lockstep=lockstep, speed=speed, zenoh_base_port=free_tcp_port(),
                           gcs_base_port=free_udp_port(), api_base_port=free_udp_port(),
                           state_dir=directory / "state", log_dir=directory / "logs", start=start, **options)


@contextmanager
def running_emulator(directory: Path, *, lockstep: bool = True, speed: float = 0.0, start: str | None = None,
                     options: EmulatorOptions | None = None, heartbeat_period_s: float = 0.25,
                     **more) -> Iterator[EmulatorSession]:
    """Start an emulator (lockstep, as fast as possible by default), connect to it, yield the session;
    stop it on exit whatever happened (printing its log tails when the body raised)."""
    directory.mkdir(parents=True, exist_ok=True)
    options = options or emulator_options(directory, lockstep=lockstep, speed=speed, start=start, **more)
    emulator = Emulator(options)
    link: VehicleLink | None = None
    try:
        emulator.start()
        emulator.wait_ready(READY_TIMEOUT_S)
        link = connect(emulator.mavlink_url(), system_id=Emulator.system_id(0), timeout_s=CONNECT_TIMEOUT_S,
                       heartbeat_period_s=heartbeat_period_s)
        yield EmulatorSession(emulator, link, directory)
    except BaseException:
        print(EmulatorSession(emulator, link, directory).log_tail(), file=sys.stderr)  # type: ignore[arg-type]
        raise
    finally:
        if link is not None:
            link.close()
        emulator.stop()


def wait_until(condition: Callable[[], T], timeout_s: float, what: str, poll_s: float = 0.01) -> T:
    """The first truthy value of ``condition()``, polled every ``poll_s`` [s] (wall); LinkTimeoutError
    naming ``what`` after ``timeout_s``. For conditions on state the link already tracks (latest)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise LinkTimeoutError(f"{what}: not within {timeout_s:g} s")
        time.sleep(poll_s)


def wait_vehicle_time(link: VehicleLink, duration_s: float, timeout_s: float = 10.0) -> float:
    """Wait until the vehicle's clock (time_boot_ms) advanced ``duration_s`` [s]; returns the new time."""
    start = wait_until(link.vehicle_time_s, timeout_s, "vehicle time (time_boot_ms)")
    return wait_until(lambda: (t := link.vehicle_time_s()) is not None and t >= start + duration_s and t,
                      timeout_s, f"{duration_s:g} s of vehicle time")


def collect(link: VehicleLink, types: str | Iterable[str], vehicle_window_s: float,
            timeout_s: float = 10.0) -> list[Stamped]:
    """Every message of ``types`` received during ``vehicle_window_s`` [s] of vehicle time."""
    with link.subscribe(types) as sub:
        wait_vehicle_time(link, vehicle_window_s, timeout_s)
        return sub.drain()


def rate_hz(stamped: list[Stamped], clock: str = "vehicle") -> float:
    """Messages per second: on each message's own time_boot_ms (``"own"``), on the vehicle time when it
    arrived (``"vehicle"``, for messages without a timestamp such as HEARTBEAT), or on the wall clock."""
    def when(s: Stamped) -> float | None:
        return {"own": lambda: s.msg.time_boot_ms / 1000.0, "vehicle": lambda: s.vehicle_s,
                "wall": lambda: s.wall_s}[clock]()

    times = [t for t in map(when, stamped) if t is not None]
    if len(times) < 2 or times[-1] <= times[0]:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


def local_ned_m(link: VehicleLink) -> tuple[float, float, float]:
    """The latest LOCAL_POSITION_NED position (north, east, down) [m]; NaNs if none yet."""
    m = link.latest("LOCAL_POSITION_NED")
    return (math.nan, math.nan, math.nan) if m is None else (m.x, m.y, m.z)


def wait_position_ned(link: VehicleLink, target_ned_m: tuple[float | None, float | None, float | None],
                      tolerance_m: float, timeout_s: float):
    """The first LOCAL_POSITION_NED within ``tolerance_m`` of the target on each given axis (None: any)."""
    def close(m) -> bool:
        return all(t is None or abs(v - t) <= tolerance_m for v, t in zip((m.x, m.y, m.z), target_ned_m))

    try:
        return link.wait_for("LOCAL_POSITION_NED", close, timeout_s, include_latest=True)
    except LinkTimeoutError:
        raise LinkTimeoutError(f"position {target_ned_m} (+-{tolerance_m:g} m) not reached within {timeout_s:g} s; "
                               f"at {tuple(round(v, 2) for v in local_ned_m(link))}") from None


def run_with_timeout(coro_factory: Callable[[], object], timeout_s: float):
    """Run an async test body with ``asyncio.run`` bounded by ``timeout_s`` [s] (no pytest-asyncio)."""
    import asyncio

    async def bounded():
        return await asyncio.wait_for(coro_factory(), timeout_s)

    return asyncio.run(bounded())
