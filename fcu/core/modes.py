"""Flight modes and arming as a pure supervisor (Crazyflie's ``supervisor.c``; PX4 commander/navigator modes).

No sockets, clocks, wire formats or logging. The node calls, once per tick, with the vehicle time ``now_s`` [s]::

    step = next_state(state, conditions, now_s, requests, settings)

``requests`` are what the ground station asked for since the last tick, decoded by the MAVLink edge
(``Arm``, ``Disarm``, ``Takeoff``, ``Land``, ``ReturnToLaunch``, ``StartMission``, ``SetMode``, ``Hold``,
``GoTo``). They are handled in order against the tick's ``Conditions``, then the conditions advance the
mode (``tick``). ``step.replies`` holds one ``Reply`` per request (a ``CommandResult`` and a ``reason`` a
person can read); ``step.events`` the ``ModeChanged`` values. The edge turns these into its protocol's
acknowledgements, mode numbers and texts.

Every (mode, request type) pair has an entry in ``TRANSITIONS`` and every mode one in ``TICKS``, so the
tables can be tested exhaustively.

Modes (``Mode``), as PX4 would name them (the edge announces them as those PX4 modes):

==========  ==============================  ============================================
Mode        meaning                         PX4 mode
==========  ==============================  ============================================
DISARMED    landed, motors off              AUTO.READY, disarmed
IDLE        armed on the ground, idle       AUTO.READY, armed
TAKEOFF     climb to the takeoff altitude   AUTO.TAKEOFF
MISSION     fly the uploaded mission        AUTO.MISSION
HOLD        hold position (loiter)          AUTO.LOITER
LAND        descend and land in place       AUTO.LAND
RTL         climb, return home, land        AUTO.RTL
OFFBOARD    fly a companion's setpoints     OFFBOARD
POSCTL      sticks: velocity, climb, yaw    POSCTL
ALTCTL      sticks: tilt, climb, yaw rate   ALTCTL
STABILIZED  sticks: tilt, thrust, yaw rate  STABILIZED
ORBIT       circle a centre (StartOrbit)    POSCTL.ORBIT (fcu.core.orbit; ORBIT prevents arming)
TERMINATION rotors stopped (Terminate)      MANUAL, latched until the autopilot restarts
FOLLOW_TARGET  follow a FOLLOW_TARGET stream  AUTO.FOLLOW_TARGET
==========  ==============================  ============================================

Rules (PX4 behaviour unless noted):
- Arm: pre-arm checks, each with its own reason: state estimate valid (fresh, finite), on the ground.
  A failure is TEMPORARILY_REJECTED (PX4 answers arming denials so). Arming when armed is ACCEPTED
  (idempotent: a retried command after a lost acknowledgement must not fail). Arming sets home to the
  position.
- Disarm: on the ground ACCEPTED; in the air DENIED ("in air") unless ``force`` (PX4's force flag).
- Takeoff: needs armed, on the ground (IDLE) or in HOLD (or TAKEOFF: new target). Altitude [m] above home
  from the request (the edge converts PX4's AMSL altitude), ``None``/NaN -> ``takeoff_alt_m``
  (MIS_TAKEOFF_ALT, 2.5 m). Complete at ``target - altitude_acceptance_m`` -> HOLD at the target (PX4 loiters).
- StartMission / SetMode(MISSION): needs armed and a mission (count > 0), from the ground or the air.
  From the ground the mission flyer starts the first segment at the current position, so a mission
  without a takeoff item takes off along its first segment. Mission finished -> what the caller says the
  last item asks for (``Conditions.mission_end``): HOLD (default, PX4 loiters), LAND or RTL. A mission
  cleared in flight -> HOLD.
- Land -> LAND; landing detected (``Conditions.on_ground``, see :mod:`fcu.core.land_detector`) -> IDLE,
  then auto-disarm after ``disarm_land_delay_s`` (COM_DISARM_LAND, 2 s) on the ground; after arming
  without a takeoff after ``disarm_preflight_s`` (COM_DISARM_PRFLT, 10 s). A negative or ``None`` delay
  disables it.
- RTL (PX4's return mode): the destination is home or, when the caller gives one
  (``Conditions.rtl_destination_m``: the nearest rally point, RTL_TYPE), that point. CLIMB to
  ``rtl_return_alt_m`` (RTL_RETURN_ALT) above it if lower (else keep the altitude), RETURN above it,
  DESCEND to ``rtl_descend_alt_m`` (RTL_DESCEND_ALT) above it if higher, LOITER there
  ``rtl_land_delay_s`` (RTL_LAND_DELAY; negative: for ever), then LAND (the mode stays RTL, as PX4
  reports AUTO.RTL until landed), landed -> IDLE.
- Geofence breach (``Conditions.fence_breach``, decided by the caller at each position tick): in the
  air, once per breach, ``geofence_action`` (GF_ACTION): none or warning (the mode stays), HOLD, RTL
  or LAND ("Failsafe: geofence breached, ...").
- GoTo (reposition): in the air -> HOLD at the given point (flown to); on the ground DENIED.
- Hold / SetMode(HOLD): hold the current position; on the ground (e.g. a takeoff not yet lifted off) -> IDLE.
- Failsafe: state estimate not valid in TAKEOFF / MISSION / HOLD / RTL -> LAND with a reason; commands
  that need a position (takeoff, mission, hold, RTL) are TEMPORARILY_REJECTED meanwhile; Land never is.
- Ground-station link lost (``Conditions.gcs_link_lost``, decided by the edge on COM_DL_LOSS_T): in the
  air, once per loss, NAV_DLL_ACT: continue, HOLD, RTL or LAND ("Failsafe: ground-station link lost, ...").
- Requests wrong for the mode are DENIED with the reason; SetMode(DISARMED / IDLE) is UNSUPPORTED.
- OFFBOARD and the stick modes (POSCTL, ALTCTL, STABILIZED; ``SELECTABLE_MODES``) are entered by SetMode
  only when they can run (PX4's mode requirements, ``offboardCheck.cpp``): OFFBOARD needs a setpoint within
  COM_OF_LOSS_T (``Conditions.offboard_signal``; PX4 asks for no longer stream) and a valid estimate; POSCTL
  and ALTCTL need MANUAL_CONTROL within COM_RC_LOSS_T (``Conditions.manual_control``) and a valid estimate;
  STABILIZED the sticks. Otherwise TEMPORARILY_REJECTED with what is missing (PX4's answer to a mode it
  cannot switch to). Disarmed, the mode is selected (``selected_mode``, announced in HEARTBEAT) and arming
  enters it, after the same check; armed on the ground they are entered at once (a setpoint or the
  throttle takes off). On the ground they auto-disarm as IDLE does (COM_DISARM_PRFLT after arming,
  COM_DISARM_LAND after a landing); a disarm keeps the selection, as PX4 keeps its mode.
- Offboard loss: no setpoint for COM_OF_LOSS_T in OFFBOARD -> COM_OBL_RC_ACT (``offboard_loss_action``),
  stick loss (COM_RC_LOSS_T) in a stick mode -> NAV_RCL_ACT (``manual_loss_action``), "Failsafe: ...". Once
  per loss (the mode is left). A mode that cannot run falls back along PX4's chain (failsafe framework
  ``getSelectedAction``): POSCTL -> ALTCTL -> STABILIZED -> HOLD -> RTL -> LAND, said in the reason;
  terminate and disarm stop the motors (DISARMED). On the ground any action but those two is IDLE.
- FOLLOW_TARGET (PX4's follow-me, flown by :mod:`fcu.core.follow_target`): SetMode armed, with a valid
  estimate (PX4's mode requirements: local position), in the air or on the ground (a target then takes it
  up, as PX4's follow task takes off); otherwise TEMPORARILY_REJECTED with what is missing. PX4 prevents
  arming in this mode (``mode_req_prevent_arming``) and accepts the switch while disarmed only to refuse
  the arming after; here it is refused at once while disarmed ("not armed"), so no selection can lock
  arming out. It auto-disarms on the ground as OFFBOARD does; a target lost is the flyer's (it holds), not
  the supervisor's; a disarm leaves nothing selected.

Frames and units: ENU [m], [m/s]; time is vehicle time [s].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from enum import Enum

from fcu.core.arming_checks import ArmingCheck, ArmingFailure, refusal, supervisor_failures
from fcu.core.geofence import Breach
from fcu.core.orbit import Orbit

Vec3 = tuple[float, float, float]


class Mode(Enum):
    DISARMED = "DISARMED"
    IDLE = "IDLE"
    TAKEOFF = "TAKEOFF"
    MISSION = "MISSION"
    HOLD = "HOLD"
    LAND = "LAND"
    RTL = "RTL"
    OFFBOARD = "OFFBOARD"
    POSCTL = "POSCTL"
    ALTCTL = "ALTCTL"
    STABILIZED = "STABILIZED"
    ORBIT = "ORBIT"  # PX4's orbit (POSCTL.ORBIT): fcu.core.orbit
    TERMINATION = "TERMINATION"  # flight terminated: rotors stopped, latched until the autopilot restarts
    FOLLOW_TARGET = "FOLLOW_TARGET"  # PX4's follow-target (AUTO.FOLLOW_TARGET): fcu.core.follow_target


AIRBORNE_MODES = frozenset({Mode.TAKEOFF, Mode.MISSION, Mode.HOLD, Mode.LAND, Mode.RTL, Mode.OFFBOARD, Mode.POSCTL,
                            Mode.ALTCTL, Mode.STABILIZED, Mode.ORBIT, Mode.FOLLOW_TARGET})
STICK_MODES = frozenset({Mode.POSCTL, Mode.ALTCTL, Mode.STABILIZED})
# Chosen by the ground station (SetMode) and flown from setpoints or sticks; may be selected while disarmed.
SELECTABLE_MODES = STICK_MODES | {Mode.OFFBOARD}
# Flown from setpoints through the shaper (not the navigator's plan); each may be entered on the ground.
SETPOINT_MODES = SELECTABLE_MODES | {Mode.FOLLOW_TARGET}


class CommandResult(Enum):
    """How the supervisor answered a request (the edge acknowledges it in its protocol's terms)."""

    ACCEPTED = "accepted"  # done, or already so (requests are idempotent)
    TEMPORARILY_REJECTED = "temporarily rejected"  # not now (no valid state estimate, pre-arm checks): retry later
    DENIED = "denied"  # not in this mode or with these values
    UNSUPPORTED = "unsupported"  # never (e.g. a mode that is only entered by arming or disarming)


class LandedState(Enum):
    """Where the vehicle is in its flight, as a ground station shows it."""

    ON_GROUND = "on ground"
    IN_AIR = "in air"
    TAKEOFF = "taking off"
    LANDING = "landing"


class RtlPhase(Enum):
    CLIMB = "CLIMB"
    RETURN = "RETURN"
    DESCEND = "DESCEND"  # to RTL_DESCEND_ALT above the destination
    LOITER = "LOITER"  # RTL_LAND_DELAY there
    LAND = "LAND"


class GeofenceAction(Enum):
    """GF_ACTION: what a geofence breach does in flight (PX4's values; terminate is not offered)."""

    NONE = "none"
    WARNING = "warning"
    HOLD = "hold"
    RTL = "return"
    LAND = "land"
    TERMINATE = "terminate"  # only when flight termination is enabled (CBRK_FLIGHTTERM 0); else it lands


class MissionEnd(Enum):
    """What the mission's last item asks for once the mission is finished (the mission flyer knows)."""

    HOLD = "HOLD"
    LAND = "LAND"
    RTL = "RTL"


# ---------------------------------------------------------------------------------------------------------
# Requests, conditions, settings, state
# ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Arm:
    """Arm the motors (after the pre-arm checks, :mod:`fcu.core.arming_checks`); ``force``: without the health
    checks (PX4's forced arming), never without what the supervisor needs."""

    force: bool = False


@dataclass(frozen=True)
class Disarm:
    """Disarm the motors; ``force``: even in the air."""

    force: bool = False


@dataclass(frozen=True)
class Takeoff:
    """Take off where the vehicle is. ``altitude_m`` [m] above home; ``None`` or NaN -> settings.takeoff_alt_m."""

    altitude_m: float | None = None


@dataclass(frozen=True)
class Land:
    """Land where the vehicle is."""


@dataclass(frozen=True)
class ReturnToLaunch:
    """Return to home and land there."""


@dataclass(frozen=True)
class StartMission:
    """Fly the stored mission (from its current item)."""


@dataclass(frozen=True)
class SetMode:
    """Switch to ``mode`` (a ground station's mode change); the same as the request of that meaning."""

    mode: Mode


@dataclass(frozen=True)
class Hold:
    """Hold position (pause a mission; a mode change to HOLD is ``SetMode``)."""


@dataclass(frozen=True)
class GoTo:
    """Reposition: fly to ``position_m`` (ENU [m]) and hold there, as PX4's LOITER does.
    ``yaw_rad`` [rad, ENU] to face there; ``None`` keeps the heading."""

    position_m: Vec3
    yaw_rad: float | None = None


@dataclass(frozen=True)
class StartOrbit:
    """MAV_CMD_DO_ORBIT: fly ``orbit`` (resolved by the caller with PX4's limits, fcu.core.orbit)."""

    orbit: Orbit


@dataclass(frozen=True)
class Terminate:
    """MAV_CMD_DO_FLIGHTTERMINATION (the caller checked CBRK_FLIGHTTERM): rotors off, latched."""


Request = Arm | Disarm | Takeoff | Land | ReturnToLaunch | StartMission | SetMode | Hold | GoTo | StartOrbit | Terminate
REQUEST_TYPES: tuple[type, ...] = (Arm, Disarm, Takeoff, Land, ReturnToLaunch, StartMission, SetMode, Hold, GoTo,
                                   StartOrbit, Terminate)


@dataclass(frozen=True)
class Conditions:
    """What the node knows at this tick.

    position_m, velocity_mps: vehicle state, ENU [m], [m/s].
    on_ground: the land detector's verdict (:func:`fcu.core.land_detector.detect_landed`).
    state_valid: the state estimate is fresh and finite; position and velocity are meaningless otherwise.
    mission_count: items in the stored mission; mission_finished: the mission flyer passed the last item;
    mission_end: what that last item asks for.
    target_reached: the flying side reports the current target reached (takeoff altitude, RTL phase
    waypoint); OR'ed with the supervisor's own geometric check. At most one phase advances per tick.
    """

    position_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)
    on_ground: bool = True
    state_valid: bool = True
    mission_count: int = 0
    mission_finished: bool = False
    mission_end: MissionEnd = MissionEnd.HOLD
    target_reached: bool = False
    gcs_link_lost: bool = False  # a ground station was heard and then not for COM_DL_LOSS_T (the edge decides)
    fence_breach: Breach | None = None  # the geofence limit the position breaks, None inside (or on the ground)
    rtl_destination_m: Vec3 | None = None  # where a return goes now: None = home (RTL_TYPE, rally points)


    offboard_signal: bool = False  # an offboard setpoint arrived within COM_OF_LOSS_T (vehicle time)
    manual_control: bool = False  # MANUAL_CONTROL arrived within COM_RC_LOSS_T (vehicle time)
    health_failures: tuple[ArmingFailure, ...] = ()  # the failed health checks (fcu.core.arming_checks)


