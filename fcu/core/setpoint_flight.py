"""Flying OFFBOARD and the stick modes: the latest setpoint or sticks turned into the loops' input each tick.

Pure and clock-free (vehicle time passed in). The glue between the supervisor's mode and part 1's pieces:

- OFFBOARD, a trajectory setpoint: the :class:`~fcu.core.setpoint_shaper.SetpointShaper` is the position
  loop's reference, reset at entry from the vehicle's state (and the acceleration of the reference flown
  before, so the feed-forward has no step); each setpoint goes to it on arrival and is used from the next
  position tick (latency at most one position period).
- OFFBOARD, an attitude setpoint (attitude or body rates, thrust 0..1): the
  :class:`~fcu.core.attitude_targets.AttitudeSetpointTracker` forms the attitude loop's target at each
  position tick, flown by :meth:`~fcu.core.loop.ControlLoop.tick_attitude`. A stream may switch kind; each
  switch restarts the new kind from the vehicle's state.
- POSCTL: :func:`~fcu.core.manual.position_mode` at each position tick, its setpoint to the shaper (PX4's
  manual limits: MPC_JERK_MAX, MPC_MAN_Y_MAX).
- ALTCTL: :func:`~fcu.core.manual.altitude_mode`, its vertical setpoint through the shaper, flown by
  :func:`~fcu.core.attitude_targets.altitude_hold_target` under the stick attitude.
- STABILIZED: :func:`~fcu.core.manual.stabilized_mode` through the attitude tracker.

Inputs arrive at any time (:meth:`SetpointFlight.set_offboard`, :meth:`SetpointFlight.set_sticks`), also
before the mode is entered (PX4 needs the stream first); each answer says whether it was taken and what
was clamped. A refused input leaves the last good one in force. ``offboard_signal`` / ``manual_control``
say whether the latest is younger than COM_OF_LOSS_T / COM_RC_LOSS_T (the supervisor's conditions).
"""

from __future__ import annotations

import math

from fcu.core.attitude_targets import AttitudeSetpointTracker, altitude_hold_target
from fcu.core.controllers.base import AttitudeTarget
from fcu.core.loop import ControlLoop
from fcu.core.manual import (
    ManualHold,
    ManualSettings,
    Sticks,
    altitude_mode,
    position_mode,
    stabilized_mode,
    sticks_from_manual_control,
)
from fcu.core.mixer import RotorCommand
from fcu.core.modes import Mode
from fcu.core.setpoint_shaper import SetpointShaper, ShaperLimits
from fcu.core.setpoints import (
    Accepted,
    AttitudeSetpoint,
    CheckResult,
    RateLimits,
    Rejected,
    TrajectorySetpoint,
    check_attitude_setpoint,
    check_trajectory_setpoint,
)
from quadrotor.rates import LoopRates
from quadrotor.state import VehicleState

OffboardSetpoint = TrajectorySetpoint | AttitudeSetpoint


