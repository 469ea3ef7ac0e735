"""Unit tests of the pure mode / arming supervisor (fcu.core.modes), GIVEN / WHEN / THEN."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu.core.geofence import Breach, BreachKind
from fcu.core.modes import (
    REQUEST_TYPES,
    TICKS,
    TRANSITIONS,
    Arm,
    CommandResult,
    Conditions,
    Disarm,
    GeofenceAction,
    GoTo,
    Hold,
    Land,
    LandedState,
    LinkLossAction,
    ManualLossAction,
    MissionEnd,
    Mode,
    OffboardLossAction,
    ReturnToLaunch,
    RtlPhase,
    SetMode,
    StartMission,
    StartOrbit,
    SupervisorSettings,
    SupervisorState,
    Takeoff,
    Terminate,
    cannot_run,
    initial_state,
    landed_state,
    next_state,
)
from fcu.core.orbit import Orbit

GROUND = Conditions(position_m=(0.0, 0.0, 0.0), on_ground=True, mission_count=3)


def air(z: float = 5.0, x: float = 0.0, y: float = 0.0, **kw) -> Conditions:
    return Conditions(position_m=(x, y, z), on_ground=False, mission_count=kw.pop("mission_count", 3), **kw)


def run(state, cond, now_s, *requests, s=SupervisorSettings()):
    return next_state(state, cond, now_s, requests, s)


def armed_idle(now_s: float = 0.0) -> SupervisorState:
    step = run(initial_state(), GROUND, now_s, Arm())
    assert step.state.mode is Mode.IDLE
    return step.state


def state_in(mode: Mode) -> SupervisorState:
    """A reachable state in each mode (driven through the supervisor itself)."""
    s = armed_idle()
    if mode is Mode.DISARMED:
        return initial_state()
    if mode is Mode.IDLE:
        return s
    s = run(s, GROUND, 0.1, Takeoff(5.0)).state
    if mode is Mode.TAKEOFF:
        return run(s, air(1.0), 0.2).state
    s = run(s, air(5.0), 0.3).state
    assert s.mode is Mode.HOLD
    if mode is Mode.HOLD:
        return s
    if mode in (Mode.OFFBOARD, Mode.POSCTL, Mode.ALTCTL, Mode.STABILIZED, Mode.FOLLOW_TARGET):
        s = run(s, air(5.0, offboard_signal=True, manual_control=True), 0.4, SetMode(mode)).state
        assert s.mode is mode
        return s
    request = {Mode.MISSION: StartMission(), Mode.LAND: Land(), Mode.RTL: ReturnToLaunch(), Mode.ORBIT: StartOrbit(ORBIT),
               Mode.TERMINATION: Terminate()}[mode]
    s = run(s, air(5.0), 0.4, request).state
    assert s.mode is mode
    return s


ORBIT = Orbit((0.0, 0.0, 5.0), 10.0, 2.0)
ALL_REQUESTS = [
    StartOrbit(ORBIT),
    Terminate(),
    Arm(),
    Disarm(),
    Disarm(force=True),
    Takeoff(None),
    Takeoff(3.0),
    Takeoff(math.nan),
    Takeoff(-1.0),
    Land(),
    ReturnToLaunch(),
    StartMission(),
    Hold(),
] + [SetMode(m) for m in Mode]
CONDITIONS = [
    GROUND,
    air(5.0),
    air(5.0, state_valid=False),
    Conditions(on_ground=True, state_valid=False),
    air(5.0, mission_count=0),
    air(5.0, offboard_signal=True, manual_control=True),
    Conditions(on_ground=True, offboard_signal=True, manual_control=True),
]


# --- the tables ---------------------------------------------------------------------------------------------


def test_transition_table_is_complete():
    assert set(TRANSITIONS) == set(itertools.product(Mode, REQUEST_TYPES))
    assert set(TICKS) == set(Mode)


@pytest.mark.parametrize("mode", list(Mode))
def test_every_mode_times_every_request_gives_a_defined_result(mode):
    # GIVEN a vehicle in each mode, WHEN any request arrives under any conditions
    for request, cond in itertools.product(ALL_REQUESTS, CONDITIONS):
        step = run(state_in(mode), cond, 1.0, request)
        # THEN exactly one reply, a result and a reason, and a consistent state
        (reply,) = step.replies
        assert reply.result in CommandResult
        assert isinstance(reply.reason, str) and reply.reason
        assert step.state.armed == (step.state.mode not in (Mode.DISARMED, Mode.TERMINATION))


# --- arming ---------------------------------------------------------------------------------------------------


def test_prearm_failures_name_what_failed():
    # GIVEN a disarmed vehicle WHEN arming with a bad estimate in the air THEN both checks are named
    step = run(initial_state(), Conditions(on_ground=False, state_valid=False), 0.0, Arm())
    (reply,) = step.replies
    assert reply.result is CommandResult.TEMPORARILY_REJECTED
    assert "state estimate not valid" in reply.reason and "not on the ground" in reply.reason
    assert step.state.mode is Mode.DISARMED and not step.state.armed
    reply = run(initial_state(), Conditions(on_ground=True, state_valid=False), 0.0, Arm()).replies[0]
    assert "state estimate not valid" in reply.reason and "ground" not in reply.reason
    reply = run(initial_state(), Conditions(on_ground=False), 0.0, Arm()).replies[0]
    assert reply.reason == "Arming denied: not on the ground"


def test_arm_sets_home_and_arming_twice_is_accepted():
    step = run(initial_state(), Conditions(position_m=(1.0, 2.0, 0.5)), 0.0, Arm(), Arm())
    assert [r.result for r in step.replies] == [CommandResult.ACCEPTED] * 2
    assert step.replies[1].reason == "Already armed"
    assert step.state.home_m == (1.0, 2.0, 0.5) and step.state.armed
    assert [(e.previous, e.mode) for e in step.events] == [(Mode.DISARMED, Mode.IDLE)]


def test_takeoff_while_disarmed_selects_takeoff_and_arming_takes_off_as_px4():
    # GIVEN a disarmed vehicle WHEN a takeoff to 4 m is asked THEN ACCEPTED (PX4 switches to AUTO.TAKEOFF disarmed)
    step = run(initial_state(), GROUND, 0.0, Takeoff(4.0))
    assert step.replies[0].result is CommandResult.ACCEPTED
    assert step.state.mode is Mode.DISARMED and step.state.selected_mode is Mode.TAKEOFF
    # WHEN it is armed THEN it takes off to the altitude asked for
    step = run(step.state, GROUND, 0.1, Arm())
    assert step.replies[0].result is CommandResult.ACCEPTED
    assert step.state.mode is Mode.TAKEOFF and step.state.takeoff_z_m == 4.0 and step.state.selected_mode is None
    # AND a bad altitude is refused disarmed too, nothing selected
    step = run(initial_state(), GROUND, 0.0, Takeoff(500.0))
    assert step.replies[0].result is CommandResult.DENIED and step.state.selected_mode is None


def test_orbit_selected_disarmed_prevents_arming_and_is_refused_on_the_ground():
    # GIVEN a disarmed vehicle WHEN an orbit is asked THEN ACCEPTED and selected (PX4), and arming is refused
    step = run(initial_state(), GROUND, 0.0, StartOrbit(ORBIT))
    assert step.replies[0].result is CommandResult.ACCEPTED and step.state.selected_mode is Mode.ORBIT
    step = run(step.state, GROUND, 0.1, Arm())
    assert step.replies[0].result is CommandResult.TEMPORARILY_REJECTED and "ORBIT" in step.replies[0].reason
    assert step.state.mode is Mode.DISARMED
    # GIVEN armed on the ground WHEN an orbit is asked THEN DENIED: take off first
    step = run(armed_idle(), GROUND, 0.0, StartOrbit(ORBIT))
    assert step.replies[0].result is CommandResult.DENIED and step.state.mode is Mode.IDLE


def test_orbit_in_the_air_enters_orbit_and_a_new_orbit_changes_it():
    hold = state_in(Mode.HOLD)
    step = run(hold, air(5.0), 1.0, StartOrbit(ORBIT))
    assert step.state.mode is Mode.ORBIT and step.state.orbit == ORBIT
    other = Orbit((1.0, 2.0, 5.0), 5.0, -1.0)
    step = run(step.state, air(5.0), 1.1, StartOrbit(other))
    assert step.replies[0].result is CommandResult.ACCEPTED and step.state.orbit == other
    # AND without a valid estimate it is refused
    step3 = run(hold, Conditions(position_m=(0.0, 0.0, 5.0), on_ground=False, state_valid=False), 1.0, StartOrbit(ORBIT))
    assert step3.replies[0].result is CommandResult.TEMPORARILY_REJECTED


def test_termination_stops_everything_and_is_latched():
    # GIVEN a hovering vehicle WHEN terminated THEN TERMINATION, not armed
    step = run(state_in(Mode.HOLD), air(5.0), 1.0, Terminate())
    assert step.replies[0].result is CommandResult.ACCEPTED
    assert step.state.mode is Mode.TERMINATION and not step.state.armed
    # WHEN anything is asked after, even on the ground THEN refused; arming TEMPORARILY_REJECTED as PX4's arming
    for request in (Arm(), Takeoff(3.0), StartMission(), SetMode(Mode.HOLD), ReturnToLaunch()):
        later = run(step.state, GROUND, 2.0, request)
        assert later.replies[0].result in (CommandResult.DENIED, CommandResult.TEMPORARILY_REJECTED)
        assert later.state.mode is Mode.TERMINATION
    assert run(step.state, GROUND, 2.0, Arm()).replies[0].result is CommandResult.TEMPORARILY_REJECTED
    # AND disarmed, a termination is DENIED (PX4)
    assert run(initial_state(), GROUND, 0.0, Terminate()).replies[0].result is CommandResult.DENIED


def test_takeoff_default_altitude_from_settings_and_bad_altitude_denied():
    s = SupervisorSettings(takeoff_alt_m=4.0)
    for request in (Takeoff(None), Takeoff(math.nan), SetMode(Mode.TAKEOFF)):
        state = run(armed_idle(), GROUND, 0.0, request, s=s).state
        assert state.mode is Mode.TAKEOFF and state.takeoff_z_m == 4.0
    (reply,) = run(armed_idle(), GROUND, 0.0, Takeoff(500.0)).replies
    assert reply.result is CommandResult.DENIED and "500.0 m" in reply.reason


def test_unarmed_auto_disarm_after_preflight_timeout():
    s = SupervisorSettings(disarm_preflight_s=10.0)
    state = armed_idle(0.0)
    assert run(state, GROUND, 9.9, s=s).state.mode is Mode.IDLE
    assert run(state, GROUND, 10.0, s=s).state.mode is Mode.DISARMED


# --- disarm in the air ------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [Mode.TAKEOFF, Mode.MISSION, Mode.HOLD, Mode.LAND, Mode.RTL])
def test_disarm_in_air_refused_unless_forced(mode):
    state = state_in(mode)
    step = run(state, air(2.0), 1.0, Disarm())  # 2 m: below the 5 m takeoff target
    assert step.replies[0].result is CommandResult.DENIED and "in air" in step.replies[0].reason
    assert step.state.mode is mode and step.state.armed
    step = run(state, air(2.0), 1.0, Disarm(force=True))
    assert step.replies[0].result is CommandResult.ACCEPTED
    assert step.state.mode is Mode.DISARMED and not step.state.armed


# --- flights ----------------------------------------------------------------------------------------------


def test_full_flight_arm_takeoff_mission_hold_land_auto_disarm():
    # GIVEN a vehicle on the ground with a 3-item mission
    t, state = 0.0, initial_state()
    state = run(state, GROUND, t, Arm()).state
    # WHEN it takes off (MAVSDK: NaN altitude -> MIS_TAKEOFF_ALT 2.5 m)
    step = run(state, GROUND, t, Takeoff(math.nan))
    state = step.state
    assert step.replies[0].result is CommandResult.ACCEPTED and state.mode is Mode.TAKEOFF
    assert landed_state(state) is LandedState.TAKEOFF
    for z in (0.5, 1.5, 2.0):
        t += 0.5
        state = run(state, air(z), t).state
        assert state.mode is Mode.TAKEOFF
    t += 0.5
    state = run(state, air(2.3), t).state
    assert state.mode is Mode.HOLD and state.target_position_m == (0.0, 0.0, 2.5)  # the takeoff target
    # AND starts the mission with a mode change (DO_SET_MODE AUTO.MISSION at the edge)
    state = run(state, air(2.5), t, SetMode(Mode.MISSION)).state
    assert state.mode is Mode.MISSION
    t += 10.0
    state = run(state, air(3.0, x=10.0), t).state
    assert state.mode is Mode.MISSION
    # THEN the finished mission holds
    state = run(state, air(3.0, x=20.0, mission_finished=True), t).state
    assert state.mode is Mode.HOLD and state.target_position_m == (20.0, 0.0, 3.0)
    # WHEN it lands
    state = run(state, air(3.0, x=20.0), t, Land()).state
    assert state.mode is Mode.LAND and landed_state(state) is LandedState.LANDING
    t += 3.0
    state = run(state, air(0.5, x=20.0), t).state
    assert state.mode is Mode.LAND
    t += 1.0
    landed = Conditions(position_m=(20.0, 0.0, 0.0), on_ground=True, mission_count=3)
    step = run(state, landed, t)
    state = step.state
    assert state.mode is Mode.IDLE and state.armed and step.events[0].reason == "Landed"
    # THEN it auto-disarms 2 s of vehicle time later, not before
    assert run(state, landed, t + 1.99).state.mode is Mode.IDLE
    step = run(run(state, landed, t + 1.0).state, landed, t + 2.0)
    assert step.state.mode is Mode.DISARMED and not step.state.armed
    assert "Auto-disarmed" in step.events[0].reason


def test_mission_from_the_ground_without_takeoff_item():
    # GIVEN armed on the ground WHEN the mission starts THEN MISSION at once (the flyer climbs the first leg)
    step = run(armed_idle(), GROUND, 0.0, StartMission())
    assert step.replies[0].reason == "Mission started from the ground"
    state = step.state
    assert state.mode is Mode.MISSION
    state = run(state, GROUND, 0.5).state  # still on the ground, rotors spinning up: stays in MISSION
    assert state.mode is Mode.MISSION


def test_mission_without_items_denied_and_cleared_mission_holds():
    (reply,) = run(armed_idle(), Conditions(mission_count=0), 0.0, StartMission()).replies
    assert reply.result is CommandResult.DENIED and "no mission" in reply.reason
    state = state_in(Mode.MISSION)
    assert run(state, air(5.0, mission_count=0), 2.0).state.mode is Mode.HOLD


@pytest.mark.parametrize(
    ("end", "mode"), [(MissionEnd.HOLD, Mode.HOLD), (MissionEnd.LAND, Mode.LAND), (MissionEnd.RTL, Mode.RTL)]
)
def test_mission_end_follows_last_item(end, mode):
    state = state_in(Mode.MISSION)
    assert run(state, air(5.0, mission_finished=True, mission_end=end), 2.0).state.mode is mode


def test_rtl_climbs_returns_and_lands():
    s = SupervisorSettings(rtl_return_alt_m=10.0)
    state = run(state_in(Mode.HOLD), air(5.0, x=30.0, y=40.0), 1.0, ReturnToLaunch(), s=s).state
    assert state.mode is Mode.RTL and state.rtl_phase is RtlPhase.CLIMB
    assert state.target_position_m == (30.0, 40.0, 10.0)
    state = run(state, air(8.0, x=30.0, y=40.0), 2.0, s=s).state
    assert state.rtl_phase is RtlPhase.CLIMB
    state = run(state, air(9.8, x=30.0, y=40.0), 3.0, s=s).state
    assert state.rtl_phase is RtlPhase.RETURN and state.target_position_m == (0.0, 0.0, 10.0)
    state = run(state, air(10.0, x=3.0, y=4.0), 4.0, s=s).state
    assert state.rtl_phase is RtlPhase.RETURN
    state = run(state, air(10.0, x=0.3, y=0.4), 5.0, s=s).state
    assert state.rtl_phase is RtlPhase.LAND and state.mode is Mode.RTL
    assert landed_state(state) is LandedState.LANDING
    state = run(state, air(2.0), 6.0, s=s).state
    assert state.mode is Mode.RTL
    state = run(state, GROUND, 7.0, s=s).state
    assert state.mode is Mode.IDLE
    assert run(state, GROUND, 9.0, s=s).state.mode is Mode.DISARMED


def test_rtl_above_return_altitude_keeps_altitude():
    s = SupervisorSettings(rtl_return_alt_m=10.0)
    state = run(state_in(Mode.HOLD), air(25.0, x=50.0), 1.0, ReturnToLaunch(), s=s).state
    assert state.rtl_phase is RtlPhase.RETURN and state.rtl_z_m == 25.0


def test_rtl_on_the_ground_denied():
    (reply,) = run(armed_idle(), GROUND, 0.0, ReturnToLaunch()).replies
    assert reply.result is CommandResult.DENIED and "on the ground" in reply.reason


# --- failsafe -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [Mode.TAKEOFF, Mode.MISSION, Mode.HOLD, Mode.RTL])
def test_state_loss_in_air_lands(mode):
    state = state_in(mode)
    step = run(state, air(5.0, state_valid=False), 2.0)
    assert step.state.mode is Mode.LAND
    assert "Failsafe" in step.events[0].reason and "state estimate" in step.events[0].reason
    # AND position commands are temporarily rejected meanwhile, land is still accepted
    (reply,) = run(step.state, air(5.0, state_valid=False), 2.1, StartMission()).replies
    assert reply.result is CommandResult.TEMPORARILY_REJECTED
    (reply,) = run(step.state, air(5.0, state_valid=False), 2.1, Hold()).replies
    assert reply.result is CommandResult.TEMPORARILY_REJECTED
    assert run(step.state, air(5.0, state_valid=False), 2.1, Land()).replies[0].result is CommandResult.ACCEPTED


def test_set_mode_to_ground_modes_unsupported():
    for mode in (Mode.DISARMED, Mode.IDLE):
        (reply,) = run(state_in(Mode.HOLD), air(), 1.0, SetMode(mode)).replies
        assert reply.result is CommandResult.UNSUPPORTED


# --- property: random request / condition sequences ---------------------------------------------------------

requests_st = st.one_of(
    st.just(Arm()),
    st.builds(Disarm, st.booleans()),
    st.builds(Takeoff, st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True))),
    st.just(Land()),
    st.just(ReturnToLaunch()),
    st.just(StartMission()),
    st.just(Hold()),
    st.builds(SetMode, st.sampled_from(list(Mode))),
)
finite = st.floats(-100.0, 100.0)
conditions_st = st.builds(
    Conditions,
    position_m=st.tuples(finite, finite, finite),
    velocity_mps=st.tuples(finite, finite, finite),
    on_ground=st.booleans(),
    state_valid=st.booleans(),
    mission_count=st.integers(0, 3),
    mission_finished=st.booleans(),
    mission_end=st.sampled_from(list(MissionEnd)),
    target_reached=st.booleans(),
    offboard_signal=st.booleans(),
    manual_control=st.booleans(),
)
ticks_st = st.lists(st.tuples(st.floats(0.0, 3.0), conditions_st, st.lists(requests_st, max_size=3)), max_size=30)


@settings(max_examples=300, deadline=None)
@given(ticks_st)
def test_random_sequences_keep_the_invariants(ticks):
    state, t = initial_state(), 0.0
    for dt, cond, requests in ticks:
        t += dt
        before = state
        step = next_state(state, cond, t, requests)
        state = step.state
        assert len(step.replies) == len(requests)
        assert all(r.result in CommandResult and r.reason for r in step.replies)
        assert state.armed == (state.mode is not Mode.DISARMED)
        if state.mode is Mode.TAKEOFF:
            assert state.takeoff_z_m is not None and math.isfinite(state.takeoff_z_m)
        if state.mode is Mode.RTL:
            assert state.rtl_phase is not None and state.rtl_z_m is not None
        # never disarmed while airborne unless a forced disarm was accepted in this very tick (the default
        # loss actions never disarm)
        if state.mode is Mode.DISARMED and before.mode is not Mode.DISARMED and not cond.on_ground:
            assert any(
                isinstance(r.request, Disarm) and r.request.force and r.result is CommandResult.ACCEPTED
                for r in step.replies
            )
        for event in step.events:
            assert event.previous is not event.mode and event.reason


def test_goto_in_the_air_holds_at_the_new_point_and_is_denied_on_the_ground():
    # GIVEN an armed vehicle on the ground
    state = run(initial_state(), GROUND, 0.0, Arm()).state
    # WHEN a reposition arrives on the ground THEN it is denied (take off first)
    step = run(state, GROUND, 0.1, GoTo((5.0, 5.0, 3.0)))
    assert step.replies[0].result is CommandResult.DENIED and step.state.mode is Mode.IDLE
    # GIVEN it is holding in the air
    state = run(step.state, GROUND, 0.2, Takeoff(3.0)).state
    state = run(state, air(3.0), 5.0).state
    assert state.mode is Mode.HOLD
    # WHEN a reposition arrives THEN HOLD is entered again at the new point with the new heading
    step = run(state, air(3.0), 6.0, GoTo((5.0, 6.0, 4.0), 1.0))
    assert step.replies[0].result is CommandResult.ACCEPTED
    assert step.state.mode is Mode.HOLD and step.state.target_position_m == (5.0, 6.0, 4.0)
    assert step.state.target_yaw_rad == 1.0 and step.state.entered_s == 6.0
    # a non-finite point is refused and changes nothing
    bad = run(step.state, air(3.0), 7.0, GoTo((math.nan, 0.0, 4.0)))
    assert bad.replies[0].result is CommandResult.DENIED and bad.state.target_position_m == (5.0, 6.0, 4.0)


@pytest.mark.parametrize(("action", "mode"), [(LinkLossAction.CONTINUE, Mode.MISSION), (LinkLossAction.HOLD, Mode.HOLD),
                                              (LinkLossAction.RTL, Mode.RTL), (LinkLossAction.LAND, Mode.LAND)])
def test_a_lost_ground_station_link_acts_once_per_loss_as_nav_dll_act_says(action, mode):
    s = SupervisorSettings(link_loss_action=action)
    state = run(initial_state(), GROUND, 0.0, Arm(), s=s).state
    state = run(state, air(5.0), 1.0, StartMission(), s=s).state
    assert state.mode is Mode.MISSION
    # WHEN the link is lost in flight THEN the action is taken once
    lost = air(5.0, gcs_link_lost=True)
    step = run(state, lost, 2.0, s=s)
    assert step.state.mode is mode and step.state.gcs_link_lost
    if mode is not Mode.MISSION:
        assert step.events[0].reason.startswith("Failsafe: ground-station link lost")
    # the ground station's own command afterwards is obeyed (no second failsafe while still lost)
    after = run(step.state, lost, 3.0, StartMission(), s=s)
    assert after.state.mode is Mode.MISSION
    assert run(after.state, lost, 4.0, s=s).state.mode is Mode.MISSION
    # WHEN the link comes back THEN the flag clears and the mode stays
    back = run(after.state, air(5.0), 5.0, s=s).state
    assert not back.gcs_link_lost and back.mode is Mode.MISSION


def test_a_lost_link_on_the_ground_does_nothing():
    s = SupervisorSettings(link_loss_action=LinkLossAction.LAND)
    state = run(initial_state(), GROUND, 0.0, Arm(), s=s).state
    step = run(state, Conditions(on_ground=True, mission_count=3, gcs_link_lost=True), 1.0, s=s)
    assert step.state.mode is Mode.IDLE and step.events == ()


# --- offboard and the stick modes -----------------------------------------------------------------------------

SIGNALS = {"offboard_signal": True, "manual_control": True}
SETPOINT_MODES = (Mode.OFFBOARD, Mode.POSCTL, Mode.ALTCTL, Mode.STABILIZED)


def test_what_each_mode_needs_to_run():
    # GIVEN no setpoints and no sticks THEN offboard and the stick modes name what they miss
    assert cannot_run(Mode.OFFBOARD, air()) == ["no offboard setpoints (none within COM_OF_LOSS_T)"]
    for mode in (Mode.POSCTL, Mode.ALTCTL, Mode.STABILIZED):
        assert cannot_run(mode, air()) == ["no manual control (MANUAL_CONTROL within COM_RC_LOSS_T)"]
    # position and altitude need the estimate, STABILIZED only the sticks
    assert "state estimate not valid" in cannot_run(Mode.OFFBOARD, air(state_valid=False, **SIGNALS))
    assert "state estimate not valid" in cannot_run(Mode.POSCTL, air(state_valid=False, **SIGNALS))
    assert cannot_run(Mode.STABILIZED, air(state_valid=False, **SIGNALS)) == []
    assert all(cannot_run(m, air(**SIGNALS)) == [] for m in SETPOINT_MODES)


@pytest.mark.parametrize("mode", SETPOINT_MODES)
def test_a_switch_without_its_input_is_refused_with_the_reason_and_accepted_with_it(mode):
    # GIVEN a vehicle holding in the air with neither setpoints nor sticks
    hold = state_in(Mode.HOLD)
    # WHEN the ground station switches THEN it is refused, saying what is missing, and the vehicle holds on
    step = run(hold, air(), 1.0, SetMode(mode))
    (reply,) = step.replies
    assert reply.result is CommandResult.TEMPORARILY_REJECTED
    assert reply.reason.startswith(f"Switching to {mode.value} is currently not possible: no ")
    assert step.state.mode is Mode.HOLD
    # WHEN the input is arriving THEN the mode is entered (not flown as something else)
    step = run(hold, air(**SIGNALS), 1.0, SetMode(mode))
    assert step.replies[0].result is CommandResult.ACCEPTED
    assert step.state.mode is mode and step.events[0].mode is mode


def test_position_mode_is_no_longer_hold():
    step = run(state_in(Mode.HOLD), air(**SIGNALS), 1.0, SetMode(Mode.POSCTL))
    assert step.state.mode is Mode.POSCTL


def test_offboard_selected_while_disarmed_is_entered_by_arming():
    # GIVEN a disarmed vehicle and a setpoint stream WHEN offboard is selected THEN accepted, still disarmed
    ground = Conditions(on_ground=True, offboard_signal=True)
    step = run(initial_state(), ground, 0.0, SetMode(Mode.OFFBOARD))
    assert step.replies[0].result is CommandResult.ACCEPTED
    assert step.state.mode is Mode.DISARMED and step.state.selected_mode is Mode.OFFBOARD
    # WHEN it arms without the stream THEN arming is refused with the reason
    (reply,) = run(step.state, GROUND, 0.5, Arm()).replies
    assert reply.result is CommandResult.TEMPORARILY_REJECTED and "OFFBOARD: no offboard setpoints" in reply.reason
    # WHEN it arms with the stream THEN it is armed in OFFBOARD, on the ground, home set
    armed = run(step.state, ground, 1.0, Arm())
    assert armed.replies[0].result is CommandResult.ACCEPTED
    assert armed.state.mode is Mode.OFFBOARD and armed.state.armed and armed.state.home_m == (0.0, 0.0, 0.0)
    # WHEN no setpoint lifts it off for COM_DISARM_PRFLT THEN it disarms, keeping offboard selected
    later = run(armed.state, ground, 1.0 + 10.0, )
    assert later.state.mode is Mode.DISARMED and later.state.selected_mode is Mode.OFFBOARD


def test_offboard_from_idle_takes_off_by_setpoint_and_auto_disarms_after_landing():
    # GIVEN armed on the ground WHEN offboard is switched to THEN entered on the ground
    state = run(armed_idle(), Conditions(on_ground=True, offboard_signal=True), 0.5, SetMode(Mode.OFFBOARD)).state
    assert state.mode is Mode.OFFBOARD
    # WHEN a setpoint lifts it off and later lands it THEN it stays in OFFBOARD until COM_DISARM_LAND on the ground
    state = run(state, air(2.0, offboard_signal=True), 3.0).state
    assert state.mode is Mode.OFFBOARD and state.auto_disarm_after_s == 2.0
    ground = Conditions(on_ground=True, offboard_signal=True)
    state = run(state, ground, 20.0).state
    assert state.mode is Mode.OFFBOARD
    assert run(state, ground, 21.9).state.mode is Mode.OFFBOARD
    assert run(run(state, ground, 21.9).state, ground, 22.0).state.mode is Mode.DISARMED


@pytest.mark.parametrize("action, sticks, expected", [
    (OffboardLossAction.POSITION, True, Mode.POSCTL),
    (OffboardLossAction.POSITION, False, Mode.HOLD),  # PX4's fallback chain: no sticks -> Hold
    (OffboardLossAction.ALTITUDE, True, Mode.ALTCTL),
    (OffboardLossAction.ALTITUDE, False, Mode.HOLD),
    (OffboardLossAction.STABILIZED, True, Mode.STABILIZED),
    (OffboardLossAction.STABILIZED, False, Mode.HOLD),
    (OffboardLossAction.RETURN, False, Mode.RTL),
    (OffboardLossAction.LAND, False, Mode.LAND),
    (OffboardLossAction.HOLD, False, Mode.HOLD),
    (OffboardLossAction.TERMINATE, False, Mode.DISARMED),
    (OffboardLossAction.DISARM, False, Mode.DISARMED),
])
def test_offboard_loss_acts_as_com_obl_rc_act_says_once(action, sticks, expected):
    # GIVEN offboard in the air
    settings = SupervisorSettings(offboard_loss_action=action)
    state = run(state_in(Mode.HOLD), air(**SIGNALS), 1.0, SetMode(Mode.OFFBOARD), s=settings).state
    assert state.mode is Mode.OFFBOARD
    # WHEN the setpoints stop (older than COM_OF_LOSS_T: the caller's verdict)
    lost = air(manual_control=sticks)
    step = run(state, lost, 2.0, s=settings)
    # THEN the configured action (or PX4's fallback, said in the reason), announced once
    assert step.state.mode is expected
    (event,) = step.events
    assert event.reason.startswith(f"Failsafe: offboard setpoints lost, {action.value}")
    fell_back = action in (OffboardLossAction.POSITION, OffboardLossAction.ALTITUDE,
                           OffboardLossAction.STABILIZED) and not sticks
    assert ("-> HOLD (no manual control" in event.reason) == fell_back
    assert run(step.state, lost, 2.1, s=settings).events == ()


def test_offboard_loss_on_the_ground_idles():
    state = run(armed_idle(), Conditions(on_ground=True, offboard_signal=True), 0.5, SetMode(Mode.OFFBOARD)).state
    step = run(state, GROUND, 1.0)
    assert step.state.mode is Mode.IDLE and "on the ground" in step.events[0].reason


@pytest.mark.parametrize("action, expected", [
    (ManualLossAction.HOLD, Mode.HOLD), (ManualLossAction.RETURN, Mode.RTL), (ManualLossAction.LAND, Mode.LAND),
    (ManualLossAction.TERMINATE, Mode.DISARMED), (ManualLossAction.DISARM, Mode.DISARMED),
])
@pytest.mark.parametrize("mode", (Mode.POSCTL, Mode.ALTCTL, Mode.STABILIZED))
def test_stick_loss_acts_as_nav_rcl_act_says_once(mode, action, expected):
    # GIVEN a stick mode in the air
    settings = SupervisorSettings(manual_loss_action=action)
    state = run(state_in(Mode.HOLD), air(**SIGNALS), 1.0, SetMode(mode), s=settings).state
    # WHEN MANUAL_CONTROL stops for COM_RC_LOSS_T THEN NAV_RCL_ACT, once
    step = run(state, air(offboard_signal=True), 2.0, s=settings)
    assert step.state.mode is expected
    assert step.events[0].reason.startswith(f"Failsafe: manual control lost, {action.value}")
    assert run(step.state, air(), 2.1, s=settings).events == ()


def test_the_default_stick_loss_returns():
    state = run(state_in(Mode.HOLD), air(**SIGNALS), 1.0, SetMode(Mode.POSCTL)).state
    assert run(state, air(), 2.0).state.mode is Mode.RTL


@pytest.mark.parametrize("mode", SETPOINT_MODES)
def test_setpoint_modes_take_commands_as_hold_does(mode):
    state = state_in(mode)
    assert run(state, air(**SIGNALS), 2.0, Land()).state.mode is Mode.LAND
    assert run(state, air(**SIGNALS), 2.0, Hold()).state.mode is Mode.HOLD
    assert run(state, air(**SIGNALS), 2.0, ReturnToLaunch()).state.mode is Mode.RTL
    assert run(state, air(**SIGNALS), 2.0, GoTo((1.0, 2.0, 3.0))).state.mode is Mode.HOLD
    # a reposition on the ground is refused
    on_ground = run(state, Conditions(on_ground=True, **SIGNALS), 2.0, GoTo((1.0, 2.0, 3.0)))
    assert on_ground.replies[0].result is CommandResult.DENIED


def test_a_lost_link_in_offboard_on_the_ground_does_nothing():
    settings = SupervisorSettings(link_loss_action=LinkLossAction.HOLD)
    state = run(armed_idle(), Conditions(on_ground=True, offboard_signal=True), 0.5, SetMode(Mode.OFFBOARD),
                s=settings).state
    step = run(state, Conditions(on_ground=True, offboard_signal=True, gcs_link_lost=True), 1.0, s=settings)
    assert step.state.mode is Mode.OFFBOARD and step.events == ()


# --- return mode with PX4's descent and delay, to a rally point ------------------------------------------------


def test_rtl_descends_waits_then_lands_at_the_destination_a_rally_point():
    # GIVEN RTL_RETURN_ALT 10, RTL_DESCEND_ALT 4, RTL_LAND_DELAY 3 and a rally point at (20, 0) nearer than home
    s = SupervisorSettings(rtl_return_alt_m=10.0, rtl_descend_alt_m=4.0, rtl_land_delay_s=3.0)
    rally = (20.0, 0.0, 0.0)
    state = run(state_in(Mode.HOLD), air(5.0, x=30.0, rtl_destination_m=rally), 1.0, ReturnToLaunch(), s=s).state
    assert state.rtl_phase is RtlPhase.CLIMB and state.rtl_destination_m == rally
    state = run(state, air(9.8, x=30.0), 2.0, s=s).state
    # THEN it returns above the rally point, not home
    assert state.rtl_phase is RtlPhase.RETURN and state.target_position_m == (20.0, 0.0, 10.0)
    state = run(state, air(10.0, x=20.2), 3.0, s=s).state
    assert state.rtl_phase is RtlPhase.DESCEND and state.target_position_m == (20.0, 0.0, 4.0)
    state = run(state, air(4.1, x=20.0), 4.0, s=s).state
    assert state.rtl_phase is RtlPhase.LOITER
    # AND waits RTL_LAND_DELAY there before landing at the rally point
    assert run(state, air(4.0, x=20.0), 6.9, s=s).state.rtl_phase is RtlPhase.LOITER
    state = run(state, air(4.0, x=20.0), 7.0, s=s).state
    assert state.rtl_phase is RtlPhase.LAND and state.target_position_m == rally and state.mode is Mode.RTL
    assert run(state, GROUND, 8.0, s=s).state.mode is Mode.IDLE


def test_rtl_land_delay_negative_loiters_for_ever_and_no_descent_when_already_low():
    s = SupervisorSettings(rtl_return_alt_m=3.0, rtl_descend_alt_m=4.0, rtl_land_delay_s=-1.0)
    state = run(state_in(Mode.HOLD), air(3.0, x=0.5), 1.0, ReturnToLaunch(), s=s).state
    state = run(state, air(3.0, x=0.5), 2.0, s=s).state  # above home already, below RTL_DESCEND_ALT: no descent
    assert state.rtl_phase is RtlPhase.LOITER
    assert run(state, air(3.0), 1000.0, s=s).state.rtl_phase is RtlPhase.LOITER


# --- geofence breach --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("action", "mode"), [(GeofenceAction.NONE, Mode.MISSION), (GeofenceAction.WARNING, Mode.MISSION),
                                              (GeofenceAction.HOLD, Mode.HOLD), (GeofenceAction.RTL, Mode.RTL),
                                              (GeofenceAction.LAND, Mode.LAND)])
def test_a_geofence_breach_acts_once_as_gf_action_says(action, mode):
    s = SupervisorSettings(geofence_action=action)
    # GIVEN a mission in flight WHEN the position breaks the fence
    outside = Breach(BreachKind.OUTSIDE_INCLUSION)
    step = run(state_in(Mode.MISSION), air(5.0, fence_breach=outside), 2.0, s=s)
    # THEN GF_ACTION's mode, announced as a failsafe when the mode changes
    assert step.state.mode is mode and step.state.fence_breached
    if mode is not Mode.MISSION:
        assert "Failsafe: geofence breached (outside the inclusion fence)" in step.events[0].reason
    # AND once per breach: the ground station can take over while still outside
    state = run(step.state, air(5.0, fence_breach=outside), 2.1, StartMission(), s=s).state
    assert state.mode is Mode.MISSION
    # AND back inside clears it, so that the next breach acts again
    state = run(state, air(5.0), 2.2, s=s).state
    assert not state.fence_breached
    assert run(state, air(5.0, fence_breach=outside), 2.3, s=s).state.mode is mode


def test_a_breach_on_the_ground_does_nothing():
    s = SupervisorSettings(geofence_action=GeofenceAction.LAND)
    breach = Breach(BreachKind.MAX_VERTICAL_DISTANCE)
    state = run(armed_idle(), Conditions(on_ground=True, mission_count=3, fence_breach=breach), 1.0, s=s).state
    assert state.mode is Mode.IDLE


def test_gf_action_terminate_terminates_only_when_cbrk_flightterm_enables_it():
    breach = Breach(BreachKind.OUTSIDE_INCLUSION)
    for enabled, mode in ((True, Mode.TERMINATION), (False, Mode.LAND)):
        s = SupervisorSettings(geofence_action=GeofenceAction.TERMINATE, flight_termination_enabled=enabled)
        # GIVEN a hovering vehicle WHEN it breaches the fence with GF_ACTION terminate
        step = run(state_in(Mode.HOLD), air(5.0, fence_breach=breach), 2.0, s=s)
        # THEN terminated when enabled (CBRK_FLIGHTTERM 0), else it lands, and the reason says so
        assert step.state.mode is mode
        assert ("disabled by CBRK_FLIGHTTERM" in step.state.last_reason) == (not enabled)


# --- follow-me (FOLLOW_TARGET) ------------------------------------------------------------------------------


def test_follow_me_is_refused_while_disarmed_so_no_selection_locks_arming():
    # GIVEN disarmed on the ground WHEN follow-me is asked for THEN TEMPORARILY_REJECTED (PX4's answer to a mode
    # it cannot switch to), saying why; nothing selected, so arming still works
    step = run(initial_state(), GROUND, 0.0, SetMode(Mode.FOLLOW_TARGET))
    (reply,) = step.replies
    assert reply.result is CommandResult.TEMPORARILY_REJECTED and "not armed" in reply.reason
    assert step.state.mode is Mode.DISARMED and step.state.selected_mode is None
    assert run(step.state, GROUND, 0.1, Arm()).state.mode is Mode.IDLE


def test_follow_me_needs_a_valid_estimate_and_is_entered_in_the_air_and_on_the_ground():
    hold = state_in(Mode.HOLD)
    # GIVEN no valid estimate WHEN follow-me THEN refused with the reason, the hold goes on
    (reply,) = run(hold, air(state_valid=False), 1.0, SetMode(Mode.FOLLOW_TARGET)).replies
    assert reply.result is CommandResult.TEMPORARILY_REJECTED and "state estimate not valid" in reply.reason
    # WHEN the estimate is valid THEN entered, in the air (no target needed yet, as PX4)
    step = run(hold, air(), 1.0, SetMode(Mode.FOLLOW_TARGET))
    assert step.replies[0].result is CommandResult.ACCEPTED and step.state.mode is Mode.FOLLOW_TARGET
    assert step.events[0].mode is Mode.FOLLOW_TARGET
    # AND armed on the ground too (a target then takes it up); unlifted, it auto-disarms after COM_DISARM_PRFLT
    idle = run(armed_idle(), GROUND, 0.5, SetMode(Mode.FOLLOW_TARGET)).state
    assert idle.mode is Mode.FOLLOW_TARGET
    assert run(idle, GROUND, 9.9).state.mode is Mode.FOLLOW_TARGET
    later = run(run(idle, GROUND, 9.9).state, GROUND, 10.0).state
    assert later.mode is Mode.DISARMED and later.selected_mode is None  # a disarm selects nothing


def test_follow_me_takes_commands_and_failsafes_as_the_other_flying_modes():
    state = state_in(Mode.FOLLOW_TARGET)
    assert run(state, air(), 2.0, Land()).state.mode is Mode.LAND
    assert run(state, air(), 2.0, Hold()).state.mode is Mode.HOLD  # MAVSDK's FollowMe.stop()
    assert run(state, air(), 2.0, ReturnToLaunch()).state.mode is Mode.RTL
    assert run(state, air(), 2.0, SetMode(Mode.FOLLOW_TARGET)).replies[0].result is CommandResult.ACCEPTED
    assert run(state, air(state_valid=False), 2.0).state.mode is Mode.LAND  # the estimate lost in the air
    assert run(state, air(), 2.0, Disarm()).replies[0].result is CommandResult.DENIED  # in the air