class OffboardLossAction(Enum):
    """COM_OBL_RC_ACT (PX4's values 0..7, in this order)."""

    POSITION = "position"
    ALTITUDE = "altitude"
    STABILIZED = "stabilized"
    RETURN = "return"
    LAND = "land"
    HOLD = "hold"
    TERMINATE = "terminate"
    DISARM = "disarm"


class ManualLossAction(Enum):
    """NAV_RCL_ACT (PX4's values 1, 2, 3, 5, 6)."""

    HOLD = "hold"
    RETURN = "return"
    LAND = "land"
    TERMINATE = "terminate"
    DISARM = "disarm"


class LinkLossAction(Enum):
    """NAV_DLL_ACT: what a lost ground-station link does in flight."""

    CONTINUE = "continue"
    HOLD = "hold"
    RTL = "rtl"
    LAND = "land"


@dataclass(frozen=True)
class SupervisorSettings:
    """Parameters; PX4 names in the comments."""

    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT [m above home]
    takeoff_alt_min_m: float = 0.5  # [m] below this a takeoff is DENIED
    takeoff_alt_max_m: float = 120.0  # [m] above this a takeoff is DENIED
    rtl_return_alt_m: float = 10.0  # RTL_RETURN_ALT [m above the destination] (the autopilot sets PX4's)
    rtl_descend_alt_m: float | None = None  # RTL_DESCEND_ALT [m above the destination]; None: no descent phase
    rtl_land_delay_s: float = 0.0  # RTL_LAND_DELAY [s] loitering before the landing; negative: for ever
    altitude_acceptance_m: float = 0.3  # [m] takeoff / RTL climb done at target - this
    acceptance_radius_m: float = 1.0  # NAV_ACC_RAD [m] horizontal, RTL return done inside this
    disarm_land_delay_s: float | None = 2.0  # COM_DISARM_LAND [s]; negative / None: never
    disarm_preflight_s: float | None = 10.0  # COM_DISARM_PRFLT [s]; negative / None: never
    link_loss_action: LinkLossAction = LinkLossAction.CONTINUE  # NAV_DLL_ACT
    geofence_action: GeofenceAction = GeofenceAction.HOLD  # GF_ACTION (PX4's default: hold)
    flight_termination_enabled: bool = False  # CBRK_FLIGHTTERM 0 (PX4's default 121212: disabled)


    offboard_loss_action: OffboardLossAction = OffboardLossAction.POSITION  # COM_OBL_RC_ACT
    manual_loss_action: ManualLossAction = ManualLossAction.RETURN  # NAV_RCL_ACT


