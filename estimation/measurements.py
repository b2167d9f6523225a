"""Measurement models of Assumption 1, for tests and for callers that want the same draws.

Own position: x̄_i = x_i + ε, ε ~ N(0, Σ_ε).  Human: robots within R_s of the human (true
distance) sample x_h + U(−Δ_p, Δ_p) and v_h + U(−Δ_v, Δ_v) per coordinate, a fresh draw per
robot and sample; the others get NaN rows (they are passive and rely on the network).
Randomness only through the given numpy Generator.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import check_covariance, check_nonnegative


@lru_cache(maxsize=32)
def _cholesky(entries: tuple[float, ...]) -> NDArray[np.float64]:
    """Lower Cholesky factor of a checked Σ_ε (cached: a simulation draws with one Σ_ε every step)."""
    return np.linalg.cholesky(check_covariance("sigma_eps", np.reshape(entries, (2, 2))))


def row_norms(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """‖a_i‖ of each row of an (N, 2) array: the numbers of np.linalg.norm(a, axis=1) (the same
    sum of squares) without its overhead (4 µs a call, several calls in every simulated step)."""
    return np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1])


def noise_factor(sigma_eps: ArrayLike) -> NDArray[np.float64]:
    """Lᵀ for the lower Cholesky factor L of a checked Σ_ε: ε = z Lᵀ for z ~ N(0, I) rows."""
    try:
        entries = tuple(float(v) for v in np.asarray(sigma_eps, dtype=float).reshape(4))
    except (TypeError, ValueError):
        entries = ()
    L = _cholesky(entries) if len(entries) == 4 else np.linalg.cholesky(check_covariance("sigma_eps", sigma_eps))
    return L.T


def own_measurements(rng: np.random.Generator, x: ArrayLike, sigma_eps: ArrayLike,
                     factor: NDArray | None = None) -> NDArray[np.float64]:
    """x̄_i = x_i + ε with ε ~ N(0, Σ_ε), rows independent; factor: `noise_factor(sigma_eps)`
    when the caller keeps it (a simulation draws with one Σ_ε every step)."""
    x = np.asarray(x, dtype=float)
    return x + rng.standard_normal(x.shape) @ (noise_factor(sigma_eps) if factor is None else factor)


def human_measurements(rng: np.random.Generator, x_h: ArrayLike, v_h: ArrayLike, robots: ArrayLike,
                       delta_p: float, delta_v: float, R_s: float) -> tuple[NDArray, NDArray]:
    """(pos_meas, vel_meas), each (N,2); NaN rows for robots farther than R_s from the human."""
    dp, dv = check_nonnegative("delta_p", delta_p), check_nonnegative("delta_v", delta_v)
    robots = np.asarray(robots, dtype=float)
    n = len(robots)
    x_h, v_h = np.asarray(x_h, float), np.asarray(v_h, float)
    pos = x_h + rng.uniform(-dp, dp, (n, 2))
    vel = v_h + rng.uniform(-dv, dv, (n, 2))
    far = row_norms(robots - x_h) > R_s
    pos[far] = np.nan
    vel[far] = np.nan
    return pos, vel
