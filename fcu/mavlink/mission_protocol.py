"""Vehicle side of the MAVLink mission protocol, as a pure state machine (PX4's MavlinkMissionManager).

No sockets, clocks, logging or pymavlink messages: the mission service (:mod:`fcu.mavlink.missions`)
decodes a message, calls the matching ``on_*`` method with the time ``now_s`` [s] and the
sender's ``Peer``, and packs the returned ``Send*`` values; the ``MissionReplaced`` / ``MissionCleared`` / ``CurrentChanged`` / ``Rejected`` /
``Ignored`` values are events for the flying side, the STATUSTEXT stream and a debug log. The caller
ticks ``poll(now_s)`` for the upload timeouts (on the time it is given: the edge's
``ProtocolClock``, fcu/mavlink/missions.py, no faster than vehicle time nor wall time).

Protocol (docs/field-notes.md "Mission protocol (MAVLink spec)"):
- Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0) -> ITEM 0 -> REQUEST(1) ... -> MISSION_ACK. The new
  mission replaces the stored one only when complete and accepted by ``validate``; an error, a
  timeout or a cancel leaves it intact. COUNT 0 clears. A request is re-sent every
  ``item_timeout_s`` (250 ms) without progress, at most ``max_retries`` (5) times; after
  ``transaction_timeout_s`` (1500 ms) without progress the upload is cancelled.
- The wire form (PX4's ``_int_mode``): requests go out in the form the peer last used (an ITEM or a
  REQUEST, INT or legacy); a peer not heard yet is asked in the INT form. As PX4 falls back, a
  MISSION_ACK UNSUPPORTED to a request during an upload switches the form and asks again; item 0
  of a peer whose form is unknown is re-requested alternately in the INT and the legacy form (INT
  at 250 ms, legacy at 500 ms, ...): a float-only client that waits for MISSION_REQUEST (pymavlink
  scripts) is asked so 500 ms after its MISSION_COUNT and served in that form throughout
  (docs/field-notes.md "Geofence, rally points and the legacy form (PX4)").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

from fcu.mavlink.vocabulary import MissionResult, MissionType, float_xy, int_xy


class Peer(NamedTuple):
    """The sender of a message (its MAVLink system and component ids); also the target of replies."""

    system: int
    component: int


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT (``int_form``) or legacy MISSION_ITEM, stored as received.

    x, y: int in the *_INT form (global frames: degrees x 1e7; local frames: metres x 1e4; other
    frames: raw), float in the legacy form (degrees or metres). z: float (m, frame-dependent).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int | float = 0
    y: int | float = 0
    z: float = 0.0
    mission_type: int = MissionType.MISSION
    int_form: bool = True

    def in_form(self, int_form: bool) -> MissionItem:
        """This item with x / y converted to the *_INT (``True``) or legacy float form
        (:func:`~fcu.mavlink.vocabulary.int_xy`: a non-finite x / y becomes 0, a validator that cares
        rejects such items at upload)."""
        if int_form == self.int_form:
            return self
        convert = int_xy if int_form else float_xy
        x, y = convert(self.frame, self.x, self.y)
        return replace(self, x=x, y=y, int_form=int_form)


class ItemError(NamedTuple):
    """Why ``validate`` refused a mission: the item index, the MAV_MISSION_RESULT to ACK, a message."""

    index: int
    result: MissionResult
    message: str


Validator = Callable[[tuple[MissionItem, ...]], ItemError | None]


def accept_all(items: tuple[MissionItem, ...]) -> ItemError | None:
    """The default validator: the protocol layer accepts anything; the flying side should pass its own."""
    return None


# ---- outputs ---------------------------------------------------------------------------------------


class SendRequest(NamedTuple):
    """Send MISSION_REQUEST_INT (``int_form``) or legacy MISSION_REQUEST."""

    seq: int
    target_system: int
    target_component: int
    mission_type: int
    int_form: bool


class SendAck(NamedTuple):
    """Send MISSION_ACK."""

    result: MissionResult
    target_system: int
    target_component: int
    mission_type: int


class SendCount(NamedTuple):
    """Send MISSION_COUNT."""

    count: int
    target_system: int
    target_component: int
    mission_type: int


class SendItem(NamedTuple):
    """Send MISSION_ITEM_INT (``int_form``) or MISSION_ITEM; ``item`` is already in that form."""

    item: MissionItem
    target_system: int
    target_component: int
    int_form: bool


class SendCurrent(NamedTuple):
    """Send MISSION_CURRENT (seq, and total = number of mission items)."""

    seq: int
    total: int


class MissionReplaced(NamedTuple):
    """Event: a complete, validated mission of ``mission_type`` is now stored (current reset to 0)."""

    items: tuple[MissionItem, ...]
    mission_type: int = MissionType.MISSION


class MissionCleared(NamedTuple):
    """Event: the stored mission of ``mission_type`` is now empty."""

    mission_type: int = MissionType.MISSION


class CurrentChanged(NamedTuple):
    """Event: the current mission item is now ``seq``."""

    seq: int


class Rejected(NamedTuple):
    """Event: something a person should see (a STATUSTEXT)."""

    reason: str


class Ignored(NamedTuple):
    """Event: a stray or malformed message was dropped (debug log only)."""

    reason: str


Output = (
    SendRequest | SendAck | SendCount | SendItem | SendCurrent
    | MissionReplaced | MissionCleared | CurrentChanged | Rejected | Ignored
)
Outputs = tuple[Output, ...]


@dataclass(frozen=True)
class ProtocolTiming:
    """Timeouts, vehicle time [s] (docs/field-notes.md: 1500 ms overall, 250 ms per item, at most 5 retries)."""

    item_timeout_s: float = 0.25
    transaction_timeout_s: float = 1.5
    max_retries: int = 5
    download_idle_s: float = 5.0  # a download snapshot is forgotten after this long without a request


# ---- internal transaction state -------------------------------------------------------------------


@dataclass
class _Upload:
    peer: Peer
    mission_type: int
    count: int
    int_form: bool
    last_progress_s: float
    last_request_s: float
    received: list[MissionItem] = field(default_factory=list)
    retries: int = 0
    form_known: bool = True  # the peer's wire form was seen; if not, re-requests of item 0 alternate forms


class _Finished(NamedTuple):
    """The last finished upload, to re-send its ACK if the peer re-sends the last item (ACK lost)."""

    peer: Peer
    mission_type: int
    count: int
    result: MissionResult


class _Download(NamedTuple):
    snapshot: tuple[MissionItem, ...]
    last_activity_s: float


def _is_index(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


class MissionProtocol:
    """The vehicle's mission protocol state machine. Every method returns the outputs to act on."""

    def __init__(
        self,
        validate: Validator = accept_all,
        *,
        max_items: int = 1000,
        supported_types: frozenset[int] = frozenset({MissionType.MISSION}),
        timing: ProtocolTiming = ProtocolTiming(),
    ) -> None:
        self._validate = validate
        self._max_items = max_items
        self._supported = frozenset(int(t) for t in supported_types) | {int(MissionType.MISSION)}
        self._timing = timing
        self._stored: dict[int, tuple[MissionItem, ...]] = {t: () for t in self._supported}
        self._current = 0
        self._upload: _Upload | None = None
        self._finished: _Finished | None = None
        self._downloads: dict[tuple[Peer, int], _Download] = {}
        self._peer_int_form: dict[Peer, bool] = {}

    # ---- read-only state ---------------------------------------------------------------------------

    def items(self, mission_type: int = MissionType.MISSION) -> tuple[MissionItem, ...]:
        """The stored mission of ``mission_type`` (empty if unsupported)."""
        return self._stored.get(int(mission_type), ())

    @property
    def current_seq(self) -> int:
        """The current mission item (0 when the mission is empty)."""
        return self._current

    @property
    def upload_in_progress(self) -> bool:
        return self._upload is not None

    # ---- upload ------------------------------------------------------------------------------------

    def on_count(self, now_s: float, peer: Peer, count: int, mission_type: int = MissionType.MISSION) -> Outputs:
        """MISSION_COUNT: start (or restart, same peer) an upload of ``count`` items."""
        ack = _acker(peer, mission_type)
        if mission_type not in self._supported:
            return (ack(MissionResult.UNSUPPORTED), Rejected(f"mission type {mission_type} not supported"))
        up = self._upload
        if up is not None and up.peer != peer:
            return (ack(MissionResult.DENIED), Rejected("mission upload refused: another upload in progress"))
        if not _is_index(count):
            return (ack(MissionResult.ERROR), Rejected(f"mission upload refused: invalid count {count!r}"))
        if count > self._max_items:
            return (ack(MissionResult.NO_SPACE), Rejected(f"mission too long: {count} > {self._max_items} items"))
        self._upload = None  # a new COUNT from the same peer restarts its upload
        if count == 0:
            self._finished = _Finished(peer, mission_type, 0, MissionResult.ACCEPTED)
            return (*self._store(mission_type, ()), ack(MissionResult.ACCEPTED))
        int_form = self._peer_int_form.get(peer, True)
        self._upload = _Upload(peer, mission_type, count, int_form, last_progress_s=now_s, last_request_s=now_s,
                               form_known=peer in self._peer_int_form)
        self._finished = None
        return (SendRequest(0, peer.system, peer.component, mission_type, int_form),)

    def on_item(self, now_s: float, peer: Peer, item: MissionItem) -> Outputs:
        """MISSION_ITEM_INT (``item.int_form``) or legacy MISSION_ITEM."""
        self._peer_int_form[peer] = item.int_form
        up = self._upload
        if up is None or up.peer != peer or item.mission_type != up.mission_type:
            fin = self._finished
            if (up is None and fin is not None and fin.peer == peer and fin.mission_type == item.mission_type
                    and item.seq == fin.count - 1):
                # The peer re-sent the last item: our ACK was lost. Re-send it.
                return (_acker(peer, fin.mission_type)(fin.result),)
            return (Ignored(f"mission item {item.seq!r} from {peer} outside an upload"),)
        up.int_form = item.int_form  # answer in the form the peer uses
        up.form_known = True
        expected = len(up.received)
        if item.seq != expected:
            what = "duplicate" if _is_index(item.seq) and item.seq < expected else "out-of-order"
            return (Ignored(f"{what} mission item {item.seq!r}, expected {expected}"), self._request(now_s, up))
        up.received.append(replace(item, seq=expected))
        up.last_progress_s = now_s
        up.retries = 0
        if len(up.received) < up.count:
            return (self._request(now_s, up),)
        return self._complete(up)

    def _request(self, now_s: float, up: _Upload) -> SendRequest:
        up.last_request_s = now_s
        return SendRequest(len(up.received), up.peer.system, up.peer.component, up.mission_type, up.int_form)

    def _complete(self, up: _Upload) -> Outputs:
        self._upload = None
        items = tuple(up.received)
        ack = _acker(up.peer, up.mission_type)
        error = self._validate(items)
        if error is not None:
            result = MissionResult(error.result)
            if result == MissionResult.ACCEPTED:
                result = MissionResult.ERROR
            self._finished = _Finished(up.peer, up.mission_type, up.count, result)
            return (ack(result), Rejected(f"mission rejected, item {error.index}: {error.message}"))
        self._finished = _Finished(up.peer, up.mission_type, up.count, MissionResult.ACCEPTED)
        return (*self._store(up.mission_type, items), ack(MissionResult.ACCEPTED))

    def _store(self, mission_type: int, items: tuple[MissionItem, ...]) -> Outputs:
        """Replace the stored mission atomically; the current item goes back to 0."""
        self._stored[mission_type] = items
        event = MissionReplaced(items, mission_type) if items else MissionCleared(mission_type)
        if mission_type != MissionType.MISSION:
            return (event,)
        self._current = 0
        return (event, SendCurrent(0, len(items)))

    def poll(self, now_s: float) -> Outputs:
        """Tick: re-request a missing item, cancel a stalled upload, forget idle download snapshots."""
        t = self._timing
        if self._downloads:  # most ticks: none
            for key, dl in list(self._downloads.items()):
                if now_s - dl.last_activity_s >= t.download_idle_s:
                    del self._downloads[key]
        up = self._upload
        if up is None:
            return ()
        stalled = now_s - up.last_progress_s >= t.transaction_timeout_s
        if stalled or (now_s - up.last_request_s >= t.item_timeout_s and up.retries >= t.max_retries):
            self._upload = None
            self._finished = None
            return (
                _acker(up.peer, up.mission_type)(MissionResult.OPERATION_CANCELLED),
                Rejected(f"mission upload timed out at item {len(up.received)} of {up.count}"),
            )
        if now_s - up.last_request_s >= t.item_timeout_s:
            up.retries += 1
            if not up.form_known and not up.received:
                # Maybe a client of the other form: every second re-request of item 0 asks in the legacy form
                # (an INT client that lost one request is asked in its form again first).
                up.int_form = up.retries % 2 == 1
            return (self._request(now_s, up),)
        return ()

    def restore(self, items: tuple[MissionItem, ...], mission_type: int = MissionType.MISSION) -> Outputs:
        """A mission kept from before a restart: stored if it validates (as an upload would be), else refused."""
        if mission_type not in self._supported or len(items) > self._max_items:
            return (Rejected(f"stored mission of type {mission_type} with {len(items)} items not usable"),)
        error = self._validate(items)
        if error is not None:
            return (Rejected(f"stored mission refused, item {error.index}: {error.message}"),)
        return self._store(mission_type, tuple(replace(item, seq=i) for i, item in enumerate(items)))

    # ---- download ----------------------------------------------------------------------------------

    def on_request_list(self, now_s: float, peer: Peer, mission_type: int = MissionType.MISSION) -> Outputs:
        """MISSION_REQUEST_LIST: answer the count and keep a snapshot for this peer's requests."""
        if mission_type not in self._supported:
            return (_acker(peer, mission_type)(MissionResult.UNSUPPORTED),)
        snapshot = self._stored[mission_type]
        self._downloads[(peer, mission_type)] = _Download(snapshot, now_s)
        return (SendCount(len(snapshot), peer.system, peer.component, mission_type),)

    def on_request(
        self, now_s: float, peer: Peer, seq: int, mission_type: int = MissionType.MISSION, int_form: bool = True
    ) -> Outputs:
        """MISSION_REQUEST_INT (``int_form``) or legacy MISSION_REQUEST: send item ``seq`` in that form."""
        self._peer_int_form[peer] = int_form
        ack = _acker(peer, mission_type)
        if mission_type not in self._supported:
            return (ack(MissionResult.UNSUPPORTED),)
        key = (peer, mission_type)
        dl = self._downloads.get(key)
        items = dl.snapshot if dl is not None else self._stored[mission_type]
        if not _is_index(seq) or seq >= len(items):
            return (ack(MissionResult.INVALID_SEQUENCE), Ignored(f"mission request {seq!r} out of 0..{len(items)}"))
        if dl is not None:
            self._downloads[key] = dl._replace(last_activity_s=now_s)
        item = items[seq]
        if mission_type == MissionType.MISSION:
            item = replace(item, current=int(seq == self._current))
        return (SendItem(item.in_form(int_form), peer.system, peer.component, int_form),)

    def on_ack(self, now_s: float, peer: Peer, result: int, mission_type: int = MissionType.MISSION) -> Outputs:
        """MISSION_ACK from a peer: ends its download, or cancels its own upload."""
        up = self._upload
        if up is not None and up.peer == peer and up.mission_type == mission_type:
            if result == MissionResult.UNSUPPORTED:  # "not this form" (MAVSDK NACKs a legacy request so): switch
                up.int_form = not up.int_form
                up.form_known = True
                self._peer_int_form[peer] = up.int_form
                return (self._request(now_s, up),)
            self._upload = None
            return (Rejected(f"mission upload cancelled by the ground station (result {result!r})"),)
        if self._downloads.pop((peer, mission_type), None) is not None:
            return ()
        return (Ignored(f"mission ack {result!r} from {peer} outside a transaction"),)

    # ---- clear / current ---------------------------------------------------------------------------

    def on_clear_all(self, now_s: float, peer: Peer, mission_type: int = MissionType.MISSION) -> Outputs:
        """MISSION_CLEAR_ALL (mission_type ALL clears every supported type)."""
        ack = _acker(peer, mission_type)
        types = sorted(self._supported) if mission_type == MissionType.ALL else [mission_type]
        if mission_type != MissionType.ALL and mission_type not in self._supported:
            return (ack(MissionResult.UNSUPPORTED),)
        up = self._upload
        if up is not None and up.peer != peer:
            return (ack(MissionResult.DENIED), Rejected("mission clear refused: an upload is in progress"))
        self._upload = None
        self._finished = None
        out: list[Output] = []
        for t in types:
            out.extend(self._store(t, ()))
        return (*out, ack(MissionResult.ACCEPTED))

    def on_set_current(self, now_s: float, seq: int) -> Outputs:
        """MISSION_SET_CURRENT."""
        return self.set_current(now_s, seq)

    def set_current(self, now_s: float, seq: int) -> Outputs:
        """MISSION_SET_CURRENT or DO_SET_MISSION_CURRENT: the caller's COMMAND_ACK is ACCEPTED iff the
        outputs hold a ``CurrentChanged``."""
        n = len(self._stored[MissionType.MISSION])
        if not _is_index(seq) or seq >= n:
            return (Rejected(f"cannot set current mission item {seq!r}: mission has {n} items"),)
        self._current = seq
        return (CurrentChanged(seq), SendCurrent(seq, n))


def _acker(peer: Peer, mission_type: int) -> Callable[[MissionResult], SendAck]:
    def ack(result: MissionResult) -> SendAck:
        return SendAck(result, peer.system, peer.component, mission_type)

    return ack