DEFAULT_SETTINGS = SupervisorSettings()


@dataclass(frozen=True)
class SupervisorState:
    """The supervisor's whole state.

    mode; armed (False exactly when mode is DISARMED); landed (last land detector verdict);
    entered_s: vehicle time the mode was entered [s]; home_m: set at arming, ENU [m];
    takeoff_z_m: takeoff target, ENU z [m] (home z + requested altitude);
    target_position_m: the position the current mode holds or flies to, ENU [m] (HOLD: where the hold
    began; TAKEOFF: above the takeoff point at takeoff_z_m; RTL: the current phase's waypoint; LAND: the
    point to descend at, its z is where the descent began);
    target_yaw_rad: the heading HOLD turns to after a GoTo [rad, ENU], ``None`` = keep;
    rtl_phase, rtl_z_m: RTL progress and return altitude, ENU z [m]; mission_available: count > 0;
    last_reason: the last human-readable reason (STATUSTEXT);
    landed_since_s, auto_disarm_after_s: the auto-disarm timer in IDLE (vehicle time [s], delay [s]).
    """

    mode: Mode = Mode.DISARMED
    armed: bool = False
    landed: bool = True
    entered_s: float = 0.0
    home_m: Vec3 = (0.0, 0.0, 0.0)
    takeoff_z_m: float | None = None
    target_position_m: Vec3 | None = None
    target_yaw_rad: float | None = None
    rtl_phase: RtlPhase | None = None
    rtl_z_m: float | None = None
    mission_available: bool = False
    last_reason: str = ""
    landed_since_s: float | None = None
    auto_disarm_after_s: float | None = None
    gcs_link_lost: bool = False  # the link-loss failsafe acted (once per loss; the ground station may override)
    fence_breached: bool = False  # the geofence action was taken (once per breach)
    rtl_destination_m: Vec3 | None = None  # RTL: where it returns to (home or a rally point), ENU [m]
    rtl_phase_since_s: float | None = None  # RTL: vehicle time the phase began [s] (the LOITER delay)


    selected_mode: Mode | None = None  # OFFBOARD or a stick mode chosen while disarmed (arming enters it)
    orbit: Orbit | None = None  # ORBIT (or ORBIT selected while disarmed): the circle flown
    selected_takeoff_alt_m: float | None = None  # TAKEOFF selected while disarmed: its altitude [m above home]
    home_manual: bool = False  # home set by DO_SET_HOME with coordinates: arming keeps it (PX4's manual home)


@dataclass(frozen=True)
class Reply:
    request: Request
    result: CommandResult
    reason: str
    arming_failures: tuple[ArmingFailure, ...] = ()  # a refused Arm: each failed pre-arm check


@dataclass(frozen=True)
class ModeChanged:
    previous: Mode
    mode: Mode
    reason: str
    time_s: float


@dataclass(frozen=True)
class Step:
    state: SupervisorState
    replies: tuple[Reply, ...] = ()
    events: tuple[ModeChanged, ...] = ()


# ---------------------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Outcome:
    result: CommandResult
    reason: str
    state: SupervisorState
    arming_failures: tuple[ArmingFailure, ...] = ()


def _enter(state: SupervisorState, mode: Mode, now_s: float, reason: str, **changes: object) -> SupervisorState:
    """The one place a mode is entered: keeps ``armed`` consistent and clears mode-local fields."""
    base = {
        "mode": mode,
        "armed": mode is not Mode.DISARMED,
        "entered_s": now_s,
        "last_reason": reason,
        "rtl_phase": None,
        "rtl_z_m": None,
        "rtl_destination_m": None,
        "rtl_phase_since_s": None,
        "landed_since_s": None,
        "auto_disarm_after_s": None,
        "takeoff_z_m": None,
        "target_position_m": None,
        "target_yaw_rad": None,
        "orbit": None,
        "selected_takeoff_alt_m": None,
    }
    if mode in SELECTABLE_MODES:
        base["selected_mode"] = mode
    elif mode is not Mode.DISARMED:  # a disarm keeps the selection (PX4 keeps its mode)
        base["selected_mode"] = None
    base.update(changes)
    return replace(state, **base)  # type: ignore[arg-type]


