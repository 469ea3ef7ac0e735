"""``python -m gcs_tools bench hosts``: the zenoh link through a router, and how fast it re-forms.

Printed, never asserted. Per topology, the round trip of a state-sized sample (152 bytes) between two
processes, median and p99, with the CPU time per round trip of the pinging process and of the router:

- peer: the default link, one process listening on 127.0.0.1, the other connecting (bus.session);
- router, loopback: both clients of ``python -m bus.router`` on 127.0.0.1;
- router, two hosts: router and echo in one network namespace, the pinger in another, over a veth
  pair (gcs_tools.sitl.netns; needs root, skipped otherwise).

Then the router is killed and restarted ``--restarts`` times while one client publishes every 2 ms
(the vehicle's state rate) and the other listens: the time from the new router's READY to the first
sample received, and the whole gap the listener saw. The machine's load is printed with the figures:
wall-clock round trips on a loaded machine are loaded figures; the CPU times are the design figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence

from bus.session import client_config, loopback_config
from gcs_tools.sitl.launcher import free_port
from gcs_tools.sitl.netns import Host, TwoHosts, kill_group, unavailable

PAYLOAD_BYTES = 152  # a state sample's size on the wire (bus/wire.py)
WARM_UP = 200
PUBLISH_PERIOD_S = 0.002
GAP_S = 0.02  # a pause in the 2 ms stream longer than this is an outage


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``bench hosts`` (``bench`` itself has ``--json``)."""
    parser.add_argument("--rounds", type=int, default=3000, help="hosts: round trips per topology")
    parser.add_argument("--restarts", type=int, default=5, help="hosts: router restarts for the re-form figure")
    parser.add_argument("--down", type=float, default=0.5, help="hosts: how long the router stays down per restart [s]")


# ---- the child processes: python -m gcs_tools.bench.hosts ROLE CONFIG_JSON [ROUNDS] ----------------

