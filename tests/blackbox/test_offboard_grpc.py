"""Offboard and position control with MAVSDK's gRPC API (``mavsdk-grpc``: ``mavsdk_grpc`` and its bundled
mavsdk_server), the API most MAVSDK-Python examples use.

mavsdk_server's gRPC server listens on 0.0.0.0; so that nothing here listens beyond this machine's loopback,
the script (grpc_offboard_client.py: the emulator and mavsdk_server) runs in a network namespace of its own
whose only interface is its loopback (``unshare --net``). Judged by the telemetry the script reports.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mavsdk_grpc", reason="the test extra's mavsdk-grpc is not installed")
pytestmark = pytest.mark.timeout(150)
SCRIPT = Path(__file__).with_name("grpc_offboard_client.py")


def run_isolated(directory: Path) -> dict:
    if shutil.which("unshare") is None or subprocess.run(["unshare", "--net", "--map-root-user", "true"],
                                                        capture_output=True).returncode != 0:
        pytest.skip("no network namespace (unshare --net) to keep mavsdk_server's 0.0.0.0 listener private")
    command = ["unshare", "--net", "--map-root-user", "sh", "-c",
               f'ip link set lo up && exec "{sys.executable}" "{SCRIPT}" "{directory}"']
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True, env=os.environ.copy())
    try:
        stdout, stderr = process.communicate(timeout=130)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    lines = [line for line in stdout.splitlines() if line.startswith("{")]
    assert lines, f"the gRPC script said nothing; stderr:\n{stderr[-3000:]}"
    return json.loads(lines[-1])


def test_offboard_and_position_control_over_mavsdk_grpc(tmp_path: Path) -> None:
    out = run_isolated(tmp_path)
    assert "error" not in out, out
    assert out["offboard_mode"] == "OFFBOARD" and out["manual_mode"] == "POSCTL"
    north, east, down = out["held_ned"]
    assert abs(north - 3.0) < 0.1 and abs(east) < 0.1 and abs(down + 2.0) < 0.1
    vn, ve, vd = out["velocity_ned"]
    assert abs(ve - 1.0) < 0.1 and abs(vn) < 0.1 and abs(vd) < 0.1
    assert out["stick_moved_north_m"] > 1.0
