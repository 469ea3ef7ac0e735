"""MAVProxy as the ground station: ``wp load`` a QGC WPL 110 file, read it back with ``wp list`` /
``wp save``, and check the vehicle stored exactly that (through a second ground-station link).

MAVProxy is an optional extra (``pip install -e .[mavproxy]``, over 1 GB with its GUI dependencies;
``pip install --no-deps MAVProxy pymavlink pyserial numpy`` is enough headless): the test is
skipped unless ``mavproxy.py`` is on PATH or the ``MAVProxy`` package can be imported.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gcs_tools.client import PlanItem, connect, mavlink
from gcs_tools.sitl.pytest_plugin import EmulatedVehicle

MAVPROXY_SCRIPT = shutil.which("mavproxy.py")
HAVE_MAVPROXY = MAVPROXY_SCRIPT is not None or importlib.util.find_spec("MAVProxy") is not None
pytestmark = [
    pytest.mark.skipif(not HAVE_MAVPROXY, reason="MAVProxy is not installed (optional extra: pip install -e "
                                                 ".[mavproxy]; needs mavproxy.py on PATH or MAVProxy importable)"),
    pytest.mark.timeout(90),
]

HOME = (47.397742, 8.545594, 488.0)
# INDEX CURRENT FRAME CMD P1 P2 P3 P4 X Y Z AUTOCONTINUE; line 0 is the home (MAVProxy sends it as item 0).
WPL_ITEMS = [
    (0, 1, 0, 16, 0, 0, 0, 0, *HOME, 1),
    (1, 0, 3, 22, 0, 0, 0, 0, 47.397742, 8.545594, 5.0, 1),
    (2, 0, 2, 178, 1, 3.0, -1, 0, 0, 0, 0, 1),
    (3, 0, 3, 16, 0, 1.5, 0, 90.0, 47.3978, 8.5457, 6.0, 1),
    (4, 0, 3, 16, 2.0, 0, 0, 0, 47.3979, 8.5458, 7.5, 1),
    (5, 0, 2, 20, 0, 0, 0, 0, 0, 0, 0, 1),
]


def wpl_text(rows) -> str:
    return "QGC WPL 110\n" + "".join("\t".join(f"{v:.7f}" if isinstance(v, float) else str(v) for v in r) + "\n"
                                     for r in rows)


def parse_wpl(text: str) -> list[tuple[float, ...]]:
    lines = text.strip().splitlines()
    assert lines[0].startswith("QGC WPL 110"), lines[0]
    return [tuple(float(v) for v in line.split("\t")) for line in lines[1:]]


def assert_same_rows(got: list[tuple[float, ...]], want) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g[2:4] == (float(w[2]), float(w[3])), f"frame/command of item {w[0]}"
        for i, (a, b) in enumerate(zip(g[4:11], w[4:11])):
            assert a == pytest.approx(b, abs=2e-6), f"item {w[0]} field {i + 4}"


class MavProxy:
    """mavproxy.py headless on the API link, commands on its stdin, its output collected by a thread."""

    def __init__(self, url: str, cwd: Path, env: dict[str, str]) -> None:
        command = [MAVPROXY_SCRIPT] if MAVPROXY_SCRIPT else [sys.executable, "-m", "MAVProxy.mavproxy"]
        self.process = subprocess.Popen(
            [*command, f"--master={url}", "--source-system=250", "--state-basedir", str(cwd)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd,
            start_new_session=True, env=env)
        self.lines: list[str] = []
        self._changed = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            with self._changed:
                self.lines.append(line.rstrip("\n"))
                self._changed.notify_all()

    def send(self, command: str) -> int:
        """Type ``command``; returns the output line count before it (for :meth:`expect`'s ``after``)."""
        with self._changed:
            mark = len(self.lines)
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()
        return mark

    def expect(self, pattern: str, timeout_s: float, after: int = 0) -> re.Match:
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for line in self.lines[after:]:
                    if (m := regex.search(line)) is not None:
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or self.process.poll() is not None:
                    tail = "\n".join(self.lines[-20:])
                    raise AssertionError(f"MAVProxy did not print /{pattern}/ within {timeout_s:g} s:\n{tail}")
                self._changed.wait(left)

    def stop(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.process.pid, sig)
                self.process.wait(2.0)
                return
            except ProcessLookupError:
                return
            except subprocess.TimeoutExpired:
                continue


def test_wp_load_list_and_save_round_trip(emulator_factory, tmp_path: Path) -> None:
    # Paced at real time: MAVProxy answers from a Python loop, and the vehicle's protocol timeouts run on
    # vehicle time (as in PX4 SITL lockstep). MAVProxy has the API port to itself.
    vehicle = emulator_factory(speed=1.0, start="0,0,0", gcs_link=True)
    mission_in = tmp_path / "in.txt"
    mission_in.write_text(wpl_text(WPL_ITEMS))
    # its environment: the fixture's teardown checks that MAVProxy (and whatever it started) has gone too
    proxy = MavProxy(vehicle.mavlink_url, tmp_path, emulator_factory.environment())
    try:
        proxy.expect(r"online system 1", 20.0)
        mark = proxy.send(f"wp load {mission_in}")
        proxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 20.0, after=mark)
        check_stored(vehicle)
        mark = proxy.send("wp list")
        proxy.expect(rf"Saved {len(WPL_ITEMS)} waypoints to", 20.0, after=mark)
        mission_out = tmp_path / "out.txt"
        mark = proxy.send(f"wp save {mission_out}")
        proxy.expect(rf"Saved {len(WPL_ITEMS)} waypoints to {re.escape(str(mission_out))}", 10.0, after=mark)
    finally:
        proxy.stop()
    assert_same_rows(parse_wpl(mission_out.read_text()), WPL_ITEMS)


def check_stored(vehicle: EmulatedVehicle) -> None:
    """The vehicle holds the file's items (downloaded on the other ground-station link)."""
    with connect(vehicle.gcs_url, system_id=vehicle.system_id, source_system=254, timeout_s=5.0) as other:
        stored = other.download_mission()
    want = [PlanItem(int(r[3]), int(r[2]), *map(float, r[4:8]), float(r[8]), float(r[9]), float(r[10]), bool(r[11]))
            for r in WPL_ITEMS]
    assert len(stored) == len(want)
    for got, item in zip(stored, want):
        assert (got.command, got.frame) == (item.command, item.frame)
        assert got.x == pytest.approx(item.x, abs=2e-7) and got.y == pytest.approx(item.y, abs=2e-7)
        assert got.z == pytest.approx(item.z, abs=1e-4)
        assert (got.p1, got.p2, got.p4) == pytest.approx((item.p1, item.p2, item.p4), abs=1e-6)
    assert stored[0].command == mavlink.MAV_CMD_NAV_WAYPOINT  # the home line went up as an ordinary item 0