def _enter_idle(state: SupervisorState, cond: Conditions, now_s: float, reason: str, delay_s: float | None):
    return _enter(
        state, Mode.IDLE, now_s, reason, landed_since_s=now_s if cond.on_ground else None, auto_disarm_after_s=delay_s
    )


def _accept(state: SupervisorState, reason: str) -> _Outcome:
    return _Outcome(CommandResult.ACCEPTED, reason, replace(state, last_reason=reason))


def _refuse(state: SupervisorState, result: CommandResult, reason: str) -> _Outcome:
    return _Outcome(result, reason, replace(state, last_reason=reason))


def _horizontal_distance(a: Vec3, b: Vec3) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _enter_rtl(state: SupervisorState, cond: Conditions, now_s: float, s: SupervisorSettings, reason: str):
    x, y, z = cond.position_m
    home = state.home_m
    # A rally point is on the ground as home is (its altitude is home's): the return altitude is above it.
    dx, dy = cond.rtl_destination_m[:2] if cond.rtl_destination_m is not None else home[:2]
    destination = (dx, dy, home[2])
    rtl_z = max(z, home[2] + s.rtl_return_alt_m)
    common = dict(rtl_z_m=rtl_z, rtl_destination_m=destination, rtl_phase_since_s=now_s)
    if z < rtl_z - s.altitude_acceptance_m:
        return _enter(state, Mode.RTL, now_s, reason, rtl_phase=RtlPhase.CLIMB, target_position_m=(x, y, rtl_z),
                      **common)
    return _enter(state, Mode.RTL, now_s, reason, rtl_phase=RtlPhase.RETURN, target_position_m=(dx, dy, rtl_z),
                  **common)


def _enter_hold(state: SupervisorState, cond: Conditions, now_s: float, reason: str) -> SupervisorState:
    return _enter(state, Mode.HOLD, now_s, reason, target_position_m=cond.position_m)


def _enter_land(state: SupervisorState, cond: Conditions, now_s: float, reason: str) -> SupervisorState:
    # Without a valid estimate the position is meaningless: keep the last target's xy (blind descent).
    target = cond.position_m if cond.state_valid else state.target_position_m
    return _enter(state, Mode.LAND, now_s, reason, target_position_m=target)


# ---------------------------------------------------------------------------------------------------------
# Request handlers: (state, request, conditions, now_s, settings) -> _Outcome
# ---------------------------------------------------------------------------------------------------------

Handler = Callable[[SupervisorState, Request, Conditions, float, SupervisorSettings], _Outcome]

_NO_STATE = "state estimate not valid"


def _noop(reason: str) -> Handler:
    def handler(state, request, cond, now_s, s):
        return _accept(state, reason)

    return handler


def _deny(reason: str, result: CommandResult = CommandResult.DENIED) -> Handler:
    def handler(state, request, cond, now_s, s):
        return _refuse(state, result, f"{_request_name(request)} denied: {reason}")

    return handler


def _arm(state, request, cond, now_s, s):
    failed = list(supervisor_failures(cond.state_valid, cond.on_ground))
    selected = state.selected_mode
    if selected is Mode.ORBIT:  # PX4's mode requirement: ORBIT prevents arming
        failed.append(ArmingFailure(ArmingCheck.MODE_REQUIREMENT,
                                    "ORBIT does not allow arming, switch to another mode first"))
    elif selected is not None and selected is not Mode.TAKEOFF:
        failed += [ArmingFailure(ArmingCheck.MODE_REQUIREMENT, f"{selected.value}: {why}")
                   for why in cannot_run(selected, cond)]
    if not request.force:
        failed += cond.health_failures
    if failed:
        reason = refusal(tuple(failed))
        return _Outcome(CommandResult.TEMPORARILY_REJECTED, reason, replace(state, last_reason=reason), tuple(failed))
    armed = state if state.home_manual else replace(state, home_m=cond.position_m)
    if selected is Mode.TAKEOFF:  # a takeoff asked for while disarmed: arming takes off (PX4's AUTO.TAKEOFF)
        idle = _enter_idle(armed, cond, now_s, "Armed", s.disarm_preflight_s)
        out = _takeoff(idle, Takeoff(state.selected_takeoff_alt_m), cond, now_s, s)
        if out.result is CommandResult.ACCEPTED:
            return _Outcome(CommandResult.ACCEPTED, f"Armed, {out.reason.lower()}", out.state)
        return _Outcome(CommandResult.ACCEPTED, "Armed", idle)
    if selected is not None:
        reason = f"Armed in {selected.value}"
        new = _enter(armed, selected, now_s, reason, landed_since_s=now_s, auto_disarm_after_s=s.disarm_preflight_s)
        return _Outcome(CommandResult.ACCEPTED, reason, new)
    new = _enter_idle(armed, cond, now_s, "Armed", s.disarm_preflight_s)
    return _Outcome(CommandResult.ACCEPTED, "Armed", new)


def _disarm(state, request, cond, now_s, s):
    if cond.on_ground:
        reason = "Disarmed"
    elif request.force:
        reason = "Disarmed (forced) in air"
    else:
        return _refuse(state, CommandResult.DENIED, "Disarm denied: in air (force to override)")
    return _Outcome(CommandResult.ACCEPTED, reason, _enter(state, Mode.DISARMED, now_s, reason))


def _takeoff(state, request, cond, now_s, s):
    alt = request.altitude_m
    if alt is None or not math.isfinite(alt):
        alt = s.takeoff_alt_m
    if not s.takeoff_alt_min_m <= alt <= s.takeoff_alt_max_m:
        return _refuse(
            state,
            CommandResult.DENIED,
            f"Takeoff denied: altitude {alt:.1f} m outside [{s.takeoff_alt_min_m:.1f}, {s.takeoff_alt_max_m:.1f}] m",
        )
    if not cond.state_valid:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED, f"Takeoff denied: {_NO_STATE}")
    z = state.home_m[2] + alt
    reason = f"Taking off to {alt:.1f} m"
    target = (cond.position_m[0], cond.position_m[1], z)
    if state.mode is Mode.TAKEOFF:
        return _accept(replace(state, takeoff_z_m=z, target_position_m=target), reason)
    return _Outcome(
        CommandResult.ACCEPTED,
        reason,
        _enter(state, Mode.TAKEOFF, now_s, reason, takeoff_z_m=z, target_position_m=target),
    )


def _land(state, request, cond, now_s, s):
    return _Outcome(CommandResult.ACCEPTED, "Landing", _enter_land(state, cond, now_s, "Landing"))


def _rtl(state, request, cond, now_s, s):
    if not cond.state_valid:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED, f"Return denied: {_NO_STATE}")
    if cond.on_ground:
        return _refuse(state, CommandResult.DENIED, "Return denied: on the ground")
    return _Outcome(
        CommandResult.ACCEPTED, "Returning to launch", _enter_rtl(state, cond, now_s, s, "Returning to launch")
    )


