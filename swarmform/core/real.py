"""One formula, two number types: the elementary functions the core's equations use.

An equation written with these functions and the arithmetic operators evaluates unchanged
on Python floats (through :mod:`math`: a numpy call costs ~1 us, more than a whole scalar
formula) and on float64 arrays (through numpy), so a scalar loop over a few pairs and a
vectorised evaluation over many are the same definition, not two copies of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Real = TypeVar("Real", float, FloatArray)


def sqrt(x: Real) -> Real:
    """Square root."""
    if isinstance(x, np.ndarray):
        out: Real = np.sqrt(x)
        return out
    return math.sqrt(x)


def hypot(x: Real, y: Real | float) -> Real:
    """``sqrt(x^2 + y^2)`` without overflow."""
    if isinstance(x, np.ndarray):
        out: Real = np.hypot(x, y)
        return out
    return math.hypot(x, y)


def non_negative(x: Real) -> Real:
    """``max(x, 0)``; NaN (only from non-finite input) maps to 0 on both types."""
    if isinstance(x, np.ndarray):
        out: Real = np.fmax(x, 0.0)
        return out
    return x if x > 0.0 else 0.0


def floats(values: FloatArray | Sequence[float]) -> list[float]:
    """The entries of a vector as Python floats, for the scalar formulas: a float64 array's
    ``tolist`` (one call) instead of indexing numpy scalars one by one (~10x slower)."""
    if isinstance(values, np.ndarray) and values.dtype == np.float64:
        out: list[float] = values.tolist()
        return out
    return [float(v) for v in values]
