"""MAVLink 2 signing against the real autopilot process, with signed and unsigned pymavlink clients.

GIVEN an autopilot started with ``--signing-key FILE``: signed commands work, unsigned and badly
signed ones are dropped (only HEARTBEAT and RADIO_STATUS pass unsigned), a replayed frame is
dropped, SETUP_SIGNING is refused while armed and takes effect when disarmed, and the key and the
newest timestamp survive a restart (a frame captured before it is still a replay after it).
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))


def _client(url: str, key: bytes | None):
    os.environ["MAVLINK20"] = "1"
    conn = mavutil.mavlink_connection(url, source_system=245, source_component=190, dialect="common")
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False)
    assert conn.wait_heartbeat(timeout=10) is not None, "no heartbeat from the autopilot"
    return conn


def _param(conn, name: str, timeout_s: float = 1.0):
    """PARAM_REQUEST_READ -> PARAM_VALUE (None when the autopilot does not answer)."""
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=timeout_s)


def _set(conn, name: str, value: float) -> bytes:
    """Send a PARAM_SET and return its frame as it went on the wire (for a replay)."""
    msg = mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    frame = msg.pack(conn.mav)
    conn.write(frame)
    return bytes(frame)


def _replay_changes_nothing(conn, frame: bytes, name: str, value: float, fence: str = "MIS_DURATION") -> None:
    """Send ``frame`` again and check it left ``name`` at ``value``. A read of another parameter (``fence``)
    follows it on the same socket, and the autopilot handles a socket's datagrams in order: every PARAM_VALUE
    before the fence's answer (a taken PARAM_SET is answered with one) and a read after it show ``value``."""
    conn.write(frame)
    conn.mav.param_request_read_send(1, 1, fence.encode(), -1)
    while True:
        answer = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
        assert answer is not None, f"no answer to the read of {fence}"
        if answer.param_id == fence:
            break
        if answer.param_id == name:
            assert answer.param_value == pytest.approx(value), f"the replayed frame set {name}"
    assert _param(conn, name).param_value == pytest.approx(value)


def _wait_value(conn, name: str, value: float, timeout_s: float = 3.0) -> float:
    deadline = time.monotonic() + timeout_s
    got = None
    while time.monotonic() < deadline:
        answer = _param(conn, name, 0.3)
        if answer is not None:
            got = answer.param_value
            if got == pytest.approx(value):
                return got
    return got


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "signing.key"
    path.write_text(KEY.hex() + "\n")
    return path


def test_signed_commands_work_unsigned_and_replayed_ones_are_dropped(emulator_factory, key_file):
    vehicle = emulator_factory(fcu_args=("--signing-key", str(key_file)))
    signed = _client(vehicle.mavlink_url, KEY)
    try:
        # GIVEN a signed client THEN it reads and sets parameters
        assert _param(signed, "MIS_TAKEOFF_ALT").param_value == pytest.approx(2.5)
        first = _set(signed, "MIS_TAKEOFF_ALT", 3.0)
        assert _wait_value(signed, "MIS_TAKEOFF_ALT", 3.0) == pytest.approx(3.0)
        _set(signed, "MIS_TAKEOFF_ALT", 4.0)
        assert _wait_value(signed, "MIS_TAKEOFF_ALT", 4.0) == pytest.approx(4.0)
        # WHEN the first (validly signed) frame is replayed THEN it is dropped: the value stays 4
        _replay_changes_nothing(signed, first, "MIS_TAKEOFF_ALT", 4.0)
    finally:
        signed.close()
    # GIVEN an unsigned client, and one with the wrong key THEN the heartbeat passes but nothing else does
    for key in (None, OTHER_KEY):
        conn = mavutil.mavlink_connection(vehicle.mavlink_url, source_system=246, source_component=190,
                                          dialect="common")
        if key is not None:
            conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: True)
        try:
            assert conn.wait_heartbeat(timeout=10) is not None
            _set(conn, "MIS_TAKEOFF_ALT", 9.0)
            conn.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
            assert conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0) is None
        finally:
            conn.close()
    signed = _client(vehicle.mavlink_url, KEY)
    try:
        assert _param(signed, "MIS_TAKEOFF_ALT").param_value == pytest.approx(4.0)
    finally:
        signed.close()


def test_setup_signing_is_refused_armed_and_the_key_and_timestamp_survive_a_restart(emulator_factory, key_file):
    vehicle = emulator_factory(fcu_args=("--signing-key", str(key_file)))
    conn = _client(vehicle.mavlink_url, KEY)
    try:
        assert conn.recv_match(type="HEARTBEAT", condition="HEARTBEAT.system_status==3", blocking=True,
                               timeout=10) is not None, "no STANDBY heartbeat"
        # WHEN armed THEN a key change is refused, with a STATUSTEXT
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3).result == 0
        conn.mav.setup_signing_send(1, 1, list(OTHER_KEY), 0)
        assert conn.recv_match(type="STATUSTEXT", condition="'Signing key change refused: armed' in STATUSTEXT.text",
                               blocking=True, timeout=3) is not None, "no refusal said"
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        assert conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3).result == 0
        assert conn.recv_match(type="HEARTBEAT", condition="HEARTBEAT.base_mode & 128 == 0", blocking=True,
                               timeout=5) is not None, "no disarmed heartbeat"
        captured = _set(conn, "MIS_TAKEOFF_ALT", 5.0)
        assert _wait_value(conn, "MIS_TAKEOFF_ALT", 5.0) == pytest.approx(5.0)
        _set(conn, "MIS_TAKEOFF_ALT", 6.0)
        assert _wait_value(conn, "MIS_TAKEOFF_ALT", 6.0) == pytest.approx(6.0)
    finally:
        conn.close()
    # WHEN the autopilot restarts THEN the same key still rules and the captured frame is still a replay
    vehicle.kill_autopilot(signal.SIGTERM)
    vehicle.restart_autopilot()
    vehicle.process.wait_ready(15.0)
    conn = _client(vehicle.mavlink_url, KEY)
    try:
        assert _param(conn, "MIS_TAKEOFF_ALT", 3.0).param_value == pytest.approx(6.0)
        _replay_changes_nothing(conn, captured, "MIS_TAKEOFF_ALT", 6.0)
        # WHEN disarmed, a SETUP_SIGNING (signed with the current key) sets a new key THEN the new key rules:
        # the autopilot confirms it signed with the new key (a client still on the old one drops the answer)
        conn.mav.setup_signing_send(1, 1, list(OTHER_KEY), 0)
        conn.setup_signing(OTHER_KEY, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False)
        assert conn.recv_match(type="STATUSTEXT", condition="'Signing key set' in STATUSTEXT.text", blocking=True,
                               timeout=3) is not None, "the new key was not confirmed"
    finally:
        conn.close()
    assert key_file.read_text().strip() == OTHER_KEY.hex()
    other = _client(vehicle.mavlink_url, OTHER_KEY)
    try:
        assert _param(other, "MIS_TAKEOFF_ALT", 3.0).param_value == pytest.approx(6.0)
    finally:
        other.close()
