"""The local lockstep link (bus/local_link.py): a seqpacket unix socket between a vehicle and its autopilot.

GIVEN a server (the vehicle's side) and a client (the autopilot's) in this process, WHEN they exchange, time
out, are woken, closed or lose their peer, THEN each side says so as the nodes rely on it.
"""

from __future__ import annotations

import json
import os
import threading
import time

import pytest
import zenoh

from bus import wire
from bus.local_link import (
    MAX_MESSAGE_BYTES,
    SPIN_ENV,
    SPIN_MAX_S,
    SPIN_PROBE_EVERY,
    LinkLostError,
    LocalLinkClient,
    LocalLinkServer,
    SpinBudget,
    announce,
    default_spin_s,
    discover,
    offer,
    reachable_name,
)
from bus.session import loopback_config
from quadrotor.state import at_rest
from quadrotor.vec import Vec3


@pytest.fixture
def pair():
    server = LocalLinkServer()
    client = LocalLinkClient.connect(server.name)
    assert server.accept(1.0)
    yield server, client
    client.close()
    server.close()


def _state(seq: int) -> bytes:
    return wire.encode_state(seq, 0.002 * seq, at_rest(Vec3(1.0, 2.0, 3.0)), (400.0,) * 4, False, True)


def test_a_state_out_and_its_command_back_arrive_whole_and_in_order(pair) -> None:
    server, client = pair
    for seq in range(3):
        server.send(_state(seq))
    for seq in range(3):
        got = client.recv(1.0)
        assert got == _state(seq)
        assert wire.decode_state(got).seq == seq
        client.send(wire.encode_rotors(seq, 0.002 * seq, (401.0, 402.0, 403.0, 404.0)))
    answers = [wire.decode_rotors(server.recv(1.0)) for _ in range(3)]
    assert [a.seq for a in answers] == [0, 1, 2]
    assert answers[2].rotor_speed_rad_s == (401.0, 402.0, 403.0, 404.0)
    assert server.try_recv() is None and client.try_recv() is None


def test_a_read_without_a_message_ends_at_its_timeout_with_none(pair) -> None:
    server, _ = pair
    t0 = time.monotonic()
    assert server.recv(0.05) is None
    assert time.monotonic() - t0 >= 0.05


def test_close_from_another_thread_ends_a_blocked_read_at_once(pair) -> None:
    server, client = pair
    result = {}

    def read() -> None:
        t0 = time.monotonic()
        result["payload"] = server.recv(30.0)
        result["waited_s"] = time.monotonic() - t0

    reader = threading.Thread(target=read)
    reader.start()
    time.sleep(0.1)
    server.close()
    reader.join(5.0)
    assert not reader.is_alive()
    assert result["payload"] is None and result["waited_s"] < 5.0
    with pytest.raises(LinkLostError):  # and the autopilot sees the link closed
        client.recv(1.0)


def test_a_wake_ends_one_blocked_read_and_the_link_goes_on(pair) -> None:
    server, client = pair
    reader_done = threading.Event()
    result = {}

    def read() -> None:
        result["payload"] = client.recv(30.0)
        reader_done.set()

    reader = threading.Thread(target=read)
    reader.start()
    time.sleep(0.1)
    client.wake()
    assert reader_done.wait(5.0)
    reader.join()
    assert result["payload"] is None
    server.send(b"next")
    assert client.recv(1.0) == b"next"  # the wake was for that read only


@pytest.mark.parametrize("gone", ["client", "server"])
def test_a_peer_gone_is_a_lost_link_not_a_timeout(pair, gone: str) -> None:
    server, client = pair
    ended, other = (client, server) if gone == "client" else (server, client)
    ended.close()
    with pytest.raises(LinkLostError):
        other.recv(5.0)
    assert not other.connected
    with pytest.raises(LinkLostError):
        other.send(b"x")


def test_a_new_autopilot_replaces_the_old_connection() -> None:
    server = LocalLinkServer()
    try:
        first = LocalLinkClient.connect(server.name)
        assert server.accept(1.0)
        second = LocalLinkClient.connect(server.name)
        assert server.accept(1.0)
        server.send(b"to the second")
        assert second.recv(1.0) == b"to the second"
        with pytest.raises(LinkLostError):  # the first sees its link closed
            first.recv(1.0)
        first.close()
        second.close()
    finally:
        server.close()


