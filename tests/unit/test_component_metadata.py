"""Component metadata (fcu.mavlink.component_metadata): the files QGroundControl downloads first, and the
COMPONENT_METADATA message pointing at them, as PX4 makes them.
"""

from __future__ import annotations

import json
import lzma

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.parameters import ParameterTable, ParamType
from fcu.mavlink.component_metadata import (
    GENERAL_PATH,
    MSG_ID_COMPONENT_METADATA,
    PARAMETERS_PATH,
    ComponentMetadata,
    ComponentMetadataMessage,
)
from fcu.mavlink.ftp import crc32_mavlink


def test_the_parameter_metadata_describes_every_parameter_with_its_range_default_and_labels():
    params = ParameterTable.with_gains()
    meta = ComponentMetadata(params)
    doc = json.loads(lzma.decompress(meta.parameters_xz))
    assert doc["version"] == 1 and [p["name"] for p in doc["parameters"]] == list(params.names)
    for entry in doc["parameters"]:
        spec = params.spec(entry["name"])
        assert entry["type"] == ("Int32" if spec.type is ParamType.INT32 else "Float")
        assert (entry["min"], entry["max"], entry["default"]) == (spec.low, spec.high, spec.default)
        assert entry.get("units", "") == spec.unit and entry["longDesc"] == spec.description
    by_name = {p["name"]: p for p in doc["parameters"]}
    assert by_name["FCU_CONTROLLER"]["values"] == [{"value": 0, "description": "pid"},
                                                    {"value": 1, "description": "geometric"},
                                                    {"value": 2, "description": "smc"},
                                                    {"value": 3, "description": "hybrid"}]
    assert by_name["HYB_K_ATT"]["group"] == "Hybrid gains" and by_name["MIS_TAKEOFF_ALT"]["units"] == "m"


def test_the_general_metadata_points_at_the_parameters_by_mftp_with_their_crc():
    meta = ComponentMetadata(ParameterTable.with_gains())
    general = json.loads(lzma.decompress(meta.general_xz))
    assert general == json.loads(meta.general_json)
    assert general["metadataTypes"] == [{"type": 1, "uri": f"mftp://{PARAMETERS_PATH}",
                                         "fileCrc": crc32_mavlink(meta.parameters_xz)}]
    assert set(meta.files()) == {GENERAL_PATH, PARAMETERS_PATH}
    assert meta.files()[GENERAL_PATH]() == meta.general_xz


def test_the_component_metadata_message_is_397_as_the_mavlink_xml_defines_it():
    meta = ComponentMetadata(ParameterTable.with_gains())
    frame = meta.message(12_345).pack(mavlink.MAVLink(None, 1, 1))
    assert frame[7:10] == MSG_ID_COMPONENT_METADATA.to_bytes(3, "little")  # MAVLink 2 message id
    # a client that knows the message (here: pymavlink taught it) reads the URI and the general file's CRC
    mavlink.mavlink_map.setdefault(MSG_ID_COMPONENT_METADATA, ComponentMetadataMessage)
    parser = mavlink.MAVLink(None)
    [msg] = parser.parse_buffer(frame)
    assert msg.get_type() == "COMPONENT_METADATA"
    assert (msg.time_boot_ms, msg.uri) == (12_345, f"mftp://{GENERAL_PATH}")
    assert msg.file_crc == crc32_mavlink(meta.general_json)
