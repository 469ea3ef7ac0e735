"""``--rerun off | save:FILE.rrd | connect:URL | serve[:GRPC_PORT[:WEB_PORT]]``: where the telemetry goes.

Standard library only (the autopilot parses the flag before it decides whether to start anything).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass

APPLICATION_ID = "quadsitl"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090


@dataclass(frozen=True)
class RerunSpec:
    """Where the telemetry goes: ``off``, ``save`` (target: a .rrd path), ``connect`` (target: a viewer's
    gRPC URL) or ``serve`` (a web viewer started here on 127.0.0.1, gRPC and page ports)."""

    kind: str
    target: str = ""
    grpc_port: int = DEFAULT_GRPC_PORT
    web_port: int = DEFAULT_WEB_PORT

    @property
    def enabled(self) -> bool:
        return self.kind != "off"


def parse_spec(text: str) -> RerunSpec:
    """``off | save:FILE.rrd | connect:URL | serve[:GRPC_PORT[:WEB_PORT]]``; ValueError says what is allowed."""
    kind, _, rest = text.partition(":")
    if kind == "off" and not rest:
        return RerunSpec("off")
    if kind == "save" and rest:
        return RerunSpec("save", rest)
    if kind == "connect" and rest:
        if not _loopback_url(rest):
            raise ValueError(f"--rerun connect:{rest}: only a viewer on 127.0.0.1 or localhost is allowed")
        return RerunSpec("connect", rest)
    if kind == "serve":
        ports = [p for p in rest.split(":") if p] if rest else []
        try:
            numbers = [int(p) for p in ports]
        except ValueError:
            numbers = []
        if len(numbers) == len(ports) <= 2 and all(0 < n < 65536 for n in numbers):
            grpc, web = (numbers + [DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT][len(numbers):])[:2]
            return RerunSpec("serve", grpc_port=grpc, web_port=web)
    raise ValueError(f"--rerun {text!r}: expected off, save:FILE.rrd, connect:URL (e.g. "
                     f"connect:rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy) or serve[:GRPC_PORT[:WEB_PORT]]")


def _loopback_url(url: str) -> bool:
    host = url.split("://", 1)[-1].split("/", 1)[0].rsplit(":", 1)[0]
    return host in ("127.0.0.1", "localhost", "[::1]")


def grpc_url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def viewer_page_url(grpc_port: int, web_port: int) -> str:
    """The page to open in a browser: the web viewer, told where the data is."""
    return f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy"


def new_recording_id() -> str:
    return str(uuid.uuid4())
