"""The zenoh configurations: loopback peers, router clients, the router, the shipped examples, endpoints.

Every side of a link must agree on the transport, none may scout (multicast leaves the machine),
and a connecting side must retry fast; the json5 examples a deployment copies must say the same.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest
import zenoh

from bus import router
from bus.endpoints import check_endpoint
from bus.session import (
    CONNECT_RETRY,
    LOW_LATENCY_TRANSPORT,
    autopilot_config,
    client_config,
    router_config,
    vehicle_config,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "zenoh"


def _parsed(config: dict) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(config))


def _get(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


def test_a_client_waits_for_its_router_retries_fast_and_listens_nowhere() -> None:
    # GIVEN the config of a vehicle or autopilot that is a client of a router
    config = _parsed(client_config(["tcp/10.99.0.1:7447"]))
    # THEN zenoh reads it as a client connecting there only, waiting at start, retrying every 50-100 ms
    assert _get(config, "mode") == "client"
    assert _get(config, "connect/endpoints") == ["tcp/10.99.0.1:7447"]
    assert _get(config, "connect/timeout_ms") == -1
    assert _get(config, "connect/retry") == CONNECT_RETRY
    assert _get(config, "listen/endpoints") == []
    assert _get(config, "scouting/multicast/enabled") is False and _get(config, "scouting/gossip/enabled") is False


def test_the_router_listens_only_where_told_opens_at_once_and_scouts_nothing() -> None:
    config = _parsed(router_config(["tcp/10.99.0.1:7447"]))
    assert _get(config, "mode") == "router"
    assert _get(config, "listen/endpoints") == ["tcp/10.99.0.1:7447"]
    assert _get(config, "connect/endpoints") == []
    assert _get(config, "scouting/delay") == 0
    assert _get(config, "scouting/multicast/enabled") is False and _get(config, "scouting/gossip/enabled") is False


@pytest.mark.parametrize("config", [vehicle_config(0), autopilot_config(0), client_config(["tcp/10.0.0.1:7447"]),
                                    router_config(["tcp/10.0.0.1:7447"])], ids=["vehicle", "autopilot", "client",
                                                                                "router"])
def test_every_side_agrees_on_the_transport(config: dict) -> None:
    assert _get(_parsed(config), "transport/unicast/lowlatency") is True
    assert _get(_parsed(config), "transport/unicast/qos/enabled") is False
    assert config["transport"] == LOW_LATENCY_TRANSPORT


@pytest.mark.parametrize("name", ["vehicle-host", "autopilot-host", "router", "router-client"])
def test_the_shipped_examples_say_what_the_code_does(name: str) -> None:
    # GIVEN an example a deployment copies
    example = zenoh.Config.from_file(str(EXAMPLES / f"{name}.json5"))
    mode = _get(example, "mode")
    # THEN it scouts nothing, has the transport of every other side, and names a documentation address only
    assert _get(example, "scouting/multicast/enabled") is False and _get(example, "scouting/gossip/enabled") is False
    assert _get(example, "transport/unicast/lowlatency") is True
    assert _get(example, "transport/unicast/qos/enabled") is False
    endpoints = _get(example, "listen/endpoints") + _get(example, "connect/endpoints")
    assert endpoints and all(e.startswith("tcp/192.0.2.") for e in endpoints)  # RFC 5737 TEST-NET-1
    # AND a connecting side retries as bus.session does; a client waits for its router; a router opens at once
    if _get(example, "connect/endpoints"):
        assert _get(example, "connect/retry") == CONNECT_RETRY
    if mode == "client":
        assert _get(example, "connect/timeout_ms") == -1
    if mode == "router":
        assert _get(example, "scouting/delay") == 0


@pytest.mark.parametrize("endpoint", ["tcp/10.99.0.1:7447", "tcp/127.0.0.1:1", "tcp/[fd00::1]:7447",
                                      "tcp/vehicle-host.local:7447", "udp/10.0.0.2:65535"])
def test_an_endpoint_with_a_named_address_is_taken(endpoint: str) -> None:
    assert check_endpoint(endpoint) == endpoint


@pytest.mark.parametrize(("endpoint", "reason"), [
    ("tcp/0.0.0.0:7447", "every interface"),
    ("tcp/[::]:7447", "every interface"),
    ("tcp/10.99.0.1", "tcp/ADDRESS:PORT"),
    ("10.99.0.1:7447", "tcp/ADDRESS:PORT"),
    ("tcp/10.99.0.1:0", "outside 1..65535"),
    ("tcp/10.99.0.1:70000", "outside 1..65535"),
])
def test_an_endpoint_on_every_interface_or_malformed_is_refused_with_the_reason(endpoint: str, reason: str) -> None:
    with pytest.raises(ValueError, match=reason.replace(".", r"\.")):
        check_endpoint(endpoint)


@pytest.fixture
def signal_handlers_kept():
    """router.main sets its own SIGINT/SIGTERM handlers (it is a process's main): put this process's back, or
    a Ctrl-C of the rest of the run would only set the router's dead stop event."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in before.items():
        signal.signal(sig, handler)


def test_the_router_refuses_to_listen_on_every_interface_or_nowhere(capsys, signal_handlers_kept) -> None:
    # WHEN the router is asked to listen on 0.0.0.0, or given no endpoint at all
    # THEN it exits 2 (a bad argument) before opening anything, saying why in its log
    assert router.main(["--listen", "tcp/0.0.0.0:7447"]) == 2
    assert router.main([]) == 2


def test_the_batch_keys_of_a_vehicle_process_are_its_first_instances_and_apart_from_the_per_vehicle_keys() -> None:
    from bus.session import EVERY_STATE_BATCH, FleetKeys, VehicleKeys, fleet_process

    keys = FleetKeys(8)
    assert (keys.states, keys.rotors, keys.sensors) == ("quad/fleet/8/states", "quad/fleet/8/rotors",
                                                        "quad/fleet/8/sensors")
    assert fleet_process(keys.rotors) == 8
    for wrong in ("quad/fleet/x/states", "quad/fleet/-1/states", "quad/fleet/states"):
        with pytest.raises(ValueError, match="not a batch key"):
            fleet_process(wrong)
    # THEN a fleet autopilot's subscription takes every process's state batches and no per-vehicle state,
    # and a single-vehicle autopilot's (or the old wildcard) no batch
    every = zenoh.KeyExpr(EVERY_STATE_BATCH)
    assert every.intersects(zenoh.KeyExpr(keys.states)) and not every.intersects(zenoh.KeyExpr(keys.sensors))
    assert not every.intersects(zenoh.KeyExpr(VehicleKeys(8).state))
    assert not zenoh.KeyExpr("quad/*/state").intersects(zenoh.KeyExpr(keys.states))


def test_a_publisher_knows_whether_somebody_listens() -> None:
    import time

    from bus.session import Matched, loopback_config

    # GIVEN a session of this process alone and a publisher nobody listens to
    with zenoh.open(_parsed(loopback_config([], []))) as session:
        publisher = session.declare_publisher("quad/3/state")
        matched = Matched(publisher)
        assert not matched.matching

        def settles(expected: bool) -> bool:
            deadline = time.monotonic() + 2.0
            while matched.matching != expected and time.monotonic() < deadline:
                time.sleep(0.01)
            return matched.matching == expected

        # WHEN a subscriber comes THEN it matches; WHEN it goes THEN it no longer does
        subscriber = session.declare_subscriber("quad/3/state")
        assert settles(True)
        subscriber.undeclare()
        assert settles(False)
