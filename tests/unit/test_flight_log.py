"""The flight log: ULog's bytes (fcu/ulog.py), when a log starts and ends (SDLOG_MODE), and a flown log as PX4's
own reader (pyulog) reads it (fcu/flight_log.py).

GIVEN an in-process flight (the pure autopilot and vehicle model) fed to the log writer as the node feeds it
WHEN the vehicle arms, flies and disarms THEN one ULog holds the flight, topic by topic, with PX4's names.
"""

from __future__ import annotations

import math
import re
import struct
import time

import numpy as np
import pytest
from pyulog import ULog
from test_autopilot import Flight

from fcu import ulog
from fcu.core.modes import Arm, CommandResult, Disarm, Land, Mode, Takeoff
from fcu.flight_log import TOPICS, FlightLog, log_ends, log_starts
from quadrotor.geodesy import DEFAULT_ORIGIN

# ---- ULog's bytes ------------------------------------------------------------------------------------------


def test_the_header_is_ulogs_magic_version_and_start_time():
    assert ulog.header(1_234_567) == b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 1_234_567)


def test_the_flag_bits_message_is_40_bytes_of_zeros_after_its_header():
    assert ulog.flag_bits() == struct.pack("<HB", 40, ord("B")) + bytes(40)


def test_a_topic_is_px4s_format_text_packed_without_padding():
    topic = ulog.Topic.parse("vehicle_attitude:uint64_t timestamp;float[4] q;bool valid;")
    assert topic.format_text == "vehicle_attitude:uint64_t timestamp;float[4] q;bool valid;"
    assert topic.struct.size == 8 + 16 + 1
    message = ulog.data(3, topic, (10, 1.0, 0.0, 0.0, 0.0, True))
    assert message[:3] == struct.pack("<HB", 2 + 25, ord("D")) and message[3:5] == struct.pack("<H", 3)


def test_a_topic_without_its_timestamp_first_or_of_an_unknown_type_is_refused():
    with pytest.raises(ValueError, match="timestamp"):
        ulog.Topic("x", [ulog.Field("float", "a")])
    with pytest.raises(ValueError, match="unknown"):
        ulog.Topic("x", [ulog.Field("uint64_t", "timestamp"), ulog.Field("float32", "a")])


def test_info_and_parameters_carry_their_type_in_the_key():
    assert ulog.info("sys_name", "ab") == struct.pack("<HB", 1 + 16 + 2, ord("I")) + b"\x10char[2] sys_nameab"
    assert ulog.parameter("SDLOG_MODE", 0, True)[3:] == b"\x12int32_t SDLOG_MODE" + struct.pack("<i", 0)
    assert ulog.parameter("NAV_ACC_RAD", 2.0, False)[3:] == b"\x11float NAV_ACC_RAD" + struct.pack("<f", 2.0)


# ---- when (SDLOG_MODE) ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode, armed, at_start, starts", [
    (-1, True, True, False), (0, False, True, False), (0, True, False, True),
    (1, False, True, True), (1, False, False, False), (1, True, False, True), (2, False, True, True),
])
def test_a_log_starts_as_px4s_sdlog_mode_says(mode, armed, at_start, starts):
    assert log_starts(mode, armed, at_start) is starts


@pytest.mark.parametrize("mode, armed, armed_in_log, ends", [
    (0, False, True, True), (0, True, True, False), (1, False, False, False), (1, False, True, True),
    (2, False, True, False),
])
def test_a_log_ends_as_px4s_sdlog_mode_says(mode, armed, armed_in_log, ends):
    assert log_ends(mode, armed, armed_in_log) is ends


# ---- a flown log, read by pyulog ---------------------------------------------------------------------------------

class LoggedFlight(Flight):
    """The in-process flight, its snapshot handed to the log at the position rate as the node does."""

    def __init__(self, flight_log_dir, **params) -> None:
        super().__init__(**params)
        self.flight_log = FlightLog(flight_log_dir, self.autopilot.params, origin=DEFAULT_ORIGIN,
                                    software_version="test").start()
        self.ticks = 0

    def step(self, requests=(), gcs_link_lost: bool = False) -> None:
        super().step(requests, gcs_link_lost)
        self.ticks += 1
        if self.ticks % 5 == 0:
            self.flight_log.record(self.telemetry)


def _fly(flight: LoggedFlight, altitude_m: float = 3.0) -> None:
    flight.flight_log.text(flight.t_s, 6, "Ready")  # disarmed: not in the log (SDLOG_MODE 0)
    flight.run_for(0.5)
    assert flight.request(Arm()) == CommandResult.ACCEPTED
    flight.flight_log.text(flight.t_s, 6, "Armed")  # said in the arming tick, before the log opens
    assert flight.request(Takeoff(altitude_m)) == CommandResult.ACCEPTED
    flight.run_until(lambda: flight.mode is Mode.HOLD, 15.0)
    flight.flight_log.text(flight.t_s, 6, "Takeoff complete")
    flight.run_for(1.0)
    assert flight.request(Land()) == CommandResult.ACCEPTED
    flight.run_until(lambda: flight.mode is Mode.DISARMED, 20.0)
    flight.run_for(0.5)


