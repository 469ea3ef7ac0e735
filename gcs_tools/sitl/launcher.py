"""Start and stop emulated vehicles: vehicle processes and autopilot processes, each serving a group of instances.

``vehicles_per_process`` vehicles share one vehicle process (``python -m sim --vehicles 0-7``: one
clock, one loop) and one autopilot process (``python -m fcu --vehicles 0-7``); the groups are split
as evenly as that allows. Each vehicle keeps its own keys, zenoh port (base + i), MAVLink system id
and ports and state directory whatever the grouping. Each child runs in its own process group and gets SIGTERM if this process dies (prctl in the
child), so none is orphaned; :meth:`Emulator.stop` ends the groups (SIGTERM, then SIGKILL after
a grace period). Used by ``python -m gcs_tools sitl`` and by tests. :func:`free_port` finds the
loopback ports an emulator (or a test) listens on.
"""

from __future__ import annotations

import itertools
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from quadrotor.scenario import scenario_named

LOOPBACK = "127.0.0.1"
_SOCKET_TYPES = {"tcp": socket.SOCK_STREAM, "udp": socket.SOCK_DGRAM}
# Vehicles per process pair by default: measured (bench fleet), CPU per vehicle-tick falls from 650-710 us in a
# pair of its own to 130-150 us in a pair of 8 (the work itself is ~125 us, ~85 of it the autopilot's); beyond
# 8 the autopilot loop's tick of all its vehicles takes most of its 2 ms period.
DEFAULT_VEHICLES_PER_PROCESS = 8
_handed_out: set[int] = set()
_handed_out_lock = threading.Lock()
_emulators_made = itertools.count()


FIXED_PORTS_FROM = 20000  # free_port's ports: from here up to the kernel's ephemeral range (PX4's 14540-14580,
# 18570 and zenoh's 7447 / 17447 + i lie below)


def _ports_the_kernel_never_picks() -> range:
    """Ports below the kernel's ephemeral range (net.ipv4.ip_local_port_range): a socket bound to port 0, or one
    that sends or connects unbound (every client socket), is given a port of that range, so a port handed out
    from it could be taken by any such socket before its listener binds it (a test's ground-station port was
    once taken so). Empty if the range starts too low."""
    try:
        ephemeral_from = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        ephemeral_from = 32768  # Linux's default
    return range(FIXED_PORTS_FROM, max(ephemeral_from, FIXED_PORTS_FROM))


_port_choice = random.Random()  # its own: a test seeding the random module does not make two runs collide


def free_port(protocol: Literal["tcp", "udp"], consecutive: int = 1) -> int:
    """A port of 127.0.0.1 free now for ``protocol``: the first of ``consecutive`` free ports in a row
    (an emulator's instance i listens on base + i), below the kernel's ephemeral range where it can
    (:func:`_ports_the_kernel_never_picks`). Never the same port twice in this process: two emulators (or a
    vehicle's two MAVLink links) must not get one port. Free *now*: another process may take it before it is
    bound (rare)."""
    kind = _SOCKET_TYPES[protocol]
    candidates = _ports_the_kernel_never_picks()
    for _ in range(100):
        sockets: list[socket.socket] = []
        try:
            first = socket.socket(socket.AF_INET, kind)
            sockets.append(first)
            if len(candidates) > consecutive:
                first.bind((LOOPBACK, _port_choice.randrange(candidates.start, candidates.stop - consecutive)))
            else:
                first.bind((LOOPBACK, 0))
            base = first.getsockname()[1]
            ports = range(base, base + consecutive)
            if ports[-1] > 65535:
                continue
            for port in ports[1:]:  # held open together, so the run is free at one moment
                s = socket.socket(socket.AF_INET, kind)
                sockets.append(s)
                s.bind((LOOPBACK, port))
            with _handed_out_lock:
                if _handed_out.isdisjoint(ports):
                    _handed_out.update(ports)
                    return base
        except OSError:  # a port of the run is taken: another run
            continue
        finally:
            for s in sockets:
                s.close()
    raise OSError(f"no run of {consecutive} free {protocol} port(s) on {LOOPBACK} found")



