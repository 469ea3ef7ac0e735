"""Files and logs over MAVLink (issue 13) with real clients against a running emulator: MAVSDK 4.1's Ftp,
LogFiles and ComponentMetadata plugins, pymavlink's mavftp (what MAVProxy uses), and plain pymavlink for
what QGroundControl asks first (COMPONENT_METADATA) and for the LOG_* edge cases.

One emulator (lockstep, as fast as it goes) serves the ground tests, with logs planted in its state dir
before it starts: MAVSDK on the API port, pymavlink on the ground-station port. Tests that change the
logs (erase) or fly get their own. Every MAVSDK body is bounded (``run_with_timeout``).
"""

from __future__ import annotations

import asyncio
import json
import lzma
import os
import socket
import time
from pathlib import Path

import pytest
from mavlink_helpers import link_to, run_with_timeout, stop_after_last_use
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.component_metadata import ComponentMetadataAsync, MetadataType
from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError, FtpResult
from mavsdk.asyncio.plugins.log_files import LogFilesAsync, LogFilesError, LogFilesResult
from mavsdk.plugins.component_metadata import ComponentMetadataError
from pymavlink import mavftp, mavutil
from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.component_metadata import MSG_ID_COMPONENT_METADATA, ComponentMetadataMessage
from fcu.mavlink.ftp import crc32_mavlink
from gcs_tools.client import MavResult, VehicleLink, connect
from gcs_tools.sitl.pytest_plugin import EmulatedVehicle

pytestmark = pytest.mark.timeout(120)
BOUND_S = 45.0
FLIGHT_LOG = os.urandom(300_000)  # a flight's log, about 300 kB
EARLIER_LOG = os.urandom(12_345)
LOG_TIMES = {"2024-05-01/09_30_00.ulg": 1_714_555_800, "2024-05-02/14_00_00.ulg": 1_714_658_400}

mavlink.mavlink_map.setdefault(MSG_ID_COMPONENT_METADATA, ComponentMetadataMessage)  # teach pymavlink 397


def plant_logs(state: Path) -> Path:
    """The two logs above in PX4's layout under ``<state>/log``; returns the log directory."""
    log_dir = state / "log"
    for (name, when), content in zip(LOG_TIMES.items(), (EARLIER_LOG, FLIGHT_LOG)):
        path = log_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)
        os.utime(path, (when, when))
    return log_dir


def started_with_logs(vehicle: EmulatedVehicle, logs: bool = True) -> EmulatedVehicle:
    """Start an emulator made with ``launch=False``, the two logs planted first; ready when it has a home."""
    if logs:
        plant_logs(vehicle.state_dir)
    vehicle.process.start()
    vehicle.process.wait_ready(20.0)
    with link_to(vehicle) as link:
        link.wait_for("HOME_POSITION", timeout_s=10.0, include_latest=True)
    return vehicle


@pytest.fixture(scope="module")
def served(module_emulator_factory, request) -> EmulatedVehicle:
    """MAVSDK on the API port; the pymavlink tests on the ground-station port (gcs_link). Ended after its last
    test (the module's own emulators need the cores)."""
    vehicle = started_with_logs(module_emulator_factory(start="0,0,0", gcs_link=True, launch=False))
    stop_after_last_use(request, vehicle.stop)
    return vehicle


def with_mavsdk(session: EmulatedVehicle, body, bound_s: float = BOUND_S):
    async def main():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await m.add_any_connection(session.mavsdk_url)
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK found no autopilot"
            return await body(system)

    return run_with_timeout(main, bound_s)


def gcs_link(session: EmulatedVehicle) -> VehicleLink:
    return connect(session.gcs_url, system_id=session.system_id, timeout_s=10.0, heartbeat_period_s=0.25)


