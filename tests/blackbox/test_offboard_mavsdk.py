"""Offboard and manual control with MAVSDK 4.1 (``mavsdk.asyncio``: Offboard, ManualControl), as a user's
script does them, against the real processes through the plugin's ``emulator`` fixture.

Lockstep paced at SPEED (3) times real time: MAVSDK streams its offboard setpoint at 20 Hz of wall time, about
7 Hz of vehicle time then, well within COM_OF_LOSS_T (1 s); the sticks go out at 20 Hz of vehicle time (their
wall period divided by SPEED), as at real time. Every pause is on the vehicle's clock (``Drone.sleep_vehicle``:
ATTITUDE's time_boot_ms), so each check sees the vehicle time it saw at real time; only the bounds are on the
wall clock. Every await is bounded; each test judges by what the vehicle did (its telemetry), not by the
script's exit.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from mavlink_helpers import run_with_timeout
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.manual_control import ManualControlAsync
from mavsdk.asyncio.plugins.offboard import (
    Attitude,
    OffboardAsync,
    OffboardError,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode
from test_mavlink_mavsdk import Drone, first

SPEED = 3.0  # vehicle seconds per wall second (lockstep's pace; at most that under load)
pytestmark = [pytest.mark.timeout(150), pytest.mark.emulator(start="0,0,0", lockstep=True, speed=SPEED)]
ALTITUDE_M = 2.0
STICK_PERIOD_S = 0.05  # vehicle time: 20 Hz, as a ground station's joystick


class Pilot(Drone):
    def __init__(self, m, system) -> None:
        super().__init__(m, system)
        self.offboard = OffboardAsync(system)
        self.manual = ManualControlAsync(system)

    async def ned(self):
        return (await first(self.telemetry.subscribe_position_velocity_ned(), lambda p: True, 3.0, "position")).position

    async def velocity(self):
        return (await first(self.telemetry.subscribe_position_velocity_ned(), lambda p: True, 3.0, "velocity")).velocity

    async def reach(self, north: float, east: float, down: float, tolerance_m: float, timeout_s: float, what: str,
                    track=None):
        def close(p) -> bool:
            if track is not None:
                track(p.position)
            q = p.position
            return math.dist((q.north_m, q.east_m, q.down_m), (north, east, down)) < tolerance_m

        return await first(self.telemetry.subscribe_position_velocity_ned(), close, timeout_s, what)


def fly(emulator, body, bound_s: float):
    async def main():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as m:
            await asyncio.wait_for(m.add_any_connection(emulator.mavsdk_url), 10.0)
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK found no autopilot"
            return await body(Pilot(m, system))

    return run_with_timeout(main, bound_s)


async def take_off_by_setpoint(d: Pilot) -> None:
    """Armed on the ground, a first setpoint, Offboard started: the setpoint takes the vehicle up."""
    await first(d.telemetry.subscribe_health_all_ok(), lambda ok: True, 10.0, "health")
    await asyncio.wait_for(d.action.arm(), 5.0)
    await asyncio.wait_for(d.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALTITUDE_M, 0.0)), 5.0)
    await asyncio.wait_for(d.offboard.start(), 5.0)
    await d.wait_mode(FlightMode.OFFBOARD, 5.0, "OFFBOARD")
    await d.reach(0.0, 0.0, -ALTITUDE_M, 0.15, 15.0, "the take-off altitude by setpoint")


def test_offboard_is_refused_without_a_setpoint_and_flies_a_square_and_velocities(emulator):
    async def body(d: Pilot):
        # GIVEN armed on the ground, no setpoint ever sent: MAVSDK refuses to start (it needs one first);
        # the autopilot itself refuses a bare mode switch (pymavlink test)
        await first(d.telemetry.subscribe_health_all_ok(), lambda ok: True, 10.0, "health")
        with pytest.raises(OffboardError):
            await asyncio.wait_for(d.offboard.start(), 5.0)
        # WHEN armed, a setpoint and Offboard THEN it takes off by the setpoint
        await take_off_by_setpoint(d)
        # WHEN the corners of a 5 m square are given one by one (NED, heading north)
        worst_down = [0.0]

        def track(p):
            worst_down[0] = max(worst_down[0], abs(p.down_m + ALTITUDE_M))

        for north, east in ((5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (0.0, 0.0)):
            await asyncio.wait_for(d.offboard.set_position_ned(PositionNedYaw(north, east, -ALTITUDE_M, 0.0)), 5.0)
            # THEN each is reached (and held) at the altitude, in OFFBOARD
            await d.reach(north, east, -ALTITUDE_M, 0.15, 15.0, f"corner ({north}, {east})", track)
        assert worst_down[0] < 0.3, f"altitude strayed {worst_down[0]:.2f} m on the square"
        assert await asyncio.wait_for(d.telemetry.flight_mode(), 3.0) == FlightMode.OFFBOARD
        # WHEN 1 m/s north (NED velocity) THEN about 1 m/s north, none east or down
        await asyncio.wait_for(d.offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0)), 5.0)
        v = await first(d.telemetry.subscribe_position_velocity_ned(),
                        lambda p: abs(p.velocity.north_m_s - 1.0) < 0.05, 8.0, "1 m/s north")
        await d.sleep_vehicle(1.0)
        v = await d.velocity()
        assert v.north_m_s == pytest.approx(1.0, abs=0.1) and abs(v.east_m_s) < 0.1 and abs(v.down_m_s) < 0.1
        # WHEN turned east and 1 m/s forward in the body frame THEN it goes east
        await asyncio.wait_for(d.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0)), 5.0)
        await first(d.telemetry.subscribe_heading(), lambda h: abs(h.heading_deg - 90.0) < 2.0, 10.0, "heading east")
        await asyncio.wait_for(d.offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0)), 5.0)
        await first(d.telemetry.subscribe_position_velocity_ned(), lambda p: abs(p.velocity.east_m_s - 1.0) < 0.05,
                    8.0, "1 m/s east by a body-frame velocity")
        await d.sleep_vehicle(1.0)
        v = await d.velocity()
        assert v.east_m_s == pytest.approx(1.0, abs=0.1) and abs(v.north_m_s) < 0.1

    fly(emulator, body, 130.0)


def test_attitude_and_thrust_hold_then_the_stream_stops(emulator):
    async def body(d: Pilot):
        await take_off_by_setpoint(d)
        await d.sleep_vehicle(2.0)
        start = await d.ned()
        # WHEN level, heading north, at the hover thrust (MPC_THR_HOVER 0.5 is this vehicle's hover)
        await asyncio.wait_for(d.offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5)), 5.0)
        await d.sleep_vehicle(3.0)
        # THEN it stays level and close to its altitude
        attitude = await first(d.telemetry.subscribe_attitude_euler(), lambda a: True, 3.0, "attitude")
        assert abs(attitude.roll_deg) < 1.0 and abs(attitude.pitch_deg) < 1.0
        now = await d.ned()
        assert abs(now.down_m - start.down_m) < 0.5
        # WHEN rolled 10 deg right THEN it rolls 10 deg and drifts east
        await asyncio.wait_for(d.offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.52)), 5.0)
        attitude = await first(d.telemetry.subscribe_attitude_euler(), lambda a: abs(a.roll_deg - 10.0) < 1.0, 5.0,
                               "rolled 10 deg")
        await d.sleep_vehicle(1.0)
        assert (await d.velocity()).east_m_s > 0.3
        # WHEN offboard is stopped THEN MAVSDK switches to Hold and it holds
        await asyncio.wait_for(d.offboard.set_position_ned(PositionNedYaw(now.north_m, now.east_m, now.down_m, 0.0)),
                               5.0)
        await asyncio.wait_for(d.offboard.stop(), 5.0)
        await d.wait_mode(FlightMode.HOLD, 5.0, "HOLD after offboard stop")

    fly(emulator, body, 100.0)


def test_position_mode_by_sticks_moves_and_holds_and_stick_loss_returns(emulator):
    async def body(d: Pilot):
        await take_off_by_setpoint(d)
        # GIVEN sticks streaming at 20 Hz, centred (z 0.5 is the throttle's centre for a multicopter)
        sticks = {"x": 0.0, "z": 0.5}
        stop = asyncio.Event()

        async def joystick():
            while not stop.is_set():
                await d.manual.set_manual_control_input(sticks["x"], 0.0, sticks["z"], 0.0)
                await asyncio.sleep(STICK_PERIOD_S / SPEED)  # the sender's own pace, on the wall clock

        task = asyncio.ensure_future(joystick())
        try:
            await d.sleep_vehicle(0.5)
            await asyncio.wait_for(d.manual.start_position_control(), 5.0)
            await d.wait_mode(FlightMode.POSCTL, 5.0, "POSCTL")
            start = await d.ned()
            # WHEN the pitch stick is pushed half forward (heading north) THEN it flies north
            sticks["x"] = 0.5
            await first(d.telemetry.subscribe_position_velocity_ned(), lambda p: p.velocity.north_m_s > 1.0, 8.0,
                        "moving north with the stick")
            await d.sleep_vehicle(1.0)
            moved = await d.ned()
            assert moved.north_m - start.north_m > 1.0 and abs(moved.down_m + ALTITUDE_M) < 0.3
            # WHEN centred THEN it brakes and holds
            sticks["x"] = 0.0
            await first(d.telemetry.subscribe_position_velocity_ned(),
                        lambda p: math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.05, 10.0, "stopped")
            await d.sleep_vehicle(1.0)
            held = await d.ned()
            await d.sleep_vehicle(2.0)
            after = await d.ned()
            assert math.dist((held.north_m, held.east_m), (after.north_m, after.east_m)) < 0.1
            assert abs(after.down_m + ALTITUDE_M) < 0.3
        finally:
            stop.set()
            await asyncio.gather(task, return_exceptions=True)
        # WHEN the sticks stop (COM_RC_LOSS_T 0.5 s) THEN NAV_RCL_ACT (default: return)
        await d.wait_mode(FlightMode.RETURN_TO_LAUNCH, 5.0, "RTL after stick loss")

    fly(emulator, body, 100.0)