def _start_mission(state, request, cond, now_s, s):
    if cond.mission_count <= 0:
        return _refuse(state, CommandResult.DENIED, "Mission denied: no mission")
    if not cond.state_valid:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED, f"Mission denied: {_NO_STATE}")
    if state.mode is Mode.MISSION:
        return _accept(state, "Mission running")
    reason = "Mission started" + (" from the ground" if cond.on_ground else "")
    return _Outcome(CommandResult.ACCEPTED, reason, _enter(state, Mode.MISSION, now_s, reason))


def _hold(state, request, cond, now_s, s):
    if not cond.state_valid:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED, f"Hold denied: {_NO_STATE}")
    if cond.on_ground:
        reason = "Holding on the ground (idle)"
        return _Outcome(CommandResult.ACCEPTED, reason, _enter_idle(state, cond, now_s, reason, s.disarm_land_delay_s))
    return _Outcome(CommandResult.ACCEPTED, "Holding position", _enter_hold(state, cond, now_s, "Holding position"))


def _goto(state, request, cond, now_s, s):
    if not cond.state_valid:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED, f"Reposition denied: {_NO_STATE}")
    if not all(math.isfinite(v) for v in request.position_m):
        return _refuse(state, CommandResult.DENIED, "Reposition denied: position not finite")
    reason = "Repositioning"
    return _Outcome(CommandResult.ACCEPTED, reason, _enter(state, Mode.HOLD, now_s, reason,
                                                           target_position_m=tuple(request.position_m),
                                                           target_yaw_rad=request.yaw_rad))


def _select_takeoff(state, request, cond, now_s, s):
    """Takeoff while disarmed: PX4 switches to AUTO.TAKEOFF (any mode change is allowed disarmed) and
    acknowledges ACCEPTED; arming then takes off to the altitude asked for."""
    alt = request.altitude_m
    if alt is not None and math.isfinite(alt) and not s.takeoff_alt_min_m <= alt <= s.takeoff_alt_max_m:
        return _refuse(state, CommandResult.DENIED, f"Takeoff denied: altitude {alt:.1f} m outside "
                                                    f"[{s.takeoff_alt_min_m:.1f}, {s.takeoff_alt_max_m:.1f}] m")
    alt = alt if alt is not None and math.isfinite(alt) else None
    reason = "Takeoff selected (arm to take off)"
    return _accept(replace(state, selected_mode=Mode.TAKEOFF, selected_takeoff_alt_m=alt, orbit=None), reason)


def _orbit(state, request, cond, now_s, s):
    """DO_ORBIT (PX4's commander: a mode change to ORBIT). Disarmed it is selected, as PX4 allows any mode
    change disarmed (and ORBIT then prevents arming); armed it needs a valid estimate and to be in the air."""
    if state.mode is Mode.DISARMED:
        return _accept(replace(state, selected_mode=Mode.ORBIT, orbit=request.orbit, selected_takeoff_alt_m=None),
                       "ORBIT selected (it does not allow arming)")
    if not cond.state_valid:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED, f"Orbit command rejected: {_NO_STATE}")
    if cond.on_ground:
        return _refuse(state, CommandResult.DENIED, "Orbit command rejected: on the ground; take off first")
    o = request.orbit
    what = (f"radius {o.radius_m:g} m at {abs(o.velocity_m_s):g} m/s "
            f"{'clockwise' if o.velocity_m_s > 0 else 'counter-clockwise'}")
    if state.mode is Mode.ORBIT:
        return _accept(replace(state, orbit=o), f"Orbit changed: {what}")
    reason = f"Orbiting: {what}"
    return _Outcome(CommandResult.ACCEPTED, reason, _enter(state, Mode.ORBIT, now_s, reason, orbit=o))


def _terminate(state, request, cond, now_s, s):
    """Flight termination (PX4: only when armed, DENIED otherwise): rotors off wherever the vehicle is."""
    reason = "Flight termination active: rotors off"
    return _Outcome(CommandResult.ACCEPTED, reason, _enter(state, Mode.TERMINATION, now_s, reason, armed=False))


def _terminated(what: str) -> Handler:
    def handler(state, request, cond, now_s, s):
        result = CommandResult.TEMPORARILY_REJECTED if isinstance(request, Arm) else CommandResult.DENIED
        return _refuse(state, result, f"{what} denied: flight terminated (restart the autopilot)")

    return handler


_SET_MODE_AS_REQUEST: dict[Mode, Request] = {
    Mode.TAKEOFF: Takeoff(None),
    Mode.MISSION: StartMission(),
    Mode.HOLD: Hold(),
    Mode.LAND: Land(),
    Mode.RTL: ReturnToLaunch(),
}


def cannot_run(mode: Mode, cond: Conditions) -> list[str]:
    """What ``mode`` needs and does not have now (empty: it can run): PX4's mode requirements."""
    missing = []
    if mode in (Mode.OFFBOARD, Mode.POSCTL, Mode.ALTCTL, Mode.FOLLOW_TARGET) and not cond.state_valid:
        missing.append(_NO_STATE)
    if mode is Mode.OFFBOARD and not cond.offboard_signal:
        missing.append("no offboard setpoints (none within COM_OF_LOSS_T)")
    if mode in STICK_MODES and not cond.manual_control:
        missing.append("no manual control (MANUAL_CONTROL within COM_RC_LOSS_T)")
    return missing


def _select(state, request, cond, now_s, s):
    """SetMode(OFFBOARD or a stick mode): entered if it can run; selected for arming when disarmed."""
    mode = request.mode
    missing = cannot_run(mode, cond)
    if missing:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED,
                       f"Switching to {mode.value} is currently not possible: {', '.join(missing)}")
    if state.mode is mode:
        return _accept(state, f"Already in {mode.value}")
    if state.mode is Mode.DISARMED:
        return _accept(replace(state, selected_mode=mode), f"{mode.value} selected (arm to fly)")
    reason = f"Mode {mode.value}"
    if state.mode is Mode.IDLE:  # on the ground: the idle timer runs on (arming's or landing's delay)
        new = _enter(state, mode, now_s, reason, landed_since_s=state.landed_since_s,
                     auto_disarm_after_s=state.auto_disarm_after_s)
    else:
        new = _enter(state, mode, now_s, reason, landed_since_s=now_s if cond.on_ground else None,
                     auto_disarm_after_s=s.disarm_land_delay_s)
    return _Outcome(CommandResult.ACCEPTED, reason, new)


def _follow_target(state, request, cond, now_s, s):
    """SetMode(FOLLOW_TARGET): as a selectable mode, but never while disarmed (PX4 cannot arm in it)."""
    if state.mode is Mode.DISARMED:
        return _refuse(state, CommandResult.TEMPORARILY_REJECTED, "Switching to FOLLOW_TARGET is currently not "
                       "possible: not armed (follow-me cannot be armed in: arm and take off first)")
    return _select(state, request, cond, now_s, s)


def _set_mode(state, request, cond, now_s, s):
    if request.mode in SELECTABLE_MODES:
        return _select(state, request, cond, now_s, s)
    if request.mode is Mode.FOLLOW_TARGET:
        return _follow_target(state, request, cond, now_s, s)
    equivalent = _SET_MODE_AS_REQUEST.get(request.mode)
    if equivalent is None:
        return _refuse(state, CommandResult.UNSUPPORTED, f"Mode {request.mode.value} cannot be set: use arm / disarm")
    return TRANSITIONS[(state.mode, type(equivalent))](state, equivalent, cond, now_s, s)