def test_without_an_autopilot_accept_finds_none_and_a_gone_vehicle_cannot_be_reached() -> None:
    server = LocalLinkServer()
    assert not server.accept()
    assert not server.accept(0.02)
    name = server.name
    server.close()
    with pytest.raises(OSError):
        LocalLinkClient.connect(name)


def test_malformed_or_oversized_messages_arrive_as_they_are_for_the_decoder_to_reject(pair) -> None:
    server, client = pair
    client.send(b"\x00garbage")
    client.send(bytes(2 * MAX_MESSAGE_BYTES))
    got = server.recv(1.0)
    with pytest.raises(wire.WireError):
        wire.decode_rotors(got)
    cut = server.recv(1.0)
    assert len(cut) == MAX_MESSAGE_BYTES  # a seqpacket keeps the boundary: the next message starts clean
    with pytest.raises(wire.WireError):
        wire.decode_rotors(cut)
    client.send(wire.encode_rotors(7, 0.014, (1.0, 2.0, 3.0, 4.0)))
    assert wire.decode_rotors(server.recv(1.0)).seq == 7


def test_a_full_buffer_drops_and_counts_rather_than_blocking_the_vehicle(pair) -> None:
    server, _ = pair  # the autopilot reads nothing (stopped)
    t0 = time.monotonic()
    for seq in range(20_000):
        server.send(_state(seq))
    assert server.dropped > 0
    assert time.monotonic() - t0 < 30.0


def test_an_offer_is_reachable_here_and_not_from_another_host() -> None:
    assert reachable_name(offer("123-abcd")) == "123-abcd"
    elsewhere = json.loads(offer("123-abcd"))
    elsewhere["boot_id"] = "another-boot"
    assert reachable_name(json.dumps(elsewhere).encode()) is None
    other_netns = {**json.loads(offer("123-abcd")), "netns": 1}
    assert reachable_name(json.dumps(other_netns).encode()) is None
    for bad in (b"", b"not json", b'{"name": 5, "boot_id": "x", "netns": 1}', b'{"boot_id": "x"}'):
        with pytest.raises(ValueError):
            reachable_name(bad)


def test_an_autopilot_finds_the_vehicles_link_over_zenoh_and_none_where_none_is_offered() -> None:
    from gcs_tools.sitl.launcher import free_port

    port = free_port("tcp")
    server = LocalLinkServer()
    asked = threading.Event()
    vehicle_config = loopback_config([f"tcp/127.0.0.1:{port}"], [])
    autopilot_config = loopback_config([], [f"tcp/127.0.0.1:{port}"])
    try:
        with zenoh.open(zenoh.Config.from_json5(json.dumps(vehicle_config))) as vehicle, \
                zenoh.open(zenoh.Config.from_json5(json.dumps(autopilot_config))) as autopilot:
            assert discover(autopilot, "quad/0/local_link", 0.2) is None  # nothing offered yet
            queryable = announce(vehicle, "quad/0/local_link", server, asked.set)
            deadline = time.monotonic() + 10.0
            found = None
            while found is None and time.monotonic() < deadline:
                found = discover(autopilot, "quad/0/local_link", 0.5)
            assert found is not None and asked.is_set()
            name = reachable_name(found)
            assert name == server.name
            client = LocalLinkClient.connect(name)
            assert server.accept(1.0)
            client.close()
            queryable.undeclare()
    finally:
        server.close()


def _open_descriptors() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_reconnecting_autopilots_leave_no_descriptor_behind() -> None:
    # GIVEN a vehicle's link, and the descriptors open before any autopilot connects
    server = LocalLinkServer()
    try:
        before = _open_descriptors()
        # WHEN 30 autopilots in turn connect, exchange a tick, and lose the link as the autopilot node drops it
        # (close, then drop: fcu.node's _drop_link) after each vehicle restart
        for seq in range(30):
            client = LocalLinkClient.connect(server.name)
            assert server.accept(1.0)
            server.send(_state(seq))
            assert client.recv(1.0) is not None
            client.close()
            client.drop()
            del client
        server.drop()
        # THEN the process holds the descriptors it held before (each client's wake eventfd stayed open: 30 more).
        # Looked at for up to 2 s: an earlier test's zenoh session may still be closing its own in its threads.
        deadline = time.monotonic() + 2.0
        while _open_descriptors() != before and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _open_descriptors() == before
    finally:
        server.close()


