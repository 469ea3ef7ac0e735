"""The autopilot's Rerun telemetry: a real vehicle/autopilot pair records a flight, read back with Rerun's reader.

Every test gets its processes from the plugin's ``emulator_factory`` (free ports, ended even when it
fails, checked for leftovers: the autopilot's sink process too); Rerun's config, data and cache stay
in the test's temporary directory (no analytics state at home).
"""

from __future__ import annotations

import collections
import time
from pathlib import Path

import numpy as np
import pytest

from fcu.rerun.recorder import FlightRecorder
from fcu.rerun.ring import SampleRing
from fcu.rerun.spec import APPLICATION_ID, DEFAULT_GRPC_PORT, RerunSpec, parse_spec
from gcs_tools.sitl.launcher import free_port
from gcs_tools.sitl.pytest_plugin import check_nothing_left

FLIGHT_S = 3.0
POSITION_HZ = 100.0

@pytest.fixture(autouse=True)
def _private_rerun_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / "xdg" / var.lower()))


def fly_and_record(emulator_factory, rrd: Path, controller: str = "hybrid", speed: float = 0.0) -> None:
    vehicle = emulator_factory(lockstep=True, speed=speed, scripted="paper", controller=controller, mavlink=False,
                               duration_s=FLIGHT_S, rerun=f"save:{rrd}", ready_timeout_s=30.0)
    next(c for c in vehicle.process.children if c.name == "sim").process.wait(60.0)  # it ends after FLIGHT_S
    exits = vehicle.stop(grace_s=20.0)  # SIGTERM: the autopilot closes its recorder, the sink flushes
    assert exits["fcu[0]"] < 20.0, vehicle.logs()


def read_rows(rrd: Path) -> tuple[collections.Counter, set[str], list]:
    """Rows per entity on the timeline, the static entities, and the recordings in the file."""
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    rows: collections.Counter = collections.Counter()
    static: set[str] = set()
    for chunk in reader.stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
        else:
            rows[chunk.entity_path] += chunk.num_rows
    return rows, static, reader.recordings()


def test_a_recorded_flight_holds_every_entity_at_the_position_rate(emulator_factory, tmp_path: Path) -> None:
    # GIVEN the hybrid autopilot and the vehicle in lockstep, recording to a file
    rrd = tmp_path / "flight.rrd"
    # WHEN they fly the first 3 s of the paper's mission
    fly_and_record(emulator_factory, rrd)
    # THEN the file holds one recording of the vehicle's subtree: every time series at the position rate
    rows, static, recordings = read_rows(rrd)
    assert len(recordings) == 1 and recordings[0].application_id == APPLICATION_ID
    # Vehicle time 0 .. 2.998 s in 1500 ticks of 2 ms, one sample every 5th: exactly 300 (lockstep is
    # deterministic and the ring (8192 rows) cannot overflow in 3 s; a drop would show here).
    expected = round(FLIGHT_S * POSITION_HZ)
    series = ["world/vehicle", "world/path", "world/desired", "world/target", "error/position", "error/velocity",
              "euler", "body_rate", "rotors", "wrench/thrust", "wrench/torque", "sliding/position",
              "sliding/attitude", "disturbance"]
    for entity in series:
        assert rows[f"/vehicle/0/{entity}"] == expected, entity
    for entity in ("world/desired_path", "world/waypoints", "log"):  # the plan once, the start text
        assert rows[f"/vehicle/0/{entity}"] >= 1, entity
    assert {"/vehicle/0/world/vehicle/shape/arms", "/vehicle/0/rotors"} <= static  # shape, series names


def test_the_recorded_values_are_the_flight(emulator_factory, tmp_path: Path) -> None:
    # GIVEN a recorded 3 s flight of the paper's mission (hybrid)
    rrd = tmp_path / "flight.rrd"
    fly_and_record(emulator_factory, rrd)
    # WHEN its position error and rotor speeds are read back
    from rerun.chunk import RrdReader

    columns: dict[str, list] = collections.defaultdict(list)
    for chunk in RrdReader(rrd).stream():
        if chunk.is_static or chunk.entity_path not in ("/vehicle/0/error/position", "/vehicle/0/rotors"):
            continue
        batch = chunk.to_record_batch()
        name = next(n for n in batch.schema.names if n.endswith("scalars"))
        columns[chunk.entity_path] += batch.column(name).to_pylist()
    error = np.array(columns["/vehicle/0/error/position"], dtype=float)
    rotors = np.array(columns["/vehicle/0/rotors"], dtype=float)
    # THEN the error norm column is the norm of its axes; the vehicle starts off the reference (the sim's
    # default start is not r1) and the hybrid law brings it in; the design range rides along the rotor
    # speeds, which stay within it
    np.testing.assert_allclose(error[:, 3], np.linalg.norm(error[:, :3], axis=1))
    assert error[-1, 3] < 0.5 < error[0, 3]
    lo, hi = rotors[:, 4], rotors[:, 5]
    assert (rotors[:, :4] >= lo[:, None] - 1e-9).all() and (rotors[:, :4] <= hi[:, None] + 1e-9).all()


