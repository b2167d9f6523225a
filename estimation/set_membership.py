r"""Set-membership estimator of the human's state: a certified set for (x_h, v_h) at every sample.

What the robots know (nothing probabilistic is used):
  * Assumption 1, per coordinate c ∈ {x, y}: every sensing robot i samples
    z_i = x_h,c + Δ_i with |Δ_i| ≤ Δ_p and w_i = v_h,c + Δ'_i with |Δ'_i| ≤ Δ_v, so the true
    state lies in the strips |x_h,c − z_i| ≤ Δ_p and |v_h,c − w_i| ≤ Δ_v of every sensing robot;
  * a bound a = accel_max on how much the human's velocity changes over one sample,
    ‖v_h(t) − v_h(s)‖ ≤ a·dt whenever |t − s| ≤ dt (the scenario key ``human.accel_max``).
    It holds for any path with ‖v̇_h‖ ≤ a, and for the scenario's piecewise-linear paths
    (waypoints, trajectory CSVs), whose velocity jumps at every corner, exactly when every
    velocity change inside any window of length dt is ≤ a·dt (`path_accel_needed`; the scenario
    loader refuses a set-membership run whose path needs more).  A bound on v̇ alone would be
    false for those paths: their acceleration is unbounded at the corners.

Motion model over one sample [t_k, t_k + dt], per coordinate (exact consequences of the bound):
within the window the velocity stays in an interval of width w = a·dt that holds v_k, v_{k+1}
and the mean velocity m = (x_{k+1} − x_k)/dt, so with d₁ = m − v_k and Δv = v_{k+1} − v_k

    (x, v)_{k+1} = A (x, v)_k + (dt·d₁, Δv),   A = [[1, dt], [0, 1]],
    (d₁, Δv) ∈ H = {|d₁| ≤ w, |Δv| ≤ w, |d₁ − Δv| ≤ w}   (a hexagon; every point of it is the
    (d₁, Δv) of an admissible path: a jump at the start, at the end, or out and back).

The set of coordinate c is a convex polygon P_c in the (x_c, v_c) plane, kept exactly (up to
``max_vertices``, below):

    reset:   P = the rectangle ∩_i strips of the first samples;
    predict: P ← A P ⊕ (dt·d₁, Δv)(H)      (Minkowski sum of convex polygons, by edge merging);
    correct: P ← P ∩ strips of every robot that sampled the human this step.

x and y are kept as two independent polygons: the ‖·‖ bound on the velocity change is used
through its per-coordinate consequence |Δv_c| ≤ a·dt (an outer bound; the noise is already
per coordinate).  The position set is then exactly the box [lo_x, hi_x] × [lo_y, hi_y] of the
polygons' projections; its centre is the estimate and

    e_x(t) = sqrt(((hi_x − lo_x)/2)² + ((hi_y − lo_y)/2)²),  e_v(t) likewise from the v ranges,

the largest distance from the centre to a point of the set (attained at a corner of the box).
They hold at every sample with no probability attached, shrink as more robots sense the
human (each adds strips), and grow by the motion bound when nobody does (only predictions).
Between samples the stack extrapolates x̂_h + v̂_h s, 0 ≤ s ≤ dt; `hold_bounds` gives the
radius that covers that whole interval: per coordinate max over P of |(x − x̂) + (v − v̂) s|
(convex in s, so its maximum on [0, dt] sits at an end) plus the drift a·dt·s of the velocity.

Every robot receives every sensing robot's sample within the step (the information exchanged
over the connected graph of Assumption 2), so all robots hold the same set; `position` and
`velocity` give that centre to each robot.

Floating point: strips are widened by STRIP_SLACK·(1 + |z|) (3e-11 m at 30 m from the origin
scale) so that a true state on a strip's edge is not cut off by rounding.  A polygon above
``max_vertices`` vertices (only after many samples without a sensing robot: each prediction
adds up to 6) is enlarged to fewer by removing, one at a time, the edge whose removal (its
neighbours extended to meet) adds the least area: an outer approximation, so still certified.
Bad data: if the strips of a step leave nothing of the predicted set, the assumptions were
broken (a sample outside ±Δ, a velocity change above a·dt, a clock error).  The documented
reaction: the set restarts from that step's samples alone (their strips' intersection, or
their hull if the samples contradict each other), ``consistent`` is False for that step and
``inconsistencies`` counts such steps; the runtime monitor reports them.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import SetMembershipConfig

STRIP_SLACK = 1e-12
_TWO_PI = 2.0 * math.pi
_AXES = np.eye(2)


def _cross(a: NDArray, b: NDArray) -> NDArray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _shift(a: NDArray, k: int) -> NDArray:
    """np.roll(a, -k, axis=0) for k ∈ {−1, 1, 2} (the next k-th vertex), without np.roll's
    overhead (it dominates the update at these sizes)."""
    return np.concatenate([a[k:], a[:k]])


def convex_hull(points: ArrayLike, tol: float = 0.0) -> NDArray[np.float64]:
    """Vertices of the convex hull of 2-D points, counter-clockwise, collinear points dropped
    (Andrew's monotone chain).  A segment comes back as its 2 ends, a point as 1 row."""
    pts = np.unique(np.asarray(points, float).reshape(-1, 2), axis=0)
    if len(pts) <= 2:
        return pts

    def chain(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-1] - out[-2], p - out[-2]) <= tol:
                out.pop()
            out.append(p)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) else pts[:1]


