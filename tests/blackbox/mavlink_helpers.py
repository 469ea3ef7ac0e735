"""Shared pieces of the MAVLink black-box tests: a link to the plugin's emulator, waits on what the link sees.

The emulators come from the pytest plugin's fixtures (``emulator``, ``emulator_factory``,
``module_emulator_factory``): free loopback ports, their own state and log directories, stopped and
checked for leftovers even when the test fails, their log tails in a failed test's report. The waits
here wake on every message the link receives and re-check their condition; none sleeps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TypeVar

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import LinkTimeoutError, Stamped, VehicleLink, connect
from gcs_tools.sitl.pytest_plugin import EmulatedVehicle

T = TypeVar("T")

CONNECT_TIMEOUT_S = 15.0
GCS_HEARTBEAT_PERIOD_S = 0.25
ALL_MESSAGES = frozenset(cls.msgname for cls in mavlink.mavlink_map.values())


# A module-scoped fixture lives until its module's last test, whether that test uses it or not. An emulator in
# lockstep as fast as it goes keeps ticking on the ground meanwhile, about a core of this 2-core machine, under the
# module's flights on their own emulators (which then take up to twice as long).
_stops: dict[tuple[str, str], Callable[[], object]] = {}  # (module node id, fixture name) -> what ends it
last_users: dict[tuple[str, str], str] = {}  # (module node id, fixture name) -> the run's last test using it (conftest)


def stop_after_last_use(request: pytest.FixtureRequest, stop: Callable[[], object]) -> None:
    """From a module-scoped fixture: call ``stop`` (an emulator's, which also checks for leftovers) in the teardown
    of the last test of the run, in its order, that uses the fixture; if none does, the scope's end stops it."""
    assert request.scope == "module", "for module-scoped fixtures"
    _stops[(request.node.nodeid, request.fixturename)] = stop


def end_shared_fixtures_after(item: pytest.Item) -> None:
    """In ``item``'s teardown (conftest): end the shared fixtures whose last user it is."""
    module = item.getparent(pytest.Module)
    for key in [k for k in _stops if k[0] == (module.nodeid if module else "")]:
        if last_users.get(key) == item.nodeid:
            _stops.pop(key)()


def link_to(vehicle: EmulatedVehicle, url: str | None = None, **options) -> VehicleLink:
    """A client link to the emulator's API port, or to ``url`` (its second link, ``vehicle.gcs_url``), with
    ground-station heartbeats at 4 Hz; a context manager."""
    return connect(url or vehicle.mavlink_url, system_id=vehicle.system_id, timeout_s=CONNECT_TIMEOUT_S,
                   heartbeat_period_s=GCS_HEARTBEAT_PERIOD_S, **options)


@dataclass
class Session:
    """An emulator (one vehicle) and a link to it on the API port."""

    vehicle: EmulatedVehicle
    link: VehicleLink

    @property
    def gcs_url(self) -> str:
        """pymavlink URL of the second link (the one QGroundControl would use; ``gcs_link=True``)."""
        assert self.vehicle.gcs_url is not None, "started without gcs_link=True"
        return self.vehicle.gcs_url

    @property
    def system_id(self) -> int:
        return self.vehicle.system_id


@contextmanager
def session_with_home(vehicle: EmulatedVehicle) -> Iterator[Session]:
    """A :class:`Session` with ``vehicle`` once it announces its home (what a flight's fixture yields)."""
    with link_to(vehicle) as link:
        link.wait_for("HOME_POSITION", timeout_s=10.0, include_latest=True)
        yield Session(vehicle, link)


def wait_until(link: VehicleLink, condition: Callable[[], T], timeout_s: float, what: str) -> T:
    """The first truthy value of ``condition()``, checked now and after every message ``link`` receives
    (a condition on what the link tracks changes only then); LinkTimeoutError naming ``what`` after
    ``timeout_s`` [s] of wall time."""
    deadline = time.monotonic() + timeout_s
    with link.subscribe(ALL_MESSAGES, maxlen=1) as arrivals:  # only the wake-ups matter
        while True:
            value = condition()
            if value:
                return value
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise LinkTimeoutError(f"{what}: not within {timeout_s:g} s")
            arrivals.poll(left)


def wait_vehicle_time_reaches(link: VehicleLink, time_s: float, timeout_s: float = 10.0) -> float:
    """Wait until the vehicle's clock (time_boot_ms) reads at least ``time_s`` [s]; returns its reading."""
    wait_until(link, lambda: (t := link.vehicle_time_s()) is not None and t >= time_s, timeout_s,
               f"vehicle time {time_s:g} s (time_boot_ms)")
    return link.vehicle_time_s()


def wait_vehicle_time(link: VehicleLink, duration_s: float, timeout_s: float = 10.0) -> float:
    """Wait until the vehicle's clock (time_boot_ms) advanced ``duration_s`` [s]; returns its reading."""
    wait_until(link, lambda: link.vehicle_time_s() is not None, timeout_s, "vehicle time (time_boot_ms)")
    return wait_vehicle_time_reaches(link, link.vehicle_time_s() + duration_s, timeout_s)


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
