"""Margins ρ₁ for ‖x_i − x̂_i‖ ≤ ρ₁ and the exact probability they carry in 2-D.

Lemma 3 is a per-coordinate 3σ statement (99.73 % for each of x and y separately).  The
robust law (27) needs a radius: Assumptions 3–4 use ρ₁ = 3·sqrt(σ_x² + σ_y²).  For an error
e ~ N(0, Σ) with eigenvalues λ₁, λ₂ of Σ, ‖e‖² = λ₁z₁² + λ₂z₂² (z standard normal) is a
generalized chi-square (‖e‖ is Hoyt-distributed).  Writing z in polar form (radius² ~ χ²(2),
i.e. exponential with mean 2, angle θ uniform and independent):

    P(‖e‖ ≤ ρ) = 1 − (2/π) ∫₀^{π/2} exp(−ρ² / (2 (λ₁ cos²θ + λ₂ sin²θ))) dθ      (exact)

which `probability_within` integrates with scipy (adaptive, vectorised over robots).  For
Σ = σ²I it is 1 − exp(−ρ²/(2σ²)); ρ₁ = 3·sqrt(2σ²) then carries 1 − e⁻⁹ ≈ 0.999877.

Constant margin (paper): ρ₁ from Σ_ε (`rho1_paper`).  Time-varying margin: ρ₁(t) from the
filter's Σ(t) at a chosen probability p (`rho1_filter`).  Σ(t) shrinks (to 0 for the paper's
filter, to dlqe's steady state with process noise), so ρ₁(t) shrinks: the robust law may then
use d_s_robust = d_s + 2ρ₁(t) and R_robust = R − ρ₁(t) (Assumptions 3–4), which lets the
robots get closer to their goals and to each other's formation slots (smaller ρ_max of
Theorem 4, fewer spurious conflicts).  What it costs: the guarantee now rests on the filter's
model being right — with no process noise Σ(t) → 0 claims near-certainty that unmodelled
actuation error would violate, and a margin that changes in time changes the barriers V_i
themselves, so Theorem 4's argument (fixed R_robust, d_s_robust) no longer applies
verbatim between changes.  Prefer the process-noise variant for ρ₁(t); it has a floor.
The per-robot probability is not a team probability: for N robots all within their
margins at once, the union bound gives ≥ 1 − N(1 − p).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import integrate, optimize

from .config import ConfigError, check_covariance


def _eig(cov: ArrayLike) -> NDArray[np.float64]:
    c = np.asarray(cov, dtype=float)
    if c.shape[-2:] != (2, 2):
        raise ValueError(f"covariance shape {c.shape}: expected (..., 2, 2)")
    lam = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, -1, -2)))
    if np.any(lam < 0.0) or not np.all(np.isfinite(lam)):
        raise ValueError("covariance must be finite and positive semi-definite")
    return lam


def probability_within(cov: ArrayLike, rho: float | ArrayLike) -> NDArray[np.float64]:
    """Exact P(‖e‖ ≤ ρ) for e ~ N(0, Σ) in 2-D (generalized chi-square), vectorised over
    leading axes of ``cov`` (…, 2, 2) broadcast with ``rho``."""
    lam = _eig(cov)
    rho = np.asarray(rho, dtype=float)
    if np.any(rho < 0.0) or not np.all(np.isfinite(rho)):
        raise ValueError(f"rho = {rho!r}: must be finite and ≥ 0")
    l1, l2, r2 = np.broadcast_arrays(lam[..., 0], lam[..., 1], rho ** 2)
    shape = l1.shape
    l1, l2, r2 = l1.ravel(), l2.ravel(), r2.ravel()

    def integrand(theta: float) -> NDArray[np.float64]:
        r = l1 * math.cos(theta) ** 2 + l2 * math.sin(theta) ** 2
        with np.errstate(divide="ignore"):
            return np.where(r > 0.0, np.exp(-r2 / (2.0 * np.where(r > 0.0, r, 1.0))), (r2 == 0.0) * 1.0)

    val, _ = integrate.quad_vec(integrand, 0.0, math.pi / 2.0, epsabs=1e-13, epsrel=1e-11)
    return (1.0 - (2.0 / math.pi) * np.asarray(val)).clip(0.0, 1.0).reshape(shape)


def _probability_scalar(l1: float, l2: float, rho: float) -> float:
    """The same integral for one covariance, with scalar quadrature (fast inside a root finder)."""
    r2 = rho * rho
    f = lambda th: math.exp(-r2 / (2.0 * (l1 * math.cos(th) ** 2 + l2 * math.sin(th) ** 2)))
    return 1.0 - (2.0 / math.pi) * integrate.quad(f, 0.0, math.pi / 2.0, epsabs=1e-13, epsrel=1e-11, limit=200)[0]


def rho_for_probability(cov: ArrayLike, p: float) -> NDArray[np.float64]:
    """Smallest ρ with P(‖e‖ ≤ ρ) = p for each covariance (…, 2, 2); equal covariances are
    solved once (the team usually shares one Σ(t))."""
    if not 0.0 < float(p) < 1.0:
        raise ConfigError("margin_probability", p, "must be in (0, 1)")
    c = np.asarray(cov, dtype=float)
    flat = c.reshape(-1, 2, 2)
    uniq, inv = np.unique(flat.reshape(-1, 4), axis=0, return_inverse=True)
    out = np.empty(len(uniq))
    for k, row in enumerate(uniq):
        out[k] = _rho_solved(row.tobytes(), float(p))
    return out[inv.ravel()].reshape(c.shape[:-2])


@functools.lru_cache(maxsize=4096)
def _rho_solved(cov_bytes: bytes, p: float) -> float:
    """ρ for one covariance (its four float64 entries as bytes), solved once: a filter's Σ(t)
    repeats exactly (it does not depend on the data and settles to its steady state), and so
    does it in every run of a scenario, so a simulation asks for a few hundred distinct Σ, not
    one root of a quadrature per step."""
    S = np.frombuffer(cov_bytes, dtype=float).reshape(2, 2)
    hi = math.sqrt(max(float(_eig(S).max()), 0.0))
    if hi == 0.0:
        return 0.0
    # ρ between the 1-D quantile of the largest axis and that of the trace.
    hi_b = math.sqrt(2.0 * float(np.trace(S)) * -math.log(1.0 - p)) + 5.0 * hi
    l1, l2 = (float(v) for v in _eig(S))
    return optimize.brentq(lambda r: _probability_scalar(l1, l2, r) - p, 0.0, hi_b, xtol=1e-12)


def rho1_paper(sigma_eps: ArrayLike) -> float:
    """ρ₁ = 3·sqrt(σ_x² + σ_y²) of Assumption 3 (σ² the diagonal of Σ_ε, i.e. 3·sqrt(tr Σ_ε))."""
    S = check_covariance("sigma_eps", sigma_eps)
    return 3.0 * math.sqrt(float(np.trace(S)))


def rho1_filter(cov: ArrayLike, p: float = 0.9973) -> float:
    """ρ₁(t) for the team: the largest per-robot radius at probability p of the filter's Σ(t)
    (N,2,2).  One number, because Assumption 3 enlarges every pair by 2ρ₁."""
    return float(np.max(rho_for_probability(cov, p)))
