"""The worst case of V̇_i over a region, with a certified upper bound (`decrease[].worst`).

For one robot's `verify.Setting`, W(z) = −k g·ĝ + v_max‖s‖ + e_v‖g‖ (closed_loop's doc) is the
exact maximum of V̇_i over the human's velocity and the velocity error at fixed positions and
position errors z = (x_i, e_i, e_h, e_Y).  This module maximises W over

    x_i in the region R_m,  ‖e_i‖ ≤ ρ₁,  ‖e_h‖ ≤ e_x  (the neighbours' shared estimates enclosed)

by branch and bound: every box carries the sound interval upper bound of `verify._Evaluator`
(natural ∩ mean-value forms, outward rounding), the best point comes from the projected gradient
ascent of `refute.ascend` on the same boxes, and boxes whose bound is below the best point are
dropped; the rest are split, largest bound first, until the gap closes (``tol``) or the box
budget runs out.  ``found`` is W at a point (plain floats; ``confirmed`` is V̇ there by the
central difference of safety.barriers' V_i, `refute.confirm`), ``upper_bound`` ≥ W on all of
R_m, so the true worst case lies in [found, upper_bound].

V̇_i grows without bound toward the edge of the law's domain (an estimate at R_robust or at
d_s_robust of the estimated human: the barrier's logarithms diverge) and toward the edge of
V_i's own domain, so the worst case is stated at margins m from both: R_m is the union of the
boxes of side ≤ h = res.cell/2 none of whose points lies within m of where the law may be
undefined (`verify.law_undefined` with every reach grown by m) or of the edge of V_i's domain (the
workspace circle, the safety discs).  Every point of R_m is at least m from those edges, and R_m
holds every point at least m + √2·h from them.  The ball of radius ρ_min around the goal that
the decrease verification leaves out is left out the same way (V̇_i → 0 there, and the enclosures
of the δ-norm's S^(−(δ−1)/δ) diverge as every term vanishes).  For the same reason a box whose
estimates can put x̂_i on the estimated goal (within ρ₁ + e_x of the goal) keeps an unbounded
enclosure however its errors are split: the upper bound is then +inf (null in the JSON), said, not
hidden.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from .refute import ascend, confirm
from .verify import (Resolution, Setting, _Evaluator, _annulus_meets, _initial_boxes, _near_dist, _outside, _split,
                     _split_x, law_undefined)

MARGINS = (0.05, 0.15, 0.5)


@dataclass
class WorstCase:
    """The worst case at one margin: W at ``at`` with its errors, its confirmation, and the bound."""

    margin: float
    found: Optional[float]
    confirmed: Optional[float]
    at: Optional[list[float]]
    errors: Optional[dict]
    upper_bound: float
    gap: Optional[float]
    boxes: int
    complete: bool
    region_area: float

    def to_dict(self) -> dict:
        return asdict(self)


def near_edges(st: Setting, lo: NDArray, hi: NDArray, m: float) -> NDArray:
    """x-boxes (rows lo, hi) with a point within m of where the law may be undefined or of the edge
    of V_i's domain (module doc)."""
    grown = replace(st, rho1=st.rho1 + m, neighbour_error=st.ne)
    out = law_undefined(grown, lo, hi)
    p = st.params_V
    out |= _annulus_meets(lo, hi, np.asarray(p.x0, float), p.R - m, p.R, closed_outer=False)
    out |= _near_dist(lo, hi, np.asarray(st.human, float)) < p.d_s_h + m
    for y in np.asarray(st.neighbours, float).reshape(st.K, 2):
        out |= _near_dist(lo, hi, y) < p.d_s + st.neighbour_tube + m
    return out


def _region_boxes(st: Setting, res: Resolution, m: float, cell: float) -> tuple[NDArray, NDArray]:
    """The boxes of R_m (x-boxes with their full error boxes), split in x down to ``cell``."""
    lo, hi = _initial_boxes(st, res)
    keep_lo, keep_hi = [], []
    while len(lo):
        o = _outside(st, lo, hi)
        lo, hi = lo[~o], hi[~o]
        near = near_edges(st, lo[:, 0:2], hi[:, 0:2], m) | (_near_dist(lo[:, 0:2], hi[:, 0:2], st.goal) < res.inner)
        keep_lo.append(lo[~near])
        keep_hi.append(hi[~near])
        wide = (hi[:, 0:2] - lo[:, 0:2]).max(axis=1) > cell
        lo, hi = _split_x(lo[near & wide], hi[near & wide])
    return np.vstack(keep_lo), np.vstack(keep_hi)


