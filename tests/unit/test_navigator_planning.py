"""The navigator's mission plan as a request: asked for, held at rest until delivered, stale plans dropped.

GIVEN the pure autopilot closed around the vehicle model (no process, socket or clock), WHEN a mission starts
with its plan made outside the tick (``Autopilot.plan_off_tick(True)``, as the autopilot process in real time),
THEN the vehicle holds where the path starts until the path is delivered, flies it from then on, and a plan
overtaken by a newer request is dropped; in the tick (the default: lockstep, in-process) the path is the one
``plan_path`` gives, from the very tick the mission starts, as it always was.
"""

from __future__ import annotations

import math

import pytest

from fcu.core.autopilot import Autopilot
from fcu.core.mission import LegKind, Mission, MissionLeg, MissionPath, PathSettings, PlanRequest, plan_path
from fcu.core.modes import Arm, CommandResult, Hold, Mode, StartMission
from fcu.core.navigator import ItemReached, MissionProgress, MissionTracking
from fcu.core.parameters import ParameterTable
from fcu.core.tick import TickInput
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import PAPER_MISSION
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel

RATES = LoopRates()


class Flight:
    """The autopilot and the model stepped together at the attitude rate (as tests/unit/test_autopilot.py)."""

    def __init__(self, start_m=PAPER_MISSION.waypoints_m[0], off_tick: bool = False, **params: float) -> None:
        vehicle = load_vehicle()
        table = ParameterTable.with_gains()
        for name, value in params.items():
            assert table.set(name, value, on_ground=True).accepted
        self.autopilot = Autopilot(vehicle, table, RATES)
        self.autopilot.plan_off_tick(off_tick)
        self.model = QuadrotorModel(vehicle)
        self.sim = self.model.initial_state(at_rest(Vec3(*start_m)))
        self.t_s = 0.0
        self.events: list = []
        self.replies: list = []
        self.commands: list = []

    @property
    def mode(self) -> Mode:
        return self.autopilot.status.mode

    def step(self, requests=()) -> None:
        result = self.autopilot.tick(TickInput(self.sim.vehicle, self.t_s, bool(self.sim.on_ground), True,
                                               tuple(requests)))
        self.replies += result.replies
        self.events += result.events
        self.commands.append(result.rotor_speed_rad_s)
        self.sim = self.model.advance(self.sim, result.rotor_speed_rad_s, self.t_s, RATES.physics_steps_per_attitude,
                                      RATES.physics_dt_s)
        self.t_s += RATES.attitude_dt_s

    def request(self, request) -> CommandResult:
        before = len(self.replies)
        self.step([request])
        return self.replies[before].result

    def run_for(self, seconds: float) -> None:
        end = self.t_s + seconds
        while self.t_s < end:
            self.step()

    def run_until(self, done, timeout_s: float) -> None:
        end = self.t_s + timeout_s
        while not done() and self.t_s < end:
            self.step()
        assert done(), f"not done after {timeout_s} s of vehicle time: mode {self.mode}"

    def reached(self) -> list[int]:
        return [e.seq for e in self.events if isinstance(e, ItemReached)]


def paper_mission() -> Mission:
    legs = tuple(MissionLeg(i, LegKind.WAYPOINT, p, yaw_rad=math.radians(y))
                 for i, (p, y) in enumerate(zip(PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_deg, strict=True)))
    return Mission(legs, len(legs))


def started(off_tick: bool) -> Flight:
    f = Flight(off_tick=off_tick)
    f.autopilot.set_mission(paper_mission())
    assert f.request(Arm()) == CommandResult.ACCEPTED
    f.start_s, f.start_m = f.t_s, f.sim.vehicle.position_m  # the mission starts in this tick (a request's)
    assert f.request(StartMission()) == CommandResult.ACCEPTED
    return f


