"""The Levenberg–Marquardt step of the critical-point search (`critical._lm_step`) in compiled loops.

Newton's search for zeros of g = ∇_{x_i}V_i takes some 8·10⁶ point-steps on paper-sim; the
floating-point kernel that evaluates g and H at the trial points is most of it, and about as much again
was NumPy's per-array cost of the 2×2 solve, the step clamp, V_i's domain test and the accept/undo
(some 60 array operations per step).  Here they are one loop per point, with the same IEEE operations
in the same order as `critical._lm_step_numpy` (kept as the reference a test compares with, bit for
bit): the search's points, and so the certified zeros, are unchanged.  A heuristic of the search only:
what is certified is certified by Krawczyk (`krawczyk`, `critical`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

_BIG = np.finfo(float).max


@njit(cache=True, inline="always")
def _finite(v):
    # np.nan_to_num: NaN → 0, ±∞ → ±the largest float
    if math.isnan(v):
        return 0.0
    if v == np.inf:
        return _BIG
    if v == -np.inf:
        return -_BIG
    return v


@njit(cache=True)
def _trial(x, g, H, mu, xn):
    """xn = x − s, s the damped step (HᵀH + μ‖H‖²I) s = Hᵀg clamped to 0.5 m (H column-major rows)."""
    for k in range(x.shape[0]):
        h0, h1, h2, h3 = _finite(H[k, 0]), _finite(H[k, 1]), _finite(H[k, 2]), _finite(H[k, 3])
        a11, a12, a22 = h0 * h0 + h1 * h1, h0 * h2 + h1 * h3, h2 * h2 + h3 * h3
        lam = mu[k] * (a11 + a22 + 1e-300)
        b1, b2 = h0 * g[k, 0] + h1 * g[k, 1], h2 * g[k, 0] + h3 * g[k, 1]
        det = (a11 + lam) * (a22 + lam) - a12 * a12
        s0 = _finite(((a22 + lam) * b1 - a12 * b2) / det)
        s1 = _finite(((a11 + lam) * b2 - a12 * b1) / det)
        n = math.sqrt(s0 * s0 + s1 * s1)
        f = min(1.0, 0.5 / max(n, 1e-300))
        xn[k, 0] = x[k, 0] - s0 * f
        xn[k, 1] = x[k, 1] - s1 * f
    return 0


# hypot(a, b) is within an ulp of √(a² + b²), and a² + b² in floats within 3 ulps of its value: where
# a² + b² is off r² by more than this factor, hypot(a, b) is on the same side of r (no call needed)
_SURE = 1e-9


@njit(cache=True, inline="always")
def _hypot_cmp(a, b, r, r2lo, r2hi):
    """(hypot(a, b) ≥ r, hypot(a, b) ≤ r), exactly as np.hypot's comparisons: decided from a² + b² where
    it is below r2lo = r²(1 − _SURE) or above r2hi = r²(1 + _SURE), else (and for NaN) by np.hypot."""
    s = a * a + b * b
    if s < r2lo:
        return False, True
    if s > r2hi:
        return True, False
    h = np.hypot(a, b)
    return h >= r, h <= r


@njit(cache=True)
def _accept(x, g, H, ng, mu, xn, gn, Hn, x0, R, C, D):
    """Keep each trial point whose ‖g‖ is lower and that lies in V_i's domain (`_Field.outside_points`:
    ‖x − x0‖ < R and ‖x − c_j‖ > d_j for the human and each neighbour), μ/3 (≥ 1e-12); else undo, 4μ.
    The distances' comparisons by `_hypot_cmp` (the same answers as np.hypot's, mostly without it)."""
    R2lo, R2hi = R * R * (1.0 - _SURE), R * R * (1.0 + _SURE)
    D2lo, D2hi = D * D * (1.0 - _SURE), D * D * (1.0 + _SURE)
    for k in range(x.shape[0]):
        out = _hypot_cmp(abs(xn[k, 0] - x0[0]), abs(xn[k, 1] - x0[1]), R, R2lo, R2hi)[0]
        for j in range(C.shape[0]):
            out = out or _hypot_cmp(abs(xn[k, 0] - C[j, 0]), abs(xn[k, 1] - C[j, 1]), D[j], D2lo[j], D2hi[j])[1]
        a, b = gn[k, 0], gn[k, 1]
        ok = (not out) and math.isfinite(a) and math.isfinite(b)
        ngn = math.sqrt(a * a + b * b) if ok else np.inf
        if ngn < ng[k]:
            x[k, 0], x[k, 1], g[k, 0], g[k, 1] = xn[k, 0], xn[k, 1], a, b
            for r in range(4):
                H[k, r] = Hn[k, r]
            ng[k] = ngn
            mu[k] = max(mu[k] / 3.0, 1e-12)
        else:
            mu[k] = mu[k] * 4.0
    return 0


def lm_step(gH, x: NDArray, g: NDArray, H: NDArray, ng: NDArray, mu: NDArray, x0: NDArray, R: float,
            C: NDArray, D: NDArray):
    """One Levenberg–Marquardt step per point (`critical._lm_step`): returns new (x, g, H, ng, mu).
    gH: points (n, 2) → g (n, 2), H (n, 4 column-major); x0, R the workspace disc; rows of C and D the
    centres and radii of the safety discs (the human's first)."""
    c = lambda a: np.array(a, float, order="C")  # noqa: E731 - copies: the caller's arrays stay
    x, g, H, ng, mu = c(x), c(g), c(H), c(ng), c(mu)
    xn = np.empty_like(x)
    _trial(x, g, H, mu, xn)
    gn, Hn = gH(xn)
    _accept(x, g, H, ng, mu, xn, c(gn), c(Hn), c(x0), float(R), c(C).reshape(-1, 2), c(D).reshape(-1))
    return x, g, H, ng, mu
