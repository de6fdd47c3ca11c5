"""The formation's outline as both views draw it (the plots and the Foxglove scene)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def outline(points: FloatArray) -> FloatArray | None:
    """The convex hull of the finite points (N, 2), closed (first vertex repeated); the
    segment between the extreme points when they are collinear; None for fewer than two."""
    known = points[np.isfinite(points).all(axis=1)]
    if len(known) < 2:
        return None
    if len(known) >= 3:
        from scipy.spatial import ConvexHull, QhullError

        try:
            hull = ConvexHull(known)
        except QhullError:  # collinear: the line's extent
            pass
        else:
            ring = known[hull.vertices]
            return np.vstack([ring, ring[:1]])
    order = np.lexsort((known[:, 1], known[:, 0]))
    return known[[order[0], order[-1]]]
