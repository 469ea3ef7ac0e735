"""The setpoint shaper (fcu.core.setpoint_shaper): a reference within PX4's limits, without steps, that meets
reachable setpoints exactly; pure, on vehicle time."""

from __future__ import annotations

import math
import random

import pytest

from fcu.core.parameters import ParameterTable
from fcu.core.setpoint_shaper import SetpointShaper, ShaperLimits, braking_speed_m_s, near_angle
from fcu.core.setpoints import Accepted, Rejected, TrajectorySetpoint
from fcu.core.trajectory import TrajectorySample
from quadrotor.rotation import Quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

DT = 0.01  # the position loop's period
LIMITS = ShaperLimits()
ZERO = Vec3(0.0, 0.0, 0.0)
# Rounding only: the limits are met by construction (module docstring), to the last bits.
ROUNDING = 1e-9


def shaper_at(position=ZERO, velocity=ZERO, acceleration=ZERO, yaw=0.0, limits=LIMITS) -> SetpointShaper:
    s = SetpointShaper(limits, DT)
    s.reset_to(0.0, Vec3(*position), Vec3(*velocity), Vec3(*acceleration), yaw)
    return s


def fly(s: SetpointShaper, duration_s: float, t0: float = 0.0) -> list[TrajectorySample]:
    return [s.sample(t0 + k * DT) for k in range(int(round(duration_s / DT)) + 1)]


def limit_violations(samples: list[TrajectorySample], limits: ShaperLimits = LIMITS) -> list[str]:
    bad = []
    for k, x in enumerate(samples):
        checks = {
            "horizontal speed": math.hypot(x.velocity.x, x.velocity.y) <= limits.xy_speed_m_s + ROUNDING,
            "climb rate": x.velocity.z <= limits.up_speed_m_s + ROUNDING,
            "descent rate": -x.velocity.z <= limits.down_speed_m_s + ROUNDING,
            "horizontal acceleration": math.hypot(x.acceleration.x, x.acceleration.y)
            <= limits.xy_acceleration_m_s2 + ROUNDING,
            "upward acceleration": x.acceleration.z <= limits.up_acceleration_m_s2 + ROUNDING,
            "downward acceleration": -x.acceleration.z <= limits.down_acceleration_m_s2 + ROUNDING,
            "horizontal jerk": math.hypot(x.jerk.x, x.jerk.y) <= limits.jerk_m_s3 + ROUNDING,
            "vertical jerk": abs(x.jerk.z) <= limits.jerk_m_s3 + ROUNDING,
            "yaw rate": abs(x.yaw_rate_rad_s) <= limits.yaw_rate_rad_s + ROUNDING,
            "yaw acceleration": abs(x.yaw_acceleration_rad_s2) <= limits.yaw_acceleration_rad_s2 + ROUNDING,
        }
        bad += [f"{name} at sample {k}" for name, ok in checks.items() if not ok]
    return bad


def random_setpoint(rng: random.Random) -> TrajectorySetpoint:
    def r(a: float) -> float:
        return rng.uniform(-a, a)

    kind = rng.choice(["position", "velocity", "acceleration", "moving", "moving accelerating", "yaw rate"])
    return {
        "position": TrajectorySetpoint.from_vectors(position_m=Vec3(r(60), r(60), r(20)), yaw_rad=r(10)),
        "velocity": TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(r(20), r(20), r(5))),  # often beyond limits
        "acceleration": TrajectorySetpoint.from_vectors(acceleration_m_s2=Vec3(r(6), r(6), r(6))),
        "moving": TrajectorySetpoint.from_vectors(position_m=Vec3(r(10), r(10), r(5)), velocity_m_s=Vec3(r(8), r(8), r(3))),
        "moving accelerating": TrajectorySetpoint.from_vectors(Vec3(r(10), r(10), r(5)), Vec3(r(3), r(3), r(1)),
                                                               Vec3(r(2), r(2), r(2)), yaw_rad=r(4), yaw_rate_rad_s=r(1)),
        "yaw rate": TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(r(3), r(3), r(1)), yaw_rate_rad_s=r(3)),
    }[kind]