def _logs(log_dir):
    return sorted(log_dir.rglob("*.ulg"))


def test_one_flight_is_one_ulog_that_pyulog_reads_with_the_flight_in_it(tmp_path):
    log_dir = tmp_path / "log"
    flight = LoggedFlight(log_dir)
    _fly(flight)
    flight.flight_log.close()
    # THEN one log, PX4's layout and name, nothing left in the staging directory
    (path,) = _logs(log_dir)
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2}/\d{2}_\d{2}_\d{2}\.ulg", str(path.relative_to(log_dir)))
    assert not list((tmp_path / "log.writing").rglob("*.ulg"))
    assert flight.flight_log.stats.logs == 1 and flight.flight_log.stats.dropped == 0
    # AND pyulog reads every topic, with PX4's names
    parsed = ULog(str(path))
    topics = {d.name: d.data for d in parsed.data_list}
    assert set(topics) == {topic.name for topic, _ in TOPICS} - {"battery_status"}  # no battery in-process
    status = topics["vehicle_status"]
    # the armed span: armed (2) from the first sample, disarmed (1) only in the last
    assert status["arming_state"][0] == 2 and status["arming_state"][-1] == 1 and np.all(status["arming_state"][:-1] == 2)
    assert {4, 17, 18} <= set(status["nav_state"])  # AUTO_LOITER, AUTO_TAKEOFF, AUTO_LAND
    # the altitude reached, NED (z down), and the time base in microseconds of vehicle time
    position = topics["vehicle_local_position"]
    assert position["z"].min() == pytest.approx(-3.0, abs=0.35) and position["z"][-1] == pytest.approx(0.0, abs=0.05)
    assert np.all(position["xy_valid"] == 1) and position["ref_lat"][0] == pytest.approx(DEFAULT_ORIGIN.lat_deg)
    rate_hz = (len(position["timestamp"]) - 1) / ((position["timestamp"][-1] - position["timestamp"][0]) * 1e-6)
    assert rate_hz == pytest.approx(50.0, rel=0.02)
    assert parsed.start_timestamp == position["timestamp"][0]
    # the attitude a unit quaternion, level at the end; the rotors at hover speed in the air
    q = np.stack([topics["vehicle_attitude"][f"q[{i}]"] for i in range(4)])
    assert np.allclose(np.linalg.norm(q, axis=0), 1.0, atol=1e-5)
    outputs = topics["actuator_outputs"]
    assert np.all(outputs["noutputs"] == 4) and outputs["output[0]"].max() > 0.5 * flight.autopilot.vehicle.hover_rotor_speed_rad_s
    assert np.all(outputs["output[4]"] == 0.0)
    setpoint = topics["vehicle_local_position_setpoint"]
    assert setpoint["z"].min() == pytest.approx(-3.0, abs=0.05)
    # AND the parameters at the start and the logged text
    assert parsed.initial_parameters["SDLOG_MODE"] == 0 and parsed.initial_parameters["MIS_TAKEOFF_ALT"] == 2.5
    assert [m.message for m in parsed.logged_messages] == ["Armed", "Takeoff complete"]
    assert parsed.logged_messages[0].log_level_str() == "INFO"
    assert parsed.msg_info_dict["sys_name"] == "quadsitl" and parsed.msg_info_dict["ver_sw"] == "test"
    # AND its size: a few hundred kB per minute of flight
    duration_s = (position["timestamp"][-1] - position["timestamp"][0]) * 1e-6
    assert 4_000 < path.stat().st_size / duration_s < 12_000


def test_sdlog_mode_minus_one_writes_nothing(tmp_path):
    flight = LoggedFlight(tmp_path / "log", SDLOG_MODE=-1)
    assert flight.request(Arm()) == CommandResult.ACCEPTED
    flight.run_for(0.5)
    flight.flight_log.close()
    assert _logs(tmp_path / "log") == [] and flight.flight_log.stats.samples == 0


def test_two_flights_are_two_logs(tmp_path):
    flight = LoggedFlight(tmp_path / "log")
    for _ in range(2):
        assert flight.request(Arm()) == CommandResult.ACCEPTED
        flight.run_for(0.3)
        assert flight.request(Disarm()) == CommandResult.ACCEPTED
        flight.run_for(0.1)
    flight.flight_log.close()
    assert len(_logs(tmp_path / "log")) == 2 and flight.flight_log.stats.logs == 2


def test_a_writer_behind_drops_samples_counts_them_and_the_log_says_where(tmp_path):
    # GIVEN a writer that cannot keep up (not running yet) and room for 20 samples
    flight = Flight()
    flight_log = FlightLog(tmp_path / "log", flight.autopilot.params, capacity=20)
    assert flight.request(Arm()) == CommandResult.ACCEPTED
    for tick in range(400):  # 0.8 s: 80 samples at the position rate
        flight.step()
        if tick % 5 == 0:
            flight_log.record(flight.telemetry)
    # THEN the loop never waited: what did not fit was dropped and counted
    assert flight_log.stats.dropped == 80 - flight_log.stats.samples > 0
    flight.step([Land()])
    flight_log.start()
    flight_log.close()
    # AND the log holds what was queued, and a dropout for the gap
    (path,) = _logs(tmp_path / "log")
    parsed = ULog(str(path))
    assert sum(d.duration for d in parsed.dropouts) == pytest.approx(10 * flight_log.stats.dropped, abs=10)


