"""Bad input into a flying autopilot (issue #6): it must keep flying, talking, and its mission and parameters.

Black-box: a real-time emulator (vehicle hovering at MIS_TAKEOFF_ALT) and only UDP to 127.0.0.1. Three
kinds of abuse, each followed by the same checks (:func:`assert_unharmed`): the process is alive,
heartbeats kept coming (longest gap), the stored mission downloads exactly as before, every parameter
has its old value, the autopilot log has no "Traceback" / "error handling", and the loop kept its rate
(ticks of the 500 Hz attitude loop from ``--stats``, read after a SIGTERM).

- 100,000 random, truncated, bit-flipped, bad-CRC, spliced and garbage frames built from valid frames
  of every message type of the common dialect (raw UDP; about 2-6 s on 2 cores: in the default run);
- hypothesis-generated well-formed frames of every message the autopilot handles, with random and
  extreme field values (NaN, inf, full-range integers, empty and 16-character parameter names);
- scripted mission-protocol abuse with the exact answers the MAVLink spec asks for.
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mavlink_helpers import wait_vehicle_time
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.bench import robustness as br
from gcs_tools.client import MissionResult, PlanItem, VehicleLink, connect, paper_mission_items

ATTITUDE_HZ = 500.0  # the autopilot's default --attitude-hz
MAX_HEARTBEAT_GAP_S = 1.5  # HEARTBEAT is 1 Hz; QGroundControl calls the link lost after 3.5 s
MIN_TICK_RATE_SHARE = 0.95  # of 500 Hz over the run: the loop "keeps its rate"
FUZZ_FRAMES = 100_000


# ---- helpers -------------------------------------------------------------------------------------


class RawPeer:
    """A second ground station on a plain socket (system 254): sends any message or bytes to the autopilot's
    port and reads what the autopilot answers (it answers every peer it heard a good message from)."""

    def __init__(self, port: int, system_id: int = br.FUZZ_SYSTEM_ID, component_id: int = br.FUZZ_COMPONENT_ID):
        self.address = (br.LOOPBACK, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((br.LOOPBACK, 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, system_id, component_id)
        self.mav.robust_parsing = True
        self.system_id, self.component_id = system_id, component_id
        self.sent = 0

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> RawPeer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def send(self, msg) -> None:
        self.send_bytes(msg.pack(self.mav))

    def send_bytes(self, data: bytes) -> None:
        self.sock.sendto(data, self.address)
        self.sent += 1

    def drain(self) -> None:
        """Forget what arrived so far."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65535)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.05)

    def expect(self, msg_type: str | tuple[str, ...], predicate=lambda m: True, timeout_s: float = 2.0):
        """The next message of ``msg_type`` (a name or several) addressed to us (or broadcast) for which
        ``predicate`` holds; None if none came within ``timeout_s`` [s]."""
        types = (msg_type,) if isinstance(msg_type, str) else msg_type
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() in types and getattr(m, "target_system", self.system_id) in (0, self.system_id) \
                        and predicate(m):
                    return m
        return None


@dataclass
class Flying:
    """A hovering real-time emulator with a client link, a known mission and the parameters it had."""

    vehicle: object
    link: VehicleLink
    stats_path: Path
    port: int
    mission: list[PlanItem]
    params: dict[str, float]
    started_s: float


def param_values(link: VehicleLink) -> dict[str, float]:
    return {p.name: p.value for p in link.param_list()}


def same_params(a: dict[str, float], b: dict[str, float]) -> bool:
    return a.keys() == b.keys() and all(a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k])) for k in a)


def same_mission(a: list[PlanItem], b: list[PlanItem]) -> bool:
    return len(a) == len(b) and all(x.same_as(y) for x, y in zip(a, b))


@pytest.fixture
def flying(emulator_factory, tmp_path):
    """The emulator hovering (real time, ``--stats``), the paper's mission stored, parameters read."""
    stats_path = tmp_path / "fcu-stats.json"
    vehicle = emulator_factory(lockstep=False, fcu_args=("--stats", str(stats_path)))
    started_s = time.monotonic()
    with connect(vehicle.mavlink_url, system_id=vehicle.system_id, timeout_s=15.0) as link:
        link.upload_mission(paper_mission_items())
        mission = link.download_mission()
        assert len(mission) == 9
        br.hover(link)
        yield Flying(vehicle, link, stats_path, br.autopilot_port(vehicle), mission, param_values(link), started_s)