def _request_name(request: Request) -> str:
    return {
        Arm: "Arming",
        Disarm: "Disarm",
        Takeoff: "Takeoff",
        Land: "Land",
        ReturnToLaunch: "Return",
        StartMission: "Mission",
        SetMode: "Mode change",
        Hold: "Hold",
        GoTo: "Reposition",
        StartOrbit: "Orbit",
        Terminate: "Flight termination",
    }[type(request)]


_FLYING = (Mode.TAKEOFF, Mode.MISSION, Mode.HOLD, Mode.RTL, Mode.ORBIT,
           *sorted(SETPOINT_MODES, key=lambda m: m.value))


def _in_air(handler: Handler, reason: str) -> Handler:
    """``handler`` in the air; DENIED with ``reason`` on the ground (the setpoint and stick modes may be there)."""
    def guarded(state, request, cond, now_s, s):
        if cond.on_ground:
            return _refuse(state, CommandResult.DENIED, f"{_request_name(request)} denied: {reason}")
        return handler(state, request, cond, now_s, s)

    return guarded

TRANSITIONS: dict[tuple[Mode, type], Handler] = {
    # --- DISARMED: only Arm does something
    (Mode.DISARMED, Arm): _arm,
    (Mode.DISARMED, Disarm): _noop("Already disarmed"),
    (Mode.DISARMED, Takeoff): _select_takeoff,
    (Mode.DISARMED, Land): _deny("not armed"),
    (Mode.DISARMED, ReturnToLaunch): _deny("not armed"),
    (Mode.DISARMED, StartMission): _deny("not armed"),
    (Mode.DISARMED, Hold): _deny("not armed"),
    (Mode.DISARMED, GoTo): _deny("not armed"),
    # --- IDLE: armed on the ground
    (Mode.IDLE, Arm): _noop("Already armed"),
    (Mode.IDLE, Disarm): _disarm,
    (Mode.IDLE, Takeoff): _takeoff,
    (Mode.IDLE, Land): _noop("Already landed"),
    (Mode.IDLE, ReturnToLaunch): _deny("on the ground"),
    (Mode.IDLE, StartMission): _start_mission,
    (Mode.IDLE, Hold): _noop("On the ground"),
    (Mode.IDLE, GoTo): _deny("on the ground; take off first"),
    # --- LAND
    (Mode.LAND, Arm): _noop("Already armed"),
    (Mode.LAND, Disarm): _disarm,
    (Mode.LAND, Takeoff): _deny("landing; switch to hold first"),
    (Mode.LAND, Land): _noop("Already landing"),
    (Mode.LAND, ReturnToLaunch): _rtl,
    (Mode.LAND, StartMission): _start_mission,
    (Mode.LAND, Hold): _hold,
    (Mode.LAND, GoTo): _goto,
    # --- TAKEOFF
    (Mode.TAKEOFF, Takeoff): _takeoff,
    (Mode.TAKEOFF, ReturnToLaunch): _rtl,
    (Mode.TAKEOFF, StartMission): _start_mission,
    (Mode.TAKEOFF, Hold): _hold,
    # --- MISSION
    (Mode.MISSION, Takeoff): _deny("flying a mission; switch to hold first"),
    (Mode.MISSION, ReturnToLaunch): _rtl,
    (Mode.MISSION, StartMission): _start_mission,
    (Mode.MISSION, Hold): _hold,
    # --- HOLD
    (Mode.HOLD, Takeoff): _takeoff,
    (Mode.HOLD, ReturnToLaunch): _rtl,
    (Mode.HOLD, StartMission): _start_mission,
    (Mode.HOLD, Hold): _noop("Already holding"),
    # --- RTL
    (Mode.RTL, Takeoff): _deny("returning; switch to hold first"),
    (Mode.RTL, ReturnToLaunch): _noop("Already returning"),
    (Mode.RTL, StartMission): _start_mission,
    (Mode.RTL, Hold): _hold,
    # --- ORBIT (PX4's POSCTL.ORBIT)
    (Mode.ORBIT, Takeoff): _deny("orbiting; switch to hold first"),
    (Mode.ORBIT, ReturnToLaunch): _rtl,
    (Mode.ORBIT, StartMission): _start_mission,
    (Mode.ORBIT, Hold): _hold,
    (Mode.DISARMED, Terminate): _deny("not armed"),
    (Mode.IDLE, StartOrbit): _orbit,
    (Mode.LAND, StartOrbit): _orbit,
}
for _request_type in REQUEST_TYPES:  # terminated: nothing but the restart of the autopilot ends it
    TRANSITIONS[(Mode.TERMINATION, _request_type)] = _terminated(
        "Arming" if _request_type is Arm else "Command")
TRANSITIONS[(Mode.TERMINATION, Disarm)] = _noop("Flight terminated: rotors off")
for _mode in Mode:  # armed, anywhere: termination stops the rotors
    if _mode not in (Mode.DISARMED, Mode.TERMINATION):
        TRANSITIONS[(_mode, Terminate)] = _terminate
for _mode in SETPOINT_MODES:  # as HOLD, but possibly on the ground
    TRANSITIONS[(_mode, Takeoff)] = _takeoff
    TRANSITIONS[(_mode, ReturnToLaunch)] = _rtl
    TRANSITIONS[(_mode, StartMission)] = _start_mission
    TRANSITIONS[(_mode, Hold)] = _hold
TRANSITIONS[(Mode.DISARMED, StartOrbit)] = _orbit
for _mode in _FLYING:  # the same in every flying mode
    TRANSITIONS[(_mode, StartOrbit)] = _orbit
    TRANSITIONS[(_mode, GoTo)] = _goto if _mode not in SETPOINT_MODES else _in_air(_goto, "on the ground")
    TRANSITIONS[(_mode, Arm)] = _noop("Already armed")
    TRANSITIONS[(_mode, Disarm)] = _disarm
    TRANSITIONS[(_mode, Land)] = _land
for _mode in Mode:  # DO_SET_MODE maps onto the request of the same meaning
    if _mode is not Mode.TERMINATION:
        TRANSITIONS[(_mode, SetMode)] = _set_mode


# ---------------------------------------------------------------------------------------------------------
# Tick handlers: (state, conditions, now_s, settings) -> new state (the conditions advance the mode)
# ---------------------------------------------------------------------------------------------------------

TickHandler = Callable[[SupervisorState, Conditions, float, SupervisorSettings], SupervisorState]


def _tick_disarmed(state, cond, now_s, s):
    return state


def _tick_idle(state, cond, now_s, s):
    if not cond.on_ground:
        return replace(state, landed_since_s=None)
    since = state.landed_since_s if state.landed_since_s is not None else now_s
    delay = state.auto_disarm_after_s
    if delay is not None and delay >= 0.0 and now_s - since >= delay:
        reason = f"Auto-disarmed after {delay:.1f} s on the ground"
        return _enter(state, Mode.DISARMED, now_s, reason)
    return replace(state, landed_since_s=since)