def _from_lowest(P: NDArray) -> NDArray:
    """The same CCW polygon started at its lowest (then leftmost) vertex."""
    k = int(np.lexsort((P[:, 0], P[:, 1]))[0])
    return np.roll(P, -k, axis=0)


def minkowski_sum(P: NDArray, Q: NDArray) -> NDArray[np.float64]:
    """P ⊕ Q of two convex CCW polygons (points and segments included) by merging their edge
    vectors in angle order from the sum of their lowest vertices: O(n + m), no hull."""
    P, Q = _from_lowest(P), _from_lowest(Q)
    edges = [np.diff(np.vstack([R, R[:1]]), axis=0) for R in (P, Q) if len(R) > 1]
    if not edges:
        return P + Q
    e = np.vstack(edges)
    e = e[np.abs(e).sum(axis=1) > 0.0]
    angle = np.mod(np.arctan2(e[:, 1], e[:, 0]), _TWO_PI)
    e = e[np.argsort(angle, kind="stable")]
    out = P[0] + Q[0] + np.vstack([np.zeros(2), np.cumsum(e, axis=0)[:-1]])
    return _drop_collinear(out)


def _drop_collinear(P: NDArray) -> NDArray:
    """Remove repeated vertices, then vertices that do not turn left (collinear, or inward by
    rounding), of a CCW polygon: removing them can only enlarge it, never cut a point off."""
    if len(P) <= 2:
        return P
    step = np.abs(P - _shift(P, -1)).sum(axis=1)
    P = P[step > 0.0] if (step > 0.0).any() else P[:1]
    if len(P) <= 2:
        return P
    turn = _cross(P - _shift(P, -1), _shift(P, 1) - P)
    keep = turn > 0.0
    if keep.sum() < 3:  # a (near) segment: its two extreme points
        d = P - P.mean(axis=0)
        t = d @ d[np.argmax(np.abs(d).sum(axis=1))]
        return P[[int(np.argmin(t)), int(np.argmax(t))]] if np.ptp(t) > 0 else P[:1]
    return P[keep]


