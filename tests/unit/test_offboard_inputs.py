"""The edge's offboard inputs (fcu.mavlink.offboard): bad setpoints and sticks get an answer and lose nothing.

GIVEN the autopilot core and the handlers, WHEN messages arrive as pymavlink decodes them, THEN good
setpoints are kept with their vehicle time, bad ones are counted and said, the last good one stays.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

from fcu.core.parameters import ParameterTable
from fcu.core.setpoint_flight import SetpointFlight
from fcu.core.setpoints import TrajectorySetpoint
from fcu.mavlink import setpoint_decoding as sd
from fcu.mavlink.offboard import OffboardInputs
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame
from quadrotor.rotation import Quat
from quadrotor.vec import Vec3

POSITION_ONLY = sd.VELOCITY_IGNORE | sd.ACCELERATION_IGNORE | sd.YAW_RATE


class Core:
    """The autopilot's two input methods over the core's SetpointFlight (what Autopilot does), to read back."""

    def __init__(self) -> None:
        self.setpoints = SetpointFlight(ParameterTable.with_gains())
        self.status = SimpleNamespace(home_m=(0.0, 0.0, 0.0))

    def offboard_setpoint(self, setpoint, now_s):
        return self.setpoints.set_offboard(setpoint, now_s)

    def manual_control(self, x, y, z, r, now_s):
        return self.setpoints.set_sticks(x, y, z, r, now_s)


def inputs():
    texts: list[str] = []
    autopilot = Core()
    here = sd.Here(Vec3(0.0, 0.0, 0.0), Quat(1.0, 0.0, 0.0, 0.0))
    service = OffboardInputs(autopilot, LocalFrame(DEFAULT_ORIGIN), 1, lambda sev, text: texts.append(text),
                             lambda: here)
    return service, autopilot, texts


def local_ned(x=1.0, y=2.0, z=-3.0, vx=math.nan, mask=POSITION_ONLY, frame=sd.LOCAL_NED):
    return SimpleNamespace(type_mask=mask, coordinate_frame=frame, x=x, y=y, z=z, vx=vx, vy=0.0, vz=0.0, afx=0.0,
                           afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)


def test_a_good_setpoint_is_kept_with_its_vehicle_time():
    service, autopilot, texts = inputs()
    service.on_local_ned(local_ned(), 1.5)
    sp = autopilot.setpoints
    assert sp.offboard.position_xy_m == (2.0, 1.0) and sp.offboard_time_s == 1.5 and texts == []
    assert sp.offboard_signal(1.5 + 0.99) and not sp.offboard_signal(1.5 + 1.0)  # COM_OF_LOSS_T 1 s


def test_non_finite_values_are_ignored_counted_and_the_last_good_one_kept():
    service, autopilot, texts = inputs()
    service.on_local_ned(local_ned(), 1.0)
    for bad in (math.nan, math.inf, -math.inf):
        service.on_local_ned(local_ned(x=bad), 1.1)
    assert service.stats.rejected == 3 and service.stats.setpoints == 1
    assert autopilot.setpoints.offboard.position_xy_m == (2.0, 1.0) and autopilot.setpoints.offboard_time_s == 1.0
    assert all(t.startswith("Setpoint ignored: SET_POSITION_TARGET_LOCAL_NED: trajectory setpoint not finite")
               for t in texts) and len(texts) == 3


def test_a_setpoint_beyond_the_limits_is_clamped_and_said():
    service, autopilot, texts = inputs()
    service.on_local_ned(local_ned(vx=50.0, mask=sd.POSITION_IGNORE | sd.ACCELERATION_IGNORE | sd.YAW), 1.0)
    vxy = autopilot.setpoints.offboard.velocity_xy_m_s
    assert math.hypot(*vxy) == 12.0 and vxy[1] > 0  # MPC_XY_VEL_MAX, still north
    assert service.stats.clamped == 1 and texts == ["SET_POSITION_TARGET_LOCAL_NED clamped: velocity_xy_m_s "
                                                   "(MPC_XY_VEL_MAX)"]


def test_an_unflyable_frame_is_refused_with_the_reason():
    service, autopilot, texts = inputs()
    service.on_local_ned(local_ned(frame=sd.BODY_NED), 1.0)
    assert autopilot.setpoints.offboard is None and "BODY_NED" in texts[0]


def test_attitude_targets_and_sticks():
    service, autopilot, texts = inputs()
    service.on_attitude_target(SimpleNamespace(type_mask=sd.BODY_RATES_IGNORE, q=(1.0, 0.0, 0.0, 0.0),
                                               body_roll_rate=0.0, body_pitch_rate=0.0, body_yaw_rate=0.0,
                                               thrust=0.5), 2.0)
    assert autopilot.setpoints.offboard.thrust_normalised == 0.5
    # MANUAL_CONTROL: ours or 0 (as PX4), not another's; NaN refused, the last good sticks kept
    service.on_manual_control(SimpleNamespace(target=1, x=500, y=0, z=500, r=0), 2.0)
    service.on_manual_control(SimpleNamespace(target=2, x=-500, y=0, z=500, r=0), 2.1)
    service.on_manual_control(SimpleNamespace(target=1, x=math.nan, y=0, z=500, r=0), 2.2)
    sp = autopilot.setpoints
    assert sp.sticks.pitch == 0.5 and sp.sticks_time_s == 2.0
    assert service.stats.foreign_sticks == 1 and service.stats.rejected == 1
    service.on_manual_control(SimpleNamespace(target=0, x=-250, y=0, z=500, r=0), 2.3)
    assert sp.sticks.pitch == -0.25 and sp.sticks_time_s == 2.3
    assert sp.manual_control(2.3 + 0.49) and not sp.manual_control(2.3 + 0.5)  # COM_RC_LOSS_T 0.5 s


def test_a_trajectory_setpoint_given_in_process_is_the_same_value():
    service, autopilot, _ = inputs()
    service.on_local_ned(local_ned(), 0.0)
    assert autopilot.setpoints.offboard == TrajectorySetpoint(position_xy_m=(2.0, 1.0), position_z_m=3.0, yaw_rad=(
        math.pi / 2))
