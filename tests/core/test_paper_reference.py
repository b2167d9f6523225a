"""V_i of (2)-(14) and ∇_{x_i}V_i pinned to an independent transcription of the paper
(tests/paper_reference.py: mpmath, no formsafe import) and to closed forms written here."""

import math

import mpmath as mp
import numpy as np
import pytest

import paper_reference as ref
from safety import BarrierParams, domain_violations, value_and_gradient

P = BarrierParams(R=29.0, x0=(0.1, 0.1), d_s=2.1, R_z=3.0, R_s=6.0, delta=3.0)
OFFSETS = np.array([[0, 3], [-3, 0], [0, -3], [3, 0]], float)


def _reference(x, human, offsets, p, i):
    """V_i and ∇V_i of robot i from the reference (every other robot passed as a neighbour)."""
    others = [x[j] for j in range(len(x)) if j != i]
    args = (x[i], human, offsets[i], others, p.R, p.x0, p.d_s, p.R_z, p.R_s, p.delta, p.d_s_h)
    return float(ref.V_i(*args)), np.array([float(c) for c in ref.grad_V_i(*args)])


def _random_valid(rng, kind, p=P, offsets=OFFSETS):
    """Random configurations inside the domain near the barrier named by kind."""
    while True:
        human = rng.uniform(-8, 8, 2)
        x = human + offsets + rng.normal(0, 1.2, (len(offsets), 2))
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        if kind == "pair":
            x[1] = x[0] + (p.d_s + rng.uniform(0.02, 0.5)) * u
        elif kind == "human":
            x[0] = human + (p.d_s_h + rng.uniform(0.02, 0.5)) * u
        elif kind == "bump":
            x[1] = x[0] + rng.uniform(p.R_z, p.R_s) * u
        elif kind == "boundary":
            human = np.array(p.x0) + [p.R - 7.0, 0.0]
            x = human + offsets + rng.normal(0, 0.5, (len(offsets), 2))
            x[3] = np.array(p.x0) + [p.R - rng.uniform(0.05, 0.6), rng.uniform(-1, 1)]
        if not domain_violations(x, human, offsets, p):
            return x, human


@pytest.mark.parametrize("kind", ["free", "pair", "human", "bump", "boundary"])
def test_values_and_gradients_match_the_paper_transcription(kind):
    rng = np.random.default_rng(100 + ["free", "pair", "human", "bump", "boundary"].index(kind))
    for _ in range(6):
        x, human = _random_valid(rng, kind)
        V, g = value_and_gradient(x, human, OFFSETS, P)
        for i in range(len(x)):
            Vr, gr = _reference(x, human, OFFSETS, P, i)
            # Double precision against 40 digits: the only error is the implementation's rounding.
            assert V[i] == pytest.approx(Vr, rel=1e-11, abs=1e-300), (kind, i, x, human)
            assert np.allclose(g[i], gr, rtol=1e-8, atol=1e-12 * max(1.0, np.abs(gr).max())), (kind, i, g[i], gr)


def test_other_parameters_and_a_separate_human_distance():
    """δ = 1 and a non-integer δ, another disc centre, d_s_human != d_s."""
    for delta, dsh in ((1.0, None), (2.5, 2.6), (4.0, 3.0)):
        p = BarrierParams(R=20.0, x0=(-1.0, 2.0), d_s=1.5, R_z=2.5, R_s=5.0, delta=delta, d_s_human=dsh)
        offs = OFFSETS * 1.3
        rng = np.random.default_rng(int(delta * 10))
        for _ in range(4):
            x, human = _random_valid(rng, "human", p, offs)
            V, g = value_and_gradient(x, human, offs, p)
            for i in range(len(x)):
                Vr, gr = _reference(x, human, offs, p, i)
                assert V[i] == pytest.approx(Vr, rel=1e-11)
                assert np.allclose(g[i], gr, rtol=1e-8, atol=1e-12)


