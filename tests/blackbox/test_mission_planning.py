"""A long mission started over MAVLink in real time: planned off the autopilot's loop, flown, commands never stop.

GIVEN an emulator in real time (no lockstep) and a 40-waypoint mission with MIS_DURATION set, its holds
splitting it into pieces of 16, 16 and 8 segments (each timed by the snap-optimal split: 0.3-0.7 s of CPU in
all, ``python -m gcs_tools bench-planning``; in the loop's 2 ms tick that stopped the loop, and the vehicle's
rotor watchdog stops the rotors after 50 ms without a command), WHEN it is uploaded and started by pymavlink,
THEN the autopilot plans it in its planner process while the vehicle holds, flies its first items in order,
and neither the rotor watchdog nor the stale-state failsafe ever acts (the processes' --stats at exit). No
latency is asserted: the benchmark prints those figures.
"""

from __future__ import annotations

import json

from mavlink_helpers import session_with_home, wait_position_ned
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import PX4_MISSION, MavResult, PlanItem
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

FRAME = LocalFrame(DEFAULT_ORIGIN)
SPACING_M, ALTITUDE_M = 8.0, 3.0


def lawnmower_items(count: int, hold_every: int) -> list[PlanItem]:
    """NAV_WAYPOINTs in rows of 10 along east, SPACING_M apart, at ALTITUDE_M above home (the first above it);
    a 1 s hold at every ``hold_every``-th ends a piece of the path there."""
    items = []
    for k in range(count):
        row, col = divmod(k, 10)
        east = SPACING_M * (col if row % 2 == 0 else 9 - col)
        p = FRAME.geodetic_from_enu((east, SPACING_M * row, 0.0))
        items.append(PlanItem.waypoint(p.lat_deg, p.lon_deg, ALTITUDE_M,
                                       hold_s=1.0 if (k + 1) % hold_every == 0 else 0.0))
    return items


def test_a_long_mission_in_real_time_is_planned_off_the_loop_and_flown_without_a_stop(emulator_factory, tmp_path):
    sim_stats, fcu_stats = tmp_path / "sim.json", tmp_path / "fcu.json"
    vehicle = emulator_factory(lockstep=False, start="0,0,0", sim_args=("--stats", str(sim_stats)),
                               fcu_args=("--stats", str(fcu_stats)))
    with session_with_home(vehicle) as session:
        link = session.link
        assert link.param_set("MIS_DURATION", 60.0).accepted
        link.upload_mission(lawnmower_items(40, hold_every=16))
        with link.subscribe("MISSION_ITEM_REACHED") as reached:
            assert link.arm() == MavResult.ACCEPTED
            assert link.start_mission() == MavResult.ACCEPTED
            link.wait_mode(PX4_MISSION, 2.0)
            # THEN its first items are reached in order (vehicle time ~7 s; wall bounds for a loaded machine)
            link.wait_for("MISSION_CURRENT", lambda m: m.seq >= 4, 40.0, what="item 4 current")
            seqs = [s.msg.seq for s in reached.drain()]
        assert seqs[:4] == [0, 1, 2, 3], f"MISSION_ITEM_REACHED in order, got {seqs}"
        wait_position_ned(link, (None, None, -ALTITUDE_M), 1.0, timeout_s=5.0)  # in the air, at the mission's height
        texts = [t.text for t in link.statustexts()]
    logs = vehicle.logs()
    vehicle.stop()
    # AND it was planned off the loop, and the commands never stopped on either side
    assert "mission planned off the loop" in logs, vehicle.log_tail()
    assert not [t for t in texts if "Mission plan failed" in t or "Failsafe" in t], texts
    sim, fcu = json.loads(sim_stats.read_text()), json.loads(fcu_stats.read_text())
    assert sim["vehicles"]["0"]["command_losses"] == 0, "the vehicle's rotor watchdog stopped the rotors"
    assert fcu["state_losses"] == 0, "the autopilot's stale-state failsafe stopped its commands"
    assert fcu["mission_planner"]["delivered"] >= 1 and fcu["mission_planner"]["restarts"] == 0