def worst_case(st: Setting, res: Resolution, margin: float, rng: np.random.Generator,
               budget: int = 4000, rtol: float = 0.02, atol: float = 1e-4, refine: int = 16) -> WorstCase:
    """Branch-and-bound maximisation of W over R_margin and every admissible error (module doc):
    the region's boxes (R_m built at the side res.cell/2), then ``budget`` more evaluations of their
    children, split down to res.cell/refine (position) and the error side of ``res`` (an unbounded
    box's errors down to 1/16 of the smaller radius)."""
    fine = replace(res, cell=res.cell / refine)
    radii = [r for r in (st.rho1, st.e_x) if r > 0]
    loose = replace(res, cell=res.cell, error=min(radii) / 16 if radii else None)
    new_lo, new_hi = _region_boxes(st, res, margin, res.cell / 2)
    budget += len(new_lo)  # the region's first pass, then the refinements
    area = float(np.prod(new_hi[:, 0:2] - new_lo[:, 0:2], axis=1).sum()) if len(new_lo) else 0.0
    if not len(new_lo):
        return WorstCase(margin, None, None, None, None, -np.inf, None, 0, True, 0.0)
    ev = _Evaluator(st)
    best = _Best()
    lo, hi, U = new_lo[:0], new_hi[:0], np.zeros(0)
    n_eval, final_U = 0, -np.inf  # final_U: the largest bound of boxes too small to split
    while True:
        if len(new_lo):
            n_eval += len(new_lo)
            Un, _ = ev.upper_bound(new_lo, new_hi)
            Un = np.where(np.isnan(Un), np.inf, Un)
            best.ascend(ev, new_lo, new_hi, Un, rng)
            lo, hi, U = np.vstack([lo, new_lo]), np.vstack([hi, new_hi]), np.concatenate([U, Un])
        alive = U > best.W  # a box whose bound is below a found point cannot hold the worst case
        lo, hi, U = lo[alive], hi[alive], U[alive]
        top = max(final_U, float(U.max(initial=-np.inf)))
        if not len(U) or top - best.W <= atol + rtol * abs(best.W) or n_eval >= budget:
            break
        pick = np.argsort(-U)[:512]  # the largest bounds first
        rest = np.ones(len(U), bool)
        rest[pick] = False
        # an unbounded box is one whose covering error squares reach past the law's domain: split
        # its errors (the discs stay inside it by the margin), not its position
        inf = ~np.isfinite(U[pick])
        parts = [_split(lo[pick][m], hi[pick][m], st, r) for m, r in ((~inf, fine), (inf, loose))]
        new_lo, new_hi = np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts])
        for m, p in zip((~inf, inf), parts):
            final_U = max(final_U, float(U[pick][m][p[2]].max(initial=-np.inf)))
        lo, hi, U = lo[rest], hi[rest], U[rest]
    upper = max(best.W, final_U, float(U.max(initial=-np.inf)))
    return best.result(st, margin, upper, n_eval, upper - best.W <= atol + rtol * abs(best.W), area)


class _Best:
    """The best point found so far (W finite), with its errors."""

    def __init__(self) -> None:
        self.W = -np.inf
        self.z: Optional[NDArray] = None

    def ascend(self, ev: _Evaluator, lo: NDArray, hi: NDArray, U: NDArray,
               rng: np.random.Generator, per_call: int = 256) -> None:
        """Projected gradient ascent (refute.ascend) over the x-boxes with the largest bounds; the
        error boxes are the full discs, which the ascent searches anyway."""
        xb = np.unique(np.hstack([lo[:, 0:2], hi[:, 0:2]]), axis=0)
        if len(xb) > per_call:  # the most promising x-boxes: the largest bound of their error boxes
            key = {tuple(r): -np.inf for r in map(tuple, xb)}
            for r, u in zip(map(tuple, np.hstack([lo[:, 0:2], hi[:, 0:2]])), U):
                key[r] = max(key[r], u)
            order = np.argsort([-key[tuple(r)] for r in xb])[:per_call]
            xb = xb[order]
        z, W = ascend(ev.pm, xb[:, 0:2], xb[:, 2:4], rng, starts=3, iters=8)
        ok = np.isfinite(W)
        if ok.any() and W[ok].max() > self.W:
            j = np.flatnonzero(ok)[np.argmax(W[ok])]
            self.W, self.z = float(W[j]), z[j].copy()

    def result(self, st: Setting, margin: float, upper: float, n: int, done: bool, area: float) -> WorstCase:
        if self.z is None:
            return WorstCase(margin, None, None, None, None, float(upper), None, n, done, area)
        z = self.z[None]
        W, vh, epsv = _Evaluator(st).pm.worst_velocities(z)
        fd = float(confirm(st, z, vh, epsv)[0])
        errors = {"e_i": z[0, 2:4].tolist(), "e_h": z[0, 4:6].tolist(), "e_Y": z[0, 6:].reshape(-1, 2).tolist(),
                  "v_h": vh[0].tolist(), "eps_v": epsv[0].tolist()}
        return WorstCase(margin, float(W[0]), fd, z[0, 0:2].tolist(), errors, float(upper), float(upper - W[0]), n,
                         done, area)


def worst_cases(st: Setting, res: Resolution, rng: np.random.Generator, margins=MARGINS,
                budget: int = 4000) -> dict:
    """`decrease[].worst`: the worst case at each margin (the smallest first, its numbers also at the
    top level), and a sentence on how it grows toward the edge."""
    rows = [worst_case(st, res, m, rng, budget=budget).to_dict() for m in margins]
    top = rows[0]
    found = [r["found"] for r in rows]
    grows = all(a is not None and b is not None and a > b for a, b in zip(found, found[1:]))
    trend = ("grows as the margin from the edge of the law's domain shrinks (" +
             ", ".join(f"{r['found']:.4g} at {r['margin']:g} m" for r in rows) +
             "): V̇_i is unbounded toward that edge" if grows else
             "does not grow monotonically toward the edge at these margins")
    return {"found": top["found"], "at": top["at"], "errors": top["errors"], "upper_bound": top["upper_bound"],
            "gap": top["gap"], "margin": top["margin"], "confirmed": top["confirmed"], "complete": top["complete"],
            "by_margin": rows, "toward_edge": trend}
