"""An independent transcription of the paper's barrier functions (2)-(14), in mpmath.

Written from the paper's text (Section III, equations (2)-(14)), not from the formsafe code:
it imports nothing from formsafe and shares no helper with it, so a test comparing the two
compares two readings of the paper.  Plain formulas, 40 significant digits, one function per
equation.  The gradient is taken numerically (`mpmath.diff`, high-precision finite
differences of the value), so it checks the implementation's automatic differentiation
without any analytic derivative written twice.

Two places where the reference departs from the printed text, both documented by the project:

* The bump's B.  The paper prints B = 3(R_z+R_s)^3; with it σ(R_z) != 1 (for R_z = 3, R_s = 6
  the cubic is 2 + 19683 + 12 - 4 = 19693 at R_z), so the paper's own claim "σ is continuously
  differentiable", with σ = 1 on [d_s, R_z] and 0 beyond R_s, is false.  The only cubic with
  σ(R_z) = 1, σ(R_s) = 0 and zero slope at both ends is the one with B = 3(R_z+R_s)/(R_z-R_s)^3
  (the printed A, C, D all carry the factor 1/(R_z-R_s)^3; B lost it).  The reference uses the
  corrected B, as the project does (README "What the paper's model does").  The cubic's other
  coefficients are typed as printed.
* The δ-norm (13) is evaluated in its plain form (Σ V_k^δ)^{1/δ}; the implementation uses
  M·(Σ (V_k/M)^δ)^{1/δ}, which is algebraically the same number, so a comparison tests that.

Where σ = 0 (a robot or the human at or beyond R_s), V_ij = σ·q² is taken as 0 without
evaluating q: the paper's sum runs over every j in I_i, and a far robot's q may not be defined
(its ln c(x_id, x_j) can have a non-positive argument) while σ = 0 removes it.
"""

from __future__ import annotations

from typing import Sequence

import mpmath as mp

mp.mp.dps = 40

Vec = Sequence  # a pair (x, y) of numbers


def _sub(a: Vec, b: Vec) -> tuple:
    return (mp.mpf(a[0]) - mp.mpf(b[0]), mp.mpf(a[1]) - mp.mpf(b[1]))


def _norm(a: Vec) -> mp.mpf:
    return mp.sqrt(a[0] ** 2 + a[1] ** 2)


def c_i0(x: Vec, R, x0: Vec) -> mp.mpf:
    """(2): c_i0(x_i) = R - ||x_i - x0||."""
    return mp.mpf(R) - _norm(_sub(x, x0))


def b_i0(x: Vec, R, x0: Vec) -> mp.mpf:
    """(3): b_i0 = -ln c_i0."""
    return -mp.log(c_i0(x, R, x0))


def grad_b_i0_at_goal(xd: Vec, R, x0: Vec) -> tuple:
    """(5): ∇b_i0 at x_id = (x_id - x0) / (||x_id - x0|| (R - ||x_id - x0||))."""
    v = _sub(xd, x0)
    n = _norm(v)
    s = 1 / (n * (mp.mpf(R) - n))
    return (s * v[0], s * v[1])


def r_i0(x: Vec, xd: Vec, R, x0: Vec) -> mp.mpf:
    """(4): r_i0 = b_i0(x_i) - b_i0(x_id) - ∇b_i0|_{x_id}^T (x_i - x_id)."""
    g = grad_b_i0_at_goal(xd, R, x0)
    dx = _sub(x, xd)
    return b_i0(x, R, x0) - b_i0(xd, R, x0) - (g[0] * dx[0] + g[1] * dx[1])


def V_i0(x: Vec, xd: Vec, R, x0: Vec) -> mp.mpf:
    """(7): V_i0 = r_i0²."""
    return r_i0(x, xd, R, x0) ** 2


def c_ij(x: Vec, y: Vec, d_s) -> mp.mpf:
    """(8): c_ij = (x_i - x_j)² + (y_i - y_j)² - d_s²."""
    v = _sub(x, y)
    return v[0] ** 2 + v[1] ** 2 - mp.mpf(d_s) ** 2


def q_ij(x: Vec, xd: Vec, y: Vec, d_s) -> mp.mpf:
    """(9)-(10): q_ij = b_ij(x_i, x_j) - b_ij(x_id, x_j), b_ij = -ln c_ij."""
    return -mp.log(c_ij(x, y, d_s)) + mp.log(c_ij(xd, y, d_s))


def sigma(d, R_z, R_s) -> mp.mpf:
    """The bump between (11) and (12), B corrected (module docstring)."""
    d, R_z, R_s = mp.mpf(d), mp.mpf(R_z), mp.mpf(R_s)
    if d <= R_z:
        return mp.mpf(1)
    if d >= R_s:
        return mp.mpf(0)
    den = (R_z - R_s) ** 3
    A = -(2 / den)
    B = 3 * (R_z + R_s) / den
    C = -(6 * R_z * R_s / den)
    D = R_s ** 2 * (3 * R_z - R_s) / den
    return A * d ** 3 + B * d ** 2 + C * d + D


def V_ij(x: Vec, xd: Vec, y: Vec, d_s, R_z, R_s) -> mp.mpf:
    """(11)-(12): V_ij = σ_ij q_ij², σ_ij of the distance d_ij = ||x_i - x_j||."""
    s = sigma(_norm(_sub(x, y)), R_z, R_s)
    if s == 0:
        return mp.mpf(0)
    return s * q_ij(x, xd, y, d_s) ** 2


def terms(x: Vec, human: Vec, offset: Vec, others: Sequence[Vec], R, x0: Vec, d_s, R_z, R_s,
          d_s_h=None) -> list:
    """[V_i0, V_ih, V_ij for j in others] for robot i at x with goal x_id = x_h + d_i (6).
    d_s_h: the safety distance in the human's term (the paper uses d_s for both)."""
    xd = (mp.mpf(human[0]) + mp.mpf(offset[0]), mp.mpf(human[1]) + mp.mpf(offset[1]))
    d_h = d_s if d_s_h is None else d_s_h
    out = [V_i0(x, xd, R, x0), V_ij(x, xd, human, d_h, R_z, R_s)]
    out += [V_ij(x, xd, y, d_s, R_z, R_s) for y in others]
    return out


def v_i(ts: Sequence, delta) -> mp.mpf:
    """(13): v_i = (Σ_k V_k^δ)^{1/δ}."""
    delta = mp.mpf(delta)
    s = mp.fsum(t ** delta for t in ts)
    return s ** (1 / delta) if s > 0 else mp.mpf(0)


def V_i(x: Vec, human: Vec, offset: Vec, others: Sequence[Vec], R, x0: Vec, d_s, R_z, R_s, delta,
        d_s_h=None) -> mp.mpf:
    """(14): V_i = v_i / (1 + v_i)."""
    v = v_i(terms(x, human, offset, others, R, x0, d_s, R_z, R_s, d_s_h), delta)
    return v / (1 + v)


def grad_V_i(x: Vec, human: Vec, offset: Vec, others: Sequence[Vec], R, x0: Vec, d_s, R_z, R_s, delta,
             d_s_h=None) -> tuple:
    """∇_{x_i}V_i by mpmath.diff of `V_i` (numerical, at 40 digits)."""
    def f(a, b):
        return V_i((a, b), human, offset, others, R, x0, d_s, R_z, R_s, delta, d_s_h)

    a, b = mp.mpf(x[0]), mp.mpf(x[1])
    return (mp.diff(f, (a, b), (1, 0)), mp.diff(f, (a, b), (0, 1)))
