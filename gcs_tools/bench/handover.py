"""``python -m gcs_tools bench-handover``: the floor of a lockstep hand-over between two processes on one host.

A lockstep tick hands a 152-byte state to the autopilot and a 48-byte rotor command back (bus/wire.py); this
measures that round trip alone, between this process and a child answering each message at once, over:

- zenoh: the loopback config of bus/session.py, express puts and blocking receives, as the nodes do today;
- AF_UNIX datagram and seqpacket sockets (a socket pair; the payload in the message);
- a shared-memory slot (a memfd mapped by both) with a wake-up each way: an eventfd, a futex (ctypes, the
  shared word of the slot), or a pipe;
- bus.local_link, the channel built on the best of these (a seqpacket connection to a named abstract socket).

Each both with the pair pinned to one core (as ``sitl`` pins a lockstep pair) and where the OS puts them. Per
round: the wall time (median, p99, mean) and the CPU time of both processes (time.process_time, all threads).
Printed, never asserted; the load average is printed beside them (2 cores shared with other work).
"""

from __future__ import annotations

import argparse
import json
import mmap
import os
import socket
import subprocess
import sys
import time

from bus import wire

STATE_BYTES, ROTORS_BYTES = wire.STATE_SIZE, wire.ROTORS_SIZE
WARM_UP = 200

# The child: answers each message with ROTORS_BYTES, as the autopilot answers a state. argv: method, rounds, then
# the method's fds or port. It prints READY, then its CPU time for the measured rounds.
CHILD = r"""
import ctypes, json, mmap, os, socket, sys, time
method, rounds, warm_up, size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
args = sys.argv[5:]
answer = bytes(size)
total = rounds + warm_up
def report(cpu0):
    print(time.process_time() - cpu0, flush=True)
if method == "zenoh":
    import zenoh
    from bus.session import loopback_config
    with zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config([f"tcp/127.0.0.1:{args[0]}"], [])))) as s:
        pub = s.declare_publisher("bench/pong", express=True)
        sub = s.declare_subscriber("bench/ping")
        print("READY", flush=True)
        for i in range(total):
            if i == warm_up:
                cpu0 = time.process_time()
            sub.recv()
            pub.put(answer)
        report(cpu0)
elif method in ("dgram", "seqpacket"):
    kind = socket.SOCK_DGRAM if method == "dgram" else socket.SOCK_SEQPACKET
    s = socket.socket(socket.AF_UNIX, kind, fileno=int(args[0]))
    print("READY", flush=True)
    for i in range(total):
        if i == warm_up:
            cpu0 = time.process_time()
        s.recv(4096)
        s.send(answer)
    report(cpu0)
elif method == "local_link":
    from bus.local_link import LocalLinkClient
    link = LocalLinkClient.connect(args[0], timeout_s=5.0)
    print("READY", flush=True)
    for i in range(total):
        if i == warm_up:
            cpu0 = time.process_time()
        link.recv(5.0)
        link.send(answer)
    report(cpu0)
    link.close()
else:  # shared memory: [u32 seq to child][u32 seq to parent][pad][state slot 256][answer slot 256]
    mem = mmap.mmap(int(args[0]), 4096)
    to_child, to_parent = ctypes.c_uint32.from_buffer(mem, 0), ctypes.c_uint32.from_buffer(mem, 4)
    if method == "shm-futex":
        libc = ctypes.CDLL(None, use_errno=True)
        SYS_futex = 202
        def wait(word, old):
            while word.value == old:
                libc.syscall(SYS_futex, ctypes.byref(word), 0, old, None, None, 0)
        def wake(word):
            libc.syscall(SYS_futex, ctypes.byref(word), 1, 1, None, None, 0)
    elif method == "shm-eventfd":
        rfd, wfd = int(args[1]), int(args[2])
        one = (1).to_bytes(8, "little")
        def wait(word, old):
            os.read(rfd, 8)
        def wake(word):
            os.write(wfd, one)
    else:  # shm-pipe
        rfd, wfd = int(args[1]), int(args[2])
        def wait(word, old):
            os.read(rfd, 1)
        def wake(word):
            os.write(wfd, b"x")
    print("READY", flush=True)
    seen = 0
    for i in range(total):
        if i == warm_up:
            cpu0 = time.process_time()
        wait(to_child, seen)
        seen = to_child.value
        bytes(mem[64:64 + 152])
        mem[320:320 + size] = answer
        to_parent.value = seen
        wake(to_parent)
    report(cpu0)
    del to_child, to_parent
"""