def assert_unharmed(f: Flying, watch: br.HeartbeatWatch, *, mission: list[PlanItem] | None = None) -> dict:
    """The checks after every abuse; returns the autopilot's --stats figures (it is stopped here)."""
    fcu = next(c for c in f.vehicle.process.children if c.name == "fcu")
    assert fcu.process.poll() is None, f"the autopilot died:\n{f.vehicle.logs()[-3000:]}"
    assert watch.max_gap_s < MAX_HEARTBEAT_GAP_S, f"heartbeat gap {watch.max_gap_s:.2f} s"
    expected = f.mission if mission is None else mission
    after = f.link.download_mission()
    assert same_mission(after, expected), f"stored mission changed: {len(expected)} -> {len(after)} items"
    assert same_params(param_values(f.link), f.params), "a parameter changed"
    wall_s = time.monotonic() - f.started_s
    stats = br.stop_and_read_stats(f.vehicle, f.stats_path)
    crashes = br.crash_lines(br.fcu_log(f.vehicle.log_dir))
    assert not crashes, "autopilot log:\n" + "\n".join(crashes[:20])
    realtime = stats["realtime"]
    # The scheduler starts with the first vehicle state, a little after the emulator was ready.
    assert realtime["ticks"] >= MIN_TICK_RATE_SHARE * ATTITUDE_HZ * (wall_s - 1.0), (stats, wall_s)
    print(f"loop: {realtime}; link: {stats['mavlink']}; run {wall_s:.1f} s; heartbeat gap {watch.max_gap_s:.2f} s")
    return stats


# ---- 1. 100,000 bad frames ------------------------------------------------------------------------


def test_corruptions_are_what_they_say():
    # GIVEN a valid frame WHEN corrupted THEN a truncated one is shorter and the others differ from it
    rng = random.Random(1)
    frame = br.random_valid_frames(rng, 1)[0]
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    assert [m.get_type() for m in parser.parse_buffer(frame)] == [mavlink.mavlink_map[frame[7]].msgname]
    assert len(br.corrupt(frame, rng, "truncated")) < len(frame)
    for how in ("bit_flip", "bad_crc", "bad_length"):
        assert br.corrupt(frame, rng, how) != frame
    with pytest.raises(ValueError):
        br.corrupt(frame, rng, "nonsense")


def test_100k_corrupt_frames_leave_the_flying_autopilot_unharmed(flying: Flying):
    # GIVEN 100,000 datagrams: corrupted frames of every message type and 5 % valid ones with random contents
    frames = br.fuzz_frames(random.Random(6), FUZZ_FRAMES)
    assert len(frames) == FUZZ_FRAMES
    # WHEN sent into the hovering autopilot as fast as a bounded loop allows
    with br.HeartbeatWatch(flying.link) as watch:
        result = br.send_all(frames, (br.LOOPBACK, flying.port), batch=100, pause_s=0.003, deadline_s=40.0)
        attitude_hz = br.message_rate_hz(flying.link, "ATTITUDE", 1.0)
    # THEN every datagram went out, telemetry still flows, and nothing was harmed
    assert result.datagrams == FUZZ_FRAMES and result.send_errors == 0
    print(f"fuzz: {result.datagrams} datagrams in {result.seconds:.2f} s ({result.datagrams_per_s:.0f}/s)")
    assert attitude_hz > 40.0
    stats = assert_unharmed(flying, watch)
    link = stats["mavlink"]
    # ... and the autopilot really read them: most corrupt frames were counted as bad
    assert link["bad_frames"] > 0.5 * FUZZ_FRAMES, link
    assert link["rejected_unsigned"] == 0


# ---- 2. well-formed frames of every handled message, random and extreme fields --------------------

SUPPORTED_COMMANDS = (400, 22, 21, 20, 300, 176, 193, 192, 224, 511, 512, 520, 410, 245)
EXTREME_FLOATS = (math.nan, math.inf, -math.inf, 3.4028235e38, -3.4028235e38, 1e-45, -0.0, 0.0, 1.0, -1.0, 21196.0)
NEVER_VALID_PARAM_VALUES = (math.nan, math.inf, -math.inf, 3.4028235e38, -3.4028235e38)


def u(bits: int) -> st.SearchStrategy[int]:
    return st.integers(0, 2**bits - 1)


def i(bits: int) -> st.SearchStrategy[int]:
    return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


