"""Failsafes of the running autopilot, seen from a ground station: vehicle lost, ground-station link lost.

Both on the real processes. The reaction to a dead vehicle is measured in real time (the stale-state
timeout is 50 ms of wall time); the link-loss timeout runs on vehicle time and wall time both.
"""

from __future__ import annotations

import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import PX4_LAND, MavResult, Px4Mode, connect


def _fly_up(link, altitude_m: float = 3.0) -> None:
    link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 10.0)
    assert link.arm() == MavResult.ACCEPTED
    assert link.takeoff() == MavResult.ACCEPTED
    link.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -(altitude_m - 0.7), 30.0, what="the takeoff altitude")


@pytest.mark.emulator(lockstep=False, fcu_args=("--state-timeout", "0.05"))
def test_a_dead_vehicle_is_reported_and_the_autopilot_lands_within_a_fraction_of_a_second(emulator):
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        assert link.param_set("MIS_TAKEOFF_ALT", 3.0).accepted
        _fly_up(link)
        texts_from = len(link.statustexts())
        killed = time.monotonic()
        emulator.kill_vehicle()
        text = link.wait_statustext("Failsafe", timeout_s=5.0, after=texts_from)
        critical = link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL, 5.0)
        reaction_s = text.wall_s - killed
        print(f"vehicle killed -> failsafe STATUSTEXT after {1000 * reaction_s:.0f} ms wall ({text.text!r})")
        # THEN the failsafe is announced (LAND) well within a second: 50 ms stale timeout + one 100 ms service
        assert "landing" in text.text and reaction_s < 1.0
        assert Px4Mode.from_custom_mode(critical.custom_mode) == PX4_LAND  # the CRITICAL heartbeat says LAND
        # the dead vehicle's process is gone; the autopilot still answers commands, refusing what needs a state
        assert link.takeoff() in (MavResult.TEMPORARILY_REJECTED, MavResult.DENIED)


@pytest.mark.emulator(lockstep=True, speed=1.0)
def test_a_lost_ground_station_link_returns_home_when_nav_dll_act_says_rtl(emulator):
    with connect(emulator.mavlink_url, system_id=emulator.system_id, timeout_s=10.0) as link:
        assert link.param_set("NAV_DLL_ACT", 2).accepted  # rtl
        assert link.param_set("COM_DL_LOSS_T", 2.0).accepted
        _fly_up(link, 2.5)
    # WHEN the ground station goes silent (the link above sent GCS heartbeats; this observer sends none)
    silent_from = time.monotonic()
    observer = mavutil.mavlink_connection(emulator.mavlink_url, source_system=250, dialect="common")
    try:
        text = observer.recv_match(type="STATUSTEXT", condition="'link lost' in STATUSTEXT.text", blocking=True,
                                   timeout=10)
        assert text is not None, "no link-loss STATUSTEXT"
        lost_after_s = time.monotonic() - silent_from
        hb = observer.recv_match(type="HEARTBEAT", condition="(HEARTBEAT.custom_mode >> 24) == 5", blocking=True,
                                 timeout=5)
        assert hb is not None, "not in AUTO.RTL after the link loss"
        print(f"link silent -> '{text.text}' after {lost_after_s:.1f} s wall, then AUTO.RTL")
        assert 0.9 <= lost_after_s <= 6.0  # COM_DL_LOSS_T = 2 s after the last heartbeat, sent 0-1 s before
    finally:
        observer.close()
