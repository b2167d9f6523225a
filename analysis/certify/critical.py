"""Certified critical points of V_i and equilibria of the law: where a formation can get stuck.

For robot i with the human at rest and the other robots at their goals, the zeros of the
field g(x) = ∇_{x_i}V_i are the robot's equilibria under u_i = v_h − k∇V_i (15) (v_h = 0),
and, with the law's parameters (R_robust, d_s_robust) at zero estimation error, under the
robust law (27).  Away from the goal ∇V_i·u_i = −k‖∇V_i‖² vanishes exactly there, so no
decrease certificate can cover such a point: the decrease verifier leaves it undecided or
refuted, and this module says what it is.

Search.  An exhaustive branch and bound over the workspace does not terminate here: V_i
has rings of nearly critical points (the crest of the human's term between R_z and R_s,
where V_i varies along the ring only through the δ-norm's tiny V_i0³ share, Hessian
eigenvalues ~10⁻⁸), which no cell of a useful size can exclude.  So zeros are found by
Newton's method on g, started from the centre of every cell the decrease verifier left
unproved (a proved cell has ∇V_i ≠ 0: V̇_i < 0 there at v_h = 0 and zero error) and from a
grid over the workspace, and each converged point x̃ is *certified* by ε-inflation: on
boxes X = x̃ ± r (r = 10⁻¹¹ … 10⁻⁴ m), with interval enclosures (the compiled kernel of
`compiled`) of g at the centre c and of the Hessian H = ∂g/∂x over X,

    K(X) = c − Y g(c) + (I − Y H(X))(X − c),  Y ≈ mid(H(X))⁻¹;

K(X) ⊂ int X proves that X holds exactly one zero (Krawczyk's theorem; g is C¹ wherever
V_i is, and the enclosure of H covers both one-sided derivatives where the bump's second
derivative jumps, so the mean-value inclusion it rests on holds).  Converged points that
no box certifies (a nearly singular Hessian) are listed as uncertified candidates with
their floating-point eigenvalues.  Points within ``goal_radius`` of the goal are the goal
(V_i = 0, a degenerate minimum: V_i0 is quartic there) and are not listed.

The type of a certified zero comes from H over its final enclosure: det H > 0 and
tr H > 0 → minimum (a stable equilibrium: the robot stops there, a deadlock unless it is
the goal), det H > 0 and tr H < 0 → maximum, det H < 0 → saddle; otherwise undetermined.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from safety.barriers import param_vector
from safety.params import BarrierParams

from . import intervals as I
from .closed_loop import closed_loop
from .compiled import compiled, compiled_float

TYPES = ("minimum", "saddle", "maximum", "undetermined")


@dataclass
class CriticalPoint:
    """A certified unique zero of ∇_{x_i}V_i in ``enclosure`` (x_lo, y_lo, x_hi, y_hi).

    field: "V" (V_i with the nominal R, d_s: the Lyapunov function, and law (15)) or "law"
    (V_i with the law's R_robust, d_s_robust: the equilibria of (27) at zero error);
    det, trace: interval bounds of the Hessian's determinant and trace over the enclosure."""

    robot: int
    field: str
    human: list[float]
    enclosure: list[float]
    centre: list[float]
    distance_to_goal: float
    distance_to_human: float
    type: str
    det: list[float]
    trace: list[float]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class CriticalSearch:
    """What the search found: certified zeros, uncertified candidates (dicts), Newton starts, and
    the exhaustive pass (`exhaust`) over the cells where no zero was excluded beforehand."""

    points: list[CriticalPoint] = field(default_factory=list)
    candidates: list[dict] = field(default_factory=list)
    evaluated: int = 0
    exhaustion: Optional["Exhaustion"] = None

    def summary(self) -> dict:
        out = {"starts": self.evaluated, "certified": len(self.points), "uncertified": len(self.candidates),
               "method": "Levenberg–Marquardt from the starts, each zero certified by Krawczyk"}
        if self.exhaustion is None:
            # Newton from starts is not exhaustive: a zero whose basin holds no start is missed
            return {**out, "complete": False,
                    "note": "not an exhaustive search: zeros whose basin holds no start may be missing"}
        return {**out, **self.exhaustion.summary()}


@dataclass
class Exhaustion:
    """The exhaustive pass over a set of cells: every box either holds no zero of g (interval
    test or Krawczyk), holds exactly one (Krawczyk: certified), or is left unresolved at the
    smallest side (or when the box budget ran out).  ``goal``/``goal_radius``: unresolved boxes
    within that ball hold the goal's own zero (degenerate: V_i is quartic there, no Krawczyk test
    passes) and are reported apart."""

    unique: list[tuple[NDArray, NDArray]]
    unresolved: NDArray  # (n, 4) x_lo, y_lo, x_hi, y_hi
    evaluated: int
    budget_exhausted: bool
    goal: NDArray
    human: NDArray
    goal_radius: float
    searched_area: float
    on_edge: NDArray  # per unresolved box: it meets the edge of V_i's domain

    def _where(self, b: NDArray) -> Optional[dict]:
        if not len(b):
            return None
        nh, fh = _box_dist(b[:, 0:2], b[:, 2:4], self.human)
        ng, fg = _box_dist(b[:, 0:2], b[:, 2:4], self.goal)
        return {"boxes": int(len(b)), "area": float(np.prod(b[:, 2:4] - b[:, 0:2], axis=1).sum()),
                "distance_to_human": [float(nh.min()), float(fh.max())],
                "distance_to_goal": [float(ng.min()), float(fg.max())]}

    def summary(self) -> dict:
        b = self.unresolved
        at_goal = _box_dist(b[:, 0:2], b[:, 2:4], self.goal)[1] <= self.goal_radius
        rest, edge = b[~at_goal & ~self.on_edge], b[~at_goal & self.on_edge]
        area = float(np.prod(b[~at_goal, 2:4] - b[~at_goal, 0:2], axis=1).sum())
        return {"complete": not (len(rest) or len(edge)), "exhaustive_area": self.searched_area,
                "unresolved_area": area, "unresolved_where": self._where(rest),
                "unresolved_edge_band": self._where(edge), "boxes_evaluated": self.evaluated,
                "budget_exhausted": self.budget_exhausted,
                "goal_ball": f"unresolved boxes within {self.goal_radius:g} m of the goal hold its own degenerate zero",
                "note": "every box of the searched cells holds no zero, exactly one certified zero, or is "
                        "unresolved (listed); the rest of the domain was excluded by the decrease region's "
                        "proved cells (V̇ < 0 there implies ∇V ≠ 0)"}


def exhaust(fld: "_Field", lo: NDArray, hi: NDArray, min_side: float, budget: int,
            goal_radius: float = 0.25, edge_side: float = 0.25) -> Exhaustion:
    """Branch and bound over the boxes (rows lo, hi): `_krawczyk` excludes a box (no zero) or proves
    exactly one zero in it; other boxes are quartered down to ``min_side``, then left unresolved.
    Boxes that meet the edge of V_i's domain, where no enclosure of ∇V_i stays bounded, stop at
    ``edge_side`` (reported apart as the edge band): splitting them further cannot resolve them."""
    area = float(np.prod(hi - lo, axis=1).sum()) if len(lo) else 0.0
    unique: list[tuple[NDArray, NDArray]] = []
    left: list[NDArray] = []
    n, exhausted = 0, False
    keep = ~fld.outside(lo, hi)
    lo, hi = lo[keep], hi[keep]
    while len(lo):
        if n >= budget:
            exhausted = True
            left.append(np.hstack([lo, hi]))
            break
        blo, bhi, lo, hi = lo[:4096], hi[:4096], lo[4096:], hi[4096:]
        n += len(blo)
        none, one, klo, khi, _ = _krawczyk(fld, blo, bhi)
        unique += [(klo[k], khi[k]) for k in np.flatnonzero(one & ~none)]
        open_ = ~none & ~one
        side = (bhi - blo).max(axis=1)
        small = (side <= min_side) | ((side <= edge_side) & fld.on_edge(blo, bhi))
        left.append(np.hstack([blo[open_ & small], bhi[open_ & small]]))
        slo, shi = blo[open_ & ~small], bhi[open_ & ~small]
        if len(slo):
            mid = 0.5 * (slo + shi)
            kids = [(np.where(m, mid, slo), np.where(m, shi, mid))
                    for m in (np.array([a, b], bool) for a in (0, 1) for b in (0, 1))]
            clo, chi = np.vstack([k[0] for k in kids]), np.vstack([k[1] for k in kids])
            o = fld.outside(clo, chi)
            lo, hi = np.vstack([clo[~o], lo]), np.vstack([chi[~o], hi])
    unresolved = np.vstack(left) if left else np.zeros((0, 4))
    edge = fld.on_edge(unresolved[:, 0:2], unresolved[:, 2:4])
    return Exhaustion(unique, unresolved, n, exhausted, fld.goal, fld.human, goal_radius, area, edge)


def _box_dist(lo: NDArray, hi: NDArray, p: NDArray) -> tuple[NDArray, NDArray]:
    """Nearest and farthest distance from p to each box."""
    near = np.hypot(*np.maximum(np.maximum(lo - p, p - hi), 0.0).T)
    far = np.hypot(*np.maximum(np.abs(lo - p), np.abs(hi - p)).T)
    return near, far


class _Field:
    """Interval g and H of V_i for one robot: human at rest at x_h, neighbours fixed at Y."""

    def __init__(self, params: BarrierParams, offset, human, neighbours):
        Y = np.asarray(neighbours, float).reshape(-1, 2)
        self.K = len(Y)
        self.f = compiled(closed_loop(self.K, params.delta).hessian)  # .f: the CasADi Function
        self.params, self.Y = params, Y
        self.fixed = [np.asarray(human, float), np.asarray(offset, float), Y.reshape(-1), param_vector(params)]
        self.human = np.asarray(human, float)
        self.goal = self.human + np.asarray(offset, float)

    def __call__(self, lo: NDArray, hi: NDArray) -> tuple[I.Interval, I.Interval]:
        """g (2, n) and H (4, n, column-major) enclosed over the boxes (rows of lo, hi)."""
        ins = [(lo.T, hi.T)] + [(v.reshape(-1, 1), v.reshape(-1, 1)) for v in self.fixed]
        g, H = self.f(ins)
        return g, H

    def outside(self, lo: NDArray, hi: NDArray) -> NDArray:
        p = self.params
        out = _box_dist(lo, hi, np.asarray(p.x0, float))[0] >= p.R
        for y, d in [(self.human, p.d_s_h)] + [(y, p.d_s) for y in self.Y]:
            out |= _box_dist(lo, hi, y)[1] <= d
        return out

    def on_edge(self, lo: NDArray, hi: NDArray) -> NDArray:
        """Boxes that meet the edge of V_i's domain (the circle R or a safety circle)."""
        p = self.params
        near, far = _box_dist(lo, hi, np.asarray(p.x0, float))
        out = (near < p.R) & (far >= p.R)
        for y, d in [(self.human, p.d_s_h)] + [(y, p.d_s) for y in self.Y]:
            near, far = _box_dist(lo, hi, y)
            out |= (near <= d) & (far > d)
        return out


def _row(iv: I.Interval, r: int) -> I.Interval:
    return I.Interval(iv.lo[r], iv.hi[r], iv.bad[r])


def _krawczyk(fld: _Field, lo: NDArray, hi: NDArray):
    """Per box: (no zero, unique zero, K(X) ∩ X as lo/hi, H over X).  n boxes at once."""
    n = len(lo)
    g, H = fld(lo, hi)
    c = 0.5 * (lo + hi)
    gc, _ = fld(c, c)
    bad = g.bad.any(0) | H.bad.any(0) | gc.bad.any(0)
    excluded = ~bad & (((g.lo[0] > 0) | (g.hi[0] < 0)) | ((g.lo[1] > 0) | (g.hi[1] < 0)))
    # Y ≈ mid(H)⁻¹ (any Y is sound; a good one makes K small)
    with np.errstate(invalid="ignore"):  # an unbounded entry (both ends infinite) gives no midpoint
        Hm = np.where(np.isfinite(H.lo) & np.isfinite(H.hi), 0.5 * (H.lo + H.hi), 0.0)
    det = Hm[0] * Hm[3] - Hm[2] * Hm[1]
    ok = ~bad & (np.abs(det) > 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        Yi = np.stack([Hm[3], -Hm[1], -Hm[2], Hm[0]]) / np.where(ok, det, 1.0)  # column-major inverse
    P = lambda a: I.Interval.of(np.where(np.isfinite(a), a, 0.0))  # noqa: E731 - a point interval
    dev = [I.sub(I.Interval.of(lo[:, r], hi[:, r]), I.Interval.of(c[:, r])) for r in range(2)]
    Hr = [[_row(H, r + 2 * q) for q in range(2)] for r in range(2)]  # Hr[r][q] = H_rq
    K = []
    for r in range(2):
        Yg = I.add(I.mul(P(Yi[r]), _row(gc, 0)), I.mul(P(Yi[r + 2]), _row(gc, 1)))
        acc = I.sub(I.Interval.of(c[:, r]), Yg)
        for q in range(2):
            # (I − Y H)_rq = δ_rq − Σ_s Y_rs H_sq
            YH = I.add(I.mul(P(Yi[r]), Hr[0][q]), I.mul(P(Yi[r + 2]), Hr[1][q]))
            M = I.sub(I.Interval.of(np.full(n, 1.0 if r == q else 0.0)), YH)
            acc = I.add(acc, I.mul(M, dev[q]))
        K.append(acc)
    Klo = np.stack([K[0].lo, K[1].lo], 1)
    Khi = np.stack([K[0].hi, K[1].hi], 1)
    inside = ok & np.all((Klo > lo) & (Khi < hi), axis=1)
    misses = ok & np.any((Khi < lo) | (Klo > hi), axis=1)
    return excluded | misses, inside, np.maximum(Klo, lo), np.minimum(Khi, hi), H


def _classify(H: I.Interval, k: int) -> tuple[str, list[float], list[float]]:
    h = [_row(H, r) for r in range(4)]
    sub = lambda iv: I.Interval(iv.lo[k:k + 1], iv.hi[k:k + 1], iv.bad[k:k + 1])  # noqa: E731
    h = [sub(v) for v in h]
    det = I.sub(I.mul(h[0], h[3]), I.mul(h[2], h[1]))
    tr = I.add(h[0], h[3])
    d = [float(det.lo[0]), float(det.hi[0])]
    t = [float(tr.lo[0]), float(tr.hi[0])]
    if det.lo[0] > 0 and tr.lo[0] > 0:
        kind = "minimum"
    elif det.lo[0] > 0 and tr.hi[0] < 0:
        kind = "maximum"
    elif det.hi[0] < 0:
        kind = "saddle"
    else:
        kind = "undetermined"
    return kind, d, t


def find_critical_points(params: BarrierParams, robot: int, offset, human, neighbours,
                         starts: Optional[NDArray] = None, grid: float = 1.5, goal_radius: float = 0.25,
                         field_name: str = "V", cells: Optional[NDArray] = None, min_side: float = 1 / 256,
                         budget: int = 20_000) -> CriticalSearch:
    """The certified zeros of ∇_{x_i}V_i (module doc) found from ``starts`` (rows: points, e.g. the
    centres of unproved cells) and a grid of side ``grid`` over the workspace disc; with ``cells``
    (rows x_lo, y_lo, x_hi, y_hi: every cell where no zero was excluded beforehand) also the
    exhaustive pass `exhaust` over them, whose zeros join the list."""
    fld = _Field(params, offset, human, neighbours)
    lo, hi = _grid(params, grid)
    pts = np.vstack([0.5 * (lo + hi), _band_starts(fld)] + ([] if starts is None else
                                                          [np.asarray(starts, float).reshape(-1, 2)]))
    pts = pts[~fld.outside(pts, pts)]
    out = CriticalSearch(evaluated=len(pts))
    for x in _newton(fld, pts, goal_radius):
        cp = None
        for r in (1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4):
            _, unique, klo, khi, _ = _krawczyk(fld, (x - r)[None], (x + r)[None])
            if unique[0]:
                cp = _certify_point(fld, robot, field_name, klo[0], khi[0])
                break
        if cp is not None:
            out.points.append(cp)
        else:
            out.candidates.append(_candidate(fld, robot, field_name, x))
    if cells is not None:
        ex = exhaust(fld, cells[:, 0:2], cells[:, 2:4], min_side, budget, goal_radius)
        for lo_k, hi_k in ex.unique:
            cp = _certify_point(fld, robot, field_name, lo_k, hi_k)
            if all(not _overlap(cp.enclosure, p.enclosure) for p in out.points):
                out.points.append(cp)
        out.exhaustion = ex
    out.candidates = _cluster(out.candidates)
    return out


def _overlap(a: list[float], b: list[float]) -> bool:
    """Two enclosures (x_lo, y_lo, x_hi, y_hi) that meet: by uniqueness, the same zero."""
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def _band_starts(fld: _Field, n_angles: int = 48) -> NDArray:
    """Starts on circles around the human and each neighbour inside the bump's slope, down to
    millimetres below R_s: where σ′q² balances the flat V_i0, spurious equilibria sit in narrow
    radial basins (the lone robot's deadlock is 2 mm inside R_s)."""
    p = fld.params
    radii = np.concatenate([np.linspace(p.R_z, p.R_s, 7)[1:-1], p.R_s - np.array([0.5, 0.1, 0.02, 0.004, 0.001])])
    a = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    return np.vstack([c + r * ring for c in [fld.human, *fld.Y] for r in radii])


def _newton(fld: _Field, x: NDArray, goal_radius: float, iters: int = 60, tol: float = 1e-11) -> list[NDArray]:
    """Levenberg–Marquardt steps on g from every row of x (Newton's step where it lowers ‖g‖,
    shorter and closer to −Hᵀg where it does not; steps ≤ 0.5 m, kept inside V_i's domain);
    returns the distinct converged points (‖g‖ ≤ tol, farther than goal_radius from the goal)."""
    f = compiled_float(fld.f.f)
    fixed = [v.reshape(-1, 1) for v in fld.fixed]

    def gH(p):
        g, H = f([p.T] + fixed)
        return g.T, H.T  # (n, 2), (n, 4) column-major

    g, H = gH(x)
    ng = np.where(np.all(np.isfinite(g), 1), np.linalg.norm(g, axis=1), np.inf)
    mu = np.full(len(x), 1e-6)
    done = np.zeros(len(x), bool)
    for _ in range(iters):
        # only the points still moving: converged ones, and ones whose damping has run away, stop
        done |= (ng <= tol) | (mu > 1e6) | ~np.isfinite(ng)
        act = np.flatnonzero(~done)
        if not len(act):
            break
        xa, ga, Ha, nga, mua = x[act], g[act], H[act], ng[act], mu[act]
        xa, ga, Ha, nga, mua = _lm_step(fld, gH, xa, ga, Ha, nga, mua)
        x[act], g[act], H[act], ng[act], mu[act] = xa, ga, Ha, nga, mua
    ok = (ng <= tol) & (np.linalg.norm(x - fld.goal, axis=1) > goal_radius)
    found: list[NDArray] = []
    for p in x[ok][np.argsort(ng[ok])]:
        if all(np.linalg.norm(p - q) > 1e-6 for q in found):
            found.append(p)
    return found


def _lm_step(fld: _Field, gH, x, g, H, ng, mu):
    """One Levenberg–Marquardt step per point, kept where it lowers ‖g‖ (μ shrinks), else undone (μ grows)."""
    # (HᵀH + μ‖H‖²I) s = Hᵀg, per point (2×2, column-major H: h0 h1 / h2 h3 → [[h0, h2], [h1, h3]])
    h0, h1, h2, h3 = (np.nan_to_num(H[:, k]) for k in range(4))
    a11, a12, a22 = h0 * h0 + h1 * h1, h0 * h2 + h1 * h3, h2 * h2 + h3 * h3
    lam = mu * (a11 + a22 + 1e-300)
    b1, b2 = h0 * g[:, 0] + h1 * g[:, 1], h2 * g[:, 0] + h3 * g[:, 1]
    det = (a11 + lam) * (a22 + lam) - a12 * a12
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.stack([(a22 + lam) * b1 - a12 * b2, (a11 + lam) * b2 - a12 * b1], 1) / det[:, None]
    step = np.nan_to_num(step)
    n = np.linalg.norm(step, axis=1)
    step *= np.minimum(1.0, 0.5 / np.maximum(n, 1e-300))[:, None]
    xn = x - step
    gn, Hn = gH(xn)
    ngn = np.where(np.all(np.isfinite(gn), 1) & ~fld.outside(xn, xn), np.linalg.norm(gn, axis=1), np.inf)
    up = ngn < ng
    x, g, H, ng = np.where(up[:, None], xn, x), np.where(up[:, None], gn, g), np.where(up[:, None], Hn, H), \
        np.where(up, ngn, ng)
    mu = np.where(up, np.maximum(mu / 3.0, 1e-12), mu * 4.0)
    return x, g, H, ng, mu


def _cluster(cands: list[dict], radius: float = 0.5) -> list[dict]:
    """Uncertified candidates within ``radius`` of one another (a ring of nearly critical points)
    reported once: the one with the smallest gradient, with the count and extent of its cluster."""
    out: list[dict] = []
    for c in sorted(cands, key=lambda c: c["gradient_norm"]):
        near = [o for o in out if np.linalg.norm(np.subtract(o["centre"], c["centre"])) <= radius
                or any(np.linalg.norm(np.subtract(m, c["centre"])) <= radius for m in o["members"])]
        if near:
            near[0]["members"].append(c["centre"])
            near[0]["count"] += 1
        else:
            out.append({**c, "members": [c["centre"]], "count": 1})
    for o in out:
        m = np.asarray(o.pop("members"))
        o["extent"] = np.concatenate([m.min(0), m.max(0)]).tolist()
    return out


def _candidate(fld: _Field, robot: int, field_name: str, x: NDArray) -> dict:
    """A converged but uncertified zero: where it is and its floating-point Hessian eigenvalues."""
    g, H = compiled_float(fld.f.f)([x[:, None]] + [v.reshape(-1, 1) for v in fld.fixed])
    Hm = H[:, 0].reshape(2, 2, order="F")
    ev = np.linalg.eigvalsh(0.5 * (Hm + Hm.T))
    kind = "minimum" if ev.min() > 0 else "maximum" if ev.max() < 0 else "saddle"
    return {"robot": robot, "field": field_name, "human": fld.human.tolist(), "centre": x.tolist(),
            "distance_to_goal": float(np.linalg.norm(x - fld.goal)),
            "distance_to_human": float(np.linalg.norm(x - fld.human)), "type_float": kind,
            "eigenvalues_float": ev.tolist(), "gradient_norm": float(np.linalg.norm(g)),
            "why_uncertified": "Hessian nearly singular: no box x̃ ± r (r = 1e-11 … 1e-4 m) passes the Krawczyk test"}


def _certify_point(fld: _Field, robot: int, field_name: str, lo: NDArray, hi: NDArray) -> CriticalPoint:
    """Tighten a unique zero's enclosure by X ← X ∩ K(X) and classify it by H over the result."""
    lo, hi = lo[None].copy(), hi[None].copy()
    for _ in range(8):
        _, unique, klo, khi, _ = _krawczyk(fld, lo, hi)
        if not unique[0] or np.all(khi - klo >= 0.9 * (hi - lo)):
            break
        lo, hi = klo, khi
    _, _, _, _, H = _krawczyk(fld, lo, hi)
    kind, det, tr = _classify(H, 0)
    c = 0.5 * (lo[0] + hi[0])
    return CriticalPoint(robot, field_name, fld.human.tolist(), np.concatenate([lo[0], hi[0]]).tolist(), c.tolist(),
                         float(np.linalg.norm(c - fld.goal)), float(np.linalg.norm(c - fld.human)), kind, det, tr)


def _grid(params: BarrierParams, h: float) -> tuple[NDArray, NDArray]:
    x0 = np.asarray(params.x0, float)
    n = int(np.ceil(params.R / h))
    t = np.arange(-n, n) * h
    gx, gy = np.meshgrid(x0[0] + t, x0[1] + t, indexing="ij")
    lo = np.stack([gx.ravel(), gy.ravel()], 1)
    return lo, lo + h
