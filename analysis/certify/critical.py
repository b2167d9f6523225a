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

With the exhaustive pass (``cells``), the zeros the pass does not certify lie in the boxes it leaves:
Newton starts from their centres, and each converged point is certified on a box centred on it (a zero
on the edge of the pass's grid fails the test on every box of the grid); boxes inside the largest box
c ± r (r ≤ 1/16 m) on which a certified zero's Krawczyk test passes hold no other zero and are dropped
from the unresolved list.

Mirror symmetry.  Where x0, the goal, the human and every neighbour lie exactly on one line L
(`symmetry_line`, decided in rational arithmetic), V_i is symmetric about L and ∇V_i is along L on it, so
the zeros on L are the roots of one function φ(t) = ∇V_i(x(t))ᵀ(b − a) of one variable: they are found by
a sampled sign search along L, and one that no Krawczyk box certifies (the lone robot's ridge saddle
behind the human, whose second eigenvalue ~1e-16 is below double precision) is certified to *exist* by
interval enclosures of φ of opposite signs at the ends of a short segment of L (the intermediate value
theorem): certificate SIGN_CHANGE, type undetermined (with, when φ′ excludes 0 on the segment, the only
zero on the segment and not a minimum / not a maximum, in ``note``).

The type of a certified zero comes from H over its final enclosure: det H > 0 and
tr H > 0 → minimum (a stable equilibrium: the robot stops there, a deadlock unless it is
the goal), det H > 0 and tr H < 0 → maximum, det H < 0 → saddle; otherwise undetermined.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache
from typing import Optional

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from safety.barriers import param_vector
from safety.params import BarrierParams

from . import intervals as I
from .closed_loop import closed_loop
from .compiled import compiled, compiled_float
from .krawczyk import krawczyk_bounds
from .lm import lm_step

TYPES = ("minimum", "saddle", "maximum", "undetermined")
KRAWCZYK = "unique zero in the enclosure (Krawczyk)"
SIGN_CHANGE = "exists (sign change on the symmetry line), type undetermined"

# Newton from the exhaustive pass's boxes (`find_critical_points` with cells): a start whose ‖g‖ is still
# above LEVEL after STEPS steps is dropped (not near a zero it will reach).  Most of those starts (the
# centres of boxes left around the rings of nearly critical points) creep at ‖g‖ ~ 1e-4 … 1e-1 for all 60
# steps and never converge.  Measured on every start of crossing, paper-sim, paper-sim-consistent and
# paper-sim-printed (24–32 searches each), every zero the 60-step search finds is found by a start that
# passed these gates, which cut the steps taken to 65 %; the tightest gates that still did were
# (15, 1e-2), (18, 1e-3), (30, 1e-4) (gates at 5 and 10 steps lost zeros on crossing and
# paper-sim-consistent), so these keep a few steps of slack.  A heuristic of the search alone: what is certified is certified by Krawczyk,
# and a zero it misses stays in a box the exhaustive pass leaves unresolved (the search says incomplete).
# Not for starts far from every zero (the grid without cells): those may crawl at ‖g‖ ~ 1e-2 for 40
# steps before they converge (tests/certify/test_speed_shortcuts.py shows one).
_NEWTON_GATES = ((20, 1e-2), (25, 1e-3), (35, 1e-4))  # (STEPS, LEVEL)
# and a start that stalls: from step 35 on, one whose ‖g‖ fell by less than 10 % over the last 10 steps stops
# (the starts that pass every gate and still run all 60 steps without converging creep at ‖g‖ ~ 1e-6 … 1e-4,
# falling by a sixth in 25 steps).  Measured on every start of the six presets: every distinct converged point
# of the search is still found by some start, and a ratio of 0.7 (a stop unless ‖g‖ fell by 30 %) did as
# well, 0.5 lost four on paper-sim; 6–11 % of the point-steps
_NEWTON_STALL = (35, 10, 0.9)  # (FROM, OVER, RATIO)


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
    certificate: str = KRAWCZYK
    note: str = ""

    def to_dict(self) -> dict:
        """asdict(self) without its recursive deep copy: the fields are numbers, strings and flat lists
        of floats, each list copied."""
        return {k: (list(v) if isinstance(v, list) else v) for k, v in self.__dict__.items()}


@dataclass
class CriticalSearch:
    """What the search found: certified zeros, uncertified candidates (dicts), Newton starts, and
    the exhaustive pass (`exhaust`) over the cells where no zero was excluded beforehand."""

    points: list[CriticalPoint] = field(default_factory=list)
    candidates: list[dict] = field(default_factory=list)
    evaluated: int = 0
    exhaustion: Optional["Exhaustion"] = None
    symmetry_line: Optional[list] = None  # two points of the exact mirror line of V_i, when there is one

    def summary(self) -> dict:
        signs = sum(p.certificate == SIGN_CHANGE for p in self.points)
        out = {"starts": self.evaluated, "certified": len(self.points), "uncertified": len(self.candidates),
               "certified_unique": len(self.points) - signs, "certified_exist_only": signs,
               "symmetry_line": self.symmetry_line,
               "method": "Levenberg–Marquardt from the starts (and from the centre of every box the exhaustive "
                         "pass left), each zero certified unique in its enclosure by Krawczyk, or, on the exact "
                         "mirror line of V_i where no Krawczyk box passes, to exist by a certified sign change of "
                         "the gradient along the line (uniqueness off the line and type not proved)"}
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
    covered: int = 0  # unresolved boxes later found inside a certified zero's uniqueness box (`cover`)
    covered_area: float = 0.0

    def _at_goal(self) -> NDArray:
        b = self.unresolved
        return _box_dist(b[:, 0:2], b[:, 2:4], self.goal)[1] <= self.goal_radius

    def interior(self) -> NDArray:
        """Unresolved boxes neither in the goal's ball nor on the domain's edge."""
        return ~self._at_goal() & ~self.on_edge

    def cover(self, fld: "_Field", points: list["CriticalPoint"], budget: int = 4000) -> None:
        """Resolve the unresolved boxes around certified zeros.  For each zero certified by Krawczyk, the
        largest box U = c ± r (r = 1/4096 … 1/16 m, c its centre) with K(U) ⊂ int U holds exactly one
        zero, which is that zero when its enclosure lies in U: a box inside U holds no zero but it and
        is dropped; a box that meets U is searched again (`exhaust`, down to a quarter of the smallest
        r, at most ``budget`` boxes) with its parts inside U dropped, and what that leaves stays."""
        covers, radii = [], []
        kp = [p for p in points if p.certificate == KRAWCZYK]
        r = np.asarray(_COVER_RADII)
        if kp:  # every zero's boxes c ± r in one Krawczyk call
            C = np.asarray([p.centre for p in kp], float)
            E = np.asarray([p.enclosure for p in kp], float)
            ulo = (C[:, None, :] - r[None, :, None]).reshape(-1, 2)
            uhi = (C[:, None, :] + r[None, :, None]).reshape(-1, 2)
            _, unique, _, _, _ = _krawczyk(fld, ulo, uhi)
            e = np.repeat(E, len(r), axis=0)
            ok = (unique & np.all(ulo <= e[:, 0:2], 1) & np.all(e[:, 2:4] <= uhi, 1)).reshape(len(kp), len(r))
            for j in np.flatnonzero(ok.any(1)):
                k = int(np.flatnonzero(ok[j])[-1])  # the largest
                covers.append(np.concatenate([ulo[j * len(r) + k], uhi[j * len(r) + k]]))
                radii.append(float(r[k]))
        if not covers:
            return
        U, b = np.asarray(covers), self.unresolved
        inside, meets = _inside_meets(b, U)
        self.covered += int(inside.sum())
        self.covered_area += float(np.prod(b[inside, 2:4] - b[inside, 0:2], axis=1).sum())
        again = b[meets]
        sub = exhaust(fld, again[:, 0:2], again[:, 2:4], min(radii) / 4, budget, self.goal_radius, covers=U)
        self.evaluated += sub.evaluated
        self.covered += sub.covered
        self.covered_area += sub.covered_area
        self.budget_exhausted |= sub.budget_exhausted
        # its unique zeros are the certified ones (each box it searched meets one's U) or new ones
        self.unique += sub.unique
        rest = ~inside & ~meets
        self.unresolved = np.vstack([b[rest], sub.unresolved])
        self.on_edge = np.concatenate([self.on_edge[rest], sub.on_edge])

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
        at_goal = self._at_goal()
        rest, edge = b[~at_goal & ~self.on_edge], b[~at_goal & self.on_edge]
        area = float(np.prod(b[~at_goal, 2:4] - b[~at_goal, 0:2], axis=1).sum())
        return {"complete": not (len(rest) or len(edge)), "exhaustive_area": self.searched_area,
                "unresolved_area": area, "unresolved_where": self._where(rest),
                "unresolved_edge_band": self._where(edge), "boxes_evaluated": self.evaluated,
                "budget_exhausted": self.budget_exhausted,
                "covered_by_certified_zeros": {"boxes": self.covered, "area": self.covered_area},
                "goal_ball": f"unresolved boxes within {self.goal_radius:g} m of the goal hold its own degenerate zero",
                "note": "every box of the searched cells holds no zero, exactly one certified zero, or is "
                        "unresolved (listed; a zero certified only to exist, on the mirror line, stays in its "
                        "unresolved boxes: the rest of them may hold other zeros); boxes inside a certified "
                        "zero's uniqueness box hold no other zero (covered_by_certified_zeros); the rest of the "
                        "domain was excluded by the decrease region's proved cells (V̇ < 0 there implies ∇V ≠ 0)"}


def _inside_meets(b: NDArray, U: NDArray) -> tuple[NDArray, NDArray]:
    """Per box (rows x_lo, y_lo, x_hi, y_hi of b): it lies inside one of the boxes U (same rows), and,
    not inside any, it meets one (closed boxes).  One cover at a time over the boxes' columns: the same
    comparisons as the (boxes × covers × 2) broadcast, without its temporaries."""
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    inside, meets = np.zeros(len(b), bool), np.zeros(len(b), bool)
    for u in U:
        inside |= (x0 >= u[0]) & (y0 >= u[1]) & (x1 <= u[2]) & (y1 <= u[3])
        meets |= (x0 <= u[2]) & (y0 <= u[3]) & (x1 >= u[0]) & (y1 >= u[1])
    return inside, meets & ~inside


def exhaust(fld: "_Field", lo: NDArray, hi: NDArray, min_side: float, budget: int,
            goal_radius: float = 0.25, edge_side: float = 0.25, covers: Optional[NDArray] = None) -> Exhaustion:
    """Branch and bound over the boxes (rows lo, hi): `_krawczyk` excludes a box (no zero) or proves
    exactly one zero in it; other boxes are quartered down to ``min_side``, then left unresolved.
    Boxes that meet the edge of V_i's domain, where no enclosure of ∇V_i stays bounded, stop at
    ``edge_side`` (reported apart as the edge band): splitting them further cannot resolve them.
    covers: rows x_lo, y_lo, x_hi, y_hi of uniqueness boxes of certified zeros (`Exhaustion.cover`):
    a box inside one holds no zero but that one and is dropped (counted in ``covered``)."""
    area = float(np.prod(hi - lo, axis=1).sum()) if len(lo) else 0.0
    unique: list[tuple[NDArray, NDArray]] = []
    left: list[NDArray] = []
    n, exhausted, covered, covered_area = 0, False, 0, 0.0
    keep = ~fld.outside(lo, hi)
    lo, hi = lo[keep], hi[keep]
    while len(lo):
        if n >= budget:
            exhausted = True
            left.append(np.hstack([lo, hi]))
            break
        blo, bhi, lo, hi = lo[:4096], hi[:4096], lo[4096:], hi[4096:]
        if covers is not None and len(covers):
            inside = _inside_meets(np.hstack([blo, bhi]), covers)[0]
            covered += int(inside.sum())
            covered_area += float(np.prod(bhi[inside] - blo[inside], axis=1).sum())
            blo, bhi = blo[~inside], bhi[~inside]
            if not len(blo):
                continue
        n += len(blo)
        none, one, klo, khi, _ = _krawczyk(fld, blo, bhi, g_first=True)
        unique += [(klo[k], khi[k]) for k in np.flatnonzero(one & ~none)]
        open_ = ~none & ~one
        side = (bhi - blo).max(axis=1)
        small = side <= min_side
        # the edge test only where it decides (an open box above min_side, at most edge_side)
        e = np.flatnonzero(open_ & ~small & (side <= edge_side))
        small[e] = fld.on_edge(blo[e], bhi[e])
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
    return Exhaustion(unique, unresolved, n, exhausted, fld.goal, fld.human, goal_radius, area, edge,
                      covered, covered_area)


def _near(lo: NDArray, hi: NDArray, p) -> NDArray:
    """Nearest distance from p to each box (per coordinate: the same operations as on (n, 2) arrays)."""
    p = np.asarray(p, float)
    return np.hypot(np.maximum(np.maximum(lo[:, 0] - p[0], p[0] - hi[:, 0]), 0.0),
                    np.maximum(np.maximum(lo[:, 1] - p[1], p[1] - hi[:, 1]), 0.0))


def _far(lo: NDArray, hi: NDArray, p) -> NDArray:
    """Farthest distance from p to each box."""
    p = np.asarray(p, float)
    return np.hypot(np.maximum(np.abs(lo[:, 0] - p[0]), np.abs(hi[:, 0] - p[0])),
                    np.maximum(np.abs(lo[:, 1] - p[1]), np.abs(hi[:, 1] - p[1])))


def _box_dist(lo: NDArray, hi: NDArray, p: NDArray) -> tuple[NDArray, NDArray]:
    """Nearest and farthest distance from p to each box."""
    return _near(lo, hi, p), _far(lo, hi, p)


@lru_cache(maxsize=16)
def _gradient_only(f: ca.Function) -> ca.Function:
    """The first output (g) of the (g, H) Function f alone, with f's inputs: CasADi keeps only the
    instructions g needs (about a third of f's), and the enclosure of g is the same."""
    sx = f.sx_in()
    return ca.Function(f"{f.name()}_g", sx, [f.call(sx)[0]], f.name_in(), [f.name_out(0)], {"cse": True})


class _Field:
    """Interval g and H of V_i for one robot: human at rest at x_h, neighbours fixed at Y."""

    def __init__(self, params: BarrierParams, offset, human, neighbours):
        Y = np.asarray(neighbours, float).reshape(-1, 2)
        self.K = len(Y)
        hessian = closed_loop(self.K, params.delta).hessian
        self.f = compiled(hessian)  # .f: the CasADi Function
        self.g_only = _gradient_only(hessian)  # where H is not needed (Krawczyk's g(c), φ on the mirror line)
        self.fg = compiled(self.g_only)
        self.params, self.Y = params, Y
        self.fixed = [np.asarray(human, float), np.asarray(offset, float), Y.reshape(-1), param_vector(params)]
        self.human = np.asarray(human, float)
        self.goal = self.human + np.asarray(offset, float)

    def __call__(self, lo: NDArray, hi: NDArray) -> tuple[I.Interval, I.Interval]:
        """g (2, n) and H (4, n, column-major) enclosed over the boxes (rows of lo, hi)."""
        ins = [(lo.T, hi.T)] + [(v.reshape(-1, 1), v.reshape(-1, 1)) for v in self.fixed]
        g, H = self.f(ins)
        return g, H

    def gradient(self, lo: NDArray, hi: NDArray) -> I.Interval:
        """g (2, n) alone enclosed over the boxes (the same enclosure as __call__'s g)."""
        ins = [(lo.T, hi.T)] + [(v.reshape(-1, 1), v.reshape(-1, 1)) for v in self.fixed]
        return self.fg(ins)[0]

    def outside(self, lo: NDArray, hi: NDArray) -> NDArray:
        """Boxes wholly outside V_i's domain: nearest point beyond R, or farthest within a safety disc
        (_box_dist's own formulas, each distance computed only where it is used)."""
        p = self.params
        x0 = np.asarray(p.x0, float)
        out = _near(lo, hi, x0) >= p.R
        for y, d in [(self.human, p.d_s_h)] + [(y, p.d_s) for y in self.Y]:
            out |= _far(lo, hi, y) <= d
        return out

    def outside_points(self, x: NDArray) -> NDArray:
        """`outside` of the degenerate boxes x ± 0 (rows of x), without building them: at lo = hi = x
        both of its distances are ‖x − c‖, computed here from the same |x − c| (max(x − c, c − x) = |x − c|
        exactly in floating point), so the answer is bit for bit outside(x, x)'s."""
        p = self.params
        out = np.hypot(*np.abs(x - np.asarray(p.x0, float)).T) >= p.R
        for y, d in [(self.human, p.d_s_h)] + [(y, p.d_s) for y in self.Y]:
            out |= np.hypot(*np.abs(x - y).T) <= d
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


def _excludes_zero(g: I.Interval) -> NDArray:
    """Boxes where a component of g's enclosure lies wholly on one side of 0."""
    return ((g.lo[0] > 0) | (g.hi[0] < 0)) | ((g.lo[1] > 0) | (g.hi[1] < 0))


def _krawczyk(fld: _Field, lo: NDArray, hi: NDArray, g_first: bool = False):
    """Per box: (no zero, unique zero, K(X) ∩ X as lo/hi, H over X).  n boxes at once.

    A box whose enclosure of g over X (bounded, with H's) excludes 0 holds no zero: g(c) and K are
    computed only for the others that have an invertible mid(H) (the excluded ones were most of the
    work); for the rest the returned K ∩ X is X itself (no caller reads it where no zero is proved).

    g_first (the exhaustive pass, where most boxes are excluded): g alone over X first (`_Field.gradient`,
    a third of the instructions, the same enclosure as (g, H)'s g), and (g, H) only for the boxes it does
    not exclude; a box it excludes holds no zero (g defined on all of X and 0 outside its enclosure) and
    gets no H (None is returned for H)."""
    if g_first:
        g = fld.gradient(lo, hi)
        none = ~g.bad.any(0) & _excludes_zero(g)
        inside, Klo, Khi = np.zeros(len(lo), bool), lo.copy(), hi.copy()
        k = np.flatnonzero(~none)
        if len(k):
            none[k], inside[k], Klo[k], Khi[k], _ = _krawczyk(fld, lo[k], hi[k])
        return none, inside, Klo, Khi, None
    g, H = fld(lo, hi)
    bad = g.bad.any(0) | H.bad.any(0)
    excluded = ~bad & _excludes_zero(g)
    # Y ≈ mid(H)⁻¹ (any Y is sound; a good one makes K small)
    with np.errstate(invalid="ignore"):  # an unbounded entry (both ends infinite) gives no midpoint
        Hm = np.where(np.isfinite(H.lo) & np.isfinite(H.hi), 0.5 * (H.lo + H.hi), 0.0)
    det = Hm[0] * Hm[3] - Hm[2] * Hm[1]
    ok = ~bad & ~excluded & (np.abs(det) > 1e-300)
    inside, misses = np.zeros(len(lo), bool), np.zeros(len(lo), bool)
    Klo, Khi = lo.copy(), hi.copy()
    k = np.flatnonzero(ok)
    if len(k):
        klo, khi, kin, kmiss = _krawczyk_operator(fld, lo[k], hi[k], _sub(H, k), Hm[:, k], det[k])
        Klo[k], Khi[k], inside[k], misses[k] = klo, khi, kin, kmiss
    return excluded | misses, inside, Klo, Khi, H


def _sub(iv: I.Interval, k: NDArray) -> I.Interval:
    """The columns k of an (m, n) interval."""
    return I.Interval(iv.lo[:, k], iv.hi[:, k], iv.bad[:, k])


def _krawczyk_operator(fld: _Field, lo: NDArray, hi: NDArray, H: I.Interval, Hm: NDArray, det: NDArray):
    """K(X) = c − Y g(c) + (I − Y H(X))(X − c), Y = mid(H)⁻¹ (module doc), on boxes where mid(H) is
    invertible: (K ∩ X lo, hi, K(X) ⊂ int X, K(X) ∩ X = ∅).  A box whose g(c) is not bounded proves nothing.
    The interval arithmetic of K in one compiled loop (`krawczyk`: bit for bit the bounds of
    `_krawczyk_operator_numpy`, the same operations in the same order, without NumPy's per-array cost)."""
    c = 0.5 * (lo + hi)
    gc = fld.gradient(c, c)
    ok = ~gc.bad.any(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        Yi = np.stack([Hm[3], -Hm[1], -Hm[2], Hm[0]]) / det  # column-major inverse
    Klo, Khi = krawczyk_bounds(lo, hi, c, gc.lo, gc.hi, H.lo, H.hi, Yi)
    inside = ok & np.all((Klo > lo) & (Khi < hi), axis=1)
    misses = ok & np.any((Khi < lo) | (Klo > hi), axis=1)
    return np.maximum(Klo, lo), np.minimum(Khi, hi), inside, misses


def _krawczyk_operator_numpy(fld: _Field, lo: NDArray, hi: NDArray, H: I.Interval, Hm: NDArray, det: NDArray):
    """`_krawczyk_operator` in `intervals`' NumPy arithmetic, one array operation at a time: the
    reference the compiled operator is tested against."""
    n = len(lo)
    c = 0.5 * (lo + hi)
    gc = fld.gradient(c, c)
    ok = ~gc.bad.any(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        Yi = np.stack([Hm[3], -Hm[1], -Hm[2], Hm[0]]) / det  # column-major inverse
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
    return np.maximum(Klo, lo), np.minimum(Khi, hi), inside, misses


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
                         budget: int = 20_000, start_cell: float = 1 / 16,
                         newton_gates: tuple = _NEWTON_GATES,
                         newton_stall: Optional[tuple] = _NEWTON_STALL) -> CriticalSearch:
    """The certified zeros of ∇_{x_i}V_i (module doc).  Without ``cells``: Newton from ``starts`` (rows:
    points) and a grid of side ``grid`` over the workspace disc (not exhaustive).  With ``cells`` (rows
    x_lo, y_lo, x_hi, y_hi: every cell where no zero was excluded beforehand): the exhaustive pass
    `exhaust` over them, then Newton from the centres of the boxes it left (one per ``start_cell``
    cell), ``starts`` unused.  Either way, on V_i's mirror line (`symmetry_line`) when there is one, the
    roots of the gradient along it.  newton_gates (`_NEWTON_GATES`), newton_stall (`_NEWTON_STALL`, None for
    none): the early stops of Newton from the exhaustive pass's boxes, where a zero they miss stays in an
    unresolved box (said in the summary); the grid's starts, far from the zeros and with nothing to catch a
    miss, always take every step."""
    fld = _Field(params, offset, human, neighbours)
    out = CriticalSearch()
    uncertified: list[NDArray] = []
    if cells is None:
        lo, hi = _grid(params, grid)
        pts = np.vstack([0.5 * (lo + hi), _band_starts(fld)] + ([] if starts is None else
                                                              [np.asarray(starts, float).reshape(-1, 2)]))
        pts = pts[~fld.outside_points(pts)]
        out.evaluated = len(pts)
        uncertified = _add_newton_points(fld, robot, field_name, out.points, _newton(fld, pts, goal_radius))
    else:
        ex = exhaust(fld, cells[:, 0:2], cells[:, 2:4], min_side, budget, goal_radius)
        for cp in _certify_points(fld, robot, field_name, *_boxes_of(ex.unique)):
            _add(out.points, cp)
        # every zero not certified by now is in a box left unresolved: Newton from their centres (one
        # per `start_cell` cell of a grid), each converged point certified on a box centred on it (a
        # zero on a box's edge fails the test on every box of the search's grid)
        b = ex.unresolved[~ex._at_goal()]
        pts = 0.5 * (b[:, 0:2] + b[:, 2:4])
        pts = pts[_first_per_cell(pts, start_cell)]
        out.evaluated = len(pts)
        uncertified = _add_newton_points(fld, robot, field_name, out.points,
                                         _newton(fld, pts, goal_radius, gates=newton_gates, stall=newton_stall))
        out.exhaustion = ex
    line = symmetry_line(fld.params, fld.fixed[0], fld.fixed[1], fld.Y, offset=True)
    if line is not None:
        # on the mirror line ∇V_i is along it: every zero there is a root of one function of one variable
        uncertified += _add_newton_points(fld, robot, field_name, out.points, _line_roots(fld, line, goal_radius))
    if out.exhaustion is not None:
        ex, n0 = out.exhaustion, len(out.exhaustion.unique)
        ex.cover(fld, out.points)
        for cp in _certify_points(fld, robot, field_name, *_boxes_of(ex.unique[n0:])):
            _add(out.points, cp)
    rest = []
    for x in uncertified:
        cp = _sign_change_point(fld, robot, field_name, x, line, goal_radius) if line is not None else None
        if cp is not None and _add(out.points, cp):
            continue
        if cp is None and any(_inside(x, p.enclosure) for p in out.points):
            continue  # a certified zero's own neighbourhood (Newton stopped a little off it)
        rest.append(x)
    out.candidates = _cluster(_candidates(fld, robot, field_name, rest))
    out.symmetry_line = None if line is None else [list(map(float, line[0])), list(map(float, line[1]))]
    return out


def _first_per_cell(pts: NDArray, cell: float) -> NDArray:
    """Indices (ascending) of the first point in each cell of a grid of side ``cell``: those of
    np.unique(np.floor(pts / cell), axis=0, return_index=True), sorted, from one integer key per cell
    (a stable sort of the keys finds each cell's first point) instead of a sort of the rows."""
    f = np.floor(pts / cell)
    if not len(f):
        return np.zeros(0, np.int64)
    c = (f - f.min(0)).astype(np.int64)  # cells 0 … n−1 per coordinate (the floors are exact integers)
    key = c[:, 0] * (int(c[:, 1].max()) + 1) + c[:, 1]
    _, first = np.unique(key, return_index=True)
    return np.sort(first)


def _boxes_of(pairs) -> tuple[NDArray, NDArray]:
    """(lo, hi) pairs as two (n, 2) arrays."""
    pairs = list(pairs)
    return (np.asarray([p[0] for p in pairs], float).reshape(-1, 2), np.asarray([p[1] for p in pairs], float).reshape(-1, 2))


def _add(points: list[CriticalPoint], cp: CriticalPoint) -> bool:
    """Append cp unless its enclosure meets one already listed (by uniqueness the same zero)."""
    if any(_overlap(cp.enclosure, p.enclosure) for p in points):
        return False
    points.append(cp)
    return True


def _inside(x: NDArray, enc: list[float], pad: float = 1e-6) -> bool:
    return enc[0] - pad <= x[0] <= enc[2] + pad and enc[1] - pad <= x[1] <= enc[3] + pad


_COVER_RADII = (1 / 4096, 1 / 2048, 1 / 1024, 1 / 512, 1 / 256, 1 / 128, 1 / 64, 1 / 32, 1 / 16)
_RADII = (1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3)


def _add_newton_points(fld: "_Field", robot: int, field_name: str, points: list[CriticalPoint],
                       xs: list[NDArray]) -> list[NDArray]:
    """Certify each converged point by ε-inflation (Krawczyk on x̃ ± r, r = 1e-11 … 1e-3 m, all radii in
    one call) and add it to ``points``; returns the points no radius certified."""
    if not xs:
        return []
    X = np.asarray(xs)
    if points:
        enc = np.asarray([p.enclosure for p in points])
        X = X[~np.any(np.all((enc[None, :, 0:2] <= X[:, None]) & (X[:, None] <= enc[None, :, 2:4]), 2), 1)]
    r = np.asarray(_RADII)
    n, m = len(X), len(r)
    lo = (X[:, None, :] - r[None, :, None]).reshape(-1, 2)
    hi = (X[:, None, :] + r[None, :, None]).reshape(-1, 2)
    _, unique, klo, khi, _ = _krawczyk(fld, lo, hi)
    unique = unique.reshape(n, m)
    hit = unique.any(1)
    k = np.flatnonzero(hit) * m + np.argmax(unique[hit], axis=1)  # each point's smallest certified radius
    for cp in _certify_points(fld, robot, field_name, klo[k], khi[k]):
        _add(points, cp)
    return [X[j] for j in range(n) if not hit[j]]


def symmetry_line(params: BarrierParams, human, goal_or_offset, neighbours, offset: bool = False):
    """The mirror line of V_i when there is one: the line L through x0, the goal x_id, the human and
    every neighbour, when they all lie on one line; else None.

    V_i depends on x_i only through ‖x_i − x0‖ (2)–(3), ∇b_i0(x_id)ᵀ(x_i − x_id) (4)–(5), where
    ∇b_i0(x_id) ∥ x_id − x0, and ‖x_i − y‖ for y the human and each neighbour (8)–(12); (13)–(14)
    combine these.  The reflection M about L leaves every one of them unchanged when those points lie
    on L, so V_i(Mx) = V_i(x), ∇V_i(Mx) = M ∇V_i(x), and at x on L (Mx = x) ∇V_i is along L: where its
    component along L vanishes, ∇V_i = 0.  Collinearity is decided exactly, in rational arithmetic on
    the floats given (the goal x_h + d_i as the exact sum the field is defined with, ``offset``: the
    third argument is d_i).  Returns (a, b): two of the points, as Fractions, farthest apart."""
    h = [Fraction(float(v)) for v in np.asarray(human, float)]
    gd = [Fraction(float(v)) for v in np.asarray(goal_or_offset, float)]
    goal = [h[0] + gd[0], h[1] + gd[1]] if offset else gd
    pts = [[Fraction(float(v)) for v in np.asarray(params.x0, float)], goal, h]
    pts += [[Fraction(float(v)) for v in y] for y in np.asarray(neighbours, float).reshape(-1, 2)]
    d2 = lambda p, q: (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2  # noqa: E731
    a, b = max(((p, q) for p in pts for q in pts), key=lambda pq: d2(*pq))
    if d2(a, b) == 0:
        return None  # every point the same: every line through it is a mirror line, none singled out
    u = (b[0] - a[0], b[1] - a[1])
    if any(u[0] * (p[1] - a[1]) - u[1] * (p[0] - a[0]) != 0 for p in pts):
        return None
    return a, b


def _enclose(v: Fraction) -> tuple[float, float]:
    """The narrowest float interval that holds the rational v."""
    f = float(v)
    if Fraction(f) > v:
        return math.nextafter(f, -math.inf), f
    if Fraction(f) < v:
        return f, math.nextafter(f, math.inf)
    return f, f


def _on_line(a, b, t: Fraction) -> tuple[NDArray, NDArray]:
    """A float box (lo, hi) holding the exact point a + t (b − a) of L."""
    ends = [_enclose(a[k] + t * (b[k] - a[k])) for k in range(2)]
    return np.array([e[0] for e in ends]), np.array([e[1] for e in ends])


def _sign_change_point(fld: "_Field", robot: int, field_name: str, x: NDArray, line, goal_radius: float,
                       steps=(1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)) -> Optional[CriticalPoint]:
    """A zero of ∇V_i on the mirror line L (`symmetry_line`) near the point x: with x(t) = a + t (b − a) and
    φ(t) = ∇V_i(x(t))ᵀ(b − a) = dV_i(x(t))/dt, enclosures of φ at t̃ ∓ s (t̃ the projection of x, s = the
    step over ‖b − a‖) of opposite signs, and ∇V_i enclosed bounded over a box that holds the segment
    (so V_i is C¹ along it) prove by the intermediate value theorem a zero of φ on the segment, which is a
    zero of ∇V_i (on L, ∇V_i ∥ L).  Existence only: uniqueness in the plane and the type are not proved.
    If φ′ = (b − a)ᵀ H (b − a) over that box excludes 0, the zero is the only one on the segment and, for
    φ′ < 0, V_i along L has a strict maximum there: not a minimum (stated in ``note``)."""
    a, b = line
    u = np.array([float(b[0] - a[0]), float(b[1] - a[1])])
    L = float(np.hypot(*u))
    p = np.asarray(x, float) - np.array([float(a[0]), float(a[1])])
    if abs(u[0] * p[1] - u[1] * p[0]) / L > 1e-6:  # x is not near L
        return None
    t0 = Fraction(float(np.dot(p, u) / (L * L)))
    ulo, uhi = zip(*(_enclose(b[k] - a[k]) for k in range(2)))
    U = [I.Interval.of(np.array([ulo[k]]), np.array([uhi[k]])) for k in range(2)]
    for st in steps:
        s = Fraction(st / L)
        (l1, h1), (l2, h2) = _on_line(a, b, t0 - s), _on_line(a, b, t0 + s)
        lo, hi = np.vstack([l1, l2, np.minimum(l1, l2)]), np.vstack([h1, h2, np.maximum(h1, h2)])
        if fld.outside(lo[2:], hi[2:])[0] or fld.on_edge(lo[2:], hi[2:])[0] \
                or _box_dist(lo[2:], hi[2:], fld.goal)[0][0] <= goal_radius:
            return None
        g, H = fld(lo, hi)
        if g.bad.any() or H.bad[:, 2].any() or not (np.all(np.isfinite(g.lo)) and np.all(np.isfinite(g.hi))):
            continue
        phi = [I.add(I.mul(_pick(g, 0, k), U[0]), I.mul(_pick(g, 1, k), U[1])) for k in range(2)]
        if not ((phi[0].lo[0] > 0 and phi[1].hi[0] < 0) or (phi[0].hi[0] < 0 and phi[1].lo[0] > 0)):
            continue
        h = [_pick(H, r, 2) for r in range(4)]  # column-major: H00 H10 H01 H11
        dphi = I.add(I.add(I.mul(I.mul(U[0], U[0]), h[0]), I.mul(I.mul(U[0], U[1]), I.add(h[1], h[2]))),
                     I.mul(I.mul(U[1], U[1]), h[3]))
        kind, det, tr = _classify(H, 2)
        note = ("exists: the gradient's component along the mirror line changes sign on the segment "
                f"({st:g} m either side of the candidate), the component across it is 0 by symmetry; "
                "unique in the plane and the type not proved (the Hessian is nearly singular across the line)")
        if dphi.hi[0] < 0:
            note += "; the only zero on the segment, and V_i along the line has a strict maximum there: not a minimum"
        elif dphi.lo[0] > 0:
            note += "; the only zero on the segment, and V_i along the line has a strict minimum there: not a maximum"
        c = 0.5 * (lo[2] + hi[2])
        return CriticalPoint(robot, field_name, fld.human.tolist(), np.concatenate([lo[2], hi[2]]).tolist(),
                             c.tolist(), float(np.linalg.norm(c - fld.goal)), float(np.linalg.norm(c - fld.human)),
                             "undetermined", det, tr, SIGN_CHANGE, note)
    return None


def _line_roots(fld: "_Field", line, goal_radius: float, h: float = 1 / 512) -> list[NDArray]:
    """Floating-point roots of φ(t) = ∇V_i(x(t))ᵀ(b − a) on the mirror line x(t) = a + t (b − a) inside
    the workspace disc: sign changes between samples h apart (both inside V_i's domain), refined by
    60 bisections; off the goal's ball.  Candidates only: `_sign_change_point` or Krawczyk certifies."""
    a = np.array([float(line[0][0]), float(line[0][1])])
    u = np.array([float(line[1][0] - line[0][0]), float(line[1][1] - line[0][1])])
    L = float(np.hypot(*u))
    x0, R = np.asarray(fld.params.x0, float), fld.params.R
    # the chord of the disc ‖x − x0‖ < R on the line: t with ‖a − x0 + t u‖ = R
    w = a - x0
    tc, disc = -np.dot(w, u) / L ** 2, (np.dot(w, u) / L ** 2) ** 2 - (np.dot(w, w) - R * R) / L ** 2
    if disc <= 0:
        return []
    t = tc + np.arange(-np.sqrt(disc), np.sqrt(disc), h / L)
    f = compiled_float(fld.g_only)
    fixed = [v.reshape(-1, 1) for v in fld.fixed]

    def phi(tt):
        x = a[None] + tt[:, None] * u[None]
        g = f([x.T] + fixed)[0]
        out = g[0] * u[0] + g[1] * u[1]
        return np.where(fld.outside_points(x) | ~np.isfinite(out), np.nan, out)

    v = phi(t)
    k = np.flatnonzero(np.isfinite(v[:-1]) & np.isfinite(v[1:]) & (np.sign(v[:-1]) * np.sign(v[1:]) < 0))
    lo, hi, vlo = t[k], t[k + 1], v[k]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        vm = phi(mid)
        left = np.sign(vm) == np.sign(vlo)
        lo, hi, vlo = np.where(left, mid, lo), np.where(left, hi, mid), np.where(left, vm, vlo)
    x = a[None] + (0.5 * (lo + hi))[:, None] * u[None]
    return list(x[np.linalg.norm(x - fld.goal, axis=1) > goal_radius])


def _pick(iv: I.Interval, r: int, k: int) -> I.Interval:
    return I.Interval(iv.lo[r, k:k + 1], iv.hi[r, k:k + 1], iv.bad[r, k:k + 1])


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




def _newton(fld: _Field, x: NDArray, goal_radius: float, iters: int = 60, tol: float = 1e-11,
            gates: tuple = (), stall: Optional[tuple] = None) -> list[NDArray]:
    """Levenberg–Marquardt steps on g from every row of x (Newton's step where it lowers ‖g‖,
    shorter and closer to −Hᵀg where it does not; steps ≤ 0.5 m, kept inside V_i's domain);
    returns the distinct converged points (‖g‖ ≤ tol, farther than goal_radius from the goal).
    gates: (steps, level) pairs: a start with ‖g‖ > level after that many steps stops (`_NEWTON_GATES`).
    stall: (from, over, ratio): from that many steps on, a start whose ‖g‖ is above ratio × its ‖g‖ ``over``
    steps before stops (`_NEWTON_STALL`)."""
    f = compiled_float(fld.f.f)
    fixed = [v.reshape(-1, 1) for v in fld.fixed]

    def gH(p):
        g, H = f([p.T] + fixed)
        return g.T, H.T  # (n, 2), (n, 4) column-major

    g, H = gH(x)
    ng = np.where(np.all(np.isfinite(g), 1), np.linalg.norm(g, axis=1), np.inf)
    mu = np.full(len(x), 1e-6)
    # the points still moving, compacted (a point that stops is written back to x, ng once)
    idx = np.arange(len(x))
    xa, ga, Ha, nga, mua = x, g, H, ng, mu
    w = 0 if stall is None else stall[1] + 1
    ring = np.empty((len(x), w))  # ‖g‖ of the last ``over`` + 1 steps (a row per point)
    for it in range(iters):
        # converged ones, and ones whose damping has run away, stop
        stop = (nga <= tol) | (mua > 1e6) | ~np.isfinite(nga)
        for steps, level in gates:
            if it >= steps:
                stop |= nga > level  # still far from any zero after that many steps
        if stall is not None:
            ring[:, it % w] = nga
            if it >= stall[0]:
                stop |= nga > stall[2] * ring[:, (it - stall[1]) % w]  # creeping, not converging
        if stop.any():
            # by index arrays (take): the rows a boolean mask would pick, in order, without its slow
            # path for two-dimensional arrays
            s, k = np.flatnonzero(stop), np.flatnonzero(~stop)
            x[idx[s]], ng[idx[s]] = xa.take(s, 0), nga.take(s)
            idx, xa, ga, Ha, nga, mua, ring = idx.take(k), xa.take(k, 0), ga.take(k, 0), Ha.take(k, 0), \
                nga.take(k), mua.take(k), ring.take(k, 0)
        if not len(idx):
            break
        xa, ga, Ha, nga, mua = _lm_step(fld, gH, xa, ga, Ha, nga, mua)
    x[idx], ng[idx] = xa, nga
    ok = (ng <= tol) & (np.linalg.norm(x - fld.goal, axis=1) > goal_radius)
    x = x[ok][np.argsort(ng[ok], kind="stable")]
    # distinct points: one per 1e-6 m cell of a grid (the smallest gradient first); two at most
    # 1e-6 m apart across a cell's edge are both kept: the same zero, merged when certified
    _, first = np.unique(np.floor(x / 1e-6), axis=0, return_index=True)
    return list(x[np.sort(first)])


def _lm_step(fld: _Field, gH, x, g, H, ng, mu):
    """One Levenberg–Marquardt step per point, kept where it lowers ‖g‖ (μ shrinks), else undone (μ grows):
    `lm.lm_step`, the compiled loops of `_lm_step_numpy`'s operations (the same numbers, bit for bit)."""
    p = fld.params
    C = np.vstack([fld.human.reshape(1, 2), fld.Y.reshape(-1, 2)])
    D = np.array([p.d_s_h] + [p.d_s] * len(fld.Y), float)
    return lm_step(gH, x, g, H, ng, mu, np.asarray(p.x0, float), p.R, C, D)


def _lm_step_numpy(fld: _Field, gH, x, g, H, ng, mu):
    """`_lm_step` one NumPy array operation at a time: the reference the compiled step is tested against."""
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
    ngn = np.where(np.all(np.isfinite(gn), 1) & ~fld.outside_points(xn), np.linalg.norm(gn, axis=1), np.inf)
    up = ngn < ng
    x, g, H, ng = np.where(up[:, None], xn, x), np.where(up[:, None], gn, g), np.where(up[:, None], Hn, H), \
        np.where(up, ngn, ng)
    mu = np.where(up, np.maximum(mu / 3.0, 1e-12), mu * 4.0)
    return x, g, H, ng, mu


def _cluster(cands: list[dict], radius: float = 0.5) -> list[dict]:
    """Uncertified candidates within ``radius`` of one another (a ring of nearly critical points)
    reported once: the one with the smallest gradient, with the count and extent of its cluster
    (in order of smallest gradient, a candidate joins the first cluster made with a member within radius)."""
    cands = sorted(cands, key=lambda c: c["gradient_norm"])
    if not cands:
        return []
    xs = np.asarray([c["centre"] for c in cands], float)
    label = np.full(len(xs), -1)
    heads: list[int] = []
    for k in range(len(xs)):
        seen = np.flatnonzero(label[:k] >= 0)
        near = seen[np.linalg.norm(xs[seen] - xs[k], axis=1) <= radius]
        if len(near):
            label[k] = label[near].min()  # the first cluster made that has a member within radius
        else:
            label[k] = len(heads)
            heads.append(k)
    out = []
    for c, h in enumerate(heads):
        m = xs[label == c]
        out.append({**cands[h], "count": int(len(m)), "extent": np.concatenate([m.min(0), m.max(0)]).tolist()})
    return out


def _candidates(fld: _Field, robot: int, field_name: str, xs: list[NDArray]) -> list[dict]:
    """Converged but uncertified zeros: where each is and its floating-point Hessian eigenvalues."""
    if not xs:
        return []
    X = np.asarray(xs, float)
    g, H = compiled_float(fld.f.f)([X.T] + [v.reshape(-1, 1) for v in fld.fixed])
    out = []
    for j, x in enumerate(X):
        Hm = H[:, j].reshape(2, 2, order="F")
        ev = np.linalg.eigvalsh(0.5 * (Hm + Hm.T))
        kind = "minimum" if ev.min() > 0 else "maximum" if ev.max() < 0 else "saddle"
        out.append({"robot": robot, "field": field_name, "human": fld.human.tolist(), "centre": x.tolist(),
                    "distance_to_goal": float(np.linalg.norm(x - fld.goal)),
                    "distance_to_human": float(np.linalg.norm(x - fld.human)), "type_float": kind,
                    "eigenvalues_float": ev.tolist(), "gradient_norm": float(np.linalg.norm(g[:, j])),
                    "why_uncertified": "Hessian nearly singular: no box x̃ ± r (r = 1e-11 … 1e-3 m) passes the "
                                       "Krawczyk test"})
    return out


def _certify_points(fld: _Field, robot: int, field_name: str, lo: NDArray, hi: NDArray) -> list[CriticalPoint]:
    """Tighten each unique zero's enclosure by X ← X ∩ K(X) and classify it by H over the result, for
    every box (rows of lo, hi) in one Krawczyk call per round: each box is
    tightened until its test fails or it shrinks by less than 10 % in both sides (at most 8 rounds),
    exactly as it would be alone (the interval evaluation is per box)."""
    lo, hi = np.array(lo, float).reshape(-1, 2), np.array(hi, float).reshape(-1, 2)
    if not len(lo):
        return []
    act = np.ones(len(lo), bool)
    for _ in range(8):
        a = np.flatnonzero(act)
        if not len(a):
            break
        _, unique, klo, khi, _ = _krawczyk(fld, lo[a], hi[a])
        stop = ~unique | np.all(khi - klo >= 0.9 * (hi[a] - lo[a]), axis=1)
        go = a[~stop]
        lo[go], hi[go] = klo[~stop], khi[~stop]
        act[a[stop]] = False
    _, H = fld(lo, hi)  # the Hessian over each final enclosure (what `_krawczyk` returns as H), for its type
    out = []
    for j in range(len(lo)):
        kind, det, tr = _classify(H, j)
        c = 0.5 * (lo[j] + hi[j])
        out.append(CriticalPoint(robot, field_name, fld.human.tolist(), np.concatenate([lo[j], hi[j]]).tolist(),
                                 c.tolist(), float(np.linalg.norm(c - fld.goal)), float(np.linalg.norm(c - fld.human)),
                                 kind, det, tr))
    return out


def _grid(params: BarrierParams, h: float) -> tuple[NDArray, NDArray]:
    x0 = np.asarray(params.x0, float)
    n = int(np.ceil(params.R / h))
    t = np.arange(-n, n) * h
    gx, gy = np.meshgrid(x0[0] + t, x0[1] + t, indexing="ij")
    lo = np.stack([gx.ravel(), gy.ravel()], 1)
    return lo, lo + h
