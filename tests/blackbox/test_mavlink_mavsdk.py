"""The autopilot as MAVSDK 4.1 sees it (the ctypes library, ``mavsdk.asyncio``): connect, telemetry,
parameters, missions, and flights, exactly as a user's MAVSDK script would do them.

Each test body is async, run by ``asyncio.run`` under a bound (no pytest-asyncio). One emulator
(``module_emulator_factory``, lockstep paced at real time: it lives on through the flights at a
fraction of a core) is shared by the ground tests; each flight gets a fresh one (``emulator_factory``,
lockstep as fast as possible).
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import TypeVar

import pytest
from mavlink_helpers import link_to, run_with_timeout
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from gcs_tools.client import mavlink
from gcs_tools.sitl.pytest_plugin import EmulatedVehicle
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

T = TypeVar("T")
FRAME = LocalFrame(DEFAULT_ORIGIN)
TEST_BOUND_S = 25.0  # wall, per test body
pytestmark = pytest.mark.timeout(60)


async def first(stream: AsyncIterator[T], predicate: Callable[[T], bool], timeout_s: float, what: str,
                now: Callable[[], Awaitable[T]] | None = None) -> T:
    """The first value of a MAVSDK subscription for which ``predicate`` holds; TimeoutError naming ``what``.
    MAVSDK calls some subscriptions (flight mode, armed, landed state) only on a change: ``now`` (the
    plugin's getter) is checked once the subscription is in place, so a change just before is not missed."""
    import asyncio

    async def scan() -> T:
        async for value in stream:
            if predicate(value):
                return value
        raise AssertionError(f"{what}: the stream ended")

    task = asyncio.ensure_future(scan())
    try:
        await asyncio.sleep(0.05)  # the generator has subscribed
        if now is not None and not task.done():
            value = await now()
            if predicate(value):
                return value
        return await asyncio.wait_for(task, timeout_s)
    except TimeoutError:
        raise TimeoutError(f"{what}: not within {timeout_s:g} s") from None
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await stream.aclose()


class Drone:
    """One MAVSDK instance connected to the emulator's API port, with the plugins the tests use."""

    def __init__(self, m: Mavsdk, system) -> None:
        self.mavsdk = m
        self.system = system
        self.action = ActionAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)
        self.mission = MissionAsync(system)
        self.mission_raw = MissionRawAsync(system)

    async def wait_mode(self, mode: FlightMode, timeout_s: float, what: str = "") -> FlightMode:
        return await first(self.telemetry.subscribe_flight_mode(), lambda m: m == mode, timeout_s,
                           what or f"flight mode {mode.name}", now=self.telemetry.flight_mode)

    async def wait_armed(self, armed: bool, timeout_s: float, what: str = "") -> bool:
        return await first(self.telemetry.subscribe_armed(), lambda a: a == armed, timeout_s,
                           what or ("armed" if armed else "disarmed"), now=self.telemetry.armed)

    async def wait_in_air(self, in_air: bool, timeout_s: float) -> bool:
        return await first(self.telemetry.subscribe_in_air(), lambda a: a == in_air, timeout_s,
                           "in air" if in_air else "on the ground", now=self.telemetry.in_air)

    async def wait_landed_state(self, state: LandedState, timeout_s: float, what: str = "") -> LandedState:
        return await first(self.telemetry.subscribe_landed_state(), lambda s: s == state, timeout_s,
                           what or f"landed state {state.name}", now=self.telemetry.landed_state)

    async def vehicle_time_s(self, timeout_s: float = 3.0) -> float:
        """The vehicle's clock [s]: the next ATTITUDE's time_boot_ms (MAVSDK's ``timestamp_us``)."""
        a = await first(self.telemetry.subscribe_attitude_euler(), lambda a: True, timeout_s, "ATTITUDE")
        return a.timestamp_us / 1e6

    async def sleep_vehicle(self, duration_s: float, timeout_s: float = 20.0) -> float:
        """Wait ``duration_s`` [s] of vehicle time (the vehicle's own clock, whatever the lockstep's pace against
        the wall clock), at most ``timeout_s`` [s] of wall time; returns the vehicle time reached."""
        until_s = await self.vehicle_time_s() + duration_s
        a = await first(self.telemetry.subscribe_attitude_euler(), lambda a: a.timestamp_us / 1e6 >= until_s,
                        timeout_s, f"{duration_s:g} s of vehicle time")
        return a.timestamp_us / 1e6


def with_drone(vehicle: EmulatedVehicle, body: Callable[[Drone], object], bound_s: float = TEST_BOUND_S):
    """Run ``body(drone)`` with a freshly connected MAVSDK (destroyed afterwards) under ``bound_s``."""
    async def main():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as m:
            await m.add_any_connection(vehicle.mavsdk_url)
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK found no autopilot"
            return await body(Drone(m, system))

    return run_with_timeout(main, bound_s)