def test_in_the_tick_the_mission_is_plan_path_s_from_the_tick_it_starts_and_nothing_is_asked_for():
    # GIVEN planning in the tick (the default), WHEN the paper's mission starts
    f = started(off_tick=False)
    # THEN nothing waits for a plan, and the reference is plan_path's from the vehicle at rest at r1, started then
    assert f.autopilot.pending_plan is None
    source, start_s = f.autopilot.status.plan
    assert isinstance(source, MissionPath) and start_s == f.start_s
    settings = PathSettings(total_duration_s=PAPER_MISSION.duration_s, acceptance_radius_m=2.0)
    reference = plan_path(paper_mission().legs, f.start_m, 0.0, f.autopilot.status.home_m, settings)
    for t in [k * 0.01 for k in range(2600)]:
        assert source.sample(t) == reference.sample(t)
    assert source.passes == reference.passes


def test_off_the_tick_the_vehicle_holds_where_the_path_starts_until_it_is_delivered_then_flies_all_of_it():
    # GIVEN planning off the tick, WHEN the paper's mission starts
    f = started(off_tick=True)
    request = f.autopilot.pending_plan
    assert isinstance(request, PlanRequest)
    assert request.legs == paper_mission().legs and request.start_position_m == f.start_m
    # THEN while no plan is delivered the reference rests at the start and the mission is under way at item 0
    f.run_for(0.5)
    assert f.autopilot.pending_plan is request  # the same request, not asked again
    status = f.autopilot.status
    assert status.mission_progress is MissionProgress.ACTIVE and status.mission_seq == 0
    sample = status.plan.sample(f.t_s + 3.0)
    assert sample.position == request.start_position_m and sample.velocity == (0.0, 0.0, 0.0)
    assert f.reached() == []
    assert math.dist(f.sim.vehicle.position_m, PAPER_MISSION.waypoints_m[0]) < 0.05
    # WHEN the path is delivered
    delivered_at_s = f.t_s
    assert f.autopilot.deliver_plan(request, request.plan())
    f.run_for(RATES.position_dt_s)
    # THEN it is flown from the next position tick: every item in order, the paper's 25 s, and it lands
    source, start_s = f.autopilot.status.plan
    assert isinstance(source, MissionPath) and delivered_at_s <= start_s <= delivered_at_s + RATES.position_dt_s
    f.run_until(lambda: f.mode is Mode.DISARMED, 40.0)
    assert f.autopilot.pending_plan is None
    assert f.reached() == list(range(9))
    tracking = [e for e in f.events if isinstance(e, MissionTracking)]
    assert len(tracking) == 1 and tracking[0].duration_s == pytest.approx(25.0, abs=0.05)
    assert tracking[0].rms_error_m < 0.05


def test_off_the_tick_the_flight_is_the_one_in_the_tick_delayed_by_the_wait():
    # GIVEN the same mission flown with the plan in the tick and with it delivered at the first position tick
    in_tick = started(off_tick=False)
    in_tick.run_for(2.0)
    off_tick = started(off_tick=True)
    request = off_tick.autopilot.pending_plan
    assert off_tick.autopilot.deliver_plan(request, request.plan())
    off_tick.run_for(2.0)
    # THEN the path flown is the same plan (same passes), started at the next position tick (within one period)
    (a, a0), (b, b0) = in_tick.autopilot.status.plan, off_tick.autopilot.status.plan
    assert a.passes == b.passes and a.duration_s == b.duration_s
    assert 0.0 < b0 - a0 <= RATES.position_dt_s + 1e-9


def test_a_plan_overtaken_by_a_mode_change_is_dropped_and_a_new_start_asks_again():
    f = started(off_tick=True)
    first = f.autopilot.pending_plan
    # WHEN the ground station asks for HOLD before the plan is back
    assert f.request(Hold()) == CommandResult.ACCEPTED
    f.step()
    # THEN the request is gone, the mission paused, and its plan is dropped when it comes
    assert f.autopilot.pending_plan is None
    assert f.autopilot.status.mission_progress is MissionProgress.PAUSED
    assert not f.autopilot.deliver_plan(first, first.plan())
    f.run_for(0.2)
    assert f.mode is not Mode.MISSION and not isinstance(f.autopilot.status.plan.source, MissionPath)
    # WHEN the mission is started again: a new request, and only its plan is taken
    assert f.request(StartMission()) == CommandResult.ACCEPTED
    f.step()
    second = f.autopilot.pending_plan
    assert second is not None and second.serial > first.serial
    assert not f.autopilot.deliver_plan(first, first.plan())
    assert f.autopilot.deliver_plan(second, second.plan())
    f.run_for(0.1)
    assert isinstance(f.autopilot.status.plan.source, MissionPath)