@dataclass(frozen=True)
class EmulatorOptions:
    vehicles: int = 1
    first_instance: int = 0
    lockstep: bool = False
    speed: float = 0.0
    controller: str | None = None  # None: the autopilot's stored FCU_CONTROLLER (hybrid on a fresh state dir)
    disturbance: str = "none"  # the vehicle's case, quadrotor.scenario.scenario_named: none, case-i, case-ii
    duration_s: float | None = None
    zenoh_base_port: int | None = None  # default: bus.session.ZENOH_BASE_PORT
    zenoh_router: str | None = None  # tcp/ADDRESS:PORT: every process a client of that router (python -m bus.router)
    sim_args: tuple[str, ...] = ()  # extra arguments; "{instance}" is replaced by the instance
    fcu_args: tuple[str, ...] = ()
    log_dir: Path | None = None  # children's stderr to files here (default: this process's stderr)
    pin_lockstep_pairs: bool = False  # lockstep, one vehicle per process: the pair shares one core (and never spins)
    # Vehicles per process pair (None: DEFAULT_VEHICLES_PER_PROCESS); 1: a vehicle and an autopilot process each.
    vehicles_per_process: int | None = None
    # MAVLink: the autopilot sends to 127.0.0.1:<gcs port> and :<api port> (PX4 SITL: 14550 and 14540 + i)
    # from its own port and answers whoever replies. None: those defaults; 0: that link off.
    gcs_base_port: int | None = None
    api_base_port: int | None = None
    state_dir: Path | None = None  # the autopilot's parameters etc. live in <state_dir>/<instance>
    start: str | None = None  # the vehicle's start ('paper' or x,y,z[,yaw_deg]); None: the sim's default
    scripted: str | None = None  # "paper": the autopilot flies the paper's reference from t = 0, no arming
    # The autopilots' --rerun (save:FILE.rrd with "{instance}" for one file each, connect:URL, serve); None: off.
    # All share one recording (rerun_recording_id, default: a fresh one per emulator), one subtree per vehicle.
    rerun: str | None = None
    rerun_recording_id: str | None = None
    # One process at a time, each spawned once the one before it said READY (None: so in real time with several
    # process pairs; all at once otherwise). See Emulator.start.
    start_in_turn: bool | None = None

    def __post_init__(self) -> None:
        scenario_named(self.disturbance)  # a name no vehicle knows is refused here, not in a child's log
        if self.vehicles < 1 or (self.vehicles_per_process is not None and self.vehicles_per_process < 1):
            raise ValueError("vehicles and vehicles_per_process must be at least 1")

    def groups(self) -> list[tuple[int, ...]]:
        """The instances of each process pair: as few pairs as ``vehicles_per_process`` allows, as even as can be."""
        per = self.vehicles_per_process or DEFAULT_VEHICLES_PER_PROCESS
        count = -(-self.vehicles // per)
        size, extra = divmod(self.vehicles, count)
        out, first = [], self.first_instance
        for k in range(count):
            n = size + (1 if k < extra else 0)
            out.append(tuple(range(first, first + n)))
            first += n
        return out

    def starts_in_turn(self) -> bool:
        if self.start_in_turn is not None:
            return self.start_in_turn
        return not self.lockstep and len(self.groups()) > 1


@dataclass
class Child:
    name: str
    instance: int  # the first of its instances
    process: subprocess.Popen
    instances: tuple[int, ...] = ()  # every vehicle it serves
    ready_line: str | None = None
    ready: threading.Event = field(default_factory=threading.Event)
    lines: list[str] = field(default_factory=list)


class Emulator:
    def __init__(self, options: EmulatorOptions, environment: Mapping[str, str] | None = None) -> None:
        self.options = options
        self.environment = dict(environment or {})  # added to every child's environment (the fixture's tag)
        self.children: list[Child] = []
        self.rerun_recording_id = options.rerun_recording_id or str(uuid.uuid4())
        # Lockstep pairs share a core; which one differs between emulators (this process's and others': pids
        # differ), so that the emulators of parallel tests do not all land on core 0.
        self._first_core = os.getpid() + next(_emulators_made)
        self._starter: threading.Thread | None = None  # start_in_turn: spawns the processes after the first
        self._stopping = threading.Event()
        self._started_all = threading.Event()
        self._start_failed: str | None = None

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def port(self, instance: int) -> int:
        from bus.session import ZENOH_BASE_PORT

        return (self.options.zenoh_base_port or ZENOH_BASE_PORT) + instance

    def gcs_port(self, instance: int) -> int:
        base = self.options.gcs_base_port
        return 14550 if base is None else (base + instance if base else 0)

    def api_port(self, instance: int) -> int:
        base = self.options.api_base_port
        return 14540 + instance if base is None else (base + instance if base else 0)

    def mavlink_url(self, instance: int | None = None) -> str:
        """pymavlink connection string for a client on the API link (it listens, the autopilot sends)."""
        return f"udpin:127.0.0.1:{self.api_port(self.options.first_instance if instance is None else instance)}"

    def mavsdk_url(self, instance: int | None = None) -> str:
        """MAVSDK connection URL for the API link."""
        return f"udpin://127.0.0.1:{self.api_port(self.options.first_instance if instance is None else instance)}"

    @staticmethod
    def system_id(instance: int) -> int:
        return 1 + instance

    def group_of(self, instance: int) -> tuple[int, ...]:
        """The instances that share a process with ``instance``."""
        for group in self.options.groups():
            if instance in group:
                return group
        raise ValueError(f"instance {instance} is not one of this emulator's vehicles")

    def command(self, module: str, instance: int) -> list[str]:
        """The command line of the ``module`` process serving ``instance`` (and its group)."""
        o = self.options
        group = self.group_of(instance)
        first = group[0]
        several = len(group) > 1

        def expand(arg: str) -> str:  # several vehicles: "{instance}" is left to the process, one file each
            return arg if several else arg.replace("{instance}", str(first))

        which = ["--vehicles", f"{first}-{group[-1]}"] if several else ["--instance", str(first)]
        cmd = [sys.executable, "-m", module, *which, "--zenoh-port", str(self.port(first))]
        # A lockstep pair of one vehicle hands each tick back and forth. Unpinned (the default), each side spins a
        # little on its local link before it blocks (bus.local_link.SpinBudget): no cross-core wake-up, and the
        # vehicle steps while the autopilot reports. Pinned to one core the two take turns, with a wake-up per
        # hand-over and no spin. Several vehicles pipeline over both cores, and a pinned pair is only as fast as
        # its core is free (bench fleet, N = 16, loaded: unpinned 8.6 and 8.1 vehicle-s per wall s, pinned 1.8
        # and 9.5).
        if o.lockstep and o.pin_lockstep_pairs and not several:
            cmd += ["--cpu", str((self._first_core + o.groups().index(group)) % (os.cpu_count() or 1))]
        if o.zenoh_router is not None:
            cmd += ["--zenoh-router", o.zenoh_router]
        if module == "sim":
            if o.lockstep:
                cmd += ["--lockstep", "--speed", str(o.speed)]
            cmd += ["--disturbance", o.disturbance]  # the vehicle reads the whole case from the name
            if o.start is not None:
                cmd += [f"--start={o.start}"]  # '=': a start like -5,0,0 is not an option
            if o.duration_s is not None:
                cmd += ["--duration", str(o.duration_s)]
            cmd += [expand(a) for a in o.sim_args]
        else:
            if o.controller is not None:
                cmd += ["--controller", o.controller]
            cmd += ["--gcs-port", ",".join(str(self.gcs_port(i)) for i in group),
                    "--api-port", ",".join(str(self.api_port(i)) for i in group)]
            if o.scripted is not None:
                cmd += ["--fly", o.scripted]
            if o.state_dir is not None:
                cmd += ["--state-dir", expand(str(o.state_dir / "{instance}"))]
            if o.rerun is not None:
                instances = range(o.first_instance, o.first_instance + o.vehicles)
                cmd += [f"--rerun={expand(o.rerun)}", "--rerun-recording-id", self.rerun_recording_id,
                        "--rerun-instances", ",".join(str(i) for i in instances)]
            cmd += [expand(a) for a in o.fcu_args]
        return cmd

    def spawn(self, module: str, instance: int) -> Child:
        """Start the ``module`` process serving ``instance`` and its group (also to restart one that was killed)."""
        group = self.group_of(instance)
        label = str(group[0]) if len(group) == 1 else f"{group[0]}-{group[-1]}"
        stderr = None
        if self.options.log_dir is not None:
            self.options.log_dir.mkdir(parents=True, exist_ok=True)
            stderr = open(self.options.log_dir / f"{module}-{label}.log", "ab")  # noqa: SIM115 (kept by Popen)
        env = {**os.environ, **self.environment} if self.environment else None
        process = subprocess.Popen(self.command(module, instance), stdout=subprocess.PIPE, stderr=stderr,
                                   stdin=subprocess.DEVNULL, start_new_session=True, text=True, bufsize=1, env=env)
        child = Child(module, group[0], process, group)
        threading.Thread(target=self._read, args=(child,), daemon=True).start()
        self.children.append(child)
        return child

    def start(self) -> None:
        """Spawn every process pair: at once, or (``options.starts_in_turn``: real time, several pairs) the first
        process now and each next one, from a thread of this object's, once the one before it said READY.

        In turn because a machine whose cores are all busy is paused by its host: on this 2-core VM the real-time
        loops' starts later than 5 ms end at one phase of CLOCK_MONOTONIC's 100 ms (the bare loop's too), and a bare
        loop beside two busy processes had them where it had none alone (docs/field-notes.md, "Real-time loops:
        start-up (issue 15)"). The processes of a fleet starting all at once (imports, vehicles, sessions: 0.7-2.5 s each from spawn to
        READY at load 5) kept both cores busy while the first pairs' loops already flew; one at a time, beside the
        loops already flying there is one process starting, not the whole fleet."""
        self._stopping.clear()
        self._started_all.clear()
        order = [(module, group[0]) for group in self.options.groups() for module in ("sim", "fcu")]
        if not self.options.starts_in_turn():
            for module, instance in order:
                self.spawn(module, instance)
            return
        self.spawn(*order[0])
        self._starter = threading.Thread(target=self._start_in_turn, args=(order[1:],), name="emulator-start",
                                         daemon=True)
        self._starter.start()

    def _start_in_turn(self, order: list[tuple[str, int]]) -> None:
        """The processes after the first, each once the one before it is ready; then this thread stays until
        :meth:`stop`: a child's parent-death signal (bus.process.die_with_parent, PR_SET_PDEATHSIG) comes when the
        *thread* that spawned it ends, not the process (a first version ended here, and its children with it)."""
        for module, instance in order:
            before = self.children[-1]
            while not before.ready.wait(0.02):
                if self._stopping.is_set():
                    return
                if before.process.poll() is not None:
                    self._start_failed = (f"{before.name}[{before.instance}] exited (code {before.process.poll()}) "
                                          f"before it was ready; {len(order)} processes not started after it")
                    return
            if self._stopping.is_set():
                return
            self.spawn(module, instance)
            order = order[1:]
        self._started_all.set()
        self._stopping.wait()

    def wait_ready(self, timeout_s: float = 10.0) -> float:
        """Seconds until every child said READY; raises TimeoutError naming those that did not."""
        started = time.monotonic()
        if self._starter is not None:
            while not self._started_all.wait(0.02) and self._starter.is_alive() \
                    and time.monotonic() - started < timeout_s:
                pass
            if self._start_failed is None and not self._started_all.is_set():
                waiting = self.children[-1]
                raise TimeoutError(f"{waiting.name}[{waiting.instance}] not ready within {timeout_s:g} s (started in "
                                   "turn: the processes after it not started)")
            if self._start_failed is not None:
                raise TimeoutError(self._start_failed)
        for child in self.live():
            left = timeout_s - (time.monotonic() - started)
            if not child.ready.wait(max(left, 0.0)):
                raise TimeoutError(f"{child.name}[{child.instance}] not ready within {timeout_s:g} s "
                                   f"(exit code {child.process.poll()})")
        return time.monotonic() - started

    def live(self) -> list[Child]:
        return [c for c in self.children if c.process.poll() is None]

    def kill(self, module: str, instance: int, sig: int = signal.SIGKILL) -> None:
        """Signal the ``module`` process serving ``instance`` (with its whole group of vehicles) and wait for it."""
        for c in self.live():
            if c.name == module and instance in c.instances:
                _signal_group(c.process, sig)
                c.process.wait(5.0)

    def stop(self, grace_s: float = 1.0) -> dict[str, float]:
        """End every child: SIGTERM to each group, SIGKILL after ``grace_s``. Returns exit times."""
        started = time.monotonic()
        self._stopping.set()  # no more processes started in turn
        if self._starter is not None:
            self._starter.join(5.0)
            self._starter = None
        for c in self.live():
            _signal_group(c.process, signal.SIGTERM)
        exits: dict[str, float] = {}
        for c in self.children:
            left = grace_s - (time.monotonic() - started)
            try:
                c.process.wait(max(left, 0.01))
            except subprocess.TimeoutExpired:
                _signal_group(c.process, signal.SIGKILL)
                c.process.wait(5.0)
            exits[f"{c.name}[{c.instance}]"] = time.monotonic() - started
            _signal_group(c.process, signal.SIGKILL)  # anything left in its group
        return exits

    def _read(self, child: Child) -> None:
        for line in child.process.stdout:
            line = line.rstrip("\n")
            child.lines.append(line)
            if line.startswith("READY "):
                child.ready_line = line[len("READY "):]
                child.ready.set()


def _signal_group(process: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(process.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
