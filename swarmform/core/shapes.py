"""Base-configuration shapes (ALGORITHM "shapes grid/line/circle/triangle", defect 9 fixed).

Every shape is centred with eq. 6 for every ``n`` (the reference code's grid and
triangle were not), and neighbouring points are ``spacing_m`` apart.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from swarmform.core.transform import centre_base

FloatArray = NDArray[np.float64]
ShapeName = Literal["grid", "line", "circle", "triangle"]
SHAPES: tuple[ShapeName, ...] = ("grid", "line", "circle", "triangle")


def _grid(n: int) -> FloatArray:
    """Near-square grid: ``cols = ceil(sqrt(n))``, ``rows = ceil(n / cols)``, row-major.

    A partial last row is centred horizontally on the full rows.
    """
    cols = math.ceil(math.sqrt(n))
    pts: list[tuple[float, float]] = []
    row = 0
    while len(pts) < n:
        count = min(cols, n - len(pts))
        offset = (cols - count) / 2.0
        pts.extend((offset + k, -float(row)) for k in range(count))
        row += 1
    return np.array(pts, dtype=np.float64)


def _line(n: int) -> FloatArray:
    """Points on the x axis, one unit apart."""
    return np.column_stack([np.arange(n, dtype=np.float64), np.zeros(n)])


def _circle(n: int) -> FloatArray:
    """Regular n-gon whose neighbouring vertices are one unit apart (chord = 1).

    Radius ``1 / (2 sin(pi/n))`` (0.5 for n = 2, 1/sqrt(3) for n = 3, ...). Unit *chord*
    rather than unit radius so that the minimum inter-agent distance is the spacing, as for
    every other shape.
    """
    radius = 1.0 / (2.0 * math.sin(math.pi / n))
    angle = 2.0 * math.pi * np.arange(n, dtype=np.float64) / n + math.pi / 2.0
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])


def _triangle(n: int) -> FloatArray:
    """Rows of 1, 2, 3, ... points on an equilateral lattice (all neighbours one unit apart).

    Row ``r`` sits at ``y = -r * sqrt(3)/2`` with slots ``x = k - r/2``, k = 0..r. A
    partial last row occupies the middle slots (kept on the lattice so that its points stay
    one unit from their neighbours); the whole shape is then centred by eq. 6.
    """
    pitch = math.sqrt(3.0) / 2.0
    pts: list[tuple[float, float]] = []
    row = 0
    while len(pts) < n:
        count = min(row + 1, n - len(pts))
        start = (row + 1 - count) // 2
        pts.extend((k - row / 2.0, -row * pitch) for k in range(start, start + count))
        row += 1
    return np.array(pts, dtype=np.float64)


def make_shape(
    shape: Literal["grid", "line", "circle", "triangle"], n: int, spacing_m: float = 1.0
) -> FloatArray:
    """A centred (eq. 6) base configuration (n,2) with neighbours ``spacing_m`` apart.

    Raises ``ValueError`` for ``n < 2``, a non-positive spacing or an unknown shape.
    """
    if n < 2:
        raise ValueError(f"a formation needs n >= 2 agents, got {n}")
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise ValueError(f"spacing_m must be positive and finite, got {spacing_m}")
    if shape == "grid":
        pts = _grid(n)
    elif shape == "line":
        pts = _line(n)
    elif shape == "circle":
        pts = _circle(n)
    elif shape == "triangle":
        pts = _triangle(n)
    else:
        raise ValueError(f"unknown shape {shape!r}; expected one of {SHAPES}")
    return centre_base(pts * spacing_m)