floats32 = st.one_of(st.sampled_from(EXTREME_FLOATS), st.floats(width=32))
targets = st.sampled_from((1, 1, 1, 0, 2, 255))  # ours (1), broadcast (0), others
components = st.sampled_from((1, 0, 1, 190))
mission_types = st.one_of(st.sampled_from((0, 0, 1, 2, 255)), u(8))
commands = st.one_of(st.sampled_from(SUPPORTED_COMMANDS), u(16))
mission_commands = st.one_of(st.sampled_from((16, 22, 21, 20, 178, 183, 0, 65535)), u(16))
frames_ = st.one_of(st.sampled_from((0, 1, 2, 3, 4, 5, 6, 10, 11, 99)), u(8))


def param_names(real: list[str]) -> st.SearchStrategy[bytes]:
    return st.one_of(st.just(b""), st.sampled_from([n.encode() for n in real]),
                     st.binary(min_size=16, max_size=16), st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ_", max_size=16)
                     .map(str.encode), st.just(b"X" * 16))


def command_long(target, component, cmd, p, confirmation):
    if cmd == 400 and p[1] == 21196.0:  # a forced disarm drops a flying vehicle: legitimate, not abuse
        p = (p[0], 0.0, *p[2:])
    return mavlink.MAVLink_command_long_message(target, component, cmd, confirmation, *p)


def command_int(target, component, frame, cmd, p, x, y, z):
    if cmd == 400 and p[1] == 21196.0:
        p = (p[0], 0.0, *p[2:])
    return mavlink.MAVLink_command_int_message(target, component, frame, cmd, 0, 0, *p, x, y, z)


FTP_PATHS = (b"/", b"/log", b"params.json", b"mission.json", b"../..", b"/../signing.key", b"@PARAM/param.pck",
             b"etc/extras/component_general.json.xz", b"")


def ftp_payload(seq, session, opcode, size, offset, path) -> bytes:
    return (struct.pack("<HBBBBBBI", seq, session, opcode, size, 0, 0, 0, offset) + path).ljust(251, b"\0")[:251]


def handled_messages(real_params: list[str]) -> st.SearchStrategy:
    """Every message type the autopilot handles, with random / extreme fields. Left out only what would change
    its state legitimately (a valid parameter value, a mission clear, a complete upload, a signing key)."""
    four = st.tuples(floats32, floats32, floats32, floats32)
    three = st.tuples(floats32, floats32, floats32)
    return st.one_of(
        st.builds(mavlink.MAVLink_heartbeat_message, u(8), u(8), u(8), u(32), u(8), u(8)),
        st.builds(lambda t, c, cmd, p, q, conf: command_long(t, c, cmd, p + q, conf),
                  targets, components, commands, four, three, u(8)),
        st.builds(command_int, targets, components, frames_, commands, four, i(32), i(32), floats32),
        st.builds(mavlink.MAVLink_param_request_list_message, targets, components),
        st.builds(mavlink.MAVLink_param_request_read_message, targets, components, param_names(real_params), i(16)),
        # never a value a parameter may take (so the table must stay as it was), any type
        st.builds(mavlink.MAVLink_param_set_message, targets, components, param_names(real_params),
                  st.sampled_from(NEVER_VALID_PARAM_VALUES), u(8)),
        # COUNT >= 2 (0 clears legitimately) and items from seq 1 (so no upload can complete)
        st.builds(mavlink.MAVLink_mission_count_message, targets, components, st.integers(2, 2**16 - 1),
                  mission_types),
        st.builds(lambda t, c, seq, frame, cmd, cur, ac, p, x, y, z, mt: mavlink.MAVLink_mission_item_int_message(
            t, c, seq, frame, cmd, cur, ac, *p, x, y, z, mt),
            targets, components, st.integers(1, 2**16 - 1), frames_, mission_commands, u(8), u(8), four, i(32),
            i(32), floats32, mission_types),
        st.builds(lambda t, c, seq, frame, cmd, p, x, y, z, mt: mavlink.MAVLink_mission_item_message(
            t, c, seq, frame, cmd, 0, 1, *p, x, y, z, mt),
            targets, components, st.integers(1, 2**16 - 1), frames_, mission_commands, four, floats32, floats32,
            floats32, mission_types),
        st.builds(mavlink.MAVLink_mission_request_message, targets, components, u(16), mission_types),
        st.builds(mavlink.MAVLink_mission_request_int_message, targets, components, u(16), mission_types),
        st.builds(mavlink.MAVLink_mission_request_list_message, targets, components, mission_types),
        st.builds(mavlink.MAVLink_mission_ack_message, targets, components, u(8), mission_types),
        st.builds(mavlink.MAVLink_mission_clear_all_message, targets, components,
                  st.integers(1, 254)),  # 0 and 255 (ALL) clear the mission legitimately
        st.builds(mavlink.MAVLink_mission_set_current_message, targets, components, u(16)),
        # a random key to other systems only (ours would switch signing on); ours gets the all-zero key (off)
        st.builds(lambda t, key, ts: mavlink.MAVLink_setup_signing_message(t, 1, key, ts),
                  st.integers(2, 255), st.binary(min_size=32, max_size=32), u(64)),
        st.builds(lambda ts: mavlink.MAVLink_setup_signing_message(1, 1, bytes(32), ts), u(64)),
        # FTP: any bytes, and requests of every opcode on real and escaping paths, any size and offset
        st.builds(mavlink.MAVLink_file_transfer_protocol_message, u(8), targets, components,
                  st.one_of(st.binary(min_size=251, max_size=251),
                            st.builds(ftp_payload, u(16), st.sampled_from((0, 0, 1, 255)), st.integers(0, 20), u(8),
                                      u(32), st.sampled_from(FTP_PATHS)))),
        st.builds(mavlink.MAVLink_log_request_list_message, targets, components, u(16), u(16)),
        st.builds(mavlink.MAVLink_log_request_data_message, targets, components, u(16), u(32), u(32)),
        st.builds(mavlink.MAVLink_log_request_end_message, targets, components),
        st.builds(mavlink.MAVLink_log_erase_message, targets, components),  # refused armed; no logs there anyway
    )


