"""The paper's bounds: ρ₁ and the probability it carries (Lemma 3, Assumption 3), λ and
ρ₂ of (30)–(31) by CasADi optimisation (ipopt) over the sphere ‖x_i − x_id‖ = ρ, ρ_max
of (32), and a term-by-term test of the identity ∇_{x_id}V_i = −∇_{x_i}V_i used in
(16) and (28).  With a gain k (u = v̂_h − k∇V_i), (31) reads e_v < k‖∇V_i‖: pass e_v/k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from safety.barriers import param_vector
from safety.params import BarrierParams, rho1_from_sigma

from .closed_loop import closed_loop


@dataclass(frozen=True)
class Rho1Bound:
    """ρ₁ = 3·sqrt(σ_x² + σ_y²) and what it carries for e ~ N(0, diag(σ_x², σ_y²)).

    p_disc: P(‖e‖ ≤ ρ₁) at one instant (exact, 2-D); p_box: P(|e_x| ≤ 3σ_x, |e_y| ≤ 3σ_y),
    Lemma 3's per-coordinate statement (0.9973²); p_claimed: the paper's 0.9973.
    Neither holds "for all t > 0": at a fixed time only."""

    rho1: float
    p_disc: float
    p_box: float
    p_claimed: float = 0.9973


def rho1_bound(sigma_x2: float, sigma_y2: float) -> Rho1Bound:
    rho1 = rho1_from_sigma(sigma_x2, sigma_y2)
    p_box = math.erf(3.0 / math.sqrt(2.0)) ** 2 if sigma_x2 > 0 and sigma_y2 > 0 else math.erf(3.0 / math.sqrt(2.0))
    try:
        from estimation.margins import probability_within

        p_disc = float(probability_within(np.diag([sigma_x2, sigma_y2]), rho1))
    except ImportError:  # the estimation helper's module is absent: equal variances only
        if not math.isclose(sigma_x2, sigma_y2):
            raise
        p_disc = 1.0 - math.exp(-rho1**2 / (2.0 * sigma_x2)) if sigma_x2 > 0 else 1.0
    return Rho1Bound(rho1, p_disc, p_box)


@dataclass
class SphereBounds:
    """λ, ρ₂ and ρ_max of (30)–(32) for one robot and human position.

    radii, min_V, min_ratio: per radius ρ, min over the sphere of V_i and of ‖∇V_i‖/V_i;
    lam: min of min_ratio over the radii (the λ of (30)); rho2: the smallest radius
    from which min_V ≥ e_v/λ on every larger radius examined (None: no such radius, i.e.
    e_v/λ ≥ sup V); rho_max = max(ρ₁ + e_x, ρ₂) (None if ρ₂ is None);
    rho_direct: the largest examined radius with min ‖∇V_i‖ ≤ e_v (what (31) needs,
    computed directly); domain_radius: the first radius whose sphere leaves V_i's domain
    (from there on only the arcs inside it are examined)."""

    radii: list[float]
    min_V: list[float]
    min_ratio: list[float]
    min_grad: list[float]
    lam: float
    rho2: Optional[float]
    rho_max: Optional[float]
    rho_direct: float
    domain_radius: Optional[float]
    notes: list[str] = field(default_factory=list)


@lru_cache(maxsize=16)
def _sphere_solver(K: int, delta: float, which: str):
    cl = closed_loop(K, delta)
    th = ca.SX.sym("theta")
    p = ca.SX.sym("p", 2 + 2 + 2 + 2 * K + 7 + 1)  # goal, x_h, d, Y, P, ρ
    goal, xh, d, Y, P, rho = p[0:2], p[2:4], p[4:6], p[6:6 + 2 * K], p[6 + 2 * K:13 + 2 * K], p[13 + 2 * K]
    x = goal + rho * ca.vertcat(ca.cos(th), ca.sin(th))
    V, g = cl.V(x, xh, d, Y, P)
    obj = V if which == "V" else ca.norm_2(g) / V
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 100,
            "show_eval_warnings": False}
    return ca.nlpsol(f"sphere_{which}_K{K}", "ipopt", {"x": th, "p": p, "f": obj}, opts), \
        ca.Function("eval", [th, p], [V, ca.norm_2(g)])


def sphere_bounds(params: BarrierParams, offset: ArrayLike, human: ArrayLike, neighbours: ArrayLike,
                  rho1: float, e_x: float, e_v: float, radii: Optional[ArrayLike] = None,
                  n_theta: int = 180) -> SphereBounds:
    """(30)–(32) by ipopt over θ on each sphere ‖x_i − x_id‖ = ρ, started from the best of
    ``n_theta`` samples (which also bound the minimum from above: the better is kept)."""
    Yarr = np.asarray(neighbours, float).reshape(-1, 2)
    K = len(Yarr)
    goal = np.asarray(human, float) + np.asarray(offset, float)
    radii = np.linspace(0.25, 12.0, 48) if radii is None else np.asarray(radii, float)
    base = np.concatenate([goal, np.asarray(human, float), np.asarray(offset, float), Yarr.reshape(-1),
                           param_vector(params)])
    solV, ev = _sphere_solver(K, params.delta, "V")
    solR, _ = _sphere_solver(K, params.delta, "ratio")
    thetas = np.linspace(0.0, 2 * math.pi, n_theta, endpoint=False)
    evm = ev.map(n_theta)
    out_r, mV, mR, mG = [], [], [], []
    domain_radius = None
    for rho in radii:
        pv = np.concatenate([base, [rho]])
        Vs, Gs = (np.asarray(a).ravel() for a in evm(thetas, np.repeat(pv[:, None], n_theta, 1)))
        # V_i is < 1 where defined; where the sphere crosses a safety disc or the workspace
        # edge only the defined arcs are examined ("away from the boundary", Section IV)
        fin = np.isfinite(Vs) & np.isfinite(Gs) & (Vs < 1.0)
        if not fin.all() and domain_radius is None:
            domain_radius = float(rho)
        if fin.sum() < 3:
            continue
        ratio = np.where(fin, Gs / np.maximum(Vs, 1e-300), np.inf)
        best = []
        for sol, vals in ((solV, np.where(fin, Vs, np.inf)), (solR, ratio)):
            t0 = thetas[int(np.argmin(vals))]
            fval = float(sol(x0=t0, p=pv)["f"])
            best.append(min(fval, float(vals.min())) if np.isfinite(fval) else float(vals.min()))
        out_r.append(float(rho))
        mV.append(best[0])
        mR.append(best[1])
        mG.append(float(Gs[fin].min()))
    lam = float(min(mR)) if mR else float("nan")
    notes = []
    rho2 = None
    if lam > 0 and out_r:
        level = e_v / lam
        ok = np.asarray(mV) >= level
        # the smallest radius from which every larger examined radius satisfies (30)
        if ok[-1]:
            k = len(ok) - 1
            while k > 0 and ok[k - 1]:
                k -= 1
            rho2 = out_r[k]
        else:
            notes.append(f"e_v/λ = {level:.4g} ≥ min V on the largest sphere examined: (30) has no solution")
    if lam >= 1.0:
        notes.append(f"λ = {lam:.4g} ∉ (0, 1) as (30) asks; used as computed")
    rho_max = None if rho2 is None else max(rho1 + e_x, rho2)
    small = [r for r, g in zip(out_r, mG) if g <= e_v]
    return SphereBounds(out_r, mV, mR, mG, lam, rho2, rho_max, max(small, default=0.0), domain_radius, notes)


@dataclass
class IdentityTest:
    """max and median over sample points of ‖∇_{x_id}t + ∇_{x_i}t‖ / max(‖∇_{x_i}t‖, 10⁻¹²)
    for each term t (V_i0, V_ih, V_i1…) and for V_i itself; holds: every relative residual ≤ tol."""

    names: list[str]
    max_rel: list[float]
    median_rel: list[float]
    n_points: int
    holds: list[bool]


def identity_test(params: BarrierParams, offset: ArrayLike, human: ArrayLike, neighbours: ArrayLike,
                  rng: np.random.Generator, n: int = 400, r_max: float = 8.0, tol: float = 1e-6) -> IdentityTest:
    """Test ∇_{x_id}V = −∇_{x_i}V (used in (16), (28)) term by term at random points near x_id.
    Points where a term is inactive (zero gradient) or V undefined are skipped for that term."""
    Yarr = np.asarray(neighbours, float).reshape(-1, 2)
    K = len(Yarr)
    cl = closed_loop(K, params.delta)
    goal = np.asarray(human, float) + np.asarray(offset, float)
    ang = rng.uniform(0, 2 * math.pi, n)
    rad = r_max * np.sqrt(rng.uniform(0.01, 1.0, n))
    pts = goal + np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
    T = cl.terms.map(n)
    M = np.asarray(T(pts.T, np.asarray(human, float), np.asarray(offset, float), Yarr.reshape(-1),
                     param_vector(params)))  # 5 × (n·(2+K))
    M = M.reshape(5, n, 2 + K, order="F")
    names = ["V_i0 (connectivity)", "V_ih (human)"] + [f"V_i{j + 1} (neighbour {j + 1})" for j in range(K)]
    mx, md, holds = [], [], []
    for k in range(2 + K):
        gx, gd = M[1:3, :, k].T, M[3:5, :, k].T
        ok = np.all(np.isfinite(gx), 1) & np.all(np.isfinite(gd), 1) & (np.linalg.norm(gx, axis=1) > 1e-12)
        rel = np.linalg.norm(gx[ok] + gd[ok], axis=1) / np.linalg.norm(gx[ok], axis=1)
        mx.append(float(rel.max()) if rel.size else 0.0)
        md.append(float(np.median(rel)) if rel.size else 0.0)
        holds.append(bool(rel.size == 0 or rel.max() <= tol))
    return IdentityTest(names, mx, md, n, holds)
