"""For the tests of the C extensions (test_cdynamics.py, test_cmixer.py): the extension, or why it is not there."""

from __future__ import annotations

import os
from types import ModuleType

import pytest

from quadrotor.compiled import pure_python_selected


def extension_or_skip(extension: ModuleType | None, name: str) -> ModuleType:
    """``extension`` (a module's ``_compiled``); else the test is skipped, saying why, or fails in CI when it was
    not built (CI's ./run builds it)."""
    if extension is not None:
        return extension
    if pure_python_selected():
        pytest.skip("QUADSITL_PURE_PYTHON is set")
    reason = f"{name} is not built (no C compiler when installed? see setup.py)"
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason}: CI's ./run builds it")
    pytest.skip(reason)
