"""One link to one autopilot with everything a ground station does over it: :func:`connect`, :class:`VehicleLink`.

Shared by the ground tools (upload / download / fly / monitor / param) and by users' scripts::

    from gcs_tools.client import connect, paper_mission_items

    with connect("udpin:127.0.0.1:14540") as link:
        link.upload_mission(paper_mission_items())
        link.arm()
        link.start_mission()
        link.wait_for("MISSION_ITEM_REACHED", lambda m: m.seq == 8, timeout_s=60.0)

:class:`VehicleLink` is the connection, its reader and the waits (:mod:`gcs_tools.client.link`),
the commands (:mod:`~gcs_tools.client.commands`), the parameters (:mod:`~gcs_tools.client.parameters`)
and the mission transfer (:mod:`~gcs_tools.client.missions`) together. Every wait is bounded by a
timeout and raises :class:`~gcs_tools.client.link.LinkTimeoutError` naming what did not arrive;
protocol refusals raise :class:`~gcs_tools.client.missions.MissionError` /
:class:`~gcs_tools.client.link.CommandRejectedError`, and simple commands return their
:class:`~fcu.mavlink.vocabulary.MavResult`.
"""

from __future__ import annotations

import os

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import ParamEncoding
from gcs_tools.client.link import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    CommandRejectedError,
    LinkOpenError,
    LinkTimeoutError,
    MavlinkClientError,
)
from gcs_tools.client.missions import MissionsMixin
from gcs_tools.client.parameters import ParametersMixin


class VehicleLink(MissionsMixin, ParametersMixin):
    """A MAVLink link to one autopilot (made by :func:`connect`): waits, commands, parameters, missions."""

    capabilities: int | None = None  # AUTOPILOT_VERSION.capabilities (MAV_PROTOCOL_CAPABILITY bits)

    def attach(self, system_id: int | None, timeout_s: float, query_version: bool = True):
        """Wait for the autopilot's HEARTBEAT (:meth:`Link.attach <gcs_tools.client.link.Link.attach>`), then
        learn its parameter encoding: from its AUTOPILOT_VERSION's capabilities with ``query_version`` (as
        QGroundControl does), else (or when it does not answer) from its autopilot type."""
        hb = super().attach(system_id, timeout_s)
        self.param_encoding = (ParamEncoding.BYTEWISE if hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
                               else ParamEncoding.C_CAST)  # what QGroundControl assumes without capabilities
        if query_version:
            try:
                version = self.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout_s=2.0)
            except (LinkTimeoutError, CommandRejectedError):
                return hb  # keep the assumption from the autopilot type
            self.capabilities = version.capabilities
            if version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
                self.param_encoding = ParamEncoding.BYTEWISE
            elif version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
                self.param_encoding = ParamEncoding.C_CAST
        return hb


def connect(url: str, *, system_id: int | None = None, timeout_s: float = 10.0,
            source_system: int = GCS_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID,
            heartbeat_period_s: float = 1.0, query_version: bool = True) -> VehicleLink:
    """Open ``url`` (pymavlink form, e.g. ``udpin:127.0.0.1:14540``), wait for an autopilot's HEARTBEAT
    (component 1; of ``system_id`` if given) and return the link to it, sending our own HEARTBEAT every
    ``heartbeat_period_s`` [s]. With ``query_version`` it asks for AUTOPILOT_VERSION (as QGroundControl
    does) to learn the capabilities and the parameter encoding. LinkOpenError if ``url`` cannot be opened
    (e.g. another program listens on its port), LinkTimeoutError if no autopilot shows up within
    ``timeout_s`` [s]."""
    os.environ["MAVLINK20"] = "1"  # pymavlink picks the v2.0 dialect from this (process-wide)
    try:
        conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                          dialect="common")
    except OSError as exc:  # a port taken, an address not here: the person must act, a traceback does not help
        raise LinkOpenError(url, exc) from None
    if not conn.mavlink20():
        conn.close()
        raise MavlinkClientError("pymavlink did not load the MAVLink 2 dialect")
    link = VehicleLink(conn, heartbeat_period_s=heartbeat_period_s)
    try:
        link.attach(system_id, timeout_s, query_version)
    except BaseException:
        link.close()
        raise
    return link
