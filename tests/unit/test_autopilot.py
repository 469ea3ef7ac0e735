"""The autopilot core closed around the vehicle model in-process: modes, missions, landing.

GIVEN the pure autopilot (supervisor, navigator, loop) and the pure vehicle model, WHEN requests
arrive as the MAVLink edge would hand them over, THEN the vehicle flies what the modes say, on
vehicle time, with no process, socket or clock involved.
"""

from __future__ import annotations

import math

import pytest

from fcu.core.autopilot import Autopilot
from fcu.core.geofence import BreachKind, FenceBreached, FenceCircle
from fcu.core.mission import LegKind, Mission, MissionLeg
from fcu.core.modes import (
    Arm,
    CommandResult,
    Disarm,
    GoTo,
    Hold,
    Land,
    Mode,
    ModeChanged,
    ReturnToLaunch,
    StartMission,
    StartOrbit,
    Takeoff,
    Terminate,
)
from fcu.core.navigator import ItemReached, MissionProgress, MissionTracking, with_cruise_speed
from fcu.core.orbit import Orbit
from fcu.core.parameters import ParameterTable
from fcu.core.tick import TickInput, sample_of
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import PAPER_MISSION
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel

RATES = LoopRates()


class Flight:
    """The autopilot and the model stepped together at the attitude rate, physics at its own."""

    def __init__(self, start_m=(0.0, 0.0, 0.0), **params: float) -> None:
        vehicle = load_vehicle()
        table = ParameterTable.with_gains()
        for name, value in params.items():
            assert table.set(name, value, on_ground=True).accepted
        self.autopilot = Autopilot(vehicle, table, RATES)
        self.model = QuadrotorModel(vehicle)
        self.sim = self.model.initial_state(at_rest(Vec3(*start_m)))
        self.t_s = 0.0
        self.events: list = []
        self.replies: list = []
        self.max_speed_m_s = 0.0
        self.telemetry = None  # the last tick's snapshot

    @property
    def mode(self) -> Mode:
        return self.autopilot.status.mode

    @property
    def position(self) -> Vec3:
        return self.sim.vehicle.position_m

    def step(self, requests=(), gcs_link_lost: bool = False) -> None:
        self.state_in = self.sim.vehicle
        result = self.autopilot.tick(TickInput(self.sim.vehicle, self.t_s, bool(self.sim.on_ground), True,
                                               tuple(requests), gcs_link_lost))
        self.result = result
        self.replies += result.replies
        self.events += result.events
        self.telemetry = result.telemetry
        steps = RATES.physics_steps_per_attitude
        self.sim = self.model.advance(self.sim, result.rotor_speed_rad_s, self.t_s, steps, RATES.physics_dt_s)
        self.t_s += RATES.attitude_dt_s
        self.max_speed_m_s = max(self.max_speed_m_s, math.hypot(*self.sim.vehicle.velocity_m_s))

    def request(self, request) -> CommandResult:
        before = len(self.replies)
        self.step([request])
        return self.replies[before].result

    def run_until(self, done, timeout_s: float) -> None:
        end = self.t_s + timeout_s
        while not done() and self.t_s < end:
            self.step()
        assert done(), f"not done after {timeout_s} s of vehicle time: mode {self.mode}, at {self.position}"

    def run_for(self, seconds: float) -> None:
        end = self.t_s + seconds
        while self.t_s < end:
            self.step()

    def modes(self) -> list[Mode]:
        return [e.mode for e in self.events if isinstance(e, ModeChanged)]


def paper_legs() -> Mission:
    legs = tuple(MissionLeg(i, LegKind.WAYPOINT, p, yaw_rad=math.radians(y))
                 for i, (p, y) in enumerate(zip(PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_deg)))
    return Mission(legs, len(legs))


