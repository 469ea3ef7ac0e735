"""The architecture as the imports show it: what each layer may import (issue 11's "done when").

quadrotor/ and bus/ at the bottom; sim/ (the vehicle) and fcu/ (the autopilot) on them and never on each other;
gcs_tools/ on top. The autopilot's pure core speaks its own language: no MAVLink, sockets, clocks or logging.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PROJECT = ("quadrotor", "bus", "sim", "fcu", "gcs_tools")

# package (or module path prefix) -> the project packages it must not import
FORBIDDEN = {
    "quadrotor": {"bus", "sim", "fcu", "gcs_tools"},
    "bus": {"sim", "fcu", "gcs_tools"},
    "sim": {"fcu", "gcs_tools"},
    "fcu": {"sim", "gcs_tools"},
}
# the pure core: besides the project rules, none of these (a clock is an argument; MAVLink is the edge's)
CORE_FORBIDDEN = {"fcu.mavlink", "fcu.rerun", "fcu.node", "fcu.storage", "pymavlink", "zenoh", "rerun", "socket",
                  "time", "logging", "threading", "subprocess"}


def imports_of(path: Path) -> set[str]:
    """Every module name ``path`` imports (absolute imports; the project has no relative ones)."""
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def _sources(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


def _hits(names: set[str], forbidden: set[str]) -> set[str]:
    return {n for n in names if any(n == f or n.startswith(f + ".") for f in forbidden)}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_each_layer_imports_only_what_is_below_it(package: str) -> None:
    # GIVEN every module of the package  THEN none imports a package above or beside it
    found = {str(p.relative_to(REPO)): sorted(_hits(imports_of(p), FORBIDDEN[package])) for p in _sources(package)}
    assert not {k: v for k, v in found.items() if v}


def test_the_autopilot_core_imports_no_mavlink_transport_clock_or_logging() -> None:
    found = {str(p.relative_to(REPO)): sorted(_hits(imports_of(p), CORE_FORBIDDEN)) for p in _sources("fcu/core")}
    assert not {k: v for k, v in found.items() if v}


def test_the_rule_can_fail() -> None:
    # GIVEN a module that imports the autopilot from the vehicle's side  THEN the rule sees it
    assert _hits({"fcu.core.autopilot", "numpy"}, FORBIDDEN["sim"]) == {"fcu.core.autopilot"}
    assert _hits({"timeit"}, CORE_FORBIDDEN) == set()  # a prefix of a name is not the name
