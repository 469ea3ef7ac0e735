"""A fleet over MAVLink: four vehicles in one vehicle process and one autopilot process, each reached on its own
port with its own system id, each flying a mission of its own to its landing.

GIVEN the plugin's emulator with ``vehicles=4, vehicles_per_process=4`` (lockstep paced at twice real time,
so four ground-station clients in this process keep up on a loaded machine), WHEN a client per vehicle
uploads a mission (its own altitude and its own waypoint), arms and starts it, THEN every vehicle flies its
own mission, lands and disarms; the autopilot heard on a vehicle's port is that vehicle's (system id 1 + i).
"""

from __future__ import annotations

import threading
import time

import pytest

from gcs_tools.client import PlanItem, connect
from gcs_tools.client.cli import fly_mission
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

VEHICLES = 4
START_ENU_M = (0.0, 0.0, 0.0)


def mission_of(instance: int) -> list[PlanItem]:
    """Vehicle ``instance``'s own mission: take off to 2 + instance m, fly 3 + instance m north, land there."""
    frame = LocalFrame(DEFAULT_ORIGIN)
    home = frame.geodetic_from_enu(START_ENU_M)
    north = frame.geodetic_from_enu((0.0, 3.0 + instance, 0.0))
    altitude_m = 2.0 + instance
    return [PlanItem.takeoff(home.lat_deg, home.lon_deg, altitude_m),
            PlanItem.waypoint(north.lat_deg, north.lon_deg, altitude_m),
            PlanItem.land(north.lat_deg, north.lon_deg)]


@pytest.mark.slow
def test_four_vehicles_of_one_process_pair_each_fly_their_own_mission_to_the_ground(emulator_factory):
    fleet = emulator_factory(vehicles=VEHICLES, vehicles_per_process=VEHICLES, speed=2.0,
                             start=",".join(str(v) for v in START_ENU_M))
    assert [(c.name, c.instances) for c in fleet.process.children] == [("sim", (0, 1, 2, 3)), ("fcu", (0, 1, 2, 3))]
    results: dict[int, object] = {}

    def fly(instance: int) -> None:
        try:
            # attached to whichever autopilot speaks on this port first
            with connect(fleet.process.mavlink_url(instance), timeout_s=20.0) as link:
                heard = link.target_system
                assert link.param_set("MIS_DURATION", 0.0).accepted  # timed by the cruise speed: a short flight
                summary, messages = fly_mission(link, mission_of(instance), timeout_s=120.0, progress=False)
                results[instance] = (heard, messages)
        except BaseException as exc:  # reported by the main thread
            results[instance] = exc

    # WHEN each vehicle's ground station flies that vehicle's mission, all at once
    threads = [threading.Thread(target=fly, args=(i,), name=f"gcs-{i}") for i in range(VEHICLES)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(180.0)
    failed = {i: r for i, r in results.items() if isinstance(r, BaseException)}
    assert not failed and len(results) == VEHICLES, f"{failed}\n{fleet.log_tail()}"
    for instance, (heard, messages) in results.items():
        # THEN the autopilot on its port was its own, system id 1 + instance
        assert heard == 1 + instance
        # THEN it reached each of its items and flew at its own altitude to its own waypoint (NED: z down)
        reached = sorted({m.seq for m in messages if m.get_type() == "MISSION_ITEM_REACHED"})
        assert reached == [0, 1, 2], (instance, reached)
        positions = [m for m in messages if m.get_type() == "LOCAL_POSITION_NED"]
        highest_m = -min(m.z for m in positions)
        assert abs(highest_m - (2.0 + instance)) < 0.5, (instance, highest_m)
        last = positions[-1]
        assert abs(last.x - (3.0 + instance)) < 0.5 and abs(last.y) < 0.5 and abs(last.z) < 0.2, (instance, last)
        # (and it disarmed: fly_mission returns on the first disarmed heartbeat after the flight)


def test_a_real_time_fleet_of_two_process_pairs_starts_one_process_at_a_time_and_keeps_every_one(emulator_factory):
    # GIVEN two vehicles in real time, a process pair each: started in turn, each process once the one before it
    # said READY (from a thread of the launcher's, whose end would take its children with it: PR_SET_PDEATHSIG)
    fleet = emulator_factory(vehicles=2, vehicles_per_process=1, lockstep=False, scripted="paper", mavlink=False,
                             ready_timeout_s=60.0)  # four starts one after another on a loaded machine
    assert fleet.process.options.starts_in_turn()
    assert [(c.name, c.instances) for c in fleet.process.children] == [("sim", (0,)), ("fcu", (0,)), ("sim", (1,)),
                                                                      ("fcu", (1,))]
    assert all(c.ready.is_set() for c in fleet.process.children)
    # WHEN they fly for a while THEN every process still runs and no vehicle lost its autopilot
    time.sleep(1.5)
    assert [c.process.poll() for c in fleet.process.children] == [None] * 4, fleet.log_tail()
    tail = fleet.log_tail()
    assert "rotors stopped" not in tail and "not commanding" not in tail, tail
