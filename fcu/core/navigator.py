"""The navigator: the reference the control loop tracks in each flight mode (PX4's navigator).

Pure and clock-free. The supervisor (:mod:`fcu.core.modes`) decides the mode; the navigator turns
the mode and its target into a smooth reference and follows the mission's progress::

    events = navigator.update(supervisor_state, vehicle_state, now_s)   # each position tick
    sample = navigator.sample(now_s)                                    # the loop's Reference

Each mode has an activation (PX4's ``on_activation``) that plans a new reference from where the
vehicle is, whenever the supervisor enters a mode or moves its target, and an active step
(``on_active``): only MISSION has one, which checks the acceptance radius of the item being flown
to, and says when the mission is finished and what its end asks for.

- DISARMED / IDLE: hold where the vehicle is (the autopilot does not run the loop on the ground).
- TAKEOFF: rest-to-rest climb to the supervisor's target at ``vertical_speed_m_s``.
- HOLD: the supervisor's target (where the hold began, or a GoTo's point, flown to smoothly).
- LAND and RTL's LAND phase: descend at ``land_speed_m_s`` to just below home's altitude, so the
  vehicle keeps pushing onto the ground until the land detector says landed.
- RTL's CLIMB and RETURN phases: rest-to-rest to the phase's waypoint.
- MISSION: :func:`fcu.core.mission.plan_path` from the current item, starting at the vehicle.

Planning a mission may take long (the snap-optimal time split: 14-16 ms of CPU for the paper's 8 legs, up to
0.3 s for a piece of 16 segments; gcs_tools bench-planning), too long for a real-time tick. So the navigator asks for the plan
as a value (:class:`~fcu.core.mission.PlanRequest`) and, with ``asynchronous_planning`` on (the autopilot
process in real time: fcu/planner.py plans it in a worker process), holds at rest where the path will start
(a mission is planned from rest) until :meth:`Navigator.deliver_plan` hands the path back; it is taken up
at the next update, from that time. A request overtaken by a newer one (a mode change, a new mission or
current item, a speed change) is dropped when its plan comes back. With it off (lockstep, the in-process
runs, the tests) the plan is made in the same update, as it always was: the same flight, bit for bit.

Frames and units: ENU [m], yaw [rad] counter-clockwise from east, vehicle time [s].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

from fcu.core.loop import Reference
from fcu.core.mission import LegKind, Mission, MissionPath, PathSettings, PlanRequest
from fcu.core.modes import MissionEnd, Mode, RtlPhase, SupervisorState
from fcu.core.orbit import OrbitReference
from fcu.core.trajectory import TimeAllocation, TrajectorySample, plan_minimum_snap
from quadrotor.rotation import euler_zxy_from_rotation, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

# A single rest-to-rest minimum-snap segment peaks at 35/16 = 2.19 times its mean speed: stretch
# point-to-point segments by this so the peak stays at the speed asked for.
_PEAK_TO_MEAN = 35.0 / 16.0
_SAME_POINT_M = 0.01


@dataclass(frozen=True)
class NavigatorSettings:
    path: PathSettings = PathSettings()  # cruise speed, mission duration, climb speed, yaw rate, NAV_ACC_RAD
    land_speed_m_s: float = 0.7  # MPC_LAND_SPEED
    below_ground_m: float = 0.3  # the descent aims this far below home so it ends on the ground
    item_timeout_s: float = 10.0  # an item not reached this long after the reference passed it is missed
    ground_height_m: float = 0.3  # a mission whose last point is this low above home ends by landing
    acceleration_m_s2: float = 3.0  # MPC_ACC_HOR: the orbit's speed ramp


class MissionProgress(Enum):
    """Where the stored mission stands (MISSION_CURRENT.mission_state)."""

    NOT_STARTED = "NOT_STARTED"
    ACTIVE = "ACTIVE"
    PAUSED = "PAUSED"  # left for another mode before its end
    COMPLETE = "COMPLETE"


class ItemReached(NamedTuple):
    """MISSION_ITEM_REACHED: the vehicle came within the item's acceptance radius."""

    seq: int