def test_arm_takeoff_hold_land_and_auto_disarm():
    f = Flight()
    assert f.request(Arm()) == CommandResult.ACCEPTED
    assert f.request(Takeoff(3.0)) == CommandResult.ACCEPTED
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    assert f.position.z == pytest.approx(3.0, abs=0.35)
    f.run_for(5.0)
    assert f.position.z == pytest.approx(3.0, abs=0.1) and math.hypot(f.position.x, f.position.y) < 0.1
    assert f.request(Land()) == CommandResult.ACCEPTED
    f.run_until(lambda: f.mode is Mode.DISARMED, 20.0)
    assert f.modes() == [Mode.IDLE, Mode.TAKEOFF, Mode.HOLD, Mode.LAND, Mode.IDLE, Mode.DISARMED]
    assert f.position.z == pytest.approx(0.0, abs=0.01)
    stopped = f.autopilot.tick(TickInput(f.sim.vehicle, f.t_s, True, True)).rotor_speed_rad_s
    assert stopped == (0.0, 0.0, 0.0, 0.0)


def test_disarm_in_air_is_denied_and_the_vehicle_keeps_flying():
    f = Flight()
    f.request(Arm())
    f.request(Takeoff(2.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    assert f.request(Disarm()) == CommandResult.DENIED
    f.run_for(1.0)
    assert f.mode is Mode.HOLD and f.position.z > 1.5


def test_the_paper_mission_from_the_ground_reaches_every_item_in_order_and_lands():
    f = Flight(start_m=PAPER_MISSION.waypoints_m[0])
    f.autopilot.set_mission(paper_legs())
    f.request(Arm())
    assert f.request(StartMission()) == CommandResult.ACCEPTED
    f.run_until(lambda: f.mode is Mode.DISARMED, 40.0)
    reached = [e.seq for e in f.events if isinstance(e, ItemReached)]
    assert reached == list(range(9))
    tracking = [e for e in f.events if isinstance(e, MissionTracking)]
    assert len(tracking) == 1
    # the paper's 25 s flown as the paper flies it (from r1, no initial offset): centimetres of error
    assert tracking[0].duration_s == pytest.approx(25.0, abs=0.05)
    assert tracking[0].rms_error_m < 0.05
    assert f.modes()[:2] == [Mode.IDLE, Mode.MISSION] and f.modes()[-2:] == [Mode.IDLE, Mode.DISARMED]


def test_rtl_climbs_returns_home_and_lands_there():
    f = Flight(start_m=(1.0, 2.0, 0.0), MPC_XY_CRUISE=3.0)
    f.request(Arm())
    f.request(Takeoff(2.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    assert f.request(GoTo((8.0, 6.0, 4.0))) == CommandResult.ACCEPTED
    f.run_until(lambda: math.dist(f.position, (8.0, 6.0, 4.0)) < 0.2, 20.0)
    assert f.request(ReturnToLaunch()) == CommandResult.ACCEPTED
    f.run_until(lambda: f.mode is Mode.DISARMED, 90.0)
    assert math.hypot(f.position.x - 1.0, f.position.y - 2.0) < 0.3
    assert Mode.RTL in f.modes()


def test_a_mission_paused_and_resumed_goes_on_from_its_current_item():
    f = Flight(start_m=PAPER_MISSION.waypoints_m[0], MIS_DURATION=0.0, MPC_XY_CRUISE=4.0)
    f.autopilot.set_mission(paper_legs())
    f.request(Arm())
    f.request(StartMission())
    f.run_until(lambda: any(isinstance(e, ItemReached) and e.seq == 3 for e in f.events), 60.0)
    assert f.request(Hold()) == CommandResult.ACCEPTED
    f.run_until(lambda: math.hypot(*f.sim.vehicle.velocity_m_s) < 0.2, 10.0)
    assert f.request(StartMission()) == CommandResult.ACCEPTED
    f.run_until(lambda: f.mode is Mode.DISARMED, 120.0)
    reached = [e.seq for e in f.events if isinstance(e, ItemReached)]
    assert reached == list(range(9))
    assert f.max_speed_m_s < 4.0 * 2.0


def test_a_hybrid_gain_set_in_flight_reaches_the_boundary_layer_at_once():
    # GIVEN the hybrid hovering after a take-off, its position layer settled at (F + eta) / (C - K)
    f = Flight()
    f.request(Arm())
    f.request(Takeoff(2.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    f.run_for(3.0)
    table = f.autopilot.params
    # WHEN HYB_ETA_POS is tripled in flight (as a PARAM_SET does) and the loop runs 3 s more
    eta, bound = 3.0 * table.get("HYB_ETA_POS"), table.get("HYB_F_POS")
    assert table.set("HYB_ETA_POS", eta, on_ground=False).accepted
    f.autopilot.apply_parameters()
    f.run_for(3.0)
    # THEN the controller's layer (as the tick's telemetry shows it) has moved to the new steady width, not the old
    c, k = table.get("HYB_C_POS"), table.get("HYB_K_POS")
    phi = f.telemetry.sliding.position_layer
    assert phi == pytest.approx(((bound + eta) / (c - k),) * 3, rel=1e-3)
    assert f.mode is Mode.HOLD


def test_the_tick_snapshot_is_what_the_loop_computed_and_empty_on_the_ground():
    # GIVEN the hybrid on the ground at (1, 2, 0)
    f = Flight(start_m=(1.0, 2.0, 0.0))
    f.step()
    # THEN the snapshot says so: disarmed, rotors stopped, nothing of the loop, home where the vehicle is
    t = f.result.telemetry
    assert t.status.mode is Mode.DISARMED and not t.status.armed and not t.status.flying
    assert t.rotor_speed_rad_s == (0.0, 0.0, 0.0, 0.0) and t.reference is t.wrench is t.command is t.sliding is None
    assert t.status.home_m == (1.0, 2.0, 0.0) and t.state is f.state_in  # shared, not copied
    # WHEN it takes off and climbs for a second
    f.request(Arm())
    f.request(Takeoff(3.0))
    f.run_for(1.0)
    f.step()
    t = f.result.telemetry
    # THEN the snapshot holds the loop's values of this tick: its command is what goes out, the reference and
    # the attitude target of the last position update, S and phi of the hybrid
    assert t.status.mode is Mode.TAKEOFF and t.status.flying and t.status.target_position_m == (1.0, 2.0, 3.0)
    assert t.command.speed_rad_s == f.result.rotor_speed_rad_s == t.rotor_speed_rad_s
    assert t.reference is not None and t.attitude_target is not None and t.wrench.thrust_n > 0.0
    assert t.sliding is not None and all(math.isfinite(phi) for phi in t.sliding.position_layer)
    assert t.status.controller == "hybrid" and not t.safe_output
    # AND it reads as one row of the flight sample schema
    row = sample_of(t)
    assert (row.t_s, row.x_m, row.z_des_m, row.rotor1_rad_s) == (
        t.time_s, t.state.position_m.x, t.reference.position.z, t.rotor_speed_rad_s[0])


def test_a_lost_ground_station_link_is_an_input_of_the_tick():
    # GIVEN the vehicle holding at 2 m, NAV_DLL_ACT = 2 (return to launch)
    f = Flight(NAV_DLL_ACT=2)
    f.request(Arm())
    f.request(Takeoff(2.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    # WHEN the ticks of one position period are told the link is lost THEN the failsafe returns home, said in the
    # status
    for _ in range(RATES.attitude_ticks_per_position):
        f.step(gcs_link_lost=True)
    assert f.mode is Mode.RTL and f.result.telemetry.status.failsafe


def test_a_new_mission_shows_in_the_status_at_once_without_a_tick():
    # GIVEN the paper's mission being flown (item 1 or later)
    f = Flight(start_m=PAPER_MISSION.waypoints_m[0])
    f.autopilot.set_mission(paper_legs())
    f.request(Arm())
    f.request(StartMission())
    f.run_until(lambda: f.autopilot.status.mission_seq >= 1, 20.0)
    assert f.autopilot.status.mission_progress is MissionProgress.ACTIVE
    # WHEN a new mission is stored (a completed upload), before any further tick
    f.autopilot.set_mission(paper_legs())
    # THEN the status (what MISSION_CURRENT is built from) already says it has not started, from item 0
    assert f.autopilot.status.mission_progress is MissionProgress.NOT_STARTED
    assert f.autopilot.status.mission_seq == 0


def test_a_fence_crossed_in_flight_holds_near_it_and_says_so():
    # GIVEN an inclusion circle of 8 m around home (GF_ACTION hold, PX4's default)
    f = Flight(MPC_XY_CRUISE=3.0)
    f.autopilot.set_geofence_areas((FenceCircle((0.0, 0.0), 8.0),))
    f.request(Arm())
    f.request(Takeoff(3.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    # WHEN sent to a point 20 m east
    assert f.request(GoTo((20.0, 0.0, 3.0))) == CommandResult.ACCEPTED
    f.run_until(lambda: any(isinstance(e, FenceBreached) for e in f.events), 20.0)
    # THEN the breach is an event once, the mode holds (again) where it crossed, and it stays near there
    (breach,) = [e for e in f.events if isinstance(e, FenceBreached)]
    assert breach.breach.kind is BreachKind.OUTSIDE_INCLUSION and breach.action == "hold"
    assert 7.9 < f.position.x < 9.5
    f.run_for(8.0)
    assert f.mode is Mode.HOLD and f.position.x < 11.0


def test_rtl_lands_at_the_nearest_rally_point_not_at_home():
    f = Flight(MPC_XY_CRUISE=3.0, RTL_RETURN_ALT=4.0, RTL_DESCEND_ALT=3.0, RTL_LAND_DELAY=1.0)
    f.autopilot.set_rally_points(((15.0, 0.0), (-20.0, 0.0)))
    f.request(Arm())
    f.request(Takeoff(3.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    assert f.request(GoTo((10.0, 0.0, 3.0))) == CommandResult.ACCEPTED
    f.run_until(lambda: math.dist(f.position, (10.0, 0.0, 3.0)) < 0.3, 20.0)
    assert f.request(ReturnToLaunch()) == CommandResult.ACCEPTED
    f.run_until(lambda: f.mode is Mode.DISARMED, 60.0)
    assert math.hypot(f.position.x - 15.0, f.position.y) < 0.5


def test_an_orbit_is_flown_on_its_circle_at_its_speed():
    # GIVEN a vehicle hovering at 5 m
    f = Flight()
    assert f.request(Arm()) == CommandResult.ACCEPTED
    assert f.request(Takeoff(5.0)) == CommandResult.ACCEPTED
    f.run_until(lambda: f.mode is Mode.HOLD, 20.0)
    # WHEN it orbits 8 m east of it, radius 8 m at 3 m/s
    assert f.request(StartOrbit(Orbit((8.0, 0.0, 5.0), 8.0, 3.0))) == CommandResult.ACCEPTED
    assert f.mode is Mode.ORBIT
    f.run_for(10.0)
    # THEN after the approach and the ramp it stays on the circle at the speed
    radii, speeds = [], []
    for _ in range(1000):
        f.step()
        radii.append(math.hypot(f.position.x - 8.0, f.position.y))
        speeds.append(math.hypot(*f.sim.vehicle.velocity_m_s[:2]))
    assert 7.7 < min(radii) and max(radii) < 8.3, (min(radii), max(radii))
    assert sum(speeds) / len(speeds) == pytest.approx(3.0, abs=0.15)


def test_change_speed_in_flight_replans_the_reposition_at_the_new_speed():
    f = Flight()
    f.request(Arm())
    f.request(Takeoff(5.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 20.0)
    assert f.request(GoTo((0.0, 30.0, 5.0))) == CommandResult.ACCEPTED
    f.run_for(3.0)
    # WHEN the speed is set to 2 m/s THEN the rest of the leg is flown at 2 m/s at most, and reaches it
    f.autopilot.change_speed(2.0)
    f.run_for(1.0)
    f.max_speed_m_s = 0.0
    f.run_for(30.0)
    assert 1.8 < f.max_speed_m_s < 2.2, f.max_speed_m_s
    assert f.autopilot.cruise_speed_m_s == 2.0


def test_change_speed_in_a_mission_times_the_rest_of_it_by_the_new_speed_until_an_item_changes_it():
    # GIVEN a mission flown by speed (MIS_DURATION 0) at MPC_XY_CRUISE 5 m/s: up, 40 m north, then 20 m east at
    # 4 m/s (the mission's own DO_CHANGE_SPEED before its last leg)
    f = Flight(MIS_DURATION=0.0)
    legs = (MissionLeg(0, LegKind.TAKEOFF, Vec3(0.0, 0.0, 5.0)), MissionLeg(1, LegKind.WAYPOINT, Vec3(0.0, 40.0, 5.0)),
            MissionLeg(3, LegKind.WAYPOINT, Vec3(20.0, 40.0, 5.0), cruise_m_s=4.0))
    f.autopilot.set_mission(Mission(legs, 4))
    f.request(Arm())
    assert f.request(StartMission()) == CommandResult.ACCEPTED
    f.run_until(lambda: f.position.y > 8.0, 30.0)
    # WHEN the speed is set to 1.5 m/s in flight
    f.autopilot.change_speed(1.5)
    f.run_for(4.0)  # the leg re-planned from where the vehicle is: it first slows down from its 5 m/s
    f.max_speed_m_s = 0.0
    f.run_until(lambda: f.position.y > 39.0, 80.0)
    # THEN the leg being flown is timed by 1.5 m/s (the mission path's minimum-snap pieces peak up to ~1.2 times
    # the speed that times them, as at MPC_XY_CRUISE: 4.66 m/s at 5 before the change)
    assert 1.4 < f.max_speed_m_s < 1.5 * 1.25, f.max_speed_m_s
    # AND the mission goes on to its end
    f.run_until(lambda: f.position.x > 19.0, 60.0)


def test_a_speed_asked_for_applies_up_to_the_leg_a_mission_item_gives_another_speed():
    legs = [MissionLeg(1, LegKind.WAYPOINT, Vec3(0.0, 40.0, 5.0)), MissionLeg(2, LegKind.WAYPOINT, Vec3(0.0, 50.0, 5.0)),
            MissionLeg(4, LegKind.WAYPOINT, Vec3(20.0, 40.0, 5.0), cruise_m_s=4.0),
            MissionLeg(5, LegKind.WAYPOINT, Vec3(20.0, 0.0, 5.0), cruise_m_s=4.0)]
    assert [leg.cruise_m_s for leg in with_cruise_speed(legs, 1.5)] == [1.5, 1.5, 4.0, 4.0]


def test_a_termination_stops_the_rotors_and_outlives_a_vehicle_restart():
    f = Flight(CBRK_FLIGHTTERM=0)
    f.request(Arm())
    f.request(Takeoff(3.0))
    f.run_until(lambda: f.mode is Mode.HOLD, 15.0)
    # WHEN terminated THEN the rotors stop at once and the vehicle falls to the ground
    assert f.request(Terminate()) == CommandResult.ACCEPTED
    assert f.result.rotor_speed_rad_s == (0.0, 0.0, 0.0, 0.0) and f.mode is Mode.TERMINATION
    f.run_until(lambda: f.position.z < 0.05, 5.0)
    # AND the vehicle process restarting does not clear it (only the autopilot's restart does, PX4's reboot)
    f.autopilot.vehicle_restarted()
    assert f.mode is Mode.TERMINATION and f.request(Arm()) == CommandResult.TEMPORARILY_REJECTED