def test_a_new_current_item_or_mission_while_waiting_asks_again_from_it():
    f = started(off_tick=True)
    first = f.autopilot.pending_plan
    f.autopilot.set_current(3)
    f.run_for(0.02)
    second = f.autopilot.pending_plan
    assert second.serial > first.serial and second.legs[0].seq == 3
    assert f.autopilot.status.mission_seq == 3
    assert not f.autopilot.deliver_plan(first, first.plan())
    f.autopilot.set_mission(Mission(paper_mission().legs[:4], 4))
    f.run_for(0.02)
    third = f.autopilot.pending_plan
    assert third.serial > second.serial and len(third.legs) == 4
    assert not f.autopilot.deliver_plan(second, second.plan())
    assert f.autopilot.deliver_plan(third, third.plan())
    f.run_until(lambda: f.reached() == [0, 1, 2, 3], 30.0)


def test_a_failed_plan_keeps_the_hold_and_the_progress_it_had():
    f = started(off_tick=True)
    request = f.autopilot.pending_plan
    assert f.autopilot.status.mission_progress is MissionProgress.ACTIVE
    assert f.autopilot.plan_failed(request)
    assert not f.autopilot.plan_failed(request)  # said once
    f.run_for(1.0)
    status = f.autopilot.status
    assert f.autopilot.pending_plan is None and status.mission_progress is MissionProgress.NOT_STARTED
    assert status.mode is Mode.MISSION and not isinstance(status.plan.source, MissionPath)
    assert math.dist(f.sim.vehicle.position_m, PAPER_MISSION.waypoints_m[0]) < 0.05
    assert f.reached() == []


def test_a_request_still_waiting_when_planning_goes_back_into_the_tick_is_planned_there():
    f = started(off_tick=True)
    assert f.autopilot.pending_plan is not None
    f.autopilot.plan_off_tick(False)  # real time -> lockstep
    f.run_for(RATES.position_dt_s)
    assert f.autopilot.pending_plan is None
    assert isinstance(f.autopilot.status.plan.source, MissionPath)
    f.run_until(lambda: f.mode is Mode.DISARMED, 40.0)
    assert f.reached() == list(range(9))


def test_a_speed_change_while_waiting_asks_again_timed_by_the_speed():
    f = started(off_tick=True)
    first = f.autopilot.pending_plan
    assert first.settings.total_duration_s == PAPER_MISSION.duration_s
    # WHEN DO_CHANGE_SPEED comes before the plan
    f.autopilot.change_speed(3.0)
    f.run_for(RATES.position_dt_s)
    # THEN a new request, timed by the speed asked for (MIS_DURATION no longer), and the first one is stale
    second = f.autopilot.pending_plan
    assert second.serial > first.serial and second.settings.total_duration_s == 0.0
    assert {leg.cruise_m_s for leg in second.legs} == {3.0}
    assert not f.autopilot.deliver_plan(first, first.plan())
    assert f.autopilot.deliver_plan(second, second.plan())


def test_a_failure_after_requests_overtook_each_other_goes_back_to_the_progress_before_the_first():
    f = started(off_tick=True)
    f.autopilot.set_current(2)
    f.run_for(RATES.position_dt_s)
    request = f.autopilot.pending_plan
    assert request.legs[0].seq == 2
    assert f.autopilot.plan_failed(request)
    assert f.autopilot.status.mission_progress is MissionProgress.NOT_STARTED