def _tick_takeoff(state, cond, now_s, s):
    if cond.target_reached or cond.position_m[2] >= state.takeoff_z_m - s.altitude_acceptance_m:
        # hold at the takeoff target, not where the acceptance band was entered (PX4 loiters there)
        return _enter(state, Mode.HOLD, now_s, "Takeoff complete", target_position_m=state.target_position_m)
    return state


def _tick_mission(state, cond, now_s, s):
    if cond.mission_count <= 0 or cond.mission_finished:
        end = MissionEnd.HOLD if cond.mission_count <= 0 else cond.mission_end
        what = "Mission cleared" if cond.mission_count <= 0 else "Mission finished"
        if end is MissionEnd.LAND:
            return _enter_land(state, cond, now_s, f"{what}: landing")
        if cond.on_ground:
            return _enter_idle(state, cond, now_s, f"{what} on the ground", s.disarm_land_delay_s)
        if end is MissionEnd.RTL:
            return _enter_rtl(state, cond, now_s, s, f"{what}: returning to launch")
        return _enter_hold(state, cond, now_s, f"{what}: holding")
    return state


def _tick_hold(state, cond, now_s, s):
    return state


def _tick_land(state, cond, now_s, s):
    if cond.on_ground:
        return _enter_idle(state, cond, now_s, "Landed", s.disarm_land_delay_s)
    return state


def _tick_rtl(state, cond, now_s, s):
    destination = state.rtl_destination_m or state.home_m
    phase = state.rtl_phase
    if phase is RtlPhase.CLIMB:
        if cond.target_reached or cond.position_m[2] >= state.rtl_z_m - s.altitude_acceptance_m:
            return _rtl_phase(state, now_s, RtlPhase.RETURN, (destination[0], destination[1], state.rtl_z_m),
                              "Return: climbed, returning")
    elif phase is RtlPhase.RETURN:
        if cond.target_reached or _horizontal_distance(cond.position_m, destination) <= s.acceptance_radius_m:
            descend_z = None if s.rtl_descend_alt_m is None else destination[2] + s.rtl_descend_alt_m
            if descend_z is not None and cond.position_m[2] > descend_z + s.altitude_acceptance_m:
                return _rtl_phase(state, now_s, RtlPhase.DESCEND, (destination[0], destination[1], descend_z),
                                  "Return: at the destination, descending")
            return _after_descent(state, now_s, s)
    elif phase is RtlPhase.DESCEND:
        if cond.target_reached or cond.position_m[2] <= state.target_position_m[2] + s.altitude_acceptance_m:
            return _after_descent(state, now_s, s)
    elif phase is RtlPhase.LOITER:
        delay = s.rtl_land_delay_s
        if delay >= 0.0 and now_s - state.rtl_phase_since_s >= delay:
            return _rtl_phase(state, now_s, RtlPhase.LAND, destination, "Return: landing")
    elif cond.on_ground:
        return _enter_idle(state, cond, now_s, "Landed at home", s.disarm_land_delay_s)
    return state


def _rtl_phase(state: SupervisorState, now_s: float, phase: RtlPhase, target: Vec3, reason: str) -> SupervisorState:
    return replace(state, rtl_phase=phase, target_position_m=target, rtl_phase_since_s=now_s, last_reason=reason)


def _after_descent(state: SupervisorState, now_s: float, s: SupervisorSettings) -> SupervisorState:
    """Above the destination at the descent altitude: loiter RTL_LAND_DELAY (if any), else land."""
    destination = state.rtl_destination_m or state.home_m
    if s.rtl_land_delay_s != 0.0:
        x, y, z = state.target_position_m
        return _rtl_phase(state, now_s, RtlPhase.LOITER, (x, y, z), "Return: waiting before landing")
    return _rtl_phase(state, now_s, RtlPhase.LAND, destination, "Return: above the destination, landing")


def _tick_on_the_ground(state, cond, now_s, s):
    """Auto-disarm in the setpoint and stick modes as in IDLE: COM_DISARM_PRFLT after arming until the first
    lift-off, COM_DISARM_LAND after a landing."""
    if not cond.on_ground:
        return replace(state, landed_since_s=None, auto_disarm_after_s=s.disarm_land_delay_s)
    since = state.landed_since_s if state.landed_since_s is not None else now_s
    delay = state.auto_disarm_after_s
    if delay is not None and delay >= 0.0 and now_s - since >= delay:
        return _enter(state, Mode.DISARMED, now_s, f"Auto-disarmed after {delay:.1f} s on the ground")
    return replace(state, landed_since_s=since)


# PX4's fallback when a failsafe's mode cannot run (failsafe framework getSelectedAction): each mode falls to
# the next one that can.
_FALLBACK_CHAIN = (Mode.POSCTL, Mode.ALTCTL, Mode.STABILIZED, Mode.HOLD, Mode.RTL, Mode.LAND)
_OFFBOARD_LOSS_MODES = {
    OffboardLossAction.POSITION: Mode.POSCTL,
    OffboardLossAction.ALTITUDE: Mode.ALTCTL,
    OffboardLossAction.STABILIZED: Mode.STABILIZED,
    OffboardLossAction.RETURN: Mode.RTL,
    OffboardLossAction.LAND: Mode.LAND,
    OffboardLossAction.HOLD: Mode.HOLD,
    OffboardLossAction.TERMINATE: Mode.DISARMED,
    OffboardLossAction.DISARM: Mode.DISARMED,
}
_MANUAL_LOSS_MODES = {
    ManualLossAction.HOLD: Mode.HOLD,
    ManualLossAction.RETURN: Mode.RTL,
    ManualLossAction.LAND: Mode.LAND,
    ManualLossAction.TERMINATE: Mode.DISARMED,
    ManualLossAction.DISARM: Mode.DISARMED,
}


def _can_run_failsafe(mode: Mode, cond: Conditions) -> bool:
    if mode in STICK_MODES:
        return not cannot_run(mode, cond)
    return cond.state_valid or mode is Mode.LAND


def _failsafe(state: SupervisorState, cond: Conditions, now_s: float, s: SupervisorSettings, what: str,
              action: Enum, mode: Mode) -> SupervisorState:
    """Act on a lost input: enter ``mode`` (the action's) or the first of PX4's fallbacks that can run."""
    reason = f"Failsafe: {what}, {action.value}"
    if mode is Mode.DISARMED:  # terminate and disarm: motors off, in the air too
        kind = "flight terminated" if action.value == "terminate" else "disarmed"
        return _enter(state, Mode.DISARMED, now_s, f"{reason} ({kind}, motors off)")
    if cond.on_ground:
        return _enter_idle(state, cond, now_s, f"{reason} (on the ground: idle)", s.disarm_land_delay_s)
    chosen = next(m for m in _FALLBACK_CHAIN[_FALLBACK_CHAIN.index(mode):] if _can_run_failsafe(m, cond))
    if chosen is not mode:
        reason += f" -> {chosen.value} ({', '.join(cannot_run(mode, cond)) or 'cannot run'})"
    if chosen in STICK_MODES:
        return _enter(state, chosen, now_s, reason, auto_disarm_after_s=s.disarm_land_delay_s)
    if chosen is Mode.HOLD:
        return _enter_hold(state, cond, now_s, reason)
    if chosen is Mode.RTL:
        return _enter_rtl(state, cond, now_s, s, reason)
    return _enter_land(state, cond, now_s, reason)


