"""pytest plugin for users' MAVLink integration tests: an emulated vehicle per test (or per module).

Installed with the package (entry point ``pytest11``), so after ``pip install quadsitl`` a test
can simply ask for it::

    def test_my_mission(emulator):
        link = mavutil.mavlink_connection(emulator.mavlink_url)   # or MAVSDK: emulator.mavsdk_url
        ...

    @pytest.mark.emulator(controller="pid", disturbance="case-ii")
    def test_in_wind(emulator): ...

    def test_two(emulator_factory):
        a, b = emulator_factory(), emulator_factory()

    @pytest.fixture(scope="module")             # one emulator shared by the tests of a module
    def vehicle(module_emulator_factory):
        return module_emulator_factory(speed=1.0)

Each emulator is a vehicle process and an autopilot process (lockstep, as fast as they go, unless
the options say otherwise; ``vehicles=N``: up to ``vehicles_per_process`` (8) vehicles in each, vehicle i
at ``emulator.process.mavlink_url(i)``, system id 1 + i) on free ports of 127.0.0.1: its own zenoh port, its own MAVLink port
(the autopilot sends there; the ground-station port 14550 stays off so tests never reach a
QGroundControl that happens to run). Every process is ended (process groups) when the test (or
module) ends, passed or failed, so tests run in parallel (pytest-xdist: each worker starts its own).
Then the fixture checks that nothing it started survived: the two processes, whatever they started
(the Rerun sink, a web viewer) and any process a test started with ``factory.environment()``; a
survivor is killed and fails the test (an error at teardown, naming it). A failed test's report
carries the tails of the logs of every emulator running at the time.
"""

from __future__ import annotations

import os
import signal
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from gcs_tools.sitl.launcher import Emulator, EmulatorOptions, free_port
from quadrotor.disturbance import DEFAULT_FREQUENCY_RAD_S, uniform_disturbance

MARKER = "emulator"
# EmulatorOptions the plugin passes on; ports and directories are its own.
_LAUNCHER_OPTIONS = {"vehicles", "first_instance", "lockstep", "speed", "controller", "disturbance", "duration_s",
                     "sim_args", "fcu_args", "pin_lockstep_pairs", "start", "scripted", "rerun", "rerun_recording_id",
                     "vehicles_per_process"}
# The plugin's own: mavlink=False (no MAVLink link at all), gcs_link=True (a second link, on a free port
# instead of QGroundControl's 14550: gcs_url), launch=False (processes not started: the test spawns them).
_PLUGIN_OPTIONS = {"mavlink", "gcs_link", "launch"}
_OPTION_NAMES = _LAUNCHER_OPTIONS | _PLUGIN_OPTIONS
READY_TIMEOUT_S = 20.0
# After the processes were stopped, how long what they started (the Rerun sink flushing) may take to go.
LEFTOVER_GRACE_S = 5.0
LOG_TAIL_LINES = 30
# Every process an emulator starts (and its descendants: they inherit the environment) carries this
# variable, so the teardown finds them even after they left the process group or were orphaned. Tags end
# in "/" so that one is never the prefix of another: a factory's "<id>/", its emulators' "<id>/<n>/".
TAG_VARIABLE = "QUADSITL_FIXTURE_TAG"


class LeftoverProcessError(AssertionError):
    """A process the fixture started was still running after the emulator was stopped."""


@dataclass(frozen=True)
class RunningProcess:
    pid: int
    process_group: int
    command: str