def waypoint(enu_m: tuple[float, float, float], *, acceptance_radius_m: float = 1.0,
             yaw_deg: float = math.nan) -> MissionItem:
    """A MAVSDK mission item at ENU point [m] (altitude relative to a home at the origin's height)."""
    p = FRAME.geodetic_from_enu(enu_m)
    return MissionItem(latitude_deg=p.lat_deg, longitude_deg=p.lon_deg, relative_altitude_m=enu_m[2],
                       is_fly_through=True, acceptance_radius_m=acceptance_radius_m, yaw_deg=yaw_deg)


def with_home(vehicle: EmulatedVehicle) -> EmulatedVehicle:
    """``vehicle`` once it announces its home; the link closed then: MAVSDK is the only ground station on
    the API port from now on."""
    with link_to(vehicle) as link:
        link.wait_for("HOME_POSITION", timeout_s=10.0, include_latest=True)
    return vehicle


@pytest.fixture(scope="module")
def ground(module_emulator_factory) -> EmulatedVehicle:
    return with_home(module_emulator_factory(start="0,0,0", speed=1.0))


@pytest.fixture
def flight(emulator_factory) -> EmulatedVehicle:
    return with_home(emulator_factory(start="0,0,0"))


def test_connect_and_telemetry(ground: EmulatedVehicle) -> None:
    async def body(d: Drone):
        assert await d.system.get_system_id() == ground.system_id
        assert await d.system.autopilot_type() == Autopilot.PX4
        t = d.telemetry
        position = await first(t.subscribe_position(), lambda p: not math.isnan(p.latitude_deg), 5.0, "position")
        assert position.latitude_deg == pytest.approx(DEFAULT_ORIGIN.lat_deg, abs=1e-6)
        assert position.longitude_deg == pytest.approx(DEFAULT_ORIGIN.lon_deg, abs=1e-6)
        assert position.absolute_altitude_m == pytest.approx(DEFAULT_ORIGIN.alt_amsl_m, abs=0.3)
        assert position.relative_altitude_m == pytest.approx(0.0, abs=0.3)
        home = await first(t.subscribe_home(), lambda h: not math.isnan(h.latitude_deg), 5.0, "home")
        assert home.latitude_deg == pytest.approx(DEFAULT_ORIGIN.lat_deg, abs=1e-6)
        assert await first(t.subscribe_armed(), lambda a: True, 5.0, "armed", now=t.armed) is False
        assert await first(t.subscribe_in_air(), lambda a: True, 5.0, "in air", now=t.in_air) is False
        landed = await first(t.subscribe_landed_state(), lambda s: s != LandedState.UNKNOWN, 5.0, "landed state",
                             now=t.landed_state)
        assert landed == LandedState.ON_GROUND
        mode = await first(t.subscribe_flight_mode(), lambda m: True, 5.0, "flight mode", now=t.flight_mode)
        assert mode == FlightMode.READY  # PX4's AUTO.READY: disarmed on the ground
        pv = await first(t.subscribe_position_velocity_ned(), lambda p: True, 5.0, "position_velocity_ned")
        assert abs(pv.position.north_m) < 0.2 and abs(pv.position.down_m) < 0.2

    with_drone(ground, body)


def test_param_get_and_set(ground: EmulatedVehicle) -> None:
    async def body(d: Drone):
        p = d.param
        assert await p.get_param_float("MPC_XY_CRUISE") == pytest.approx(5.0)
        try:
            await p.set_param_float("MPC_XY_CRUISE", 6.5)
            assert await p.get_param_float("MPC_XY_CRUISE") == pytest.approx(6.5)
        finally:
            await p.set_param_float("MPC_XY_CRUISE", 5.0)
        assert await p.get_param_int("NAV_DLL_ACT") == 0
        try:
            await p.set_param_int("NAV_DLL_ACT", 2)
            assert await p.get_param_int("NAV_DLL_ACT") == 2
        finally:
            await p.set_param_int("NAV_DLL_ACT", 0)
        everything = await p.get_all_params()
        names = {x.name for x in everything.int_params} | {x.name for x in everything.float_params}
        assert {"FCU_CONTROLLER", "NAV_DLL_ACT"} <= {x.name for x in everything.int_params}
        assert {"MIS_TAKEOFF_ALT", "HYB_K_POS", "COM_DISARM_LAND"} <= names

    with_drone(ground, body)