def _sigma_closed(d, R_z, R_s):
    """σ with the corrected B, typed once more here for the closed forms below."""
    den = (R_z - R_s) ** 3
    return (-2 * d**3 + 3 * (R_z + R_s) * d**2 - 6 * R_z * R_s * d + R_s**2 * (3 * R_z - R_s)) / den


def _dsigma_closed(d, R_z, R_s):
    return (-6 * d**2 + 6 * (R_z + R_s) * d - 6 * R_z * R_s) / (R_z - R_s) ** 3


def test_one_robot_on_the_goal_ray_beyond_the_sensing_radius():
    """x0 = x_h = 0, goal d = (0, 3), robot at (0, s), s = 8 > R_s: only V_i0 is active.
    On the ray every vector is along e_y, so with r_d = ||d|| = 3:
    r_i0 = -ln(R - s) + ln(R - r_d) - (s - r_d)/(R - r_d)         ((3)-(5) on the ray)
    V_i0 = r_i0², v_i = V_i0 (one term of (13)), V_i = V_i0/(1 + V_i0)
    dV_i/ds = 2 r_i0 (1/(R - s) - 1/(R - r_d)) / (1 + V_i0)², and no x-component (symmetry)."""
    R, s, rd = 29.0, 8.0, 3.0
    p = BarrierParams(R=R, x0=(0.0, 0.0), d_s=2.1, R_z=3.0, R_s=6.0, delta=3.0)
    r = -math.log(R - s) + math.log(R - rd) - (s - rd) / (R - rd)
    V0 = r * r
    dV = 2 * r * (1 / (R - s) - 1 / (R - rd)) / (1 + V0) ** 2
    V, g = value_and_gradient([[0.0, s]], [0.0, 0.0], [[0.0, rd]], p)
    assert V[0] == pytest.approx(V0 / (1 + V0), rel=1e-13)
    assert g[0, 0] == pytest.approx(0.0, abs=1e-16)
    assert g[0, 1] == pytest.approx(dV, rel=1e-12)
    assert dV > 0  # beyond the goal V grows outward: the gradient law pulls the robot in
    Vr, gr = _reference(np.array([[0.0, s]]), [0.0, 0.0], np.array([[0.0, rd]]), p, 0)
    assert Vr == pytest.approx(V0 / (1 + V0), rel=1e-14) and gr[1] == pytest.approx(dV, rel=1e-10)


def test_one_robot_on_the_goal_ray_in_the_bump_band_of_the_human():
    """Same ray, s = 4.5 in (R_z, R_s): the human's term is on with σ(s) of the cubic:
    q = -ln(s² - d_s²) + ln(r_d² - d_s²)                              ((8)-(10))
    V_ih = σ(s) q², v = (V_i0³ + V_ih³)^{1/3} (13), V_i = v/(1 + v)
    dv/ds = (V_i0² V_i0' + V_ih² V_ih')/v², V_ih' = σ' q² + σ·2q·(-2s/(s² - d_s²))."""
    R, s, rd, d_s, R_z, R_s = 29.0, 4.5, 3.0, 2.1, 3.0, 6.0
    p = BarrierParams(R=R, x0=(0.0, 0.0), d_s=d_s, R_z=R_z, R_s=R_s, delta=3.0)
    r = -math.log(R - s) + math.log(R - rd) - (s - rd) / (R - rd)
    V0, dV0 = r * r, 2 * r * (1 / (R - s) - 1 / (R - rd))
    q = -math.log(s * s - d_s * d_s) + math.log(rd * rd - d_s * d_s)
    sg, dsg = _sigma_closed(s, R_z, R_s), _dsigma_closed(s, R_z, R_s)
    Vh, dVh = sg * q * q, dsg * q * q + sg * 2 * q * (-2 * s / (s * s - d_s * d_s))
    v = (V0**3 + Vh**3) ** (1 / 3)
    dv = (V0**2 * dV0 + Vh**2 * dVh) / v**2
    V, g = value_and_gradient([[0.0, s]], [0.0, 0.0], [[0.0, rd]], p)
    assert V[0] == pytest.approx(v / (1 + v), rel=1e-12)
    assert g[0] == pytest.approx([0.0, dv / (1 + v) ** 2], rel=1e-10, abs=1e-16)


