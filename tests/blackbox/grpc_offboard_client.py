"""A MAVSDK gRPC script (``mavsdk_grpc``, its bundled mavsdk_server) flying offboard and position control
against an emulator it starts; run by test_offboard_grpc.py inside a network namespace of its own, since
mavsdk_server's gRPC server listens on 0.0.0.0 (only that namespace's loopback exists there).

Lockstep paced at SPEED (3) times real time: MAVSDK streams the offboard setpoint at 20 Hz of wall time (about
7 Hz of vehicle time, well within COM_OF_LOSS_T 1 s), the sticks go out at 20 Hz of vehicle time (their wall
period divided by SPEED), and every pause is on the vehicle's clock (ATTITUDE's time_boot_ms), as at real time.
Prints one JSON line of what the vehicle did (telemetry), judged by the test. Every await is bounded.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import sys
from pathlib import Path

from mavsdk_grpc import System
from mavsdk_grpc.offboard import PositionNedYaw, VelocityNedYaw
from mavsdk_grpc.telemetry import FlightMode

from gcs_tools.sitl.launcher import free_port
from gcs_tools.sitl.pytest_plugin import start_emulator

ALTITUDE_M = 2.0
SPEED = 3.0  # vehicle seconds per wall second (lockstep's pace; at most that under load)
STICK_PERIOD_S = 0.05  # vehicle time: 20 Hz, as a ground station's joystick


async def first(stream, predicate, timeout_s: float, what: str):
    async def scan():
        async for value in stream:
            if predicate(value):
                return value
        raise AssertionError(f"{what}: the stream ended")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError:
        raise TimeoutError(f"{what}: not within {timeout_s:g} s") from None


async def sleep_vehicle(drone: System, duration_s: float, timeout_s: float = 20.0) -> None:
    """Wait ``duration_s`` [s] of vehicle time (ATTITUDE's time_boot_ms), at most ``timeout_s`` [s] of wall time."""
    until_us = (await first(drone.telemetry.attitude_euler(), lambda a: True, 3.0, "ATTITUDE")).timestamp_us
    until_us += round(duration_s * 1e6)
    await first(drone.telemetry.attitude_euler(), lambda a: a.timestamp_us >= until_us, timeout_s,
                f"{duration_s:g} s of vehicle time")


async def fly(url: str, out: dict) -> None:
    drone = System(port=free_port("tcp"))
    try:
        await flight(drone, url, out)
    finally:
        drone._stop_mavsdk_server()


async def flight(drone: System, url: str, out: dict) -> None:
    await asyncio.wait_for(drone.connect(system_address=url), 20.0)
    await first(drone.core.connection_state(), lambda s: s.is_connected, 15.0, "connected")
    await first(drone.telemetry.health_all_ok(), lambda ok: True, 15.0, "health")  # telemetry flowing
    await asyncio.wait_for(drone.action.arm(), 5.0)
    await asyncio.wait_for(drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALTITUDE_M, 0.0)), 5.0)
    await asyncio.wait_for(drone.offboard.start(), 5.0)
    out["offboard_mode"] = (await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0,
                                        "OFFBOARD")).name
    pv = await first(drone.telemetry.position_velocity_ned(), lambda p: abs(p.position.down_m + ALTITUDE_M) < 0.1,
                     15.0, "the take-off altitude")
    await asyncio.wait_for(drone.offboard.set_position_ned(PositionNedYaw(3.0, 0.0, -ALTITUDE_M, 0.0)), 5.0)
    pv = await first(drone.telemetry.position_velocity_ned(), lambda p: abs(p.position.north_m - 3.0) < 0.1, 15.0,
                     "3 m north")
    await sleep_vehicle(drone, 1.0)
    pv = await first(drone.telemetry.position_velocity_ned(), lambda p: True, 3.0, "position")
    out["held_ned"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
    await asyncio.wait_for(drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 0.0)), 5.0)
    await sleep_vehicle(drone, 2.0)
    pv = await first(drone.telemetry.position_velocity_ned(), lambda p: True, 3.0, "velocity")
    out["velocity_ned"] = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
    # position control by sticks, centred then forward
    sticks = {"x": 0.0}
    stop = asyncio.Event()

    async def joystick():
        while not stop.is_set():
            await drone.manual_control.set_manual_control_input(sticks["x"], 0.0, 0.5, 0.0)
            await asyncio.sleep(STICK_PERIOD_S / SPEED)  # the sender's own pace, on the wall clock

    task = asyncio.ensure_future(joystick())
    try:
        await sleep_vehicle(drone, 0.5)
        await asyncio.wait_for(drone.manual_control.start_position_control(), 5.0)
        out["manual_mode"] = (await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.POSCTL, 5.0,
                                          "POSCTL")).name
        await first(drone.telemetry.position_velocity_ned(), lambda p: math.hypot(p.velocity.north_m_s,
                                                                                  p.velocity.east_m_s) < 0.05,
                    10.0, "stopped under centred sticks")
        start = (await first(drone.telemetry.position_velocity_ned(), lambda p: True, 3.0, "position")).position
        sticks["x"] = 0.5
        await sleep_vehicle(drone, 3.0)
        moved = (await first(drone.telemetry.position_velocity_ned(), lambda p: True, 3.0, "position")).position
        out["stick_moved_north_m"] = moved.north_m - start.north_m
    finally:
        stop.set()
        await asyncio.gather(task, return_exceptions=True)


def main() -> int:
    directory = Path(sys.argv[1])
    out: dict = {}
    vehicle = start_emulator(directory, start="0,0,0", lockstep=True, speed=SPEED)
    try:
        asyncio.run(asyncio.wait_for(fly(vehicle.mavsdk_url, out), 90.0))
    except BaseException as exc:  # reported, judged by the test
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        vehicle.process.stop()
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    code = main()
    sys.stderr.flush()
    os._exit(code)  # mavsdk_grpc leaves non-daemon threads behind; the emulator and mavsdk_server are stopped
