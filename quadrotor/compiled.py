"""The optional C extensions of two hot paths (sim._cdynamics, fcu.core._cmixer): found once, switched off alike.

Each extension mirrors a Python function operation for operation (the Python stays the reference); where it was
not built (no C compiler at install) or ``QUADSITL_PURE_PYTHON=1`` is set, the Python runs, with the same numbers.
"""

from __future__ import annotations

import contextlib
import importlib
import os
from collections.abc import Iterator
from types import ModuleType

PURE_PYTHON_ENV = "QUADSITL_PURE_PYTHON"


def pure_python_selected() -> bool:
    """QUADSITL_PURE_PYTHON is set (to anything but 0): every hot path runs its Python reference."""
    return os.environ.get(PURE_PYTHON_ENV, "") not in ("", "0")


def load_extension(module_name: str) -> ModuleType | None:
    """The compiled module ``module_name`` when it was built and not turned off by QUADSITL_PURE_PYTHON, else None."""
    if pure_python_selected():
        return None
    try:
        return importlib.import_module(module_name)
    except ImportError:
        return None


@contextlib.contextmanager
def extension_off(namespace: dict, name: str = "_compiled") -> Iterator[None]:
    """Within the block the module whose globals are ``namespace`` sees no extension (``namespace[name]`` None):
    what it builds there runs in Python, the reference."""
    saved, namespace[name] = namespace[name], None
    try:
        yield
    finally:
        namespace[name] = saved
