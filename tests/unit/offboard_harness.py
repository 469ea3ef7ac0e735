"""In-process closed loop for offboard and manual control: the pure pieces the integration will wire up
(setpoint shaper, attitude targets, stick mapping) around a controller and the vehicle model.

Not a test module: test_offboard_flight.py flies with it, and ``python tests/unit/offboard_harness.py``
prints the figures (square tracking per controller, tilt at lift-off before/after the limit).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable

from fcu.core.attitude_targets import AttitudeSetpointTracker, altitude_hold_target
from fcu.core.controllers import CONTROLLER_NAMES, TiltLimit, make_controller
from fcu.core.controllers.base import AttitudeTarget
from fcu.core.loop import ControlLoop
from fcu.core.manual import AltitudeSetpoint
from fcu.core.mixer import Mixer
from fcu.core.setpoint_shaper import SetpointShaper, ShaperLimits
from fcu.core.setpoints import AttitudeSetpoint, TrajectorySetpoint
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.rotation import rotation_from_quat
from quadrotor.state import VehicleState, at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel

RATES = LoopRates()
VEHICLE = load_vehicle()
MAVLINK_TILT_LIMIT = TiltLimit(math.radians(45.0), 0.12 * VEHICLE.max_thrust_n)  # MPC_TILTMAX_AIR, MPC_THR_MIN
HOVER_SETPOINT_HZ = 50.0  # a MAVSDK script's offboard stream


def tilt_deg(state: VehicleState) -> float:
    """The angle between the body z axis and the vertical."""
    return math.degrees(math.acos(max(-1.0, min(1.0, rotation_from_quat(state.attitude).m33))))


def rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values))


class Flight:
    """One controller and the vehicle model, stepped at the attitude rate (physics at its own) on vehicle time."""

    def __init__(self, controller: str, start_m=(0.0, 0.0, 0.0), tilt_limit: TiltLimit | None = MAVLINK_TILT_LIMIT,
                 limits: ShaperLimits = ShaperLimits()) -> None:
        self.controller = make_controller(controller, VEHICLE, tilt_limit=tilt_limit)
        self.loop = ControlLoop(self.controller, Mixer(VEHICLE), RATES)
        self.model = QuadrotorModel(VEHICLE)
        self.sim = self.model.initial_state(at_rest(Vec3(*start_m)))
        self.t_s = 0.0
        self.shaper = SetpointShaper(limits, RATES.position_dt_s)
        self.shaper.reset(self.state, 0.0)
        self.tracker = AttitudeSetpointTracker(self.controller)
        self._target: AttitudeTarget | None = None

    @property
    def state(self) -> VehicleState:
        return self.sim.vehicle

    def _advance(self, command) -> None:
        self.sim = self.model.advance(self.sim, command.speed_rad_s, self.t_s, RATES.physics_steps_per_attitude,
                                      RATES.physics_dt_s)
        self.t_s += RATES.attitude_dt_s

    def step(self) -> None:
        """One attitude tick flying the shaper's reference (offboard position/velocity, POSCTL)."""
        self._target = None
        self._advance(self.loop.tick(self.state, self.shaper, self.t_s))

    def step_attitude(self, setpoint: AttitudeSetpoint) -> None:
        """One attitude tick flying an attitude setpoint (offboard attitude, STABILIZED)."""
        if self._target is None:
            self.tracker.reset(self.state)
        if self._target is None or self.loop.position_due:
            self._target = self.tracker.target(setpoint, RATES.position_dt_s)
        self._advance(self.loop.tick_attitude(self.state, self._target))

    def step_altitude(self, setpoint: AltitudeSetpoint) -> None:
        """One attitude tick of ALTCTL: the shaper's vertical reference flown under the stick attitude."""
        if self._target is None or self.loop.position_due:
            self.shaper.set_setpoint(setpoint.vertical, self.t_s)
            vertical = self.shaper.sample(self.t_s)
            self._target = altitude_hold_target(self.controller, self.state, vertical, setpoint.attitude,
                                                setpoint.yaw_rate_rad_s, RATES.position_dt_s)
        self._advance(self.loop.tick_attitude(self.state, self._target))

    def hover(self, position_m, duration_s: float) -> None:
        """Hold ``position_m`` (yaw 0) for a while: the start of most flights."""
        self.shaper.set_setpoint(TrajectorySetpoint.from_vectors(position_m=Vec3(*position_m), yaw_rad=0.0), self.t_s)
        self.run_for(duration_s)

    def run_for(self, duration_s: float, each_tick: Callable[[Flight], None] | None = None) -> None:
        end = self.t_s + duration_s - 1e-9
        while self.t_s < end:
            self.step()
            if each_tick is not None:
                each_tick(self)

    def stream(self, setpoint_at: Callable[[float], TrajectorySetpoint], duration_s: float,
               each_tick: Callable[[Flight], None] | None = None, rate_hz: float = HOVER_SETPOINT_HZ) -> None:
        """Send ``setpoint_at(t)`` at ``rate_hz`` for ``duration_s`` (a companion computer's stream)."""
        end = self.t_s + duration_s - 1e-9
        next_s = self.t_s
        while self.t_s < end:
            if self.t_s >= next_s - 1e-9:
                self.shaper.set_setpoint(setpoint_at(self.t_s), self.t_s)
                next_s += 1.0 / rate_hz
            self.step()
            if each_tick is not None:
                each_tick(self)


# ---- the 5 m square at 1 m/s ---------------------------------------------------------------------