# mavftp ends an operation with no positive completion (a refusal, a listing) after this long without a reply to
# its last request [s]: MAVProxy's setting `ftp set idle_detection_time`, 3.7 s by default, more than 3 s of waiting
# per refusal on a loopback link whose replies arrive within milliseconds. It must exceed read_retry_time (1 s). A
# reply later than this is missed and the operation ends with FtpError.Fail, which no test here accepts.
IDLE_DETECTION_S = 1.5


def mavftp_client(session: EmulatedVehicle):
    """pymavlink's mavftp on the ground-station port (as MAVProxy's ftp module uses it)."""
    conn = mavutil.mavlink_connection(session.gcs_url, source_system=246, source_component=190, dialect="common")
    conn.wait_heartbeat(timeout=10)
    ftp = mavftp.MAVFTP(conn, session.system_id, 1)
    ftp.ftp_settings.idle_detection_time = IDLE_DETECTION_S
    return conn, ftp


# ---- MAVSDK: Ftp ------------------------------------------------------------------------------------


def test_mavsdk_lists_the_root_and_the_log_directories(served):
    async def body(system):
        ftp = FtpAsync(system)
        root = await ftp.list_directory("/")
        day = await ftp.list_directory("/log/2024-05-02")
        return root, day

    root, day = with_mavsdk(served, body)
    names = {e.name: e for e in root.entries}
    assert {"log", "etc"} <= set(names) and "signing.key" not in names
    [log] = day.entries
    assert (log.name, log.size_bytes) == ("14_00_00.ulg", len(FLIGHT_LOG))


@pytest.mark.parametrize("burst", [True, False])
def test_mavsdk_downloads_a_log_by_ftp_byte_for_byte(served, tmp_path, burst):
    async def body(system):
        ftp = FtpAsync(system)
        last = None
        async for result, progress in ftp.download("/log/2024-05-02/14_00_00.ulg", str(tmp_path), burst):
            last = result, progress.bytes_transferred, progress.total_bytes
        return last

    result, _, total = with_mavsdk(served, body)
    assert result == FtpResult.SUCCESS and total in (0, len(FLIGHT_LOG))
    assert (tmp_path / "14_00_00.ulg").read_bytes() == FLIGHT_LOG


def test_mavsdk_compares_files_by_the_autopilots_crc32(served, tmp_path):
    same, other = tmp_path / "same.ulg", tmp_path / "other.ulg"
    same.write_bytes(FLIGHT_LOG)
    other.write_bytes(FLIGHT_LOG[:-1] + bytes([FLIGHT_LOG[-1] ^ 1]))

    async def body(system):
        ftp = FtpAsync(system)
        return (await ftp.are_files_identical(str(same), "/log/2024-05-02/14_00_00.ulg"),
                await ftp.are_files_identical(str(other), "/log/2024-05-02/14_00_00.ulg"))

    assert with_mavsdk(served, body) == (True, False)


def test_mavsdk_writes_are_refused_file_protected_and_change_nothing(served, tmp_path):
    upload = tmp_path / "new.txt"
    upload.write_text("must not arrive")
    before = sorted(p.relative_to(served.state_dir) for p in served.state_dir.rglob("*"))

    async def body(system):
        ftp = FtpAsync(system)
        results = {}
        for what, call in {"remove": lambda: ftp.remove_file("/log/2024-05-02/14_00_00.ulg"),
                           "mkdir": lambda: ftp.create_directory("/log/new"),
                           "rmdir": lambda: ftp.remove_directory("/log/2024-05-01"),
                           "rename": lambda: ftp.rename("/log/2024-05-01", "/log/x")}.items():
            try:
                await call()
                results[what] = FtpResult.SUCCESS
            except FtpError as exc:
                results[what] = exc.result
        try:
            async for _ in ftp.upload(str(upload), "/log"):
                pass
            results["upload"] = FtpResult.SUCCESS
        except FtpError as exc:
            results["upload"] = exc.result
        return results

    results = with_mavsdk(served, body)
    assert all(r == FtpResult.FILE_PROTECTED for r in results.values()), results
    after = sorted(p.relative_to(served.state_dir) for p in served.state_dir.rglob("*"))
    assert [p for p in after if "log" in p.parts] == [p for p in before if "log" in p.parts]