class SetpointFlight:
    """The inputs of OFFBOARD and the stick modes, and one attitude tick of each (module docstring)."""

    def __init__(self, params, rates: LoopRates = LoopRates()) -> None:
        self.rates = rates
        self.shaper = SetpointShaper(ShaperLimits.offboard(params), rates.position_dt_s)
        self.offboard: OffboardSetpoint | None = None
        self.offboard_time_s: float | None = None
        self.sticks: Sticks | None = None
        self.sticks_time_s: float | None = None
        self.rejected = 0  # inputs refused (non-finite, not flyable): counted, the last good one kept
        self._key: tuple | None = None  # (mode, entered_s, setpoint kind) the flight was set up for
        self._hold = ManualHold()
        self._tracker: AttitudeSetpointTracker | None = None
        self._target: AttitudeTarget | None = None
        self.apply_parameters(params)

    def apply_parameters(self, params) -> None:
        self._offboard_limits = ShaperLimits.offboard(params)
        self._manual_limits = ShaperLimits.manual(params)
        self.manual_settings = ManualSettings.from_parameters(params)
        self.rate_limits = RateLimits(*(math.radians(params.get(n))
                                        for n in ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX")))
        self.offboard_loss_s = params.get("COM_OF_LOSS_T")
        self.manual_loss_s = params.get("COM_RC_LOSS_T")
        if self._key is not None:
            self.shaper.set_limits(self._manual_limits if self._key[0] is Mode.POSCTL else self._offboard_limits)

    # ---- inputs --------------------------------------------------------------------------------

    def set_offboard(self, setpoint: OffboardSetpoint, now_s: float) -> CheckResult:
        """A companion computer's setpoint at vehicle time ``now_s``: checked, kept if good (used from the next
        position tick in OFFBOARD)."""
        if isinstance(setpoint, AttitudeSetpoint):
            result = check_attitude_setpoint(setpoint, self.rate_limits)
        else:
            result = check_trajectory_setpoint(setpoint, self._offboard_limits.trajectory_limits())
        if isinstance(result, Rejected):
            self.rejected += 1
            return result
        self.offboard, self.offboard_time_s = result.setpoint, now_s
        if self._key is not None and self._key[0] is Mode.OFFBOARD and isinstance(result.setpoint, TrajectorySetpoint):
            self.shaper.set_setpoint(result.setpoint, now_s)
        return result

    def set_sticks(self, x: float, y: float, z: float, r: float, now_s: float) -> CheckResult:
        """MANUAL_CONTROL's axes at vehicle time ``now_s``."""
        result = sticks_from_manual_control(x, y, z, r)
        if isinstance(result, Accepted):
            self.sticks, self.sticks_time_s = result.setpoint, now_s
        else:
            self.rejected += 1
        return result

    def offboard_signal(self, now_s: float) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T (PX4: ``now < timestamp + COM_OF_LOSS_T``)."""
        return self.offboard_time_s is not None and now_s - self.offboard_time_s < self.offboard_loss_s

    def manual_control(self, now_s: float) -> bool:
        return self.sticks_time_s is not None and now_s - self.sticks_time_s < self.manual_loss_s

    def forget(self) -> None:
        """The vehicle restarted (its time went back): no input is recent any more."""
        self.offboard = self.offboard_time_s = self.sticks = self.sticks_time_s = None
        self._key = None

    # ---- one attitude tick ---------------------------------------------------------------------

    def _activate(self, key: tuple, loop: ControlLoop, state: VehicleState, now_s: float) -> None:
        mode = key[0]
        self._key = key
        self._hold = ManualHold()
        self._target = None
        self.shaper.set_limits(self._manual_limits if mode is Mode.POSCTL else self._offboard_limits)
        self.shaper.reset(state, now_s, previous=loop.reference)
        self._tracker = AttitudeSetpointTracker(loop.controller)
        self._tracker.reset(state)
        if mode is Mode.OFFBOARD and isinstance(self.offboard, TrajectorySetpoint):
            self.shaper.set_setpoint(self.offboard, now_s)

    def tick(self, mode: Mode, entered_s: float, loop: ControlLoop, state: VehicleState, now_s: float,
             on_ground: bool) -> RotorCommand:
        """One attitude tick in ``mode`` (entered at vehicle time ``entered_s``)."""
        kind = type(self.offboard) if mode is Mode.OFFBOARD else None
        key = (mode, entered_s, kind, loop.controller)
        if key != self._key:
            self._activate(key, loop, state, now_s)
        due = loop.position_due or self._target is None
        dt = self.rates.position_dt_s
        if mode is Mode.OFFBOARD and isinstance(self.offboard, AttitudeSetpoint):
            if due:
                self._target = self._tracker.target(self.offboard, dt)
            return loop.tick_attitude(state, self._target)
        if mode is Mode.OFFBOARD:  # a trajectory setpoint (or none yet: the shaper stops and holds)
            return self._track(loop, state, now_s)
        sticks = self.sticks or Sticks()
        settings = self.manual_settings
        if mode is Mode.POSCTL:
            if loop.position_due:
                out = position_mode(sticks, state, self._hold, settings, reference=self.shaper.sample(now_s))
                self._hold = out.hold
                self.shaper.set_setpoint(out.setpoint, now_s)
            return self._track(loop, state, now_s)
        if due:
            if mode is Mode.ALTCTL:
                out = altitude_mode(sticks, state, self._hold, dt, settings, reference=self.shaper.sample(now_s))
                self.shaper.set_setpoint(out.setpoint.vertical, now_s)
                vertical = self.shaper.sample(now_s)
                self._target = altitude_hold_target(loop.controller, state, vertical, out.setpoint.attitude,
                                                    out.setpoint.yaw_rate_rad_s, dt)
            else:  # STABILIZED
                out = stabilized_mode(sticks, state, self._hold, dt, settings, landed=on_ground)
                self._target = self._tracker.target(out.setpoint, dt)
            self._hold = out.hold
        return loop.tick_attitude(state, self._target)

    def _track(self, loop: ControlLoop, state: VehicleState, now_s: float) -> RotorCommand:
        command = loop.tick(state, self.shaper, now_s)
        self._target = loop.target
        return command
