"""Unit tests of the pure mission protocol state machine (fcu.mavlink.mission_protocol)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from fcu.mavlink.mission_protocol import (
    CurrentChanged,
    Ignored,
    ItemError,
    MissionCleared,
    MissionItem,
    MissionProtocol,
    MissionReplaced,
    MissionResult,
    MissionType,
    Outputs,
    Peer,
    Rejected,
    SendAck,
    SendCount,
    SendCurrent,
    SendItem,
    SendRequest,
)

GCS = Peer(255, 190)
OTHER = Peer(254, 1)
NAV_WAYPOINT = 16
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
BAD_COMMAND = 999


def wp(seq: int, int_form: bool = True, command: int = NAV_WAYPOINT, mission_type: int = 0, **kw) -> MissionItem:
    """A waypoint near 47.4 N, 8.5 E, 10 m, in the *_INT (1e-7 deg) or legacy (deg) form."""
    lat, lon = 47.4 + 1e-4 * seq, 8.5
    frame = FRAME_GLOBAL_RELATIVE_ALT_INT if int_form else FRAME_GLOBAL_RELATIVE_ALT
    x, y = (round(lat * 1e7), round(lon * 1e7)) if int_form else (lat, lon)
    return MissionItem(seq=seq, frame=frame, command=command, x=x, y=y, z=10.0, mission_type=mission_type,
                       int_form=int_form, **kw)


def reject_bad_command(items: tuple[MissionItem, ...]) -> ItemError | None:
    for i, it in enumerate(items):
        if it.command == BAD_COMMAND:
            return ItemError(i, MissionResult.UNSUPPORTED, f"command {it.command} unsupported")
        if not math.isfinite(it.param1):
            return ItemError(i, MissionResult.INVALID_PARAM1, "param1 not finite")
    return None


def of(outputs: Outputs, kind: type) -> list:
    return [o for o in outputs if isinstance(o, kind)]


def upload(m: MissionProtocol, items: list[MissionItem], peer: Peer = GCS, t0: float = 0.0) -> Outputs:
    """Answer each request with the asked item, as a well-behaved GCS; returns all outputs."""
    out = m.on_count(t0, peer, len(items), items[0].mission_type if items else 0)
    alls = list(out)
    t = t0
    while reqs := of(out, SendRequest):
        t += 0.01
        out = m.on_item(t, peer, items[reqs[-1].seq])
        alls.extend(out)
    return tuple(alls)


@pytest.fixture
def m() -> MissionProtocol:
    return MissionProtocol(reject_bad_command)


# ---- upload ---------------------------------------------------------------------------------------


def test_full_upload_int_form(m: MissionProtocol) -> None:
    # GIVEN an empty vehicle WHEN a GCS uploads 3 MISSION_ITEM_INT
    items = [wp(i) for i in range(3)]
    first = m.on_count(0.0, GCS, 3)
    # THEN it asks for item 0 with MISSION_REQUEST_INT, addressed to the GCS
    assert first == (SendRequest(0, 255, 190, 0, True),)
    out = upload(m, items)
    # THEN each item is requested in order, the mission is stored and ACKed ACCEPTED
    assert [r.seq for r in of(out, SendRequest)] == [0, 1, 2]
    assert of(out, MissionReplaced) == [MissionReplaced(tuple(items))]
    assert of(out, SendAck) == [SendAck(MissionResult.ACCEPTED, 255, 190, 0)]
    assert of(out, SendCurrent) == [SendCurrent(0, 3)]
    assert m.items() == tuple(items) and m.current_seq == 0 and not m.upload_in_progress


def test_full_upload_legacy_form_is_answered_with_legacy_requests(m: MissionProtocol) -> None:
    # GIVEN a legacy GCS sending float MISSION_ITEM
    items = [wp(i, int_form=False) for i in range(3)]
    # WHEN it uploads
    out = upload(m, items)
    # THEN after its first legacy item, requests are legacy MISSION_REQUEST; the mission is stored as received
    assert [r.int_form for r in of(out, SendRequest)] == [True, False, False]
    assert m.items() == tuple(items)
    assert of(out, SendAck)[-1].result == MissionResult.ACCEPTED
    # AND a second upload from the same peer starts with the legacy form already
    assert m.on_count(1.0, GCS, 1)[0].int_form is False


def test_count_zero_clears(m: MissionProtocol) -> None:
    # GIVEN a stored mission WHEN the GCS sends MISSION_COUNT 0
    upload(m, [wp(0), wp(1)])
    out = m.on_count(1.0, GCS, 0)
    # THEN the mission is cleared and ACKed
    assert of(out, MissionCleared) == [MissionCleared(0)]
    assert of(out, SendAck) == [SendAck(MissionResult.ACCEPTED, 255, 190, 0)]
    assert m.items() == ()


def test_clear_all(m: MissionProtocol) -> None:
    # GIVEN a stored mission WHEN MISSION_CLEAR_ALL arrives THEN it is cleared and ACKed
    upload(m, [wp(0), wp(1)])
    m.set_current(0.5, 1)
    out = m.on_clear_all(1.0, GCS)
    assert MissionCleared(0) in out and of(out, SendAck)[-1].result == MissionResult.ACCEPTED
    assert m.items() == () and m.current_seq == 0


def test_out_of_order_item_re_requests_expected(m: MissionProtocol) -> None:
    # GIVEN an upload waiting for item 1
    m.on_count(0.0, GCS, 3)
    m.on_item(0.01, GCS, wp(0))
    # WHEN item 2 arrives first THEN item 1 is requested again and item 2 not stored
    out = m.on_item(0.02, GCS, wp(2))
    assert of(out, SendRequest) == [SendRequest(1, 255, 190, 0, True)]
    # WHEN the rest comes in order THEN the mission is complete and correct
    m.on_item(0.03, GCS, wp(1))
    out = m.on_item(0.04, GCS, wp(2))
    assert of(out, SendAck)[0].result == MissionResult.ACCEPTED
    assert [it.seq for it in m.items()] == [0, 1, 2]


def test_duplicate_item_ignored(m: MissionProtocol) -> None:
    # GIVEN an upload waiting for item 2 WHEN item 1 is received again
    m.on_count(0.0, GCS, 3)
    m.on_item(0.01, GCS, wp(0))
    m.on_item(0.02, GCS, wp(1))
    out = m.on_item(0.03, GCS, wp(1))
    # THEN it is ignored and item 2 is re-requested; nothing is stored yet
    assert of(out, SendRequest) == [SendRequest(2, 255, 190, 0, True)] and of(out, Ignored)
    assert m.items() == ()
    out = m.on_item(0.04, GCS, wp(2))
    assert len(m.items()) == 3


def test_lost_ack_last_item_resent_gets_ack_again(m: MissionProtocol) -> None:
    # GIVEN a completed upload WHEN the GCS re-sends the last item (our ACK was lost)
    upload(m, [wp(0), wp(1)])
    out = m.on_item(1.0, GCS, wp(1))
    # THEN the ACK is sent again and the mission is unchanged
    assert out == (SendAck(MissionResult.ACCEPTED, 255, 190, 0),)
    assert len(m.items()) == 2


def test_timeouts_retry_then_cancel_keeping_old_mission(m: MissionProtocol) -> None:
    # GIVEN a stored mission and a new upload that stalls after item 0
    old = [wp(0), wp(1)]
    upload(m, old)
    m.on_count(10.0, GCS, 3)
    m.on_item(10.0, GCS, wp(0, command=17))
    # WHEN time passes with no item (ticks every 50 ms)
    outs = []
    t = 10.0
    while t < 12.0:
        t += 0.05
        outs.append((t, m.poll(t)))
    # THEN item 1 is re-requested every 250 ms, 5 times, then the upload is cancelled at 1.5 s
    retries = [(round(t, 2), o) for t, out in outs for o in out if isinstance(o, SendRequest)]
    assert [o.seq for _, o in retries] == [1] * 5
    assert [t for t, _ in retries] == pytest.approx([10.25, 10.5, 10.75, 11.0, 11.25])
    acks = [(round(t, 2), o) for t, out in outs for o in out if isinstance(o, SendAck)]
    assert acks == [(11.5, SendAck(MissionResult.OPERATION_CANCELLED, 255, 190, 0))]
    assert any(isinstance(o, Rejected) for _, out in outs for o in out)
    # AND the old mission is intact, and no upload is in progress
    assert m.items() == tuple(old) and not m.upload_in_progress
    # AND a late item is ignored
    assert of(m.on_item(12.1, GCS, wp(1)), Ignored)
    assert m.items() == tuple(old)


def test_progress_resets_retries(m: MissionProtocol) -> None:
    # GIVEN an upload where each item comes only after two re-requests
    m.on_count(0.0, GCS, 4)
    t = 0.0
    for i in range(4):
        for _ in range(2):
            t += 0.25
            assert of(m.poll(t), SendRequest)[0].seq == i
        t += 0.1
        m.on_item(t, GCS, wp(i))
    # THEN the slow but steady upload completes (5 s overall is not a timeout)
    assert len(m.items()) == 4


def test_validator_error_keeps_old_mission_and_acks_item_code(m: MissionProtocol) -> None:
    # GIVEN a stored mission WHEN an upload has an unsupported command at index 1
    old = [wp(0)]
    upload(m, old)
    out = upload(m, [wp(0), wp(1, command=BAD_COMMAND), wp(2)])
    # THEN the ACK carries the validator's code, a STATUSTEXT reason is given, and the old mission stays
    assert of(out, SendAck) == [SendAck(MissionResult.UNSUPPORTED, 255, 190, 0)]
    assert "item 1" in of(out, Rejected)[0].reason
    assert not of(out, MissionReplaced)
    assert m.items() == tuple(old)


def test_nan_param_is_the_validators_decision() -> None:
    # GIVEN a NaN param1 WHEN the validator refuses non-finite params THEN INVALID_PARAM1 and nothing stored
    strict = MissionProtocol(reject_bad_command)
    out = upload(strict, [wp(0, param1=math.nan)])
    assert of(out, SendAck)[0].result == MissionResult.INVALID_PARAM1 and strict.items() == ()
    # WHEN the default validator accepts anything THEN the NaN is stored as received
    lax = MissionProtocol()
    upload(lax, [wp(0, param4=math.nan)])
    assert math.isnan(lax.items()[0].param4)


def test_second_peer_refused_while_first_completes(m: MissionProtocol) -> None:
    # GIVEN GCS uploading 2 items, item 0 received
    m.on_count(0.0, GCS, 2)
    m.on_item(0.01, GCS, wp(0))
    # WHEN another peer starts an upload, sends an item, or clears
    out = m.on_count(0.02, OTHER, 5)
    # THEN it is refused with DENIED addressed to it
    assert of(out, SendAck) == [SendAck(MissionResult.DENIED, 254, 1, 0)]
    assert of(m.on_item(0.03, OTHER, wp(1, command=17)), Ignored)
    assert of(m.on_clear_all(0.035, OTHER), SendAck)[0].result == MissionResult.DENIED
    # AND the first upload completes with its own items
    out = m.on_item(0.04, GCS, wp(1))
    assert of(out, SendAck) == [SendAck(MissionResult.ACCEPTED, 255, 190, 0)]
    assert m.items() == (wp(0), wp(1))


def test_new_count_from_same_peer_restarts(m: MissionProtocol) -> None:
    # GIVEN an upload of 3 with item 0 received WHEN the same peer sends COUNT 2
    m.on_count(0.0, GCS, 3)
    m.on_item(0.01, GCS, wp(0, command=17))
    out = m.on_count(0.02, GCS, 2)
    # THEN item 0 is requested again and the 2-item mission is what is stored
    assert out == (SendRequest(0, 255, 190, 0, True),)
    m.on_item(0.03, GCS, wp(0))
    m.on_item(0.04, GCS, wp(1))
    assert m.items() == (wp(0), wp(1))


def test_gcs_ack_cancels_its_upload(m: MissionProtocol) -> None:
    # GIVEN an upload in progress WHEN the GCS sends MISSION_ACK (cancel) THEN the upload ends, old mission kept
    upload(m, [wp(0)])
    m.on_count(1.0, GCS, 3)
    m.on_item(1.01, GCS, wp(0, command=17))
    out = m.on_ack(1.02, GCS, MissionResult.OPERATION_CANCELLED)
    assert of(out, Rejected) and not m.upload_in_progress and m.items() == (wp(0),)
    assert m.poll(5.0) == ()


@pytest.mark.parametrize("mission_type", [MissionType.FENCE, MissionType.RALLY, 7])
def test_unsupported_mission_type(m: MissionProtocol, mission_type: int) -> None:
    # GIVEN a vehicle supporting only missions WHEN a fence/rally upload, download or clear is attempted
    # THEN ACK UNSUPPORTED echoes the mission type and nothing changes
    for out in (m.on_count(0.0, GCS, 2, mission_type), m.on_request_list(0.0, GCS, mission_type),
                m.on_clear_all(0.0, GCS, mission_type)):
        assert of(out, SendAck) == [SendAck(MissionResult.UNSUPPORTED, 255, 190, mission_type)]
    assert not m.upload_in_progress


def test_fence_supported_when_flagged() -> None:
    # GIVEN fence support WHEN a fence is uploaded THEN it is stored apart from the mission
    m = MissionProtocol(supported_types=frozenset({MissionType.MISSION, MissionType.FENCE}))
    upload(m, [wp(0)])
    out = upload(m, [wp(0, command=5001, mission_type=1), wp(1, command=5001, mission_type=1)])
    assert of(out, SendAck)[-1] == SendAck(MissionResult.ACCEPTED, 255, 190, 1)
    assert len(m.items(MissionType.FENCE)) == 2 and len(m.items()) == 1
    # WHEN CLEAR_ALL with type ALL THEN both are cleared
    m.on_clear_all(1.0, GCS, MissionType.ALL)
    assert m.items() == () and m.items(MissionType.FENCE) == ()


@pytest.mark.parametrize(("count", "result"), [(1001, MissionResult.NO_SPACE), (65535, MissionResult.NO_SPACE),
                                               (-1, MissionResult.ERROR)])
def test_absurd_count(m: MissionProtocol, count: int, result: MissionResult) -> None:
    # GIVEN a stored mission WHEN an absurd count arrives THEN it is refused with a clear code, old mission kept
    upload(m, [wp(0)])
    out = m.on_count(1.0, GCS, count)
    assert of(out, SendAck) == [SendAck(result, 255, 190, 0)] and not m.upload_in_progress
    assert m.items() == (wp(0),)


def test_stray_messages_are_ignored(m: MissionProtocol) -> None:
    # GIVEN no transaction WHEN items, acks and polls arrive THEN no crash, no state change, no reply
    for out in (m.on_item(0.0, GCS, wp(3)), m.on_ack(0.0, GCS, 0), m.on_item(0.0, GCS, wp(-1)), m.poll(100.0)):
        assert not [o for o in out if not isinstance(o, Ignored)]
    assert m.items() == ()


# ---- download -------------------------------------------------------------------------------------


def test_download_int_and_legacy_forms(m: MissionProtocol) -> None:
    # GIVEN a stored int-form mission
    items = [wp(i) for i in range(3)]
    upload(m, items)
    # WHEN a GCS requests the list THEN it gets the count
    assert m.on_request_list(1.0, GCS) == (SendCount(3, 255, 190, 0),)
    # WHEN it asks for all items at once (MAVProxy style), item 1 in the legacy form
    outs = [m.on_request(1.01, GCS, 0), m.on_request(1.01, GCS, 1, int_form=False), m.on_request(1.01, GCS, 2)]
    sent = [of(o, SendItem)[0] for o in outs]
    # THEN each comes in the form asked, item 0 flagged current
    assert [s.int_form for s in sent] == [True, False, True]
    assert sent[0].item == replace(items[0], current=1)
    assert sent[2].item == items[2]
    assert sent[1].item.x == pytest.approx(47.4001) and sent[1].item.int_form is False
    # AND the final ACK ends the transaction; no ACK (MAVProxy) is fine too
    assert m.on_ack(1.02, GCS, MissionResult.ACCEPTED) == ()
    assert of(m.on_request(2.0, OTHER, 2), SendItem)


def test_download_out_of_range_seq(m: MissionProtocol) -> None:
    # GIVEN a 2-item mission WHEN seq 2 or -1 is requested THEN ACK INVALID_SEQUENCE
    upload(m, [wp(0), wp(1)])
    m.on_request_list(1.0, GCS)
    for seq in (2, -1):
        assert of(m.on_request(1.0, GCS, seq), SendAck) == [SendAck(MissionResult.INVALID_SEQUENCE, 255, 190, 0)]


def test_download_serves_a_consistent_snapshot(m: MissionProtocol) -> None:
    # GIVEN OTHER downloading a 2-item mission WHEN GCS replaces it by 3 items mid-download
    upload(m, [wp(0), wp(1)])
    m.on_request_list(1.0, OTHER)
    m.on_request(1.0, OTHER, 0)
    upload(m, [wp(i, command=17) for i in range(3)], t0=1.1)
    # THEN OTHER still gets the mission it counted
    assert of(m.on_request(1.2, OTHER, 1), SendItem)[0].item.command == NAV_WAYPOINT


def test_legacy_item_converted_to_int_on_request(m: MissionProtocol) -> None:
    # GIVEN a legacy upload WHEN downloaded with MISSION_REQUEST_INT THEN x/y are in 1e-7 deg
    upload(m, [wp(0, int_form=False)])
    item = of(m.on_request(1.0, GCS, 0, int_form=True), SendItem)[0].item
    assert (item.x, item.y, item.int_form) == (474000000, 85000000, True)


# ---- current --------------------------------------------------------------------------------------


def test_set_current(m: MissionProtocol) -> None:
    # GIVEN a 3-item mission WHEN MISSION_SET_CURRENT 2 THEN CurrentChanged + MISSION_CURRENT
    upload(m, [wp(i) for i in range(3)])
    assert m.on_set_current(1.0, 2) == (CurrentChanged(2), SendCurrent(2, 3))
    assert m.current_seq == 2
    # WHEN DO_SET_MISSION_CURRENT with an invalid seq THEN Rejected and the current item unchanged
    for seq in (3, -1):
        out = m.set_current(1.1, seq)
        assert of(out, Rejected) and not of(out, CurrentChanged)
    assert m.current_seq == 2


# ---- property: random event sequences ------------------------------------------------------------

_peers = st.sampled_from([GCS, OTHER])
_items = st.builds(
    wp,
    seq=st.integers(-1, 5),
    int_form=st.booleans(),
    command=st.sampled_from([NAV_WAYPOINT, 17, NAV_WAYPOINT, 17, BAD_COMMAND]),
    mission_type=st.sampled_from([0] * 9 + [1]),
    param1=st.sampled_from([0.0, 1.0, 0.0, 1.0, 0.0, 1.0, math.nan, math.inf]),
)
_count = (
    st.tuples(st.just("count"), _peers, st.integers(-1, 3) | st.just(5000), st.sampled_from([0, 0, 0, 1]))
)
# sampled_from keeps repeats (one_of would not): counts and in-order answers are weighted up.
_events = st.sampled_from([
    _count,
    _count,
    st.tuples(st.just("item"), _peers, _items),
    *[st.tuples(st.just("answer"), _peers, _items)] * 6,  # answer the last request seen, as a GCS would
    st.tuples(st.just("request_list"), _peers),
    st.tuples(st.just("request"), _peers, st.integers(-1, 6), st.booleans()),
    st.tuples(st.just("ack"), _peers, st.integers(0, 15)),
    st.tuples(st.just("clear"), _peers, st.sampled_from([0, 1, 255])),
    st.tuples(st.just("current"), st.integers(-1, 6)),
    st.tuples(st.just("poll"), st.sampled_from([0.0, 0.1, 0.3, 0.0, 0.1, 0.3, 2.0])),
]).flatmap(lambda s: s)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_events, min_size=5, max_size=80))
def test_random_sequences_never_raise_nor_store_partial_missions(events: list[tuple]) -> None:
    # GIVEN a vehicle with a stored, validated mission
    m = MissionProtocol(reject_bad_command)
    old = (wp(0), wp(1))
    upload(m, list(old))
    sent: set[MissionItem] = set(old)
    counts: dict[Peer, set[int]] = {GCS: {2}, OTHER: set()}
    last_request: dict[Peer, int] = {}
    replaced = rejected = 0
    t = 1.0
    # WHEN any sequence of protocol events arrives
    for ev in events:
        kind, before = ev[0], m.items()
        t += 0.01
        if kind == "count":
            out = m.on_count(t, ev[1], ev[2], ev[3])
            counts[ev[1]].add(ev[2])
        elif kind == "item":
            out = m.on_item(t, ev[1], ev[2])
            sent.add(ev[2])
        elif kind == "answer":
            item = replace(ev[2], seq=last_request.get(ev[1], 0))
            out = m.on_item(t, ev[1], item)
            sent.add(item)
        elif kind == "request_list":
            out = m.on_request_list(t, ev[1])
        elif kind == "request":
            out = m.on_request(t, ev[1], ev[2], int_form=ev[3])
        elif kind == "ack":
            out = m.on_ack(t, ev[1], ev[2])
        elif kind == "clear":
            out = m.on_clear_all(t, ev[1], ev[2])
        elif kind == "current":
            out = m.set_current(t, ev[1])
        else:
            t += ev[1]
            out = m.poll(t)
        # THEN the stored mission is either unchanged or a complete, validated new one, announced as such
        now = m.items()
        if now != before:
            assert MissionReplaced(now) in out if now else MissionCleared(0) in out
        assert [it.seq for it in now] == list(range(len(now)))
        assert reject_bad_command(now) is None
        assert all(it in sent for it in now)
        assert not now or any(len(now) in c for c in counts.values())
        assert 0 <= m.current_seq <= max(len(now) - 1, 0)
        replaced += len(of(out, MissionReplaced))
        rejected += sum("mission rejected" in r.reason for r in of(out, Rejected))
        for o in out:
            if isinstance(o, SendRequest):
                last_request[Peer(o.target_system, o.target_component)] = o.seq
            if isinstance(o, SendAck | SendRequest | SendCount):
                assert (o.target_system, o.target_component) in (GCS, OTHER)
    event(f"missions replaced: {min(replaced, 2)}")
    event(f"validator rejections: {min(rejected, 1)}")


# ---- the legacy form, as PX4 falls back ---------------------------------------------------------------


def test_a_float_only_client_is_asked_in_the_legacy_form_at_every_second_re_request(m: MissionProtocol) -> None:
    # GIVEN a client never heard before, that answers only MISSION_REQUEST (a pymavlink script)
    first = m.on_count(0.0, GCS, 2)
    assert first[0].int_form is True
    # WHEN it does not answer the MISSION_REQUEST_INT THEN item 0 is asked again in the INT form (a lost
    # request), then in the legacy form, alternately
    assert of(m.poll(0.25), SendRequest) == [SendRequest(0, 255, 190, 0, True)]
    assert of(m.poll(0.5), SendRequest) == [SendRequest(0, 255, 190, 0, False)]
    assert of(m.poll(0.75), SendRequest) == [SendRequest(0, 255, 190, 0, True)]
    assert of(m.poll(1.0), SendRequest) == [SendRequest(0, 255, 190, 0, False)]
    # AND once it answers in that form, the whole upload is in it and the next upload starts in it
    out = m.on_item(1.1, GCS, wp(0, int_form=False))
    assert of(out, SendRequest) == [SendRequest(1, 255, 190, 0, False)]
    assert of(m.on_item(1.2, GCS, wp(1, int_form=False)), SendAck)[0].result == MissionResult.ACCEPTED
    assert m.on_count(2.0, GCS, 1)[0].int_form is False


def test_a_peer_whose_form_is_known_is_not_switched_by_re_requests(m: MissionProtocol) -> None:
    upload(m, [wp(0)])  # an INT client
    m.on_count(1.0, GCS, 2)
    assert [r.int_form for r in of(m.poll(1.25), SendRequest) + of(m.poll(1.5), SendRequest)] == [True, True]


def test_ack_unsupported_to_a_request_switches_the_form_as_px4(m: MissionProtocol) -> None:
    # GIVEN a legacy request outstanding (the peer used the legacy form before)
    upload(m, [wp(0, int_form=False)])
    assert m.on_count(1.0, GCS, 1)[0].int_form is False
    # WHEN the peer NACKs it with MAV_MISSION_UNSUPPORTED (MAVSDK does so) THEN it is asked in the INT form
    out = m.on_ack(1.1, GCS, MissionResult.UNSUPPORTED)
    assert of(out, SendRequest) == [SendRequest(0, 255, 190, 0, True)] and m.upload_in_progress
    assert of(m.on_item(1.2, GCS, wp(0)), SendAck)[0].result == MissionResult.ACCEPTED


def test_legacy_download_is_served_in_the_legacy_form(m: MissionProtocol) -> None:
    upload(m, [wp(0), wp(1)])
    assert of(m.on_request_list(1.0, GCS), SendCount)[0].count == 2
    (sent,) = of(m.on_request(1.1, GCS, 1, int_form=False), SendItem)
    assert sent.int_form is False and sent.item.x == pytest.approx(47.4001, abs=1e-7)


def test_the_protocol_clock_runs_no_faster_than_vehicle_time_nor_wall_time() -> None:
    from fcu.mavlink.missions import ProtocolClock

    clock = ProtocolClock()
    assert clock.now(100.0, 5000.0) == 0.0
    # unpaced lockstep, 30x real time: 0.3 s of vehicle time in 10 ms of wall time is 10 ms of the protocol's
    assert clock.now(100.3, 5000.01) == pytest.approx(0.01)
    # then a wall second with the vehicle paused (a long tick): the vehicle's 0.3 s bounds it
    assert clock.now(100.3, 5001.01) == pytest.approx(0.3)
    # a vehicle restart (its time back to 0): on from where it was, never back
    assert clock.now(0.0, 5001.02) == pytest.approx(0.3)
    assert clock.now(0.25, 5002.0) == pytest.approx(0.55)
    # real time: both alike
    real = ProtocolClock()
    real.now(0.0, 0.0)
    assert real.now(0.25, 0.25) == pytest.approx(0.25)