def test_mavsdk_a_missing_file_is_file_does_not_exist(served, tmp_path):
    async def body(system):
        ftp = FtpAsync(system)
        try:
            async for _ in ftp.download("/log/nothing.ulg", str(tmp_path), False):
                pass
        except FtpError as exc:
            return exc.result
        return FtpResult.SUCCESS

    assert with_mavsdk(served, body) == FtpResult.FILE_DOES_NOT_EXIST


# ---- MAVSDK: LogFiles and ComponentMetadata ------------------------------------------------------------


def test_mavsdk_lists_and_downloads_the_logs(served, tmp_path):
    async def body(system):
        logs = LogFilesAsync(system)
        entries = await logs.get_entries()
        last = None
        async for result, _ in logs.download_log_file(entries[1], str(tmp_path / "flight.ulg")):
            last = result
        return entries, last

    entries, last = with_mavsdk(served, body)
    assert [(e.id, e.size_bytes, e.date) for e in entries] == [
        (0, len(EARLIER_LOG), "2024-05-01T09:30:00Z"), (1, len(FLIGHT_LOG), "2024-05-02T14:00:00Z")]
    assert last == LogFilesResult.SUCCESS
    assert (tmp_path / "flight.ulg").read_bytes() == FLIGHT_LOG


def test_mavsdk_reads_the_parameter_metadata_by_component_metadata(served, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # MAVSDK caches by CRC: start empty
    monkeypatch.setenv("HOME", str(tmp_path))

    async def body(system):
        metadata = ComponentMetadataAsync(system)
        await metadata.request_autopilot_component()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            try:
                return (await metadata.get_metadata(1, MetadataType.PARAMETER)).json_metadata
            except ComponentMetadataError:  # NOT_AVAILABLE until it is downloaded
                await asyncio.sleep(0.1)
        raise TimeoutError("no parameter metadata within 20 s")

    doc = json.loads(with_mavsdk(served, body))
    by_name = {p["name"]: p for p in doc["parameters"]}
    assert by_name["MIS_TAKEOFF_ALT"]["units"] == "m" and by_name["MIS_TAKEOFF_ALT"]["max"] == 100.0
    assert [v["description"] for v in by_name["FCU_CONTROLLER"]["values"]] == ["pid", "geometric", "smc", "hybrid"]


# ---- what QGroundControl asks first ---------------------------------------------------------------------


def test_qgroundcontrols_first_question_component_metadata_points_at_files_ftp_serves(served):
    with gcs_link(served) as link:
        assert link.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
        with link.subscribe("COMPONENT_METADATA") as sub:
            assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, MSG_ID_COMPONENT_METADATA) == MavResult.ACCEPTED
            announced = sub.get(3.0, "COMPONENT_METADATA")
    assert announced.uri == "mftp://etc/extras/component_general.json.xz"
    conn, ftp = mavftp_client(served)
    try:
        general_xz = ftp.read("etc/extras/component_general.json.xz", 100_000)
        general_json = lzma.decompress(general_xz)
        assert crc32_mavlink(general_json) == announced.file_crc  # PX4: the CRC of the uncompressed file
        [parameters] = json.loads(general_json)["metadataTypes"]
        assert parameters["uri"] == "mftp://etc/extras/parameters.json.xz"
        params_xz = ftp.read(parameters["uri"][len("mftp://"):], 1_000_000)
        assert crc32_mavlink(params_xz) == parameters["fileCrc"]
        assert {"FCU_CONTROLLER", "HYB_K_POS"} <= {p["name"] for p in json.loads(lzma.decompress(params_xz))["parameters"]}
    finally:
        conn.close()


# ---- pymavlink's mavftp (MAVProxy) -------------------------------------------------------------------------


