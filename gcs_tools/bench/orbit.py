"""``python -m gcs_tools bench orbit``: how each controller flies PX4's orbit (DO_ORBIT), printed, never asserted.

In process (the autopilot's core and the vehicle model stepped together, lockstep, no sockets): take off to
5 m, orbit a centre 10 m away (the approach, then the circle) for ``--seconds`` of vehicle time, and judge the
last half: the radius error (RMS, max), the mean tangential speed against the commanded one, the altitude
error, and the heading error to the centre (yaw behaviour 0). The flight is deterministic, so the figures do
not depend on the machine's load; the CPU time per vehicle second does (printed with os.getloadavg()).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

from fcu.core.autopilot import Autopilot
from fcu.core.modes import Arm, Mode, StartOrbit, Takeoff
from fcu.core.navigator import heading_rad
from fcu.core.orbit import Orbit, OrbitCommand, resolve_orbit
from fcu.core.parameters import CONTROLLERS, ParameterTable
from fcu.core.tick import TickInput
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel

RATES = LoopRates()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--radius", type=float, default=10.0, help="orbit radius [m]")
    parser.add_argument("--speed", type=float, default=3.0, help="tangential speed [m/s]")
    parser.add_argument("--seconds", type=float, default=40.0, help="vehicle seconds of orbit")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))


def fly_orbit(controller: str, radius_m: float, speed_m_s: float, seconds: float) -> dict:
    table = ParameterTable.with_gains()
    assert table.set("FCU_CONTROLLER", CONTROLLERS.index(controller), on_ground=True).accepted
    vehicle = load_vehicle()
    autopilot, model = Autopilot(vehicle, table, RATES), QuadrotorModel(vehicle)
    sim = model.initial_state(at_rest(Vec3(0.0, 0.0, 0.0)))
    t = 0.0

    def step(requests=()):
        nonlocal sim, t
        out = autopilot.tick(TickInput(sim.vehicle, t, bool(sim.on_ground), True, tuple(requests)))
        sim = model.advance(sim, out.rotor_speed_rad_s, t, RATES.physics_steps_per_attitude, RATES.physics_dt_s)
        t += RATES.attitude_dt_s

    step([Arm()])
    step([Takeoff(5.0)])
    while autopilot.status.mode is not Mode.HOLD and t < 30.0:
        step()
    center = (radius_m, 0.0, 5.0)
    orbit = resolve_orbit(OrbitCommand(radius_m=radius_m, speed_m_s=speed_m_s, center_en_m=center[:2],
                                       center_up_m=5.0), None, tuple(sim.vehicle.position_m)).orbit
    assert isinstance(orbit, Orbit)
    step([StartOrbit(orbit)])
    cpu0, t0 = time.process_time(), t
    radius_err, speeds, alt_err, yaw_err = [], [], [], []
    while t < t0 + seconds:
        step()
        if t > t0 + seconds / 2:
            p, v = sim.vehicle.position_m, sim.vehicle.velocity_m_s
            radius_err.append(math.hypot(p[0] - center[0], p[1] - center[1]) - orbit.radius_m)
            speeds.append(math.hypot(v[0], v[1]))
            alt_err.append(p[2] - center[2])
            facing = math.atan2(center[1] - p[1], center[0] - p[0])
            yaw_err.append(abs(math.remainder(heading_rad(sim.vehicle) - facing, 2 * math.pi)))
    cpu = time.process_time() - cpu0

    def rms(values):
        return math.sqrt(sum(x * x for x in values) / len(values))

    return {"controller": controller, "radius_m": orbit.radius_m, "speed_m_s": abs(orbit.velocity_m_s),
            "radius_error_rms_m": rms(radius_err), "radius_error_max_m": max(abs(x) for x in radius_err),
            "mean_speed_m_s": sum(speeds) / len(speeds), "altitude_error_rms_m": rms(alt_err),
            "heading_error_max_deg": math.degrees(max(yaw_err)), "cpu_s_per_vehicle_s": cpu / seconds}


def run(args: argparse.Namespace) -> int:
    results = [fly_orbit(c, args.radius, args.speed, args.seconds) for c in args.controllers.split(",") if c]
    if getattr(args, "json", False):
        print(json.dumps({"loadavg": os.getloadavg(), "results": results}, indent=2))
        return 0
    print(f"orbit benchmark: radius {args.radius:g} m at {args.speed:g} m/s, last {args.seconds / 2:g} s of "
          f"{args.seconds:g} s judged (in process, deterministic); load average {os.getloadavg()}")
    print(f"  {'controller':<10} {'radius err RMS / max [m]':>25} {'mean speed [m/s]':>17} {'alt err RMS [m]':>16} "
          f"{'heading err max [deg]':>22} {'CPU s / vehicle s':>18}")
    for r in results:
        print(f"  {r['controller']:<10} {r['radius_error_rms_m']:>12.3f} / {r['radius_error_max_m']:<10.3f} "
              f"{r['mean_speed_m_s']:>17.3f} {r['altitude_error_rms_m']:>16.3f} {r['heading_error_max_deg']:>22.2f} "
              f"{r['cpu_s_per_vehicle_s']:>18.3f}")
    return 0
