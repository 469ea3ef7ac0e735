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
import sys
import tempfile
from pathlib import Path

from fcu.core.controllers import CONTROLLER_NAMES
from fcu.core.trajectory import MAX_TILT_DEG
from gcs_tools.client import MavlinkClientError, connect, paper_mission_items
from gcs_tools.client.cli import CommandFailedError, fly_mission, telemetry_pairs
from gcs_tools.sitl.launcher import Emulator, EmulatorOptions, free_port
from quadrotor.scenario import CASE_II, PAPER_MISSION, SCENARIO_NAMES, describe

R1 = PAPER_MISSION.home_m  # the vehicle stands where the uploaded mission starts (its home)
RECORDING = "mavlink_mission.rrd"  # the autopilot's own telemetry (--rerun save:...), under --out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", choices=CONTROLLER_NAMES, default="hybrid")
    parser.add_argument("--disturbance", choices=SCENARIO_NAMES, default="none",
                        help=f"the vehicle's case (quadrotor.scenario): case-ii = {describe(CASE_II).replace('%', '%%')}")
    parser.add_argument("--speed", type=float, default=0.0, help="lockstep pace, x real time (0: as fast as possible)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="the figure goes here")
    parser.add_argument("--timeout", type=float, default=120.0, help="give up after this many wall seconds")




def run(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="quadsitl-demo-") as tmp:
        api_port = free_port("udp")
        options = EmulatorOptions(lockstep=True, speed=args.speed, controller=args.controller,
                                  disturbance=args.disturbance, start=",".join(str(c) for c in R1),
                                  zenoh_base_port=free_port("tcp"), api_base_port=api_port,
                                  state_dir=Path(tmp) / "state", log_dir=Path(tmp) / "logs",
                                  rerun=f"save:{args.out / RECORDING}")
        with Emulator(options) as emulator:
            try:
                emulator.wait_ready(30.0)
                code = _fly(emulator, args)
                emulator.stop(grace_s=20.0)  # the autopilot's recorder flushes the recording as it stops
                rrd = args.out / RECORDING
                if rrd.exists():
                    print(f"Rerun recording of the autopilot's telemetry: {rrd} "
                          f"(open it with: .venv/bin/rerun {rrd})")
                return code
            except (MavlinkClientError, CommandFailedError, TimeoutError) as exc:
                print(f"demo: {exc}", file=sys.stderr)
                for log in sorted((Path(tmp) / "logs").glob("*.log")):
                    print(f"--- {log.name} (last lines)", file=sys.stderr)
                    print("\n".join(log.read_text().splitlines()[-8:]), file=sys.stderr)
                return 1


def _fly(emulator: Emulator, args: argparse.Namespace) -> int:
    with connect(emulator.mavlink_url(), system_id=Emulator.system_id(0), timeout_s=10.0) as link:
        # The paper's reference peaks at 42 deg of tilt undisturbed; case (ii)'s disturbance and heavier vehicle ask
        # for more on the last leg, which PX4's default MPC_TILTMAX_AIR (45 deg) clips: the hybrid then lags the
        # reference by up to 7 m and lands 2 m off. The demo flies with the tilt the reference is checked against.
        if not link.param_set("MPC_TILTMAX_AIR", MAX_TILT_DEG).accepted:
            raise CommandFailedError(f"MPC_TILTMAX_AIR {MAX_TILT_DEG:g} refused")
        print(f"MPC_TILTMAX_AIR set to {MAX_TILT_DEG:g} deg (PX4's default 45 deg clips the tilt case (ii) asks for)")
        items = paper_mission_items(home_enu_m=R1)
        print(f"uploading the paper's mission ({len(items)} waypoints, as QGroundControl plans it), arming, "
              "starting it (AUTO.MISSION); flying in lockstep ...")
        summary, messages = fly_mission(link, items, timeout_s=args.timeout, progress=False)
    print("\n".join(summary.lines()))
    pairs = telemetry_pairs(messages)
    if pairs:
        args.out.mkdir(parents=True, exist_ok=True)
        _plot(pairs, args.out / "mavlink_mission.png")
        print(f"figure: {args.out / 'mavlink_mission.png'}")
    return 0 if len(summary.reached) == summary.item_count and summary.tracking else 1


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
