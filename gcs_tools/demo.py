"""``python -m gcs_tools demo``: the paper's mission flown end to end as a ground station flies it.

It starts the emulator (a vehicle process and an autopilot process over zenoh, in lockstep, as
fast as they go), connects over MAVLink like QGroundControl or a MAVSDK script would, uploads the
paper's waypoints r1..r9 as a QGroundControl mission (GLOBAL_RELATIVE_ALT_INT around the geodetic
origin, home at r1 where the vehicle stands), arms, starts the mission, follows its progress,
waits for the landing and the automatic disarm, and prints the tracking result: the autopilot's
own figures (its STATUSTEXT, error at every position tick) and the ground station's (telemetry
pairs of LOCAL_POSITION_NED and POSITION_TARGET_LOCAL_NED). A figure of the flight goes to --out.
"""

from __future__ import annotations

import argparse
import math
import re
import socket
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from fcu.core import paper_mission
from fcu.core.controllers import CONTROLLER_NAMES
from gcs_tools.launcher import Emulator, EmulatorOptions
from gcs_tools.mavlink_client import MavlinkClientError, connect, paper_mission_items

R1 = paper_mission.WAYPOINTS_M[0]
TELEMETRY_HZ = 100.0  # asked for, on vehicle time; the autopilot still caps each stream per wall second


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", choices=CONTROLLER_NAMES, default="hybrid")
    parser.add_argument("--disturbance", choices=["none", "case-ii"], default="none",
                        help="case-ii: the paper's disturbance and +10 %% mass and inertia")
    parser.add_argument("--speed", type=float, default=0.0, help="lockstep pace, x real time (0: as fast as possible)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="the figure goes here")
    parser.add_argument("--timeout", type=float, default=120.0, help="give up after this many wall seconds")


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="quadsitl-demo-") as tmp:
        api_port = _free_port(socket.SOCK_DGRAM)
        options = EmulatorOptions(lockstep=True, speed=args.speed, controller=args.controller,
                                  disturbance=args.disturbance, start=",".join(str(c) for c in R1),
                                  zenoh_base_port=_free_port(socket.SOCK_STREAM), api_base_port=api_port,
                                  state_dir=Path(tmp) / "state", log_dir=Path(tmp) / "logs")
        with Emulator(options) as emulator:
            try:
                emulator.wait_ready(15.0)
                return _fly(emulator, args)
            except (MavlinkClientError, TimeoutError) as exc:
                print(f"demo: {exc}", file=sys.stderr)
                for log in sorted((Path(tmp) / "logs").glob("*.log")):
                    print(f"--- {log.name} (last lines)", file=sys.stderr)
                    print("\n".join(log.read_text().splitlines()[-8:]), file=sys.stderr)
                return 1


def _fly(emulator: Emulator, args: argparse.Namespace) -> int:
    started = time.monotonic()
    with connect(emulator.mavlink_url(), system_id=Emulator.system_id(0), timeout_s=10.0) as link:
        # A CRITICAL heartbeat means no vehicle state yet: wait for STANDBY before arming.
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 10.0,
                      what="a STANDBY heartbeat (the vehicle's state)")
        items = paper_mission_items(home_enu_m=R1)
        t0 = time.monotonic()
        link.upload_mission(items)
        print(f"uploaded the paper's mission: {len(items)} waypoints in {1000 * (time.monotonic() - t0):.0f} ms")
        for message_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED):
            link.set_message_interval(message_id, 1e6 / TELEMETRY_HZ)
        track = link.subscribe(["LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "MISSION_ITEM_REACHED",
                                "SERVO_OUTPUT_RAW"])
        link.arm()
        link.wait_armed(True, timeout_s=5.0)
        link.start_mission()
        print("armed, mission started (AUTO.MISSION); flying in lockstep ...")
        link.wait_armed(False, timeout_s=args.timeout)  # landed and auto-disarmed
        wall_s = time.monotonic() - started
        messages = [s.msg for s in track.drain()]
        track.close()
        texts = [t.text for t in link.statustexts()]
    return _report(messages, texts, wall_s, args.out)


def _report(messages: list, texts: list[str], wall_s: float, out: Path) -> int:
    reached = [m.seq for m in messages if m.get_type() == "MISSION_ITEM_REACHED"]
    actual = {m.time_boot_ms: m for m in messages if m.get_type() == "LOCAL_POSITION_NED"}
    target = {m.time_boot_ms: m for m in messages if m.get_type() == "POSITION_TARGET_LOCAL_NED"}
    pairs = [(actual[t], target[t]) for t in sorted(set(actual) & set(target))]
    errors = [math.dist((a.x, a.y, a.z), (r.x, r.y, r.z)) for a, r in pairs]
    servo_max = max((max(m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw)
                     for m in messages if m.get_type() == "SERVO_OUTPUT_RAW"), default=0)
    flight_s = max(actual) / 1000.0 if actual else 0.0
    print(f"\nflight: {flight_s:.1f} s of vehicle time in {wall_s:.1f} s wall ({flight_s / wall_s:.1f}x real time)")
    print(f"mission items reached: {reached} ({len(reached)} of 9)")
    tracking = next((t for t in texts if t.startswith("Mission tracking")), None)
    print(f"autopilot (every position tick): {tracking or 'no tracking report'}")
    if errors:
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        print(f"ground station ({len(errors)} telemetry pairs): RMS {rms:.3f} m, max {max(errors):.3f} m")
    print(f"highest rotor output: {servo_max} us of 1000-2000 (2000 = the rotor's top speed)")
    print("events: " + " | ".join(t for t in texts if not t.startswith("Mission tracking")))
    if pairs:
        out.mkdir(parents=True, exist_ok=True)
        _plot(pairs, out / "mavlink_mission.png")
        print(f"figure: {out / 'mavlink_mission.png'}")
    match = re.search(r"RMS ([0-9.]+) m", tracking or "")
    return 0 if len(reached) == 9 and match else 1


def _plot(pairs: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [a.time_boot_ms / 1000.0 for a, _ in pairs]
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    # NED -> ENU for the figure: x east = NED y, y north = NED x, z up = -NED z
    for ax, label, get in zip(axes, ("x east [m]", "y north [m]", "z up [m]"),
                              (lambda m: m.y, lambda m: m.x, lambda m: -m.z)):
        ax.plot(t, [get(r) for _, r in pairs], "--", label="target (POSITION_TARGET_LOCAL_NED)")
        ax.plot(t, [get(a) for a, _ in pairs], label="vehicle (LOCAL_POSITION_NED)")
        ax.set_ylabel(label)
        ax.grid(True)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("vehicle time [s]")
    fig.suptitle("The paper's mission over MAVLink (uploaded, armed, flown, landed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