def test_a_wake_before_a_read_ends_it_at_once_with_what_is_there(pair) -> None:
    server, client = pair
    # GIVEN a wake while nobody reads (MAVLink input between ticks)
    client.wake()
    # WHEN the autopilot reads next: THEN it returns at once, with None (nothing there), and the wake is spent
    t0 = time.monotonic()
    assert client.recv(30.0) is None
    assert time.monotonic() - t0 < 1.0
    server.send(b"tick")
    assert client.recv(1.0) == b"tick"
    # AND a wake with a message waiting returns the message
    server.send(b"tock")
    client.wake()
    assert client.recv(1.0) == b"tock"


# ---- spinning before blocking (SpinBudget) ---------------------------------------------------------------------

def test_a_miss_now_and_then_keeps_the_spin_and_a_run_of_misses_stops_it_until_a_retry() -> None:
    budget = SpinBudget(200e-6)
    # GIVEN one spin in twenty missing (a slow tick now and then)
    for k in range(400):
        budget.missed() if k % 20 == 0 else budget.found()
    # THEN the whole budget stays
    assert budget.budget_s == 200e-6
    # WHEN every spin misses (the peer cannot run meanwhile)
    misses = 0
    while budget.budget_s > 0.0:
        budget.missed()
        misses += 1
    # THEN spinning stops within a few of them, and is tried again only after SPIN_PROBE_EVERY reads without it
    assert misses <= 8
    for _ in range(SPIN_PROBE_EVERY - 1):
        budget.not_spun()
    assert budget.budget_s == 0.0
    budget.not_spun()
    assert budget.budget_s == 200e-6
    # AND a retry that misses every time stops again as soon
    retry_misses = 0
    while budget.budget_s > 0.0:
        budget.missed()
        retry_misses += 1
    assert retry_misses == misses


def test_a_message_that_comes_while_the_read_spins_is_taken_without_blocking() -> None:
    server, client = LocalLinkServer(spin_s=0.05), None
    try:
        client = LocalLinkClient.connect(server.name, spin_s=0.0)
        assert server.accept(1.0)
        # GIVEN the peer sends 5 ms after the read began (within the 50 ms spin)
        sender = threading.Timer(0.005, client.send, args=(_state(1),))
        sender.start()
        # WHEN the server reads, THEN the message is taken while it spins, and counted so
        assert server.recv(1.0) == _state(1)
        sender.join()
        assert server.spin_figures() == {"spin_max_us": 50000.0, "spun_reads": 1, "spin_misses": 0}
        # AND a read whose message does not come within the spin blocks until its timeout, a miss
        assert server.recv(0.1) is None
        assert server.spin_figures()["spin_misses"] == 1
        # AND a side that never spins says so
        assert client.spin_figures()["spin_max_us"] == 0.0
    finally:
        if client is not None:
            client.close()
        server.close()


def test_spinning_is_off_on_one_core_and_as_the_environment_says(monkeypatch) -> None:
    monkeypatch.delenv(SPIN_ENV, raising=False)
    cores = os.sched_getaffinity(0)
    if len(cores) >= 2:
        assert default_spin_s() == SPIN_MAX_S
    try:
        os.sched_setaffinity(0, {min(cores)})  # as --cpu pins a process
        assert default_spin_s() == 0.0
    finally:
        os.sched_setaffinity(0, cores)
    monkeypatch.setenv(SPIN_ENV, "0")
    assert default_spin_s() == 0.0
    monkeypatch.setenv(SPIN_ENV, "75")
    assert default_spin_s() == pytest.approx(75e-6)
    monkeypatch.setenv(SPIN_ENV, "fast")
    with pytest.raises(ValueError, match=SPIN_ENV):
        default_spin_s()