def test_a_killed_autopilot_leaves_no_web_viewer_behind(emulator_factory) -> None:
    # GIVEN an autopilot serving the web viewer itself (--rerun serve; no vehicle needed), up
    vehicle = emulator_factory(mavlink=False, launch=False, rerun=f"serve:{free_port('tcp')}:{free_port('tcp')}")
    assert vehicle.process.spawn("fcu", 0).ready.wait(30.0), vehicle.logs()
    # WHEN it is killed (-9)
    vehicle.kill_autopilot()
    # THEN nothing it started outlives it for long (its sink dies with it; so should the viewer)
    check_nothing_left(vehicle.tag, grace_s=1.0)


def test_live_rows_carry_the_wall_time_they_were_taken_and_the_viewer_measures_latency_from_it(emulator_factory, tmp_path: Path) -> None:
    # GIVEN a flight paced at real time, recorded (the viewer's latency figure is now minus the row id's time)
    rrd = tmp_path / "flight.rrd"
    before = time.time()
    fly_and_record(emulator_factory, rrd, speed=1.0)
    after = time.time()
    # WHEN its rows are read back
    from rerun.chunk import RrdReader

    log_time, sim_time, row_time = [], [], []
    for chunk in RrdReader(rrd).stream():
        if chunk.is_static or chunk.entity_path != "/vehicle/0/error/position":
            continue
        batch = chunk.to_record_batch()
        assert "log_time" in batch.schema.names, "a live row without its log time"
        log_time += [t.value / 1e9 for t in batch.column("log_time")]
        sim_time += [t.value / 1e9 for t in batch.column("sim_time")]
        row_time += [int.from_bytes(r[:8], "big") / 1e9 for r in batch.column("rerun.controls.RowId").to_pylist()]
    log_time, sim_time, row_time = np.array(log_time), np.array(sim_time), np.array(row_time)
    order = np.argsort(sim_time)
    log_time, sim_time, row_time = log_time[order], sim_time[order], row_time[order]
    # THEN every sample's log time is a wall time of the flight, advancing with vehicle time (paced at 1x: a
    # second of vehicle time took at least most of a second of wall time, never less)
    assert len(sim_time) == round(FLIGHT_S * POSITION_HZ)
    assert before < log_time[0] and log_time[-1] < after
    assert np.all(np.diff(log_time) >= 0.0)
    assert log_time[-1] - log_time[0] >= 0.9 * (sim_time[-1] - sim_time[0])
    # AND the row ids carry that same time (not when the sink got round to sending the batch, up to 1.2 s later)
    np.testing.assert_allclose(row_time, log_time, atol=1e-6)


def test_spec_parsing_says_what_is_allowed() -> None:
    assert parse_spec("off") == RerunSpec("off")
    assert parse_spec("save:out/a.rrd").target == "out/a.rrd"
    spec = parse_spec("serve:9000:9001")
    assert (spec.kind, spec.grpc_port, spec.web_port) == ("serve", 9000, 9001)
    assert parse_spec("serve").grpc_port == DEFAULT_GRPC_PORT
    assert parse_spec("connect:rerun+http://127.0.0.1:9876/proxy").kind == "connect"
    for bad in ("on", "save:", "serve:x", "connect:rerun+http://10.0.0.2:9876/proxy"):
        with pytest.raises(ValueError):
            parse_spec(bad)


def test_a_full_ring_drops_the_oldest_and_counts_without_blocking() -> None:
    # GIVEN a ring of 4 rows nobody takes from
    ring = SampleRing(4, 2)
    # WHEN 10 rows are pushed
    started = time.perf_counter()
    for i in range(10):
        ring.push((float(i), 0.0))
    # THEN it kept the newest 4 in order, counted 6 drops, and never waited
    assert ring.dropped == 6 and ring.take()[:, 0].tolist() == [6.0, 7.0, 8.0, 9.0]
    assert time.perf_counter() - started < 0.1 and len(ring.take()) == 0


class _BrokenPipe:
    def write(self, data: bytes) -> None:
        raise BrokenPipeError

    def flush(self) -> None:
        raise BrokenPipeError

    def close(self) -> None:
        pass


def test_the_recorder_never_raises_into_the_loop(caplog: pytest.LogCaptureFixture) -> None:
    # GIVEN a recorder whose sink has gone, reading a malformed parameter table
    recorder = FlightRecorder(_BrokenPipe(), 0, params=object(), flush_period_s=0.01)
    recorder._texts.append((0.0, "INFO", "x"))
    # WHEN the loop records malformed telemetry and the flusher flushes
    for _ in range(3):
        recorder.record(None)
    recorder._flush()
    recorder.close()
    # THEN nothing was raised, the errors were counted and logged once, and nothing counts as handed over
    assert recorder.stats.errors >= 3
    assert sum("rerun recorder: error" in r.message for r in caplog.records) == 1
    assert recorder.stats.sent == 0