def test_mission_upload_download_round_trip(ground: EmulatedVehicle) -> None:
    async def body(d: Drone):
        plan = MissionPlan([waypoint((0.0, 0.0, 5.0)), waypoint((10.0, 0.0, 6.0), yaw_deg=90.0),
                            waypoint((10.0, 10.0, 7.0), acceptance_radius_m=2.0)])
        await d.mission.upload_mission(plan)
        got = await d.mission.download_mission()
        assert len(got.mission_items) == len(plan.mission_items)
        for sent, back in zip(plan.mission_items, got.mission_items):
            assert back.latitude_deg == pytest.approx(sent.latitude_deg, abs=1e-7)
            assert back.longitude_deg == pytest.approx(sent.longitude_deg, abs=1e-7)
            assert back.relative_altitude_m == pytest.approx(sent.relative_altitude_m, abs=1e-3)
            assert back.acceptance_radius_m == pytest.approx(sent.acceptance_radius_m)
            assert (math.isnan(back.yaw_deg) and math.isnan(sent.yaw_deg)) or back.yaw_deg == pytest.approx(
                sent.yaw_deg)
        raw = await d.mission_raw.download_mission()  # what went on the wire
        waypoints = [r for r in raw if r.command == mavlink.MAV_CMD_NAV_WAYPOINT]
        assert len(waypoints) == 3
        assert {r.frame for r in waypoints} <= {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
        await d.mission.clear_mission()
        assert (await d.mission.download_mission()).mission_items == []

    with_drone(ground, body)


def test_arm_takeoff_and_land(flight: EmulatedVehicle) -> None:
    async def body(d: Drone):
        t = d.telemetry
        await first(t.subscribe_health_all_ok(), lambda ok: True, 5.0, "health")  # telemetry flowing
        await d.action.set_takeoff_altitude(4.0)  # MIS_TAKEOFF_ALT
        await d.action.arm()
        await d.wait_armed(True, 5.0, "armed")
        await d.action.takeoff()
        await d.wait_in_air(True, 10.0)
        await first(t.subscribe_position(), lambda p: abs(p.relative_altitude_m - 4.0) < 0.3, 15.0, "4 m up")
        await d.wait_mode(FlightMode.HOLD, 10.0, "HOLD after takeoff")
        await d.action.land()
        await d.wait_mode(FlightMode.LAND, 5.0, "LAND mode")
        await d.wait_landed_state(LandedState.ON_GROUND, 15.0, "on the ground")
        await d.wait_armed(False, 10.0, "auto-disarm after landing")

    with_drone(flight, body)


def test_mission_to_its_end_then_rtl(flight: EmulatedVehicle) -> None:
    async def body(d: Drone):
        import asyncio

        t = d.telemetry
        await d.param.set_param_float("MIS_DURATION", 0.0)  # from the cruise speed
        # a short return for this small flight (PX4 SITL's 30 m / 5 m / 5 s would take a minute and a half)
        await d.action.set_return_to_launch_altitude(10.0)
        await d.param.set_param_float("RTL_DESCEND_ALT", 10.0)
        await d.param.set_param_float("RTL_LAND_DELAY", 0.0)
        plan = MissionPlan([waypoint((0.0, 0.0, 4.0)), waypoint((8.0, 0.0, 4.0)), waypoint((8.0, 8.0, 5.0))])
        await d.mission.upload_mission(plan)
        progress: list[tuple[int, int]] = []

        async def record() -> None:
            async for p in d.mission.subscribe_mission_progress():
                progress.append((p.current, p.total))

        recorder = asyncio.ensure_future(record())
        try:
            await first(t.subscribe_health_all_ok(), lambda ok: True, 5.0, "health")
            await d.action.arm()
            await d.mission.start_mission()
            await d.wait_mode(FlightMode.MISSION, 5.0, "MISSION mode")
            await d.wait_in_air(True, 10.0)
            # the mission ends at its last point, holding there
            await d.wait_mode(FlightMode.HOLD, 15.0, "HOLD at the mission's end")
            position = await first(t.subscribe_position_velocity_ned(), lambda p: True, 2.0, "position")
            assert position.position.north_m == pytest.approx(8.0, abs=1.0)
            assert position.position.east_m == pytest.approx(8.0, abs=1.0)
            assert position.position.down_m == pytest.approx(-5.0, abs=0.5)
            finished = await d.mission.is_mission_finished()
            await d.action.return_to_launch()
            await d.wait_mode(FlightMode.RETURN_TO_LAUNCH, 5.0, "RTL mode")
            await d.wait_landed_state(LandedState.ON_GROUND, 20.0, "landed at home")
            home = await first(t.subscribe_position_velocity_ned(), lambda p: True, 2.0, "position")
            assert math.hypot(home.position.north_m, home.position.east_m) < 1.0
            await d.wait_armed(False, 10.0, "auto-disarm after landing")
        finally:
            recorder.cancel()
        currents = [c for c, _ in progress]
        assert currents == sorted(currents), f"progress went backwards: {progress}"
        assert progress and progress[-1] == (3, 3), f"mission progress never reached its end: {progress}"
        assert finished, "MAVSDK's is_mission_finished() was False at the mission's end"

    with_drone(flight, body)
