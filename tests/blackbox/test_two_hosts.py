"""Vehicle and autopilot on two hosts through a zenoh router, the router killed and restarted mid-flight.

Two network namespaces stand for the two hosts (gcs_tools.sitl.netns): host A has the router
(listening on A's address only) and the vehicle, host B the autopilot and the ground station
(pymavlink, on B's own loopback, as the autopilot sends there). Both sides are zenoh clients of the
router. The ground station flies the paper's mission in real time; at altitude the router is
killed. What the design says happens (README, "Vehicles and autopilots on different hosts"):

- the autopilot sees no state for 50 ms: it stops commanding, its heartbeat says CRITICAL and it
  switches to LAND with "Failsafe: state estimate not valid, landing";
- the vehicle sees no rotor command for 50 ms of vehicle time: its ESCs stop the rotors and it falls;
- the router restarted, both clients find it within 100 ms: the state reaches the autopilot again,
  which takes the vehicle wherever it is in LAND (catching it, or, once it is on the ground, the land
  detector disarms it): the flight ends landed and disarmed.

Each process runs in its own process group, all killed in teardown; the namespaces are deleted
whether the test passed or not. The namespaces' ports are their own, so fixed ports cannot collide
with another run's.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import PX4_LAND, PX4_READY, MavLandedState, MavResult, Px4Mode, connect, paper_mission_items
from gcs_tools.sitl.netns import Host, TwoHosts, kill_group, unavailable

pytestmark = [pytest.mark.slow, pytest.mark.netns,
              pytest.mark.skipif(unavailable() is not None, reason=str(unavailable()))]

ROUTER_PORT = 7447
API_PORT = 14540
R1 = (-5.0, 0.0, 0.0)  # the paper's first waypoint: home and start
KILL_ALTITUDE_M = 10.0  # the router dies once the vehicle is this high (on its way to r2 at 15 m)


class Process:
    """A child on a host: stdout read for its READY line, stderr in a log file."""

    def __init__(self, name: str, host: Host, argv: list[str], log_dir: Path) -> None:
        self.name = name
        self.log = log_dir / f"{name}.log"
        with open(self.log, "ab") as err:
            self.popen = host.spawn(argv, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, text=True)
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            if line.startswith("READY "):
                self.ready.set()

    def wait_ready(self, timeout_s: float) -> float:
        started = time.monotonic()
        if not self.ready.wait(timeout_s):
            raise TimeoutError(f"{self.name} not ready within {timeout_s:g} s (exit {self.popen.poll()}): "
                               f"{self.tail()}")
        return time.monotonic() - started

    def tail(self, lines: int = 12) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:]) if self.log.exists() else ""


@pytest.fixture
def two_hosts(tmp_path):
    """The hosts and a list to put every started process in; all killed, then the namespaces deleted."""
    started: list[Process] = []
    hosts = TwoHosts()
    try:
        with hosts:
            yield hosts, started
            for p in started:
                print(f"--- {p.name} (exit {p.popen.poll()}), last lines:\n{p.tail()}")
            for p in started:
                kill_group(p.popen)
            started.clear()
    finally:
        for p in started:  # set-up or the test failed: still every group killed before the namespaces go
            kill_group(p.popen)
    assert not hosts.exists(), "a namespace was left behind"


def test_a_mission_across_two_hosts_survives_a_router_restart_and_ends_landed(two_hosts, tmp_path) -> None:
    hosts, started = two_hosts
    vehicle_host, autopilot_host = hosts.a, hosts.b
    router_endpoint = f"tcp/{vehicle_host.address}:{ROUTER_PORT}"
    router_argv = [sys.executable, "-m", "bus.router", "--listen", router_endpoint]

    def start(name: str, host: Host, argv: list[str]) -> Process:
        process = Process(name, host, argv, tmp_path)
        started.append(process)
        return process

    # GIVEN the router and the vehicle on host A, the autopilot on host B, all clients of the router
    router = start("router", vehicle_host, router_argv)
    router.wait_ready(20.0)
    sim = start("sim", vehicle_host, [sys.executable, "-m", "sim", "--zenoh-router", router_endpoint,
                                      f"--start={R1[0]},{R1[1]},{R1[2]}"])
    fcu = start("fcu", autopilot_host, [sys.executable, "-m", "fcu", "--zenoh-router", router_endpoint,
                                        "--gcs-port", "0", "--api-port", str(API_PORT),
                                        "--state-dir", str(tmp_path / "state")])
    sim.wait_ready(30.0)
    fcu.wait_ready(30.0)
    # AND a ground station on host B flying the paper's mission in real time
    link = autopilot_host.call(connect, f"udpin:127.0.0.1:{API_PORT}", system_id=1, timeout_s=20.0)
    with link:
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 20.0,
                      what="a vehicle state across the router")
        link.upload_mission(paper_mission_items(home_enu_m=R1))
        assert link.arm() == MavResult.ACCEPTED
        assert link.start_mission() == MavResult.ACCEPTED
        high = link.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -KILL_ALTITUDE_M, 30.0,
                             what=f"{KILL_ALTITUDE_M:g} m on the way to r2")

        # WHEN the router is killed mid-flight
        texts_from = len(link.statustexts())
        killed = time.monotonic()
        kill_group(router.popen)
        # THEN the autopilot reports the loss within a second: LAND, and a CRITICAL heartbeat
        text = link.wait_statustext("Failsafe", timeout_s=5.0, after=texts_from)
        critical = link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL, 5.0)
        reported_s = text.wall_s - killed
        assert "state estimate not valid" in text.text and "landing" in text.text, text.text
        assert reported_s < 1.0
        assert Px4Mode.from_custom_mode(critical.custom_mode) == PX4_LAND
        lost_at = link.latest("LOCAL_POSITION_NED")

        # WHEN the router is started again once the loss has been reported
        router = start("router-restarted", vehicle_host, router_argv)
        router_start_s = router.wait_ready(20.0)
        back = time.monotonic()
        # THEN the link re-forms: vehicle time moves on in the autopilot's telemetry within 5 s of the router's start
        resumed = link.wait_for("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > lost_at.time_boot_ms + 100, 5.0,
                                what="the vehicle's state through the restarted router")
        reformed_s = time.monotonic() - back
        outage_s = resumed.time_boot_ms / 1000.0 - lost_at.time_boot_ms / 1000.0
        # AND the flight ends on the ground, disarmed, in LAND until it landed
        with link.subscribe(("LOCAL_POSITION_NED", "HEARTBEAT")) as after_return:
            link.wait_landed_state(MavLandedState.ON_GROUND, timeout_s=60.0)
            link.wait_armed(False, timeout_s=10.0)
            seen = [s.msg for s in after_return.drain()]
        modes = {Px4Mode.from_custom_mode(m.custom_mode) for m in seen
                 if m.get_type() == "HEARTBEAT" and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED}
        assert PX4_LAND in modes and modes <= {PX4_LAND, PX4_READY}, modes  # READY: armed on the ground
        # the LAND failsafe says CRITICAL until it has landed (PX4's failsafe flag), then STANDBY
        link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY, 5.0, include_latest=True)
        heights_m = [-m.z for m in seen if m.get_type() == "LOCAL_POSITION_NED"]
        assert min(heights_m) > -0.1  # on the ground plane, not through it

    print(f"router killed at {-high.z:.1f} m up; failsafe STATUSTEXT after {1000 * reported_s:.0f} ms "
          f"({text.text!r}); router restarted in {router_start_s:.2f} s; state back {1000 * reformed_s:.0f} ms "
          f"after its READY; {outage_s:.2f} s of vehicle time without the link; at the link's return "
          f"{-resumed.z:.1f} m up, descending at {resumed.vz:.1f} m/s; then landed and disarmed")
    # AND the vehicle's own failsafe acted and ended (its log, as the vehicle has no MAVLink)
    sim_log = sim.log.read_text()
    assert "rotors stopped" in sim_log and "rotor commands resumed" in sim_log