def test_a_log_a_killed_run_left_half_written_is_moved_in_at_the_next_start(tmp_path):
    staging = tmp_path / "log.writing" / "2026-01-01"
    staging.mkdir(parents=True)
    (staging / "10_00_00.ulg").write_bytes(ulog.header(0) + ulog.flag_bits())
    flight = Flight()
    FlightLog(tmp_path / "log", flight.autopilot.params).start().close()
    assert (tmp_path / "log" / "2026-01-01" / "10_00_00.ulg").exists()
    assert math.isfinite(ULog(str(tmp_path / "log" / "2026-01-01" / "10_00_00.ulg")).start_timestamp)


class LoopLoggedFlight(LoggedFlight):
    """The same flight, its log written by the loop itself (real time): ``slices`` slices of its slack per tick."""

    def __init__(self, flight_log_dir, slices: int = 1, **params) -> None:
        super().__init__(flight_log_dir, **params)
        self.flight_log.hand_to_loop()
        self.slices = slices

    def step(self, requests=(), gcs_link_lost: bool = False) -> None:
        super().step(requests, gcs_link_lost)
        for _ in range(self.slices):
            self.flight_log.write_some(math.inf)


def _content(log_dir) -> list[bytes]:
    return [path.read_bytes() for path in _logs(log_dir)]


def test_a_log_written_by_the_loop_in_its_slack_is_the_threaded_writers_byte_for_byte(tmp_path):
    # GIVEN the same flight twice (two flights of it: two logs), once written by the thread, once by the loop
    threaded, looped = LoggedFlight(tmp_path / "thread"), LoopLoggedFlight(tmp_path / "loop")
    for flight in (threaded, looped):
        _fly(flight)
        _fly(flight)
    queued_at_the_end = len(looped.flight_log._queue)
    for flight in (threaded, looped):
        flight.flight_log.close()
    # THEN the same files: what pyulog reads and every byte
    assert queued_at_the_end == 0  # the loop kept up: one slice of 2 items per tick against a sample every 5
    content = _content(tmp_path / "thread")
    assert len(content) == 2 and _content(tmp_path / "loop") == content
    assert looped.flight_log.stats.logs == 2 and looped.flight_log.stats.dropped == 0
    assert looped.flight_log.stats.write_cpu_s > 0.0  # the loop's slices counted
    parsed = ULog(str(_logs(tmp_path / "loop")[0]))
    assert [m.message for m in parsed.logged_messages] == ["Armed", "Takeoff complete"]


def test_nothing_queued_for_the_loop_is_lost_at_close(tmp_path):
    # GIVEN a loop with no slack at all: every sample of the flight still queued, the writer thread parked
    looped = LoopLoggedFlight(tmp_path / "loop", slices=0)
    _fly(looped)
    assert looped.flight_log.stats.samples > 100 and len(looped.flight_log._queue) > looped.flight_log.stats.samples
    # WHEN the process closes the log
    looped.flight_log.close()
    # THEN all of it is written, as the threaded writer writes it
    threaded = LoggedFlight(tmp_path / "thread")
    _fly(threaded)
    threaded.flight_log.close()
    assert _content(tmp_path / "loop") == _content(tmp_path / "thread") and looped.flight_log.stats.logs == 1


def test_a_log_never_handed_to_a_thread_is_written_at_close(tmp_path):
    flight = Flight()
    flight_log = FlightLog(tmp_path / "log", flight.autopilot.params)  # not started: no writer thread
    assert flight.request(Arm()) == CommandResult.ACCEPTED
    for tick in range(100):
        flight.step()
        if tick % 5 == 0:
            flight_log.record(flight.telemetry)
    flight_log.close()
    (path,) = _logs(tmp_path / "log")
    assert len(ULog(str(path)).get_dataset("vehicle_attitude").data["timestamp"]) == 10  # 50 Hz of 20 samples


def test_a_slice_of_the_slack_starts_or_ends_a_log_only_with_room_for_it(tmp_path):
    # GIVEN a log's start queued and a slack shorter than a start takes
    flight = Flight()
    flight_log = FlightLog(tmp_path / "log", flight.autopilot.params)
    flight_log.hand_to_loop()
    assert flight.request(Arm()) == CommandResult.ACCEPTED
    flight.step()
    flight_log.record(flight.telemetry)
    short_s = time.monotonic() + 1e-4
    # THEN it waits for a longer slack (nothing written), at most LONG_SLICE_DEFERRALS slices
    assert flight_log.write_some(short_s) is False and flight_log._log is None
    flight_log.write_some(math.inf)
    assert flight_log._log is not None and len(flight_log._queue) == 1  # the start alone, then the sample
    flight_log.close()
    assert flight_log.stats.logs == 1

