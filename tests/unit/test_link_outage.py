"""The link between autopilot and vehicle lost in flight (a zenoh router down), in-process: what each side does.

GIVEN the pure autopilot and the vehicle model with its rotor watchdog (sim/failsafe.py), stepped together
at the attitude rate as the two processes step them in real time; WHEN no state reaches the autopilot and
no command the vehicle for a while, the autopilot runs its supervisor alone every 0.1 s on the last state it
had (fcu/node.py without vehicle state) and the vehicle's watchdog stops the rotors after 50 ms of vehicle
time; THEN, the link back, the autopilot lands the vehicle from wherever it is: caught in the air after a
short outage, or, after one long enough for the vehicle to fall, disarmed where it lies. The same outage
across two hosts, with real processes and a real router: tests/blackbox/test_two_hosts.py.
"""

from __future__ import annotations

import pytest

from fcu.core.autopilot import Autopilot
from fcu.core.modes import Arm, CommandResult, Mode, ModeChanged, Takeoff
from fcu.core.parameters import ParameterTable
from fcu.core.tick import TickInput
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel
from sim.failsafe import RotorWatchdog

RATES = LoopRates()
SERVICE_TICKS = round(0.1 / RATES.attitude_dt_s)  # fcu/node.py: the supervisor alone every idle_service_s = 0.1 s


class LinkedFlight:
    """Autopilot and vehicle; ``link_up`` False: neither hears the other."""

    def __init__(self) -> None:
        vehicle = load_vehicle()
        self.autopilot = Autopilot(vehicle, ParameterTable.with_gains(), RATES)
        self.model = QuadrotorModel(vehicle)
        self.sim = self.model.initial_state(at_rest(Vec3(0.0, 0.0, 0.0)))
        self.watchdog = RotorWatchdog(0.05)
        self.t_s = 0.0
        self.ticks = 0
        self.last_seen = (self.sim.vehicle, 0.0)  # the last state the autopilot received, and its time
        self.events: list = []
        self.touchdown_speed_m_s: float | None = None  # vertical speed just before the first ground contact

    @property
    def mode(self) -> Mode:
        return self.autopilot.status.mode

    def step(self, requests=(), link_up: bool = True) -> list:
        replies = []
        if link_up:
            self.last_seen = (self.sim.vehicle, self.t_s)
            result = self.autopilot.tick(TickInput(self.sim.vehicle, self.t_s, bool(self.sim.on_ground), True,
                                                   tuple(requests)))
            self.watchdog.received(result.rotor_speed_rad_s, self.t_s)
            replies, events = result.replies, result.events
        elif self.ticks % SERVICE_TICKS == 0:
            state, seen_s = self.last_seen
            events = self.autopilot.tick_without_state(TickInput(state, seen_s)).events
        else:
            events = ()
        self.events += events
        command, _ = self.watchdog.output(self.t_s)
        was_flying, falling_m_s = not self.sim.on_ground, self.sim.vehicle.velocity_m_s.z
        self.sim = self.model.advance(self.sim, command, self.t_s, RATES.physics_steps_per_attitude,
                                      RATES.physics_dt_s)
        if was_flying and self.sim.on_ground and self.touchdown_speed_m_s is None and self.t_s > 1.0:
            self.touchdown_speed_m_s = -falling_m_s
        self.t_s += RATES.attitude_dt_s
        self.ticks += 1
        return replies

    def run(self, seconds: float, link_up: bool = True, until=None) -> list[float]:
        """Step for ``seconds`` (or until ``until()``); the heights flown [m]."""
        heights = []
        end = self.t_s + seconds
        while self.t_s < end and not (until and until()):
            self.step(link_up=link_up)
            heights.append(self.sim.vehicle.position_m.z)
        return heights

    def modes(self) -> list[Mode]:
        return [e.mode for e in self.events if isinstance(e, ModeChanged)]


def _hovering_at(altitude_m: float) -> LinkedFlight:
    f = LinkedFlight()
    assert f.step([Arm()])[0].result == CommandResult.ACCEPTED
    assert f.step([Takeoff(altitude_m)])[0].result == CommandResult.ACCEPTED
    f.run(30.0, until=lambda: f.mode is Mode.HOLD)
    f.run(2.0)
    assert f.mode is Mode.HOLD and f.sim.vehicle.position_m.z == pytest.approx(altitude_m, abs=0.3)
    return f


def test_a_short_outage_the_vehicle_falls_and_the_autopilot_catches_it_in_land():
    # GIVEN a vehicle hovering at 10 m
    f = _hovering_at(10.0)
    # WHEN the link is down for 0.6 s (a router restarted at once)
    during = f.run(0.6, link_up=False)
    # THEN the autopilot switched to LAND on its failsafe, and the vehicle fell with its rotors stopped
    assert f.mode is Mode.LAND
    assert f.watchdog.lost and f.sim.vehicle.velocity_m_s.z < -4.0
    # AND with the link back it is caught well above the ground, then landed gently and disarmed
    after = f.run(60.0, until=lambda: f.mode is Mode.DISARMED)
    assert f.mode is Mode.DISARMED
    assert min(during + after[:500]) > 5.0  # the first second after the return: caught, not crashed
    assert f.touchdown_speed_m_s is not None and f.touchdown_speed_m_s < 1.0
    assert f.modes()[-3:] == [Mode.LAND, Mode.IDLE, Mode.DISARMED]


def test_a_long_outage_the_vehicle_falls_to_the_ground_and_the_autopilot_disarms_it_there():
    # GIVEN a vehicle hovering at 3 m
    f = _hovering_at(3.0)
    # WHEN the link is down for 2 s: longer than a fall from 3 m (0.8 s)
    f.run(2.0, link_up=False)
    # THEN it hit the ground at the speed of a free fall
    assert f.sim.on_ground and f.touchdown_speed_m_s == pytest.approx((2 * 9.81 * 3.0) ** 0.5, rel=0.15)
    # AND with the link back the autopilot, in LAND, sees it landed and disarms it, without lifting it again
    after = f.run(10.0, until=lambda: f.mode is Mode.DISARMED)
    assert f.mode is Mode.DISARMED
    assert max(after) < 0.05
    assert f.modes()[-3:] == [Mode.LAND, Mode.IDLE, Mode.DISARMED]
