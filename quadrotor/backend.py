"""Elementary functions for one vehicle (floats) or many (numpy arrays of shape (N,)).

The control laws and the dynamics are written once, as arithmetic on components; they take
their non-arithmetic functions from a backend. ``SCALAR`` uses :mod:`math` and Python
conditionals (fast for one vehicle); ``BATCH`` uses numpy (fast for many).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _select(condition: bool, if_true, if_false):
    return if_true if condition else if_false


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


def _all_finite(*values: float) -> bool:
    # A sum is finite exactly when every term is (inf - inf is nan), barring an overflow of
    # terms near 1e308, which is no usable state either. One C-level sum beats a Python loop.
    return math.isfinite(sum(values))


def _all_finite_batch(*values: np.ndarray) -> np.ndarray:
    return np.isfinite(sum(values))


@dataclass(frozen=True)
class Backend:
    """The functions a law may call besides + - * /."""

    name: str
    sqrt: Callable
    sin: Callable
    cos: Callable
    exp: Callable
    atan2: Callable
    asin: Callable
    acos: Callable
    fabs: Callable
    clip: Callable
    select: Callable  # select(condition, if_true, if_false), element-wise
    sign: Callable
    maximum: Callable
    minimum: Callable
    all_finite: Callable  # all_finite(*values) -> bool, or a per-vehicle bool array
    logical_and: Callable
    logical_or: Callable
    logical_not: Callable
    any: Callable  # any(mask) -> bool: does the condition hold for any vehicle
    signed_sqrt: Callable  # sign(x) sqrt(|x|)
    max_of: Callable  # element-wise maximum of several values
    min_of: Callable


SCALAR = Backend(
    name="scalar",
    sqrt=math.sqrt,
    sin=math.sin,
    cos=math.cos,
    exp=math.exp,
    atan2=math.atan2,
    asin=math.asin,
    acos=math.acos,
    fabs=math.fabs,
    clip=_clip,
    select=_select,
    sign=_sign,
    maximum=max,
    minimum=min,
    all_finite=_all_finite,
    logical_and=lambda a, b: a and b,
    logical_or=lambda a, b: a or b,
    logical_not=lambda a: not a,
    any=bool,
    signed_sqrt=lambda x: math.copysign(math.sqrt(math.fabs(x)), x),
    max_of=max,
    min_of=min,
)

BATCH = Backend(
    name="batch",
    sqrt=np.sqrt,
    sin=np.sin,
    cos=np.cos,
    exp=np.exp,
    atan2=np.arctan2,
    asin=np.arcsin,
    acos=np.arccos,
    fabs=np.abs,
    clip=np.clip,
    select=np.where,
    sign=np.sign,
    maximum=np.maximum,
    minimum=np.minimum,
    all_finite=_all_finite_batch,
    logical_and=np.logical_and,
    logical_or=np.logical_or,
    logical_not=np.logical_not,
    any=lambda mask: bool(np.any(mask)),
    signed_sqrt=lambda x: np.sign(x) * np.sqrt(np.abs(x)),
    max_of=lambda *values: functools.reduce(np.maximum, values),
    min_of=lambda *values: functools.reduce(np.minimum, values),
)