@pytest.mark.parametrize("seed", range(12))
def test_the_reference_never_exceeds_its_limits_whatever_the_setpoints(seed):
    # GIVEN a reference at rest WHEN random setpoints (far positions, velocities and accelerations beyond the
    # limits, moving targets, yaw) arrive at random times
    rng = random.Random(seed)
    s = shaper_at()
    t, samples = 0.0, []
    for _ in range(8):
        s.set_setpoint(random_setpoint(rng), t + rng.uniform(0.0, DT))
        for _ in range(rng.randint(1, 400)):
            t += DT
            samples.append(s.sample(t))
    # THEN velocity, acceleration, jerk, yaw rate and yaw acceleration stay within PX4's limits at every tick
    assert limit_violations(samples) == []


def test_manual_limits_hold_too():
    limits = ShaperLimits.manual(ParameterTable.with_gains())
    assert limits.jerk_m_s3 == 8.0 and limits.yaw_rate_rad_s == pytest.approx(math.radians(150.0))
    rng = random.Random(99)
    s = shaper_at(limits=limits)
    t, samples = 0.0, []
    for _ in range(6):
        s.set_setpoint(random_setpoint(rng), t)
        for _ in range(300):
            t += DT
            samples.append(s.sample(t))
    assert limit_violations(samples, limits) == []


@pytest.mark.parametrize("target, speed", [
    (Vec3(300.0, 0.0, 0.0), LIMITS.xy_speed_m_s),
    (Vec3(0.0, -300.0, 0.0), LIMITS.xy_speed_m_s),
    (Vec3(0.0, 0.0, 60.0), LIMITS.up_speed_m_s),
    (Vec3(0.0, 0.0, -60.0), LIMITS.down_speed_m_s),
])
def test_a_far_position_is_approached_at_the_speed_limit_and_reached_without_overshoot(target, speed):
    s = shaper_at()
    s.set_setpoint(TrajectorySetpoint.from_vectors(position_m=target), 0.0)
    samples = fly(s, 80.0)
    unit = [c / math.hypot(*target) for c in target]
    along = [sum(p * u for p, u in zip(x.position, unit)) for x in samples]
    speeds = [math.hypot(*x.velocity) for x in samples]
    assert max(speeds) == pytest.approx(speed, rel=1e-6)  # cruises at the limit
    # and arrives without overshooting by more than a centimetre or so (1.0 cm measured descending at the limit)
    assert max(along) - math.hypot(*target) < 0.015
    assert math.dist(samples[-1].position, target) < 1e-6 and speeds[-1] < 1e-6


def test_a_near_position_is_reached_smoothly_and_settles():
    s = shaper_at()
    s.set_setpoint(TrajectorySetpoint.from_vectors(position_m=Vec3(0.3, -0.2, 0.1)), 0.0)
    samples = fly(s, 4.0)
    assert math.dist(samples[-1].position, (0.3, -0.2, 0.1)) < 1e-4
    assert max(x.position.x for x in samples) < 0.3 + 1e-3


def test_a_velocity_alone_is_integrated_into_the_position():
    s = shaper_at(position=Vec3(1.0, 2.0, 3.0))
    s.set_setpoint(TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(2.0, -1.0, 0.5)), 0.0)
    samples = fly(s, 10.0)
    end = samples[-1]
    assert end.velocity == pytest.approx(Vec3(2.0, -1.0, 0.5), abs=1e-9)
    # the position is the integral of the velocity the reference actually had (trapezoids on the ticks)
    integral = [1.0, 2.0, 3.0]
    for a, b in zip(samples, samples[1:]):
        for i in range(3):
            integral[i] += 0.5 * (a.velocity[i] + b.velocity[i]) * DT
    assert end.position == pytest.approx(integral, abs=1e-4)
    # and the ramp from rest to 2 m/s lost at most twice the distance of the time-optimal one (peak
    # acceleration sqrt(J dv), within the limit: the ramp lasts 2 sqrt(dv / J) and loses dv times half of it)
    dv = 2.0
    optimal_loss_m = dv * math.sqrt(dv / LIMITS.jerk_m_s3)
    lost_m = 1.0 + dv * 10.0 - end.position.x
    assert optimal_loss_m * (1.0 - 1e-6) < lost_m < 2.0 * optimal_loss_m


