"""The barrier parameters and the robust margins (safety.params): every rule refuses its
boundary on the right side, and each robust distance is the sum of its terms, written out here
from the paper's Assumptions 3–4 (and 3′–4′ with the tracking margin), not taken from the code.

The numbers differ between terms (ρ₁ ≠ ρ_track ≠ e_x, d_s ≠ d_s_h) so that a term taken for
another, or counted once instead of twice, shows."""

from __future__ import annotations

import math

import pytest

from safety.params import BarrierParams, ParameterError, rho1_from_sigma, robust_params

NOMINAL = BarrierParams(R=29.0, x0=(0.5, -0.25), d_s=2.1, R_z=3.0, R_s=6.0, delta=3.0, d_s_human=2.6)
RHO1, RHO_TRACK, E_X = 0.75, 0.3, 0.45


def test_default_robust_margins_are_the_sums_of_assumptions_3_and_4():
    p = robust_params(NOMINAL, RHO1, d_s=2.1, rho_track=RHO_TRACK)
    assert p.d_s == pytest.approx(2.1 + 2 * 0.75 + 2 * 0.3, abs=1e-15)  # both robots' error and overshoot
    assert p.R == pytest.approx(29.0 - 0.75 - 0.3, abs=1e-15)
    assert p.d_s_h == pytest.approx(2.6 + (2.1 + 2 * 0.75 + 2 * 0.3 - 2.1), abs=1e-15)  # the paper's reading
    assert (p.x0, p.R_z, p.R_s, p.delta) == (NOMINAL.x0, 3.0, 6.0, 3.0)  # the rest unchanged
    integrator = robust_params(NOMINAL, RHO1, d_s=2.1)  # ρ_track defaults to 0: the paper's (1)
    assert (integrator.d_s, integrator.R) == (pytest.approx(2.1 + 1.5), pytest.approx(28.25))


def test_the_human_disc_with_an_estimator_bound_is_its_own_sum():
    """d_s_h + ρ₁ + e_x + ρ_track: one robot's error and overshoot, the human's estimate error."""
    p = robust_params(NOMINAL, RHO1, d_s=2.1, rho_track=RHO_TRACK, e_x=E_X)
    assert p.d_s_h == pytest.approx(2.6 + 0.75 + 0.45 + 0.3, abs=1e-15)
    assert p.d_s == pytest.approx(2.1 + 1.5 + 0.6) and p.R == pytest.approx(27.95)
    same = BarrierParams(R=29.0, d_s=2.1)  # no d_s_human: the human's distance starts from d_s
    assert robust_params(same, RHO1, 2.1, e_x=0.0).d_s_h == pytest.approx(2.1 + 0.75)
    assert robust_params(same, RHO1, 2.1).d_s_human is None  # ... and follows d_s_robust
    assert robust_params(same, RHO1, 2.1).d_s_h == pytest.approx(2.1 + 1.5)


def test_a_given_robust_distance_is_used_as_given_but_never_below_d_s():
    p = robust_params(NOMINAL, RHO1, d_s=2.1, d_s_robust=2.5)  # below d_s + 2ρ₁: reported by certify, kept
    assert p.d_s == 2.5 and p.d_s_h == pytest.approx(2.6 + 0.4)
    assert robust_params(NOMINAL, RHO1, d_s=2.1, d_s_robust=2.1).d_s == 2.1  # equal to d_s: allowed
    with pytest.raises(ParameterError, match=r"d_s_robust = 2.0999.*must be ≥ d_s = 2.1"):
        robust_params(NOMINAL, RHO1, d_s=2.1, d_s_robust=2.0999)


@pytest.mark.parametrize("field, value", [("rho1", -1e-9), ("rho_track", -1e-9), ("e_x", -1e-9)])
def test_a_negative_margin_is_refused_and_zero_is_not(field, value):
    args = {"rho1": 0.0, "rho_track": 0.0, "e_x": 0.0}
    assert robust_params(NOMINAL, d_s=2.1, **args).d_s == 2.1
    with pytest.raises(ParameterError, match=rf"^{field} = -1e-09: must be ≥ 0$"):
        robust_params(NOMINAL, d_s=2.1, **{**args, field: value})
    with pytest.raises(ParameterError, match=rf"^{field} = nan: must be a finite number$"):
        robust_params(NOMINAL, d_s=2.1, **{**args, field: math.nan})


def test_the_robust_disc_must_keep_a_positive_radius():
    """R_robust = R − ρ₁ − ρ_track > 0 (Assumption 4): exactly 0 is refused, just above is not."""
    small = BarrierParams(R=1.0, d_s=0.5, R_z=0.6, R_s=1.2)
    assert robust_params(small, 0.5, 0.5, rho_track=0.25).R == pytest.approx(0.25)
    with pytest.raises(ParameterError, match=r"R_robust = R − ρ₁ − ρ_track = 1.0 − 0.5 − 0.5 = 0: must be > 0"):
        robust_params(small, 0.5, 0.5, rho_track=0.5)
    with pytest.raises(ParameterError, match="Assumption 4"):
        robust_params(small, 0.75, 0.5, rho_track=0.5)


