"""How vehicles are grouped into processes and what each vehicle of a group keeps (in-process: command lines,
options, ports; nothing is started)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import pytest

from bus.process import (
    describe_instances,
    log_vehicle,
    parse_instances,
    per_instance_path,
    set_log_vehicle,
    setup_logging,
)
from fcu.__main__ import build_parser as fcu_parser
from fcu.__main__ import endpoints
from fcu.mavlink.link import Endpoint
from gcs_tools.sitl.launcher import Emulator, EmulatorOptions


@pytest.mark.parametrize(("text", "instances"), [("0-7", tuple(range(8))), ("3", (3,)), ("0,2,5", (0, 2, 5)),
                                                 ("4-5,0-1", (0, 1, 4, 5)), ("1,1,1-2", (1, 2))])
def test_vehicles_option_reads_ranges_and_lists(text: str, instances: tuple[int, ...]) -> None:
    assert parse_instances(text) == instances
    assert parse_instances(describe_instances(instances)) == instances


@pytest.mark.parametrize("text", ["", "a", "3-1", "-1", "0-", "1.5"])
def test_vehicles_option_refuses_what_is_not_a_set_of_instances(text: str) -> None:
    with pytest.raises(ValueError, match="--vehicles"):
        parse_instances(text)


def test_a_path_option_of_several_vehicles_needs_one_file_each() -> None:
    assert per_instance_path(Path("out/trace-{instance}.npz"), 3, (2, 3), "--trace") == Path("out/trace-3.npz")
    assert per_instance_path(Path("out/trace.npz"), 0, (0,), "--trace") == Path("out/trace.npz")
    with pytest.raises(ValueError, match=r"--trace out/trace.npz: with several vehicles the path needs \{instance\}"):
        per_instance_path(Path("out/trace.npz"), 0, (0, 1), "--trace")


@pytest.mark.parametrize(("vehicles", "per", "groups"), [
    (1, None, [(0,)]),
    (8, None, [tuple(range(8))]),
    (9, None, [tuple(range(5)), tuple(range(5, 9))]),  # as even as 8 per process allows
    (32, None, [tuple(range(k, k + 8)) for k in range(0, 32, 8)]),
    (5, 2, [(0, 1), (2, 3), (4,)]),
    (3, 1, [(0,), (1,), (2,)]),
])
def test_vehicles_are_grouped_into_as_few_process_pairs_as_allowed(vehicles: int, per: int | None, groups) -> None:
    assert EmulatorOptions(vehicles=vehicles, vehicles_per_process=per).groups() == groups


def test_a_group_keeps_each_vehicles_ports_system_id_and_state_directory(tmp_path: Path) -> None:
    # GIVEN four vehicles from instance 2 on, in one process pair, with their own MAVLink and state directories
    options = EmulatorOptions(vehicles=4, first_instance=2, vehicles_per_process=4, zenoh_base_port=20000,
                              gcs_base_port=0, api_base_port=30000, state_dir=tmp_path,
                              sim_args=("--trace", "t-{instance}.npz"))
    emulator = Emulator(options)
    sim, fcu = emulator.command("sim", 3), emulator.command("fcu", 5)
    # THEN one command serves the group, from any of its instances, on the first vehicle's zenoh port
    assert sim[sim.index("--vehicles") + 1] == "2-5" and sim[sim.index("--zenoh-port") + 1] == "20002"
    assert "{instance}" in sim[sim.index("--trace") + 1]  # one trace each, named by the process
    assert fcu[fcu.index("--vehicles") + 1] == "2-5"
    # THEN each autopilot keeps its own ports: the API link's of instance i, the ground station's off
    assert fcu[fcu.index("--api-port") + 1] == "30002,30003,30004,30005"
    args = fcu_parser().parse_args(fcu[3:])
    instances = parse_instances(args.vehicles)
    assert [endpoints(args, i, instances) for i in instances] == [[Endpoint("udpout", 30000 + i)] for i in instances]
    assert args.state_dir == tmp_path / "{instance}"  # the process puts each vehicle's in state_dir/<i>


def test_one_port_for_a_group_is_the_first_vehicles_and_the_ground_station_port_is_shared() -> None:
    # GIVEN an autopilot process of vehicles 0-2 with PX4 SITL's defaults and a further listening endpoint
    args = fcu_parser().parse_args(["--vehicles", "0-2", "--mavlink", "udpin:127.0.0.1:15000"])
    # THEN every vehicle sends to QGroundControl's 14550 (its system id tells them apart), to MAVSDK's 14540 + i,
    # and listens on 15000 + i
    assert [endpoints(args, i, (0, 1, 2)) for i in (0, 1, 2)] == [
        [Endpoint("udpout", 14550), Endpoint("udpout", 14540 + i), Endpoint("udpin", 15000 + i)] for i in (0, 1, 2)]
    # GIVEN a wrong number of ports THEN it is refused, saying what is wanted
    bad = argparse.Namespace(gcs_port="1,2", api_port=None, mavlink=[])
    with pytest.raises(ValueError, match="one port, or one per vehicle"):
        endpoints(bad, 0, (0, 1, 2))


def test_log_lines_name_the_vehicle_being_served(caplog: pytest.LogCaptureFixture) -> None:
    # GIVEN the logging of a process of vehicles 0-3
    root = logging.getLogger()
    handlers = list(root.handlers)
    try:
        for h in handlers:
            root.removeHandler(h)
        setup_logging("fcu", "0-3")
        set_log_vehicle(None)  # this thread serves no vehicle (an in-process flight earlier in the run may have set one)
        formatter = root.handlers[0].formatter
        field = root.handlers[0].filters[0]
        record = logging.LogRecord("fcu", logging.INFO, __file__, 1, "hello", (), None)
        # THEN a line outside any vehicle names the group, one within names the vehicle
        field.filter(record)
        assert "fcu[0-3] INFO hello" in formatter.format(record)
        with log_vehicle(2):
            field.filter(record)
        assert "fcu[2] INFO hello" in formatter.format(record)
    finally:
        for h in list(root.handlers):
            root.removeHandler(h)
        for h in handlers:
            root.addHandler(h)


def test_one_watchdog_ends_blocked_reads_on_time_even_after_it_went_idle_and_a_wildcard_says_whose() -> None:
    import json
    import threading
    import time

    import zenoh

    from bus.session import _DEADLINES, Receiver, loopback_config

    # GIVEN a session of this process alone (no endpoints) and a receiver on every vehicle's state
    with zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config([], [])))) as session:
        states = Receiver(session, "quad/*/state")
        # WHEN nothing comes THEN a blocked read ends at its timeout
        started = time.monotonic()
        assert states.recv(0.05) is None
        assert 0.045 <= time.monotonic() - started < 0.5
        # WHEN no read has blocked for a while THEN the watchdog sleeps, and a read that blocks wakes it
        deadline = time.monotonic() + 2.0
        while not _DEADLINES._idle and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _DEADLINES._idle
        started = time.monotonic()
        assert states.recv_keyed(0.05) is None
        assert 0.045 <= time.monotonic() - started < 0.5
        # WHEN vehicle 3's state arrives during a read THEN it comes with its key
        publisher = session.declare_publisher("quad/3/state")
        threading.Timer(0.02, publisher.put, (b"state",)).start()
        assert states.recv_keyed(2.0) == ("quad/3/state", b"state")
        states.close()


def test_the_lockstep_pairs_of_emulators_side_by_side_are_spread_over_the_cores(monkeypatch) -> None:
    import os

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    # GIVEN two single-vehicle lockstep emulators in one process (two tests of an xdist worker, a factory's two),
    # their pairs pinned (by default they are not: each side spins on the local link instead, bus.local_link)
    options = EmulatorOptions(lockstep=True, zenoh_base_port=20000, pin_lockstep_pairs=True)
    first, second = Emulator(options), Emulator(options)
    assert "--cpu" not in Emulator(EmulatorOptions(lockstep=True, zenoh_base_port=20000)).command("sim", 0)

    def core(emulator: Emulator, module: str) -> str:
        command = emulator.command(module, 0)
        return command[command.index("--cpu") + 1]

    # THEN each pair shares a core, and the two pairs are on different cores (not both on core 0)
    assert core(first, "sim") == core(first, "fcu") and core(second, "sim") == core(second, "fcu")
    assert core(first, "sim") != core(second, "sim")
    # THEN a pair of several vehicles is not pinned: its two processes pipeline over both cores
    fleet = Emulator(EmulatorOptions(vehicles=4, lockstep=True, zenoh_base_port=20000))
    assert "--cpu" not in fleet.command("sim", 0) and "--cpu" not in fleet.command("fcu", 0)


@pytest.mark.parametrize("vehicles", [2, 8, 16])
def test_a_fleets_vehicles_start_one_a_tick_each_in_its_position_slot(vehicles: int) -> None:
    """GIVEN the vehicles of one autopilot process with their states there, some from the loop's first tick on,
    others later WHEN the real-time loop picks their first ticks (fcu.node.first_tick_now) THEN each starts in
    its slot (its index mod the position ratio), no two in one tick, and every one within two ticks a vehicle."""
    from fcu.node import first_tick_now

    slots = 5
    ready_at = {k: 0 if k % 3 else 7 for k in range(vehicles)}  # the loop tick a vehicle's state is there
    started: dict[int, int] = {}
    for tick in range(4 * vehicles + 20):
        starting = False
        for k in range(vehicles):
            if k in started or tick < ready_at[k]:
                continue
            if first_tick_now(k, tick, slots, starting):
                started[k] = tick
                starting = True
    assert sorted(started) == list(range(vehicles))
    assert all(tick % slots == k % slots for k, tick in started.items())
    assert len(set(started.values())) == vehicles  # one first tick per loop tick
    assert max(started.values()) < 7 + 2 * vehicles + slots


class _FakeProcess:
    """What Emulator reads of a Popen here: poll() (None while it runs); nothing is started."""

    def __init__(self, pid: int) -> None:
        self.pid, self.code = pid, None

    def poll(self) -> int | None:
        return self.code

    def wait(self, timeout: float | None = None) -> int:
        self.code = -15 if self.code is None else self.code
        return self.code


def _fake_spawns(monkeypatch, emulator: Emulator) -> list[tuple[str, int]]:
    from gcs_tools.sitl import launcher

    spawned: list[tuple[str, int]] = []

    def spawn(module: str, instance: int) -> launcher.Child:
        child = launcher.Child(module, instance, _FakeProcess(1000 + len(spawned)), emulator.group_of(instance))
        spawned.append((module, instance))
        emulator.children.append(child)
        return child

    monkeypatch.setattr(emulator, "spawn", spawn)
    monkeypatch.setattr(launcher, "_signal_group", lambda process, sig: None)
    return spawned


def _until(condition, timeout_s: float = 2.0) -> bool:
    import time

    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)
    return condition()


def test_a_real_time_fleet_of_several_pairs_starts_one_process_at_a_time_each_once_the_one_before_is_ready(monkeypatch):
    # GIVEN a real-time fleet of 16 vehicles (two pairs) and a lockstep one and a single pair, which start at once
    assert EmulatorOptions(vehicles=16).starts_in_turn()
    assert not EmulatorOptions(vehicles=16, lockstep=True).starts_in_turn()
    assert not EmulatorOptions(vehicles=8).starts_in_turn()
    assert not EmulatorOptions(vehicles=16, start_in_turn=False).starts_in_turn()
    emulator = Emulator(EmulatorOptions(vehicles=16))
    spawned = _fake_spawns(monkeypatch, emulator)
    # WHEN it starts THEN only the first vehicle process is spawned, the next process only once it is READY
    emulator.start()
    assert spawned == [("sim", 0)]
    assert not _until(lambda: len(spawned) > 1, 0.1)
    for k, expected in enumerate([("fcu", 0), ("sim", 8), ("fcu", 8)]):
        emulator.children[k].ready.set()
        assert _until(lambda n=k: len(spawned) == n + 2) and spawned[-1] == expected
    emulator.children[-1].ready.set()
    assert emulator.wait_ready(1.0) < 1.0
    emulator.stop(grace_s=0.01)


def test_a_fleet_started_in_turn_says_which_process_it_waits_for_and_which_died(monkeypatch):
    emulator = Emulator(EmulatorOptions(vehicles=16))
    spawned = _fake_spawns(monkeypatch, emulator)
    emulator.start()
    with pytest.raises(TimeoutError, match=r"sim\[0\] not ready within 0.1 s \(started in turn"):
        emulator.wait_ready(0.1)  # the first never said READY: nothing after it was started
    assert spawned == [("sim", 0)]
    emulator.children[0].ready.set()
    assert _until(lambda: len(spawned) == 2)
    emulator.children[1].process.code = 1  # the first autopilot process exits before it is ready
    with pytest.raises(TimeoutError, match=r"fcu\[0\] exited \(code 1\) before it was ready; 2 processes not started"):
        emulator.wait_ready(1.0)
    emulator.stop(grace_s=0.01)
    assert spawned == [("sim", 0), ("fcu", 0)]


def test_a_stop_while_starting_in_turn_starts_nothing_more(monkeypatch):
    emulator = Emulator(EmulatorOptions(vehicles=24))
    spawned = _fake_spawns(monkeypatch, emulator)
    emulator.start()
    emulator.stop(grace_s=0.01)
    emulator.children[0].ready.set()
    assert not _until(lambda: len(spawned) > 1, 0.1) and spawned == [("sim", 0)]
