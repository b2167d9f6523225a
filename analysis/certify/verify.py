"""Sound branch-and-bound verification of V̇_i < 0 (Theorems 1 and 4, (16), (28)–(32)).

For one robot i, a fixed human position x_h and neighbours x_j (the scenario puts them
at their goals x_h + d_j), the verifier covers the workspace disc ‖x_i − x0‖ < R by
boxes and decides, for every box X of x_i and every admissible estimation error

    ‖x̂_i − x_i‖ ≤ ρ₁,  ‖x̂_h − x_h‖ ≤ e_x,  ‖x̂_j − x_j‖ ≤ ρ₁ (each neighbour),
    ‖v̂_h − v_h‖ ≤ e_v,  ‖v_h‖ ≤ v_max,

whether V̇_i < 0 (the full derivative of `closed_loop`).  The velocity errors are
maximised exactly (W of closed_loop's doc); the position errors are boxes that cover
their discs, split as needed (sub-boxes that miss the disc are dropped: the rest
still cover it).  Each box ends

* ``proved``: the interval enclosure (natural and mean-value forms, outward rounding)
  of W is < 0 on the whole box, for every error in its error boxes, *and* the law is
  defined for every admissible error at every x of the box inside V_i's domain;
* ``refuted``: a concrete admissible point with W ≥ 0, found by projected gradient
  ascent over the box and every admissible error (`refute`), and confirmed
  independently by a central difference of safety.barriers' own V_i along the
  closed-loop velocity built from safety.barriers' own gradient;
* ``undecided``: neither, at the resolution limit;
* ``undefined``: the law (27) may be undefined in the box: some admissible estimate
  lies outside its domain (beyond R_robust, within d_s_robust of the estimated human or
  of a neighbour's estimate).  Decided geometrically (`law_undefined`), these boxes are
  not evaluated; they count against ρ like refuted ones: where the law can fail, V̇_i < 0
  is not certified;
* ``edge``: neither proved nor refuted, and the box meets the edge of V_i's own domain
  (the workspace edge ‖x_i − x0‖ = R or a safety disc d_s at the true state, where
  V_i → 1 and no enclosure stays bounded).  Only possible where the law's margins do
  not cover that edge (the nominal law (15)); such boxes are drawn and reported, and
  counted against ρ and the annuli like undecided ones (nothing is proved there); the
  radius that leaves them out is reported apart (``rho_certified_off_edge``), never as ρ;
* ``outside``: the whole box lies outside V_i's domain (dropped).  Points of a box that
  lie outside V_i's domain are not states: a box is proved on its part inside.

Every box is refined to the resolution limit (or until the box budget runs out), also
inside the farthest counterexample: the certified annuli and the areas need them (``prune``
stops refining there, for a claim refuted far out where only the refutation matters).

The smallest certified ρ is the largest distance from x_id to a point of an
undecided, refuted, undefined or edge box: for every ρ at or above it, every box that meets
{‖x_i − x_id‖ > ρ} is proved.  The counterexamples give a lower bound: no ρ below the
farthest counterexample can be certified.  Where that is the whole workspace (the law
is undefined near its edge whenever ρ₁ > 0), the certified annuli say where the
decrease does hold: open ranges a < ‖x_i − x_id‖ < b over which every box is proved.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
from numpy.typing import NDArray

from safety.barriers import param_vector
from safety.params import BarrierParams

from . import intervals as I
from .closed_loop import closed_loop
from .compiled import compiled
from .refute import Counterexample, PointModel, ascend, ascent_draws, confirm

STATUSES = ("proved", "refuted", "undecided", "undefined", "edge")


@dataclass(frozen=True)
class Setting:
    """One robot's verification problem; positions absolute (metres), speeds m/s.

    params_V: parameters of the Lyapunov function at the true state (nominal R, d_s);
    params_law: parameters the law evaluates its gradient with (robust for (27));
    offset: d_i; human: x_h; neighbours: (K, 2) true neighbour positions;
    v_max: bound on ‖v_h‖; follow: neighbours move with v_h (True) or stand still;
    rho1, e_x, e_v: the error radii (all 0 for Theorem 1's law (15));
    neighbour_error: radius of the neighbours' shared-estimate errors (default ρ₁);
    neighbour_tube: radius τ of the disc around each listed neighbour position in which the true
    neighbour may be (0: exactly there); the estimates lie within neighbour_error of the true ones;
    gain: k of u_i = v̂_h − k∇V_i (the scenario's control.gain; 1 is the paper's law).
    """

    params_V: BarrierParams
    params_law: BarrierParams
    offset: tuple[float, float]
    human: tuple[float, float]
    neighbours: tuple[tuple[float, float], ...] = ()
    v_max: float = 0.0
    follow: bool = True
    rho1: float = 0.0
    e_x: float = 0.0
    e_v: float = 0.0
    neighbour_error: Optional[float] = None
    neighbour_tube: float = 0.0
    gain: float = 1.0

    def __post_init__(self) -> None:
        if self.params_V.delta != self.params_law.delta:
            raise ValueError(f"delta: the law's δ = {self.params_law.delta} differs from V's δ = {self.params_V.delta}")
        if not (np.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"gain = {self.gain}: must be a finite number > 0")
        for name in ("v_max", "rho1", "e_x", "e_v", "neighbour_tube"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} = {v}: must be a finite number ≥ 0")
        if self.neighbour_error is not None and not (np.isfinite(self.neighbour_error) and self.neighbour_error >= 0):
            raise ValueError(f"neighbour_error = {self.neighbour_error}: must be a finite number ≥ 0")

    @property
    def goal(self) -> NDArray[np.float64]:
        return np.asarray(self.human, float) + np.asarray(self.offset, float)

    @property
    def K(self) -> int:
        return len(self.neighbours)

    @property
    def ne(self) -> float:
        return self.rho1 if self.neighbour_error is None else float(self.neighbour_error)


@dataclass(frozen=True)
class Resolution:
    """B&B limits: smallest x-cell side, smallest error sub-box side, initial grid side,
    the inner radius ρ_min whose ball is not searched, the box budget, and the number of
    random points tried per leaf when looking for a counterexample.

    max_boxes_ceiling: None for a fixed budget of ``max_boxes`` boxes per region; a number for
    the automatic budget (``--max-boxes auto``, `AUTO_RULE`): a region whose ``max_boxes`` run
    out while the boxes still queued fit in twice the budget (each needs at least one more
    evaluation) gets twice the budget, and so on up to the ceiling; one whose queue does not fit
    stops there, its budget exhausted (it would not complete in the doubled budget)."""

    cell: float = 0.25
    error: Optional[float] = None
    initial: float = 2.0
    rho_min: Optional[float] = None
    max_boxes: int = 15_000
    samples: int = 8
    batch: int = 4096
    max_boxes_ceiling: Optional[int] = None

    def __post_init__(self) -> None:
        for name in ("cell", "initial"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"resolution {name} = {v}: must be a positive length in metres")
        if self.initial < self.cell:
            raise ValueError(f"resolution initial = {self.initial} < cell = {self.cell}")
        if self.max_boxes_ceiling is not None and self.max_boxes_ceiling < self.max_boxes:
            raise ValueError(f"resolution max_boxes_ceiling = {self.max_boxes_ceiling} < max_boxes = {self.max_boxes}")

    @property
    def auto(self) -> bool:
        return self.max_boxes_ceiling is not None

    def error_side(self, radius: float) -> float:
        """Smallest side of an error sub-box for a disc of this radius: ``error`` if given,
        else max(cell, radius/2) (at most a 4×4 cover of each error disc)."""
        return float(self.error) if self.error is not None else max(self.cell, radius / 2.0)

    @property
    def inner(self) -> float:
        return self.cell if self.rho_min is None else float(self.rho_min)


# `formsafe certify`'s default budget: automatic, from 15 000 boxes up to 8 × 15 000 per region
AUTO_START, AUTO_CEILING = 15_000, 120_000
AUTO_RULE = ("per region, the budget starts at --max-boxes' start and doubles when it runs out while the boxes "
             "still queued fit in the doubled budget, up to the ceiling; a region whose queue does not fit stops "
             "there with its budget exhausted (it is not complete)")


def auto_resolution(**kw) -> Resolution:
    """The default Resolution of `formsafe certify` (``--max-boxes auto``)."""
    return Resolution(**{"max_boxes": AUTO_START, "max_boxes_ceiling": AUTO_CEILING, **kw})


@dataclass
class DecreaseResult:
    """Leaves of the B&B (x-boxes with status), counterexamples and the ρ figures."""

    setting: Setting
    resolution: Resolution
    boxes: NDArray[np.float64]  # (n, 4): x_lo, y_lo, x_hi, y_hi
    status: NDArray[np.int64]  # index into STATUSES
    counterexamples: list[Counterexample] = field(default_factory=list)
    n_evaluated: int = 0
    budget_exhausted: bool = False
    budget: Optional[int] = None  # the box budget in force at the end (auto: after its doublings)

    def count(self, status: str) -> int:
        return int(np.sum(self.status == STATUSES.index(status)))

    def _unproved(self, edge: bool = True) -> NDArray[np.bool_]:
        """Boxes that are not proved (refuted, undecided, undefined and, with ``edge``, edge)."""
        bad = (self.status == 1) | (self.status == 2) | (self.status == 3)
        return bad | (self.status == 4) if edge else bad

    def _rho(self, edge: bool) -> float:
        bad = self._unproved(edge)
        if not bad.any():
            return self.resolution.inner
        return float(np.max(_far_dist(self.boxes[bad], self.setting.goal)))

    @property
    def rho_certified(self) -> float:
        """Smallest ρ with every box outside the ρ-ball proved (see module doc)."""
        return self._rho(edge=True)

    @property
    def rho_certified_off_edge(self) -> float:
        """The same radius with the edge boxes left out: what would be certified if the band where
        V_i's domain ends were excluded from the claim (reported beside ρ, never as ρ)."""
        return self._rho(edge=False)

    @property
    def reach(self) -> float:
        """Farthest distance from x_id of a point of the workspace disc."""
        p = self.setting.params_V
        return float(p.R + np.linalg.norm(self.setting.goal - np.asarray(p.x0)))

    def areas(self) -> dict:
        """Area [m²] of the cells of each status (the x-boxes cover the verified disc once)."""
        a = np.prod(self.boxes[:, 2:4] - self.boxes[:, 0:2], axis=1) if len(self.boxes) else np.zeros(0)
        return {s: float(a[self.status == k].sum()) for k, s in enumerate(STATUSES)}

    def annuli(self, min_width: Optional[float] = None) -> list[tuple[float, float]]:
        """Certified annuli: maximal open ranges (a, b) of ‖x_i − x_id‖, a ≥ ρ_min, over which
        every box is proved (no refuted, undecided, undefined or edge box meets them), at least
        ``min_width`` wide (default: two cells); the last one ends at the workspace's reach."""
        bad = self._unproved()
        g = self.setting.goal
        lo2, hi2 = self.boxes[bad, 0:2], self.boxes[bad, 2:4]
        reach = self.reach
        near, far = _near_dist(lo2, hi2, g), _far_dist(self.boxes[bad], g)
        order = np.lexsort((far, near))  # the spans (near, far) in ascending order, then the end (reach, reach)
        a, b = np.append(near[order], reach), np.append(far[order], reach)
        width = 2 * self.resolution.cell if min_width is None else min_width
        # each span's start: the largest far end of the spans before it (at least ρ_min); a gap of
        # ``width`` or more before its near end is an annulus
        start = np.maximum.accumulate(np.concatenate([[self.resolution.inner], b[:-1]]))
        gap = np.flatnonzero(a - start >= width)
        return [(float(start[k]), float(a[k])) for k in gap]

    @property
    def rho_refuted(self) -> float:
        """Distance of the farthest counterexample from x_id (0 if none): no smaller ρ certifies."""
        return max((c.dist_to_goal for c in self.counterexamples), default=0.0)

    def summary(self) -> dict:
        return {
            "rho_certified": self.rho_certified,
            "rho_certified_off_edge": self.rho_certified_off_edge,
            "annuli": [list(a) for a in self.annuli()],
            "areas": self.areas(),
            "rho_refuted": self.rho_refuted,
            "counts": {s: self.count(s) for s in STATUSES},
            "boxes_evaluated": self.n_evaluated,
            "budget_exhausted": self.budget_exhausted,
            "box_budget": {"start": self.resolution.max_boxes, "used": self.budget or self.resolution.max_boxes,
                           "ceiling": self.resolution.max_boxes_ceiling, "ran_out": self.budget_exhausted},
        }


def _far_dist(b: NDArray, p: NDArray) -> NDArray:
    dx = np.maximum(np.abs(b[:, 0] - p[0]), np.abs(b[:, 2] - p[0]))
    dy = np.maximum(np.abs(b[:, 1] - p[1]), np.abs(b[:, 3] - p[1]))
    return np.hypot(dx, dy)


def _near_dist(lo: NDArray, hi: NDArray, p: NDArray) -> NDArray:
    """Nearest distance from the point p to each box [lo, hi] (the last axis x, y), per
    coordinate: the same operations as on (…, 2) arrays, without their temporaries."""
    p = np.asarray(p, float)
    return np.hypot(np.maximum(np.maximum(lo[..., 0] - p[0], p[0] - hi[..., 0]), 0.0),
                    np.maximum(np.maximum(lo[..., 1] - p[1], p[1] - hi[..., 1]), 0.0))


def _far_dist_lohi(lo: NDArray, hi: NDArray, p: NDArray) -> NDArray:
    """Farthest distance from the point p to each box [lo, hi] (a corner), per coordinate."""
    p = np.asarray(p, float)
    return np.hypot(np.maximum(np.abs(lo[..., 0] - p[0]), np.abs(hi[..., 0] - p[0])),
                    np.maximum(np.abs(lo[..., 1] - p[1]), np.abs(hi[..., 1] - p[1])))


class _Evaluator:
    """Interval evaluation of W for one Setting (compiled kernel), and its point model."""

    def __init__(self, st: Setting):
        self.st = st
        self.cl = closed_loop(st.K, st.params_V.delta)
        self.IF = compiled(self.cl.Fc)
        self.IV = compiled(self.cl.values_c)
        # no estimation error and the law's parameters V's own: ĝ = g at every admissible state, so
        # W = −k‖g‖² + v_max‖s‖ + e_v‖g‖ needs g and s only (and g alone with the human at rest)
        self.exact = st.rho1 == 0 and st.e_x == 0 and st.ne == 0 and \
            np.array_equal(param_vector(st.params_V), param_vector(st.params_law))
        if self.exact:
            rest = st.v_max == 0
            self.IE = compiled(self.cl.exact_rest if rest else self.cl.exact)
            self.IEV = compiled(self.cl.exact_rest_values if rest else self.cl.exact_values)
        self.Y = np.asarray(st.neighbours, float).reshape(st.K, 2)
        self.Yv = self.Y.reshape(-1)  # column-major vec of the 2×K matrix: x0, y0, x1, y1, ...
        self.PV = param_vector(st.params_V)
        self.PL = param_vector(st.params_law)
        self.pm = PointModel(st)

    def _inputs(self, lo: NDArray, hi: NDArray, point_neighbours: bool) -> list[tuple[NDArray, NDArray]]:
        """Interval inputs (one column per box) of the closed-loop Function."""
        st = self.st
        B = lo.shape[0]
        col = lambda a: np.broadcast_to(np.asarray(a, float).reshape(-1, 1), (np.size(a), B))  # noqa: E731
        xh = col(st.human)
        xhat = I.add(I.Interval.of(lo[:, 0:2].T, hi[:, 0:2].T), I.Interval.of(lo[:, 2:4].T, hi[:, 2:4].T))
        xhh = I.add(I.Interval.of(xh), I.Interval.of(lo[:, 4:6].T, hi[:, 4:6].T))
        Yc = col(self.Yv) if st.K else np.zeros((0, B))
        # the true neighbours anywhere in their tubes, also at the centres: the mean-value forms of g
        # and s expand in x_i only, so their centre value must cover every neighbour position
        tau = st.neighbour_tube
        Y = I.add(I.Interval.of(Yc), I.Interval.of(np.full_like(Yc, -tau), np.full_like(Yc, tau)))
        if point_neighbours or not st.K:
            Yh = I.Interval.of(Yc)
        else:
            r = st.ne + st.neighbour_tube
            Yh = I.add(I.Interval.of(Yc), I.Interval.of(np.full_like(Yc, -r), np.full_like(Yc, r)))
        pt = lambda a: (col(a), col(a))  # noqa: E731
        return [(lo[:, 0:2].T, hi[:, 0:2].T), (xh, xh), pt(st.offset), (Y.lo, Y.hi), (xhat.lo, xhat.hi),
                (xhh.lo, xhh.hi), (Yh.lo, Yh.hi), pt(self.PV), pt(self.PL), pt([float(st.follow)])]

    def lower_bounds(self, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
        """Per x-box (rows of lo, hi), lower bounds L (true state) and L̂ (estimates) of the arguments
        of V_i's logarithms (closed_loop.interval_friendly_barrier's clamps, in its order) over every
        admissible state: x_i in the box, the true neighbours in their discs of radius τ, the
        estimates in their discs (‖e_i‖ ≤ ρ₁, ‖e_h‖ ≤ e_x, ‖e_j‖ ≤ ρ₁) — discs, not the squares
        that cover them.  Each is lowered by 10⁻¹⁰ of the magnitudes it is computed from, which
        covers the rounding of these few float operations many times over.  −∞ where the box
        bounds the argument by itself (the true c_i0 and the true human term).  A collision term
        that no admissible state of the box activates (`_inactive`) gets R_s² − d_s² instead: it is 0
        at those states whatever its clamps."""
        st, pv, pl = self.st, self.st.params_V, self.st.params_law
        B, K = len(lo), st.K
        x0, xh, goal = np.asarray(pv.x0, float), np.asarray(st.human, float), st.goal
        tau, ne = st.neighbour_tube, st.ne
        L = np.full((4 + 2 * K, B), -np.inf)
        Lh = np.full((4 + 2 * K, B), -np.inf)
        lo2, hi2 = lo[:, 0:2], hi[:, 0:2]

        def sq_minus(dist, d):  # (max(0, dist))² − d², lowered
            a = np.maximum(dist, 0.0)
            return a * a - d * d - 1e-10 * (1.0 + a * a + d * d)

        far0 = _far_dist_lohi(lo2, hi2, x0)
        Lh[0] = pl.R - (far0 + st.rho1) - 1e-10 * (1.0 + pl.R + far0 + st.rho1)
        rd = float(np.linalg.norm(goal - x0))
        Lh[1] = pl.R - (rd + st.e_x) - 1e-10 * (1.0 + pl.R + rd + st.e_x)
        near_h = _near_dist(lo2, hi2, xh)
        Lh[2] = sq_minus(near_h - st.rho1 - st.e_x, pl.d_s_h)
        Lh[3] = sq_minus(np.full(B, float(np.linalg.norm(st.offset))), pl.d_s_h)
        _inactive(Lh, 2, near_h - st.rho1 - st.e_x, pl)
        for j, y in enumerate(self.Y):
            near = _near_dist(lo2, hi2, y)
            dgy = float(np.linalg.norm(goal - y))
            L[4 + 2 * j] = sq_minus(near - tau, pv.d_s)
            L[5 + 2 * j] = sq_minus(np.full(B, dgy - tau), pv.d_s)
            Lh[4 + 2 * j] = sq_minus(near - st.rho1 - ne - tau, pl.d_s)
            Lh[5 + 2 * j] = sq_minus(np.full(B, dgy - st.e_x - ne - tau), pl.d_s)
            _inactive(L, 4 + 2 * j, near - tau, pv)
            _inactive(Lh, 4 + 2 * j, near - st.rho1 - ne - tau, pl)
        return L, Lh

    def upper_bound(self, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
        """Sound upper bound of W on each box (rows of lo/hi: x(2), e_i(2), e_h(2)) and the flag.

        g, ĝ and s are each enclosed by the intersection of the natural extension and
        the mean-value form v(c) + J(X)·(X − c), which is tight for small boxes."""
        B = lo.shape[0]
        cc = np.clip(0.5 * (lo + hi), lo, hi)
        # one clamped function per box (the same bounds at its centre: the mean-value form is of it)
        L, Lh = self.lower_bounds(lo, hi)
        if self.exact:
            return self._upper_bound_exact(lo, hi, cc, L)
        box_in = self._inputs(lo, hi, point_neighbours=False) + [(L, L), (Lh, Lh)]
        cen_in = self._inputs(cc, cc, point_neighbours=True) + [(L, L), (Lh, Lh)]
        g, Jg, gh, Jgh, s, Js = self.IF(box_in)
        gc, ghc, sc = self.IV(cen_in)
        dx = self._dev(box_in, cen_in, 0)
        dz = self._dev(box_in, cen_in, 4) + self._dev(box_in, cen_in, 5) + self._dev(box_in, cen_in, 6)
        G = [_mean_value(g, Jg, gc, dx, r) for r in range(2)]
        GH = [_mean_value(gh, Jgh, ghc, dz, r) for r in range(2)]
        S = [_mean_value(s, Js, sc, dx, r) for r in range(2)]
        f = I.neg(I.add(I.mul(G[0], GH[0]), I.mul(G[1], GH[1])))
        if self.st.gain != 1.0:  # V̇ = −k g·ĝ + ...: the gain of u = v̂_h − k∇V_i (27)
            f = I.mul(I.Interval.of(np.full(B, float(self.st.gain))), f)
        total = _plus_scaled_norms(f, ((S, self.st.v_max), (G, self.st.e_v)), B)
        return total.hi, total.bad

    def _upper_bound_exact(self, lo: NDArray, hi: NDArray, cc: NDArray, L: NDArray) -> tuple[NDArray, NDArray]:
        """`upper_bound` without estimation errors: W = −k‖g‖² + v_max‖s‖ + e_v‖g‖ (ĝ = g), g and s
        each natural ∩ mean-value in x_i (the neighbours anywhere in their tubes, also at the centre)."""
        st = self.st
        B = lo.shape[0]
        box_in = self._inputs(lo, hi, point_neighbours=False)
        cen_in = self._inputs(cc, cc, point_neighbours=True)
        keep = [0, 1, 2, 3, 7, 9]  # x, x_h, d, Y, P_V, follow
        bi, ci = [box_in[k] for k in keep] + [(L, L)], [cen_in[k] for k in keep] + [(L, L)]
        out, cen = self.IE(bi), self.IEV(ci)
        dx = self._dev(box_in, cen_in, 0)
        G = [_mean_value(out[0], out[1], cen[0], dx, r) for r in range(2)]
        m2g = I.add(I.sq(G[0]), I.sq(G[1]))
        total = I.Interval(-float(st.gain) * m2g.lo, -float(st.gain) * m2g.lo, m2g.bad)
        # −k·min‖g‖² rounded up: k·a ≥ its float product's rounding-down
        total = I.Interval(I._up(total.lo), I._up(total.hi), total.bad)
        terms = [(G, st.e_v)]
        if st.v_max != 0.0:
            terms.append(([_mean_value(out[2], out[3], cen[1], dx, r) for r in range(2)], st.v_max))
        total = _plus_scaled_norms(total, terms, B)
        return total.hi, total.bad

    @staticmethod
    def _dev(box_in: list, cen_in: list, i: int) -> list:
        """X − c for the rows of input i, as Intervals over the boxes."""
        (blo, bhi), (clo, _) = box_in[i], cen_in[i]
        return [I.sub(I.Interval.of(blo[r], bhi[r]), I.Interval.of(clo[r])) for r in range(blo.shape[0])]

    def point_values(self, x: NDArray, ei: NDArray, eh: NDArray, eY: Optional[NDArray] = None):
        """Plain evaluation at points (rows): W, the worst v_h and ε_v (x̂_j = x_j + e_Y, default exact)."""
        eY = np.zeros((len(x), 2 * self.st.K)) if eY is None else eY
        return self.pm.worst_velocities(np.hstack([x, ei, eh, eY]))


def nothing_to_refute(st: Setting) -> bool:
    """The human at rest, no estimation error and no velocity error, the law's parameters V's own:
    W = −k‖g‖² ≤ 0 at every state, 0 exactly where ∇V_i = 0.  No counterexample search can find a point
    with W > 0, and the points with W = 0 are V_i's critical points, which the critical-point search finds
    and certifies in the cells the region leaves (certify's `critical_points`): the region skips the search
    (its boxes end proved, undecided or edge, never refuted; no preset's region of Theorem 1 at rest ever
    had a counterexample)."""
    return st.rho1 == 0 and st.e_x == 0 and st.ne == 0 and st.v_max == 0 and st.e_v == 0 and \
        np.array_equal(param_vector(st.params_V), param_vector(st.params_law))


def _inactive(L: NDArray, row: int, near: NDArray, p: BarrierParams) -> None:
    """Where every admissible state keeps x_i at least R_s from the obstacle (``near``: a lower bound
    of that distance), the collision term (11)–(12) is exactly 0 (σ = 0) whatever its logarithms'
    arguments: its clamps (rows row, row + 1) may be any positive number there, and R_s² − d_s² keeps
    the branch that no admissible state takes bounded in the enclosure (the squares that cover the
    error discs reach inside R_s at their corners, where the goal term's c_d can reach 0: the
    goal estimate within d_s_robust of a neighbour's estimate made ĝ's enclosure unbounded)."""
    far = near >= p.R_s * (1.0 + 1e-12) + 1e-12
    val = p.R_s ** 2 - p.d_s ** 2 if row > 2 else p.R_s ** 2 - p.d_s_h ** 2
    for r in (row, row + 1):
        L[r] = np.where(far, np.maximum(L[r], val), L[r])


def _mean_value(v: I.Interval, J: I.Interval, vc: I.Interval, dev: list, r: int) -> I.Interval:
    """Row r of v enclosed by natural ∩ mean-value form v(c) + J(X)(X − c); vc: v at the centres."""
    nat = I.Interval(v.lo[r], v.hi[r], v.bad[r])
    mv = I.Interval(vc.lo[r], vc.hi[r], vc.bad[r])
    for c, d in enumerate(dev):
        k = r + 2 * c  # column-major element of the 2×m Jacobian
        mv = I.add(mv, I.mul(I.Interval(J.lo[k], J.hi[k], J.bad[k]), d))
    return I.Interval(np.maximum(nat.lo, mv.lo), np.minimum(nat.hi, mv.hi), nat.bad | mv.bad)


def confirm_counterexample(st: Setting, x, e_i, e_h, v_h, eps_v, e_Y=None) -> float:
    """V̇_i by central difference of safety.barriers' V_i along the closed-loop velocity
    (`refute.confirm` for one point)."""
    e_Y = np.zeros(2 * st.K) if e_Y is None else np.asarray(e_Y, float).reshape(-1)
    z = np.concatenate([np.asarray(x, float), np.asarray(e_i, float), np.asarray(e_h, float), e_Y])[None]
    return float(confirm(st, z, np.asarray(v_h, float)[None], np.asarray(eps_v, float)[None])[0])


class BoxDistances:
    """The nearest and farthest distances of boxes (rows lo, hi) from points, each computed once: the
    worst case's regions test the same boxes against the same edges at every margin."""

    def __init__(self, lo: NDArray, hi: NDArray):
        self.lo, self.hi = lo, hi
        self._near: dict = {}
        self._far: dict = {}

    def near(self, p) -> NDArray:
        k = tuple(np.asarray(p, float).tolist())
        if k not in self._near:
            self._near[k] = _near_dist(self.lo, self.hi, np.asarray(p, float))
        return self._near[k]

    def far(self, p) -> NDArray:
        k = tuple(np.asarray(p, float).tolist())
        if k not in self._far:
            self._far[k] = _far_dist_lohi(self.lo, self.hi, np.asarray(p, float))
        return self._far[k]


def _dists(lo: NDArray, hi: NDArray, d: Optional[BoxDistances]) -> BoxDistances:
    return BoxDistances(lo, hi) if d is None else d


def _annulus_meets(lo: NDArray, hi: NDArray, p: NDArray, a: float, b: float, closed_outer: bool,
                   d: Optional[BoxDistances] = None) -> NDArray:
    """Boxes meeting {a < ‖x − p‖ ≤ b} (closed_outer) or {a ≤ ‖x − p‖ < b} (otherwise); d: the boxes'
    distances (`BoxDistances` of lo, hi) when the caller has them."""
    if not a < b:
        return np.zeros(len(lo), bool)
    d = _dists(lo, hi, d)
    near, far = d.near(p), d.far(p)
    return ((far > a) & (near <= b)) if closed_outer else ((far >= a) & (near < b))


def on_domain_edge(st: Setting, lo: NDArray, hi: NDArray) -> NDArray:
    """x-boxes (rows lo, hi) that meet the edge of V_i's domain: the circle ‖x − x0‖ = R, or a
    safety circle (d_s around the human or a neighbour, within R_s)."""
    p = st.params_V
    x0 = np.asarray(p.x0, float)
    out = (_near_dist(lo, hi, x0) < p.R) & (_far_dist_lohi(lo, hi, x0) >= p.R)
    out |= (_near_dist(lo, hi, np.asarray(st.human, float)) <= p.d_s_h) & \
        (_far_dist_lohi(lo, hi, np.asarray(st.human, float)) > p.d_s_h)
    tau = st.neighbour_tube  # a neighbour anywhere within τ: its safety circle sweeps d_s ± τ
    for y in np.asarray(st.neighbours, float).reshape(st.K, 2):
        out |= (_near_dist(lo, hi, y) <= p.d_s + tau) & (_far_dist_lohi(lo, hi, y) > p.d_s - tau)
    return out


def law_undefined(st: Setting, lo: NDArray, hi: NDArray, d: Optional[BoxDistances] = None) -> NDArray:
    """x-boxes (rows lo, hi) holding an x in V_i's domain at which the law is undefined for some
    admissible error: ‖x̂_i − x0‖ ≥ R_law, or an active barrier (distance < R_s) at or within its
    d_s (the human's and each neighbour's, of x̂_i and of the goal x̂_id = x̂_h + d_i) — see
    safety.barriers' domain.  Exact for the disc errors: ‖x̂_i − x0‖ ranges up to ‖x_i − x0‖ + ρ₁,
    ‖x̂_i − x̂_h‖ down to ‖x_i − x_h‖ − ρ₁ − e_x, ‖x̂_i − x̂_j‖ down to ‖x_i − y_j‖ − ρ₁ − ρ₁ − τ
    (y_j the listed neighbour position, τ its tube).  d: the boxes' distances (`BoxDistances`), if known."""
    pv, pl = st.params_V, st.params_law
    x0, xh, goal = np.asarray(pv.x0, float), np.asarray(st.human, float), st.goal
    if np.linalg.norm(goal - x0) + st.e_x >= pl.R:  # the goal estimate can leave the law's disc
        return np.ones(len(lo), bool)
    d = _dists(lo, hi, d)
    out = _annulus_meets(lo, hi, x0, pl.R - st.rho1, pv.R, closed_outer=False, d=d)
    reach_h = st.rho1 + st.e_x
    if np.linalg.norm(np.asarray(st.offset)) <= pl.d_s_h:  # the goal term (10) itself undefined when active
        out |= d.near(xh) < pl.R_s + reach_h
    elif pl.d_s_h < pl.R_s:
        out |= _annulus_meets(lo, hi, xh, pv.d_s_h, pl.d_s_h + reach_h, closed_outer=True, d=d)
    reach_j = st.rho1 + st.ne + st.neighbour_tube
    for y in np.asarray(st.neighbours, float).reshape(st.K, 2):
        if np.linalg.norm(goal - y) - st.e_x - st.ne - st.neighbour_tube <= pl.d_s:  # x̂_id within d_s of x̂_j
            out |= d.near(y) < pl.R_s + reach_j
        elif pl.d_s < pl.R_s:
            out |= _annulus_meets(lo, hi, y, pv.d_s, pl.d_s + reach_j, closed_outer=True, d=d)
    return out


def _initial_boxes(st: Setting, res: Resolution) -> tuple[NDArray, NDArray]:
    R, x0 = st.params_V.R, np.asarray(st.params_V.x0)
    h = res.initial
    n = int(np.ceil(R / h))
    ticks = np.arange(-n, n) * h
    gx, gy = np.meshgrid(x0[0] + ticks, x0[1] + ticks, indexing="ij")
    lo2 = np.stack([gx.ravel(), gy.ravel()], 1)
    hi2 = lo2 + h
    keep = (_near_dist(lo2, hi2, x0) < R) & (_far_dist_lohi(lo2, hi2, st.goal) > res.inner)
    lo2, hi2 = lo2[keep], hi2[keep]
    B = len(lo2)
    e = np.array([st.rho1, st.rho1, st.e_x, st.e_x])
    lo = np.hstack([lo2, np.broadcast_to(-e, (B, 4))])
    hi = np.hstack([hi2, np.broadcast_to(e, (B, 4))])
    return lo, hi


def _outside(st: Setting, lo: NDArray, hi: NDArray) -> NDArray:
    """Boxes whose every x lies outside V_i's domain (beyond R, or within a safety disc)."""
    p = st.params_V
    out = _near_dist(lo[:, 0:2], hi[:, 0:2], np.asarray(p.x0)) >= p.R
    out |= _far_dist_lohi(lo[:, 0:2], hi[:, 0:2], np.asarray(st.human, float)) <= p.d_s_h
    for y in np.asarray(st.neighbours, float).reshape(st.K, 2):  # within d_s of every neighbour in its tube
        out |= _far_dist_lohi(lo[:, 0:2], hi[:, 0:2], y) <= p.d_s - st.neighbour_tube
    return out


def _split(lo: NDArray, hi: NDArray, st: Setting, res: Resolution, parents: bool = False):
    """Bisect each box in its widest group (relative to that group's limit); returns the
    children and a mask of the boxes that could not be split any more (and with ``parents``
    each child's parent, an index into the boxes that were split: ``lo[~final]``)."""
    w = hi - lo
    mins = np.array([res.cell, res.error_side(st.rho1), res.error_side(st.e_x)])
    ratio = np.stack([w[:, 2 * k:2 * k + 2].max(1) / mins[k] for k in range(3)], 1)
    ratio[:, 1] = np.where(st.rho1 > 0, ratio[:, 1], 0.0)
    ratio[:, 2] = np.where(st.e_x > 0, ratio[:, 2], 0.0)
    grp = ratio.argmax(1)
    final = ratio.max(1) <= 1.0
    kids_lo, kids_hi = [], []
    for q in range(4):
        a, b = lo[~final].copy(), hi[~final].copy()
        gi = grp[~final]
        for axis in range(2):
            col = 2 * gi + axis
            r = np.arange(len(a))
            mid = 0.5 * (a[r, col] + b[r, col])
            if (q >> axis) & 1:
                a[r, col] = mid
            else:
                b[r, col] = mid
        kids_lo.append(a)
        kids_hi.append(b)
    clo, chi = np.vstack(kids_lo), np.vstack(kids_hi)
    # drop error sub-boxes that miss their disc: the others still cover it
    keep = np.ones(len(clo), bool)
    for k, radius in ((1, st.rho1), (2, st.e_x)):
        keep &= _near_dist(clo[:, 2 * k:2 * k + 2], chi[:, 2 * k:2 * k + 2], np.zeros(2)) <= radius
    if parents:
        return clo[keep], chi[keep], final, np.tile(np.arange(int((~final).sum())), 4)[keep]
    return clo[keep], chi[keep], final


def _centres(lo: NDArray, hi: NDArray, st: Setting) -> NDArray:
    """Box centres as points z = (x_i, e_i, e_h, e_Y = 0), errors pulled radially into their discs."""
    p = 0.5 * (lo + hi)
    for k, radius in ((1, st.rho1), (2, st.e_x)):
        e = p[:, 2 * k:2 * k + 2]
        r = np.linalg.norm(e, axis=1)
        p[:, 2 * k:2 * k + 2] = e * np.where(r > radius, radius / np.maximum(r, 1e-300), 1.0)[:, None]
    return np.hstack([p, np.zeros((len(p), 2 * st.K))])


def _split_x(lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
    """Quarter each box in x (its error boxes unchanged)."""
    kids_lo, kids_hi = [], []
    mid = 0.5 * (lo[:, 0:2] + hi[:, 0:2])
    for q in range(4):
        a, b = lo.copy(), hi.copy()
        for axis in range(2):
            if (q >> axis) & 1:
                a[:, axis] = mid[:, axis]
            else:
                b[:, axis] = mid[:, axis]
        kids_lo.append(a)
        kids_hi.append(b)
    return np.vstack(kids_lo), np.vstack(kids_hi)


def verify_decrease(st: Setting, res: Resolution = Resolution(), rng: Optional[np.random.Generator] = None,
                    progress: Optional[Callable[[int], None]] = None, max_counterexamples: int = 200,
                    prune: bool = False) -> DecreaseResult:
    """Branch-and-bound over x_i (and error boxes) for V̇_i < 0; see the module doc.

    prune: boxes within the farthest counterexample's distance from the goal are not refined
    (they end undecided): ρ_certified is the same, the annuli and areas inside are not sought
    (for a claim refuted far from the goal, where only the refutation matters)."""
    rng = np.random.default_rng(0) if rng is None else rng
    ev = _Evaluator(st)
    searchless = nothing_to_refute(st)
    lo, hi = _initial_boxes(st, res)
    out = _outside(st, lo, hi)
    lo, hi = lo[~out], hi[~out]
    leaves_b: list[NDArray] = []
    leaves_s: list[NDArray] = []
    cex: list[Counterexample] = []
    n_eval = 0
    exhausted = False
    budget = res.max_boxes
    while len(lo):
        if n_eval >= budget and res.auto and budget < res.max_boxes_ceiling and \
                len(lo) <= min(2 * budget, res.max_boxes_ceiling) - n_eval:
            budget = min(2 * budget, res.max_boxes_ceiling)  # Resolution's doc: the queue fits, double
        if n_eval >= budget:
            exhausted = True
            und = law_undefined(st, lo[:, 0:2], hi[:, 0:2])
            _leaf(leaves_b, leaves_s, lo, hi, np.where(und, 3, 2))
            break
        blo, bhi = lo[: res.batch], hi[: res.batch]
        lo, hi = lo[res.batch:], hi[res.batch:]
        # where the law may be undefined nothing can be proved: refine those boxes in x only,
        # without evaluating them, down to the cell size (they count against ρ)
        und = law_undefined(st, blo[:, 0:2], bhi[:, 0:2])
        ulo, uhi = blo[und], bhi[und]
        blo, bhi = blo[~und], bhi[~und]
        wide = (uhi[:, 0:2] - ulo[:, 0:2]).max(axis=1, initial=0.0) > res.cell if len(ulo) else np.zeros(0, bool)
        _leaf(leaves_b, leaves_s, ulo[~wide], uhi[~wide], 3)
        queued = [_split_x(ulo[wide], uhi[wide])] if wide.any() else []
        if len(blo):
            n_eval += len(blo)  # every box of the batch counts against the budget, refuted or bounded
            # the box centres first: a confirmed counterexample ends the box at any size, and no sound bound
            # over a box that holds a point with W ≥ 0 is < 0, so those boxes skip the interval program (on
            # paper-sim every Theorem 4 box ends here: a fifth of the closed loop's interval evaluations)
            ref = np.zeros(len(blo), bool) if searchless else \
                _refute(ev, st, _centres(blo, bhi, st), np.arange(len(blo)), len(blo), cex, max_counterexamples)
            _leaf(leaves_b, leaves_s, blo[ref], bhi[ref], 1)
            blo, bhi = blo[~ref], bhi[~ref]
            U, _ = ev.upper_bound(blo, bhi) if len(blo) else (np.zeros(0), None)
            proved = U < 0
            _leaf(leaves_b, leaves_s, blo[proved], bhi[proved], 0)
            blo, bhi = blo[~proved], bhi[~proved]
            if prune and cex:
                r_ref = max(c.dist_to_goal for c in cex)
                inside = _far_dist(np.hstack([blo[:, 0:2], bhi[:, 0:2]]), st.goal) <= r_ref
                _leaf(leaves_b, leaves_s, blo[inside], bhi[inside], _open_status(st, blo[inside], bhi[inside]))
                blo, bhi = blo[~inside], bhi[~inside]
            clo, chi, final = _split(blo, bhi, st, res)
            if final.any():
                _final_leaves(ev, st, blo[final], bhi[final], rng, cex, max_counterexamples, leaves_b, leaves_s)
            queued.append((clo, chi))
        for clo, chi in queued:
            if len(clo):
                o = _outside(st, clo, chi)
                lo, hi = np.vstack([clo[~o], lo]), np.vstack([chi[~o], hi])
        if progress is not None:
            progress(n_eval)
    boxes = np.vstack(leaves_b) if leaves_b else np.zeros((0, 4))
    status = np.concatenate(leaves_s) if leaves_s else np.zeros(0, np.int64)
    boxes, status = _merge(boxes, status.astype(np.int64))
    return DecreaseResult(st, res, boxes, status, cex, n_eval, exhausted, budget)


def _final_leaves(ev: _Evaluator, st: Setting, flo: NDArray, fhi: NDArray, rng: np.random.Generator, cex: list,
                  max_cex: int, leaves_b: list, leaves_s: list) -> None:
    """Leaves at the resolution limit: the worst-case search (`refute.ascend`) once per distinct
    x-box, over the box and every admissible error; refuted where a confirmed point is found."""
    xb, inv = np.unique(np.hstack([flo[:, 0:2], fhi[:, 0:2]]), axis=0, return_inverse=True)
    inv = inv.ravel()
    if nothing_to_refute(st):  # W = −k‖∇V_i‖² ≤ 0: nothing to find
        ascent_draws(ev.pm, len(xb), rng)
        _leaf(leaves_b, leaves_s, flo, fhi, _open_status(st, flo, fhi))
        return
    z, W = ascend(ev.pm, xb[:, 0:2], xb[:, 2:4], rng)
    cand = np.flatnonzero(W >= 0)
    ref_x = np.zeros(len(xb), bool)
    ref_x[cand] = _refute(ev, st, z[cand], np.arange(len(cand)), len(cand), cex, max_cex)
    ref = ref_x[inv]
    _leaf(leaves_b, leaves_s, flo[ref], fhi[ref], 1)
    _leaf(leaves_b, leaves_s, flo[~ref], fhi[~ref], _open_status(st, flo[~ref], fhi[~ref]))


def _open_status(st: Setting, lo: NDArray, hi: NDArray) -> NDArray:
    """Status of boxes left neither proved nor refuted: edge (4) where they meet V_i's domain edge,
    else undecided (2)."""
    return np.where(on_domain_edge(st, lo[:, 0:2], hi[:, 0:2]), 4, 2)


def dense_cross_check(result: DecreaseResult, n: int = 4000, rng: Optional[np.random.Generator] = None) -> dict:
    """Sample n points uniformly over the verified cells (x_i) and the error discs, evaluate the
    worst-case V̇_i there plainly (no intervals), and compare with the certificate: a sampled
    V̇_i ≥ 0 inside a proved cell would mean the enclosure is unsound (it must never happen);
    sampled V̇_i ≥ 0 beyond the certified ρ, or far beyond the farthest counterexample,
    would show where sampling and branch and bound disagree."""
    rng = np.random.default_rng(1) if rng is None else rng
    st, boxes, status = result.setting, result.boxes, result.status
    if not len(boxes):
        return {"samples": 0}
    area = np.prod(boxes[:, 2:4] - boxes[:, 0:2], axis=1)
    pick = rng.choice(len(boxes), size=n, p=area / area.sum())
    x = boxes[pick, 0:2] + rng.random((n, 2)) * (boxes[pick, 2:4] - boxes[pick, 0:2])

    def disc(radius: float) -> NDArray:
        r, a = radius * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
        return np.column_stack([r * np.cos(a), r * np.sin(a)])

    eY = np.hstack([disc(st.ne) for _ in range(st.K)]) if st.K else np.zeros((n, 0))
    W, _, _ = _Evaluator(st).point_values(x, disc(st.rho1), disc(st.e_x), eY)
    nonneg = np.isfinite(W) & (W >= 0)
    dist = np.linalg.norm(x - st.goal, axis=1)
    in_proved = status[pick] == STATUSES.index("proved")
    return {"samples": int(n), "nonneg": int(nonneg.sum()), "nonneg_in_proved_cells": int((nonneg & in_proved).sum()),
            "farthest_nonneg": float(dist[nonneg].max()) if nonneg.any() else 0.0,
            "closest_nonneg": float(dist[nonneg].min()) if nonneg.any() else None,
            "nonneg_beyond_certified_rho": int((nonneg & (dist > result.rho_certified)).sum())}


def _leaf(bs: list, ss: list, lo: NDArray, hi: NDArray, status) -> None:
    if len(lo):
        bs.append(np.hstack([lo[:, 0:2], hi[:, 0:2]]))
        ss.append(np.broadcast_to(np.asarray(status), (len(lo),)).astype(np.int64))


def _unique_rows(b: NDArray) -> tuple[NDArray, NDArray]:
    """np.unique(b, axis=0, return_inverse=True) (inverse flattened) for float rows without NaN: the distinct
    rows in lexicographic order and each row's index among them, by a stable lexsort of the columns
    instead of a sort of the rows as records.  With a signed zero in b (equal to 0.0, not the same bits:
    which of equal rows np.unique keeps is its own), np.unique itself."""
    if not len(b) or np.isnan(b).any() or (np.signbit(b) & (b == 0)).any():
        keys, inv = np.unique(b, axis=0, return_inverse=True)
        return keys, inv.ravel()
    order = np.lexsort(b.T[::-1])
    s = b[order]
    new = np.ones(len(s), bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    inv = np.empty(len(b), np.int64)
    inv[order] = np.cumsum(new) - 1
    return s[new], inv


def _merge(boxes: NDArray, status: NDArray) -> tuple[NDArray, NDArray]:
    """One row per distinct x-box (error sub-boxes merged): refuted > undefined > undecided > edge > proved."""
    if not len(boxes):
        return boxes, status
    rank_of = np.array([0, 4, 2, 3, 1])  # status -> rank
    keys, inv = _unique_rows(boxes)
    best = np.zeros(len(keys), np.int64)
    np.maximum.at(best, inv, rank_of[status])
    return keys, np.argsort(rank_of)[best]


def _refute(ev: _Evaluator, st: Setting, pts: NDArray, owner: NDArray, n_boxes: int, cex: list,
            max_cex: int) -> NDArray:
    """Boxes (by owner index) holding a point z (rows: x_i, e_i, e_h, e_Y) with W ≥ 0 confirmed by
    `refute.confirm`; one candidate per box (its largest W), all confirmed in one batch."""
    found = np.zeros(n_boxes, bool)
    if not len(pts):
        return found
    W, vh, epsv = ev.pm.worst_velocities(pts)
    cand = np.flatnonzero(np.isfinite(W) & (W >= 0))
    if not len(cand):
        return found
    order = cand[np.argsort(-W[cand])]
    _, first = np.unique(owner[order], return_index=True)
    pick = order[first]
    fd = confirm(st, pts[pick], vh[pick], epsv[pick])
    ok = np.isfinite(fd) & (fd >= -1e-9 * np.maximum(1.0, np.abs(W[pick])))
    sel, fsel = pick[ok], fd[ok]
    found[owner[sel]] = True
    # the first of them while the list has room, each row's numbers as lists (one tolist per array)
    m = max(0, min(len(sel), max_cex - len(cex)))
    t = sel[:m]
    eY = pts[t, 6:].reshape(m, (pts.shape[1] - 6) // 2, 2)
    rows = zip(t.tolist(), fsel[:m].tolist(), pts[t, 0:2].tolist(), pts[t, 2:4].tolist(), pts[t, 4:6].tolist(),
               vh[t].tolist(), epsv[t].tolist(), eY.tolist(), W[t].tolist())
    for k, f, x, ei, eh, v, ev_, eY, w in rows:
        cex.append(Counterexample(x=x, dist_to_goal=float(np.linalg.norm(pts[k, 0:2] - st.goal)), e_i=ei, e_h=eh,
                                  v_h=v, eps_v=ev_, W=w, Vdot_fd=f, e_Y=eY))
    return found


def _plus_scaled_norms(total, terms, B: int):
    """total + Σ scale·‖vec‖ over the terms (vec a pair of component intervals), each norm
    bounded above by √(sup ‖vec‖²): the v_max‖s‖ and e_v‖g‖ terms of the worst-case W."""
    for vec, scale in terms:
        if scale == 0.0:
            continue
        m2 = I.add(I.sq(vec[0]), I.sq(vec[1]))
        norm = I.sqrt(I.Interval(m2.hi, m2.hi, m2.bad))
        total = I.add(total, I.mul(I.Interval.of(np.full(B, scale)), norm))
    return total
