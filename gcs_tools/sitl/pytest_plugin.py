"""pytest plugin for users' MAVLink integration tests: an emulated vehicle per test.

Installed with the package (entry point ``pytest11``), so after ``pip install quadsitl`` a test
can simply ask for it::

    def test_my_mission(emulator):
        link = mavutil.mavlink_connection(emulator.mavlink_url)   # or MAVSDK: emulator.mavsdk_url
        ...

    @pytest.mark.emulator(controller="pid", disturbance="case-ii")
    def test_in_wind(emulator): ...

    def test_two(emulator_factory):
        a, b = emulator_factory(), emulator_factory()

Each emulator is a vehicle process and an autopilot process (lockstep, as fast as they go, unless
the marker says otherwise) on free ports of 127.0.0.1: its own zenoh port, its own MAVLink port
(the autopilot sends there; the ground-station port 14550 stays off so tests never reach a
QGroundControl that happens to run). Every process is ended (process groups) when the test ends,
passed or failed, so tests run in parallel (pytest-xdist: each worker starts its own).
"""

from __future__ import annotations

import signal
import socket
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from gcs_tools.sitl.launcher import Emulator, EmulatorOptions
from quadrotor.disturbance import DEFAULT_FREQUENCY_RAD_S, uniform_disturbance

MARKER = "emulator"
_OPTION_NAMES = {"controller", "disturbance", "lockstep", "speed", "start", "fcu_args", "sim_args"}


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class EmulatedVehicle:
    """What a client needs, and a handle on the processes."""

    process: Emulator
    mavlink_url: str  # pymavlink: mavutil.mavlink_connection(mavlink_url) listens where the autopilot sends
    mavsdk_url: str  # MAVSDK: await system.connect(mavsdk_url) / add_any_connection
    system_id: int
    zenoh_port: int
    log_dir: Path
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
            publisher = session.declare_publisher(VehicleKeys(0).disturbance)
            publisher.put(wire.encode_disturbance(self._disturbance_seq, 0.0, d.linear_amplitude_m_s2,
                                                  d.angular_amplitude_rad_s2, d.frequency_rad_s, d.phase_rad))

    def kill_vehicle(self) -> None:
        """SIGKILL the vehicle process (the autopilot notices: no state)."""
        self.process.kill("sim", 0)

    def restart_vehicle(self) -> None:
        """Start the vehicle again (after ``kill_vehicle``): it begins on the ground at its start."""
        self.process.spawn("sim", 0)

    def kill_autopilot(self, sig: int = signal.SIGKILL) -> None:
        """End the autopilot process (SIGKILL: no chance to save anything; SIGTERM: a clean stop)."""
        self.process.kill("fcu", 0, sig)

    def restart_autopilot(self) -> None:
        self.process.spawn("fcu", 0)

    @property
    def state_dir(self) -> Path:
        """The autopilot's state dir: params.json, mission.json, and log/ (the flight logs that log download and
        FTP serve; put files there to download them)."""
        return self.process.options.state_dir / str(self.process.options.first_instance)

    def logs(self) -> str:
        """Both processes' log output so far (for an assertion message)."""
        return "\n".join(f"--- {p.name}\n{p.read_text()}" for p in sorted(self.log_dir.glob("*.log")))


def start_emulator(directory: Path, ready_timeout_s: float = 15.0, **options) -> EmulatedVehicle:
    """One emulated vehicle on free ports, logs and parameters in ``directory``; ready when this returns."""
    unknown = set(options) - _OPTION_NAMES
    if unknown:
        raise TypeError(f"unknown emulator option(s) {sorted(unknown)}; known: {sorted(_OPTION_NAMES)}")
    options = {"lockstep": True, "speed": 0.0, **options}
    for key in ("fcu_args", "sim_args"):
        if key in options:
            options[key] = tuple(options[key])
    zenoh_port, api_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    process = Emulator(EmulatorOptions(zenoh_base_port=zenoh_port, gcs_base_port=0, api_base_port=api_port,
                                       state_dir=directory / "state", log_dir=directory / "logs", **options))
    process.start()
    try:
        process.wait_ready(ready_timeout_s)
    except BaseException:
        process.stop()
        raise
    return EmulatedVehicle(process, process.mavlink_url(), process.mavsdk_url(), Emulator.system_id(0), zenoh_port,
                           directory / "logs")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}(**options): options of the emulator fixture "
                            f"({', '.join(sorted(_OPTION_NAMES))})")


@pytest.fixture
def emulator_factory(tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    """Start emulators on demand (``emulator_factory(controller="pid")``); all stopped after the test."""
    made: list[EmulatedVehicle] = []
    base = tmp_path_factory.mktemp("quadsitl")

    def make(**options) -> EmulatedVehicle:
        vehicle = start_emulator(base / str(len(made)), **options)
        made.append(vehicle)
        return vehicle

    try:
        yield make
    finally:
        for vehicle in made:
            vehicle.process.stop()


@pytest.fixture
def emulator(request: pytest.FixtureRequest, emulator_factory) -> EmulatedVehicle:
    """One emulated vehicle, ready; options from ``@pytest.mark.emulator(...)``."""
    marker = request.node.get_closest_marker(MARKER)
    return emulator_factory(**(marker.kwargs if marker else {}))