def test_mavftp_lists_reads_and_checks_the_crc(served):
    conn, ftp = mavftp_client(served)
    try:
        assert ftp.cmd_list(["/log"]).error_code == mavftp.FtpError.Success
        assert sorted((e.name, e.is_dir) for e in ftp.list_result) == [("2024-05-01", True), ("2024-05-02", True)]
        assert ftp.cmd_list(["/log/2024-05-01"]).error_code == mavftp.FtpError.Success
        assert [(e.name, e.size_b) for e in ftp.list_result] == [("09_30_00.ulg", len(EARLIER_LOG))]
        assert ftp.read("/log/2024-05-02/14_00_00.ulg", len(FLIGHT_LOG)) == FLIGHT_LOG  # burst reads
        assert ftp.read("/log/2024-05-01/09_30_00.ulg", 1000, offset=5000) == EARLIER_LOG[5000:6000]
        assert ftp.cmd_crc(["/log/2024-05-01/09_30_00.ulg"]).error_code == mavftp.FtpError.Success
    finally:
        conn.close()


def test_mavftp_paths_out_of_the_root_are_refused_and_said(served, tmp_path):
    # the STATUSTEXT is heard on the API port (mavftp has the ground-station port)
    with link_to(served) as link:
        texts_from = len(link.statustexts())
        conn, ftp = mavftp_client(served)
        try:
            ret = ftp.cmd_list(["/log/../../"])
            assert (ret.error_code, ret.system_error) == (mavftp.FtpError.FailErrno, 13)  # EACCES
            ftp.cmd_get(["/../signing.key", str(tmp_path / "stolen")])
            ret = ftp.process_ftp_reply("OpenFileRO")
            assert ret.error_code == mavftp.FtpError.FailErrno and not (tmp_path / "stolen").exists()
            assert ftp.cmd_rm(["/params.json"]).error_code == mavftp.FtpError.FileProtected
        finally:
            conn.close()
        link.wait_statustext("FTP: refused '/log/../../'", timeout_s=3.0, after=texts_from)


def test_mavproxys_first_question_param_pck_is_file_not_found_as_on_px4(served, tmp_path):
    conn, ftp = mavftp_client(served)
    try:
        ftp.cmd_getparams([str(tmp_path / "params.parm")])
        ret = ftp.process_ftp_reply("getparams")
        assert ret.error_code == mavftp.FtpError.FileNotFound  # MAVProxy then falls back to PARAM_REQUEST_LIST
    finally:
        conn.close()


# ---- LOG_* edge cases with plain pymavlink -------------------------------------------------------------------


def test_log_requests_out_of_range_are_said_and_the_end_of_a_log_is_a_zero_count(served):
    with gcs_link(served) as link:
        texts_from = len(link.statustexts())
        with link.subscribe("LOG_ENTRY") as entries:
            link.send(mavlink.MAVLink_log_request_list_message(served.system_id, 1, 0, 0xFFFF))
            got = [entries.get(3.0, "LOG_ENTRY"), entries.get(3.0, "LOG_ENTRY")]
        assert [(e.id, e.num_logs, e.last_log_num) for e in got] == [(0, 2, 1), (1, 2, 1)]
        link.send(mavlink.MAVLink_log_request_data_message(served.system_id, 1, 9, 0, 90))
        link.wait_statustext("no log 9 (2 logs)", timeout_s=3.0, after=texts_from)
        with link.subscribe("LOG_DATA") as data:
            link.send(mavlink.MAVLink_log_request_data_message(served.system_id, 1, 0, len(EARLIER_LOG), 90))
            end = data.get(3.0, "LOG_DATA at the end")
            link.send(mavlink.MAVLink_log_request_data_message(served.system_id, 1, 0, 12_330, 90))
            last = data.get(3.0, "the last LOG_DATA")
        link.send(mavlink.MAVLink_log_request_end_message(served.system_id, 1))
    assert (end.id, end.ofs, end.count) == (0, len(EARLIER_LOG), 0)
    assert (last.ofs, last.count, bytes(last.data[:last.count])) == (12_330, 15, EARLIER_LOG[12_330:])