METHODS = ("zenoh", "dgram", "seqpacket", "shm-eventfd", "shm-futex", "shm-pipe", "local_link")


def _child(method: str, rounds: int, extra: list[str], fds: tuple[int, ...] = ()) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH")) if p)}
    return subprocess.Popen([sys.executable, "-c", CHILD, method, str(rounds), str(WARM_UP), str(ROTORS_BYTES), *extra],
                            stdout=subprocess.PIPE, text=True, start_new_session=True, pass_fds=fds, env=env)


def _summary(times: list[float], own_cpu: float, child_cpu: float, rounds: int) -> dict:
    times.sort()
    return {"rounds": rounds, "median_us": 1e6 * times[len(times) // 2], "p99_us": 1e6 * times[int(0.99 * len(times))],
            "mean_us": 1e6 * sum(times) / len(times), "cpu_us_per_round": 1e6 * (own_cpu + child_cpu) / rounds,
            "cpu_us_per_round_parent": 1e6 * own_cpu / rounds, "cpu_us_per_round_child": 1e6 * child_cpu / rounds}


def _ping(send, recv, rounds: int) -> tuple[list[float], float]:
    """The parent's side: ``send`` a state, ``recv`` the answer, ``rounds`` times after the warm-up."""
    times = []
    cpu0 = 0.0
    for i in range(rounds + WARM_UP):
        if i == WARM_UP:
            cpu0 = time.process_time()
        t0 = time.perf_counter()
        send()
        recv()
        if i >= WARM_UP:
            times.append(time.perf_counter() - t0)
    return times, time.process_time() - cpu0


def _finish(child: subprocess.Popen, times: list[float], own_cpu: float, rounds: int) -> dict:
    child_cpu = float(child.stdout.readline())
    child.wait(10)
    return _summary(times, own_cpu, child_cpu, rounds)


def round_trip(method: str, rounds: int) -> dict:
    """One method's round trips between this process and a child (the child started here, ended here)."""
    payload = bytes(STATE_BYTES)
    if method == "zenoh":
        import zenoh

        from bus.session import loopback_config
        from gcs_tools.sitl.launcher import free_port

        port = free_port("tcp")
        child = _child(method, rounds, [str(port)])
        try:
            child.stdout.readline()
            config = zenoh.Config.from_json5(json.dumps(loopback_config([], [f"tcp/127.0.0.1:{port}"])))
            with zenoh.open(config) as session:
                pub = session.declare_publisher("bench/ping", express=True)
                sub = session.declare_subscriber("bench/pong")
                time.sleep(0.3)
                times, cpu = _ping(lambda: pub.put(payload), sub.recv, rounds)
            return _finish(child, times, cpu, rounds)
        finally:
            child.kill()
            child.wait()
    if method in ("dgram", "seqpacket"):
        kind = socket.SOCK_DGRAM if method == "dgram" else socket.SOCK_SEQPACKET
        ours, theirs = socket.socketpair(socket.AF_UNIX, kind)
        child = _child(method, rounds, [str(theirs.fileno())], (theirs.fileno(),))
        theirs.close()
        try:
            child.stdout.readline()
            times, cpu = _ping(lambda: ours.send(payload), lambda: ours.recv(4096), rounds)
            return _finish(child, times, cpu, rounds)
        finally:
            ours.close()
            child.kill()
            child.wait()
    if method == "local_link":
        from bus.local_link import LocalLinkServer

        server = LocalLinkServer(f"bench-handover-{os.getpid()}")
        child = _child(method, rounds, [server.name])
        try:
            child.stdout.readline()
            deadline = time.monotonic() + 5.0
            while not server.accept(0.1) and time.monotonic() < deadline:
                pass
            times, cpu = _ping(lambda: server.send(payload), lambda: server.recv(5.0), rounds)
            return _finish(child, times, cpu, rounds)
        finally:
            server.close()
            child.kill()
            child.wait()
    return _shared_memory_round_trip(method, rounds, payload)


def _shared_memory_round_trip(method: str, rounds: int, payload: bytes) -> dict:
    import ctypes

    memfd = os.memfd_create("bench-handover")
    os.ftruncate(memfd, 4096)
    mem = mmap.mmap(memfd, 4096)
    words = {"to_child": ctypes.c_uint32.from_buffer(mem, 0), "to_parent": ctypes.c_uint32.from_buffer(mem, 4)}
    extra, fds, own = [str(memfd)], [memfd], []
    if method == "shm-futex":
        libc = ctypes.CDLL(None, use_errno=True)

        def wait(word, old):
            while word.value == old:
                libc.syscall(202, ctypes.byref(word), 0, old, None, None, 0)  # FUTEX_WAIT (shared)

        def wake(word):
            libc.syscall(202, ctypes.byref(word), 1, 1, None, None, 0)  # FUTEX_WAKE
    else:
        if method == "shm-eventfd":
            down, up = os.eventfd(0), os.eventfd(0)
            child_r, child_w, our_r, our_w = down, up, up, down
        else:
            (child_r, our_w), (our_r, child_w) = os.pipe(), os.pipe()
        extra += [str(child_r), str(child_w)]
        fds += [child_r, child_w]
        own = sorted({child_r, child_w, our_r, our_w})
        token = (1).to_bytes(8, "little") if method == "shm-eventfd" else b"x"

        def wait(word, old):
            os.read(our_r, 8)

        def wake(word):
            os.write(our_w, token)
    child = _child(method, rounds, extra, tuple(fds))
    state = {"seq": 0}

    def send():
        mem[64:64 + STATE_BYTES] = payload
        state["seq"] += 1
        words["to_child"].value = state["seq"]
        wake(words["to_child"])

    def recv():
        wait(words["to_parent"], state["seq"] - 1)
        bytes(mem[320:320 + ROTORS_BYTES])

    try:
        child.stdout.readline()
        times, cpu = _ping(send, recv, rounds)
        return _finish(child, times, cpu, rounds)
    finally:
        child.kill()
        child.wait()
        words.clear()  # the views first: a mapping with views on it does not close
        mem.close()
        for fd in {memfd, *own}:
            os.close(fd)


def measure(methods: tuple[str, ...], rounds: int, pinned: bool) -> dict:
    """Every method, the pair on core 0 when ``pinned`` (the child inherits the affinity), else unpinned."""
    previous = os.sched_getaffinity(0)
    if pinned:
        os.sched_setaffinity(0, {0})
    try:
        return {m: round_trip(m, rounds) for m in methods}
    finally:
        os.sched_setaffinity(0, previous)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rounds", type=int, default=5000, help="measured round trips per method and placement")
    parser.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated, of {', '.join(METHODS)}")
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def run(args: argparse.Namespace) -> int:
    methods = tuple(m for m in args.methods.split(",") if m)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        print(f"bench-handover: unknown method(s) {', '.join(unknown)}; known: {', '.join(METHODS)}")
        return 2
    result = {"loadavg_before": os.getloadavg(), "bytes_out": STATE_BYTES, "bytes_back": ROTORS_BYTES}
    result["pinned"] = measure(methods, args.rounds, pinned=True)
    result["unpinned"] = measure(methods, args.rounds, pinned=False)
    result["loadavg_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    load = " ".join(f"{x:.2f}" for x in result["loadavg_before"])
    print(f"lockstep hand-over floor: {STATE_BYTES} B out, {ROTORS_BYTES} B back, two Python processes, "
          f"{args.rounds} round trips each; loadavg {load} (2 cores)")
    for placement in ("pinned", "unpinned"):
        zenoh = result[placement].get("zenoh")
        print(f"  {placement} ({'both on core 0, as sitl pins a lockstep pair' if placement == 'pinned' else 'where the OS puts them'}):")
        for m, r in result[placement].items():
            vs = f"  ({zenoh['cpu_us_per_round'] / r['cpu_us_per_round']:.1f}x less CPU than zenoh)" if zenoh and m != "zenoh" else ""
            print(f"    {m:<12} wall median {r['median_us']:6.1f} us, p99 {r['p99_us']:6.1f}, mean {r['mean_us']:6.1f}; "
                  f"CPU {r['cpu_us_per_round']:6.1f} us per round (parent {r['cpu_us_per_round_parent']:.1f}, "
                  f"child {r['cpu_us_per_round_child']:.1f}){vs}")
    print(f"  loadavg at the end: {' '.join(f'{x:.2f}' for x in result['loadavg_after'])}")
    return 0
