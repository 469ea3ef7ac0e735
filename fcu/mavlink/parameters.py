"""The parameter service of the MAVLink edge (PX4's MavlinkParametersManager): PARAM_* over the typed table.

PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name or index) and PARAM_SET against
:class:`fcu.core.parameters.ParameterTable`. INT32 values travel in PX4's bytewise encoding (the
int32's bytes as the float field; AUTOPILOT_VERSION announces PARAM_ENCODE_BYTEWISE). A refused set
echoes the value in force and says why in a STATUSTEXT. Accepted sets reach the autopilot at once
(``Autopilot.apply_parameters``), the vehicle's share (SIM_DIST_*) is forwarded, and the table is
saved atomically (:mod:`fcu.storage`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fcu import storage
from fcu.core.autopilot import Autopilot
from fcu.core.parameters import ParamType
from fcu.mavlink.vocabulary import ParamEncoding, decode_param, encode_param, text_field

log = logging.getLogger("fcu.mavlink")

Send = Callable[[Any], None]
StatusText = Callable[[int, str], None]


# MAV_PARAM_TYPE of the table's types; INT32 values travel bytewise, as PX4's do.
WIRE_TYPES = {ParamType.INT32: mavlink.MAV_PARAM_TYPE_INT32, ParamType.REAL32: mavlink.MAV_PARAM_TYPE_REAL32}
ENCODING = ParamEncoding.BYTEWISE


class ParameterService:
    def __init__(self, autopilot: Autopilot, send: Send, statustext: StatusText, path: Path | None = None,
                 forward_to_vehicle: Callable[[dict[str, float]], None] | None = None) -> None:
        self.autopilot = autopilot
        self.params = autopilot.params
        self.send = send
        self.statustext = statustext
        self.path = path
        self.forward_to_vehicle = forward_to_vehicle or (lambda values: None)

    def load(self) -> None:
        """Load the stored parameters, if any (at start, and for PREFLIGHT_STORAGE read)."""
        if self.path is None or not self.path.exists():
            return
        try:
            problems = storage.load_params_into(self.params, self.path)
        except storage.StoreError as exc:
            log.warning("parameters not loaded: %s", exc)
            return
        for problem in problems:
            log.warning("parameter store: %s", problem)
        self.autopilot.apply_parameters()
        self.forward_disturbance()

    def forward_disturbance(self) -> None:
        """Send a set disturbance (SIM_DIST_AMP > 0) to the vehicle, e.g. once it is there; with none set, the
        vehicle keeps its own (``python -m sim --disturbance``)."""
        if self.params.get("SIM_DIST_AMP") > 0.0:
            self.forward_to_vehicle(self.params.forwarded_to_vehicle())

    def value_message(self, name: str) -> Any:
        wire_type = WIRE_TYPES[self.params.spec(name).type]
        raw = encode_param(self.params.get(name), wire_type, ENCODING)
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), raw, wire_type, len(self.params),
                                                   self.params.index_of(name))

    def on_request_list(self, m: Any, now_s: float) -> None:
        for name in self.params.names:
            self.send(self.value_message(name))

    def on_request_read(self, m: Any, now_s: float) -> None:
        name = text_field(m.param_id)
        if m.param_index >= 0:
            if m.param_index >= len(self.params):
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"No parameter with index {m.param_index}")
                return
            name = self.params.name_at(m.param_index)
        elif name not in self.params:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
            return
        self.send(self.value_message(name))

    def on_set(self, m: Any, now_s: float) -> None:
        name = text_field(m.param_id)
        if name not in self.params:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
            return
        spec = self.params.spec(name)
        if m.param_type != WIRE_TYPES[spec.type]:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{name}: wrong type {m.param_type}, is {spec.type.name}")
            self.send(self.value_message(name))
            return
        value: float = decode_param(m.param_value, m.param_type, ENCODING)
        if spec.type is ParamType.INT32:
            value = int(value)
        on_ground = not self.autopilot.status.flying  # ground-only parameters
        result = self.params.set(name, value, on_ground=on_ground)
        if result.accepted:
            self.autopilot.apply_parameters()
            if spec.to_vehicle:
                self.forward_to_vehicle(self.params.forwarded_to_vehicle())
            self._save()
        else:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, result.reason)
        self.send(self.value_message(name))

    def _save(self) -> None:
        if self.path is None:
            return
        try:
            storage.save_params(self.path, self.params.snapshot())
        except OSError as exc:
            self.statustext(mavlink.MAV_SEVERITY_ERROR, f"Parameters not saved: {exc.strerror}")
