"""The lone robot with a moving human (‖v_h‖ ≤ 0.5, Theorem 1, the nominal law at gain k = 20): V̇ < 0
holds pointwise on most of the workspace, and the certificate proves an annulus and at least half of
that area (it used to prove none: the cells inside the farthest counterexample were not refined).

Independent reference: V̇ = −k‖g‖² + v_h·s maximised over ‖v_h‖ ≤ v_max is −k‖g‖² + v_max‖s‖, with
g = ∇_{x_i}V_i and s the derivative of V_i along a common translation of x_i and x_h (the goal moves
with the human), both from the transcription (tests/paper_reference.py)."""

import math

import mpmath as mp
import numpy as np
import pytest

import paper_reference as ref
from analysis.certify.certify import certify
from analysis.certify.verify import Resolution
from analysis.scenario import load_scenario

K = 20.0


@pytest.fixture(scope="module")
def lone():
    sc = load_scenario("paper-sim").with_overrides({"robots.initial": [[0.0, 5.0]], "robots.offsets": [[0.0, 3.0]],
                                                     "control.gain": K})
    cert = certify(sc, law="nominal", resolution=Resolution(max_boxes=40_000), human_positions=np.zeros((1, 2)),
                   bar=False, measure=False, worst_budget=200, human_source="the start")
    return sc, cert


def _reference_W(sc, x, v_max) -> float:
    P = sc.nominal_params()

    def V(a, b, e1, e2):
        return ref.V_i((a + e1, b + e2), (e1, e2), (0.0, 3.0), [], P.R, P.x0, P.d_s, P.R_z, P.R_s, P.delta)
    a, b = mp.mpf(x[0]), mp.mpf(x[1])
    g = [mp.diff(lambda u: V(u, b, 0, 0), a), mp.diff(lambda u: V(a, u, 0, 0), b)]
    s = [mp.diff(lambda e: V(a, b, e, 0), 0), mp.diff(lambda e: V(a, b, 0, e), 0)]
    return float(-K * (g[0] ** 2 + g[1] ** 2) + v_max * mp.sqrt(s[0] ** 2 + s[1] ** 2))


def test_an_annulus_and_half_the_pointwise_area_are_proved(lone):
    sc, cert = lone
    [e] = [e for e in cert["decrease"] if e["theorem"] == 1]
    assert not e["budget_exhausted"] and e["annuli"]
    v_max = cert["bounds"]["v_max"]
    assert v_max == pytest.approx(0.5)
    P = sc.nominal_params()
    rng = np.random.default_rng(5)
    n = 1500
    r, t = P.R * np.sqrt(rng.random(n)), 2 * math.pi * rng.random(n)
    x = np.asarray(P.x0) + np.column_stack([r * np.cos(t), r * np.sin(t)])
    x = x[np.linalg.norm(x, axis=1) > P.d_s]  # states: outside the human's safety disc
    W = np.array([_reference_W(sc, p, v_max) for p in x])
    area = math.pi * P.R ** 2 - math.pi * P.d_s ** 2
    pointwise = float(np.mean(W < 0)) * area
    assert pointwise > 0.6 * area
    assert e["areas"]["proved"] >= 0.5 * pointwise
    # sound: the transcription's V̇ is negative at every sample in the certified annuli
    dist = np.linalg.norm(x - np.array(e["goal"]), axis=1)
    for a, b in e["annuli"]:
        inside = (dist > a) & (dist < b)
        assert inside.any() and np.all(W[inside] < 0)