def test_a_moving_setpoint_with_its_velocity_is_met_exactly_once_caught_up():
    s = shaper_at()
    velocity = Vec3(1.0, 0.5, 0.2)
    samples = []
    for k in range(1500):  # a 50 Hz stream of a point moving from the origin
        t = k * DT
        if k % 2 == 0:
            s.set_setpoint(TrajectorySetpoint.from_vectors(position_m=Vec3(*(v * t for v in velocity)),
                                                           velocity_m_s=velocity), t)
        samples.append((t, s.sample(t)))
    for t, x in samples[-200:]:
        assert math.dist(x.position, [v * t for v in velocity]) < 1e-6
        assert x.velocity == pytest.approx(velocity, abs=1e-6)


def test_the_reference_has_no_step_in_position_velocity_or_acceleration():
    # GIVEN a reference WHEN setpoints jump (far position, velocity reversal)
    s = shaper_at()
    s.set_setpoint(TrajectorySetpoint.from_vectors(position_m=Vec3(20.0, 0.0, 5.0)), 0.0)
    fine = [s.sample(k * 0.002) for k in range(2500)]
    s.set_setpoint(TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(-4.0, 3.0, -1.0)), 5.0)
    fine += [s.sample(5.0 + k * 0.002) for k in range(1, 2500)]
    # THEN between samples 2 ms apart position, velocity and acceleration move by at most what the limits allow
    for a, b in zip(fine, fine[1:]):
        assert math.dist(a.position, b.position) <= (12.0 + 3.0) * 0.002 + 1e-9
        assert math.dist(a.velocity, b.velocity) <= (3.0 + 4.0) * 0.002 + 1e-9
        assert math.dist(a.acceleration, b.acceleration) <= 2.0 * 4.0 * 0.002 + 1e-9


def test_reset_starts_at_the_vehicle_and_carries_the_previous_acceleration():
    state = VehicleState(Vec3(3.0, -1.0, 7.0), Vec3(2.0, 0.5, -0.3),
                         Quat(math.cos(0.4), 0.0, 0.0, math.sin(0.4)), Vec3(0.0, 0.0, 0.2))
    previous = TrajectorySample(Vec3(3.1, -1.0, 7.0), Vec3(2.0, 0.5, -0.3), Vec3(1.0, -0.5, 0.2), ZERO, ZERO,
                                0.8 + 2.0 * math.pi, 0.15, 0.0)
    s = SetpointShaper(LIMITS, DT)
    s.reset(state, 12.34, previous)
    first = s.sample(12.34)
    assert first.position == state.position_m and first.velocity == state.velocity_m_s
    assert first.acceleration == previous.acceleration  # no step in the feed-forward
    assert first.yaw_rad == pytest.approx(0.8 + 2.0 * math.pi)  # the vehicle's heading, continuous with the last yaw
    assert first.yaw_rate_rad_s == 0.15
    assert s.setpoint is None


def test_without_a_setpoint_the_reference_stops_and_holds():
    s = shaper_at(velocity=Vec3(3.0, -2.0, 1.0))
    samples = fly(s, 6.0)
    assert math.hypot(*samples[-1].velocity) < 1e-6 and math.hypot(*samples[-1].acceleration) < 1e-6
    assert limit_violations(samples) == []


def test_a_setpoint_is_used_from_the_next_position_tick():
    s = shaper_at()
    s.sample(0.0)
    s.sample(DT)
    # WHEN a velocity setpoint arrives between two ticks
    s.set_setpoint(TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(1.0, 0.0, 0.0)), 1.5 * DT)
    # THEN the tick under way is not changed, and the next one moves at once (jerk at the limit)
    assert s.sample(1.9 * DT).jerk.x == 0.0
    assert s.sample(2.0 * DT).jerk.x == pytest.approx(LIMITS.jerk_m_s3)


