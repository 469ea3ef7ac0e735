"""The pytest plugin's own test: the ``emulator`` fixture a user's test asks for, two at once, one shared by
a module, the logs of a failed test, and no process left behind.

Written as a user would: nothing but the fixture, pymavlink and the client library (and pytester for a
user's whole test module).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import MavResult, connect
from gcs_tools.sitl import pytest_plugin
from gcs_tools.sitl.launcher import free_port
from gcs_tools.sitl.pytest_plugin import TAG_VARIABLE, LeftoverProcessError

pytest_plugins = ("pytester",)


def test_the_fixture_gives_a_ready_vehicle_to_arm_and_fly(emulator):
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 10.0)
        assert link.arm() == MavResult.ACCEPTED
        assert link.takeoff() == MavResult.ACCEPTED  # NaN altitude: MIS_TAKEOFF_ALT (2.5 m)
        link.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -2.0, 20.0, what="climbing above 2 m")


@pytest.mark.emulator(controller="pid")
def test_the_marker_sets_the_options(emulator):
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        assert link.param_get("FCU_CONTROLLER").value == 0  # pid


def test_two_emulators_run_side_by_side_and_a_killed_vehicle_is_reported(emulator_factory):
    vehicles = [emulator_factory(), emulator_factory()]
    heights: dict[int, float] = {}

    def fly(i: int) -> None:
        with connect(vehicles[i].mavlink_url, timeout_s=10.0) as link:
            link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 10.0)
            link.arm()
            link.takeoff()
            heights[i] = -link.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -2.0, 20.0).z

    threads = [threading.Thread(target=fly, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(40.0)
    assert sorted(heights) == [0, 1]  # both climbed above 2 m (what fly() waited for)
    # WHEN one vehicle process dies THEN its autopilot says so (CRITICAL heartbeat); the other is unaffected
    vehicles[0].kill_vehicle()
    with connect(vehicles[0].mavlink_url, timeout_s=10.0) as link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL, 10.0)
    with connect(vehicles[1].mavlink_url, timeout_s=10.0) as link:
        assert link.wait_for("HEARTBEAT", timeout_s=5.0).system_status != mavlink.MAV_STATE_CRITICAL


# ---- the fixture's own guarantees: one emulator per module, logs on failure, nothing left running ----------

PLUGIN_ARGS = ("-p", "no:quadsitl", "-p", "gcs_tools.sitl.pytest_plugin")  # the plugin as installed, from here
SHORT_GRACE_S = 0.3  # a survivor here never ends by itself: no need to wait the full LEFTOVER_GRACE_S


def _gone(pid: int) -> bool:
    """The process has ended (a zombie has: only its parent's wait is missing)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except FileNotFoundError:
        return True
    return stat[stat.rindex(b")") + 2:].split()[0] in (b"Z", b"X")


def test_a_module_shares_one_emulator_a_failure_shows_its_logs_and_a_leftover_is_an_error(
        pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(pytest_plugin, "LEFTOVER_GRACE_S", SHORT_GRACE_S)
    # GIVEN a user's test module sharing one emulator (module_emulator_factory) among three tests, the last
    # failing, and a test that starts a process with the fixture's environment (in a session of its own, as
    # a viewer or MAVProxy does) and leaves it running
    pytester.makepyfile(test_user="""
        import subprocess

        import pytest

        @pytest.fixture(scope="module")
        def vehicle(module_emulator_factory):
            return module_emulator_factory()

        def test_one(vehicle, tmp_path_factory):
            pids = [c.process.pid for c in vehicle.process.children]
            (tmp_path_factory.getbasetemp() / "pids").write_text(" ".join(map(str, pids)))

        def test_two(vehicle, tmp_path_factory):
            pids = [c.process.pid for c in vehicle.process.children]
            assert " ".join(map(str, pids)) == (tmp_path_factory.getbasetemp() / "pids").read_text()

        def test_three_fails(vehicle):
            assert False, "on purpose"

        def test_leaves_a_process(emulator_factory, tmp_path_factory):
            p = subprocess.Popen(["sleep", "60"], env=emulator_factory.environment(), start_new_session=True)
            (tmp_path_factory.getbasetemp() / "leftover").write_text(str(p.pid))
    """)
    # WHEN pytest runs it
    result = pytester.runpytest_inprocess(*PLUGIN_ARGS, "--basetemp", str(pytester.path / "base"))
    # THEN the first two saw the same processes; the failure's report carries the emulator's logs; the
    # leftover's test passed but its teardown is an error naming the survivor, which is killed
    result.assert_outcomes(passed=3, failed=1, errors=1)
    result.stdout.fnmatch_lines(["*emulator logs (*logs)*", "*fcu-0.log (last *", "*sim-0.log (last *"])
    leftover = int((pytester.path / "base" / "leftover").read_text())
    result.stdout.fnmatch_lines([f"*LeftoverProcessError*pid {leftover} *sleep 60*"])
    assert _gone(leftover)
    # AND after the module the emulator's processes are gone
    pids = [int(p) for p in (pytester.path / "base" / "pids").read_text().split()]
    assert len(pids) == 2 and all(_gone(pid) for pid in pids)


def test_a_process_an_emulator_started_that_outlives_it_fails_its_stop(emulator_factory):
    # GIVEN an emulator (not started) and a process with its tag in a session of its own: what an autopilot's
    # Rerun viewer or sink is, orphaned when the autopilot dies
    vehicle = emulator_factory(launch=False)
    escaped = subprocess.Popen(["sleep", "60"], env={**os.environ, TAG_VARIABLE: vehicle.tag}, start_new_session=True)
    try:
        # WHEN the emulator's leftovers are checked (as its stop() does) THEN that is an error naming the
        # survivor, which is killed
        with pytest.raises(LeftoverProcessError, match=f"pid {escaped.pid} "):
            pytest_plugin.check_nothing_left(vehicle.tag, grace_s=SHORT_GRACE_S)
        assert escaped.wait(5.0) == -signal.SIGKILL
    finally:
        if escaped.poll() is None:
            escaped.kill()
            escaped.wait(5.0)


def test_free_port_never_hands_out_a_port_twice_and_finds_runs_of_them():
    # GIVEN many ports asked for, of both kinds (the kernel alone may give a port just closed again)
    ports = [free_port("udp") for _ in range(100)] + [free_port("tcp") for _ in range(100)]
    # WHEN a run of 3 is asked for (an emulator of 3 vehicles)
    base = free_port("tcp", consecutive=3)
    run = range(base, base + 3)
    # THEN no port came twice, and every port of the run is free and new
    assert len(set(ports)) == len(ports) and set(run).isdisjoint(ports)
    sockets = [socket.socket(socket.AF_INET, socket.SOCK_STREAM) for _ in run]
    try:
        for s, port in zip(sockets, run):
            s.bind(("127.0.0.1", port))
    finally:
        for s in sockets:
            s.close()