class ItemMissed(NamedTuple):
    """The reference passed an item long ago and the vehicle never came within its radius."""

    seq: int
    closest_m: float


class MissionTracking(NamedTuple):
    """How well the mission's reference was tracked: position error |r - r_ref| over position ticks."""

    rms_error_m: float
    max_error_m: float
    duration_s: float


NavigatorEvent = ItemReached | ItemMissed | MissionTracking


class _Rest:
    """A reference at rest at one point."""

    def __init__(self, position_m: Vec3, yaw_rad: float) -> None:
        zero = Vec3(0.0, 0.0, 0.0)
        self.position_m = Vec3(*position_m)
        self._sample = TrajectorySample(self.position_m, zero, zero, zero, zero, float(yaw_rad), 0.0, 0.0)
        self.duration_s = 0.0

    def sample(self, t_s: float) -> TrajectorySample:
        return self._sample

    def position_at(self, t_s: float) -> Vec3:
        return self.position_m


class _Descent:
    """Straight down at ``speed_m_s`` after a smooth ramp of ``ramp_s`` (velocity 3 tau^2 - 2 tau^3), to
    ``goal_z_m`` and then at rest: a landing reaches the ground at the land speed, as PX4's does."""

    def __init__(self, start_m: Vec3, yaw_rad: float, goal_z_m: float, speed_m_s: float, ramp_s: float = 1.0) -> None:
        self.x, self.y, self.z0 = start_m
        self.yaw = float(yaw_rad)
        self.v, self.ramp = speed_m_s, ramp_s
        drop = max(self.z0 - goal_z_m, 0.0)
        ramp_drop = 0.5 * speed_m_s * ramp_s
        self.duration_s = ramp_s + max(drop - ramp_drop, 0.0) / speed_m_s
        self.goal_z = self.z0 - drop if drop > ramp_drop else self.z0 - ramp_drop

    def sample(self, t_s: float) -> TrajectorySample:
        zero = Vec3(0.0, 0.0, 0.0)
        v, ramp = self.v, self.ramp
        if t_s <= 0.0:
            z, vz, az, jz = self.z0, 0.0, 0.0, 0.0
        elif t_s < ramp:
            tau = t_s / ramp
            z = self.z0 - v * ramp * (tau**3 - 0.5 * tau**4)
            vz = -v * (3 * tau**2 - 2 * tau**3)
            az = -v * (6 * tau - 6 * tau**2) / ramp
            jz = -v * (6 - 12 * tau) / ramp**2
        elif t_s < self.duration_s:
            z, vz, az, jz = self.z0 - v * (0.5 * ramp + t_s - ramp), -v, 0.0, 0.0
        else:
            z, vz, az, jz = self.goal_z, 0.0, 0.0, 0.0
        return TrajectorySample(Vec3(self.x, self.y, z), Vec3(0.0, 0.0, vz), Vec3(0.0, 0.0, az), Vec3(0.0, 0.0, jz),
                                zero, self.yaw, 0.0, 0.0)

    def position_at(self, t_s: float) -> Vec3:
        return self.sample(t_s).position


def point_to_point(start_m: Vec3, start_yaw_rad: float, goal_m: Vec3, goal_yaw_rad: float,
                   horizontal_m_s: float, vertical_m_s: float, yaw_rate_rad_s: float):
    """A rest-to-rest reference from ``start_m`` to ``goal_m`` whose peak speeds stay at the given ones."""
    horizontal = math.hypot(goal_m[0] - start_m[0], goal_m[1] - start_m[1])
    vertical = abs(goal_m[2] - start_m[2])
    turn = abs(goal_yaw_rad - start_yaw_rad)
    if horizontal < _SAME_POINT_M and vertical < _SAME_POINT_M and turn < 1e-3:
        return _Rest(goal_m, goal_yaw_rad)
    duration = _PEAK_TO_MEAN * max(horizontal / horizontal_m_s, vertical / vertical_m_s, turn / yaw_rate_rad_s)
    return plan_minimum_snap([start_m, goal_m], [start_yaw_rad, goal_yaw_rad], max(duration, 1.0),
                             TimeAllocation.EQUAL)


