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

from bus import local_link, wire
from bus.local_link import (
    MAX_MESSAGE_BYTES,
    RING_ENV,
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


@pytest.fixture(params=["rings", "socket"])
def pair(request, monkeypatch):
    """A connected server and client, both spinning, their messages in the shared-memory rings or on the socket
    (QUADSITL_LINK_RING=0), the hello answered (the client reads the answer with its first read)."""
    if request.param == "rings" and local_link._cring is None:
        pytest.skip("bus._cring is not built (or QUADSITL_PURE_PYTHON is set)")
    monkeypatch.setenv(RING_ENV, "1" if request.param == "rings" else "0")
    server = LocalLinkServer(spin_s=SPIN_MAX_S)
    client = LocalLinkClient.connect(server.name, spin_s=SPIN_MAX_S)
    assert server.accept(1.0)
    assert client.try_recv() is None  # reads the answer
    assert server.rings == client.rings == (request.param == "rings")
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
        assert server.spin_figures() == {"spin_max_us": 50000.0, "spun_reads": 1, "spin_misses": 0,
                                          "ring_connections": 0}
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


# ---- the shared-memory rings (bus/_cring.c) --------------------------------------------------------------------

needs_rings = pytest.mark.skipif(local_link._cring is None, reason="bus._cring is not built (or pure Python)")


@pytest.fixture
def rings_pair(monkeypatch):
    monkeypatch.setenv(RING_ENV, "1")
    server = LocalLinkServer(spin_s=SPIN_MAX_S)
    client = LocalLinkClient.connect(server.name, spin_s=SPIN_MAX_S)
    assert server.accept(1.0)
    yield server, client
    client.close()
    server.close()


@needs_rings
def test_many_more_messages_than_slots_go_through_the_rings_in_order(rings_pair) -> None:
    server, client = rings_pair
    assert client.recv(0.0) is None and client.rings  # the answer read: rings both ways
    # WHEN 40 ticks hand over a sensor sample and a state each way round (80 messages through 8 slots)
    for seq in range(40):
        server.send(b"sensors %d" % seq)
        server.send(_state(seq))
        assert client.recv(1.0) == b"sensors %d" % seq
        assert wire.decode_state(client.recv(1.0)).seq == seq
        client.send(wire.encode_rotors(seq, 0.002 * seq, (1.0, 2.0, 3.0, 4.0)))
        # THEN each arrives whole, in order, and nothing is dropped
        assert wire.decode_rotors(server.recv(1.0)).seq == seq
    assert server.dropped == client.dropped == 0


@needs_rings
def test_a_full_ring_drops_and_counts_and_takes_again_once_read(rings_pair) -> None:
    server, client = rings_pair
    client.recv(0.0)
    slots = local_link._cring.SLOTS
    for seq in range(slots + 3):  # the autopilot reads nothing meanwhile
        server.send(_state(seq))
    assert server.dropped == 3
    assert wire.decode_state(client.recv(1.0)).seq == 0
    server.send(_state(99))  # a slot free again
    assert server.dropped == 3
    assert [wire.decode_state(client.recv(1.0)).seq for _ in range(slots)] == [*range(1, slots), 99]


@needs_rings
def test_a_reader_about_to_sleep_is_rung_for_and_no_message_is_lost_between() -> None:
    rings, fd = local_link._new_rings()
    os.close(fd)
    ring = local_link._cring
    # GIVEN a reader awake (spinning): a post needs no doorbell
    assert ring.post(rings, 0, b"one") == 0
    # WHEN the reader goes to sleep with a message there, THEN sleep hands it over (and the reader stays awake)
    assert ring.sleep(rings, 0) == b"one"
    assert ring.post(rings, 0, b"two") == 0
    assert ring.take(rings, 0) == b"two"
    # WHEN it goes to sleep with none there, THEN the next post says to ring its doorbell, until it is awake again
    assert ring.sleep(rings, 0) is None
    assert ring.post(rings, 0, b"three") == 1
    ring.awake(rings, 0)
    assert ring.post(rings, 0, b"four") == 0
    assert [ring.take(rings, 0), ring.take(rings, 0), ring.take(rings, 0)] == [b"three", b"four", None]
    # AND the other ring of the map is apart
    assert ring.take(rings, local_link.RING_STRIDE) is None
    with pytest.raises(ValueError):
        ring.post(rings, 0, bytes(ring.MESSAGE_MAX + 1))
    with pytest.raises(ValueError):  # no ring fits there
        ring.take(rings, local_link.RINGS_BYTES - 64)


@needs_rings
def test_a_corrupt_ring_is_a_lost_link_not_a_read_outside_it(rings_pair) -> None:
    server, client = rings_pair
    client.recv(0.0)
    server.send(_state(1))
    # GIVEN the vehicle's ring to the autopilot overwritten (a count of 1,000 messages waiting in 8 slots)
    client._rings[0:8] = (1000).to_bytes(8, "little")
    # THEN the autopilot's read says the link is lost (it goes back to zenoh)
    with pytest.raises(LinkLostError, match="corrupt ring"):
        client.recv(1.0)
    assert not client.connected


@needs_rings
def test_the_rings_are_used_only_where_both_sides_can_and_a_silent_connection_is_refused(monkeypatch) -> None:
    monkeypatch.setenv(RING_ENV, "1")
    server = LocalLinkServer(spin_s=SPIN_MAX_S)
    try:
        for client_spin_s, env, built, rings in ((SPIN_MAX_S, "1", True, True), (0.0, "1", True, False),
                                                 (SPIN_MAX_S, "0", True, False), (SPIN_MAX_S, "1", False, False)):
            monkeypatch.setenv(RING_ENV, env)
            if not built:
                monkeypatch.setattr(local_link, "_cring", None)
            client = LocalLinkClient.connect(server.name, spin_s=client_spin_s)
            assert server.accept(1.0)
            server.send(_state(5))
            # THEN the state comes either way, and the rings are used only where both sides can
            assert wire.decode_state(client.recv(1.0)).seq == 5
            assert client.rings == server.rings == rings
            client.close()
            monkeypatch.undo()
        # AND a connection that says no hello is closed at once, counted, and the next autopilot is taken
        import socket as socket_module
        silent = socket_module.socket(socket_module.AF_UNIX, socket_module.SOCK_SEQPACKET)
        silent.connect("\0" + local_link.ABSTRACT_PREFIX + server.name)
        t0 = time.monotonic()
        assert not server.accept(1.0)
        assert server.refused == 1 and time.monotonic() - t0 < 1.0
        assert silent.recv(100) == b""  # closed
        silent.close()
        client = LocalLinkClient.connect(server.name, spin_s=SPIN_MAX_S)
        assert server.accept(1.0)
        server.send(_state(6))
        assert wire.decode_state(client.recv(1.0)).seq == 6
        client.close()
    finally:
        server.close()


@needs_rings
def test_a_message_sent_before_the_answer_was_read_still_arrives(rings_pair) -> None:
    server, client = rings_pair
    # GIVEN the autopilot's busy signal sends before its loop read the vehicle's answer (on the socket, then)
    client.send(wire.encode_busy(3, 0.006))
    server.send(_state(4))
    # WHEN both read, THEN each gets the other's message, and from then on the rings carry them
    assert wire.decode_busy(server.recv(1.0)).seq == 3
    assert wire.decode_state(client.recv(1.0)).seq == 4
    client.send(wire.encode_rotors(4, 0.008, (1.0, 2.0, 3.0, 4.0)))
    assert wire.decode_rotors(server.recv(1.0)).seq == 4 and client.rings


@needs_rings
def test_a_wake_or_a_close_ends_a_long_spin_in_the_rings_at_once_and_is_no_miss(monkeypatch) -> None:
    monkeypatch.setenv(RING_ENV, "1")
    server = LocalLinkServer(spin_s=SPIN_MAX_S)
    client = LocalLinkClient.connect(server.name, spin_s=30.0)  # a spin as long as the read
    try:
        assert server.accept(1.0)
        assert client.recv(0.0) is None and client.rings
        for end in (client.wake, client.close):
            # GIVEN the autopilot spinning in its ring (the wait runs without the GIL), WHEN woken or closed
            ender = threading.Timer(0.05, end)
            ender.start()
            t0 = time.monotonic()
            assert client.recv(30.0) is None
            ender.join()
            # THEN the read ends at once, and its spin is no miss (nothing was late)
            assert time.monotonic() - t0 < 5.0
            assert client.spin_misses == 0
    finally:
        client.close()
        server.close()