def _tick_offboard(state, cond, now_s, s):
    if not cond.offboard_signal:
        action = s.offboard_loss_action
        return _failsafe(state, cond, now_s, s, "offboard setpoints lost", action, _OFFBOARD_LOSS_MODES[action])
    return _tick_on_the_ground(state, cond, now_s, s)


def _tick_sticks(state, cond, now_s, s):
    if not cond.manual_control:
        action = s.manual_loss_action
        return _failsafe(state, cond, now_s, s, "manual control lost", action, _MANUAL_LOSS_MODES[action])
    return _tick_on_the_ground(state, cond, now_s, s)


TICKS: dict[Mode, TickHandler] = {
    Mode.DISARMED: _tick_disarmed,
    Mode.IDLE: _tick_idle,
    Mode.TAKEOFF: _tick_takeoff,
    Mode.MISSION: _tick_mission,
    Mode.HOLD: _tick_hold,
    Mode.LAND: _tick_land,
    Mode.RTL: _tick_rtl,
    Mode.OFFBOARD: _tick_offboard,
    Mode.POSCTL: _tick_sticks,
    Mode.ALTCTL: _tick_sticks,
    Mode.STABILIZED: _tick_sticks,
    Mode.ORBIT: _tick_hold,  # the navigator flies the circle; failsafes act as in every flying mode
    Mode.TERMINATION: _tick_disarmed,
    Mode.FOLLOW_TARGET: _tick_on_the_ground,  # a lost target is the flyer's to handle (it holds), as PX4's task
}


# ---------------------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------------------


def initial_state(now_s: float = 0.0, home_m: Vec3 = (0.0, 0.0, 0.0)) -> SupervisorState:
    """Disarmed and landed at ``home_m`` (ENU [m]) at vehicle time ``now_s`` [s]."""
    return SupervisorState(entered_s=now_s, home_m=home_m)


def _event(before: SupervisorState, after: SupervisorState, now_s: float) -> tuple[ModeChanged, ...]:
    if before.mode is after.mode:
        return ()
    return (ModeChanged(before.mode, after.mode, after.last_reason, now_s),)


def handle(
    state: SupervisorState,
    request: Request,
    cond: Conditions,
    now_s: float,
    settings: SupervisorSettings = DEFAULT_SETTINGS,
) -> Step:
    """One request against the current conditions: the new state, its ``Reply`` and any ``ModeChanged``."""
    out = TRANSITIONS[(state.mode, type(request))](state, request, cond, now_s, settings)
    return Step(out.state, (Reply(request, out.result, out.reason, out.arming_failures),),
                _event(state, out.state, now_s))


def tick(
    state: SupervisorState, cond: Conditions, now_s: float, settings: SupervisorSettings = DEFAULT_SETTINGS
) -> Step:
    """Advance the mode from the conditions alone (failsafe, targets reached, landing, auto-disarm)."""
    mission_available = cond.mission_count > 0
    new = state if state.landed == cond.on_ground and state.mission_available == mission_available else \
        replace(state, landed=cond.on_ground, mission_available=mission_available)  # most ticks: as they were
    if new.mode in _FLYING and not cond.state_valid:
        new = _enter_land(new, cond, now_s, f"Failsafe: {_NO_STATE}, landing")
    elif cond.gcs_link_lost != new.gcs_link_lost:
        new = _link_loss(new, cond, now_s, settings)
    elif (cond.fence_breach is not None) != new.fence_breached:
        new = _fence_breach(new, cond, now_s, settings)
    else:
        new = TICKS[new.mode](new, cond, now_s, settings)
    return Step(new, (), _event(state, new, now_s))


def _link_loss(state: SupervisorState, cond: Conditions, now_s: float, s: SupervisorSettings) -> SupervisorState:
    """The ground-station link was lost or came back: act once per loss (NAV_DLL_ACT) when in the air; a
    ground station that reconnects can then take over. On the ground nothing happens (PX4 likewise)."""
    if not cond.gcs_link_lost:
        return replace(state, gcs_link_lost=False, last_reason="Ground-station link regained")
    state = replace(state, gcs_link_lost=True)
    action = s.link_loss_action
    if state.mode not in _FLYING and state.mode is not Mode.LAND or action is LinkLossAction.CONTINUE or cond.on_ground:
        return replace(state, last_reason="Ground-station link lost")
    reason = f"Failsafe: ground-station link lost, {action.value}"
    if action is LinkLossAction.HOLD:
        return _enter_hold(state, cond, now_s, reason)
    if action is LinkLossAction.RTL and state.mode is not Mode.LAND:
        return _enter_rtl(state, cond, now_s, s, reason)
    if state.mode is Mode.LAND:
        return replace(state, last_reason="Ground-station link lost (already landing)")
    return _enter_land(state, cond, now_s, reason)


def _fence_breach(state: SupervisorState, cond: Conditions, now_s: float, s: SupervisorSettings) -> SupervisorState:
    """The position left the geofence or came back: act once per breach (GF_ACTION) in the air; the ground
    station may then take over (PX4 likewise). NONE and WARNING keep the mode (the caller warns)."""
    if cond.fence_breach is None:
        return replace(state, fence_breached=False, last_reason="Geofence: back inside")
    state = replace(state, fence_breached=True)
    action = s.geofence_action
    if state.mode not in _FLYING or action in (GeofenceAction.NONE, GeofenceAction.WARNING):
        return replace(state, last_reason=f"Geofence breached: {cond.fence_breach.describe()}")
    reason = f"Failsafe: geofence breached ({cond.fence_breach.describe()}), {action.value}"
    if action is GeofenceAction.TERMINATE:
        if s.flight_termination_enabled:
            return _enter(state, Mode.TERMINATION, now_s, f"{reason}: flight terminated, rotors off", armed=False)
        return _enter_land(state, cond, now_s, f"{reason} disabled by CBRK_FLIGHTTERM: landing")
    if action is GeofenceAction.HOLD:
        return _enter_hold(state, cond, now_s, reason)
    if action is GeofenceAction.RTL:
        return _enter_rtl(state, cond, now_s, s, reason)
    return _enter_land(state, cond, now_s, reason)


def next_state(
    state: SupervisorState,
    cond: Conditions,
    now_s: float,
    requests: Sequence[Request] = (),
    settings: SupervisorSettings = DEFAULT_SETTINGS,
) -> Step:
    """The supervisor: handle ``requests`` in order, then ``tick``; all replies and events of the tick."""
    replies: list[Reply] = []
    events: list[ModeChanged] = []
    for request in requests:
        step = handle(state, request, cond, now_s, settings)
        state = step.state
        replies.extend(step.replies)
        events.extend(step.events)
    step = tick(state, cond, now_s, settings)
    events.extend(step.events)
    return Step(step.state, tuple(replies), tuple(events))


def landed_state(state: SupervisorState) -> LandedState:
    """Where the vehicle is in its flight, from the supervisor state (what a ground station shows)."""
    if state.mode is Mode.TAKEOFF:
        return LandedState.TAKEOFF
    if state.mode is Mode.LAND or (state.mode is Mode.RTL and state.rtl_phase is RtlPhase.LAND):
        return LandedState.LANDING
    return LandedState.ON_GROUND if state.landed else LandedState.IN_AIR