def clip(P: NDArray, normal: NDArray, bound: float, tidy: bool = True) -> NDArray[np.float64]:
    """P ∩ {z: normal·z ≤ bound} for a convex CCW polygon (Sutherland–Hodgman, one half-plane);
    an empty (0, 2) array when nothing is left.  tidy=False keeps repeated vertices (for a
    chain of clips tidied once at its end)."""
    if len(P) == 0:
        return P
    s = P @ normal - bound
    inside = s <= 0.0
    if inside.all():
        return P
    if not inside.any():
        return np.zeros((0, 2))
    nxt, s_next = _shift(P, 1), _shift(s, 1)
    cross = (s * s_next) < 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(cross, s / (s - s_next), 0.0)
    cut = P + t[:, None] * (nxt - P)
    pts = np.stack([P, cut], axis=1).reshape(-1, 2)
    keep = np.stack([inside, cross], axis=1).reshape(-1)
    return _drop_collinear(pts[keep]) if tidy else pts[keep]


def reduce_vertices(P: NDArray, max_vertices: int) -> NDArray[np.float64]:
    """An outer polygon with ≤ max_vertices vertices: repeatedly remove the edge whose two
    neighbouring edges, extended to meet, add the least area (the result contains P)."""
    P = P.copy()
    while len(P) > max_vertices:
        prev, nxt, nxt2 = _shift(P, -1), _shift(P, 1), _shift(P, 2)
        e_in, e_out, edge = P - prev, nxt2 - nxt, nxt - P        # edge i runs P[i] → P[i+1]
        den = _cross(e_in, e_out)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = _cross(edge, e_out) / den
        ok = (den > 0.0) & (t >= 0.0)
        meet = P + t[:, None] * e_in
        area = np.where(ok, 0.5 * np.abs(_cross(meet - P, edge)), np.inf)
        i = int(np.argmin(area))
        if not np.isfinite(area[i]):
            break  # cannot happen for a convex polygon with > 4 vertices; kept as a guard
        P[i] = meet[i]
        P = np.delete(P, (i + 1) % len(P), axis=0)
    return P


def motion_set(accel_max: float, dt: float) -> NDArray[np.float64]:
    """(dt·d₁, Δv)(H): the hexagon the motion bound adds to a coordinate's (x, v) set over dt."""
    w = accel_max * dt
    H = np.array([[w, w], [0.0, w], [-w, 0.0], [-w, -w], [0.0, -w], [w, 0.0]])
    return convex_hull(H * np.array([dt, 1.0]))


def path_accel_needed(times: ArrayLike, points: ArrayLike, dt: float) -> tuple[float, float]:
    """(a, t): the smallest accel_max a piecewise-linear path (knots (t_k, p_k), at rest before
    the first and after the last) satisfies at sampling period dt, and the time of the window
    that needs it: max ‖v_a − v_b‖/dt over the pieces a, b that meet a common window of length dt."""
    ts, ps = np.asarray(times, float), np.asarray(points, float).reshape(-1, 2)
    if len(ts) < 2:
        return 0.0, float(ts[0]) if len(ts) else 0.0
    v = np.vstack([np.zeros(2), np.diff(ps, axis=0) / np.diff(ts)[:, None], np.zeros(2)])
    start = np.r_[-np.inf, ts]          # piece j runs from start[j] to end[j]
    end = np.r_[ts, np.inf]
    best, when = 0.0, float(ts[0])
    for a in range(len(v) - 1):
        b_last = int(np.searchsorted(start, end[a] + dt, side="right"))  # pieces starting within dt of a's end
        jumps = np.linalg.norm(v[a + 1:b_last] - v[a], axis=1)
        if len(jumps) and jumps.max() > best:
            best, when = float(jumps.max()), float(end[a])
    return best / dt, when


def a_priori_bounds(delta_p: float, delta_v: float, accel_max: float, dt: float) -> tuple[float, float]:
    """(e_x, e_v) that hold before any data, while some robot senses the human at every sample:
    the set lies in the latest sample's ±Δ box, so per coordinate |x − x̂| ≤ Δ_p, |v − v̂| ≤ Δ_v,
    and over the hold of one dt the extrapolated estimate adds Δ_v·dt + a·dt² and the velocity
    a·dt (`hold_bounds`): e_x = √2·(Δ_p + Δ_v·dt + a·dt²), e_v = √2·(Δ_v + a·dt)."""
    return (math.sqrt(2.0) * (delta_p + delta_v * dt + accel_max * dt * dt),
            math.sqrt(2.0) * (delta_v + accel_max * dt))