def test_a_non_finite_setpoint_is_rejected_and_the_last_good_one_kept():
    s = shaper_at()
    good = TrajectorySetpoint.from_vectors(position_m=Vec3(5.0, 0.0, 2.0))
    assert isinstance(s.set_setpoint(good, 0.0), Accepted)
    result = s.set_setpoint(TrajectorySetpoint.from_vectors(position_m=Vec3(math.nan, 0.0, 2.0)), 1.0)
    assert isinstance(result, Rejected) and "position_xy_m" in result.reason
    assert s.setpoint == good
    assert math.dist(fly(s, 10.0)[-1].position, (5.0, 0.0, 2.0)) < 1e-6


def test_a_setpoint_beyond_the_limits_is_clamped_and_reported():
    s = shaper_at()
    result = s.set_setpoint(TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(0.0, 0.0, 10.0)), 0.0)
    assert isinstance(result, Accepted) and result.clamped == ("velocity_z_m_s",)
    assert s.setpoint.velocity_z_m_s == LIMITS.up_speed_m_s


def test_a_yaw_is_approached_the_shorter_way_within_the_yaw_limits():
    s = shaper_at(yaw=3.0)
    s.set_setpoint(TrajectorySetpoint(yaw_rad=-3.0), 0.0)  # 0.28 rad ahead, not 6 rad back
    samples = fly(s, 10.0)
    assert samples[-1].yaw_rad == pytest.approx(2.0 * math.pi - 3.0, abs=1e-6)
    assert min(x.yaw_rad for x in samples) >= 3.0 - 1e-12
    s = shaper_at()
    s.set_setpoint(TrajectorySetpoint(yaw_rad=2.5), 0.0)
    samples = fly(s, 20.0)
    assert samples[-1].yaw_rad == pytest.approx(2.5, abs=1e-6) and max(x.yaw_rad for x in samples) < 2.5 + 1e-3
    assert limit_violations(samples) == []


def test_a_yaw_rate_alone_is_integrated():
    s = shaper_at(yaw=1.0)
    s.set_setpoint(TrajectorySetpoint(yaw_rate_rad_s=-0.5), 0.0)
    samples = fly(s, 10.0)
    assert samples[-1].yaw_rate_rad_s == pytest.approx(-0.5)
    integral = 1.0 + sum(0.5 * (a.yaw_rate_rad_s + b.yaw_rate_rad_s) * DT for a, b in zip(samples, samples[1:]))
    assert samples[-1].yaw_rad == pytest.approx(integral, abs=1e-9)


def test_limits_come_from_px4_parameters():
    table = ParameterTable.with_gains()
    assert ShaperLimits.offboard(table) == ShaperLimits()
    assert table.set("MPC_XY_VEL_MAX", 5.0, on_ground=True).accepted
    assert ShaperLimits.offboard(table).xy_speed_m_s == 5.0


def test_invalid_limits_and_periods_are_refused():
    with pytest.raises(ValueError, match="jerk"):
        ShaperLimits(jerk_m_s3=0.0)
    with pytest.raises(ValueError, match="dt_s"):
        SetpointShaper(LIMITS, 0.0)


def test_the_braking_curve_stops_within_the_distance():
    # GIVEN the speed braking_speed_m_s gives for a distance, WHEN braking from it at A reached at J
    for distance in (0.01, 0.5, 3.0, 40.0):
        v = braking_speed_m_s(distance, 2.0, 4.0)
        stop = v * v / (2.0 * 2.0) + v * 2.0 / (2.0 * 4.0)  # THEN it stops in exactly that distance
        assert stop == pytest.approx(distance)
    assert braking_speed_m_s(0.0, 2.0, 4.0) == 0.0


def test_near_angle_picks_the_equivalent_angle_within_half_a_turn():
    assert near_angle(-3.0, 3.0) == pytest.approx(2.0 * math.pi - 3.0)
    assert near_angle(0.1, 20.0 * math.pi) == pytest.approx(20.0 * math.pi + 0.1)
