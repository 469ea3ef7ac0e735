"""Which autopilot this is: the package's version and the commit it runs from (for AUTOPILOT_VERSION).

Process glue, called once at start by ``python -m fcu`` (:func:`detect`); the MAVLink edge packs the
result as PX4 does (:mod:`fcu.mavlink.telemetry`, :func:`fcu.mavlink.vocabulary.px4_custom_version`).

- The version is the installed package's (``importlib.metadata``; from a checkout never installed,
  its ``pyproject.toml``), a PEP 440 version read as PX4 reads its git tag: ``X.Y.Z`` is a release, ``a``/``b``/``rc`` are alpha, beta
  and release candidate, ``.devN`` is a development build.
- The commit is known when the package runs from a git checkout (its ``fcu/`` directory is in the top
  level of a work tree): ``git rev-parse HEAD`` there, once, at start. Installed from a wheel, or with
  no ``git`` on the path, it is unknown and AUTOPILOT_VERSION carries zeros, as a PX4 build without a
  git header does. Uncommitted changes are not marked (PX4's binary field has no room for it either).
"""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import tomllib
from dataclasses import dataclass
from pathlib import Path

from fcu.mavlink.vocabulary import FirmwareType

PACKAGE = "quadsitl"
_CHECKOUT = Path(__file__).resolve().parent.parent  # the directory holding fcu/ (a work tree's top, if any)
_PEP440 = re.compile(r"(\d+)\.(\d+)(?:\.(\d+))?(?:\.\d+)*(?:(a|b|rc)\d*)?(?:\.post\d+)?(\.dev\d*)?(?:\+.*)?")
_STAGES = {"a": FirmwareType.ALPHA, "b": FirmwareType.BETA, "rc": FirmwareType.RC}


@dataclass(frozen=True)
class FirmwareVersion:
    """``text`` as the package states it; ``major.minor.patch`` and the release stage as AUTOPILOT_VERSION
    packs them; ``git_hash``: the full commit hash (40 hex digits), or None when not known."""

    text: str
    major: int
    minor: int
    patch: int
    firmware_type: FirmwareType
    git_hash: str | None = None

    def describe(self) -> str:
        return self.text + (f" (commit {self.git_hash[:10]})" if self.git_hash else " (commit unknown)")


UNKNOWN = FirmwareVersion("0.0.0", 0, 0, 0, FirmwareType.DEV)


def parse_version(text: str, git_hash: str | None = None) -> FirmwareVersion:
    """A PEP 440 version (``0.1.0``, ``1.2.0rc1``, ``1.2.0.dev3``) as a firmware version; anything else is
    0.0.0 of a development build (still with ``text``)."""
    m = _PEP440.fullmatch(text.strip())
    if m is None:
        return FirmwareVersion(text, 0, 0, 0, FirmwareType.DEV, git_hash)
    major, minor, patch, stage, dev = m.groups()
    firmware_type = FirmwareType.DEV if dev else _STAGES.get(stage, FirmwareType.OFFICIAL)
    return FirmwareVersion(text, int(major), int(minor), int(patch or 0), firmware_type, git_hash)


def git_commit(checkout: Path = _CHECKOUT, timeout_s: float = 2.0) -> str | None:
    """HEAD of the git work tree whose top level is ``checkout``, or None (not a checkout, no git, git failed).
    A checkout that only contains ``checkout`` (e.g. a virtualenv inside someone's repository) does not count."""
    try:
        done = subprocess.run(["git", "-C", str(checkout), "rev-parse", "--show-toplevel", "HEAD"],
                              capture_output=True, text=True, timeout=timeout_s, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    lines = done.stdout.split()
    if done.returncode != 0 or len(lines) != 2:
        return None
    top, head = lines
    if Path(top).resolve() != checkout.resolve() or not re.fullmatch(r"[0-9a-f]{40}", head):
        return None
    return head


def detect() -> FirmwareVersion:
    """This process's firmware version: the package metadata and, from a checkout, the commit."""
    try:
        text = importlib.metadata.version(PACKAGE)
    except importlib.metadata.PackageNotFoundError:  # run from a checkout that was never installed
        text = _pyproject_version(_CHECKOUT / "pyproject.toml") or UNKNOWN.text
    return parse_version(text, git_commit())


def _pyproject_version(path: Path) -> str | None:
    try:
        project = tomllib.loads(path.read_text()).get("project", {})
    except (OSError, tomllib.TOMLDecodeError):
        return None
    version = project.get("version") if project.get("name") == PACKAGE else None
    return version if isinstance(version, str) else None