def _start_the_long_mission_in_lockstep(vehicle) -> None:
    """48 waypoints in pieces of 16 with MIS_DURATION set, armed and started, flown to item 1. In lockstep the
    tick that takes MISSION_START plans the path, so its COMMAND_ACK comes after the plan: a longer wait than a
    client's default 0.5 s."""
    with session_with_home(vehicle) as session:
        link = session.link
        assert link.param_set("MIS_DURATION", 72.0).accepted
        link.upload_mission(lawnmower_items(48, hold_every=16))
        assert link.arm() == MavResult.ACCEPTED
        assert link.command(mavlink.MAV_CMD_MISSION_START, 0.0, 0.0, timeout_s=10.0, retries=1) == MavResult.ACCEPTED
        link.wait_for("MISSION_CURRENT", lambda m: m.seq >= 1, 60.0, what="item 1 current")


def test_a_long_plan_in_a_lockstep_tick_is_waited_for_as_the_autopilot_says_it_is_busy(emulator_factory, tmp_path):
    # GIVEN a lockstep emulator (the plan is made in the tick, bit for bit as in-process) and 48 waypoints whose
    # holds split them into three pieces of 16 segments: about 0.9 s of CPU on a quiet machine here, past the
    # 0.5 s of wall time a vehicle waits for a silent autopilot before it free-runs (sim/node.py lockstep_wait_s)
    sim_stats, fcu_stats = tmp_path / "sim.json", tmp_path / "fcu.json"
    vehicle = emulator_factory(lockstep=True, start="0,0,0", sim_args=("--stats", str(sim_stats)),
                               fcu_args=("--stats", str(fcu_stats)))
    # WHEN the mission starts
    _start_the_long_mission_in_lockstep(vehicle)
    logs = vehicle.logs()
    vehicle.stop()
    # THEN the autopilot said it was still at work while it planned, the vehicle waited for that tick past its
    # bound, it never free-ran, and the autopilot did not take its own long tick for the vehicle's silence
    sim, fcu = json.loads(sim_stats.read_text()), json.loads(fcu_stats.read_text())
    assert fcu["busy_sent"] >= 1, "no BUSY sent: the plan took less than BUSY_PERIOD_S"
    assert sim["vehicles"]["0"]["busy_waits"] >= 1, vehicle.log_tail()
    assert "the autopilot saying it was still at work" in logs
    assert "free-running" not in logs, vehicle.log_tail()
    assert sim["vehicles"]["0"]["command_losses"] == 0 and fcu["state_losses"] == 0
    assert "Failsafe" not in logs, vehicle.log_tail()


def test_a_long_plan_in_a_lockstep_fleet_autopilot_is_waited_for_too(emulator_factory, tmp_path):
    # GIVEN two vehicles in lockstep in one process pair (one vehicle process stepping both, one autopilot process
    # answering both with one rotor batch), and vehicle 0's long mission planned in its tick as above
    vehicle = emulator_factory(lockstep=True, vehicles=2, vehicles_per_process=2, start="0,0,0",
                               sim_args=("--stats", str(tmp_path / "sim-{instance}.json")),
                               fcu_args=("--stats", str(tmp_path / "fcu-{instance}.json")))
    # WHEN its mission starts
    _start_the_long_mission_in_lockstep(vehicle)
    logs = vehicle.logs()
    vehicle.stop()
    # THEN the autopilot process said it was busy, the vehicle process waited for both vehicles' tick past its
    # bound, and neither vehicle free-ran
    (sim_path,), (fcu_path,) = sorted(tmp_path.glob("sim-*.json")), sorted(tmp_path.glob("fcu-*.json"))
    sim, fcu = json.loads(sim_path.read_text()), json.loads(fcu_path.read_text())
    assert fcu["busy_sent"] >= 1, "no BUSY sent: the plan took less than BUSY_PERIOD_S"
    assert sim["vehicles"]["0"]["busy_waits"] >= 1, vehicle.log_tail()
    assert "free-running" not in logs, vehicle.log_tail()
    assert all(v["command_losses"] == 0 for v in sim["vehicles"].values())