def test_structured_fuzz_of_every_handled_message(flying: Flying):
    real = sorted(flying.params)
    peer = RawPeer(flying.port)
    texts_from = len(flying.link.statustexts())

    @settings(max_examples=300, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(st.lists(handled_messages(real), min_size=1, max_size=12))
    def fuzz(messages):
        for msg in messages:
            peer.send(msg)
        time.sleep(0.002)  # not a wait: the sender's pace (about 2,000 messages/s, the autopilot keeps up)

    # GIVEN the hovering autopilot WHEN ~2,000 generated messages of every handled type arrive
    with peer, br.HeartbeatWatch(flying.link) as watch:
        fuzz()
        sent = peer.sent
        wait_vehicle_time(flying.link, 2.0)  # any upload the fuzz began times out (1.5 s, vehicle time) first
    # THEN it answered on, no upload completed, and nothing was harmed
    texts = [t.text for t in flying.link.statustexts()[texts_from:]]
    assert not any(t.startswith(("Mission accepted", "Signing key set")) for t in texts), texts
    assert any("not supported" in t or "Unknown parameter" in t for t in texts)  # refusals were said
    stats = assert_unharmed(flying, watch)
    print(f"structured fuzz: {sent} messages sent")
    assert stats["mavlink"]["received"] >= 0.9 * sent, (stats["mavlink"], sent)


# ---- 3. mission-protocol abuse ---------------------------------------------------------------------


def _item(seq: int, p: PlanItem, mission_type: int = 0, system: int = 1):
    return p.to_message(seq, system, 1, mission_type=mission_type)


def test_mission_protocol_abuse_leaves_the_stored_mission_intact(flying: Flying):
    good = paper_mission_items()[:3]
    lat, lon = good[0].x, good[0].y

    def ack(peer: RawPeer, timeout_s: float = 2.0) -> int | None:
        m = peer.expect("MISSION_ACK", timeout_s=timeout_s)
        return None if m is None else m.type

    def upload_then_ack(peer: RawPeer, items: list, mission_type: int = 0) -> int | None:
        """A complete upload of ``items`` (messages): COUNT, each item on request; the final ACK's result."""
        peer.drain()
        peer.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), mission_type))
        for seq, msg in enumerate(items):
            # the autopilot asks in the form we last used (legacy MISSION_REQUEST after a MISSION_ITEM)
            if peer.expect(("MISSION_REQUEST_INT", "MISSION_REQUEST"), lambda m, s=seq: m.seq == s) is None:
                return None
            peer.send(msg)
        return ack(peer)

    with RawPeer(flying.port) as peer, br.HeartbeatWatch(flying.link) as watch:
        peer.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # so the autopilot answers us
        assert peer.expect("ATTITUDE") is not None, "the autopilot does not send to a peer it heard from"
        # absurd counts: more than fits, and the largest the field holds
        for count in (1001, 65535):
            peer.send(mavlink.MAVLink_mission_count_message(1, 1, count, 0))
            assert ack(peer) == MissionResult.NO_SPACE
        # wrong mission types: ones that do not exist (fence 1 and rally 2 are served: test_fence_rally_and_items.py)
        for mission_type in (3, 77):
            peer.send(mavlink.MAVLink_mission_count_message(1, 1, 3, mission_type))
            assert ack(peer) == MissionResult.UNSUPPORTED
            peer.send(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
            assert ack(peer) == MissionResult.UNSUPPORTED
        # wrong sequence: item 2 when 0 is expected is re-requested (0), never stored
        peer.drain()
        peer.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
        assert peer.expect("MISSION_REQUEST_INT", lambda m: m.seq == 0) is not None
        peer.send(_item(2, good[2]))
        assert peer.expect("MISSION_REQUEST_INT", lambda m: m.seq == 0) is not None
        # ... an item of another mission type inside the upload is not taken either
        peer.send(_item(0, good[0], mission_type=1))
        mark = len(flying.link.statustexts())
        peer.send(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0))  # and our ACK cancels the upload
        flying.link.wait_statustext("mission upload cancelled by the ground station", 2.0, after=mark)
        assert same_mission(flying.link.download_mission(), flying.mission)
        # items the validator refuses, each as the last of a complete upload: the ACK names what is wrong
        refused = {  # what: (item, its wire form, the ACK the spec asks for)
            "NaN latitude": (PlanItem(16, 3, x=math.nan, y=lon, z=5.0), "float", MissionResult.INVALID_PARAM5_X),
            "inf longitude": (PlanItem(16, 3, x=lat, y=math.inf, z=5.0), "float", MissionResult.INVALID_PARAM6_Y),
            "NaN altitude": (PlanItem.waypoint(lat, lon, math.nan), "int", MissionResult.INVALID_PARAM7),
            "latitude 100 deg": (PlanItem.waypoint(100.0, lon, 5.0), "int", MissionResult.INVALID_PARAM5_X),
            "unsupported frame 99": (PlanItem(16, 99, x=lat, y=lon, z=5.0), "int", MissionResult.UNSUPPORTED_FRAME),
            "unsupported command 183": (PlanItem(183, 3, x=lat, y=lon, z=5.0), "int", MissionResult.UNSUPPORTED),
            "negative hold": (PlanItem.waypoint(lat, lon, 5.0, hold_s=-1.0), "int", MissionResult.INVALID_PARAM1),
        }
        for what, (bad, form, result) in refused.items():
            msgs = [_item(0, good[0]), _item(1, good[1]), bad.to_message(2, 1, 1, int_form=form == "int")]
            got = upload_then_ack(peer, msgs)
            assert got == result, f"{what}: ACK {got}, expected {result.name}"
        # stray ACKs and items outside any upload: nothing answers, nothing changes
        peer.drain()
        for t in (0, 1, 15, 255):
            peer.send(mavlink.MAVLink_mission_ack_message(1, 1, t, 0))
        peer.send(_item(5, good[0]))
        assert peer.expect("MISSION_ACK", timeout_s=0.5) is None
        # requests beyond the mission: INVALID_SEQUENCE
        peer.send(mavlink.MAVLink_mission_request_int_message(1, 1, 65535, 0))
        assert ack(peer) == MissionResult.INVALID_SEQUENCE
        # clear (and a second upload) from another ground station during our upload: DENIED
        peer.drain()
        peer.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
        assert peer.expect("MISSION_REQUEST_INT", lambda m: m.seq == 0) is not None
        peer.send(_item(0, good[0]))
        with RawPeer(flying.port, system_id=253) as other:
            other.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
            assert ack(other) == MissionResult.DENIED
            other.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
            assert ack(other) == MissionResult.DENIED
        # our upload then stalls: the autopilot cancels it after its timeout
        assert ack(peer, timeout_s=4.0) == MissionResult.OPERATION_CANCELLED
    # THEN the stored mission is the one from before, byte for byte, and nothing else was harmed
    assert_unharmed(flying, watch)
