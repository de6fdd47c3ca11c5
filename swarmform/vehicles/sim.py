"""The built-in simulated vehicle (`vehicle = "sim://"`).

The autopilot of a real drone controls its *estimated* position to the reference; the
true position differs from the estimate by the estimation error. That error is what the
chance constraint (eqs. 11–27) protects against, so the model keeps it explicit:

- the estimate p̂ follows the reference as a first-order lag with time constant τ, its
  speed limited to `speed_max_m_s`;
- the true position is `p = p̂ + e`, with `e` a first-order Gauss–Markov process whose
  stationary covariance is the agent's Σ_i(t) (correlation time `error_time_constant_s`).

Time only moves through `poll(now_s)`, so the simulator can run faster than real time.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from swarmform.vehicles.base import VehicleEstimate

FloatArray = NDArray[np.float64]
CovarianceSchedule = Callable[[float], FloatArray]


class SimVehicle:
    """A speed-limited point-mass drone with a Gaussian estimation error."""

    def __init__(
        self,
        initial_position_m: FloatArray,
        altitude_m: float,
        covariance_at: CovarianceSchedule,
        seed: int,
        speed_max_m_s: float = 4.0,
        tracking_time_constant_s: float = 0.3,
        error_time_constant_s: float = 2.0,
        estimate_noise: bool = True,
        start_s: float = 0.0,
        airborne: bool = True,
    ) -> None:
        self._estimate_m = np.asarray(initial_position_m, dtype=np.float64).copy()
        self._reference_m = self._estimate_m.copy()
        self._altitude_m = altitude_m
        self._target_altitude_m = altitude_m
        self._current_altitude_m = altitude_m if airborne else 0.0
        self._covariance_at = covariance_at
        self._rng = np.random.default_rng(seed)
        self._speed_max_m_s = speed_max_m_s
        self._tau_s = tracking_time_constant_s
        self._error_tau_s = error_time_constant_s
        self._noise = estimate_noise
        self._time_s = start_s
        cov = covariance_at(start_s)
        self._error_m = self._draw(cov) if estimate_noise else np.zeros(2)
        self._armed = airborne
        self._healthy = True

    def _draw(self, covariance_m2: FloatArray) -> FloatArray:
        """One sample of N(0, Σ) through the 2×2 Cholesky factor, in closed form."""
        a = math.sqrt(covariance_m2[0, 0])
        b = covariance_m2[1, 0] / a
        c = math.sqrt(max(covariance_m2[1, 1] - b * b, 0.0))
        z0, z1 = self._rng.standard_normal(2).tolist()
        return np.array([a * z0, b * z0 + c * z1])

    # ---------------------------------------------------------------- Vehicle
    def start(self) -> None:
        return None

    def poll(self, now_s: float) -> None:
        dt_s = now_s - self._time_s
        if dt_s <= 0.0:
            return
        self._time_s = now_s
        step_m = (self._reference_m - self._estimate_m) * min(1.0, dt_s / self._tau_s)
        length_m = float(math.hypot(step_m[0], step_m[1]))
        limit_m = self._speed_max_m_s * dt_s
        if length_m > limit_m:
            step_m *= limit_m / length_m
        self._estimate_m = self._estimate_m + step_m
        climb_m = self._target_altitude_m - self._current_altitude_m
        self._current_altitude_m += float(np.clip(climb_m, -limit_m, limit_m))
        if self._noise:
            # Exact discretisation of an Ornstein–Uhlenbeck process with stationary covariance Σ.
            decay = math.exp(-dt_s / self._error_tau_s)
            cov = self._covariance_at(now_s)
            self._error_m = decay * self._error_m + math.sqrt(1.0 - decay * decay) * self._draw(cov)

    def estimate(self) -> VehicleEstimate:
        return VehicleEstimate(
            position_m=self._estimate_m.copy(),
            altitude_m=self._current_altitude_m,
            covariance_m2=np.asarray(self._covariance_at(self._time_s), dtype=np.float64),
            armed=self._armed,
            airborne=self._current_altitude_m > 0.9 * self._altitude_m,
            healthy=self._healthy,
            time_s=self._time_s,
        )

    def true_position_m(self) -> FloatArray:
        """Where the drone really is: the estimate plus the estimation error (sim only)."""
        return self._estimate_m + self._error_m

    def send_reference(self, position_m: FloatArray, altitude_m: float) -> None:
        self._reference_m = np.asarray(position_m, dtype=np.float64).copy()
        self._target_altitude_m = altitude_m

    def takeoff(self, altitude_m: float) -> None:
        self._armed = True
        self._target_altitude_m = altitude_m

    def land(self) -> None:
        self._target_altitude_m = 0.0

    def hold(self) -> None:
        self._reference_m = self._estimate_m.copy()

    def close(self) -> None:
        return None
