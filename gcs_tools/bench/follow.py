"""``python -m gcs_tools bench-mavlink follow``: follow-me figures, in-process and on the real processes.

Printed, never asserted; each with ``os.getloadavg()`` (the machine is shared: wall-clock figures are loaded
figures, CPU time is what to design with). The target drives east at 2 m/s along a line 10 m north of
home, its position only (no velocity, as MAVSDK's FollowMe sends by default); FLW_TGT_DST 6 m, FLW_TGT_HT 10 m,
behind (FLW_TGT_FA 180). The error is judged from 25 s to 40 s of the drive: |horizontal distance - 6 m|, the
bearing from behind the target's course, |height - 10 m|, RMS and max.

1. In-process, per controller: the autopilot core and the vehicle model stepped together, the samples at
   1 Hz (MAVSDK's resend rate) and at 5 Hz, with the mean CPU time (``time.process_time``) of an autopilot
   tick; and the CPU time of follow-me's own work per position tick (estimator and reference) beside that
   of the shaper that flies it.
2. Real processes (lockstep paced at real time): a pymavlink client sends FOLLOW_TARGET at 5 Hz of wall time,
   the target driven on the vehicle's clock (``time_boot_ms``) and judged at each LOCAL_POSITION_NED on it;
   also how far the vehicle's clock fell behind the wall clock.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.autopilot import Autopilot
from fcu.core.follow_target import TargetSample
from fcu.core.modes import Arm, CommandResult, Mode, SetMode, Takeoff
from fcu.core.parameters import CONTROLLERS, ParameterTable
from fcu.core.tick import TickInput
from gcs_tools.client import MavResult, connect
from gcs_tools.sitl.launcher import Emulator, EmulatorOptions, free_port
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel

HEIGHT_M, DISTANCE_M, SPEED_M_S = 10.0, 6.0, 2.0
START_ENU_M = (-10.0, 10.0)
SETTLE_S, JUDGED_S = 25.0, 15.0
RATES = LoopRates()
FRAME = LocalFrame(DEFAULT_ORIGIN)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma separated")
    parser.add_argument("--no-processes", action="store_true", help="in-process figures only")


def target_enu_m(t_s: float) -> tuple[float, float]:
    return START_ENU_M[0] + SPEED_M_S * t_s, START_ENU_M[1]


class Errors:
    """|distance - FLW_TGT_DST|, bearing from behind, |height - FLW_TGT_HT| over the judged window."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float]] = []

    def add(self, t_s: float, x: float, y: float, z: float) -> None:
        if SETTLE_S <= t_s <= SETTLE_S + JUDGED_S:
            tx, ty = target_enu_m(t_s)
            bearing = math.degrees(math.remainder(math.atan2(y - ty, x - tx) - math.pi, math.tau))
            self.rows.append((abs(math.hypot(x - tx, y - ty) - DISTANCE_M), abs(bearing), abs(z - HEIGHT_M)))

    def text(self) -> str:
        if not self.rows:
            return "no samples"
        parts = []
        for i, (name, unit) in enumerate((("distance", "m"), ("bearing", "deg"), ("height", "m"))):
            values = [r[i] for r in self.rows]
            rms = math.sqrt(sum(v * v for v in values) / len(values))
            parts.append(f"{name} {rms:.3f} / {max(values):.3f} {unit}")
        return "RMS / max: " + ", ".join(parts) + f" ({len(self.rows)} samples)"