class SetMembershipEstimator:
    """Certified set of (x_h, v_h) from every sensing robot's ±Δ_p, ±Δ_v samples and the motion
    bound accel_max (module docstring).  Same interface as the other human estimators."""

    def __init__(self, n_robots: int, config: SetMembershipConfig):
        self.n = int(n_robots)
        self.config = config
        self.polygons = [np.zeros((0, 2)), np.zeros((0, 2))]
        self.consistent = True
        self.inconsistencies = 0
        self.sensing = 0
        self.dt: Optional[float] = None

    # -- the set ------------------------------------------------------------------------
    @property
    def polygons(self) -> list[NDArray[np.float64]]:
        """The (x, v) polygons of the x and y coordinates (CCW vertices)."""
        return self._polygons

    @polygons.setter
    def polygons(self, value: list[NDArray[np.float64]]) -> None:
        # the projections and the centre are read at every substep: computed once per set
        self._polygons = list(value)
        if all(len(P) for P in self._polygons):
            self._r = np.array([[P[:, 0].min(), P[:, 0].max(), P[:, 1].min(), P[:, 1].max()] for P in self._polygons])
        else:
            self._r = np.full((2, 4), np.nan)
        self._centre = 0.5 * (self._r[:, 0] + self._r[:, 1]), 0.5 * (self._r[:, 2] + self._r[:, 3])

    def _ranges(self) -> NDArray[np.float64]:
        """[[lo_x, hi_x, lo_vx, hi_vx], [lo_y, …]]: each polygon's projections."""
        return self._r

    @property
    def centre(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(x̂_h, v̂_h): the centre of the set's position box and of its velocity box."""
        return self._centre[0].copy(), self._centre[1].copy()

    @property
    def position(self) -> NDArray[np.float64]:
        return np.broadcast_to(self._centre[0], (self.n, 2)).copy()

    @property
    def velocity(self) -> NDArray[np.float64]:
        return np.broadcast_to(self._centre[1], (self.n, 2)).copy()

    def bounds(self) -> tuple[float, float]:
        """(e_x, e_v) at the last sample: the largest distance from the centre to the set."""
        r = self._ranges()
        return float(0.5 * np.hypot(*(r[:, 1] - r[:, 0]))), float(0.5 * np.hypot(*(r[:, 3] - r[:, 2])))

    def hold_bounds(self, hold: float) -> tuple[float, float]:
        """(e_x, e_v) valid over the next ``hold`` seconds for the extrapolated estimate
        x̂_h + v̂_h s, v̂_h (0 ≤ s ≤ hold ≤ dt): see the module docstring."""
        drift = self.config.accel_max * hold  # the velocity may change by up to a·s over the hold s
        xc, vc = self.centre
        rx, rv = [], []
        for c, P in enumerate(self.polygons):
            d = P - np.array([xc[c], vc[c]])
            ends = [np.abs(d[:, 0] + d[:, 1] * s).max() for s in (0.0, hold)]
            rx.append(max(ends) + drift * hold)
            rv.append(np.abs(d[:, 1]).max() + drift)
        return float(math.hypot(*rx)), float(math.hypot(*rv))

    def error_bounds(self) -> tuple[float, float]:
        """(e_x, e_v) the law and the QP use after this sample, both over the hold of one sample
        period — the configured dt, the time to the next sample, not the gap before this one (a
        flight that dropped ticks has already grown the set over that gap in `update`).  e_v over
        the hold, not at the sample: the QP's velocity ball is used until the next sample, and a
        corner of the human's path in between changes v_h by up to accel_max·dt per coordinate
        (its radius at the sample was exceeded up to 28× right after the corners)."""
        hold = self.config.dt if self.config.dt > 0 else (self.dt or 0.0)
        return self.hold_bounds(hold)

    # -- samples ------------------------------------------------------------------------
    def _strips(self, meas: NDArray, delta: float) -> Optional[tuple[NDArray, NDArray]]:
        """(lo, hi) per coordinate of the intersection of the finite samples' strips (None: no sample)."""
        ok = np.all(np.isfinite(meas), axis=1)
        if not ok.any():
            return None
        z = meas[ok]
        slack = STRIP_SLACK * (1.0 + np.abs(z).max(axis=0))
        return z.max(axis=0) - delta - slack, z.min(axis=0) + delta + slack

    def _samples(self, pos_meas: ArrayLike, vel_meas: ArrayLike):
        pos, vel = (np.asarray(a, float) for a in (pos_meas, vel_meas))
        for name, a in (("pos_meas", pos), ("vel_meas", vel)):
            if a.shape != (self.n, 2):
                raise ValueError(f"{name}: shape {a.shape}, expected ({self.n}, 2)")
        self.sensing = int(np.sum(np.all(np.isfinite(pos), axis=1)))
        return (self._strips(pos, self.config.delta_p), self._strips(vel, self.config.delta_v),
                pos, vel)

    def _restart(self, pos: NDArray, vel: NDArray) -> bool:
        """The set from this step's samples alone (a channel nobody sampled keeps the current
        set's range); False when the samples contradict each other (then their hull: ± Δ
        around the extreme samples)."""
        boxes, agree = [], True
        for k, (meas, delta) in enumerate(((pos, self.config.delta_p), (vel, self.config.delta_v))):
            ok = np.all(np.isfinite(meas), axis=1)
            if not ok.any():
                if not len(self.polygons[0]):
                    raise ValueError("no robot has a finite sample of the human's position and velocity; "
                                     "nothing to start the set from")
                r = self._ranges()
                boxes.append((r[:, 2 * k], r[:, 2 * k + 1]))
                continue
            lo, hi = self._strips(meas, delta)
            if np.any(lo > hi):
                agree = False
                z = meas[ok]
                lo, hi = z.min(axis=0) - delta, z.max(axis=0) + delta
            boxes.append((lo, hi))
        (xlo, xhi), (vlo, vhi) = boxes
        self.polygons = [convex_hull([[xlo[c], vlo[c]], [xhi[c], vlo[c]], [xhi[c], vhi[c]], [xlo[c], vhi[c]]])
                         for c in range(2)]
        return agree

    def reset(self, pos_meas: ArrayLike, vel_meas: ArrayLike, robot_positions: ArrayLike) -> None:
        """The first set: the rectangle of the first samples' strips."""
        _, _, pos, vel = self._samples(pos_meas, vel_meas)
        self.consistent = self._restart(pos, vel)
        self.inconsistencies = 0 if self.consistent else 1

    def update(self, pos_meas: ArrayLike, vel_meas: ArrayLike, robot_positions: ArrayLike, dt: float) -> None:
        """Predict over dt with the motion bound, then intersect with this step's strips."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r}: must be a finite number > 0")
        self.dt = float(dt)
        xs, vs, pos, vel = self._samples(pos_meas, vel_meas)
        H = motion_set(self.config.accel_max, dt)
        A = np.array([[1.0, dt], [0.0, 1.0]])
        new = []
        for c, P in enumerate(self.polygons):
            Q = minkowski_sum(P @ A.T, H)
            for strips, axis in ((xs, 0), (vs, 1)):
                if strips is not None:
                    n = _AXES[axis]
                    Q = clip(clip(Q, n, strips[1][c], tidy=False), -n, -strips[0][c], tidy=False)
            Q = _drop_collinear(Q)
            new.append(reduce_vertices(Q, self.config.max_vertices) if len(Q) else Q)
        self.consistent = all(len(Q) for Q in new)
        if self.consistent:
            self.polygons = new
        else:
            self.inconsistencies += 1
            self.polygons = [minkowski_sum(P @ A.T, H) for P in self.polygons]  # the prediction, for a lost channel
            self._restart(pos, vel)
