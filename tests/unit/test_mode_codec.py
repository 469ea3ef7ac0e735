"""The supervisor's words in MAVLink's (fcu.mavlink.mode_codec): PX4 modes, MAV_RESULT, landed states.

GIVEN the core's own enums, THEN every value has its MAVLink counterpart, and PX4 modes decode back
to the modes they announce (DO_SET_MODE as MAVSDK and QGroundControl send it).
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fcu.core.modes import SELECTABLE_MODES, STICK_MODES, CommandResult, LandedState, Mode
from fcu.mavlink.mode_codec import MAV_LANDED_STATES, MAV_RESULTS, PX4_MODES, heartbeat_mode, mode_from_px4
from fcu.mavlink.vocabulary import MavLandedState, Px4AutoSubMode, Px4MainMode, Px4Mode

CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_every_supervisor_result_has_its_mav_result():
    assert set(MAV_RESULTS) == set(CommandResult)
    assert {r: int(MAV_RESULTS[r]) for r in CommandResult} == {
        CommandResult.ACCEPTED: mavlink.MAV_RESULT_ACCEPTED,
        CommandResult.TEMPORARILY_REJECTED: mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
        CommandResult.DENIED: mavlink.MAV_RESULT_DENIED,
        CommandResult.UNSUPPORTED: mavlink.MAV_RESULT_UNSUPPORTED,
    }


def test_every_landed_state_has_its_mav_landed_state():
    assert set(MAV_LANDED_STATES) == set(LandedState)
    assert MAV_LANDED_STATES[LandedState.ON_GROUND] == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert MAV_LANDED_STATES[LandedState.IN_AIR] == mavlink.MAV_LANDED_STATE_IN_AIR
    assert MAV_LANDED_STATES[LandedState.TAKEOFF] == mavlink.MAV_LANDED_STATE_TAKEOFF
    assert MAV_LANDED_STATES[LandedState.LANDING] == mavlink.MAV_LANDED_STATE_LANDING
    assert MavLandedState.UNDEFINED not in MAV_LANDED_STATES.values()


@pytest.mark.parametrize("mode", [m for m in Mode if m not in (Mode.ORBIT, Mode.TERMINATION)])
def test_the_heartbeat_mode_decodes_back_to_the_mode(mode):
    base_mode, custom_mode = heartbeat_mode(mode)
    assert mode_from_px4(base_mode, Px4Mode.from_custom_mode(custom_mode)) is mode
    assert bool(base_mode & ARMED) == (mode is not Mode.DISARMED)
    main = Px4Mode.from_custom_mode(custom_mode).main
    assert main == (Px4MainMode.AUTO if mode not in SELECTABLE_MODES else PX4_MODES[mode].main)
    # PX4's flags: the stick modes say manual input, offboard and the AUTO modes guided and auto
    assert bool(base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED) == (mode in STICK_MODES)
    assert bool(base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED) == (mode not in STICK_MODES)
    assert set(PX4_MODES) == set(Mode)


def test_orbit_and_termination_are_announced_as_px4_does_and_not_entered_by_set_mode():
    # GIVEN the orbit and the flight termination WHEN announced THEN POSCTL.ORBIT armed, MANUAL disarmed
    base_mode, custom_mode = heartbeat_mode(Mode.ORBIT)
    assert Px4Mode.from_custom_mode(custom_mode) == Px4Mode(Px4MainMode.POSCTL, 1) and base_mode & ARMED
    base_mode, custom_mode = heartbeat_mode(Mode.TERMINATION)
    assert Px4Mode.from_custom_mode(custom_mode) == Px4Mode(Px4MainMode.MANUAL) and not base_mode & ARMED
    # AND a disarmed vehicle with ORBIT selected announces it (PX4 keeps the selected navigation state)
    assert Px4Mode.from_custom_mode(heartbeat_mode(Mode.DISARMED, Mode.ORBIT)[1]) == Px4Mode(Px4MainMode.POSCTL, 1)
    # WHEN a ground station asks for them by DO_SET_MODE THEN neither is entered (DO_ORBIT / termination only)
    assert mode_from_px4(heartbeat_mode(Mode.ORBIT)[0], Px4Mode(Px4MainMode.POSCTL, 1)) is None
    assert mode_from_px4(heartbeat_mode(Mode.TERMINATION)[0], Px4Mode(Px4MainMode.MANUAL)) is None


def test_heartbeat_of_an_auto_mode_carries_px4s_flags_and_packing():
    base_mode, custom_mode = heartbeat_mode(Mode.MISSION)
    assert custom_mode == (4 << 16) | (4 << 24)  # PX4: main mode in byte 2, sub mode in byte 3
    assert base_mode == (CUSTOM | mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                         | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | ARMED)
    assert Px4Mode.from_custom_mode(heartbeat_mode(Mode.HOLD)[1]) == (Px4MainMode.AUTO, Px4AutoSubMode.LOITER)


@pytest.mark.parametrize(("base_mode", "main", "sub", "expected"), [
    (CUSTOM, 4, 4, Mode.MISSION),  # MAVSDK start_mission
    (CUSTOM, 4, 3, Mode.HOLD),  # MAVSDK pause / hold
    (CUSTOM | ARMED, 4, 4, Mode.MISSION),  # MAVSDK sets SAFETY_ARMED when armed
    (CUSTOM, 3, 0, Mode.POSCTL),  # MAVSDK ManualControl.start_position_control
    (CUSTOM, 3, 1, None),  # POSCTL.ORBIT: not flown, so refused (not flown as something else)
    (CUSTOM, 2, 0, Mode.ALTCTL),  # start_altitude_control
    (CUSTOM, 7, 0, Mode.STABILIZED),
    (CUSTOM | ARMED, 6, 0, Mode.OFFBOARD),  # MAVSDK Offboard.start
    (CUSTOM, 4, 2, Mode.TAKEOFF),
    (CUSTOM, 4, 5, Mode.RTL),
    (CUSTOM, 4, 6, Mode.LAND),
    (CUSTOM, 4, 1, Mode.DISARMED),  # AUTO.READY: armed or not after the flag
    (CUSTOM | ARMED, 4, 1, Mode.IDLE),
    (CUSTOM, 1, 0, None),  # MANUAL
    (CUSTOM, 5, 0, None),  # ACRO
    (CUSTOM, 4, 9, None),  # PRECLAND
    (CUSTOM, 4, 8, Mode.FOLLOW_TARGET),  # MAVSDK FollowMe.start
    (0, 4, 6, None),  # no custom mode flag
    (CUSTOM, 4 + 256, 4, Mode.MISSION),  # each part is one byte on the wire
])
def test_do_set_mode_decodes_as_px4_names_it(base_mode, main, sub, expected):
    assert mode_from_px4(base_mode, Px4Mode(main, sub)) is expected



@pytest.mark.parametrize("mode", [Mode.OFFBOARD, Mode.POSCTL, Mode.ALTCTL, Mode.STABILIZED])
def test_a_mode_selected_while_disarmed_is_announced_disarmed(mode):
    # GIVEN disarmed with a mode selected THEN HEARTBEAT names that mode without SAFETY_ARMED (as PX4)
    base_mode, custom_mode = heartbeat_mode(Mode.DISARMED, selected=mode)
    assert Px4Mode.from_custom_mode(custom_mode) == PX4_MODES[mode]
    assert not base_mode & ARMED
    # and armed, the same custom mode with the flag
    armed_base, armed_custom = heartbeat_mode(mode)
    assert armed_custom == custom_mode and armed_base & ARMED