def fly_in_process(controller: str, sample_period_s: float) -> tuple[Errors, float]:
    """The in-process flight: its errors and the mean CPU time [s] of an autopilot tick in follow-me."""
    vehicle = load_vehicle()
    table = ParameterTable.with_gains(controller=controller)
    for name, value in (("FLW_TGT_HT", HEIGHT_M), ("FLW_TGT_DST", DISTANCE_M)):
        assert table.set(name, value, on_ground=True).accepted
    autopilot = Autopilot(vehicle, table, RATES)
    model = QuadrotorModel(vehicle)
    sim = model.initial_state(at_rest(Vec3(0.0, 0.0, 0.0)))
    t = 0.0
    cpu = [0.0, 0]

    def step(requests=()):
        nonlocal sim, t
        c = time.process_time()
        out = autopilot.tick(TickInput(sim.vehicle, t, bool(sim.on_ground), True, tuple(requests)))
        cpu[0] += time.process_time() - c
        cpu[1] += 1
        sim = model.advance(sim, out.rotor_speed_rad_s, t, RATES.physics_steps_per_attitude, RATES.physics_dt_s)
        t += RATES.attitude_dt_s
        return out

    for request in (Arm(), Takeoff(5.0)):
        assert step([request]).replies[0].result is CommandResult.ACCEPTED
    while autopilot.status.mode is not Mode.HOLD and t < 30.0:
        step()
    assert step([SetMode(Mode.FOLLOW_TARGET)]).replies[0].result is CommandResult.ACCEPTED
    cpu[:] = [0.0, 0]
    t0, next_sample = t, t
    errors = Errors()
    while t - t0 < SETTLE_S + JUDGED_S:
        if t >= next_sample - 1e-9:
            autopilot.follow_target(TargetSample(Vec3(*target_enu_m(t - t0), 0.0), None, t))
            next_sample += sample_period_s
        step()
        p = sim.vehicle.position_m
        errors.add(t - t0, p.x, p.y, p.z)
    return errors, cpu[0] / cpu[1]


def follow_reference_cpu_s(ticks: int = 20_000) -> tuple[float, float]:
    """CPU time [s] per position tick of follow-me's own work (the estimate and the reference, with a 5 Hz sample
    stream) and of the shaper that flies it (taking the setpoint, sampling the reference; OFFBOARD pays this
    too), the vehicle put where the reference says."""
    from fcu.core.follow_target import FollowSettings, FollowTargetReference, TargetEstimator
    from fcu.core.setpoint_shaper import SetpointShaper, ShaperLimits

    estimator = TargetEstimator()
    reference = FollowTargetReference(FollowSettings(distance_m=DISTANCE_M, height_m=HEIGHT_M), RATES.position_dt_s)
    shaper = SetpointShaper(ShaperLimits(), RATES.position_dt_s)
    state = at_rest(Vec3(-16.0, 10.0, HEIGHT_M))
    shaper.reset(state, 0.0)
    reference.reset(state.position_m, 0.0)
    follow_s = shaper_s = 0.0
    for k in range(ticks):
        t = k * RATES.position_dt_s
        c0 = time.process_time()
        if k % 20 == 0:
            estimator.fuse(TargetSample(Vec3(*target_enu_m(t), 0.0), None, t))
        out = reference.update(estimator.estimate(t), state, (0.0, 0.0, 0.0))
        c1 = time.process_time()
        shaper.set_setpoint(out.setpoint, t)
        sample = shaper.sample(t)
        c2 = time.process_time()
        follow_s += c1 - c0
        shaper_s += c2 - c1
        state = state._replace(position_m=sample.position, velocity_m_s=sample.velocity)
    return follow_s / ticks, shaper_s / ticks


def fly_processes(controller: str) -> tuple[Errors, float, float]:
    """The real processes: errors, vehicle seconds per wall second, and the wall time of the drive [s]."""
    with tempfile.TemporaryDirectory(prefix="quadsitl-bench-follow-") as tmp:
        options = EmulatorOptions(controller=controller, lockstep=True, speed=1.0, zenoh_base_port=free_port("tcp"),
                                  gcs_base_port=0, api_base_port=free_port("udp"), state_dir=Path(tmp) / "state",
                                  log_dir=Path(tmp), start="0,0,0")
        with Emulator(options) as emulator:
            emulator.wait_ready(30.0)
            return _follow_on(emulator)


