"""The autopilot's core, one attitude-rate tick at a time: land detector, supervisor, navigator, loop.

Pure and clock-free (the node passes vehicle time). Each tick is one typed value in, one out
(:mod:`fcu.core.tick`)::

    out = autopilot.tick(TickInput(state, now_s, contact, state_valid, requests, gcs_link_lost))
    out.rotor_speed_rad_s, out.replies, out.events, out.telemetry

The telemetry snapshot (and :attr:`Autopilot.status` between ticks) is all a reader gets: the
supervisor, navigator and loop stay inside.

At the position rate (and at once when requests arrive, so a command is answered within a tick)
the land detector, the mode supervisor (:mod:`fcu.core.modes`) and the navigator
(:mod:`fcu.core.navigator`) advance; then the control loop runs when the mode flies. On the ground
the loop is idle: DISARMED stops the rotors, IDLE (armed) spins them at idle, and the controller is
reset before each take-off so no integrator carries over from the last flight.

Parameters (:class:`~fcu.core.parameters.ParameterTable`) reach the core through
:meth:`Autopilot.apply_parameters`: gains in flight (the same controller, new gains), the controller
itself on the ground (the table refuses that in the air), mission and landing settings. A new
mission and a new current item come through :meth:`set_mission` and :meth:`set_current`; each of
these refreshes :attr:`status` at once. Offboard setpoints and sticks, which arrive between ticks with
their own vehicle time, come through :meth:`offboard_setpoint` and :meth:`manual_control`, answered at
once (taken, clamped or refused: :mod:`fcu.core.setpoint_flight`). The geofence areas and rally points
come through :meth:`set_geofence_areas` and :meth:`set_rally_points`; :meth:`fence_breach_at` and
:meth:`mission_fence_violation` answer the MAVLink edge's feasibility checks. A follow-me target's samples
come through :meth:`follow_target` (:mod:`fcu.core.follow_target` flies FOLLOW_TARGET).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from fcu.core.arming_checks import ArmingFailure, health_failures, supervisor_failures
from fcu.core.controllers import TiltLimit, make_controller
from fcu.core.follow_target import FollowTargetFlight, TargetSample
from fcu.core.geofence import Breach, FenceArea, FenceBreached, Geofence, first_mission_breach, nearest_point
from fcu.core.land_detector import LandDetectorState, detect_landed
from fcu.core.loop import ControlLoop, Reference
from fcu.core.mission import Mission, MissionPath, PathSettings, PlanRequest, leg_points_m
from fcu.core.mixer import Mixer
from fcu.core.modes import (
    SELECTABLE_MODES,
    CommandResult,
    Conditions,
    GeofenceAction,
    LinkLossAction,
    ManualLossAction,
    Mode,
    OffboardLossAction,
    Reply,
    Request,
    SupervisorSettings,
    SupervisorState,
    initial_state,
    landed_state,
    next_state,
)
from fcu.core.navigator import Navigator
from fcu.core.parameters import (
    FLIGHT_TERMINATION_DISABLED,
    GEOFENCE_ACTION_VALUES,
    GEOFENCE_ACTIONS,
    LINK_LOSS_ACTIONS,
    MANUAL_LOSS_ACTION_VALUES,
    MANUAL_LOSS_ACTIONS,
    OFFBOARD_LOSS_ACTIONS,
    ParameterTable,
)
from fcu.core.setpoint_flight import OffboardSetpoint, SetpointFlight
from fcu.core.setpoints import CheckResult
from fcu.core.tick import (
    GROUND_MODES,
    FlightStatus,
    PlannedReference,
    Telemetry,
    TickInput,
    TickOutput,
    ground_telemetry,
)
from fcu.core.trajectory import TimeAllocation
from quadrotor.params import VehicleParams
from quadrotor.rates import LoopRates

IDLE_SPEED_FRACTION = 0.1  # armed on the ground: rotors at this fraction of their top speed (PX4 spins idle)


class Autopilot:
    def __init__(self, vehicle: VehicleParams, params: ParameterTable, rates: LoopRates = LoopRates(),
                 allocation: TimeAllocation = TimeAllocation.SNAP_OPTIMAL) -> None:
        self.vehicle = vehicle
        self.params = params
        self.rates = rates
        self.allocation = allocation
        self._supervisor: SupervisorState = initial_state()
        self._land_detector = LandDetectorState()
        self._navigator = Navigator()
        self._scripted = False
        self._setpoints = SetpointFlight(params, rates)  # OFFBOARD and the stick modes
        self._follow = FollowTargetFlight(params, rates)  # FOLLOW_TARGET
        self._loop = ControlLoop(self._make_controller(params.controller_name), Mixer(vehicle), rates)
        self._supervisor_settings = SupervisorSettings()
        self._geofence = Geofence()  # the uploaded areas (set_geofence_areas) and GF_MAX_HOR/VER_DIST
        self._rally_points_m: tuple[tuple[float, float], ...] = ()  # (east, north) [m] (set_rally_points)
        self._rtl_type = 0  # RTL_TYPE
        self._fence_breach: Breach | None = None  # the breach of the last position tick
        # The pre-arm checks failing at the last position tick (no state has been seen yet at start).
        self._arming_failures: tuple[ArmingFailure, ...] = supervisor_failures(False, True)
        self._ticks = 0
        self._home_set = False
        self._loop_running = False
        self._stopped = (0.0, 0.0, 0.0, 0.0)
        idle = max(vehicle.rotor_speed_min_rad_s, IDLE_SPEED_FRACTION * vehicle.rotor_speed_max_rad_s)
        self._idle = (idle, idle, idle, idle)
        self.apply_parameters()  # also the first status

    # ---- what a reader gets ----------------------------------------------------------------------

    @property
    def status(self) -> FlightStatus:
        """Mode, arming, home and mission progress as of now (the last tick, or a later command)."""
        return self._status

    def _refresh_status(self) -> None:
        sup, nav = self._supervisor, self._navigator
        source, start_s = nav.planned_reference
        flying = sup.mode not in GROUND_MODES
        self._status = FlightStatus(
            sup.mode, sup.armed, landed_state(sup), flying and sup.last_reason.startswith("Failsafe"),
            tuple(sup.home_m), sup.target_position_m, nav.current_seq, nav.progress,
            PlannedReference(source, start_s), self._loop.controller.name, sup.selected_mode, self._arming_failures)

    # ---- inputs besides the tick -----------------------------------------------------------------

    def _tilt_limit(self) -> TiltLimit | None:
        """MPC_TILTMAX_AIR in every flight over MAVLink; off in a scripted flight (the paper's laws, bit for bit
        as the in-process comparison flies them)."""
        return None if self._scripted else TiltLimit.from_parameters(self.params, self.vehicle.max_thrust_n)

    def _make_controller(self, name: str):
        return make_controller(name, self.vehicle, self.params.gains_for(), tilt_limit=self._tilt_limit())

    def apply_parameters(self) -> None:
        """Take the parameter table's current values (after a PARAM_SET or a load)."""
        p = self.params
        delay = p.get("COM_DISARM_LAND")
        manual_loss = MANUAL_LOSS_ACTIONS[MANUAL_LOSS_ACTION_VALUES.index(int(p.get("NAV_RCL_ACT")))]
        self._supervisor_settings = dataclasses.replace(
            self._supervisor_settings, takeoff_alt_m=p.get("MIS_TAKEOFF_ALT"), acceptance_radius_m=p.get("NAV_ACC_RAD"),
            disarm_land_delay_s=delay if delay > 0.0 else None,
            link_loss_action=LinkLossAction(LINK_LOSS_ACTIONS[int(p.get("NAV_DLL_ACT"))]),
            rtl_return_alt_m=p.get("RTL_RETURN_ALT"), rtl_descend_alt_m=p.get("RTL_DESCEND_ALT"),
            rtl_land_delay_s=p.get("RTL_LAND_DELAY"),
            geofence_action=GeofenceAction(GEOFENCE_ACTIONS[GEOFENCE_ACTION_VALUES.index(int(p.get("GF_ACTION")))]),
            offboard_loss_action=OffboardLossAction(OFFBOARD_LOSS_ACTIONS[int(p.get("COM_OBL_RC_ACT"))]),
            manual_loss_action=ManualLossAction(manual_loss),
            flight_termination_enabled=int(p.get("CBRK_FLIGHTTERM")) != FLIGHT_TERMINATION_DISABLED)
        self._geofence = dataclasses.replace(self._geofence, max_horizontal_distance_m=p.get("GF_MAX_HOR_DIST"),
                                             max_vertical_distance_m=p.get("GF_MAX_VER_DIST"))
        self._rtl_type = int(p.get("RTL_TYPE"))
        self._setpoints.apply_parameters(p)
        self._follow.apply_parameters(p)
        path = PathSettings(cruise_m_s=p.get("MPC_XY_CRUISE"), total_duration_s=p.get("MIS_DURATION"),
                            acceptance_radius_m=p.get("NAV_ACC_RAD"), allocation=self.allocation)
        self._navigator.settings = dataclasses.replace(self._navigator.settings, path=path,
                                                       acceleration_m_s2=p.get("MPC_ACC_HOR"))
        name = p.controller_name
        if name != self._loop.controller.name:
            self._loop = ControlLoop(self._make_controller(name), Mixer(self.vehicle), self.rates)
            self._loop_running = False
        else:
            self._loop.controller.set_gains(p.gains_for())
            self._loop.controller.set_tilt_limit(self._tilt_limit())
        self._refresh_status()

    def set_mission(self, mission: Mission) -> None:
        self._navigator.set_mission(mission)
        self._refresh_status()

    def set_current(self, seq: int) -> None:
        self._navigator.set_current(seq)
        self._refresh_status()

    # ---- mission plans made outside the tick (fcu.core.navigator; the node's planner, fcu/planner.py) -----------

    def plan_off_tick(self, on: bool) -> None:
        """On: a mission's path is asked for (:attr:`pending_plan`) and flown once delivered, the vehicle holding
        where it starts meanwhile (the autopilot process in real time). Off: planned in the tick (lockstep and
        in-process flights, bit for bit as ever)."""
        self._navigator.asynchronous_planning = on

    @property
    def has_mission(self) -> bool:
        """A mission with legs is stored (one that may be planned soon)."""
        return bool(self._navigator.mission.legs)

    @property
    def pending_plan(self) -> PlanRequest | None:
        """The mission path the navigator waits for, or None."""
        return self._navigator.pending_plan

    def deliver_plan(self, request: PlanRequest, path: MissionPath) -> bool:
        """The path planned for ``request``, flown from the next position tick; False if it was stale (dropped)."""
        return self._navigator.deliver_plan(request, path)

    def plan_failed(self, request: PlanRequest) -> bool:
        """Planning ``request`` raised: the vehicle keeps holding; False if it was stale. The status at once."""
        failed = self._navigator.plan_failed(request)
        if failed:
            self._refresh_status()
        return failed

    @property
    def flight_termination_enabled(self) -> bool:
        """CBRK_FLIGHTTERM is 0: DO_FLIGHTTERMINATION and GF_ACTION terminate may stop the rotors."""
        return self._supervisor_settings.flight_termination_enabled

    def set_home(self, position_m: Sequence[float], manual: bool) -> None:
        """DO_SET_HOME: home at ``position_m`` (ENU [m]); ``manual`` (given coordinates, PX4's manual home): kept
        at arming, which otherwise sets home where the vehicle is. A return flown from then goes there."""
        self._supervisor = dataclasses.replace(self._supervisor, home_m=tuple(float(v) for v in position_m),
                                               home_manual=manual)
        self._home_set = True
        self._refresh_status()

    def change_speed(self, speed_m_s: float | None) -> None:
        """DO_CHANGE_SPEED as a command: the horizontal speed [m/s] of the leg flown (mission, reposition,
        return) from the next position tick; None: back to MPC_XY_CRUISE."""
        self._navigator.set_cruise_speed(speed_m_s)

    @property
    def cruise_speed_m_s(self) -> float:
        """The horizontal speed the legs are flown at now [m/s] (a DO_CHANGE_SPEED's or MPC_XY_CRUISE)."""
        override = self._navigator.cruise_override_m_s
        return self._navigator.settings.path.cruise_m_s if override is None else override

    def offboard_setpoint(self, setpoint: OffboardSetpoint, now_s: float) -> CheckResult:
        """A companion computer's trajectory or attitude setpoint, arrived at vehicle time ``now_s``: kept if good
        (the last good one stays otherwise), used from the next position tick in OFFBOARD."""
        return self._setpoints.set_offboard(setpoint, now_s)

    def manual_control(self, x: float, y: float, z: float, r: float, now_s: float) -> CheckResult:
        """MANUAL_CONTROL's axes (x, y, r -1000..1000, z 0..1000) arrived at vehicle time ``now_s``."""
        return self._setpoints.set_sticks(x, y, z, r, now_s)

    def follow_target(self, sample: TargetSample) -> bool:
        """A follow-me target's position (and velocity) at its vehicle time of arrival; True if it was fused."""
        return self._follow.set_target(sample)

    def set_geofence_areas(self, areas: tuple[FenceArea, ...]) -> None:
        """The uploaded fence (empty: cleared); checked from the next position tick."""
        self._geofence = dataclasses.replace(self._geofence, areas=tuple(areas))

    def set_rally_points(self, points_m: tuple[tuple[float, float], ...]) -> None:
        """The uploaded rally points (east, north) [m, ENU] (empty: cleared): return destinations."""
        self._rally_points_m = tuple(points_m)

    def fence_breach_at(self, position_m: Sequence[float]) -> Breach | None:
        """The geofence limit ``position_m`` (ENU [m]) would break, as from home now (PX4 refuses a
        reposition there), or None."""
        return self._geofence.breach(tuple(position_m), tuple(self._supervisor.home_m))

    def mission_fence_violation(self) -> tuple[int, Breach] | None:
        """PX4's feasibility check of the stored mission against the geofence, as from home now: the first
        (item seq, breach) outside it, or None (then the mission may start)."""
        home = tuple(self._supervisor.home_m)
        return first_mission_breach(leg_points_m(self._navigator.mission, home), self._geofence, home)

    def _rtl_destination_m(self, position_m: Sequence[float]) -> tuple[float, float, float] | None:
        """Where a return goes from ``position_m`` (RTL_TYPE): None = home. 0: the nearest of home and the
        rally points; 1 and 5: the nearest rally point (home when there is none)."""
        home = tuple(self._supervisor.home_m)
        rally = tuple((e, n, home[2]) for e, n in self._rally_points_m)
        if not rally:
            return None
        nearest = nearest_point(tuple(position_m), rally if self._rtl_type in (1, 5) else (home, *rally))
        return None if nearest == home else nearest

    def fly_scripted(self, reference: Reference) -> None:
        """Fly ``reference`` from vehicle time 0 at once, outside the modes and commands (benchmarks and the
        bit-for-bit comparison with the in-process runner)."""
        self._scripted = True
        self._loop.controller.set_tilt_limit(None)
        self._supervisor = SupervisorState(mode=Mode.MISSION, armed=True, landed=False, mission_available=True,
                                           last_reason="Scripted flight")
        self._navigator.fly_reference(reference, 0.0)
        self._loop_running = True
        self._refresh_status()

    def vehicle_restarted(self) -> None:
        """The vehicle process started again (its time went back): it is on the ground at its start, so the
        autopilot is too: disarmed, landed, loop reset. Mission and parameters stay."""
        terminated = self._supervisor.mode is Mode.TERMINATION
        self._supervisor = initial_state()
        if terminated:  # latched until the autopilot itself restarts (PX4: until reboot)
            self._supervisor = dataclasses.replace(self._supervisor, mode=Mode.TERMINATION,
                                                   last_reason="Flight terminated")
        self._land_detector = LandDetectorState()
        self._home_set = False
        self._navigator.restart()
        self._setpoints.forget()
        self._follow.forget()
        self._loop.reset()
        self._ticks = 0
        self._loop_running = self._scripted
        if self._scripted:
            self.fly_scripted(self._navigator.scripted_reference)
        self._refresh_status()

    def safe_output(self, inp: TickInput) -> TickOutput:
        """The rotor speeds of the guard's safe wrench (equal rotors, a little under hover): what the node
        sends if a tick itself fails, so the vehicle descends slowly rather than falls."""
        speeds = tuple(self._loop.mixer.mix(self._loop.controller.safe_wrench()).speed_rad_s)
        return TickOutput(speeds, True, (), (),
                          ground_telemetry(self._status, inp.now_s, inp.state, inp.state_valid, speeds, True))

    @property
    def _thrust_fraction_of_hover(self) -> float:
        wrench = self._loop.wrench
        if not self._loop_running or wrench is None:
            return 0.0
        return float(wrench.thrust_n) / self.vehicle.weight_n

    # ---- the tick --------------------------------------------------------------------------------

    def tick(self, inp: TickInput) -> TickOutput:
        """One attitude-rate tick at vehicle time ``inp.now_s`` [s]."""
        replies: tuple[Reply, ...] = ()
        events: tuple = ()
        if self._scripted:
            replies = self._scripted_replies(inp.requests) if inp.requests else ()
        elif inp.requests or self._ticks % self.rates.attitude_ticks_per_position == 0:
            replies, events = self._supervise(inp, inp.contact, inp.state_valid)
        self._ticks += 1
        mode = self._supervisor.mode
        if mode in GROUND_MODES:
            self._loop_running = False
            speeds = self._idle if mode is Mode.IDLE else self._stopped
            return TickOutput(speeds, False, replies, events,
                              ground_telemetry(self._status, inp.now_s, inp.state, inp.state_valid, speeds))
        loop = self._loop
        if not self._loop_running:  # take-off: start the loop afresh
            loop.reset()
            self._loop_running = True
        if mode is Mode.FOLLOW_TARGET:
            command = self._follow.tick(self._supervisor.entered_s, loop, inp.state, inp.now_s,
                                        self._supervisor.home_m)
        elif mode in SELECTABLE_MODES:
            command = self._setpoints.tick(mode, self._supervisor.entered_s, loop, inp.state, inp.now_s,
                                           self._land_detector.landed)
        else:
            command = loop.tick(inp.state, self._navigator, inp.now_s)
        safe = not bool(loop.wrench.valid)
        # The snapshot shares what the loop made this tick (nothing copied).
        telemetry = Telemetry(inp.now_s, inp.state, inp.state_valid, self._status, loop.reference, loop.target,
                              loop.wrench, loop.controller.diagnostics(), command, command.speed_rad_s, safe)
        return TickOutput(command.speed_rad_s, safe, replies, events, telemetry)

    def tick_without_state(self, inp: TickInput) -> TickOutput:
        """No fresh vehicle state (``inp.state`` is the last one received): the supervisor alone (failsafe,
        replies); nothing to command the rotors with. ``inp.contact`` and ``inp.state_valid`` are not used."""
        if self._scripted:
            replies, events = self._scripted_replies(inp.requests), ()
        else:
            replies, events = self._supervise(inp, self._land_detector.landed, False)
        return TickOutput(self._stopped, True, replies, events,
                          ground_telemetry(self._status, inp.now_s, inp.state, False, self._stopped, True))

    @staticmethod
    def _scripted_replies(requests: Sequence[Request]) -> tuple[Reply, ...]:
        return tuple(Reply(r, CommandResult.TEMPORARILY_REJECTED, "Scripted flight: commands are off")
                     for r in requests)

    def _supervise(self, inp: TickInput, contact: bool, state_valid: bool) -> tuple[tuple[Reply, ...], tuple]:
        state, now_s = inp.state, inp.now_s
        self._land_detector = detect_landed(self._land_detector, now_s, on_ground=contact,
                                            velocity_mps=state.velocity_m_s,
                                            thrust_fraction_of_hover=self._thrust_fraction_of_hover)
        if not self._home_set and state_valid and self._land_detector.landed:
            # PX4 sets home where the vehicle is once its position is valid; arming sets it again.
            self._supervisor = dataclasses.replace(self._supervisor, home_m=tuple(state.position_m))
            self._home_set = True
        nav = self._navigator
        fence_events = self._check_fence(state, state_valid)
        health = self._health_failures(inp, state_valid)
        cond = Conditions(position_m=tuple(state.position_m), velocity_mps=tuple(state.velocity_m_s),
                          on_ground=self._land_detector.landed, state_valid=state_valid,
                          mission_count=len(nav.mission.legs), mission_finished=nav.mission_finished,
                          mission_end=nav.mission_end(self._supervisor.home_m), gcs_link_lost=inp.gcs_link_lost,
                          fence_breach=self._fence_breach, rtl_destination_m=self._rtl_destination_m(state.position_m),
                          offboard_signal=self._setpoints.offboard_signal(now_s),
                          manual_control=self._setpoints.manual_control(now_s), health_failures=health)
        step = next_state(self._supervisor, cond, now_s, inp.requests, self._supervisor_settings)
        self._supervisor = step.state
        self._arming_failures = supervisor_failures(state_valid, self._land_detector.landed,
                                                    self._supervisor.armed) + health
        events = fence_events + step.events + self._follow.events(self._supervisor.mode is Mode.FOLLOW_TARGET, now_s)
        if state_valid:  # plan nothing from a meaningless position; re-planned when it is valid again
            events += nav.update(self._supervisor, state, now_s)
        self._refresh_status()
        return step.replies, events

    def _health_failures(self, inp: TickInput, state_valid: bool) -> tuple[ArmingFailure, ...]:
        """The health pre-arm checks now (fcu.core.arming_checks): battery and GPS as the node reports them, and
        the geofence at this position, on the ground too (PX4's GeofenceChecks refuse arming outside it)."""
        breach = None
        if state_valid and self._geofence.enabled:
            breach = self._geofence.breach(tuple(inp.state.position_m), tuple(self._supervisor.home_m))
        enforced = self._supervisor_settings.geofence_action is not GeofenceAction.NONE
        return health_failures(inp.health, breach, enforced)

    def _check_fence(self, state, state_valid: bool) -> tuple[FenceBreached, ...]:
        """The geofence at this position tick: the breach (in the air, with a valid state; PX4's breach
        check), and an event when one begins and GF_ACTION is not none."""
        breach = None
        airborne = self._supervisor.armed and not self._land_detector.landed
        if state_valid and airborne and self._geofence.enabled:
            breach = self._geofence.breach(tuple(state.position_m), tuple(self._supervisor.home_m))
        began = breach is not None and self._fence_breach is None
        self._fence_breach = breach
        action = self._supervisor_settings.geofence_action
        if began and action is not GeofenceAction.NONE:
            return (FenceBreached(breach, action.value),)
        return ()
