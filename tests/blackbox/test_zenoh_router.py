"""``python -m bus.router`` on loopback: two clients' samples pass through it, and again after a restart.

The same link as across hosts (tests/blackbox/test_two_hosts.py, which needs root for its namespaces),
here on 127.0.0.1 so that it runs everywhere: the router is a real process, the two clients are zenoh
sessions of this test with the configuration the vehicle and the autopilot use (bus.session.client_config).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from bus.session import client_config
from gcs_tools.sitl.launcher import free_port
from gcs_tools.sitl.netns import kill_group

KEY = "quad/0/state"


def _start_router(endpoint: str) -> subprocess.Popen:
    process = subprocess.Popen([sys.executable, "-m", "bus.router", "--listen", endpoint], stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, text=True, start_new_session=True)
    line = process.stdout.readline()  # blocks until READY or the process ends
    assert line.startswith("READY router"), f"router did not start (exit {process.poll()}): {line!r}"
    return process


@pytest.fixture
def router_endpoint():
    endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
    routers: list[subprocess.Popen] = []
    yield endpoint, routers
    for process in routers:
        kill_group(process)


def test_samples_pass_through_the_router_and_flow_again_after_it_restarts(router_endpoint) -> None:
    endpoint, routers = router_endpoint
    # GIVEN a router, a publishing client (the vehicle's side) and a subscribing client (the autopilot's)
    routers.append(_start_router(endpoint))
    config = zenoh.Config.from_json5(json.dumps(client_config([endpoint])))
    with zenoh.open(config) as vehicle, zenoh.open(zenoh.Config.from_json5(json.dumps(client_config([endpoint])))) as fcu:
        received: list[tuple[float, bytes]] = []
        arrived = threading.Condition()

        def on_sample(sample) -> None:
            with arrived:
                received.append((time.monotonic(), sample.payload.to_bytes()))
                arrived.notify_all()

        subscriber = fcu.declare_subscriber(KEY, on_sample)
        publisher = vehicle.declare_publisher(KEY, express=True)

        def published_until_received(payload: bytes, timeout_s: float) -> float:
            """Publish every 2 ms until ``payload`` arrives; the wall time it took [s]."""
            started = time.monotonic()
            with arrived:
                while time.monotonic() - started < timeout_s:
                    publisher.put(payload)
                    if arrived.wait_for(lambda: any(p == payload for _, p in received), 0.002):
                        return time.monotonic() - started
            raise AssertionError(f"{payload!r} not received within {timeout_s:g} s")

        # THEN a sample passes
        published_until_received(b"before", 5.0)
        # WHEN the router is killed: nothing passes
        kill_group(routers[0])
        with arrived:
            received.clear()
        for _ in range(50):
            publisher.put(b"during")
            time.sleep(0.002)
        assert not any(p == b"during" for _, p in received)
        # WHEN it is started again: the clients find it, and samples pass within a second of its start
        routers.append(_start_router(endpoint))
        reformed_s = published_until_received(b"after", 1.0)
        print(f"samples through the restarted router {1000 * reformed_s:.0f} ms after its READY")
        subscriber.undeclare()
