"""The ground station: a MAVLink client library for scripts, mission files, and the vehicle commands (upload, fly, param, ...).

The public import for scripts::

    from gcs_tools.client import PlanItem, VehicleLink, connect, paper_mission_items

Modules: :mod:`~gcs_tools.client.link` (connection, reader thread, waits, errors),
:mod:`~gcs_tools.client.commands` (COMMAND_LONG / COMMAND_INT), :mod:`~gcs_tools.client.parameters`,
:mod:`~gcs_tools.client.missions` (plan items, the mission protocol), :mod:`~gcs_tools.client.vehicle_link`
(all of it on one link: ``connect``), :mod:`~gcs_tools.client.plan_files` (.plan, WPL 110, local
waypoints) and :mod:`~gcs_tools.client.cli` (``python -m gcs_tools upload|download|fly|monitor|param``).
The numbers both sides of the link agree on are :mod:`fcu.mavlink.vocabulary`'s.
"""

from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import (
    PX4_LAND,
    PX4_LOITER,
    PX4_MISSION,
    PX4_POSCTL,
    PX4_READY,
    PX4_RTL,
    PX4_TAKEOFF,
    MavLandedState,
    MavResult,
    MissionResult,
    MissionType,
    ParamEncoding,
    Px4Mode,
)
from gcs_tools.client.link import (
    AUTOPILOT_COMPONENT_ID,
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    CommandRejectedError,
    Link,
    LinkOpenError,
    LinkTimeoutError,
    MavlinkClientError,
    ProtocolError,
    Stamped,
    StatusText,
    Subscription,
)
from gcs_tools.client.missions import MissionError, PlanItem, paper_mission_items
from gcs_tools.client.parameters import ParamSetResult, ParamValue
from gcs_tools.client.plan_files import Plan, PlanFileError, read_mission_file, write_mission_file
from gcs_tools.client.vehicle_link import VehicleLink, connect

__all__ = [
    "AUTOPILOT_COMPONENT_ID", "GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "PX4_LAND", "PX4_LOITER", "PX4_MISSION",
    "PX4_POSCTL", "PX4_READY", "PX4_RTL", "PX4_TAKEOFF", "CommandRejectedError", "Link", "LinkOpenError",
    "LinkTimeoutError", "MavLandedState", "MavResult", "MavlinkClientError", "MissionError", "MissionResult",
    "MissionType", "ParamEncoding", "ParamSetResult", "ParamValue", "Plan", "PlanFileError", "PlanItem",
    "ProtocolError", "Px4Mode", "Stamped", "StatusText", "Subscription", "VehicleLink", "connect", "mavlink",
    "paper_mission_items", "read_mission_file", "write_mission_file",
]
