"""Every ground-station command against a running emulator, as a person runs them (subprocesses).

GIVEN an emulator from the plugin's fixtures (one shared by the mission and parameter tests, which
read nothing the other changes, paced at real time as a person's would be; a fresh one to fly),
WHEN ``python -m gcs_tools COMMAND --url ...`` runs, THEN it does the job and its exit code says how
it went (0 done, 1 refused, 2 bad file, 3 no vehicle).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fcu.core.parameters import ParameterTable
from gcs_tools.client.plan_files import read_mission_file
from gcs_tools.sitl.launcher import free_port

REPO = Path(__file__).resolve().parents[2]


def gcs(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs_tools", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.fixture(scope="module")
def paper_files(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("paper") / "paper"
    done = gcs("paper-mission", "--out", str(base))
    assert done.returncode == 0, done.stderr
    return base


@pytest.fixture(scope="module")
def vehicle(module_emulator_factory):
    return module_emulator_factory(speed=1.0)  # paced: it idles through the other tests at a fraction of a core


def test_plan_and_wpl_files_round_trip_through_the_vehicle(vehicle, paper_files, tmp_path):
    url = ["--url", vehicle.mavlink_url]
    for suffix, back in ((".plan", "back.waypoints"), (".waypoints", "back.plan")):
        up = gcs("upload", str(paper_files) + suffix, *url)
        assert up.returncode == 0 and "uploaded 9 items" in up.stdout, up.stderr
        down = gcs("download", str(tmp_path / back), *url)
        assert down.returncode == 0, down.stderr
        sent, got = read_mission_file(str(paper_files) + suffix), read_mission_file(tmp_path / back)
        assert [(i.command, i.frame) for i in got.items] == [(i.command, i.frame) for i in sent.items]
        for a, b in zip(sent.items, got.items, strict=True):  # the wire carries lat/lon in 1e-7 degrees
            assert abs(a.x - b.x) < 2e-7 and abs(a.y - b.y) < 2e-7 and abs(a.z - b.z) < 1e-4
            assert a.p4 == pytest.approx(b.p4, abs=1e-4)
        assert got.home is not None
    listing = gcs("download", *url)
    assert listing.returncode == 0 and len(listing.stdout.strip().splitlines()) == 9
    cleared = gcs("clear", *url)
    assert cleared.returncode == 0
    assert gcs("download", *url).stdout.strip() == ""


def test_param_commands_list_get_set_save_load_and_refuse(vehicle, tmp_path):
    url = ["--url", vehicle.mavlink_url]
    listed = gcs("param", "list", *url)
    every = len(ParameterTable.with_gains())  # the whole table, one line each
    assert listed.returncode == 0 and len(listed.stdout.splitlines()) == every and "FCU_CONTROLLER   3" in listed.stdout
    assert gcs("param", "set", "MPC_XY_CRUISE", "6.5", *url).returncode == 0
    assert gcs("param", "get", "mpc_xy_cruise", *url).stdout.split() == ["MPC_XY_CRUISE", "6.5"]
    refused = gcs("param", "set", "MIS_TAKEOFF_ALT", "500", *url)
    assert refused.returncode == 1 and "refused" in refused.stderr and "[0.5, 100]" in refused.stderr
    saved = tmp_path / "vehicle.params"
    assert gcs("param", "save", str(saved), *url).returncode == 0
    assert "MPC_XY_CRUISE\t6.5" in saved.read_text()
    assert gcs("param", "set", "MPC_XY_CRUISE", "3", *url).returncode == 0
    loaded = gcs("param", "load", str(saved), *url)
    assert loaded.returncode == 0, loaded.stderr
    assert gcs("param", "get", "MPC_XY_CRUISE", *url).stdout.split() == ["MPC_XY_CRUISE", "6.5"]


def test_fly_flies_the_paper_mission_to_its_landing_and_monitor_shows_the_vehicle(emulator_factory, paper_files):
    vehicle = emulator_factory(start="-5,0,0")  # r1, where the paper's mission begins
    url = ["--url", vehicle.mavlink_url]
    shown = gcs("monitor", "--once", *url)
    assert shown.returncode == 0 and "mode AUTO.READY" in shown.stdout and "position ENU [m]" in shown.stdout
    flown = gcs("fly", str(paper_files) + ".plan", *url, timeout_s=120.0)
    assert flown.returncode == 0, flown.stdout + flown.stderr
    assert "mission items reached: [0, 1, 2, 3, 4, 5, 6, 7, 8] (9 of 9)" in flown.stdout
    assert "Mission tracking: RMS" in flown.stdout and "Auto-disarmed" in flown.stdout


def test_errors_a_person_can_act_on(tmp_path):
    port = free_port("udp")  # where no autopilot sends
    silent = gcs("param", "list", "--url", f"udpin:127.0.0.1:{port}", "--connect-timeout", "1")
    assert silent.returncode == 3 and f"127.0.0.1:{port}" in silent.stderr and "sitl" in silent.stderr
    bad = tmp_path / "bad.plan"
    bad.write_text(json.dumps({"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}))
    broken = gcs("upload", str(bad), "--url", f"udpin:127.0.0.1:{port}")
    assert broken.returncode == 2 and "mission.items[0]" in broken.stderr


@pytest.mark.parametrize("command", [["download"], ["clear"], ["param", "list"], ["monitor", "--once"]])
def test_a_taken_udp_port_is_named_with_what_to_do(command):
    # GIVEN another program listening on the port, as QGroundControl or a MAVSDK script does (no SO_REUSEADDR)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        # WHEN a ground-station command listens there
        done = gcs(*command, "--url", f"udpin:127.0.0.1:{port}", "--connect-timeout", "1")
    # THEN it says which port is taken and what to do, without a traceback, and exits with 3 (no vehicle)
    assert done.returncode == 3, done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    assert f"127.0.0.1:{port}" in done.stderr and "already in use" in done.stderr, done.stderr
    assert "--url" in done.stderr, done.stderr


def test_a_plans_geofence_and_rally_points_are_uploaded_and_downloaded(emulator, paper_files, tmp_path):
    url = ["--url", emulator.mavlink_url]
    # GIVEN the paper's plan with a QGroundControl geoFence (inclusion polygon, exclusion circle) and rally points
    doc = json.loads(Path(str(paper_files) + ".plan").read_text())
    doc["geoFence"] = {"version": 2, "polygons": [{"inclusion": True, "version": 1, "polygon": [
        [47.3970, 8.5440], [47.3970, 8.5470], [47.3990, 8.5470], [47.3990, 8.5440]]}],
        "circles": [{"inclusion": False, "version": 1, "circle": {"center": [47.3985, 8.5445], "radius": 5.0}}]}
    doc["rallyPoints"] = {"version": 2, "points": [[47.3978, 8.5458, 12.0]]}
    plan = tmp_path / "fenced.plan"
    plan.write_text(json.dumps(doc))
    # WHEN uploaded and downloaded again as a .plan
    up = gcs("upload", str(plan), *url)
    assert up.returncode == 0 and "geofence (5 items) and 1 rally points" in up.stdout, up.stdout + up.stderr
    down = gcs("download", str(tmp_path / "back.plan"), *url)
    assert down.returncode == 0 and "5 fence items and 1 rally points" in down.stdout, down.stderr
    # THEN the sections come back as they were (to the wire's 1e-7 degrees)
    back = json.loads((tmp_path / "back.plan").read_text())
    got = back["geoFence"]["polygons"][0]
    assert got["inclusion"] is True and len(got["polygon"]) == 4
    for a, b in zip(got["polygon"], doc["geoFence"]["polygons"][0]["polygon"], strict=True):
        assert abs(a[0] - b[0]) < 2e-7 and abs(a[1] - b[1]) < 2e-7
    circle = back["geoFence"]["circles"][0]
    assert circle["inclusion"] is False and circle["circle"]["radius"] == 5.0
    (rally,) = back["rallyPoints"]["points"]
    assert abs(rally[0] - 47.3978) < 2e-7 and rally[2] == pytest.approx(12.0)
    # AND clear removes all three
    assert gcs("clear", *url).returncode == 0
    assert gcs("download", *url).stdout.strip() == ""
