"""The supervisor's words in MAVLink's: modes as PX4 custom modes, replies as MAV_RESULT, landed states.

Pure (no sockets, no clocks). The core (:mod:`fcu.core.modes`) speaks its own language; the edge
announces its modes in HEARTBEAT, decodes DO_SET_MODE and acknowledges the supervisor's replies with
what is here, so the mapping is written once and tested exhaustively.

==========  ==================================================
Mode        PX4 (main.sub) = HEARTBEAT custom_mode
==========  ==================================================
DISARMED    AUTO.READY (4, 1), SAFETY_ARMED flag clear
IDLE        AUTO.READY (4, 1), SAFETY_ARMED flag set
TAKEOFF     AUTO.TAKEOFF (4, 2)
MISSION     AUTO.MISSION (4, 4)
HOLD        AUTO.LOITER (4, 3)
LAND        AUTO.LAND (4, 6)
RTL         AUTO.RTL (4, 5)
OFFBOARD    OFFBOARD (6, 0)
POSCTL      POSCTL (3, 0)
ALTCTL      ALTCTL (2, 0)
STABILIZED  STABILIZED (7, 0)
ORBIT       POSCTL.ORBIT (3, 1), as PX4 reports its orbit (``get_mavlink_navigation_mode``)
TERMINATION MANUAL (1, 0), disarmed (PX4 announces NAVIGATION_STATE_TERMINATION as MANUAL; the HEARTBEAT's
            system status is MAV_STATE_FLIGHT_TERMINATION)
FOLLOW_TARGET  AUTO.FOLLOW_TARGET (4, 8)
==========  ==================================================

Disarmed with OFFBOARD or a stick mode selected, HEARTBEAT announces that mode (SAFETY_ARMED clear), as
PX4 keeps its navigation state on the ground.

DO_SET_MODE carries param1 = base mode (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1; MAVSDK also sets
SAFETY_ARMED when armed), param2 = main mode, param3 = sub mode: MAVSDK sends (1, 4, 4) for
AUTO.MISSION (``start_mission``) and (1, 4, 3) for AUTO.LOITER (``pause_mission`` / ``hold``).
MAVSDK's Offboard.start sends (1, 6, 0), ManualControl.start_position_control (1, 3, 0) and
start_altitude_control (1, 2, 0), FollowMe.start (1, 4, 8). ``mode_from_px4`` gives ``None`` for a mode the autopilot does not fly
(MANUAL, ACRO, POSCTL's ORBIT and SLOW sub modes, AUTO.PRECLAND, ...): the edge answers it UNSUPPORTED.
"""

from __future__ import annotations

from fcu.core.modes import CommandResult, LandedState, Mode
from fcu.mavlink.vocabulary import (
    PX4_ALTCTL,
    PX4_FOLLOW_TARGET,
    PX4_LAND,
    PX4_LOITER,
    PX4_MANUAL,
    PX4_MISSION,
    PX4_OFFBOARD,
    PX4_ORBIT,
    PX4_POSCTL,
    PX4_READY,
    PX4_RTL,
    PX4_STABILIZED,
    PX4_TAKEOFF,
    MavLandedState,
    MavResult,
    Px4Mode,
    is_armed,
    is_custom_mode,
    px4_base_mode,
)

PX4_MODES: dict[Mode, Px4Mode] = {
    Mode.DISARMED: PX4_READY,
    Mode.IDLE: PX4_READY,
    Mode.TAKEOFF: PX4_TAKEOFF,
    Mode.MISSION: PX4_MISSION,
    Mode.HOLD: PX4_LOITER,
    Mode.LAND: PX4_LAND,
    Mode.RTL: PX4_RTL,
    Mode.OFFBOARD: PX4_OFFBOARD,
    Mode.POSCTL: PX4_POSCTL,
    Mode.ALTCTL: PX4_ALTCTL,
    Mode.STABILIZED: PX4_STABILIZED,
    Mode.ORBIT: PX4_ORBIT,
    Mode.TERMINATION: PX4_MANUAL,
    Mode.FOLLOW_TARGET: PX4_FOLLOW_TARGET,
}
# DO_SET_MODE: ORBIT is entered by DO_ORBIT only (PX4 maps POSCTL's sub mode 1 to POSCTL; here it stays refused),
# termination by DO_FLIGHTTERMINATION, MANUAL is not flown.
_FLYING_MODE_OF_PX4 = {px4: mode for mode, px4 in PX4_MODES.items()
                       if mode not in (Mode.DISARMED, Mode.IDLE, Mode.ORBIT, Mode.TERMINATION)}

MAV_RESULTS: dict[CommandResult, MavResult] = {
    CommandResult.ACCEPTED: MavResult.ACCEPTED,
    CommandResult.TEMPORARILY_REJECTED: MavResult.TEMPORARILY_REJECTED,
    CommandResult.DENIED: MavResult.DENIED,
    CommandResult.UNSUPPORTED: MavResult.UNSUPPORTED,
}

MAV_LANDED_STATES: dict[LandedState, MavLandedState] = {
    LandedState.ON_GROUND: MavLandedState.ON_GROUND,
    LandedState.IN_AIR: MavLandedState.IN_AIR,
    LandedState.TAKEOFF: MavLandedState.TAKEOFF,
    LandedState.LANDING: MavLandedState.LANDING,
}


def heartbeat_mode(mode: Mode, selected: Mode | None = None) -> tuple[int, int]:
    """HEARTBEAT (base_mode, custom_mode) for ``mode``, as PX4 sends them (SAFETY_ARMED when armed);
    ``selected``: the mode chosen while disarmed, announced instead of AUTO.READY."""
    px4 = PX4_MODES[selected if mode is Mode.DISARMED and selected is not None else mode]
    return px4_base_mode(px4.main, armed=mode not in (Mode.DISARMED, Mode.TERMINATION)), px4.custom_mode


def mode_from_px4(base_mode: int, px4: Px4Mode) -> Mode | None:
    """The ``Mode`` a PX4 mode names (DO_SET_MODE's base mode, main and sub mode); ``None`` without the custom
    mode flag or for a mode the autopilot does not fly. AUTO.READY is DISARMED or IDLE after the SAFETY_ARMED
    flag. Outside AUTO the sub mode must be 0 (POSCTL's ORBIT and SLOW are not flown)."""
    if not is_custom_mode(base_mode):
        return None
    px4 = Px4Mode.from_custom_mode(px4.custom_mode)  # each part is one byte on the wire
    if px4 == PX4_READY:
        return Mode.IDLE if is_armed(base_mode) else Mode.DISARMED
    return _FLYING_MODE_OF_PX4.get(px4)
