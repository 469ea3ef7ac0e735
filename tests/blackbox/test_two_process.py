"""The vehicle and the autopilot as two real processes over real zenoh sessions (loopback only).

Every test gets its processes from the plugin's ``emulator_factory`` (free ports, ended and checked
for leftovers even when it fails), flying the paper's reference (``scripted``), without MAVLink
unless a test waits on the vehicle's clock through it. ``launch=False``: the test starts the
processes itself, in the order it wants. Lockstep results are compared with the in-process runner
bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mavlink_helpers import link_to, wait_vehicle_time, wait_vehicle_time_reaches

from bus import local_link
from gcs_tools.sitl.launcher import Emulator
from gcs_tools.sitl.pytest_plugin import EmulatedVehicle
from gcs_tools.studies.closed_loop import flight_setup, fly
from quadrotor.scenario import CASE_I, CASE_II, Scenario
from sim.node import read_trace

SHORT_S = 2.0
ZENOH_MATCH_TIMEOUT_S = 5.0


@pytest.fixture
def scripted(emulator_factory):
    """``scripted(**options)``: an emulator flying the paper's reference from t = 0; not started, no MAVLink
    unless the options say so."""
    def make(**options) -> EmulatedVehicle:
        return emulator_factory(**{"scripted": "paper", "mavlink": False, "launch": False, **options})

    return make


def in_process(controller: str, case: Scenario, duration_s: float):
    return fly(controller, dataclasses.replace(flight_setup(case), duration_s=duration_s), record=True)


def wait_exit(emulator: Emulator, module: str, timeout_s: float = 60.0) -> None:
    """Every ``module`` process of ``emulator`` has exited (a vehicle with ``duration_s`` ends by itself)."""
    deadline = time.monotonic() + timeout_s
    for child in emulator.children:
        if child.name == module:
            child.process.wait(max(deadline - time.monotonic(), 0.1))


def assert_equal_to_in_process(trace_path: Path, controller: str, case: Scenario, duration_s: float) -> None:
    ticks, final = read_trace(trace_path)
    ref = in_process(controller, case, duration_s)
    fs = ref.final_state
    np.testing.assert_array_equal(ticks.position_m, ref.record.position_m)  # every tick, bit for bit
    for vector, expected in (("position_m", fs.position_m), ("velocity_m_s", fs.velocity_m_s),
                             ("attitude_wxyz", fs.attitude), ("body_rate_rad_s", fs.body_rate_rad_s)):
        np.testing.assert_array_equal(final.vector(vector)[0], np.array(expected), err_msg=vector)


@pytest.mark.parametrize("link", ["local", "zenoh"])
def test_lockstep_over_the_bus_equals_the_in_process_flight(scripted, tmp_path: Path, link: str) -> None:
    # GIVEN the vehicle (case ii: disturbance and parameter error) and the hybrid autopilot in lockstep, handing
    # the ticks over the local link (a unix socket, the default on one host) or over zenoh only
    trace, stats = tmp_path / "trace.npz", tmp_path / "sim.json"
    vehicle = scripted(lockstep=True, disturbance="case-ii", duration_s=SHORT_S,
                       sim_args=("--trace", str(trace), "--stats", str(stats)), fcu_args=("--lockstep-link", link))
    emu = vehicle.process
    emu.start()
    # WHEN the vehicle has flown the first seconds of the paper mission
    wait_exit(emu, "sim")
    # THEN every tick's state is the in-process runner's, bit for bit
    assert_equal_to_in_process(trace, "hybrid", CASE_II, SHORT_S)
    # AND the ticks went where asked: all but the first (found over zenoh) on the local link, or none
    on_link = json.loads(stats.read_text())["vehicles"]["0"]["local_link_ticks"]
    fcu_log = (vehicle.log_dir / "fcu-0.log").read_text()
    if link == "local":
        assert round(SHORT_S * 500) - 5 <= on_link <= round(SHORT_S * 500)
        assert "lockstep hand-over on the local link" in fcu_log
        # in its shared-memory rings where both processes spin (two cores) and bus._cring is built
        rings = local_link.rings_available(local_link.default_spin_s())
        assert ("in its shared-memory rings" if rings else "on its socket") in (vehicle.log_dir / "sim-0.log").read_text()
    else:
        assert on_link == 0 and "local link" not in fcu_log


def test_a_killed_autopilot_on_the_local_link_is_waited_for_again_on_a_new_link(scripted, tmp_path: Path) -> None:
    # GIVEN one vehicle and its autopilot in lockstep paced at real time, on the local link
    duration_s = 6.0  # vehicle time: room for a restart that takes seconds on a loaded machine
    trace, stats = tmp_path / "trace.npz", tmp_path / "sim.json"
    vehicle = scripted(lockstep=True, speed=1.0, duration_s=duration_s, sim_args=("--trace", str(trace), "--stats",
                                                                                  str(stats)))
    emu = vehicle.process
    sim_log = vehicle.log_dir / "sim-0.log"

    def wait_log(text: str, count: int = 1, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            log = sim_log.read_text() if sim_log.exists() else ""
            if log.count(text) >= count:
                return log
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not {count} time(s) in the vehicle's log:\n{log}")

    emu.start()
    wait_log("autopilot connected on the local link")
    time.sleep(1.0)  # in flight
    # WHEN the autopilot is killed (-9) in flight and started again at once
    emu.kill("fcu", 0)
    emu.spawn("fcu", 0)
    # THEN the vehicle saw the link lost, went on over zenoh, and took the new autopilot's link
    log = wait_log("autopilot connected on the local link", count=2)
    assert "local link to the autopilot lost" in log
    wait_log("autopilot answering again")
    wait_exit(emu, "sim")
    ticks, _ = read_trace(trace)
    assert len(ticks) == round(duration_s * 500)
    assert np.all(ticks.rotor_speed_rad_s[-10:] > 0.0), "not commanded again after the autopilot restarted"
    assert "lockstep hand-over on the local link" in (vehicle.log_dir / "fcu-0.log").read_text()
    # AND the new autopilot's answers came on the new link
    assert json.loads(stats.read_text())["vehicles"]["0"]["local_link_ticks"] > 500
    # AND a SIGTERM ends the autopilot at once, on its link without a vehicle, by itself
    emu.stop(grace_s=5.0)
    assert [c.process.returncode for c in emu.children if c.name == "fcu"] == [-9, 0]


def stats_of(path: Path) -> dict:
    return json.loads(path.read_text())


TICKS_SHORT = int(SHORT_S * 500)  # the attitude rate's ticks in SHORT_S


def test_a_fleet_of_four_in_lockstep_on_one_clock_equals_the_in_process_flights(scripted, tmp_path: Path) -> None:
    # GIVEN four vehicles in one vehicle process and their autopilots in one autopilot process, lockstep, case (ii)
    emu = scripted(vehicles=4, vehicles_per_process=4, lockstep=True, disturbance="case-ii", duration_s=SHORT_S,
                   sim_args=("--trace", str(tmp_path / "trace-{instance}.npz"), "--stats", str(tmp_path / "sim.json")),
                   fcu_args=("--stats", str(tmp_path / "fcu.json"))).process
    # WHEN they fly the paper's reference together, on one clock
    emu.start()
    wait_exit(emu, "sim")
    emu.stop(grace_s=5.0)  # the autopilot process writes its figures on the way out
    # THEN two processes served the four
    assert [(c.name, c.instances) for c in emu.children] == [("sim", (0, 1, 2, 3)), ("fcu", (0, 1, 2, 3))]
    # THEN every tick of every vehicle is the in-process runner's, bit for bit
    for i in range(4):
        assert_equal_to_in_process(tmp_path / f"trace-{i}.npz", "hybrid", CASE_II, SHORT_S)
    # THEN they exchanged one batch per direction per tick (and a sensor batch every 5th), no per-vehicle state
    sim, fcu = stats_of(tmp_path / "sim.json"), stats_of(tmp_path / "fcu.json")
    assert all(v["states_put"] == 0 for v in sim["vehicles"].values()), sim["vehicles"]
    assert TICKS_SHORT <= sim["fleet"]["batches_received"] <= TICKS_SHORT + 10, sim["fleet"]
    # (the sensors of a sensor tick go after its state: the flight ends before the state, and so the sensors, of the
    # last tick, 1000)
    sent = TICKS_SHORT + TICKS_SHORT // 5 - 1
    assert sent <= sim["fleet"]["batches_sent"] <= sent + 10, sim["fleet"]
    assert fcu["fleet"]["batches_sent"] == sim["fleet"]["batches_received"], (fcu["fleet"], sim["fleet"])
    assert fcu["fleet"]["batches_rejected"] == 0 and fcu["ignored"] == 0 and fcu["rejected"] == 0


def test_an_autopilot_process_of_several_flies_vehicles_of_single_vehicle_processes(scripted, tmp_path: Path) -> None:
    # GIVEN two single-vehicle vehicle processes (0 and 1) and one autopilot process serving both, lockstep
    singles = scripted(vehicles=2, vehicles_per_process=1, lockstep=True, duration_s=SHORT_S,
                       sim_args=("--trace", str(tmp_path / "trace-{instance}.npz"),
                                 "--stats", str(tmp_path / "sim-{instance}.json"))).process
    base = singles.options.zenoh_base_port
    pair = Emulator(dataclasses.replace(singles.options, vehicles_per_process=2,
                                        fcu_args=("--zenoh-port", f"{base},{base + 1}",
                                                  "--stats", str(tmp_path / "fcu.json"))), singles.environment)
    try:
        singles.spawn("sim", 0)
        singles.spawn("sim", 1)
        pair.spawn("fcu", 0)
        assert [c.instances for c in singles.children + pair.children] == [(0,), (1,), (0, 1)]
        # WHEN they fly the paper's reference
        wait_exit(singles, "sim")
    finally:
        pair.stop(grace_s=5.0)
    # THEN each vehicle flew the in-process flight, bit for bit, its states in batches of one
    for i in range(2):
        assert_equal_to_in_process(tmp_path / f"trace-{i}.npz", "hybrid", CASE_I, SHORT_S)
        sim = stats_of(tmp_path / f"sim-{i}.json")
        assert sim["vehicles"][str(i)]["states_put"] == 0 and sim["fleet"]["batches_received"] >= TICKS_SHORT
    fcu = stats_of(tmp_path / "fcu.json")
    assert fcu["fleet"]["batches_sent"] >= 2 * TICKS_SHORT and fcu["ignored"] == 0


def test_a_single_vehicle_autopilot_flies_one_vehicle_of_a_fleet_process(scripted, tmp_path: Path) -> None:
    # GIVEN one vehicle process of four vehicles; vehicles 0-2 served by one autopilot process (hybrid),
    # vehicle 3 by an autopilot process of its own (pid): the keys quad/<i>/... are the contract
    fleet = scripted(vehicles=4, vehicles_per_process=4, lockstep=True, duration_s=SHORT_S,
                     sim_args=("--trace", str(tmp_path / "trace-{instance}.npz"),
                               "--stats", str(tmp_path / "sim.json"))).process
    base = fleet.options.zenoh_base_port
    three = Emulator(dataclasses.replace(fleet.options, vehicles=3), fleet.environment)
    alone = Emulator(dataclasses.replace(fleet.options, vehicles=1, first_instance=3, controller="pid"),
                     fleet.environment)
    try:
        fleet.spawn("sim", 0)
        three.spawn("fcu", 0)
        alone.spawn("fcu", 3)
        wait_exit(fleet, "sim")
        # THEN the single-vehicle autopilot connected to its vehicle's own port of the fleet process
        assert f"--zenoh-port {base + 3}" in " ".join(alone.command("fcu", 3))
        assert [c.instances for c in three.children + alone.children] == [(0, 1, 2), (3,)]
    finally:
        three.stop()
        alone.stop()
    # THEN each vehicle flew its own autopilot's flight, bit for bit
    for i in range(3):
        assert_equal_to_in_process(tmp_path / f"trace-{i}.npz", "hybrid", CASE_I, SHORT_S)
    assert_equal_to_in_process(tmp_path / "trace-3.npz", "pid", CASE_I, SHORT_S)
    # THEN vehicle 3's states went on its own route only (its key, then its local link once its single-vehicle
    # autopilot connected there), the others' in the batches only (never on their links)
    sim = stats_of(tmp_path / "sim.json")
    assert [sim["vehicles"][str(i)]["states_put"] for i in range(3)] == [0, 0, 0]
    assert [sim["vehicles"][str(i)]["local_link_ticks"] for i in range(3)] == [0, 0, 0]
    own = sim["vehicles"]["3"]
    assert TICKS_SHORT <= own["states_put"] + own["local_link_ticks"] <= TICKS_SHORT + 10
    assert own["local_link_ticks"] > 0
    assert sim["fleet"]["batches_received"] >= TICKS_SHORT


@pytest.mark.slow
def test_in_a_lockstep_fleet_a_killed_autopilot_is_not_waited_for_and_is_again_once_restarted(scripted,
                                                                                             tmp_path: Path) -> None:
    # GIVEN a fleet process of four vehicles paced at real time; vehicle 3's autopilot a process of its own
    duration_s = 8.0  # vehicle time: room for a restart that takes seconds on a loaded machine
    fleet = scripted(vehicles=4, vehicles_per_process=4, lockstep=True, speed=1.0, duration_s=duration_s,
                     sim_args=("--trace", str(tmp_path / "trace-{instance}.npz"))).process
    three = Emulator(dataclasses.replace(fleet.options, vehicles=3), fleet.environment)
    alone = Emulator(dataclasses.replace(fleet.options, vehicles=1, first_instance=3), fleet.environment)
    sim_log = fleet.options.log_dir / "sim-0-3.log"

    def wait_log(text: str, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            log = sim_log.read_text() if sim_log.exists() else ""
            if text in log:
                return log
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not in the vehicle process's log:\n{log}")

    try:
        fleet.spawn("sim", 0)
        three.spawn("fcu", 0)
        alone.spawn("fcu", 3)
        wait_log("lockstep running")
        time.sleep(1.0)  # in flight (paced: vehicle time runs at most as fast as the wall clock)
        # WHEN vehicle 3's autopilot is killed (-9) in flight and started again at once
        alone.kill("fcu", 3)
        alone.spawn("fcu", 3)
        log = wait_log("sim[3] INFO autopilot answering again")
        wait_exit(fleet, "sim")
    finally:
        three.stop()
        alone.stop()
    # THEN the other three went on in lockstep: every tick still the in-process flight, bit for bit
    for i in range(3):
        assert_equal_to_in_process(tmp_path / f"trace-{i}.npz", "hybrid", CASE_I, duration_s)
    # THEN vehicle 3 was stepped on the same clock; from the tick its autopilot did not answer, its last command
    # held for at most 100 ms of vehicle time, then its rotors stopped until the new autopilot answered
    ticks, _ = read_trace(tmp_path / "trace-3.npz")
    t, commands = ticks.t_s, ticks.rotor_speed_rad_s
    assert len(ticks) == round(duration_s * 500)
    unanswered = int(re.search(r"sim\[3\] WARNING autopilot did not answer tick (\d+)", log).group(1))
    stopped = unanswered + int(np.argmax(np.all(commands[unanswered:] == 0.0, axis=1)))
    assert np.all(commands[stopped] == 0.0) and 0.0 < t[stopped] - t[unanswered - 1] <= 0.1
    resumed = stopped + int(np.argmax(np.any(commands[stopped:] != 0.0, axis=1)))
    assert resumed > stopped and np.all(commands[stopped:resumed] == 0.0)
    assert np.all(commands[-10:] > 0.0), "vehicle 3 not commanded again after its autopilot restarted"


def test_on_the_local_link_silence_is_reported_each_way_and_the_link_goes_on_after_it(scripted,
                                                                                        tmp_path: Path) -> None:
    import os
    import signal

    # GIVEN one vehicle and its autopilot in lockstep paced at real time, on the local link
    duration_s = 8.0
    trace, stats = tmp_path / "trace.npz", tmp_path / "sim.json"
    vehicle = scripted(lockstep=True, speed=1.0, duration_s=duration_s, sim_args=("--trace", str(trace), "--stats",
                                                                                  str(stats)))
    emu = vehicle.process
    logs = {"sim": vehicle.log_dir / "sim-0.log", "fcu": vehicle.log_dir / "fcu-0.log"}

    def wait_log(module: str, text: str, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if logs[module].exists() and text in logs[module].read_text():
                return
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not in the {module} log:\n{logs[module].read_text()}")

    def pause(module: str, seconds: float) -> None:
        pid = next(c.process.pid for c in emu.children if c.name == module)
        os.killpg(pid, signal.SIGSTOP)
        time.sleep(seconds)
        os.killpg(pid, signal.SIGCONT)

    emu.start()
    wait_log("sim", "autopilot connected on the local link")
    # WHEN the vehicle stops for 1.5 s (SIGSTOP) and goes on
    pause("sim", 1.5)
    # THEN the autopilot said it had no vehicle state, and that it is back
    wait_log("fcu", "no vehicle state for")
    wait_log("fcu", "vehicle state back")
    # WHEN the autopilot stops for 1.5 s and goes on
    pause("fcu", 1.5)
    # THEN the vehicle did not wait for it past lockstep_wait_s, and waited for it again once it answered
    wait_log("sim", "did not answer tick")
    wait_log("sim", "autopilot answering again")
    wait_exit(emu, "sim")
    # AND the link carried the ticks throughout (lost only when the vehicle ended), the flight commanded to its end
    assert "lost" not in logs["sim"].read_text()
    fcu_log = logs["fcu"].read_text()
    assert fcu_log.count("lost") <= 1 and "lockstep over zenoh" not in fcu_log
    assert json.loads(stats.read_text())["vehicles"]["0"]["local_link_ticks"] >= round(duration_s * 500) - 5
    ticks, _ = read_trace(trace)
    assert len(ticks) == round(duration_s * 500) and np.all(ticks.rotor_speed_rad_s[-10:] > 0.0)


def test_the_vehicle_told_case_ii_on_its_own_command_line_flies_the_in_process_case_ii(scripted,
                                                                                        tmp_path: Path) -> None:
    # GIVEN the vehicle started with nothing but `python -m sim --disturbance case-ii` (the launcher's own case
    # option left at none: the last --disturbance wins), the hybrid autopilot in lockstep
    trace = tmp_path / "trace.npz"
    emu = scripted(lockstep=True, duration_s=SHORT_S,
                   sim_args=("--disturbance", CASE_II.name, "--trace", str(trace))).process
    emu.start()
    # WHEN it has flown the first seconds of the paper mission
    wait_exit(emu, "sim")
    # THEN it flew case (ii) as compare, tune and the fixture fly it: the disturbance AND the heavier vehicle
    assert_equal_to_in_process(trace, "hybrid", CASE_II, SHORT_S)


def test_start_order_does_not_matter(scripted, tmp_path: Path) -> None:
    # GIVEN the autopilot up (it says READY before any vehicle state) before the vehicle is started
    trace = tmp_path / "trace.npz"
    emu = scripted(lockstep=True, duration_s=SHORT_S, sim_args=("--trace", str(trace))).process
    autopilot = emu.spawn("fcu", 0)
    assert autopilot.ready.wait(20.0), "the autopilot did not say READY"
    emu.spawn("sim", 0)
    # WHEN the flight completes
    wait_exit(emu, "sim")
    # THEN it is the same flight as with the vehicle first (the vehicle waits at t = 0 for its autopilot)
    assert_equal_to_in_process(trace, "hybrid", CASE_I, SHORT_S)


def test_two_vehicles_at_once_stay_independent(scripted, tmp_path: Path) -> None:
    # GIVEN two vehicles with different controllers, each with its own keys and port and its own pair of processes
    emu = scripted(vehicles=2, vehicles_per_process=1, lockstep=True, duration_s=SHORT_S,
                   sim_args=("--trace", str(tmp_path / "trace-{instance}.npz"))).process
    emu.spawn("sim", 0)
    emu.spawn("fcu", 0)
    emu.options = dataclasses.replace(emu.options, controller="pid")
    emu.spawn("sim", 1)
    emu.spawn("fcu", 1)
    wait_exit(emu, "sim")
    # THEN each flew exactly its own controller's flight
    assert_equal_to_in_process(tmp_path / "trace-0.npz", "hybrid", CASE_I, SHORT_S)
    assert_equal_to_in_process(tmp_path / "trace-1.npz", "pid", CASE_I, SHORT_S)


def test_killing_the_autopilot_stops_the_rotors_within_100_ms_of_vehicle_time(scripted, tmp_path: Path) -> None:
    # GIVEN a lockstep flight paced at real time
    trace = tmp_path / "trace.npz"
    vehicle = scripted(lockstep=True, speed=1.0, duration_s=4.0, sim_args=("--trace", str(trace)), mavlink=True,
                       launch=True)
    emu = vehicle.process
    # WHEN the autopilot is killed (-9) in flight, 1.5 s into it (vehicle time)
    with link_to(vehicle) as link:
        wait_vehicle_time_reaches(link, 1.5)
    emu.kill("fcu", 0)
    wait_exit(emu, "sim")
    # THEN the vehicle applied its last command for at most 100 ms of vehicle time, then stopped the rotors
    ticks, _ = read_trace(trace)
    t, commands = ticks.t_s, ticks.rotor_speed_rad_s
    changed = np.flatnonzero(np.any(np.diff(commands, axis=0) != 0.0, axis=1))
    stopped = np.flatnonzero(np.all(commands == 0.0, axis=1) & (t > 0.5))
    assert len(stopped) > 0, "rotors never stopped"
    last_command_t = t[changed[changed < stopped[0]][-1]]
    assert 0.0 < t[stopped[0]] - last_command_t <= 0.1
    assert np.all(commands[stopped[0]:] == 0.0)  # and stay stopped


def test_the_autopilot_survives_a_vehicle_restart(scripted, tmp_path: Path) -> None:
    # GIVEN a lockstep flight paced at real time, 1 s into it (vehicle time)
    vehicle = scripted(lockstep=True, speed=1.0, mavlink=True, launch=True)
    emu = vehicle.process
    with link_to(vehicle) as link:
        wait_vehicle_time_reaches(link, 1.0)
    fcu = next(c for c in emu.children if c.name == "fcu")
    # WHEN the vehicle is killed (-9: kill() returns once it has exited) and started again
    emu.kill("sim", 0)
    trace = tmp_path / "after.npz"
    emu.options = dataclasses.replace(emu.options, duration_s=1.0, sim_args=("--trace", str(trace)))
    emu.spawn("sim", 0)
    wait_exit(emu, "sim")
    # THEN the same autopilot process answered the new vehicle from its first tick: it flew the
    # mission's start again, as an autopilot started fresh would (the loop was reset)
    assert fcu.process.poll() is None
    log = (vehicle.log_dir / "fcu-0.log").read_text()
    assert "vehicle restarted, autopilot reset" in log
    # AND it handed the ticks over the new vehicle's local link (the old one lost with its vehicle)
    assert "local link" in log and log.count("lockstep hand-over on the local link") >= 2, log
    ticks, _ = read_trace(trace)
    assert len(ticks) == 500 and np.all(ticks.rotor_speed_rad_s[5:] > 0.0)  # commanded throughout


def test_real_time_flight_and_clean_shutdown(scripted, tmp_path: Path) -> None:
    # GIVEN the two processes in real time (each on its own deadline scheduler), 2 s into the flight
    trace = tmp_path / "trace.npz"
    vehicle = scripted(lockstep=False, sim_args=("--trace", str(trace)), mavlink=True, launch=True)
    emu = vehicle.process
    with link_to(vehicle) as link:
        wait_vehicle_time_reaches(link, 2.0)
        # and 1 s of the autopilot's: the vehicle's clock starts with its process, and on a loaded machine the
        # autopilot's may start seconds later (seen: it had ticked 3 times when the test stopped them)
        wait_vehicle_time(link, 1.0)
    # WHEN they are asked to stop (SIGTERM to each process group)
    emu.stop(grace_s=5.0)
    # THEN both exited by themselves (exit code 0, not killed), leaving nothing behind
    assert [c.process.returncode for c in emu.children] == [0, 0]
    # AND the autopilot commanded the rotors and the vehicle left the ground along the mission
    ticks, _ = read_trace(trace)
    assert len(ticks) > 500
    assert np.all(ticks.rotor_speed_rad_s[-100:] > 0.0)
    assert ticks.z_m[-1] > 0.05  # it took off (the mission climbs from r1)


def test_a_real_time_fleet_process_pair_flies_every_vehicle(scripted, tmp_path: Path) -> None:
    # GIVEN three vehicles in one vehicle process and one autopilot process, in real time, 4 s of vehicle time
    # (the vehicles' clock starts with their process: room for an autopilot process that starts late)
    vehicle = scripted(vehicles=3, vehicles_per_process=3, lockstep=False, duration_s=4.0,
                       sim_args=("--trace", str(tmp_path / "trace-{instance}.npz")), launch=True)
    emu = vehicle.process
    # WHEN the vehicle process ends its flight and the autopilot process is stopped
    wait_exit(emu, "sim")
    emu.stop(grace_s=5.0)
    # THEN both exited by themselves, and every vehicle was commanded on one clock and left the ground
    assert [c.process.returncode for c in emu.children] == [0, 0]
    for i in range(3):
        ticks, _ = read_trace(tmp_path / f"trace-{i}.npz")
        assert len(ticks) == 2000
        assert np.all(ticks.rotor_speed_rad_s[-100:] > 0.0), i
        assert ticks.z_m[-1] > 0.05, i


def test_the_disturbance_can_be_set_over_the_bus(scripted, tmp_path: Path) -> None:
    import json

    import zenoh

    from bus import wire
    from bus.session import VehicleKeys, loopback_config
    from quadrotor.vec import Vec3

    # GIVEN a vehicle flying in lockstep paced at real time, and a third session on its port
    trace = tmp_path / "trace.npz"
    vehicle = scripted(lockstep=True, speed=1.0, duration_s=2.0, sim_args=("--trace", str(trace)), launch=True)
    emu = vehicle.process
    config = loopback_config([], [f"tcp/127.0.0.1:{emu.port(0)}"])
    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))) as session:
        # WHEN a ground tool publishes a disturbance sample (Eq. 30), and then a malformed one, once the
        # vehicle's subscriber matches (a sample put before would reach nobody)
        pub = session.declare_publisher(VehicleKeys(0).disturbance)
        matched = threading.Event()
        listener = pub.declare_matching_listener(lambda status: status.matching and matched.set())
        if pub.matching_status.matching:  # matched before the listener was there
            matched.set()
        assert matched.wait(ZENOH_MATCH_TIMEOUT_S), "the vehicle's disturbance subscriber never matched"
        listener.undeclare()
        pub.put(wire.encode_disturbance(1, 0.0, Vec3(0.0, 0.0, -3.0), Vec3(0.0, 0.0, 0.0), 1.0, 0.0))
        pub.put(b"\x51\x01\x03garbage")
        wait_exit(emu, "sim")
    # THEN the vehicle took the first, said so, and rejected the second keeping the first
    log = (vehicle.log_dir / "sim-0.log").read_text()
    assert "disturbance set at t = " in log
    assert "rejected a disturbance sample" in log
    # AND its flight is no longer the undisturbed one
    clean = in_process("hybrid", CASE_I, 2.0)
    assert not np.array_equal(read_trace(trace)[1].position_m[0], np.array(clean.final_state.position_m))


def test_a_malformed_rotor_batch_or_entry_is_rejected_and_the_fleet_flies_on_bit_for_bit(scripted,
                                                                                          tmp_path: Path) -> None:
    import zenoh

    from bus import wire
    from bus.session import FleetKeys, loopback_config

    # GIVEN two vehicles in one vehicle process and one autopilot process, lockstep paced at real time, and a
    # third session on the vehicle process's port
    vehicle = scripted(vehicles=2, vehicles_per_process=2, lockstep=True, speed=1.0, duration_s=SHORT_S,
                       sim_args=("--trace", str(tmp_path / "trace-{instance}.npz"),
                                 "--stats", str(tmp_path / "sim.json")), launch=True)
    emu = vehicle.process
    config = loopback_config([], [f"tcp/127.0.0.1:{emu.port(0)}"])
    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))) as session:
        # WHEN it puts on the process's rotor batch key a batch that is garbage, then a batch whose entry for
        # vehicle 1 has a NaN (once the vehicle process's subscriber matches)
        pub = session.declare_publisher(FleetKeys(0).rotors)
        matched = threading.Event()
        listener = pub.declare_matching_listener(lambda status: status.matching and matched.set())
        if pub.matching_status.matching:
            matched.set()
        assert matched.wait(ZENOH_MATCH_TIMEOUT_S), "the vehicle process's rotor batch subscriber never matched"
        listener.undeclare()
        pub.put(b"\x51\x01\x07garbage")
        bad = bytearray(wire.encode_rotors(0, 0.0, (1.0, 1.0, 1.0, 1.0)))
        bad[-8:] = struct.pack("<d", math.nan)
        pub.put(wire.encode_batch(wire.Kind.ROTOR_BATCH, [(1, bytes(bad))]))
        wait_exit(emu, "sim")
    # THEN the vehicle process rejected both, the batch whole and the entry alone, saying so
    log = (vehicle.log_dir / "sim-0-1.log").read_text()
    assert "rejected a rotor batch" in log and "rejected a rotor sample" in log
    stats = json.loads((tmp_path / "sim.json").read_text())
    assert stats["fleet"]["batches_rejected"] == 1 and stats["vehicles"]["1"]["rejected"] == 1
    # THEN neither changed a command: both vehicles flew the in-process flight, bit for bit
    for i in range(2):
        assert_equal_to_in_process(tmp_path / f"trace-{i}.npz", "hybrid", CASE_I, SHORT_S)
