"""The autopilot's tick as a typed contract: one :class:`TickInput` in, one :class:`TickOutput` out.

Pure values, built from what the tick computed anyway (no copies: the snapshot shares the
state, the reference sample, the attitude target and the wrench the loop made). Whoever reads
the autopilot (the MAVLink edge, the Rerun recorder, tests) reads :class:`Telemetry` and
:class:`FlightStatus`, never the supervisor, navigator or loop behind them::

    out = autopilot.tick(TickInput(state, now_s, contact, state_valid, requests, gcs_link_lost))
    out.rotor_speed_rad_s, out.replies, out.events, out.telemetry

:func:`flight_sample` turns the loop's values into one row of the flight sample schema
(:mod:`quadrotor.flight_sample`), for the recorder and the in-process studies alike.

Frames and units: ENU/FLU, SI, vehicle time [s].
"""

from __future__ import annotations

import math
from typing import NamedTuple

from fcu.core.arming_checks import HEALTHY_VEHICLE, ArmingFailure, VehicleHealth
from fcu.core.controllers.base import AttitudeTarget, SlidingDiagnostics, Wrench
from fcu.core.follow_target import FollowTargetEvent
from fcu.core.geofence import FenceBreached
from fcu.core.loop import Reference
from fcu.core.mixer import RotorCommand
from fcu.core.modes import LandedState, Mode, ModeChanged, Reply, Request
from fcu.core.navigator import MissionProgress, NavigatorEvent
from fcu.core.trajectory import TrajectorySample
from quadrotor.flight_sample import NAN3, NAN4, FlightSample
from quadrotor.rotation import euler_zxy_from_rotation, rotation_from_quat
from quadrotor.state import VehicleState

Vec3 = tuple[float, float, float]
# the loop does not run: rotors stopped (DISARMED, TERMINATION) or at idle (IDLE)
GROUND_MODES = (Mode.DISARMED, Mode.IDLE, Mode.TERMINATION)


class TickInput(NamedTuple):
    """What one tick is given."""

    state: VehicleState  # the latest vehicle state (without fresh state: the last one received)
    now_s: float  # vehicle time [s]
    contact: bool = False  # the vehicle reports ground contact
    state_valid: bool = True  # the state is fresh and finite
    requests: tuple[Request, ...] = ()  # supervisor requests since the last tick, answered in order
    gcs_link_lost: bool = False  # no ground-station HEARTBEAT for COM_DL_LOSS_T (the edge decides)
    health: VehicleHealth = HEALTHY_VEHICLE  # battery level, injected sensor failures (for the pre-arm checks)


class PlannedReference(NamedTuple):
    """The reference being flown and the vehicle time it started at: read-only (its ``sample`` is pure)."""

    source: Reference  # a mission's is a fcu.core.mission.MissionPath, with its ``passes``
    start_s: float

    def sample(self, t_s: float) -> TrajectorySample:
        """The reference at vehicle time ``t_s`` [s]."""
        return self.source.sample(t_s - self.start_s)


class FlightStatus(NamedTuple):
    """What changes at the position rate (supervisor, navigator) or on a command: mode, home, mission."""

    mode: Mode
    armed: bool
    landed_state: LandedState
    failsafe: bool  # a failsafe is acting in the air (system status CRITICAL)
    home_m: Vec3
    target_position_m: Vec3 | None  # the supervisor's target (takeoff, hold, GoTo, RTL phase), ENU [m]
    mission_seq: int  # the mission item flown to (the navigator's)
    mission_progress: MissionProgress
    plan: PlannedReference
    controller: str  # pid, geometric, smc, hybrid
    selected_mode: Mode | None = None  # OFFBOARD or a stick mode chosen while disarmed (HEARTBEAT announces it)
    # The pre-arm checks failing now (fcu.core.arming_checks; empty: armable): SYS_STATUS's pre-arm bit.
    arming_failures: tuple[ArmingFailure, ...] = ()

    @property
    def flying(self) -> bool:
        return self.mode not in GROUND_MODES


