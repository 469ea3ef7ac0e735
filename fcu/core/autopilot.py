"""The autopilot's core, one attitude-rate tick at a time: land detector, supervisor, navigator, loop.

Pure and clock-free (the node passes vehicle time). Each tick::

    result = autopilot.tick(state, now_s, contact=..., state_valid=..., requests=...)

At the position rate (and at once when requests arrive, so a command is answered within a tick)
the land detector, the mode supervisor (:mod:`fcu.core.modes`) and the navigator
(:mod:`fcu.core.navigator`) advance; then the control loop runs when the mode flies. On the ground
the loop is idle: DISARMED stops the rotors, IDLE (armed) spins them at idle, and the controller is
reset before each take-off so no integrator carries over from the last flight.

Parameters (:class:`~fcu.core.parameters.ParameterTable`) reach the core through
:meth:`Autopilot.apply_parameters`: gains in flight (the same controller, new gains), the controller
itself on the ground (the table refuses that in the air), mission and landing settings.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

from fcu.core.controllers import make_controller
from fcu.core.geofence import Breach, FenceArea, FenceBreached, Geofence, nearest_point
from fcu.core.land_detector import LandDetectorState, detect_landed
from fcu.core.loop import ControlLoop, Reference
from fcu.core.mission import Mission, PathSettings
from fcu.core.mixer import Mixer
from fcu.core.modes import (
    CommandResult,
    Conditions,
    GeofenceAction,
    LinkLossAction,
    Mode,
    ModeChanged,
    Reply,
    Request,
    SupervisorSettings,
    SupervisorState,
    initial_state,
    next_state,
)
from fcu.core.navigator import Navigator, NavigatorEvent
from fcu.core.parameters import GEOFENCE_ACTION_VALUES, GEOFENCE_ACTIONS, LINK_LOSS_ACTIONS, ParameterTable
from fcu.core.trajectory import TimeAllocation
from quadrotor.params import VehicleParams
from quadrotor.rates import LoopRates
from quadrotor.state import VehicleState

IDLE_SPEED_FRACTION = 0.1  # armed on the ground: rotors at this fraction of their top speed (PX4 spins idle)


class TickResult(NamedTuple):
    rotor_speed_rad_s: tuple[float, float, float, float]
    safe_output: bool  # the guard's safe output replaced the law's (non-finite value in the loop)
    replies: tuple[Reply, ...]  # one per request, in order
    events: tuple[ModeChanged | NavigatorEvent | FenceBreached, ...]


class Autopilot:
    def __init__(self, vehicle: VehicleParams, params: ParameterTable, rates: LoopRates = LoopRates(),
                 allocation: TimeAllocation = TimeAllocation.SNAP_OPTIMAL) -> None:
        self.vehicle = vehicle
        self.params = params
        self.rates = rates
        self.allocation = allocation
        self.supervisor: SupervisorState = initial_state()
        self.land_detector = LandDetectorState()
        self.navigator = Navigator()
        self.loop = ControlLoop(make_controller(params.controller_name, vehicle, params.gains_for()), Mixer(vehicle),
                                rates)
        self.supervisor_settings = SupervisorSettings()
        self.scripted = False
        self.gcs_link_lost = False  # set by the MAVLink edge (COM_DL_LOSS_T on vehicle and wall time)
        self.geofence = Geofence()  # the uploaded areas (set_geofence_areas) and GF_MAX_HOR/VER_DIST
        self.rally_points_m: tuple[tuple[float, float], ...] = ()  # (east, north) [m] (set_rally_points)
        self._rtl_type = 0
        self._fence_breach: Breach | None = None
        self._ticks = 0
        self._home_set = False
        self._loop_running = False
        self._stopped = (0.0, 0.0, 0.0, 0.0)
        idle = max(vehicle.rotor_speed_min_rad_s, IDLE_SPEED_FRACTION * vehicle.rotor_speed_max_rad_s)
        self._idle = (idle, idle, idle, idle)
        self.apply_parameters()

    # ---- inputs besides the state ----------------------------------------------------------------

    def apply_parameters(self) -> None:
        """Take the parameter table's current values (after a PARAM_SET or a load)."""
        p = self.params
        delay = p.get("COM_DISARM_LAND")
        self.supervisor_settings = dataclasses.replace(
            self.supervisor_settings, takeoff_alt_m=p.get("MIS_TAKEOFF_ALT"), acceptance_radius_m=p.get("NAV_ACC_RAD"),
            disarm_land_delay_s=delay if delay > 0.0 else None,
            link_loss_action=LinkLossAction(LINK_LOSS_ACTIONS[int(p.get("NAV_DLL_ACT"))]),
            rtl_return_alt_m=p.get("RTL_RETURN_ALT"), rtl_descend_alt_m=p.get("RTL_DESCEND_ALT"),
            rtl_land_delay_s=p.get("RTL_LAND_DELAY"),
            geofence_action=GeofenceAction(GEOFENCE_ACTIONS[GEOFENCE_ACTION_VALUES.index(int(p.get("GF_ACTION")))]))
        self.geofence = dataclasses.replace(self.geofence, max_horizontal_distance_m=p.get("GF_MAX_HOR_DIST"),
                                            max_vertical_distance_m=p.get("GF_MAX_VER_DIST"))
        self._rtl_type = int(p.get("RTL_TYPE"))
        path = PathSettings(cruise_m_s=p.get("MPC_XY_CRUISE"), total_duration_s=p.get("MIS_DURATION"),
                            acceptance_radius_m=p.get("NAV_ACC_RAD"), allocation=self.allocation)
        self.navigator.settings = dataclasses.replace(self.navigator.settings, path=path)
        name = p.controller_name
        if name != self.loop.controller.name:
            self.loop = ControlLoop(make_controller(name, self.vehicle, p.gains_for()), Mixer(self.vehicle), self.rates)
            self._loop_running = False
        else:
            self.loop.controller.gains = p.gains_for()

    def set_mission(self, mission: Mission) -> None:
        self.navigator.set_mission(mission)

    def set_current(self, seq: int) -> None:
        self.navigator.set_current(seq)

    def set_geofence_areas(self, areas: tuple[FenceArea, ...]) -> None:
        """The uploaded fence (empty: cleared); checked from the next position tick."""
        self.geofence = dataclasses.replace(self.geofence, areas=tuple(areas))

    def set_rally_points(self, points_m: tuple[tuple[float, float], ...]) -> None:
        """The uploaded rally points (east, north) [m, ENU] (empty: cleared): return destinations."""
        self.rally_points_m = tuple(points_m)

    def rtl_destination_m(self, position_m) -> tuple[float, float, float] | None:
        """Where a return goes from ``position_m`` (RTL_TYPE): None = home. 0: the nearest of home and the
        rally points; 1 and 5: the nearest rally point (home when there is none)."""
        home = tuple(self.supervisor.home_m)
        rally = tuple((e, n, home[2]) for e, n in self.rally_points_m)
        if not rally:
            return None
        nearest = nearest_point(tuple(position_m), rally if self._rtl_type in (1, 5) else (home, *rally))
        return None if nearest == home else nearest

    def fly_scripted(self, reference: Reference) -> None:
        """Fly ``reference`` from vehicle time 0 at once, outside the modes and commands (benchmarks and the
        bit-for-bit comparison with the in-process runner)."""
        self.scripted = True
        self.supervisor = SupervisorState(mode=Mode.MISSION, armed=True, landed=False, mission_available=True,
                                          last_reason="Scripted flight")
        self.navigator.fly_reference(reference, 0.0)
        self._loop_running = True

    def vehicle_restarted(self) -> None:
        """The vehicle process started again (its time went back): it is on the ground at its start, so the
        autopilot is too: disarmed, landed, loop reset. Mission and parameters stay."""
        self.supervisor = initial_state()
        self.land_detector = LandDetectorState()
        self._home_set = False
        self.navigator.restart()
        self.loop.reset()
        self._ticks = 0
        self._loop_running = self.scripted
        if self.scripted:
            self.fly_scripted(self.navigator.scripted_reference)

    def safe_command(self) -> tuple[float, float, float, float]:
        """The rotor speeds of the guard's safe wrench (equal rotors, a little under hover): what the node
        sends if a tick itself fails, so the vehicle descends slowly rather than falls."""
        return tuple(self.loop.mixer.mix(self.loop.controller.safe_wrench()).speed_rad_s)

    @property
    def on_ground(self) -> bool:
        return self.land_detector.landed

    @property
    def thrust_fraction_of_hover(self) -> float:
        wrench = self.loop.wrench
        if not self._loop_running or wrench is None:
            return 0.0
        return float(wrench.thrust_n) / self.vehicle.weight_n

    # ---- the tick --------------------------------------------------------------------------------

    def tick(self, state: VehicleState, now_s: float, *, contact: bool, state_valid: bool,
             requests: Sequence[Request] = ()) -> TickResult:
        """One attitude-rate tick at vehicle time ``now_s`` [s]; ``contact``: the vehicle reports ground
        contact; ``state_valid``: the state is fresh and finite."""
        replies: tuple[Reply, ...] = ()
        events: tuple = ()
        if self.scripted:
            replies = self._scripted_replies(requests)
        elif requests or self._ticks % self.rates.attitude_ticks_per_position == 0:
            replies, events = self._supervise(state, now_s, contact, state_valid, requests)
        self._ticks += 1
        mode = self.supervisor.mode
        if mode is Mode.DISARMED or mode is Mode.IDLE:
            self._loop_running = False
            return TickResult(self._stopped if mode is Mode.DISARMED else self._idle, False, replies, events)
        if not self._loop_running:  # take-off: start the loop afresh
            self.loop.reset()
            self._loop_running = True
        command = self.loop.tick(state, self.navigator, now_s)
        return TickResult(command.speed_rad_s, not bool(self.loop.wrench.valid), replies, events)

    def tick_without_state(self, last_state: VehicleState, now_s: float, requests: Sequence[Request] = ()) -> TickResult:
        """No fresh vehicle state: the supervisor alone (failsafe, replies); nothing to command the rotors with."""
        if self.scripted:
            return TickResult(self._stopped, True, self._scripted_replies(requests), ())
        replies, events = self._supervise(last_state, now_s, self.land_detector.landed, False, requests)
        return TickResult(self._stopped, True, replies, events)

    @staticmethod
    def _scripted_replies(requests: Sequence[Request]) -> tuple[Reply, ...]:
        return tuple(Reply(r, CommandResult.TEMPORARILY_REJECTED, "Scripted flight: commands are off")
                     for r in requests)

    def _supervise(self, state: VehicleState, now_s: float, contact: bool, state_valid: bool,
                   requests: Sequence[Request]) -> tuple[tuple[Reply, ...], tuple]:
        self.land_detector = detect_landed(self.land_detector, now_s, on_ground=contact,
                                           velocity_mps=state.velocity_m_s,
                                           thrust_fraction_of_hover=self.thrust_fraction_of_hover)
        nav = self.navigator
        fence_events = self._check_fence(state, state_valid)
        cond = Conditions(position_m=tuple(state.position_m), velocity_mps=tuple(state.velocity_m_s),
                          on_ground=self.land_detector.landed, state_valid=state_valid,
                          mission_count=len(nav.mission.legs), mission_finished=nav.mission_finished,
                          mission_end=nav.mission_end(self.supervisor.home_m), gcs_link_lost=self.gcs_link_lost,
                          fence_breach=self._fence_breach, rtl_destination_m=self.rtl_destination_m(state.position_m))
        if not self._home_set and state_valid and self.land_detector.landed:
            # PX4 sets home where the vehicle is once its position is valid; arming sets it again.
            self.supervisor = dataclasses.replace(self.supervisor, home_m=tuple(state.position_m))
            self._home_set = True
        step = next_state(self.supervisor, cond, now_s, requests, self.supervisor_settings)
        self.supervisor = step.state
        if not state_valid:  # plan nothing from a meaningless position; re-planned when it is valid again
            return step.replies, fence_events + step.events
        return step.replies, fence_events + step.events + nav.update(self.supervisor, state, now_s)

    def _check_fence(self, state: VehicleState, state_valid: bool) -> tuple[FenceBreached, ...]:
        """The geofence at this position tick: the breach (in the air, with a valid state; PX4's breach
        check), and an event when one begins and GF_ACTION is not none."""
        breach = None
        airborne = self.supervisor.armed and not self.land_detector.landed
        if state_valid and airborne and self.geofence.enabled:
            breach = self.geofence.breach(tuple(state.position_m), self.supervisor.home_m)
        began = breach is not None and self._fence_breach is None
        self._fence_breach = breach
        action = self.supervisor_settings.geofence_action
        if began and action is not GeofenceAction.NONE:
            return (FenceBreached(breach, action.value),)
        return ()
