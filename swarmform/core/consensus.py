"""Consensus term of eq. 10 with wrapped angle differences (ALGORITHM step 2, defect 6).

``lambda * sum_{j used} (eta_i - eta_j)`` where the ``phi`` difference is wrapped to
(-pi, pi] so that copies agreeing across the +-pi seam stay agreeing instead of pulling
each other the long way round. Rows excluded by the mask (stale neighbours, ALGORITHM
defect 5) and the agent's own row never enter the sum.

Resilient form (W-MSR, LeBlanc, Zhang, Koutsoukos & Sundaram, "Resilient asymptotic consensus
in robust networks", IEEE JSAC 2013): with ``trim_f = F`` each component is treated on its
own; of the neighbour values above the own value the F largest are left out (all of them
when there are fewer than F), and likewise the F smallest below it; the update uses the rest.
Values equal to the own one are kept. The Euler step ``eta_i - dt * term`` is then a convex
combination of the own value and kept values, all of which lie within the range of the normal
members' values whenever at most F members misbehave, so no member can pull the others out
of that range (the graph conditions are in `config.models.ControllerConfig.wmsr_f`).

Delay robustness: the Euler step gives the own copy the weight ``1 - dt * lambda * (N - 1)``
(``1 - dt * lambda`` when normalised); when it is non-negative the step is a convex
combination of the own (current) copy and the neighbours' (possibly delayed) copies, which
reaches agreement for any bounded delay (Moreau 2005; Blondel et al. 2005; Münz,
Papachristodoulou & Allgöwer 2010). ``consensus_convexity_number`` is that product.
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
    trim_f: int = 0,
) -> tuple[FloatArray, int]:
    """Eq. 10 consensus sum ``gain * sum_j (eta_i - eta_j)`` over the used rows.

    ``mask`` (N,) selects the rows used; row ``index`` is always excluded. When
    ``normalise`` the sum is divided by the number of rows used (``gain/|used| * sum``),
    which keeps ``dt * gain <= 1`` sufficient for a convex update for any N. ``trim_f`` > 0:
    W-MSR (module doc), per component, normalised by the values kept in that component.
    Returns the (5,) term (to be *subtracted* from the rate) and the number of rows used
    (before any trimming).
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
    if trim_f > 0:
        return _trimmed(diff, gain, normalise, trim_f), count
    total: FloatArray = diff.sum(axis=0)
    scale = gain / count if normalise else gain
    out: FloatArray = total * scale
    return out, count


def _trimmed(diff: FloatArray, gain: float, normalise: bool, trim_f: int) -> FloatArray:
    """W-MSR over ``diff`` (L,5) = eta_i - eta_j: a negative entry is a value above the own.

    Sorted per component, the first F entries are the largest values above the own one and
    the last F the smallest below it; those of them on their side of the own value go.
    """
    ordered = np.sort(diff, axis=0)
    rows = ordered.shape[0]
    drop = np.zeros(ordered.shape, dtype=bool)
    drop[:trim_f] = ordered[:trim_f] < 0.0
    tail = max(rows - trim_f, 0)
    drop[tail:] |= ordered[tail:] > 0.0
    keep = ~drop
    total = np.where(keep, ordered, 0.0).sum(axis=0)
    if normalise:
        kept = keep.sum(axis=0)
        out: FloatArray = gain * total / np.maximum(kept, 1)
        return out
    out = gain * total
    return out


def consensus_convexity_number(dt_s: float, gain: float, n: int, normalise: bool) -> float:
    """``dt * lambda * (N - 1)`` (``dt * lambda`` normalised): one minus the own copy's weight
    in the Euler step, so <= 1 makes the update a convex combination (module doc)."""
    if n < 2:
        return 0.0
    return dt_s * gain * (1.0 if normalise else float(n - 1))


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
