"""The evaluators' closed-loop Functions are built with CasADi's common-subexpression merging
(`closed_loop._function`): the same numbers in floating point, and interval enclosures inside those of
the graph as CasADi builds it unmerged (a merged expression is one instruction; only the pattern rules
that need the same instruction, an if_else written as two if_else_zero or fmax's (a ≤ b) + (b ≤ a), may
match more often, which tightens).  Random boxes around the human and the goal, and far out."""

import casadi as ca
import numpy as np
import pytest

import analysis.certify.closed_loop as CL
from analysis.certify.compiled import CompiledFloatFunction, CompiledIntervalFunction
from safety.barriers import param_vector
from safety.params import BarrierParams

P = BarrierParams(R=20.0, d_s=1.0, R_z=3.0, R_s=6.0, delta=3.0)
PL = BarrierParams(R=19.0, d_s=2.5, R_z=3.0, R_s=6.0, delta=3.0)
NAMES = ("hessian", "Fc", "values_c", "exact", "exact_values", "exact_rest", "exact_rest_values", "W")


def _unmerged(K: int):
    def plain(name, ins, outs, names_in=None, names_out=None):
        return ca.Function(name, ins, outs) if names_in is None else ca.Function(name, ins, outs, names_in, names_out)

    merged = CL._function
    CL._function = plain
    try:
        return CL.closed_loop.__wrapped__(K, P.delta)
    finally:
        CL._function = merged


def _inputs(f: ca.Function, rng, B: int):
    out = []
    for i in range(f.n_in()):
        n, name = f.nnz_in(i), f.name_in(i)
        if name in ("P", "P_V"):
            lo = hi = np.tile(param_vector(P).reshape(-1, 1), (1, B))
        elif name == "P_law":
            lo = hi = np.tile(param_vector(PL).reshape(-1, 1), (1, B))
        elif name in ("follow", "k", "v_max", "e_v"):
            lo = hi = np.full((1, B), 0.5)
        elif name in ("L", "Lhat"):
            lo = hi = np.where(rng.random((n, B)) < 0.5, -np.inf, rng.uniform(0, 1e-2, (n, B)))
        else:
            c = rng.uniform(-8, 8, (n, B))
            w = rng.choice([0.0, 1e-6, 1e-3, 0.1, 0.5], (n, B))
            lo, hi = c - w, c + w
        out.append((lo, hi))
    return out


@pytest.mark.parametrize("K", [0, 2])
def test_merged_graph_is_shorter_same_in_floats_and_encloses_within_unmerged(K):
    rng = np.random.default_rng(K)
    old, new = _unmerged(K), CL.closed_loop(K, P.delta)
    for name in NAMES:
        fo, fn = getattr(old, name), getattr(new, name)
        assert fn.n_instructions() < fo.n_instructions(), name
        ins = _inputs(fo, rng, 3000)
        a, b = CompiledIntervalFunction(fo)(ins), CompiledIntervalFunction(fn)(ins)
        for u, v in zip(a, b):
            ok = ~u.bad & np.isfinite(u.lo) & np.isfinite(u.hi)
            assert ok.mean() > 0.2, name  # the comparison is not vacuous
            assert np.all(v.lo[ok] >= u.lo[ok]) and np.all(v.hi[ok] <= u.hi[ok]), name
            assert not np.any(v.bad & ~u.bad), name
        pts = [lo for lo, _ in ins]
        fa, fb = CompiledFloatFunction(fo)(pts), CompiledFloatFunction(fn)(pts)
        for k, (u, v) in enumerate(zip(fa, fb)):
            if name == "W" and k == 1:  # dW: reverse-mode sums in another order, the last digits
                np.testing.assert_allclose(v, u, rtol=1e-12, atol=1e-14)
            else:
                np.testing.assert_array_equal(v, u, err_msg=name)