def heading_rad(state: VehicleState) -> float:
    """The vehicle's yaw psi (Z-X-Y, Eq. 2) [rad]."""
    return euler_zxy_from_rotation(rotation_from_quat(state.attitude)).yaw


def _near(angle_rad: float, reference_rad: float) -> float:
    """``angle_rad`` shifted by whole turns to lie within pi of ``reference_rad`` (a continuous yaw)."""
    return angle_rad + 2.0 * math.pi * round((reference_rad - angle_rad) / (2.0 * math.pi))


def _distance(a: Vec3, b: Vec3) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def with_cruise_speed(legs: list, cruise_m_s: float) -> list:
    """``legs`` with the first ones' speed replaced by ``cruise_m_s`` up to the first leg a later
    DO_CHANGE_SPEED item gave another speed."""
    first = legs[0].cruise_m_s
    out, changed = [], False
    for leg in legs:
        changed = changed or leg.cruise_m_s != first
        out.append(leg if changed else dataclasses.replace(leg, cruise_m_s=cruise_m_s))
    return out


@dataclass
class _MissionRun:
    """The mission being flown: its path (started at ``start_s``) and the next pass to reach."""

    path: object
    start_s: float
    next_pass: int = 0
    finished: bool = False
    closest_m: float = math.inf
    error_sq_sum: float = 0.0
    error_max_m: float = 0.0
    samples: int = 0
    reported: bool = False
    pending_events: list = field(default_factory=list)  # commands before the first leg, reported at the first update
    passes: tuple = field(default_factory=tuple)


@dataclass
class _PlanWait:
    """A mission path asked for and not delivered yet: the request, and the progress to go back to if it fails."""

    request: PlanRequest
    progress_before: MissionProgress
    delivered: MissionPath | None = None


