"""Consensus term of eq. 10 with wrapped angle differences (ALGORITHM step 2, defect 6).

``lambda * sum_{j used} (eta_i - eta_j)`` where the ``phi`` difference is wrapped to
(-pi, pi] so that copies agreeing across the +-pi seam stay agreeing instead of pulling
each other the long way round. Rows excluded by the mask (stale neighbours, ALGORITHM
defect 5) and the agent's own row never enter the sum.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from swarmform.core.transform import PHI, TWO_PI

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def consensus_term(
    eta_i: FloatArray,
    neighbour_etas: FloatArray,
    mask: BoolArray,
    index: int,
    gain: float,
    normalise: bool,
) -> tuple[FloatArray, int]:
    """Eq. 10 consensus sum ``gain * sum_j (eta_i - eta_j)`` over the used rows.

    ``mask`` (N,) selects the rows used; row ``index`` is always excluded. When
    ``normalise`` the sum is divided by the number of rows used (``gain/|used| * sum``),
    which keeps ``dt * gain < 2`` sufficient for stability for any N. Returns the (5,)
    term (to be *subtracted* from the rate) and the number of rows used.
    """
    used = np.array(mask, dtype=bool, copy=True)
    used[index] = False
    rows = neighbour_etas[used]
    count = int(rows.shape[0])
    if count == 0:
        return np.zeros(5), 0
    diff = eta_i - rows
    d_phi = diff[:, PHI]
    diff[:, PHI] = math.pi - np.mod(math.pi - d_phi, TWO_PI)
    total: FloatArray = diff.sum(axis=0)
    scale = gain / count if normalise else gain
    out: FloatArray = total * scale
    return out, count


def consensus_stability_number(dt_s: float, gain: float, n: int, normalise: bool) -> float:
    """``dt * lambda * mu_max`` for all-to-all consensus (ALGORITHM step 2); must be < 2.

    The Euler-discretised eq. 10 with all-to-all links multiplies disagreement modes by
    ``1 - dt * lambda * N`` (the Laplacian's non-zero eigenvalue is N), so it converges iff
    ``dt * lambda * N < 2`` (without overshoot iff < 1). With ``normalise`` the gain is
    divided by the N - 1 neighbours used, giving ``dt * lambda * N / (N - 1)``.
    """
    if n < 2:
        return 0.0
    eig = n / (n - 1) if normalise else float(n)
    return dt_s * gain * eig
