"""Nothing lost: the mission, the parameters and the signing state survive a kill -9.

GIVEN atomic writes (fcu.storage.write_atomic): a writer killed at any moment leaves the last
complete file; GIVEN a real autopilot killed with SIGKILL after a mission upload and a parameter
change, a restarted one serves the same mission and values.
"""

from __future__ import annotations

import random
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from fcu import storage
from gcs_tools.client import MissionType, PlanItem, connect, paper_mission_items

REPO = Path(__file__).resolve().parents[2]

_WRITER = """
import sys
from fcu import storage
from fcu.mavlink.mission_protocol import MissionItem
path, seed = sys.argv[1], int(sys.argv[2])
n = 0
while True:
    count = 1 + (seed + n) % 300  # missions of different lengths: a torn write would show
    storage.save_mission(path, tuple(MissionItem(seq=i, frame=6, command=16, x=n, y=i, z=float(count))
                                     for i in range(count)))
    storage.save_signing_state(path + ".sig", n, {(0, 255, 190): n})
    if n == 0:
        print("ready", flush=True)
    n += 1
"""


def test_kill_9_during_mission_and_signing_saves_never_leaves_a_corrupt_file(tmp_path):
    path = tmp_path / "mission.json"
    rng = random.Random(7)
    kills = 0
    deadline = time.monotonic() + 12.0
    for round_ in range(15):
        if time.monotonic() > deadline:
            break
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path), str(round_ * 7919)], cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
            time.sleep(rng.uniform(0.0, 0.05))  # the sleep is the test: a kill at a random moment of a write
            proc.kill()
            proc.wait(timeout=5)
            kills += 1
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=5)
            proc.stdout.close()
            proc.stderr.close()
        # THEN each file is one complete write: every item agrees on the mission it belongs to
        items = storage.load_mission(path)
        assert items and all(i.z == float(len(items)) and i.x == items[0].x for i in items)
        assert [i.seq for i in items] == list(range(len(items)))
        timestamp, streams = storage.load_signing_state(str(path) + ".sig")
        assert streams == {(0, 255, 190): timestamp}
    assert kills >= 8


def test_a_restarted_autopilot_serves_the_mission_and_parameters_it_had(emulator):
    items = paper_mission_items() + [PlanItem.return_to_launch()]
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        link.upload_mission(items)
        assert link.param_set("MPC_XY_CRUISE", 7.5).accepted
        assert link.param_set("FCU_CONTROLLER", 1).accepted  # geometric
        before = link.download_mission()
    # WHEN the autopilot is killed without warning and started again
    emulator.kill_autopilot()
    emulator.restart_autopilot()
    emulator.process.wait_ready(15.0)
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 10.0)
        # THEN it has the same mission, item for item, and the same parameters
        after = link.download_mission()
        assert [(i.command, i.frame, i.x, i.y, i.z, i.p4) for i in after] == \
            [(i.command, i.frame, i.x, i.y, i.z, i.p4) for i in before]
        assert link.param_get("MPC_XY_CRUISE").value == 7.5
        assert link.param_get("FCU_CONTROLLER").value == 1


def test_a_restarted_autopilot_keeps_its_geofence_and_rally_points(emulator):
    origin = paper_mission_items()[0]
    fence = [PlanItem(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink.MAV_FRAME_GLOBAL_INT, p1=50.0, x=origin.x,
                      y=origin.y)]
    rally = [PlanItem(mavlink.MAV_CMD_NAV_RALLY_POINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=origin.x + 1e-4,
                      y=origin.y, z=10.0)]
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        link.upload_mission(paper_mission_items())
        link.upload_mission(fence, MissionType.FENCE)
        link.upload_mission(rally, MissionType.RALLY)
    # WHEN the autopilot is killed without warning and started again
    emulator.kill_autopilot()
    emulator.restart_autopilot()
    emulator.process.wait_ready(15.0)
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 10.0)
        # THEN the fence and the rally points are there beside the mission (one mission.json holds all three)
        for sent, mission_type in ((fence, MissionType.FENCE), (rally, MissionType.RALLY)):
            got = link.download_mission(mission_type)
            assert len(got) == 1 and got[0].same_as(sent[0].quantized())
        assert len(link.download_mission()) == len(paper_mission_items())
