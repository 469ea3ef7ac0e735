"""Parameters of the autopilot (PARAM_REQUEST_LIST / READ / SET with retries): the parameter methods of a link.

:class:`ParametersMixin` adds them to :class:`~gcs_tools.client.link.Link`; a
:class:`~gcs_tools.client.vehicle_link.VehicleLink` has them. Integer parameters travel in the float
field as the autopilot announces (PX4: bytewise; :mod:`fcu.mavlink.vocabulary` holds the codec); the
values here are always the numbers they mean.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import ParamEncoding, decode_param, encode_param, same_float, text_field
from gcs_tools.client.link import Link, LinkTimeoutError, ProtocolError


@dataclass(frozen=True)
class ParamValue:
    """One PARAM_VALUE: name, value (decoded: an integer parameter's number, whatever the encoding),
    MAV_PARAM_TYPE, index, count, and ``raw_value``: the float32 field as it was on the wire."""

    name: str
    value: float
    param_type: int
    index: int
    count: int
    raw_value: float


@dataclass(frozen=True)
class ParamSetResult:
    """The answer to a PARAM_SET: ``value`` is what the autopilot echoed (the old value when refused)."""

    name: str
    accepted: bool
    value: float
    requested: float
    param_type: int


class ParametersMixin(Link):
    """The parameter methods of :class:`~gcs_tools.client.vehicle_link.VehicleLink`; keeps the latest
    PARAM_VALUE of each parameter it has seen."""

    def __init__(self, conn, **options) -> None:
        self.param_encoding = ParamEncoding.C_CAST  # until the autopilot says otherwise (VehicleLink.attach)
        self._params: dict[str, ParamValue] = {}  # the latest PARAM_VALUE of each parameter
        super().__init__(conn, **options)

    def _on_message(self, kind: str, msg) -> None:
        super()._on_message(kind, msg)
        if kind == "PARAM_VALUE":
            pv = self._decode_param(msg)
            self._params[pv.name] = pv

    def _decode_param(self, msg) -> ParamValue:
        raw = float(msg.param_value)
        return ParamValue(text_field(msg.param_id), decode_param(raw, msg.param_type, self.param_encoding),
                          int(msg.param_type), int(msg.param_index), int(msg.param_count), raw)

    def param_get(self, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> ParamValue:
        """PARAM_REQUEST_READ by name; the PARAM_VALUE answer. LinkTimeoutError if none."""
        with self.subscribe("PARAM_VALUE", lambda m: m.param_id == name) as sub:
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                                    name.encode(), -1))
                got = sub.poll(timeout_s)
                if got is not None:
                    return self._decode_param(got.msg)
        raise LinkTimeoutError(f"no PARAM_VALUE for {name} after {retries + 1} PARAM_REQUEST_READ")

    def param_get_index(self, index: int, *, timeout_s: float = 1.0, retries: int = 3) -> ParamValue:
        """PARAM_REQUEST_READ by index; the PARAM_VALUE answer."""
        with self.subscribe("PARAM_VALUE", lambda m: m.param_index == index) as sub:
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                                    b"", index))
                got = sub.poll(timeout_s)
                if got is not None:
                    return self._decode_param(got.msg)
        raise LinkTimeoutError(f"no PARAM_VALUE for index {index} after {retries + 1} PARAM_REQUEST_READ")

    def param_set(self, name: str, value: float, *, param_type: int | None = None, timeout_s: float = 1.0,
                  retries: int = 3) -> ParamSetResult:
        """PARAM_SET ``name`` = ``value`` (in the float field per :attr:`param_encoding`; ``param_type``
        defaults to the parameter's own, read first if not known yet). Returns what the autopilot echoed:
        ``accepted`` when the echo is the value asked for (a refusal echoes the old value).
        LinkTimeoutError if no PARAM_VALUE came."""
        if param_type is None:
            known = self._params.get(name)
            param_type = (known or self.param_get(name, timeout_s=timeout_s, retries=retries)).param_type
        raw = encode_param(value, param_type, self.param_encoding)
        requested = decode_param(raw, param_type, self.param_encoding)
        with self.subscribe("PARAM_VALUE", lambda m: m.param_id == name) as sub:
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_param_set_message(self.target_system, self.target_component, name.encode(),
                                                           raw, param_type))
                got = sub.poll(timeout_s)
                if got is not None:
                    pv = self._decode_param(got.msg)
                    accepted = pv.param_type == param_type and same_float(pv.value, requested)
                    return ParamSetResult(name, accepted, pv.value, requested, pv.param_type)
        raise LinkTimeoutError(f"no PARAM_VALUE echo for PARAM_SET {name} after {retries + 1} tries")

    def param_list(self, *, timeout_s: float = 10.0, idle_s: float = 0.5, retries: int = 3) -> list[ParamValue]:
        """PARAM_REQUEST_LIST; every parameter, ordered by index. Missing indices are asked for one by one
        (as QGroundControl does) after ``idle_s`` [s] of silence. ProtocolError if the answers disagree on
        the count or on an index; LinkTimeoutError naming the missing indices after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        by_index: dict[int, ParamValue] = {}
        counts: set[int] = set()
        tries_left = retries
        with self.subscribe("PARAM_VALUE") as sub:
            self.send(mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component))
            while True:
                got = sub.poll(min(idle_s, deadline - time.monotonic()))
                if got is not None:
                    pv = self._decode_param(got.msg)
                    counts.add(pv.count)
                    if len(counts) > 1:
                        raise ProtocolError(f"PARAM_VALUE param_count differs: {sorted(counts)}")
                    old = by_index.get(pv.index)
                    if old is not None and old.name != pv.name:
                        raise ProtocolError(f"parameter index {pv.index} is both {old.name} and {pv.name}")
                    if not 0 <= pv.index < pv.count:
                        raise ProtocolError(f"{pv.name}: index {pv.index} outside 0..{pv.count - 1}")
                    by_index[pv.index] = pv
                    if len(by_index) == pv.count:
                        return [by_index[i] for i in range(pv.count)]
                    continue
                if time.monotonic() >= deadline or tries_left == 0:
                    count = next(iter(counts), None)
                    missing = "all" if count is None else sorted(set(range(count)) - set(by_index))
                    raise LinkTimeoutError(f"parameter list incomplete after {timeout_s:g} s: missing indices {missing}")
                tries_left -= 1
                if not counts:
                    self.send(mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component))
                else:
                    for i in sorted(set(range(next(iter(counts)))) - set(by_index)):
                        self.send(mavlink.MAVLink_param_request_read_message(self.target_system,
                                                                            self.target_component, b"", i))
