"""``python -m gcs_tools bench-mavlink offboard``: offboard over MAVLink, measured on the real processes.

Three figures, printed, never asserted:

1. Tracking of the 5 m square at 1 m/s, per controller: a pymavlink client streams the point going round
   the square (position and velocity feed-forward, as MAVSDK's set_position_velocity_ned, NED, 50 Hz) after
   a hover at its first corner; the error is |vehicle - streamed point| at every LOCAL_POSITION_NED (50 Hz),
   both on vehicle time. Real-time lockstep (the stream is the wall clock's).
2. Latency from a SET_POSITION_TARGET_LOCAL_NED leaving the client to the position loop using it: hovering in
   offboard with POSITION_TARGET_LOCAL_NED at 100 Hz, velocity steps north (0 <-> 0.5 m/s); the time until
   the first echo whose acceleration answers the step. That echo is one position tick after the tick that
   used the setpoint (the jerk-limited reference shows the new jerk in its acceleration a tick later) and
   up to one echo period (10 ms) late: both are said apart, the rest is the link and the wait for a tick.
3. The autopilot's p99 period error in real time (no lockstep), with a 50 Hz setpoint stream in offboard,
   and in the same run, the baseline: the same flight holding without a stream.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import MavResult, connect
from gcs_tools.sitl.launcher import Emulator, EmulatorOptions, free_port

OFFBOARD = 6
SIDE_M, SPEED_M_S, ALTITUDE_M = 5.0, 1.0, 2.0
CORNERS_NE = ((0.0, 0.0), (5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (0.0, 0.0))  # north, east
POSITION_VELOCITY = 64 | 128 | 256 | 2048  # accelerations and yaw rate ignored
VELOCITY_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 2048


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controllers", default="pid,geometric,smc,hybrid", help="comma separated")
    parser.add_argument("--steps", type=int, default=20, help="velocity steps timed for the latency")
    parser.add_argument("--seconds", type=float, default=20.0, help="real-time window of the period figures")


def _options(tmp: Path, controller: str, lockstep: bool, **more) -> EmulatorOptions:
    return EmulatorOptions(controller=controller, lockstep=lockstep, speed=1.0 if lockstep else 0.0,
                           zenoh_base_port=free_port("tcp"), gcs_base_port=0,
                           api_base_port=free_port("udp"), state_dir=tmp / "state", log_dir=tmp,
                           start="0,0,0", **more)


def square_point(t_s: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(north, east) of the point going round the square at ``t_s`` after its start, and its velocity."""
    s = min(max(t_s, 0.0) * SPEED_M_S, 4.0 * SIDE_M - 1e-9)
    leg = int(s // SIDE_M)
    (n0, e0), (n1, e1) = CORNERS_NE[leg], CORNERS_NE[leg + 1]
    un, ue = (n1 - n0) / SIDE_M, (e1 - e0) / SIDE_M
    d = s - leg * SIDE_M
    moving = 0.0 <= t_s * SPEED_M_S < 4.0 * SIDE_M
    return (n0 + un * d, e0 + ue * d), ((un, ue) if moving else (0.0, 0.0))


def _target(sid: int, north: float, east: float, vn: float = 0.0, ve: float = 0.0, mask: int = POSITION_VELOCITY):
    return mavlink.MAVLink_set_position_target_local_ned_message(0, sid, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, north,
                                                                 east, -ALTITUDE_M, vn, ve, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                                 0.0)


class _Streamer:
    """Sends ``message()`` at ``rate_hz`` of wall time from a thread."""

    def __init__(self, link, message, rate_hz: float = 50.0) -> None:
        self.link, self.message, self.period = link, message, 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            self.link.send(self.message())
            next_s += self.period
            time.sleep(max(0.0, next_s - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def _offboard_hover(link, sid: int) -> _Streamer:
    """Armed in offboard, taken off by a setpoint to the first corner; the stream keeps running."""
    link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 15.0)
    stream = _Streamer(link, lambda: _target(sid, 0.0, 0.0))
    time.sleep(0.3)
    if link.set_px4_mode(OFFBOARD) != MavResult.ACCEPTED or link.arm() != MavResult.ACCEPTED:
        stream.stop()
        raise RuntimeError("offboard or arming refused")
    link.wait_for("LOCAL_POSITION_NED", lambda m: abs(m.z + ALTITUDE_M) < 0.05 and abs(m.vz) < 0.05, 20.0)
    time.sleep(2.0)
    return stream


def square(controller: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp, Emulator(_options(Path(tmp), controller, True)) as emulator:
        emulator.wait_ready(30.0)
        sid = Emulator.system_id(0)
        with connect(emulator.mavlink_url(), system_id=sid, timeout_s=15.0) as link:
            stream = _offboard_hover(link, sid)
            t0 = link.vehicle_time_s()

            def moving():
                (n, e), (vn, ve) = square_point(link.vehicle_time_s() - t0)
                return _target(sid, n, e, vn, ve)

            errors: list[float] = []
            stream.message = moving
            with link.subscribe("LOCAL_POSITION_NED") as sub:
                end = t0 + 4.0 * SIDE_M / SPEED_M_S
                while True:
                    got = sub.poll(5.0)
                    if got is None:
                        break
                    t = got.msg.time_boot_ms / 1000.0
                    if t < t0:
                        continue
                    if t > end:
                        break
                    (n, e), _ = square_point(t - t0)
                    errors.append(math.dist((got.msg.x, got.msg.y, got.msg.z), (n, e, -ALTITUDE_M)))
            stream.stop()
    return {"controller": controller, "samples": len(errors),
            "rms_m": math.sqrt(sum(e * e for e in errors) / len(errors)) if errors else math.nan,
            "max_m": max(errors) if errors else math.nan}


def latency(steps: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp, Emulator(_options(Path(tmp), "hybrid", True)) as emulator:
        emulator.wait_ready(30.0)
        sid = Emulator.system_id(0)
        with connect(emulator.mavlink_url(), system_id=sid, timeout_s=15.0) as link:
            stream = _offboard_hover(link, sid)
            stream.stop()
            link.set_message_interval(mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10_000)
            times: list[float] = []
            speed = 0.0
            for _ in range(steps):
                link.send(_target(sid, 0.0, 0.0, speed, 0.0, VELOCITY_ONLY))
                time.sleep(0.6)  # settled (a velocity held: the reference's acceleration back to 0)
                before = link.wait_for("POSITION_TARGET_LOCAL_NED", None, 2.0).afx
                speed = 0.5 if speed == 0.0 else 0.0
                sign = 1.0 if speed > 0.0 else -1.0
                with link.subscribe("POSITION_TARGET_LOCAL_NED",
                                    lambda m, b=before, k=sign: k * (m.afx - b) > 1e-4) as sub:
                    sent = time.monotonic()
                    link.send(_target(sid, 0.0, 0.0, speed, 0.0, VELOCITY_ONLY))
                    got = sub.poll(2.0)
                if got is not None:
                    times.append(got.wall_s - sent)
    times.sort()
    pick = (lambda q: 1000.0 * times[min(len(times) - 1, int(q * len(times)))]) if times else (lambda q: math.nan)
    return {"steps": len(times), "median_ms": pick(0.5), "p95_ms": pick(0.95), "max_ms": pick(1.0)}


def period_error(seconds: float, with_stream: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "fcu.json"
        options = _options(Path(tmp), "hybrid", False, fcu_args=("--stats", str(stats)))
        with Emulator(options) as emulator:
            emulator.wait_ready(30.0)
            sid = Emulator.system_id(0)
            with connect(emulator.mavlink_url(), system_id=sid, timeout_s=15.0) as link:
                if with_stream:
                    stream = _offboard_hover(link, sid)
                    time.sleep(seconds)
                    stream.stop()
                else:
                    link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 15.0)
                    link.param_set("MIS_TAKEOFF_ALT", ALTITUDE_M)
                    link.arm()
                    link.takeoff()
                    link.wait_for("LOCAL_POSITION_NED", lambda m: abs(m.z + ALTITUDE_M) < 0.1, 20.0)
                    time.sleep(2.0 + seconds)
            emulator.stop(grace_s=20.0)
        return json.loads(stats.read_text()).get("realtime", {})


def _load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def run(args: argparse.Namespace) -> int:
    print(f"Offboard over MAVLink (pymavlink client, 127.0.0.1; load average {_load()})")
    print(f"1. 5 m square at {SPEED_M_S:g} m/s, position + velocity feed-forward at 50 Hz, NED, {ALTITUDE_M:g} m up; "
          "error to the streamed point [m]")
    for controller in args.controllers.split(","):
        r = square(controller.strip())
        print(f"   {r['controller']:10s} RMS {r['rms_m']:.3f}  max {r['max_m']:.3f}  ({r['samples']} samples)")
    r = latency(args.steps)
    print(f"2. SET_POSITION_TARGET_LOCAL_NED sent -> first POSITION_TARGET_LOCAL_NED (100 Hz) answering it, "
          f"{r['steps']} steps: median {r['median_ms']:.1f} ms, p95 {r['p95_ms']:.1f} ms, max {r['max_ms']:.1f} ms")
    print("   of which one position tick (10 ms) is the reference's answer showing a tick after the tick that used "
          "it, and up to 10 ms the echo's period")
    base = period_error(args.seconds, with_stream=False)
    stream = period_error(args.seconds, with_stream=True)
    print(f"3. real-time period error of the autopilot's 500 Hz loop over {args.seconds:g} s (load {_load()}):")
    for name, s in (("holding, no stream (baseline)", base), ("offboard, 50 Hz stream", stream)):
        print(f"   {name:30s} p50 {s.get('period_error_p50_ms', math.nan):.3f} ms  p99 "
              f"{s.get('period_error_p99_ms', math.nan):.3f} ms  max {s.get('period_error_max_ms', math.nan):.3f} ms")
    return 0
