"""Horizontal position covariance of a MAVLink vehicle's estimate, in the swarm ENU frame.

The rule, first source that is available and fresh wins:

1. ODOMETRY.pose_covariance (MAVLink: row-major upper triangle of the 6x6 pose covariance, 21
   floats; NaN in the first element = unknown). Indices 0 = xx, 1 = xy, 6 = yy in the message's
   NED-like frame (x north, y east), so ENU = [[c6, c1], [c1, c0]].
2. GPS_RAW_INT.h_acc (MAVLink 2 extension, mm; 0 = not sent/unknown): σ = h_acc / 1000 m,
   isotropic Σ = σ² I.
3. GPS_RAW_INT.eph (HDOP × 100, UINT16_MAX = unknown): σ = eph / 100 m, i.e. HDOP taken as metres
   (a user-range error of 1 m; crude but monotone in the geometry quality).
4. Otherwise σ = `unknown_sigma_m`.

An ODOMETRY covariance that is not positive semi-definite is not one (rule 1 then does not
apply). Finally the covariance is floored: eigenvalues below `min_sigma_m`² are raised to it
(`floor_covariance`). This keeps Σ positive definite (the chance constraint takes its square
root) and stops an over-confident EKF from shrinking the collision margins below what the
control loop can realise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

UINT16_UNKNOWN: int = 65535


def odometry_covariance_enu(pose_covariance: Sequence[float]) -> FloatArray | None:
    """ENU 2x2 from ODOMETRY.pose_covariance, or None when unknown/invalid."""
    if len(pose_covariance) < 7:
        return None
    c0, c1, c6 = float(pose_covariance[0]), float(pose_covariance[1]), float(pose_covariance[6])
    if not all(math.isfinite(v) for v in (c0, c1, c6)) or c0 < 0.0 or c6 < 0.0:
        return None
    if c0 * c6 < c1 * c1:  # not positive semi-definite: not a covariance
        return None
    return np.array([[c6, c1], [c1, c0]], dtype=np.float64)


def gps_sigma_m(h_acc_mm: int | None, eph_cm: int | None) -> float | None:
    """σ from GPS_RAW_INT: h_acc (mm) when > 0, else eph (cm) when known, else None."""
    if h_acc_mm is not None and h_acc_mm > 0:
        return h_acc_mm / 1000.0
    if eph_cm is not None and 0 < eph_cm < UINT16_UNKNOWN:
        return eph_cm / 100.0
    return None


def floor_covariance(cov_m2: FloatArray, min_sigma_m: float) -> FloatArray:
    """Symmetrise and raise every eigenvalue to at least min_sigma_m².

    When the eigenvalues are too far apart for floats to carry the floor (a condition number
    beyond ~1e16: the rebuilt matrix is singular or worse), the isotropic ``λ_max I`` is used
    instead: it contains the reported ellipse, so it is the conservative choice."""
    sym = 0.5 * (cov_m2 + cov_m2.T)
    floor_m2 = min_sigma_m**2
    values, vectors = np.linalg.eigh(sym)
    values = np.maximum(values, floor_m2)
    out: FloatArray = (vectors * values) @ vectors.T
    if not (np.all(np.isfinite(out)) and np.linalg.eigvalsh(out)[0] >= 0.5 * floor_m2):
        out = float(values[-1]) * np.eye(2)
    return out


def position_covariance_m2(
    *,
    pose_covariance: Sequence[float] | None,
    h_acc_mm: int | None,
    eph_cm: int | None,
    min_sigma_m: float,
    unknown_sigma_m: float,
) -> tuple[FloatArray, str]:
    """Apply the rule of the module docstring; also say which source was used."""
    if pose_covariance is not None:
        cov = odometry_covariance_enu(pose_covariance)
        if cov is not None:
            return floor_covariance(cov, min_sigma_m), "odometry"
    sigma = gps_sigma_m(h_acc_mm, eph_cm)
    source = "gps_h_acc" if h_acc_mm is not None and h_acc_mm > 0 else "gps_eph"
    if sigma is None:
        sigma, source = unknown_sigma_m, "unknown"
    return floor_covariance(np.eye(2) * sigma**2, min_sigma_m), source
