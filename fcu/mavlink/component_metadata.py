"""Component metadata as PX4 serves it: what QGroundControl (and MAVSDK's component_metadata) ask for first.

A ground station asks with MAV_CMD_REQUEST_MESSAGE(COMPONENT_METADATA); PX4 answers the message with
the URI of its general metadata, ``mftp://etc/extras/component_general.json.xz``, and the file's CRC;
the ground station then downloads it by MAVLink FTP. That JSON (the MAVLink ``general.schema.json``)
lists the other metadata; here the parameters, ``mftp://etc/extras/parameters.json.xz``
(``parameter.schema.json``), made from the parameter table's specs: names, types, defaults, ranges,
units, descriptions and the labels of enumerated values. QGroundControl shows those instead of its
built-in PX4 metadata, which does not know this autopilot's parameters. Both files are xz-compressed
as PX4's; their CRCs are MAVLink's CRC32 (:func:`fcu.mavlink.ftp.crc32_mavlink`), the general one over
the uncompressed JSON, each metadata type's over its compressed file (PX4's build scripts do so;
docs/field-notes.md "MAVLink FTP and log download").

This pymavlink's dialect has no COMPONENT_METADATA (397), so :class:`ComponentMetadataMessage` is the
message as the MAVLink XML defines it (CRC extra 182), packed by pymavlink's encoder.
"""

from __future__ import annotations

import json
import lzma
import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.parameters import ParameterTable, ParamType
from fcu.mavlink.ftp import crc32_mavlink

MSG_ID_COMPONENT_METADATA = 397
MSG_ID_COMPONENT_INFORMATION = 395  # deprecated by 397: not answered (UNSUPPORTED), as clients then ask 397
GENERAL_PATH = "etc/extras/component_general.json.xz"
PARAMETERS_PATH = "etc/extras/parameters.json.xz"
COMP_METADATA_TYPE_PARAMETER = 1
VENDOR, MODEL, FIRMWARE_VERSION = "quadsitl", "quadrotor emulator", "0.1.0"
# A small dictionary: the files are a few kB, and a ground station decompresses them with little memory.
_XZ_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 6, "dict_size": 1 << 16}]
_GROUPS = {"PID": "PID gains", "GTC": "Geometric gains", "SMC": "Sliding mode gains", "HYB": "Hybrid gains",
           "FCU": "Controller", "MIS": "Mission", "MPC": "Mission", "NAV": "Navigation", "COM": "Commander",
           "SIM": "Simulation"}


def mftp_uri(path: str) -> str:
    return f"mftp://{path}"


def xz(data: bytes) -> bytes:
    return lzma.compress(data, format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC32, filters=_XZ_FILTERS)


def parameter_metadata(params: ParameterTable) -> dict[str, Any]:
    """The COMP_METADATA_TYPE_PARAMETER document of ``params`` (MAVLink's parameter.schema.json)."""
    out = []
    for name in params.names:
        spec = params.spec(name)
        integer = spec.type is ParamType.INT32
        entry: dict[str, Any] = {
            "name": name, "type": "Int32" if integer else "Float",
            "shortDesc": spec.description.split(";")[0] or name, "longDesc": spec.description,
            "default": int(spec.default) if integer else float(spec.default),
            "min": int(spec.low) if integer else float(spec.low),
            "max": int(spec.high) if integer else float(spec.high),
            "group": _GROUPS.get(name.split("_", 1)[0], "Other"),
            "rebootRequired": False,
        }
        if spec.unit:
            entry["units"] = spec.unit
        if not integer:
            entry["decimalPlaces"] = 3
        if spec.choices:
            entry["values"] = [{"value": i, "description": label} for i, label in enumerate(spec.choices)]
        out.append(entry)
    return {"version": 1, "parameters": out}


class ComponentMetadata:
    """The metadata files and the COMPONENT_METADATA message pointing at them. Made when constructed (about
    5 ms, at the autopilot's start), so a ground station's first question never stalls the control loop."""

    def __init__(self, params: ParameterTable) -> None:
        self.parameters_xz = xz(json.dumps(parameter_metadata(params), separators=(",", ":")).encode())
        general = {"version": 1, "vendorName": VENDOR, "modelName": MODEL, "firmwareVersion": FIRMWARE_VERSION,
                   "metadataTypes": [{"type": COMP_METADATA_TYPE_PARAMETER, "uri": mftp_uri(PARAMETERS_PATH),
                                      "fileCrc": crc32_mavlink(self.parameters_xz)}]}
        self.general_json = json.dumps(general, separators=(",", ":")).encode()
        self.general_xz = xz(self.general_json)
        self.general_crc = crc32_mavlink(self.general_json)  # PX4: over the uncompressed file

    def files(self) -> dict[str, Any]:
        """Path in the FTP tree -> a function giving the content (for :class:`fcu.served_files.FileTree`)."""
        return {GENERAL_PATH: lambda: self.general_xz, PARAMETERS_PATH: lambda: self.parameters_xz}

    def message(self, time_boot_ms: int) -> ComponentMetadataMessage:
        return ComponentMetadataMessage(time_boot_ms & 0xFFFFFFFF, self.general_crc, mftp_uri(GENERAL_PATH).encode())


class ComponentMetadataMessage(mavlink.MAVLink_message):
    """COMPONENT_METADATA (397): time_boot_ms [ms], file_crc, uri char[100] (the MAVLink XML's definition)."""

    id = MSG_ID_COMPONENT_METADATA
    msgname = "COMPONENT_METADATA"
    fieldnames = ["time_boot_ms", "file_crc", "uri"]
    ordered_fieldnames = ["time_boot_ms", "file_crc", "uri"]
    fieldtypes = ["uint32_t", "uint32_t", "char"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {"time_boot_ms": "ms"}
    native_format = bytearray(b"<IIc")
    orders = [0, 1, 2]
    lengths = [1, 1, 1]
    array_lengths = [0, 0, 100]
    crc_extra = 182
    unpacker = struct.Struct("<II100s")
    instance_field = None
    instance_offset = -1

    def __init__(self, time_boot_ms: int, file_crc: int, uri: bytes) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.time_boot_ms = time_boot_ms
        self.file_crc = file_crc
        self._uri_raw = uri
        self.uri = uri.split(b"\x00", 1)[0].decode("ascii", errors="replace")

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.time_boot_ms, self.file_crc, self._uri_raw),
                          force_mavlink1=force_mavlink1)
