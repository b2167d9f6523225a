"""The full time derivative of V_i along the closed loop, built once in CasADi.

The paper's (16) and (28) differentiate V_i only through x_i and the goal x_id, and
then use ∇_{x_id}V_i = −∇_{x_i}V_i.  Here V_i is the function of safety.barriers
(2)–(14) of the *true* state X = (x_i, x_h, neighbours x_j) with the parameters P_V,
and along the closed loop

    V̇_i = ∇_{x_i}V_i·u_i + ∇_{x_h}V_i·v_h + Σ_j ∇_{x_j}V_i·ẋ_j,

with u_i the law (27) (or (15)) evaluated at the estimates X̂ with the law's parameters
P_law, v̂_h = v_h + ε_v, and ẋ_j = v_h for neighbours that follow the human (they sit at
their goals x_h + d_j), 0 for neighbours that stand still.  Writing
g = ∇_{x_i}V_i|_X, ĝ = ∇_{x_i}V_i|_X̂ and s = g + ∇_{x_h}V_i + follow·Σ_j ∇_{x_j}V_i,

    V̇_i = −g·ĝ + s·v_h + g·ε_v  ≤  W := −g·ĝ + v_max‖s‖ + e_v‖g‖,

with equality for the worst v_h (‖v_h‖ = v_max along s) and the worst ε_v.  W is what
the verifier bounds.  s = 0 is exactly the paper's identity (for every v_h); it fails
in general because V_i0 depends on x0 and the collision terms on ‖x_id − x_j‖.

V_i is re-assembled from safety.barriers' terms as V = 1 − 1/(1 + S^{1/δ}),
S = Σ_k |t_k|^δ: the same number as (13)–(14) (each t_k ≥ 0, and v/(1+v) =
1 − 1/(1+v)), written so that each quantity occurs once, which keeps interval
enclosures tight.  A test pins it to `safety.barriers.barrier_function`.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple, Optional

import casadi as ca

from safety.barriers import PARAM_NAMES, _norm, connectivity_term, symbolic_barrier


def _function(name: str, ins: list, outs: list, names_in: Optional[list] = None,
              names_out: Optional[list] = None) -> ca.Function:
    """ca.Function with common subexpressions merged (CasADi's ``cse``): an expression built twice (g inside
    its own Jacobian, the bump inside every term's derivative, ĝ beside g) becomes one instruction, whose
    value it is wherever it occurs.  The numbers are the same, bit for bit, in floating point and in the
    interval evaluators (each instruction's result is a function of its operands alone); the instruction
    lists are shorter (the clamped closed loop of three neighbours 6738 → 3604 instructions).  Only where
    the evaluators run many points (the verifier's, the worst case's, the critical points' and the
    counterexample search's Functions); the plain V, F, values and terms keep CasADi's own graph (ipopt's
    sphere bounds differentiate V, and a merged graph moved its floating-point optimum in the last digits)."""
    opts = {"cse": True}
    if names_in is None:
        return ca.Function(name, ins, outs, opts)
    return ca.Function(name, ins, outs, names_in, names_out, opts)


class BarrierExpr(NamedTuple):
    x: ca.SX
    human: ca.SX
    offset: ca.SX
    neighbours: ca.SX
    params: ca.SX
    terms: list
    V: ca.SX
    lower: Optional[ca.SX] = None  # the clamps of `interval_friendly_barrier(clamped=True)`
    x_grads: Optional[list] = None  # explicit ∇_{x_i} of each term (None: by differentiation)


def n_clamps(K: int) -> int:
    """Number of log arguments of V_i with K neighbours (`interval_friendly_barrier`'s ``lower``)."""
    return 4 + 2 * K


def _log_of(c: ca.SX, lower) -> ca.SX:
    return ca.log(c) if lower is None else ca.log(ca.fmax(c, lower))


def smooth_bump(d: ca.SX, R_z: ca.SX, R_s: ca.SX) -> ca.SX:
    """σ(d) of the bump between (11) and (12) in factored form (1 − τ)²(1 + 2τ),
    τ = (d − R_z)/(R_s − R_z): the unique C¹ cubic with σ(R_z) = 1, σ(R_s) = 0 and zero
    slope at both ends, i.e. the same polynomial as safety.barriers.bump_expr's
    A d³ + B d² + C d + D (a test pins them).  The expanded form cancels badly in
    interval arithmetic (terms of size ~10 summing to ~0.1); this one does not."""
    tau = (d - R_z) / (R_s - R_z)
    return ca.if_else(d <= R_z, 1.0, ca.if_else(d >= R_s, 0.0, (1.0 - tau) ** 2 * (1.0 + 2.0 * tau)))


def collision_term(x: ca.SX, xd: ca.SX, y: ca.SX, d_s: ca.SX, R_z: ca.SX, R_s: ca.SX,
                   lower: Optional[tuple] = None) -> ca.SX:
    """V_ij = σ_ij·q_ij² of (8)–(12), as safety.barriers.collision_term but with `smooth_bump`.
    ``lower`` = (L_x, L_d): c_x and c_d enter their logarithms as max(c, L) (see
    `interval_friendly_barrier`)."""
    Lx, Ld = (None, None) if lower is None else lower
    diff = x - y
    c_x = ca.dot(diff, diff) - d_s**2  # (8)
    dist = ca.sqrt(ca.dot(diff, diff))
    c_d = ca.dot(xd - y, xd - y) - d_s**2
    q = -_log_of(c_x, Lx) + _log_of(c_d, Ld)  # (9)–(10)
    return ca.if_else(dist < R_s, smooth_bump(dist, R_z, R_s) * q**2, 0.0)  # (11)–(12)


def clamped_connectivity_term(x: ca.SX, xd: ca.SX, R: ca.SX, x0: ca.SX, Lx: ca.SX, Ld: ca.SX) -> ca.SX:
    """safety.barriers.connectivity_term (V_i0 = r_i0² of (2)–(7)) with c_i0(x_i) = R − ‖x_i − x0‖
    entering (3) as max(c, L_x), and c_i0(x_id) entering (3) and (5) as max(c, L_d)."""
    rx, rd = _norm(x - x0), _norm(xd - x0)
    cd = ca.fmax(R - rd, Ld)
    b_x = -ca.log(ca.fmax(R - rx, Lx))  # (3)
    b_d = -ca.log(cd)
    grad_b_d = (xd - x0) / (rd * cd)  # (5)
    r = b_x - b_d - ca.dot(grad_b_d, x - xd)  # (4)
    return r**2  # (7)


def clamped_connectivity_gradient(x: ca.SX, xd: ca.SX, R: ca.SX, x0: ca.SX, Lx: ca.SX, Ld: ca.SX) -> ca.SX:
    """∇_{x_i} of `clamped_connectivity_term` written for intervals: 2 r ∇r with (3)–(5)
    ∇r = u/max(c_i0(x_i), L_x) − ∇b_d, u = (x_i − x0)/‖x_i − x0‖ clamped to [−1, 1] componentwise.

    The same number as the derivative wherever c_i0(x_i) ≥ L_x (every admissible state; |u_k| < 1
    always, so the clamp never acts at a point), but over a box that holds the workspace centre x0
    the quotient (x_i − x0)/‖x_i − x0‖ alone has no useful enclosure: ‖x_i − x0‖ reaches down to
    the norm's ε = 10⁻¹², which made the worst case's upper bound 10¹⁰–10¹⁹ at the task
    positions (the region holds x0 when the human is away from it); clamped, it stays in [−1, 1]."""
    dv = x - x0
    rx, rd = _norm(dv), _norm(xd - x0)
    u = ca.fmin(ca.fmax(dv / rx, -1.0), 1.0)
    cx, cd = ca.fmax(R - rx, Lx), ca.fmax(R - rd, Ld)
    grad_b_d = (xd - x0) / (rd * cd)  # (5)
    r = -ca.log(cx) + ca.log(cd) - ca.dot(grad_b_d, x - xd)  # (4)
    return 2.0 * r * (u / cx - grad_b_d)


def interval_friendly_barrier(K: int, delta: float, clamped: bool = False) -> BarrierExpr:
    """V_i (14) with K neighbour slots (all used): the symbols of safety.barriers.symbolic_barrier,
    its connectivity term (2)–(7), and the collision terms (8)–(12) with `smooth_bump`.

    clamped: every argument c of a logarithm of (3) and (9)–(10) enters it as max(c, L) with L
    the symbol ``lower`` (`n_clamps(K)` entries: c_i0(x_i), c_i0(x_id), then c_x and c_d of the
    human, then of each neighbour).  Wherever c ≥ L this is V_i itself.  The interval verifier
    passes, per box, lower bounds of each c over every *admissible* state (error discs, not the
    squares that cover them), so the clamped function equals V_i at every admissible point of
    the box and its enclosure stays bounded where a square's corners alone reach a barrier's
    singularity (e.g. the goal estimate x̂_h + d_i and a neighbour's estimate, each in a disc:
    ‖x̂_id − x̂_j‖ ≥ ‖x_id − x_j‖ − e_x − ρ₁ > d_s, but not over the squares)."""
    s = symbolic_barrier(K, delta)
    P = s.params
    R, x0, d_s, d_s_h, R_z, R_s = P[0], P[1:3], P[3], P[4], P[5], P[6]
    xd = s.human + s.offset  # (6)
    L = ca.SX.sym("lower", n_clamps(K)) if clamped else None
    if clamped:
        terms = [clamped_connectivity_term(s.x, xd, R, x0, L[0], L[1]),
                 collision_term(s.x, xd, s.human, d_s_h, R_z, R_s, (L[2], L[3]))]
    else:
        terms = [connectivity_term(s.x, xd, R, x0), collision_term(s.x, xd, s.human, d_s_h, R_z, R_s)]
    for k in range(K):
        terms.append(collision_term(s.x, xd, s.neighbours[:, k], d_s, R_z, R_s,
                                    (L[4 + 2 * k], L[5 + 2 * k]) if clamped else None))
    S = 0
    for t in terms:
        S = S + ca.fabs(t) ** float(delta)
    v = S ** (1.0 / float(delta))
    V = 1.0 - 1.0 / (1.0 + v)
    x_grads = [clamped_connectivity_gradient(s.x, xd, R, x0, L[0], L[1])] + [None] * (len(terms) - 1) \
        if clamped else None
    return BarrierExpr(s.x, s.human, s.offset, s.neighbours, s.params, terms, V, L, x_grads)


def structured_gradient(b: BarrierExpr, delta: float, wrt: list) -> ca.SX:
    """Σ over `wrt` of ∇V_i, by the chain rule through (13)–(14) written for intervals.

    ∇V = (1 + v)⁻² Σ_k q_k^{(δ−1)/δ} ∇t_k with q_k = t_k^δ / S, the share of term k.
    q_k is written as exactly 1 where every other term is exactly 0 (beyond R_s of
    everything, which is most of the workspace), so an interval enclosure there carries
    no dependency between t_k^δ and S; elsewhere q_k = t_k^δ/S.  |t_k| stands for t_k
    (≥ 0) so that no interval of t_k^δ goes below 0; its derivative sign(t_k) needs
    no division, unlike that of fmax.  The same numbers as ca.gradient(V) wherever S > 0 (a test pins it).
    """
    tp = [ca.fabs(t) ** float(delta) for t in b.terms]
    S = sum(tp[1:], tp[0])
    v = S ** (1.0 / float(delta))
    out = 0
    for k, t in enumerate(b.terms):
        rest = sum((tp[m] for m in range(len(tp)) if m != k), ca.SX(0))
        # q_k^{(δ−1)/δ} written as |t_k|^{δ−1}·S^{−(δ−1)/δ}, finite derivative at t_k = 0, and
        # capped at 1, its true maximum (t_k^δ ≤ S)
        w = ca.if_else(rest == 0, 1.0, ca.fmin(ca.fabs(t) ** (float(delta) - 1.0)
                                            * S ** (-(float(delta) - 1.0) / float(delta)), 1.0))
        explicit = b.x_grads[k] if b.x_grads is not None else None
        grad = sum((explicit if explicit is not None and w_ is b.x else ca.gradient(t, w_) for w_ in wrt),
                   ca.SX.zeros(2))
        # a term that is exactly 0 (a collision term beyond R_s) contributes exactly 0: said so, or its
        # weight's S^{−(δ−1)/δ} times 0 is undefined over a box where S's enclosure reaches 0 (the
        # connectivity term's r² near 0), and the enclosure of ∇V_i with it (w·∇t_k = 0 wherever t_k = 0:
        # t_k = σq² and its gradient σ·2q∇q + σ′q² vanish together, σ being C¹ with σ(R_s) = σ′(R_s) = 0)
        out = out + (w * grad if k == 0 else ca.if_else(ca.fabs(t) == 0, ca.SX.zeros(2), w * grad))
    return out / (1.0 + v) ** 2


class ClosedLoop(NamedTuple):
    """CasADi Functions of the closed loop for one robot with K neighbours.

    ``F(x, x_h, d, Y, xhat, xhhat, Yhat, P_V, P_law, follow) -> (g, Jg, ghat, Jghat, s, Js)``:
    g, ĝ, s as in the module doc (2×1 each) with their Jacobians ∂g/∂x_i, ∂s/∂x_i (2×2)
    and ∂ĝ/∂(x̂_i, x̂_h, Ŷ) (2×(4+2K)), for mean-value enclosures.  ``V`` gives (V_i, ∇_{x_i}V_i) at the
    true state with P_V; ``terms`` gives each term with its gradients w.r.t. x_i and
    x_id, for testing the paper's identity.  ``Fc`` and ``values_c`` are F and ``values`` built
    from the clamped V_i (`interval_friendly_barrier(clamped=True)`) with two more inputs, the
    lower bounds L (true state) and L̂ (estimates) of the logarithms' arguments: the interval
    verifier's functions.
    """

    K: int
    F: ca.Function
    V: ca.Function
    terms: ca.Function
    values: ca.Function
    W: ca.Function
    hessian: ca.Function
    Fc: Optional[ca.Function] = None
    values_c: Optional[ca.Function] = None
    exact: Optional[ca.Function] = None
    exact_values: Optional[ca.Function] = None
    exact_rest: Optional[ca.Function] = None
    exact_rest_values: Optional[ca.Function] = None


def _fields(true: BarrierExpr, est: BarrierExpr, delta: float, K: int, follow: ca.SX):
    """g, ĝ, s (module doc) and their Jacobians for mean-value enclosures (g and s in x_i, ĝ in
    (x̂_i, x̂_h, Ŷ)); ĝ with the law's offset replaced by the true d_i."""
    g = structured_gradient(true, delta, [true.x])
    ghat = structured_gradient(est, delta, [est.x])
    # s: the derivative along a common translation of x_i, x_h and (if they follow) the x_j
    s = structured_gradient(true, delta, [true.x, true.human])
    if K:
        Ysum = ca.SX.sym("Ysum", 2)  # d/dε of V(Y + ε·[1…1]) = Σ_j ∇_{x_j}V
        sY = structured_gradient(true._replace(terms=[ca.substitute(t, true.neighbours, true.neighbours
                                                                    + ca.repmat(Ysum, 1, K)) for t in true.terms]),
                                 delta, [Ysum])
        s = s + follow * ca.substitute(sY, Ysum, ca.DM.zeros(2))
    Yhv = ca.vec(est.neighbours)
    # Jacobians for mean-value enclosures: g and s vary with x_i only (x_h and the x_j
    # are points), ĝ with (x̂_i, x̂_h, Ŷ)
    Jg = ca.jacobian(g, true.x)
    Js = ca.jacobian(s, true.x)
    zhat = [est.x, est.human, Yhv] if K else [est.x, est.human]
    Jgh = ca.jacobian(ghat, ca.vertcat(*zhat))
    # the law uses the same offset d_i as the true goal
    ghat, Jgh = (ca.substitute(e, est.offset, true.offset) for e in (ghat, Jgh))
    return g, Jg, ghat, Jgh, s, Js


@lru_cache(maxsize=16)
def closed_loop(K: int, delta: float) -> ClosedLoop:
    true = interval_friendly_barrier(K, delta)
    est = interval_friendly_barrier(K, delta)
    PL = est.params
    follow = ca.SX.sym("follow")
    g, Jg, ghat, Jgh, s, Js = _fields(true, est, delta, K, follow)
    Yv = ca.vec(true.neighbours)
    Yhv = ca.vec(est.neighbours)
    names_in = ["x", "x_h", "d", "Y", "xhat", "xhhat", "Yhat", "P_V", "P_law", "follow"]
    F = ca.Function(
        f"closed_loop_K{K}",
        [true.x, true.human, true.offset, Yv, est.x, est.human, Yhv, true.params, PL, follow],
        [ca.densify(e) for e in (g, Jg, ghat, Jgh, s, Js)], names_in, ["g", "Jg", "ghat", "Jghat", "s", "Js"],
    )
    Vf = ca.Function(f"V_K{K}", [true.x, true.human, true.offset, Yv, true.params], [true.V, g],
                     ["x", "x_h", "d", "Y", "P"], ["V", "g"])
    rows = []
    for t in true.terms:
        # ∇_{x_id} t: x_id enters only through d_i (x_h also enters the human term as its centre)
        rows.append(ca.vertcat(t, ca.gradient(t, true.x), ca.gradient(t, true.offset)))
    T = ca.Function(f"terms_K{K}", [true.x, true.human, true.offset, Yv, true.params], [ca.horzcat(*rows)],
                    ["x", "x_h", "d", "Y", "P"], ["terms"])
    values = ca.Function(f"closed_loop_values_K{K}",
                         [true.x, true.human, true.offset, Yv, est.x, est.human, Yhv, true.params, PL, follow],
                         [ca.densify(e) for e in (g, ghat, s)], names_in, ["g", "ghat", "s"])
    # the interval verifier's functions: the same with every logarithm's argument clamped
    tc, ec = interval_friendly_barrier(K, delta, clamped=True), interval_friendly_barrier(K, delta, clamped=True)
    fc = ca.SX.sym("follow")
    gc, Jgc, ghc, Jghc, sc, Jsc = _fields(tc, ec, delta, K, fc)
    ins_c = [tc.x, tc.human, tc.offset, ca.vec(tc.neighbours), ec.x, ec.human, ca.vec(ec.neighbours), tc.params,
             ec.params, fc, tc.lower, ec.lower]
    Fc = _function(f"closed_loop_clamped_K{K}", ins_c, [ca.densify(e) for e in (gc, Jgc, ghc, Jghc, sc, Jsc)],
                     names_in + ["L", "Lhat"], ["g", "Jg", "ghat", "Jghat", "s", "Js"])
    values_c = _function(f"closed_loop_values_clamped_K{K}", ins_c, [ca.densify(e) for e in (gc, ghc, sc)],
                           names_in + ["L", "Lhat"], ["g", "ghat", "s"])
    # without estimation errors (x̂ = x, the law's parameters V's own) ĝ = g: g, s and their
    # Jacobians suffice (`exact`), and g alone with the human at rest (`exact_rest`)
    ins_e = [tc.x, tc.human, tc.offset, ca.vec(tc.neighbours), tc.params, fc, tc.lower]
    names_e = ["x", "x_h", "d", "Y", "P_V", "follow", "L"]
    exact = _function(f"closed_loop_exact_K{K}", ins_e, [ca.densify(e) for e in (gc, Jgc, sc, Jsc)], names_e,
                        ["g", "Jg", "s", "Js"])
    exact_values = _function(f"closed_loop_exact_values_K{K}", ins_e, [ca.densify(e) for e in (gc, sc)], names_e,
                               ["g", "s"])
    exact_rest = _function(f"closed_loop_rest_K{K}", ins_e, [ca.densify(e) for e in (gc, Jgc)], names_e, ["g", "Jg"])
    exact_rest_values = _function(f"closed_loop_rest_values_K{K}", ins_e, [ca.densify(gc)], names_e, ["g"])
    return ClosedLoop(K, F, Vf, T, values, _worst_case_W(K, true, est, g, ghat, s, follow),
                      _function(f"grad_hess_K{K}", [true.x, true.human, true.offset, Yv, true.params],
                                  [ca.densify(g), ca.densify(Jg)], ["x", "x_h", "d", "Y", "P"], ["g", "H"]),
                      Fc, values_c, exact, exact_values, exact_rest, exact_rest_values)


def _worst_case_W(K: int, true: BarrierExpr, est: BarrierExpr, g, ghat, s, follow) -> ca.Function:
    """W = −k g·ĝ + v_max‖s‖ + e_v‖g‖ (module doc, with the gain k of u = v̂_h − k∇V_i) at
    x̂_i = x_i + e_i, x̂_h = x_h + e_h, Ŷ = Y + e_Y, and its gradient in z = (x_i, e_i, e_h, e_Y)
    for the counterexample search's projected gradient ascent."""
    e_i, e_h, e_Y = ca.SX.sym("e_i", 2), ca.SX.sym("e_h", 2), ca.SX.sym("e_Y", 2 * K)
    k, v_max, e_v = ca.SX.sym("k"), ca.SX.sym("v_max"), ca.SX.sym("e_v")
    Yv = ca.vec(true.neighbours)
    # ĝ still holds est.offset (the law's offset is the true d_i) and est.params (P_law)
    gh = ca.substitute([ghat], [est.x, est.human, ca.vec(est.neighbours), est.offset],
                       [true.x + e_i, true.human + e_h, Yv + e_Y, true.offset])
    W = -k * ca.dot(g, gh[0]) + v_max * ca.sqrt(ca.dot(s, s)) + e_v * ca.sqrt(ca.dot(g, g))
    z = ca.vertcat(true.x, e_i, e_h, e_Y)
    return _function(f"worst_W_K{K}", [z, true.human, true.offset, Yv, true.params, est.params, follow, k, v_max, e_v],
                       [W, ca.gradient(W, z)], ["z", "x_h", "d", "Y", "P_V", "P_law", "follow", "k", "v_max", "e_v"],
                       ["W", "dW"])


N_PARAMS = len(PARAM_NAMES)