def _child(role: str, config_json: str, rounds: int) -> None:
    import zenoh

    with zenoh.open(zenoh.Config.from_json5(config_json)) as session:
        if role == "echo":  # answers every ping
            pub = session.declare_publisher("bench/pong", express=True)
            sub = session.declare_subscriber("bench/ping")
            print("READY", flush=True)
            while True:  # until killed
                pub.put(sub.recv().payload.to_bytes())
        elif role == "ping":  # one JSON line: the round trips and this process's CPU time per round trip
            pub = session.declare_publisher("bench/ping", express=True)
            sub = session.declare_subscriber("bench/pong")
            payload = bytes(PAYLOAD_BYTES)
            pub.put(payload)  # the echo may still be declaring: repeat the first ping until it answers
            while sub.try_recv() is None:
                time.sleep(0.05)
                pub.put(payload)
            time.sleep(0.1)
            while sub.try_recv() is not None:  # the answers to the repeated first pings
                pass
            times = []
            cpu_started = time.process_time()
            for i in range(rounds):
                t0 = time.perf_counter()
                pub.put(payload)
                sub.recv()
                if i >= WARM_UP:
                    times.append(time.perf_counter() - t0)
            cpu_s = time.process_time() - cpu_started
            times.sort()
            print(json.dumps({"median_us": 1e6 * times[len(times) // 2], "p99_us": 1e6 * times[int(0.99 * len(times))],
                              "max_us": 1e6 * times[-1], "cpu_us_per_round": 1e6 * cpu_s / rounds}), flush=True)
        elif role == "stream":  # the vehicle's side: a sample every 2 ms until killed
            pub = session.declare_publisher("bench/stream", express=True)
            print("READY", flush=True)
            while True:
                pub.put(bytes(PAYLOAD_BYTES))
                time.sleep(PUBLISH_PERIOD_S)
        elif role == "listen":  # the autopilot's side: the monotonic time at the end of every gap
            sub = session.declare_subscriber("bench/stream")
            print("READY", flush=True)
            last = None
            while True:
                sub.recv()
                now = time.monotonic()
                if last is not None and now - last > GAP_S:
                    print(json.dumps({"resumed": now, "gap_s": now - last}), flush=True)
                last = now


# ---- the orchestration -----------------------------------------------------------------------------

def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far [s] (/proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Children:
    """Started processes (each in its own group), their stdout lines read on threads; all killed at the end."""

    def __init__(self) -> None:
        self.processes: list[subprocess.Popen] = []

    def start(self, argv: Sequence[str], host: Host | None = None) -> tuple[subprocess.Popen, Callable[[float], str]]:
        popen = dict(stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, text=True)
        process = host.spawn(argv, **popen) if host else subprocess.Popen(argv, start_new_session=True, **popen)
        self.processes.append(process)
        lines: list[str] = []
        more = threading.Condition()

        def read() -> None:
            for line in process.stdout:
                with more:
                    lines.append(line.strip())
                    more.notify_all()

        threading.Thread(target=read, daemon=True).start()

        def next_line(timeout_s: float) -> str:
            with more:
                if not more.wait_for(lambda: lines, timeout_s):
                    raise TimeoutError(f"{' '.join(argv[-3:])}: no output within {timeout_s:g} s (exit {process.poll()})")
                return lines.pop(0)

        return process, next_line

    def close(self) -> None:
        for p in self.processes:
            kill_group(p)


def _child_argv(role: str, config: dict, rounds: int = 0) -> list[str]:
    return [sys.executable, "-m", "gcs_tools.bench.hosts", role, json.dumps(config), str(rounds)]


def _router_argv(endpoint: str) -> list[str]:
    return [sys.executable, "-m", "bus.router", "--listen", endpoint]


def _round_trip(children: _Children, echo: dict, ping: dict, rounds: int, router: subprocess.Popen | None,
                echo_host: Host | None = None, ping_host: Host | None = None) -> dict:
    _, echo_line = children.start(_child_argv("echo", echo, rounds), echo_host)
    assert echo_line(30.0) == "READY"
    router_cpu = _cpu_s(router.pid) if router is not None else None
    _, ping_line = children.start(_child_argv("ping", ping, rounds), ping_host)
    result = json.loads(ping_line(300.0))
    if router is not None:
        result["router_cpu_us_per_round"] = 1e6 * (_cpu_s(router.pid) - router_cpu) / rounds
    return result


def _start_router(children: _Children, endpoint: str, host: Host | None) -> subprocess.Popen:
    router, line = children.start(_router_argv(endpoint), host)
    assert line(30.0).startswith("READY router")
    return router


def _reform(children: _Children, endpoint: str, restarts: int, down_s: float, router: subprocess.Popen,
            vehicle_host: Host | None, autopilot_host: Host | None) -> dict:
    config = client_config([endpoint])
    _, stream_line = children.start(_child_argv("stream", config), vehicle_host)
    _, listen_line = children.start(_child_argv("listen", config), autopilot_host)
    assert stream_line(30.0) == "READY" and listen_line(30.0) == "READY"
    time.sleep(0.5)  # the stream flowing
    after_ready, gaps = [], []
    for _ in range(restarts):
        killed = time.monotonic()
        kill_group(router)
        time.sleep(down_s)
        router, line = children.start(_router_argv(endpoint), vehicle_host)
        assert line(30.0).startswith("READY router")
        ready = time.monotonic()
        resumed = json.loads(listen_line(10.0))
        while resumed["resumed"] < killed + down_s:  # a gap before the kill (a loaded machine's pause)
            resumed = json.loads(listen_line(10.0))
        after_ready.append(resumed["resumed"] - ready)
        gaps.append(resumed["gap_s"])
        time.sleep(0.3)
    return {"restarts": restarts, "down_s": down_s, "after_ready_ms": [1000 * x for x in after_ready],
            "gap_s": gaps}


def measure(rounds: int, restarts: int, down_s: float) -> dict:
    result: dict = {"loadavg_before": os.getloadavg()}
    children = _Children()
    try:
        port = free_port("tcp")
        result["peer_loopback"] = _round_trip(children, loopback_config([f"tcp/127.0.0.1:{port}"], []),
                                              loopback_config([], [f"tcp/127.0.0.1:{port}"]), rounds, None)
        endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
        router = _start_router(children, endpoint, None)
        clients = client_config([endpoint])
        result["router_loopback"] = _round_trip(children, clients, clients, rounds, router)
        why_not = unavailable()
        if why_not is None:
            with TwoHosts() as hosts:
                try:
                    endpoint = f"tcp/{hosts.a.address}:7447"
                    router = _start_router(children, endpoint, hosts.a)
                    clients = client_config([endpoint])
                    result["router_two_hosts"] = _round_trip(children, clients, clients, rounds, router,
                                                             hosts.a, hosts.b)
                    result["reform_two_hosts"] = _reform(children, endpoint, restarts, down_s, router, hosts.a,
                                                         hosts.b)
                finally:
                    children.close()  # before the namespaces go
        else:
            result["router_two_hosts"] = {"skipped": why_not}
            result["reform_loopback"] = _reform(children, endpoint, restarts, down_s, router, None, None)
    finally:
        children.close()
    result["loadavg_after"] = os.getloadavg()
    return result


def run(args: argparse.Namespace) -> int:
    result = measure(args.rounds, args.restarts, args.down)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"hosts benchmark: zenoh round trip of a {PAYLOAD_BYTES}-byte sample, {args.rounds} rounds per topology "
          f"(load average before {_load(result['loadavg_before'])}, after {_load(result['loadavg_after'])}: "
          "wall-clock figures are loaded ones)")
    for key, label in (("peer_loopback", "peer link, loopback (the default)"),
                       ("router_loopback", "through the router, loopback"),
                       ("router_two_hosts", "through the router, two namespaces over veth")):
        r = result[key]
        if "skipped" in r:
            print(f"  {label}: skipped ({r['skipped']})")
            continue
        router_cpu = f", router {r['router_cpu_us_per_round']:.0f} us" if "router_cpu_us_per_round" in r else ""
        print(f"  {label}: median {r['median_us']:.0f} us, p99 {r['p99_us']:.0f} us, max {r['max_us'] / 1000:.1f} ms; "
              f"CPU per round trip: pinger {r['cpu_us_per_round']:.0f} us{router_cpu}")
    reform = result.get("reform_two_hosts") or result.get("reform_loopback")
    where = "two namespaces" if "reform_two_hosts" in result else "loopback"
    after, gaps = reform["after_ready_ms"], reform["gap_s"]
    print(f"  router killed and restarted {reform['restarts']} times ({where}, down {reform['down_s']:g} s each), "
          f"a sample every {1000 * PUBLISH_PERIOD_S:g} ms: first sample {min(after):.0f}-{max(after):.0f} ms after "
          f"the new router's READY; the listener's gap {min(gaps):.2f}-{max(gaps):.2f} s")
    return 0


def _load(avg: Sequence[float]) -> str:
    return "/".join(f"{x:.1f}" for x in avg)


if __name__ == "__main__":
    _child(sys.argv[1], sys.argv[2], int(sys.argv[3]))