def tagged_processes(tag_prefix: str) -> list[RunningProcess]:
    """Live processes (zombies excluded) whose environment has ``TAG_VARIABLE`` starting with ``tag_prefix``
    (Linux /proc; elsewhere none are found and only the process groups are checked)."""
    needle = f"{TAG_VARIABLE}={tag_prefix}".encode()
    found = []
    try:
        pids = [int(name) for name in os.listdir("/proc") if name.isdigit()]
    except OSError:
        return []
    for pid in pids:
        if pid == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                if not any(entry.startswith(needle) for entry in f.read().split(b"\0")):
                    continue
            with open(f"/proc/{pid}/stat", "rb") as f:
                stat = f.read()
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                command = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        state, _ppid, process_group = stat[stat.rindex(b")") + 2:].split()[:3]
        if state not in (b"Z", b"X"):  # a zombie has ended; only its parent's wait is missing
            found.append(RunningProcess(pid, int(process_group), command))
    return found


def _group_alive(process_group: int) -> bool:
    try:
        os.killpg(process_group, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill(process: RunningProcess) -> None:
    """SIGKILL the process and its group (unless that is this process's own group)."""
    try:
        if process.process_group != os.getpgrp():
            os.killpg(process.process_group, signal.SIGKILL)
        os.kill(process.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def check_nothing_left(tag_prefix: str, process_groups: tuple[int, ...] = (), grace_s: float | None = None,
                       what: str = "the emulator") -> None:
    """Wait up to ``grace_s`` [s] (default LEFTOVER_GRACE_S) for every process tagged ``tag_prefix`` to end; kill
    the survivors and raise LeftoverProcessError naming them. Without /proc, the ``process_groups`` (zombies
    count) are checked."""
    grace_s = LEFTOVER_GRACE_S if grace_s is None else grace_s
    have_proc = os.path.isdir("/proc/self")
    deadline = time.monotonic() + grace_s
    while True:
        if have_proc:
            left = tagged_processes(tag_prefix)
        else:
            left = [RunningProcess(g, g, "(process group)") for g in process_groups if _group_alive(g)]
        if not left:
            return
        if time.monotonic() >= deadline:
            break
        time.sleep(0.05)  # polling /proc: no event tells that an unrelated process ended
    for p in left:
        _kill(p)
    names = "; ".join(f"pid {p.pid} (group {p.process_group}): {p.command}" for p in left)
    raise LeftoverProcessError(f"{len(left)} process(es) started by {what} still ran {grace_s:g} s after it "
                               f"was stopped (now killed): {names}")


@dataclass
class EmulatedVehicle:
    """What a client needs, and a handle on the processes."""

    process: Emulator
    mavlink_url: str | None  # pymavlink: mavutil.mavlink_connection(mavlink_url) listens where the autopilot sends
    mavsdk_url: str | None  # MAVSDK: await system.connect(mavsdk_url) / add_any_connection
    system_id: int
    zenoh_port: int
    log_dir: Path
    gcs_url: str | None = None  # the second link (gcs_link=True), where QGroundControl would listen
    tag: str = ""  # the value of TAG_VARIABLE in its processes' environment
    _disturbance_seq: int = field(default=0, repr=False)

    def set_disturbance(self, amplitude: float, frequency_rad_s: float = DEFAULT_FREQUENCY_RAD_S,
                        phase_rad: float = 0.0) -> None:
        """Inject the Eq. 30 disturbance into the vehicle directly over zenoh (the autopilot is not told):
        |A| = ``amplitude`` [m/s^2 and rad/s^2] along (1, 1, 1)/sqrt(3), at ``frequency_rad_s``."""
        from bus import wire
        from bus.session import VehicleKeys, loopback_config, open_session

        d = uniform_disturbance(amplitude, frequency_rad_s, phase_rad)
        self._disturbance_seq += 1
        config = loopback_config(listen=[], connect=[f"tcp/127.0.0.1:{self.zenoh_port}"])
        with open_session(config) as session:
            publisher = session.declare_publisher(VehicleKeys(self.process.options.first_instance).disturbance)
            publisher.put(wire.encode_disturbance(self._disturbance_seq, 0.0, d.linear_amplitude_m_s2,
                                                  d.angular_amplitude_rad_s2, d.frequency_rad_s, d.phase_rad))

    def kill_vehicle(self) -> None:
        """SIGKILL the vehicle process (the autopilot notices: no state); with several vehicles in that process,
        all of them go (their autopilots fail safe alike)."""
        self.process.kill("sim", self.process.options.first_instance)

    def restart_vehicle(self) -> None:
        """Start the vehicle again (after ``kill_vehicle``): it begins on the ground at its start."""
        self.process.spawn("sim", self.process.options.first_instance)

    def kill_autopilot(self, sig: int = signal.SIGKILL) -> None:
        """End the autopilot process (SIGKILL: no chance to save anything; SIGTERM: a clean stop)."""
        self.process.kill("fcu", self.process.options.first_instance, sig)

    def restart_autopilot(self) -> None:
        self.process.spawn("fcu", self.process.options.first_instance)

    def restart(self, ready_timeout_s: float = READY_TIMEOUT_S) -> None:
        """Stop both processes cleanly (SIGTERM) and start them again: same ports, same state directory."""
        self.process.stop()
        check_nothing_left(self.tag, tuple(c.process.pid for c in self.process.children),
                           what=f"the emulator in {self.log_dir.parent}")
        self.process.start()
        self.process.wait_ready(ready_timeout_s)

    @property
    def state_dir(self) -> Path:
        """The autopilot's state dir: params.json, mission.json, and log/ (the flight logs that log download and
        FTP serve; put files there to download them)."""
        return self.process.options.state_dir / str(self.process.options.first_instance)

    def logs(self) -> str:
        """Both processes' log output so far (for an assertion message)."""
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')}" for p in sorted(self.log_dir.glob("*.log")))

    def log_tail(self, lines: int = LOG_TAIL_LINES) -> str:
        """The last ``lines`` lines of each process's log."""
        out = []
        for path in sorted(self.log_dir.glob("*.log")):
            text = path.read_text(errors="replace").splitlines()[-lines:]
            out.append(f"--- {path} (last {len(text)} lines)\n" + "\n".join(text))
        return "\n".join(out)

    def stop(self, grace_s: float = 1.0) -> dict[str, float]:
        """End every process (SIGTERM to each group, SIGKILL after ``grace_s``), then check that nothing it
        started survived: LeftoverProcessError (after killing them) if something did. Returns exit times."""
        _live_vehicles.pop(id(self), None)
        exits = self.process.stop(grace_s)
        check_nothing_left(self.tag, tuple(c.process.pid for c in self.process.children),
                           what=f"the emulator in {self.log_dir.parent}")
        return exits


_live_vehicles: dict[int, EmulatedVehicle] = {}  # id -> the fixtures' vehicles not stopped yet


def start_emulator(directory: Path, ready_timeout_s: float = READY_TIMEOUT_S, *, tag: str | None = None,
                   **options) -> EmulatedVehicle:
    """One emulated vehicle on free ports, logs and parameters in ``directory``; ready when this returns
    (unless ``launch=False``). Its processes carry ``tag`` (default: a fresh one) in TAG_VARIABLE."""
    unknown = set(options) - _OPTION_NAMES
    if unknown:
        raise TypeError(f"unknown emulator option(s) {sorted(unknown)}; known: {sorted(_OPTION_NAMES)}")
    mavlink, gcs_link, launch = (options.pop(k, d) for k, d in (("mavlink", True), ("gcs_link", False),
                                                               ("launch", True)))
    options = {"lockstep": True, "speed": 0.0, **options}
    for key in ("fcu_args", "sim_args"):
        if key in options:
            options[key] = tuple(options[key])
    vehicles, first = options.get("vehicles", 1), options.get("first_instance", 0)
    zenoh_port = free_port("tcp", vehicles)  # instance i listens on base + i
    # MAVLink: 0 is "that link off"; each link of instance i on its base + i.
    api_port = free_port("udp", vehicles) if mavlink else 0
    gcs_port = free_port("udp", vehicles) if mavlink and gcs_link else 0
    tag = tag or f"{uuid.uuid4().hex}/"
    process = Emulator(EmulatorOptions(zenoh_base_port=zenoh_port - first, gcs_base_port=gcs_port and gcs_port - first,
                                       api_base_port=api_port and api_port - first, state_dir=directory / "state",
                                       log_dir=directory / "logs", **options),
                       environment={TAG_VARIABLE: tag})
    vehicle = EmulatedVehicle(process, process.mavlink_url() if mavlink else None,
                              process.mavsdk_url() if mavlink else None, Emulator.system_id(first), zenoh_port,
                              directory / "logs", f"udpin:127.0.0.1:{gcs_port}" if gcs_port else None, tag)
    if not launch:
        return vehicle
    process.start()
    try:
        process.wait_ready(ready_timeout_s)
    except BaseException as exc:
        tail = vehicle.log_tail()
        vehicle.stop()
        if isinstance(exc, TimeoutError):  # what the processes said, in the error
            raise TimeoutError(f"{exc}\n{tail}") from exc
        raise
    return vehicle


class EmulatorFactory:
    """What ``emulator_factory`` and ``module_emulator_factory`` give: call it (``factory(controller="pid")``,
    also ``ready_timeout_s=``) for a ready emulator; all are stopped and checked at the end of the fixture's scope."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.tag = f"{uuid.uuid4().hex}/"  # its emulators' tags are "<tag><n>/", the test's processes' "<tag>test/"
        self.made: list[EmulatedVehicle] = []

    def __call__(self, **options) -> EmulatedVehicle:
        vehicle = start_emulator(self.directory / str(len(self.made)), tag=f"{self.tag}{len(self.made)}/", **options)
        self.made.append(vehicle)
        _live_vehicles[id(vehicle)] = vehicle  # until its stop(): its logs go into a failed test's report
        return vehicle

    def environment(self) -> dict[str, str]:
        """This process's environment and the factory's tag: for a process a test starts itself (a viewer,
        another ground station) so that the teardown checks it has gone too."""
        return {**os.environ, TAG_VARIABLE: f"{self.tag}test/"}

    def close(self) -> None:
        """Stop every emulator and check that nothing started survived; one error naming every survivor."""
        failures = []
        for vehicle in self.made:
            try:
                vehicle.stop()
            except LeftoverProcessError as exc:
                failures.append(str(exc))
        try:
            check_nothing_left(self.tag, what="the test (processes started with its environment())")
        except LeftoverProcessError as exc:
            failures.append(str(exc))
        if failures:
            raise LeftoverProcessError("\n".join(failures))


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}(**options): options of the emulator fixture "
                            f"({', '.join(sorted(_OPTION_NAMES))})")


def _factory(directory: Path) -> Iterator[EmulatorFactory]:
    factory = EmulatorFactory(directory)
    try:
        yield factory
    finally:
        factory.close()


@pytest.fixture
def emulator_factory(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmulatorFactory]:
    """Start emulators on demand (``emulator_factory(controller="pid")``); all stopped after the test."""
    yield from _factory(tmp_path_factory.mktemp("quadsitl"))


@pytest.fixture(scope="module")
def module_emulator_factory(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmulatorFactory]:
    """The same, for emulators shared by the tests of a module (from a module-scoped fixture); all stopped
    after the module's last test."""
    yield from _factory(tmp_path_factory.mktemp("quadsitl-module"))


@pytest.fixture
def emulator(request: pytest.FixtureRequest, emulator_factory) -> EmulatedVehicle:
    """One emulated vehicle, ready; options from ``@pytest.mark.emulator(...)``."""
    marker = request.node.get_closest_marker(MARKER)
    return emulator_factory(**(marker.kwargs if marker else {}))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    outcome = yield
    report = outcome.get_result()
    if report.failed and call.when in ("setup", "call"):
        for vehicle in list(_live_vehicles.values()):
            report.sections.append((f"emulator logs ({vehicle.log_dir})", vehicle.log_tail()))
