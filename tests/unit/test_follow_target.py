"""Follow-me (fcu.core.follow_target, FOLLOW_TARGET at the edge), GIVEN / WHEN / THEN.

The estimator and the reference alone (the reference's vehicle placed where it was told to be, so only the
law is judged), then the whole autopilot in-process against the vehicle model, as the MAVLink edge hands the
samples over (ENU, stamped with their vehicle time of arrival), then the edge's decoding and bad input.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fcu.core.follow_target import (
    TARGET_LOST_AFTER_S,
    FilterGains,
    FollowPhase,
    FollowSettings,
    FollowTargetFound,
    FollowTargetLost,
    FollowTargetReference,
    TargetEstimator,
    TargetSample,
)
from fcu.core.modes import Arm, CommandResult, Mode, SetMode, Takeoff
from fcu.mavlink.follow_target import FollowTargetInput, decode_follow_target
from quadrotor.geodesy import DEFAULT_ORIGIN, GeoPoint, LocalFrame
from quadrotor.state import at_rest
from quadrotor.vec import Vec3
from tests.unit.test_autopilot import Flight

DT_S = 0.01  # the position tick
HOME = Vec3(0.0, 0.0, 0.0)
FRAME = LocalFrame(DEFAULT_ORIGIN)


def line(speed_m_s: float, heading_rad: float, start=(0.0, 0.0)):
    """A target moving along a straight line at ``speed_m_s``: (position, velocity) at time t, ENU."""
    vx, vy = speed_m_s * math.cos(heading_rad), speed_m_s * math.sin(heading_rad)

    def at(t_s: float) -> tuple[Vec3, Vec3]:
        return Vec3(start[0] + vx * t_s, start[1] + vy * t_s, 0.0), Vec3(vx, vy, 0.0)

    return at


# --- the estimator ------------------------------------------------------------------------------------------


def test_the_gains_are_px4s_alpha_beta_gamma_of_the_responsiveness():
    # PX4: beta = r^(1/3), G = 1 - beta^3, H = 1.5 (1-beta)^2 (1+beta), K = 0.5 (1-beta)^3; beta_v = 0.9 beta
    g = FilterGains.of(0.1)
    b = 0.1 ** (1 / 3)
    assert g.position == pytest.approx(0.9)
    assert g.velocity_from_position == pytest.approx(1.5 * (1 - b) ** 2 * (1 + b))
    assert g.acceleration_from_position == pytest.approx(0.5 * (1 - b) ** 3)
    assert g.velocity == pytest.approx(1 - (0.9 * b) ** 2)
    assert FilterGains.of(0.0) == FilterGains.of(0.1)  # PX4 clamps FLW_TGT_RS to [0.1, 1]
    assert FilterGains.of(1.0).position == pytest.approx(0.0)  # 1: the samples are not followed at all


def test_position_only_samples_of_a_moving_target_give_its_velocity():
    # GIVEN a target at 2 m/s north-east, MAVSDK-like: a position every second, no velocity
    target = line(2.0, math.pi / 4)
    estimator = TargetEstimator(0.1)
    assert estimator.estimate(0.0) is None  # nothing before the first sample
    for k in range(15):
        estimator.fuse(TargetSample(target(k)[0], None, float(k)))
    # THEN between samples the estimate moves on with the target's velocity (2 m/s along the line)
    estimate = estimator.estimate(14.5)
    assert math.dist(estimate.velocity_m_s, target(14.5)[1]) < 0.05
    assert math.dist(estimate.position_m, target(14.5)[0]) < 0.1
    assert not estimate.lost


def test_positions_are_fused_at_most_every_half_second_and_a_nan_velocity_is_not_fused():
    estimator = TargetEstimator(0.1)
    # GIVEN samples at 10 Hz of a still target with a NaN velocity (MAVSDK's default)
    fused = [estimator.fuse(TargetSample(Vec3(5.0, 0.0, 0.0), Vec3(math.nan, 0.0, 0.0), 0.1 * k)) for k in range(21)]
    # THEN the first and then one every 0.5 s (PX4's MINIMUM_TIME_BETWEEN_POS_FUSIONS_MS; unchanged: every 1 s)
    assert 2 <= sum(fused) <= 4
    assert estimator.estimate(2.0).velocity_m_s == (0.0, 0.0, 0.0)
    # AND a duplicate (same arrival time) or an older sample is skipped
    assert not estimator.fuse(TargetSample(Vec3(9.0, 0.0, 0.0), None, 2.0))


def test_a_target_silent_for_three_seconds_is_lost_and_its_estimate_stays_where_it_was_last_seen():
    target = line(2.0, 0.0)
    estimator = TargetEstimator(0.1)
    for k in range(10):
        estimator.fuse(TargetSample(*target(k), float(k)))
    # WHEN no sample comes after t = 9 s THEN for 3 s the estimate moves on (PX4 predicts), then it is frozen
    assert not estimator.estimate(9.0 + TARGET_LOST_AFTER_S - 0.01).lost
    frozen = estimator.estimate(9.0 + TARGET_LOST_AFTER_S)
    assert frozen.lost and frozen.velocity_m_s == (0.0, 0.0, 0.0) and frozen.acceleration_m_s2 == (0.0, 0.0, 0.0)
    assert frozen.position_m.x == pytest.approx(target(9.0 + TARGET_LOST_AFTER_S)[0].x, abs=0.2)
    assert estimator.estimate(30.0).position_m == frozen.position_m
    # WHEN a sample comes again THEN found: the estimate follows it
    estimator.fuse(TargetSample(Vec3(40.0, 0.0, 0.0), None, 31.0))
    assert not estimator.estimate(31.0).lost and estimator.estimate(31.0).position_m.x > 35.0


def test_vehicle_time_going_back_forgets_the_target():
    estimator = TargetEstimator()
    estimator.fuse(TargetSample(Vec3(5.0, 0.0, 0.0), None, 50.0))
    estimator.fuse(TargetSample(Vec3(-3.0, 0.0, 0.0), None, 1.0))  # the vehicle restarted
    assert estimator.estimate(1.0).position_m == (-3.0, 0.0, 0.0)


# --- the reference --------------------------------------------------------------------------------------------


def follow(settings: FollowSettings, target, duration_s: float, start_m=Vec3(0.0, -8.0, 8.0), sample_period_s=0.2,
           velocity=True, each=None):
    """The reference alone: samples of ``target`` into the estimator, the vehicle put at the last setpoint's
    position each tick (a perfect vehicle); the last FollowSetpoint and the vehicle position."""
    estimator = TargetEstimator(settings.responsiveness)
    reference = FollowTargetReference(settings, DT_S)
    reference.reset(start_m, 0.0)
    position = start_m
    out = None
    next_sample = 0.0
    for k in range(round(duration_s / DT_S)):
        t = k * DT_S
        if t >= next_sample - 1e-9:
            p, v = target(t)
            estimator.fuse(TargetSample(p, v if velocity else None, t))
            next_sample += sample_period_s
        out = reference.update(estimator.estimate(t), at_rest(position), HOME)
        sp = out.setpoint
        if sp.position_xy_m is not None:
            position = Vec3(sp.position_xy_m[0], sp.position_xy_m[1],
                            sp.position_z_m if sp.position_z_m is not None else position.z + 0.5 * DT_S)
        if each is not None:
            each(t, out, position)
    return out, position


@pytest.mark.parametrize(("angle_deg", "side"), [(180.0, "behind"), (0.0, "in front"), (90.0, "right"),
                                                 (-90.0, "left"), (135.0, "behind right")])
def test_the_follow_point_is_at_the_distance_angle_and_height_set(angle_deg, side):
    # GIVEN a target driving north at 2 m/s, FLW_TGT_DST 6 m, FLW_TGT_HT 10 m, FLW_TGT_FA as given
    settings = FollowSettings(distance_m=6.0, height_m=10.0, angle_rad=math.radians(angle_deg))
    target = line(2.0, math.pi / 2)
    out, _ = follow(settings, target, 30.0, start_m=Vec3(0.0, -6.0, 10.0))
    p, _ = target(30.0 - DT_S)
    offset = (out.follow_point_m.x - p.x, out.follow_point_m.y - p.y)
    # THEN 6 m from the target, at the angle measured clockwise from its course (north), 10 m above home
    assert math.hypot(*offset) == pytest.approx(6.0, abs=0.05)
    bearing_cw_from_course = math.degrees(math.atan2(offset[0], offset[1]))  # east of north = clockwise
    assert (bearing_cw_from_course - angle_deg + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1.0), side
    assert out.follow_point_m.z == pytest.approx(10.0)
    assert out.phase is FollowPhase.FOLLOWING
    # AND the setpoint moves with the target (its velocity fed forward), facing it
    assert out.setpoint.velocity_xy_m_s == pytest.approx((0.0, 2.0), abs=0.02)
    facing = math.atan2(-offset[1], -offset[0])
    assert math.degrees(math.remainder(out.setpoint.yaw_rad - facing, math.tau)) == pytest.approx(0.0, abs=1.0)


def test_a_new_follow_angle_is_flown_round_the_target_no_faster_than_flw_tgt_max_vel():
    # GIVEN a still target north of the vehicle's start and FLW_TGT_MAX_VEL 2 m/s at 8 m: 0.25 rad/s at most
    settings = FollowSettings(distance_m=8.0, angle_rad=0.0, max_tangential_m_s=2.0)
    still = line(0.0, 0.0, start=(0.0, 0.0))
    angles, distances = [], []

    def record(t, out, position):
        angles.append(out.orbit_angle_rad)
        distances.append(math.hypot(out.follow_point_m.x, out.follow_point_m.y))

    # WHEN the follow angle asks for the side opposite the start (course north: "in front" is north)
    follow(settings, still, 20.0, start_m=Vec3(0.0, -8.0, 8.0), each=record)
    # THEN the follow point circles the target at the distance, its angle changing at most 0.25 rad/s
    rates = [abs(math.remainder(b - a, math.tau)) / DT_S for a, b in zip(angles, angles[1:])]
    assert max(rates) <= 0.25 + 1e-6
    assert min(distances) == pytest.approx(8.0, abs=1e-6) and max(distances) == pytest.approx(8.0, abs=1e-6)
    assert angles[0] == pytest.approx(-math.pi / 2, abs=0.01)  # started where the vehicle was (south)
    assert angles[-1] == pytest.approx(math.pi / 2, abs=1e-3)  # ended in front: north of the target


def test_the_height_is_flown_first_and_a_vehicle_near_the_ground_climbs_slowly():
    settings = FollowSettings()
    estimator = TargetEstimator()
    estimator.fuse(TargetSample(Vec3(20.0, 0.0, 0.0), None, 0.0))
    reference = FollowTargetReference(settings, DT_S)
    # GIVEN the vehicle at 2.5 m (a MIS_TAKEOFF_ALT takeoff), 5.5 m below the follow height
    reference.reset(Vec3(1.0, 2.0, 2.5), 0.0)
    out = reference.update(estimator.estimate(0.0), at_rest(Vec3(1.0, 2.0, 2.5)), HOME)
    # THEN only the height: it holds where it is horizontally and climbs to 8 m
    assert out.phase is FollowPhase.ALTITUDE_FIRST
    assert out.setpoint.position_xy_m == (1.0, 2.0) and out.setpoint.position_z_m == 8.0
    # GIVEN on the ground THEN straight up at 0.5 m/s first (PX4's emergency ascent)
    reference.reset(Vec3(1.0, 2.0, 0.0), 0.0)
    out = reference.update(estimator.estimate(0.0), at_rest(Vec3(1.0, 2.0, 0.0)), HOME)
    assert out.phase is FollowPhase.SAFETY_ASCENT
    assert out.setpoint.velocity_z_m_s == 0.5 and out.setpoint.position_z_m is None
    # GIVEN no target yet THEN it holds where the mode began
    reference.reset(Vec3(1.0, 2.0, 5.0), 0.3)
    out = reference.update(None, at_rest(Vec3(1.1, 2.1, 5.1)), HOME)
    assert out.phase is FollowPhase.NO_TARGET
    assert (out.setpoint.position_xy_m, out.setpoint.position_z_m, out.setpoint.yaw_rad) == ((1.0, 2.0), 5.0, 0.3)


def test_the_3d_mode_follows_the_targets_height():
    from fcu.core.follow_target import AltitudeMode

    settings = FollowSettings(altitude_mode=AltitudeMode.TARGET, height_m=8.0)
    climbing = lambda t: (Vec3(0.0, 2.0 * t, 20.0), Vec3(0.0, 2.0, 0.0))  # noqa: E731  on a hill 20 m up
    out, _ = follow(settings, climbing, 20.0, start_m=Vec3(0.0, -8.0, 28.0))
    assert out.follow_point_m.z == pytest.approx(28.0, abs=0.01)


# --- in-process closed loop: the autopilot and the vehicle model ---------------------------------------------


def hovering_in_follow_me(**params) -> Flight:
    flight = Flight(**params)
    assert flight.request(Arm()) is CommandResult.ACCEPTED
    assert flight.request(Takeoff(5.0)) is CommandResult.ACCEPTED
    flight.run_until(lambda: flight.mode is Mode.HOLD, 20.0)
    assert flight.request(SetMode(Mode.FOLLOW_TARGET)) is CommandResult.ACCEPTED
    return flight


def stream_target(flight: Flight, target, duration_s: float, period_s: float = 1.0, with_velocity=False,
                  each=None) -> None:
    """Samples of ``target(t)`` (t from now) every ``period_s``, MAVSDK-like (position only by default)."""
    t0 = flight.t_s
    end = t0 + duration_s - 1e-9
    next_s = t0
    while flight.t_s < end:
        if flight.t_s >= next_s - 1e-9:
            p, v = target(flight.t_s - t0)
            flight.autopilot.follow_target(TargetSample(p, v if with_velocity else None, flight.t_s))
            next_s += period_s
        flight.step()
        if each is not None:
            each(flight, target(flight.t_s - t0)[0])


def test_a_target_moving_along_a_line_is_followed_at_the_distance_behind_and_the_height():
    # GIVEN hovering at 5 m in follow-me (defaults: 8 m behind, 8 m above home)
    flight = hovering_in_follow_me()
    # WHEN a target 10 m north drives east at 2 m/s, its position sent once a second (MAVSDK's rate, no velocity)
    target = line(2.0, 0.0, start=(-5.0, 10.0))
    worst = {"distance": 0.0, "height": 0.0, "bearing": 0.0}

    def measure(f: Flight, p: Vec3) -> None:
        if f.t_s - t0 > 20.0:  # settled: climbed, circled behind, caught up
            q = f.position
            worst["distance"] = max(worst["distance"], abs(math.hypot(q.x - p.x, q.y - p.y) - 8.0))
            worst["height"] = max(worst["height"], abs(q.z - 8.0))
            worst["bearing"] = max(worst["bearing"], abs(math.degrees(math.remainder(
                math.atan2(q.y - p.y, q.x - p.x) - math.pi, math.tau))))

    t0 = flight.t_s
    stream_target(flight, target, 45.0, each=measure)
    # THEN from 20 s on: 8 m behind it (west of it) within 0.3 m and 3 deg, 8 m up within 0.2 m, in FOLLOW_TARGET
    assert worst["distance"] < 0.3 and worst["bearing"] < 3.0 and worst["height"] < 0.2, worst
    assert flight.mode is Mode.FOLLOW_TARGET
    assert any(isinstance(e, FollowTargetFound) for e in flight.events)


def test_a_lost_target_is_announced_once_and_the_vehicle_holds_then_follows_again():
    flight = hovering_in_follow_me()
    target = line(2.0, 0.0, start=(-5.0, 10.0))
    stream_target(flight, target, 25.0)
    # WHEN the samples stop
    flight.events.clear()
    flight.run_for(TARGET_LOST_AFTER_S + 4.0)
    held = flight.position
    flight.run_for(6.0)
    # THEN after PX4's 3 s the target is lost (once), the vehicle holds there, still in follow-me
    lost = [e for e in flight.events if isinstance(e, FollowTargetLost)]
    assert len(lost) == 1 and lost[0].silence_s == pytest.approx(TARGET_LOST_AFTER_S, abs=0.02)
    assert math.dist(held, flight.position) < 0.05 and flight.mode is Mode.FOLLOW_TARGET
    # WHEN samples come again THEN found, and it follows the target there
    stream_target(flight, line(0.0, 0.0, start=(60.0, 10.0)), 20.0)
    assert any(isinstance(e, FollowTargetFound) for e in flight.events)
    assert math.hypot(flight.position.x - 60.0, flight.position.y - 10.0) == pytest.approx(8.0, abs=0.3)


def test_follow_me_begun_armed_on_the_ground_takes_off_to_the_follow_height():
    # GIVEN armed on the ground in follow-me (PX4 accepts it; its follow task takes off)
    flight = Flight()
    assert flight.request(Arm()) is CommandResult.ACCEPTED
    assert flight.request(SetMode(Mode.FOLLOW_TARGET)) is CommandResult.ACCEPTED
    # WHEN no target: it stays on the ground; WHEN a still target 20 m east appears: up, then behind it
    flight.run_for(1.0)
    assert flight.position.z < 0.05
    stream_target(flight, line(0.0, 0.0, start=(20.0, 0.0)), 30.0)
    assert flight.position.z == pytest.approx(8.0, abs=0.1)
    assert math.hypot(flight.position.x - 20.0, flight.position.y) == pytest.approx(8.0, abs=0.2)
    assert flight.mode is Mode.FOLLOW_TARGET


# --- the edge: FOLLOW_TARGET decoded, bad input dropped -------------------------------------------------------


def test_follow_target_is_decoded_into_the_local_enu_frame():
    p = FRAME.geodetic_from_enu((30.0, 40.0, 2.0))
    sample = decode_follow_target(round(p.lat_deg * 1e7), round(p.lon_deg * 1e7), p.alt_amsl_m, (1.0, 2.0, -0.5),
                                  1, FRAME, 12.5)
    assert sample.position_m == pytest.approx((30.0, 40.0, 2.0), abs=0.02)  # 1e-7 deg is about 1 cm
    assert sample.velocity_m_s == (2.0, 1.0, 0.5)  # NED (north 1, east 2, down -0.5) -> ENU
    assert sample.time_s == 12.5
    # a velocity with a NaN (MAVSDK's unless given): position only
    assert decode_follow_target(round(p.lat_deg * 1e7), round(p.lon_deg * 1e7), p.alt_amsl_m,
                                (math.nan, 0.0, 0.0), 1, FRAME, 0.0).velocity_m_s is None


@pytest.mark.parametrize(("lat_e7", "lon_e7", "alt", "caps", "why"), [
    (910_000_000, 85_000_000, 500.0, 1, "latitude"),
    (473_977_420, -1_810_000_000, 500.0, 1, "longitude"),
    (473_977_420, 85_455_940, math.nan, 1, "finite"),
    (473_977_420, 85_455_940, math.inf, 1, "finite"),
    (0, 0, 500.0, 0, "no position"),
])
def test_bad_follow_target_is_dropped_with_a_statustext_and_the_last_target_kept(lat_e7, lon_e7, alt, caps, why):
    # GIVEN a target known at (10, 0) ENU
    core = CoreRecorder()
    texts: list[str] = []
    edge = FollowTargetInput(core, FRAME, lambda severity, text: texts.append(text))
    good = FRAME.geodetic_from_enu((10.0, 0.0, 0.0))
    edge.on_follow_target(message(good), 1.0)
    # WHEN a bad one arrives
    edge.on_follow_target(mavlink.MAVLink_follow_target_message(0, caps, lat_e7, lon_e7, alt, [0.0] * 3, [0.0] * 3,
                                                                [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, 0),
                          2.0)
    # THEN dropped with the reason, counted; only the good one reached the core (its estimate is kept)
    assert edge.stats.rejected == 1 and edge.stats.samples == 1
    assert len(texts) == 1 and texts[0].startswith("FOLLOW_TARGET ignored:") and why in texts[0]
    (sample,) = core.samples
    assert sample.position_m == pytest.approx((10.0, 0.0, 0.0), abs=0.02) and sample.time_s == 1.0


class CoreRecorder:
    """Stands in for the autopilot: what the edge hands to ``follow_target``."""

    def __init__(self) -> None:
        self.samples: list[TargetSample] = []

    def follow_target(self, sample: TargetSample) -> bool:
        self.samples.append(sample)
        return True


def message(p: GeoPoint, velocity_ned=(math.nan, math.nan, math.nan)):
    """FOLLOW_TARGET as MAVSDK's FollowMe sends it (position bit only, NaN accelerations and attitude)."""
    nan3 = [math.nan] * 3
    return mavlink.MAVLink_follow_target_message(0, 1, round(p.lat_deg * 1e7), round(p.lon_deg * 1e7), p.alt_amsl_m,
                                                 list(velocity_ned), nan3, [1.0, math.nan, math.nan, math.nan], nan3,
                                                 nan3, 0)