SQUARE_SIDE_M, SQUARE_SPEED_M_S, SQUARE_ALTITUDE_M = 5.0, 1.0, 2.0
SQUARE_CORNERS = ((0.0, 0.0), (5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (0.0, 0.0))


def square_point(t_s: float) -> tuple[Vec3, Vec3]:
    """Where the point going round the square (ENU, anticlockwise from the origin) is at ``t_s``, and its velocity."""
    s = min(max(t_s, 0.0) * SQUARE_SPEED_M_S, 4.0 * SQUARE_SIDE_M - 1e-9)
    leg = int(s // SQUARE_SIDE_M)
    (x0, y0), (x1, y1) = SQUARE_CORNERS[leg], SQUARE_CORNERS[leg + 1]
    ux, uy = (x1 - x0) / SQUARE_SIDE_M, (y1 - y0) / SQUARE_SIDE_M
    d = s - leg * SQUARE_SIDE_M
    moving = 0.0 <= t_s * SQUARE_SPEED_M_S < 4.0 * SQUARE_SIDE_M
    speed = SQUARE_SPEED_M_S if moving else 0.0
    return Vec3(x0 + ux * d, y0 + uy * d, SQUARE_ALTITUDE_M), Vec3(ux * speed, uy * speed, 0.0)


@dataclasses.dataclass
class SquareResult:
    controller: str
    feed_forward: bool
    to_setpoint_m: list[float]  # |vehicle - streamed point| at every attitude tick
    to_reference_m: list[float]  # |vehicle - shaper's reference|
    leg_ends_m: list[float]  # |vehicle - point| over the last second of each leg (after the corner transient)
    max_tilt_deg: float


def fly_square(controller: str, feed_forward: bool) -> SquareResult:
    """Hover at the first corner, then stream the moving point at 50 Hz: its position, and its velocity as
    feed-forward if asked (MAVSDK's set_position_velocity_ned), yaw 0."""
    flight = Flight(controller, start_m=(0.0, 0.0, SQUARE_ALTITUDE_M))
    flight.hover((0.0, 0.0, SQUARE_ALTITUDE_M), 2.0)
    t0 = flight.t_s
    result = SquareResult(controller, feed_forward, [], [], [], 0.0)

    def setpoint(t: float) -> TrajectorySetpoint:
        p, v = square_point(t - t0)
        return TrajectorySetpoint.from_vectors(position_m=p, velocity_m_s=v if feed_forward else None, yaw_rad=0.0)

    def measure(f: Flight) -> None:
        p, _ = square_point(f.t_s - t0)
        error = math.dist(f.state.position_m, p)
        result.to_setpoint_m.append(error)
        result.to_reference_m.append(math.dist(f.state.position_m, f.shaper.position_at(f.t_s)))
        into_leg = ((f.t_s - t0) * SQUARE_SPEED_M_S) % SQUARE_SIDE_M
        if into_leg > SQUARE_SIDE_M - 1.0 * SQUARE_SPEED_M_S:
            result.leg_ends_m.append(error)
        result.max_tilt_deg = max(result.max_tilt_deg, tilt_deg(f.state))

    flight.stream(setpoint, 4.0 * SQUARE_SIDE_M / SQUARE_SPEED_M_S, measure)
    return result


# ---- lift-off from the paper's start ---------------------------------------------------------------

def liftoff_tilts_deg(controller: str, tilt_limit: TiltLimit | None, duration_s: float = 4.0) -> tuple[float, float]:
    """The paper's mission from r1 + (2, 2, 0) (case (i)) for its first seconds: the largest tilt of the vehicle
    and of the desired attitude the position loop asked for [deg]."""
    from fcu.core.trajectory import paper_trajectory
    from quadrotor.scenario import PAPER_MISSION

    flight = Flight(controller, start_m=PAPER_MISSION.start_position_m, tilt_limit=tilt_limit)
    trajectory = paper_trajectory()
    vehicle_max = desired_max = 0.0
    end = duration_s - 1e-9
    while flight.t_s < end:
        command = flight.loop.tick(flight.state, trajectory, flight.t_s)
        desired_max = max(desired_max, math.degrees(math.acos(max(-1.0, min(1.0, flight.loop.target.attitude.m33)))))
        flight._advance(command)
        vehicle_max = max(vehicle_max, tilt_deg(flight.state))
    return vehicle_max, desired_max


def print_figures() -> None:
    print("5 m square at 1 m/s, 50 Hz position setpoints (ENU z = 2 m), MPC_TILTMAX_AIR 45 deg; error [m]")
    print(f"{'controller':10s} {'feed-forward':>13s} {'to setpoint RMS':>16s} {'max':>6s} {'leg ends max':>13s} "
          f"{'to reference RMS':>17s} {'max':>6s} {'tilt max deg':>13s}")
    for feed_forward in (True, False):
        for name in CONTROLLER_NAMES:
            r = fly_square(name, feed_forward)
            print(f"{name:10s} {('velocity' if feed_forward else 'none'):>13s} {rms(r.to_setpoint_m):16.3f} "
                  f"{max(r.to_setpoint_m):6.3f} {max(r.leg_ends_m):13.3f} {rms(r.to_reference_m):17.4f} "
                  f"{max(r.to_reference_m):6.4f} {r.max_tilt_deg:13.1f}")
    print("\nLift-off from r1 + (2, 2, 0), paper mission case (i), first 4 s: largest tilt [deg], vehicle / desired")
    for name in CONTROLLER_NAMES:
        before = liftoff_tilts_deg(name, None)
        after = liftoff_tilts_deg(name, MAVLINK_TILT_LIMIT)
        print(f"{name:10s} no limit {before[0]:5.1f} / {before[1]:5.1f}   MPC_TILTMAX_AIR 45: {after[0]:5.1f} / {after[1]:5.1f}")


if __name__ == "__main__":
    print_figures()
    sys.exit(0)
