"""Which build the autopilot says it is (fcu.firmware): the package version read as PX4 reads its tag."""

from __future__ import annotations

from pathlib import Path

import pytest

import fcu
from fcu.firmware import git_commit, parse_version
from fcu.mavlink.vocabulary import FirmwareType


@pytest.mark.parametrize(("text", "parts"), [
    ("0.1.0", (0, 1, 0, FirmwareType.OFFICIAL)),
    ("1.14", (1, 14, 0, FirmwareType.OFFICIAL)),
    ("1.2.3a1", (1, 2, 3, FirmwareType.ALPHA)),
    ("1.2.3b2", (1, 2, 3, FirmwareType.BETA)),
    ("1.2.3rc1", (1, 2, 3, FirmwareType.RC)),
    ("1.2.3.dev4", (1, 2, 3, FirmwareType.DEV)),
    ("1.2.3rc1.dev4", (1, 2, 3, FirmwareType.DEV)),  # a development build on the way to a release candidate
    ("1.2.3+local.7", (1, 2, 3, FirmwareType.OFFICIAL)),
    ("not a version", (0, 0, 0, FirmwareType.DEV)),
])
def test_pep440_versions_as_px4_firmware_versions(text, parts):
    version = parse_version(text, git_hash=None)
    assert (version.major, version.minor, version.patch, version.firmware_type) == parts
    assert version.text == text and version.git_hash is None


def test_the_description_names_the_commit_when_known():
    assert parse_version("0.1.0", "4a0e65f2331b23b9c8352656e9ccb6edeaea5d6c").describe() == "0.1.0 (commit 4a0e65f233)"
    assert parse_version("0.1.0").describe() == "0.1.0 (commit unknown)"


def test_a_commit_only_from_the_top_of_a_work_tree(tmp_path):
    # a plain directory, and a directory inside a work tree (say a virtualenv inside someone's repository),
    # are not the checkout the package runs from: no commit, AUTOPILOT_VERSION then carries zeros
    assert git_commit(tmp_path) is None
    assert git_commit(Path(fcu.__file__).resolve().parent) is None