@pytest.mark.parametrize("field", ["R", "d_s", "R_z", "R_s"])
def test_radii_must_be_positive(field):
    values = {"R": 10.0, "d_s": 1.0, "R_z": 1e-10, "R_s": 3.0}
    with pytest.raises(ParameterError, match=rf"^{field} = 0.0: must be > 0$"):
        BarrierParams(**{**values, field: 0.0})
    with pytest.raises(ParameterError, match=rf"^{field} = -1.0: must be > 0$"):
        BarrierParams(**{**values, field: -1.0})
    assert getattr(BarrierParams(**{**values, field: 1e-9}), field) == 1e-9


def test_the_bump_needs_R_z_below_R_s_and_delta_at_least_one():
    with pytest.raises(ParameterError, match=r"^R_z = 3.0, R_s = 3.0: the bump .* needs R_z < R_s$"):
        BarrierParams(R=10.0, R_z=3.0, R_s=3.0)
    assert BarrierParams(R=10.0, delta=1.0).delta == 1.0  # δ = 1 allowed
    with pytest.raises(ParameterError, match=r"^delta = 0.999: \(13\) needs δ ≥ 1$"):
        BarrierParams(R=10.0, delta=0.999)


def test_values_are_checked_finite_and_stored_as_floats():
    p = BarrierParams(R=10, x0=(1, 2), d_s=2, R_z=3, R_s=6, delta=3, d_s_human=4)
    for name in ("R", "d_s", "R_z", "R_s", "delta", "d_s_human"):
        assert type(getattr(p, name)) is float, name
    assert p.x0 == (1.0, 2.0) and all(type(c) is float for c in p.x0) and p.d_s_h == 4.0
    for field, value in (("R", math.inf), ("d_s", math.nan), ("R_z", math.nan), ("R_s", math.inf),
                         ("delta", math.nan), ("d_s_human", math.inf)):
        with pytest.raises(ParameterError, match=rf"^{field} = {value!r}: must be a finite number$"):
            BarrierParams(**{"R": 10.0, field: value})
    for x0, field in (((math.nan, 0.0), "x0\\[0\\]"), ((0.0, math.inf), "x0\\[1\\]")):
        with pytest.raises(ParameterError, match=rf"^{field} = "):
            BarrierParams(R=10.0, x0=x0)
    with pytest.raises(ParameterError, match=r"^x0 = \(1.0, 2.0, 3.0\): must be a pair \(x, y\)$"):
        BarrierParams(R=10.0, x0=(1.0, 2.0, 3.0))
    with pytest.raises(ParameterError, match=r"^d_s_human = 0.0: must be > 0$"):
        BarrierParams(R=10.0, d_s_human=0.0)
    assert BarrierParams(R=10.0, d_s=2.0).d_s_h == 2.0 and BarrierParams(R=10.0).d_s_human is None


def test_with_changes_a_field_and_checks_again():
    assert NOMINAL.with_(d_s=2.0).d_s == 2.0 and NOMINAL.with_(d_s=2.0).R == 29.0
    with pytest.raises(ParameterError, match="R_z < R_s"):
        NOMINAL.with_(R_z=6.0)


def test_rho1_is_three_sigma_of_the_summed_variances():
    assert rho1_from_sigma(0.1, 0.3) == pytest.approx(3.0 * 0.4 ** 0.5, rel=1e-15)
    assert rho1_from_sigma(0.0, 0.0) == 0.0
    with pytest.raises(ParameterError, match=r"^sigma_x2 = -0.01, sigma_y2 = 0.1: variances must be ≥ 0$"):
        rho1_from_sigma(-0.01, 0.1)
    with pytest.raises(ParameterError, match=r"^sigma_x2 = 0.1, sigma_y2 = -0.01: variances must be ≥ 0$"):
        rho1_from_sigma(0.1, -0.01)
    with pytest.raises(ParameterError, match=r"^sigma_y2 = inf: must be a finite number$"):
        rho1_from_sigma(0.1, math.inf)


def test_a_non_finite_value_is_named_by_its_own_field():
    with pytest.raises(ParameterError, match=r"^d_s_robust = nan: must be a finite number$"):
        robust_params(NOMINAL, RHO1, d_s=2.1, d_s_robust=math.nan)
    with pytest.raises(ParameterError, match=r"^sigma_x2 = inf: must be a finite number$"):
        rho1_from_sigma(math.inf, 0.1)