class Navigator:
    """The loop's :class:`~fcu.core.loop.Reference`, planned per mode; mission progress."""

    def __init__(self, settings: NavigatorSettings = NavigatorSettings()) -> None:
        self.settings = settings
        self.mission = Mission()
        self.current_seq = 0  # the mission item flown to (MISSION_CURRENT)
        self._source: Reference = _Rest((0.0, 0.0, 0.0), 0.0)
        self._t0_s = 0.0
        self._activation: tuple | None = None
        self._run: _MissionRun | None = None
        self._yaw_ref_rad = 0.0  # the last reference yaw, to keep yaw continuous across plans
        self.progress = MissionProgress.NOT_STARTED
        self.scripted_reference: Reference | None = None
        self.cruise_override_m_s: float | None = None  # DO_CHANGE_SPEED in flight (PX4's navigator cruising speed)
        # Missions planned outside the update (the autopilot process in real time): asked for, delivered later.
        self.asynchronous_planning = False
        self._plan_wait: _PlanWait | None = None
        self._plan_serial = 0

    # ---- the Reference protocol ----------------------------------------------------------------

    def sample(self, t_s: float) -> TrajectorySample:
        sample = self._source.sample(t_s - self._t0_s)
        self._yaw_ref_rad = sample.yaw_rad
        return sample

    def position_at(self, t_s: float) -> Vec3:
        return self._source.position_at(t_s - self._t0_s)

    # ---- mission -------------------------------------------------------------------------------

    def set_mission(self, mission: Mission) -> None:
        """A new mission is stored: fly it from its first item (re-planned at the next update if flying one)."""
        self.mission = mission
        self.current_seq = 0
        self.progress = MissionProgress.NOT_STARTED
        self._activation = None if self._run is not None or self._plan_wait is not None else self._activation

    def set_current(self, seq: int) -> None:
        """The ground station chose the item to fly to next (re-planned at the next update if flying)."""
        self.current_seq = seq
        if self._run is not None or self._plan_wait is not None:
            self._activation = None

    def set_cruise_speed(self, speed_m_s: float | None) -> None:
        """DO_CHANGE_SPEED as a command: the horizontal speed [m/s] of the leg being flown and of the following
        ones until the mission changes it (None: back to MPC_XY_CRUISE), as PX4's navigator sets its cruising
        speed; the leg is re-planned from where the vehicle is at the next update. The orbit keeps its own
        velocity (PX4's orbit task has no cruise speed to override)."""
        self.cruise_override_m_s = speed_m_s
        if self._activation is not None and self._activation[0] in (Mode.MISSION, Mode.HOLD, Mode.RTL):
            self._activation = None

    def _cruise_m_s(self) -> float:
        override = self.cruise_override_m_s
        return self.settings.path.cruise_m_s if override is None else override

    @property
    def planned_reference(self) -> tuple[Reference, float]:
        """The reference being flown and the vehicle time it started at [s]: read-only, for logs (a
        mission's is a :class:`~fcu.core.mission.MissionPath` with its ``passes``)."""
        return self._source, self._t0_s

    @property
    def pending_plan(self) -> PlanRequest | None:
        """The mission path asked for and not delivered yet (asynchronous planning), or None."""
        wait = self._plan_wait
        return wait.request if wait is not None and wait.delivered is None else None

    def deliver_plan(self, request: PlanRequest, path: MissionPath) -> bool:
        """The path planned for ``request``: taken up at the next update (from that time). False when the
        request was overtaken by a newer one (or the mission left): the plan is dropped."""
        wait = self._plan_wait
        if wait is None or wait.request.serial != request.serial:
            return False
        wait.delivered = path
        return True

    def plan_failed(self, request: PlanRequest) -> bool:
        """Planning ``request`` raised (ValueError, said by the planner): the vehicle keeps holding where the
        path would have started, the progress is what it was before. False when the request was stale."""
        wait = self._plan_wait
        if wait is None or wait.request.serial != request.serial:
            return False
        self._plan_wait = None
        self.progress = wait.progress_before
        return True

    @property
    def mission_finished(self) -> bool:
        return self._run is not None and self._run.finished

    def fly_reference(self, reference: Reference, start_s: float = 0.0) -> None:
        """Fly a given reference from vehicle time ``start_s``, outside the modes (scripted flights)."""
        self._source, self._t0_s, self._run = reference, start_s, None
        self.scripted_reference = reference
        self._activation = ("scripted",)

    def restart(self) -> None:
        """Forget the flight (the vehicle restarted); the mission stays, flown from its start next time."""
        self._run = None
        self._plan_wait = None
        self.progress = MissionProgress.NOT_STARTED
        self._activation = None
        self.current_seq = 0
        self._source = _Rest((0.0, 0.0, 0.0), 0.0)

    # ---- per position tick ---------------------------------------------------------------------

    def update(self, sup: SupervisorState, state: VehicleState, now_s: float) -> tuple[NavigatorEvent, ...]:
        """Plan a new reference if the supervisor's mode or target changed; follow the mission."""
        if self._activation == ("scripted",):
            return ()
        if sup.mode is Mode.DISARMED:
            self.cruise_override_m_s = None  # a speed asked for lasts the flight
        key = (sup.mode, sup.entered_s, sup.target_position_m, sup.target_yaw_rad, sup.rtl_phase, sup.takeoff_z_m,
               sup.orbit)
        events: tuple[NavigatorEvent, ...] = ()
        if key != self._activation:
            if self._run is not None and sup.mode is not Mode.MISSION:
                events = self._mission_tracking(now_s)
                if not self._run.finished:
                    self.progress = MissionProgress.PAUSED
                self._run = None
            overtaken = self._plan_wait
            if overtaken is not None:  # its plan is dropped when it comes
                self._plan_wait = None
                if sup.mode is not Mode.MISSION:
                    self.progress = MissionProgress.PAUSED
            self._activation = key
            self._activate(sup, state, now_s)
            if overtaken is not None and self._plan_wait is not None:  # a failure goes back to before the first
                self._plan_wait.progress_before = overtaken.progress_before
        wait = self._plan_wait
        if wait is not None:
            if wait.delivered is not None:
                self._plan_wait = None
                self._fly_mission(wait.request, wait.delivered, now_s)
            elif not self.asynchronous_planning:  # switched to planning in the update (lockstep) while waiting
                self._plan_wait = None
                self._fly_mission(wait.request, wait.request.plan(), now_s)
        if self._run is not None and not self._run.finished:
            events += self._follow_mission(state, now_s)
        return events

    def _activate(self, sup: SupervisorState, state: VehicleState, now_s: float) -> None:
        position = Vec3(*state.position_m)
        yaw = _near(heading_rad(state), self._yaw_ref_rad)
        s, p = self.settings, self.settings.path
        self._t0_s = now_s
        mode = sup.mode
        if mode is Mode.MISSION:
            self._start_mission(sup, position, yaw, now_s)
            return
        if mode is Mode.LAND or (mode is Mode.RTL and sup.rtl_phase is RtlPhase.LAND):
            x, y, _ = sup.target_position_m if sup.target_position_m is not None else position
            self._source = _Descent(Vec3(x, y, position[2]), yaw, sup.home_m[2] - s.below_ground_m, s.land_speed_m_s)
            return
        if mode is Mode.ORBIT and sup.orbit is not None:
            self._source = OrbitReference(sup.orbit, position, yaw, cruise_m_s=p.cruise_m_s,
                                          vertical_speed_m_s=p.vertical_speed_m_s, yaw_rate_rad_s=p.yaw_rate_rad_s,
                                          acceleration_m_s2=s.acceleration_m_s2)
            return
        target = sup.target_position_m
        if target is None or mode in (Mode.DISARMED, Mode.IDLE):
            self._source = _Rest(position, yaw)
            return
        goal_yaw = yaw if sup.target_yaw_rad is None else _near(sup.target_yaw_rad, yaw)
        self._source = point_to_point(position, yaw, Vec3(*target), goal_yaw, self._cruise_m_s(),
                                      p.vertical_speed_m_s, p.yaw_rate_rad_s)

    def _start_mission(self, sup: SupervisorState, position: Vec3, yaw: float, now_s: float) -> None:
        legs = [leg for leg in self.mission.legs if leg.seq >= self.current_seq]
        if not legs:  # finished before (or set past the end): fly it again from the start
            legs = list(self.mission.legs)
        if not legs:
            self._source = _Rest(position, yaw)
            self._run = _MissionRun(_Rest(position, yaw), now_s, finished=True)
            return
        settings = self.settings.path
        if legs[0].seq != self.mission.legs[0].seq:  # resumed: the mission's duration was for all of it
            settings = PathSettings(**{**settings.__dict__, "total_duration_s": 0.0})
        if self.cruise_override_m_s is not None:  # timed by the speed asked for, until an item changes it
            settings = PathSettings(**{**settings.__dict__, "total_duration_s": 0.0})
            legs = with_cruise_speed(legs, self.cruise_override_m_s)
        self._plan_serial += 1
        request = PlanRequest(self._plan_serial, tuple(legs), position, yaw, sup.home_m, settings)
        if not self.asynchronous_planning:
            self._fly_mission(request, request.plan(), now_s)
            return
        # Hold at rest where the path starts until it is delivered; the mission is under way meanwhile.
        self._plan_wait = _PlanWait(request, self.progress)
        self._source = _Rest(position, yaw)
        self.current_seq = legs[0].seq  # the path's first pass (every path passes its first leg)
        self.progress = MissionProgress.ACTIVE

    def _fly_mission(self, request: PlanRequest, path: MissionPath, now_s: float) -> None:
        """Fly the mission path planned for ``request`` from ``now_s``."""
        self._source = path
        self._t0_s = now_s
        self._run = _MissionRun(path, now_s, passes=tuple(path.passes))
        self.current_seq = path.passes[0].seq
        self.progress = MissionProgress.ACTIVE
        first = request.legs[0].seq
        before = [leg.seq for leg in self.mission.legs if leg.seq < first]
        self._run.pending_events = [ItemReached(s) for s in range((max(before) + 1) if before else 0, first)]

    def _follow_mission(self, state: VehicleState, now_s: float) -> tuple[NavigatorEvent, ...]:
        run = self._run
        t = now_s - run.start_s
        position = state.position_m
        events: list[NavigatorEvent] = run.pending_events
        run.pending_events = []
        error = _distance(position, run.path.position_at(t))
        run.error_sq_sum += error * error
        run.error_max_m = max(run.error_max_m, error)
        run.samples += 1
        if run.next_pass < len(run.passes):
            target = run.passes[run.next_pass]
            distance = _distance(position, target.position_m)
            run.closest_m = min(run.closest_m, distance)
            if distance <= target.acceptance_radius_m:
                events.append(ItemReached(target.seq))
                events.extend(self._commands_after(target.seq))
                self._advance(run)
            elif t > target.time_s + self.settings.item_timeout_s:
                events.append(ItemMissed(target.seq, run.closest_m))
                events.extend(self._commands_after(target.seq))
                self._advance(run)
        # NAV_LOITER_UNLIM ends the path but not the mission: it loiters there in MISSION, as PX4 does
        if run.next_pass >= len(run.passes) and t >= run.path.duration_s and run.path.end_kind is not LegKind.LOITER:
            run.finished = True
            self.progress = MissionProgress.COMPLETE
            events.extend(self._mission_tracking(now_s))
        return tuple(events)

    def _commands_after(self, seq: int) -> list[ItemReached]:
        """The items after navigation item ``seq`` up to the next one are commands (DO_CHANGE_SPEED): they take
        effect from here (the path already flies them), so they count as reached here, in order."""
        later = [leg.seq for leg in self.mission.legs if leg.seq > seq]
        end = min(later) if later else self.mission.item_count
        return [ItemReached(s) for s in range(seq + 1, end)]

    def _advance(self, run: _MissionRun) -> None:
        run.next_pass += 1
        run.closest_m = math.inf
        if run.next_pass < len(run.passes):
            self.current_seq = run.passes[run.next_pass].seq

    def _mission_tracking(self, now_s: float) -> tuple[MissionTracking, ...]:
        run = self._run
        if run is None or run.samples == 0 or run.reported:
            return ()
        run.reported = True
        return (MissionTracking(math.sqrt(run.error_sq_sum / run.samples), run.error_max_m, now_s - run.start_s),)

    def mission_end(self, home_m: Vec3) -> MissionEnd:
        """What the finished mission asks for: its last item's LAND or RTL; a landing when it ended on
        the ground (the paper's mission ends at r9 = r1 on the ground); else HOLD (PX4 loiters)."""
        run = self._run
        if run is None or not run.passes:
            return MissionEnd.HOLD
        if run.path.end_kind is LegKind.LAND:
            return MissionEnd.LAND
        if run.path.end_kind is LegKind.RETURN:
            return MissionEnd.RTL
        if run.path.end_position_m[2] <= home_m[2] + self.settings.ground_height_m:
            return MissionEnd.LAND
        return MissionEnd.HOLD
