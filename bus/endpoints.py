"""Zenoh endpoints given on a command line (``tcp/HOST:PORT``), checked before zenoh sees them.

Every socket binds a named address: an unspecified one (``0.0.0.0``, ``[::]``) would listen on every
interface of the host, the real network's among them, so it is refused with the reason.
"""

from __future__ import annotations

import argparse
import ipaddress
import re

_ENDPOINT = re.compile(r"^(?P<protocol>tcp|udp)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>\d{1,5})$")


def check_endpoint(text: str) -> str:
    """``text`` if it is ``tcp/HOST:PORT`` (or udp/) with a named host and a port 1..65535, else ValueError."""
    m = _ENDPOINT.match(text)
    if m is None:
        raise ValueError(f"{text!r}: a zenoh endpoint is tcp/ADDRESS:PORT, e.g. tcp/10.99.0.1:7447")
    port = int(m["port"])
    if not 1 <= port <= 65535:
        raise ValueError(f"{text!r}: port {port} is outside 1..65535")
    host = m["host"].strip("[]")
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return text  # a host name: resolved by zenoh
    if address.is_unspecified:
        raise ValueError(f"{text!r}: {host} means every interface of this host; give the address the other "
                         "side reaches (e.g. tcp/10.99.0.1:7447), or 127.0.0.1 on one machine")
    return text


def endpoint_argument(text: str) -> str:
    """:func:`check_endpoint` for argparse (its reason printed as the usage error)."""
    try:
        return check_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