def test_one_neighbour_on_the_symmetry_axis():
    """Everything on the x axis (x0 = 0, human at (-24, 0), 8 m from the robot so beyond R_s,
    goal offset (7, 0) so x_id = (-17, 0), robot at (-16, 0), neighbour at (-16 + a, 0) with
    a = 4 in the bump band): ||x - x0|| = 16, ||x_id - x0|| = 17 (the robot is 1 m nearer x0
    than its goal), r_i0 of (4) written out below; V_ij = σ(a) q²,
    q = -ln(a² - d_s²) + ln((a + 1)² - d_s²) (the goal is 1 m farther from the neighbour).
    d/dx of ||x - x0|| at x = -16 is -1; of ||x - x_j|| is -1 (the neighbour is to the right)."""
    R, d_s, R_z, R_s, a = 29.0, 2.1, 3.0, 6.0, 4.0
    p = BarrierParams(R=R, x0=(0.0, 0.0), d_s=d_s, R_z=R_z, R_s=R_s, delta=3.0)
    x, xd, xj = -16.0, -17.0, -16.0 + a
    # (5): ∇b at x_id = (x_id - x0)/(|x_id|(R - |x_id|)) = -1/(R - 17) along e_x
    gb = -1.0 / (R - 17.0)
    r = -math.log(R - 16.0) + math.log(R - 17.0) - gb * (x - xd)
    dr = -1.0 / (R - 16.0) - gb            # d/dx[-ln(R - |x|)] = (d|x|/dx)/(R - |x|) = -1/(R - 16)
    V0, dV0 = r * r, 2 * r * dr
    dj, dgj = a, a + 1.0
    q = -math.log(dj**2 - d_s**2) + math.log(dgj**2 - d_s**2)
    dq = -2 * dj * (-1.0) / (dj**2 - d_s**2)   # d(dj)/dx = -1
    sg, dsg = _sigma_closed(dj, R_z, R_s), -_dsigma_closed(dj, R_z, R_s)
    Vj, dVj = sg * q * q, dsg * q * q + sg * 2 * q * dq
    v = (V0**3 + Vj**3) ** (1 / 3)
    dv = (V0**2 * dV0 + Vj**2 * dVj) / v**2
    pos = np.array([[x, 0.0], [xj, 0.0]])
    offs = np.array([[7.0, 0.0], [12.0, 0.0]])  # the neighbour's own goal does not enter V_0
    V, g = value_and_gradient(pos, [-24.0, 0.0], offs, p)
    assert V[0] == pytest.approx(v / (1 + v), rel=1e-12)
    assert g[0] == pytest.approx([dv / (1 + v) ** 2, 0.0], rel=1e-10, abs=1e-16)
    Vr, gr = _reference(pos, [-24.0, 0.0], offs, p, 0)
    assert Vr == pytest.approx(v / (1 + v), rel=1e-13) and gr == pytest.approx(g[0], rel=1e-9, abs=1e-16)


def test_reference_uses_the_printed_cubic_except_b():
    """The reference's σ is 1 at R_z and 0 at R_s and C¹ (the corrected B); the printed
    B = 3(R_z+R_s)³ would give σ(R_z) = A R_z³ + B R_z² + C R_z + D = 2 + 19683 + 12 − 4 for (3, 6)."""
    assert ref.sigma(3.0 + 1e-30, 3.0, 6.0) == pytest.approx(1.0, abs=1e-25)
    assert ref.sigma(6.0 - 1e-30, 3.0, 6.0) == pytest.approx(0.0, abs=1e-25)
    for end in (mp.mpf(3) + mp.mpf("1e-12"), mp.mpf(6) - mp.mpf("1e-12")):
        assert abs(mp.diff(lambda d: ref.sigma(d, 3, 6), end)) < 1e-10