def _follow_on(emulator: Emulator) -> tuple[Errors, float, float]:
    """Armed, taken off, in follow-me; the target driven on the vehicle's clock and judged on it."""
    with connect(emulator.mavlink_url(), system_id=Emulator.system_id(0), timeout_s=20.0,
                 heartbeat_period_s=0.25) as link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 20.0,
                      include_latest=True)
        for name, value in (("FLW_TGT_HT", HEIGHT_M), ("FLW_TGT_DST", DISTANCE_M)):
            link.param_set(name, value)
        if link.arm() is not MavResult.ACCEPTED or link.takeoff() is not MavResult.ACCEPTED:
            raise RuntimeError("arming or takeoff refused")
        link.wait_mode((4, 3), timeout_s=60.0)
        if link.set_px4_mode(4, 8) is not MavResult.ACCEPTED:
            raise RuntimeError("follow-me refused")
        errors = Errors()
        start_vehicle_s, start_wall_s = link.vehicle_time_s(), time.monotonic()
        next_send = start_wall_s
        with link.subscribe("LOCAL_POSITION_NED") as positions:
            t = 0.0
            while t < SETTLE_S + JUDGED_S:
                if time.monotonic() - start_wall_s > 10.0 * (SETTLE_S + JUDGED_S):
                    raise RuntimeError(f"the vehicle's clock reached only {t:.1f} s of the drive")
                if time.monotonic() >= next_send:
                    link.send(follow_target(*target_enu_m(link.vehicle_time_s() - start_vehicle_s)))
                    next_send += 0.2
                stamped = positions.poll(max(next_send - time.monotonic(), 0.0))
                if stamped is not None:
                    m = stamped.msg
                    t = m.time_boot_ms / 1000.0 - start_vehicle_s
                    errors.add(t, m.y, m.x, -m.z)
        wall = time.monotonic() - start_wall_s
        return errors, (link.vehicle_time_s() - start_vehicle_s) / wall, wall


def follow_target(east_m: float, north_m: float):
    """FOLLOW_TARGET at local ENU (east, north), position only, as MAVSDK's FollowMe sends it."""
    p = FRAME.geodetic_from_enu((east_m, north_m, 0.0))
    nan3 = [math.nan] * 3
    return mavlink.MAVLink_follow_target_message(0, 1, round(p.lat_deg * 1e7), round(p.lon_deg * 1e7), p.alt_amsl_m,
                                                 nan3, nan3, [1.0, math.nan, math.nan, math.nan], nan3, nan3, 0)


def _load() -> str:
    return "load " + ", ".join(f"{v:.1f}" for v in os.getloadavg())


def run(args: argparse.Namespace) -> int:
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = sorted(set(controllers) - set(CONTROLLERS))
    if unknown:
        print(f"unknown controller(s) {', '.join(unknown)}; known: {', '.join(CONTROLLERS)}")
        return 2
    print(f"follow-me: a target at {SPEED_M_S:g} m/s along a line, {DISTANCE_M:g} m behind, {HEIGHT_M:g} m up; "
          f"judged {SETTLE_S:g}-{SETTLE_S + JUDGED_S:g} s into the drive")
    follow_s, shaper_s = follow_reference_cpu_s()
    print(f"CPU per position tick (100 Hz): follow-me's estimator and reference {follow_s * 1e6:.0f} us, the shaper "
          f"flying it {shaper_s * 1e6:.0f} us ({_load()})")
    for controller in controllers:
        for period in (1.0, 0.2):
            errors, tick_cpu = fly_in_process(controller, period)
            print(f"  in-process {controller:9s} samples every {period:g} s: {errors.text()}; "
                  f"a 500 Hz autopilot tick {tick_cpu * 1e6:.0f} us CPU on average ({_load()})")
    if args.no_processes:
        return 0
    for controller in controllers:
        errors, rate, wall = fly_processes(controller)
        print(f"  processes  {controller:9s} FOLLOW_TARGET at 5 Hz: {errors.text()}; vehicle clock at {rate:.2f} x "
              f"the wall clock over {wall:.0f} s ({_load()})")
    return 0