def test_no_logs_is_one_entry_with_num_logs_0_and_erase_is_refused_while_armed(emulator_factory):
    session = started_with_logs(emulator_factory(start="0,0,0", launch=False), logs=False)
    with link_to(session) as link:
        with link.subscribe("LOG_ENTRY") as entries:
            link.send(mavlink.MAVLink_log_request_list_message(session.system_id, 1, 0, 0xFFFF))
            none = entries.get(3.0, "LOG_ENTRY")
        assert (none.id, none.num_logs, none.size) == (0, 0, 0)
        log_dir = plant_logs(session.state_dir)
        link.wait_for("HOME_POSITION", timeout_s=10.0, include_latest=True)
        assert link.arm() == MavResult.ACCEPTED and link.takeoff() == MavResult.ACCEPTED
        link.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -1.0, 20.0, what="in the air")
        texts_from = len(link.statustexts())
        link.send(mavlink.MAVLink_log_erase_message(session.system_id, 1))
        link.wait_statustext("Log erase refused: armed", timeout_s=3.0, after=texts_from)
        assert sorted(p.name for p in log_dir.rglob("*.ulg")) == ["09_30_00.ulg", "14_00_00.ulg"]


def test_mavsdk_erases_the_logs_on_the_ground(emulator):
    # GIVEN the pytest plugin's emulator, as a user's test has it, with two logs put in its log directory
    log_dir = plant_logs(emulator.state_dir)

    async def body():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await m.add_any_connection(emulator.mavsdk_url)
            logs = LogFilesAsync(await m.first_autopilot(timeout_s=10.0))
            assert len(await logs.get_entries()) == 2
            # WHEN MAVSDK erases them (on the ground, disarmed)
            await logs.erase_all_log_files()
            deadline = time.monotonic() + 5.0
            while any(log_dir.rglob("*.ulg")) and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            try:
                await logs.get_entries()
            except LogFilesError as exc:
                return exc.result
            return LogFilesResult.SUCCESS

    # THEN they are gone and the list says so; the directory stays for the next flight's log
    assert run_with_timeout(body, BOUND_S) == LogFilesResult.NO_LOGFILES
    assert not any(log_dir.rglob("*.ulg")) and log_dir.is_dir()


# ---- real time: a big download leaves the loop and telemetry alone --------------------------------------------