class Telemetry(NamedTuple):
    """The autopilot at one tick, as telemetry and logs see it. The loop's values are those of its last
    update (the reference and attitude target of the last position tick); None on the ground."""

    time_s: float  # vehicle time [s]
    state: VehicleState
    state_valid: bool
    status: FlightStatus
    reference: TrajectorySample | None  # the position loop's last reference sample
    attitude_target: AttitudeTarget | None  # its output: thrust vector, desired attitude and rates
    wrench: Wrench | None  # the attitude loop's u1 and U2
    sliding: SlidingDiagnostics | None  # S and phi (SMC and hybrid only)
    command: RotorCommand | None  # the mixer's output (sent, requested, saturated)
    rotor_speed_rad_s: tuple[float, float, float, float]  # what goes to the vehicle
    safe_output: bool  # the guard's safe output replaced the law's


class TickOutput(NamedTuple):
    rotor_speed_rad_s: tuple[float, float, float, float]
    safe_output: bool  # the guard's safe output replaced the law's (non-finite value in the loop)
    replies: tuple[Reply, ...]  # one per request, in order
    events: tuple[ModeChanged | NavigatorEvent | FenceBreached | FollowTargetEvent, ...]
    telemetry: Telemetry


def ground_telemetry(status: FlightStatus, time_s: float, state: VehicleState, state_valid: bool,
                     rotor_speed_rad_s: tuple[float, float, float, float], safe_output: bool = False) -> Telemetry:
    """The snapshot when the loop does not run (on the ground, or without vehicle state)."""
    return Telemetry(time_s, state, state_valid, status, None, None, None, None, None, rotor_speed_rad_s, safe_output)


def flight_sample(t_s: float, state: VehicleState, *, position_des_m=NAN3, velocity_des_m_s=NAN3,
                  target: AttitudeTarget | None = None, wrench: Wrench | None = None,
                  sliding: SlidingDiagnostics | None = None, command: RotorCommand | None = None,
                  rotor_speed_rad_s=None, mission_seq: float = math.nan, disturbance_m_s2=NAN3) -> FlightSample:
    """One row of the flight sample schema from the loop's values; NaN where a value is absent.
    ``rotor_speed_rad_s`` (what was sent) defaults to the command's."""
    euler = euler_zxy_from_rotation(rotation_from_quat(state.attitude))
    sent = rotor_speed_rad_s if rotor_speed_rad_s is not None else (command.speed_rad_s if command else NAN4)
    return FlightSample._make((
        t_s, mission_seq, *state.position_m, *state.velocity_m_s, *state.attitude,
        *position_des_m, *velocity_des_m_s,
        *euler, *(target.euler_zxy if target is not None else NAN3),
        *state.body_rate_rad_s, *(target.body_rate_rad_s if target is not None else NAN3),
        *sent, *(command.requested_rad_s if command is not None else NAN4),
        float(bool(command.saturated)) if command is not None else math.nan,
        float(wrench.thrust_n) if wrench is not None else math.nan, *(wrench.torque_nm if wrench is not None else NAN3),
        *(sliding.position_surface if sliding is not None else NAN3),
        *(sliding.position_layer if sliding is not None else NAN3),
        *(sliding.attitude_surface if sliding is not None else NAN3),
        *(sliding.attitude_layer if sliding is not None else NAN3),
        *disturbance_m_s2,
    ))  # fmt: skip


def sample_of(telemetry: Telemetry, disturbance_m_s2=NAN3) -> FlightSample:
    """The snapshot as a row of the flight sample schema (the Rerun recorder's)."""
    ref = telemetry.reference
    return flight_sample(
        telemetry.time_s, telemetry.state,
        position_des_m=ref.position if ref is not None else NAN3, velocity_des_m_s=ref.velocity if ref is not None else NAN3,
        target=telemetry.attitude_target, wrench=telemetry.wrench, sliding=telemetry.sliding, command=telemetry.command,
        rotor_speed_rad_s=telemetry.rotor_speed_rad_s, mission_seq=float(telemetry.status.mission_seq),
        disturbance_m_s2=disturbance_m_s2)
