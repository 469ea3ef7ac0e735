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
HOLD        AUTO.LOITER (4, 3); POSCTL (3, any) decodes here
LAND        AUTO.LAND (4, 6)
RTL         AUTO.RTL (4, 5)
==========  ==================================================

DO_SET_MODE carries param1 = base mode (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1; MAVSDK also sets
SAFETY_ARMED when armed), param2 = main mode, param3 = sub mode: MAVSDK sends (1, 4, 4) for
AUTO.MISSION (``start_mission``) and (1, 4, 3) for AUTO.LOITER (``pause_mission`` / ``hold``).
``mode_from_px4`` gives ``None`` for a mode the autopilot does not fly (MANUAL, ALTCTL, OFFBOARD, ...):
the edge answers it UNSUPPORTED.
"""

from __future__ import annotations

from fcu.core.modes import CommandResult, LandedState, Mode
from fcu.mavlink.vocabulary import (
    PX4_LAND,
    PX4_LOITER,
    PX4_MISSION,
    PX4_READY,
    PX4_RTL,
    PX4_TAKEOFF,
    MavLandedState,
    MavResult,
    Px4MainMode,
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
}
_FLYING_MODE_OF_PX4 = {px4: mode for mode, px4 in PX4_MODES.items() if mode not in (Mode.DISARMED, Mode.IDLE)}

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


def heartbeat_mode(mode: Mode) -> tuple[int, int]:
    """HEARTBEAT (base_mode, custom_mode) for ``mode``, as PX4 sends them (SAFETY_ARMED when armed)."""
    px4 = PX4_MODES[mode]
    return px4_base_mode(px4.main, armed=mode is not Mode.DISARMED), px4.custom_mode


def mode_from_px4(base_mode: int, px4: Px4Mode) -> Mode | None:
    """The ``Mode`` a PX4 mode names (DO_SET_MODE's base mode, main and sub mode); ``None`` without the custom
    mode flag or for a mode the autopilot does not fly. AUTO.READY is DISARMED or IDLE after the SAFETY_ARMED
    flag; POSCTL (any sub mode) is HOLD."""
    if not is_custom_mode(base_mode):
        return None
    px4 = Px4Mode.from_custom_mode(px4.custom_mode)  # each part is one byte on the wire
    if px4.main == Px4MainMode.POSCTL:
        return Mode.HOLD
    if px4 == PX4_READY:
        return Mode.IDLE if is_armed(base_mode) else Mode.DISARMED
    return _FLYING_MODE_OF_PX4.get(px4)