class RawClient:
    """A fast ground station on a plain socket (large receive buffer), so what is measured is the autopilot."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(5.0)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        _, self.autopilot = self.sock.recvfrom(4096)  # its first datagram: where it sends from

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.autopilot)

    def messages(self):
        data, _ = self.sock.recvfrom(4096)
        return self.mav.parse_buffer(data) or []

    def close(self) -> None:
        self.sock.close()


def test_a_1_mb_log_download_in_real_time_goes_out_over_many_ticks_and_telemetry_keeps_its_rate(emulator_factory):
    big = os.urandom(1_000_000)
    session = emulator_factory(lockstep=False, start="0,0,0", launch=False)
    log_dir = session.state_dir / "log"
    log_dir.mkdir(parents=True)
    (log_dir / "big.ulg").write_bytes(big)
    session.process.start()
    session.process.wait_ready(20.0)
    client = RawClient(int(session.mavlink_url.rsplit(":", 1)[1]))
    try:
        client.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
        client.send(mavlink.MAVLink_log_request_list_message(session.system_id, 1, 0, 0xFFFF))
        received: dict[int, bytes] = {}
        attitudes, heartbeats = 0, []
        started = time.monotonic()
        client.send(mavlink.MAVLink_log_request_data_message(session.system_id, 1, 0, 0, 0xFFFFFFFF))
        while len(received) * 90 < len(big) and time.monotonic() - started < 30.0:
            for m in client.messages():
                kind = m.get_type()
                if kind == "LOG_DATA":
                    received[m.ofs] = bytes(m.data[:m.count])
                elif kind == "ATTITUDE":
                    attitudes += 1
                elif kind == "HEARTBEAT":
                    heartbeats.append(time.monotonic())
        seconds = time.monotonic() - started
    finally:
        client.close()
    assert b"".join(received[ofs] for ofs in sorted(received)) == big
    gaps = [b - a for a, b in zip([started, *heartbeats], heartbeats)]
    print(f"1 MB log in real time: {seconds:.2f} s ({len(big) / seconds / 1e3:.0f} kB/s), "
          f"ATTITUDE {attitudes / seconds:.1f} Hz, longest heartbeat gap {max(gaps, default=0):.2f} s meanwhile")
    # LOG_DATA is paced per 2 ms tick (at most 32 of 90 bytes): 1 MB needs at least 0.7 s of ticks
    assert seconds > len(big) / (32 * 90) * 0.002 * 0.9
    assert attitudes / seconds > 40.0  # 50 Hz asked: the loop and its telemetry were not starved
    assert max(gaps, default=0.0) < 1.5


# ---- the flight log: written per flight, downloaded by MAVSDK's LogFiles, read by PX4's pyulog -------------


def test_a_flight_is_logged_as_a_ulog_mavsdk_downloads_and_pyulog_reads(emulator_factory, tmp_path):
    from pyulog import ULog
    from test_mavlink_mavsdk import Drone, first, with_drone, with_home

    vehicle = with_home(emulator_factory(start="0,0,0"))
    downloaded = tmp_path / "flight.ulg"

    async def body(d: Drone):
        logs = LogFilesAsync(d.system)
        with pytest.raises(LogFilesError):  # GIVEN no flight yet: no log (SDLOG_MODE 0: from arming to disarm)
            await logs.get_entries()
        # WHEN it flies a short flight: up to 3 m, down, disarmed by the land detector
        await d.action.set_takeoff_altitude(3.0)
        await d.action.arm()
        await d.action.takeoff()
        await first(d.telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 2.7, 20.0, "3 m up")
        await d.action.land()
        await d.wait_armed(False, 30.0, "disarmed after landing")
        # THEN the log appears in LOG_REQUEST_LIST once written (the writer moves it in after the disarm)
        deadline = time.monotonic() + 10.0
        while True:
            try:
                entries = await logs.get_entries()
                break
            except LogFilesError:
                assert time.monotonic() < deadline, "no log listed 10 s after the disarm"
                await asyncio.sleep(0.2)
        last = None
        async for result, _ in logs.download_log_file(entries[-1], str(downloaded)):
            last = result
        return entries, last

    entries, last = with_drone(vehicle, body)
    assert len(entries) == 1 and last == LogFilesResult.SUCCESS
    (on_disk,) = (vehicle.state_dir / "log").rglob("*.ulg")
    assert downloaded.read_bytes() == on_disk.read_bytes() and entries[0].size_bytes == on_disk.stat().st_size
    # AND pyulog reads the flight in it: the altitude reached, the armed span, the battery
    parsed = ULog(str(downloaded))
    topics = {d.name: d.data for d in parsed.data_list}
    position, status = topics["vehicle_local_position"], topics["vehicle_status"]
    assert -position["z"].max() == pytest.approx(0.0, abs=0.1) and -position["z"].min() > 2.7
    assert status["arming_state"][0] == 2 and status["arming_state"][-1] == 1  # from arming to the disarm
    armed_s = (status["timestamp"][-1] - status["timestamp"][0]) * 1e-6
    assert 5.0 < armed_s < 30.0
    assert topics["battery_status"]["remaining"][0] == pytest.approx(1.0, abs=0.01)
    assert any("Armed" in m.message for m in parsed.logged_messages)  # the STATUSTEXTs are in it
