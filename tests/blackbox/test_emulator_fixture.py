"""The pytest plugin's own test: the ``emulator`` fixture a user's test asks for, and two at once.

Written as a user would: nothing but the fixture, pymavlink and the client library.
"""

from __future__ import annotations

import threading

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import MavResult, connect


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
    assert sorted(heights) == [0, 1] and all(h > 2.0 for h in heights.values())
    # WHEN one vehicle process dies THEN its autopilot says so (CRITICAL heartbeat); the other is unaffected
    vehicles[0].kill_vehicle()
    with connect(vehicles[0].mavlink_url, timeout_s=10.0) as link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL, 10.0)
    with connect(vehicles[1].mavlink_url, timeout_s=10.0) as link:
        assert link.wait_for("HEARTBEAT", timeout_s=5.0).system_status != mavlink.MAV_STATE_CRITICAL
