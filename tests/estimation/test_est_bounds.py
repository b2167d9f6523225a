"""Theorem 2's (24) with the chosen constants, and its premise."""

import math

import numpy as np
import pytest

from estimation import ActivePassiveConfig, ConfigError, theorem2_bound

D_SIM = np.array([[0.0, 3.0], [-3.0, 0.0], [0.0, -3.0], [3.0, 0.0]]) * 0.999


def test_constants_follow_the_printed_formula():
    """(24)'s constants derived by hand for Section V's square (estimation.bounds' readings).

    Robots at 0.999·(0, ±3), (±3, 0) around the human at 0: neighbours 4.238 m apart, opposite
    ones 5.994 m, all ≤ R_s = 6, so the sensing graph is K4 and L = 4I − J (eigenvalues 0, 4, 4, 4).
    Each is 2.997 m from the human: k = 1 − 3s² + 2s³ with s = 2.997/6 (activation, R_k = 0).
    H + μI = L + (β + k + μ)I, so α₁ = β + k + μ (L's zero eigenvalue); σ = Γ_p·k (every robot
    driven); α₀ = min(α₁, σ).  Forcing bound per robot ū = α_p k (Δ̄ + Δ̂_max) + (k0 − a + α_p β) c_max
    + ċ_max, four equal entries so α₂ = ‖ū‖₂ = 2ū; η₂ = Δ̄_d.  γ₀ = ½ min(1, 1/γ_p), γ₁ = ½ max(1, 1/γ_p)."""
    cfg = ActivePassiveConfig()
    assert (cfg.R_s, cfg.beta, cfg.mu, cfg.alpha_p, cfg.gamma_p, cfg.Gamma_p, cfg.delta_hat_max_p) == \
        (6.0, 0.001, 1.5, 20.0, 20.0, 5.0, 5.0)   # Section V's numbers, used below
    s = 2.997 / 6.0
    k = 1 - 3 * s**2 + 2 * s**3
    t = theorem2_bound(cfg, D_SIM, np.full(4, k), "x", delta_bar=0.5, delta_bar_d=20.0, c_max=30.1, rate_max=0.5)
    c = t.constants
    alpha1 = 0.001 + k + 1.5
    sigma = 5.0 * k
    alpha0 = min(alpha1, sigma)
    ubar = 20.0 * k * (0.5 + 5.0) + (1.0 - 1.0 + 20.0 * 0.001) * 30.1 + 0.5
    alpha2, eta2, Ginv = 2.0 * ubar, 20.0, 1.0 / 5.0
    kappa1 = alpha2 / (2 * alpha0) + math.sqrt(alpha2**2 / (4 * alpha0**2) + 2 * Ginv * alpha2 * eta2 / alpha0)
    kappa2 = 0.5 + 5.0
    gamma0, gamma1 = 0.5 * (1 / 20), 0.5
    expected = dict(alpha1=alpha1, sigma=sigma, alpha0=alpha0, alpha2=alpha2, eta2=eta2, kappa1=kappa1,
                    kappa2=kappa2, gamma0=gamma0, gamma1=gamma1)
    for name, value in expected.items():
        assert c[name] == pytest.approx(value, rel=1e-12), name
    assert t.bound == pytest.approx(math.sqrt(gamma1 / gamma0 * kappa1**2 + Ginv / gamma0 * kappa2**2), rel=1e-12)
    # the numbers themselves, so that a reader can check them: α₀ = α₁ ≈ 2.00175 < σ ≈ 2.504
    assert alpha0 == alpha1 and 2.0 < alpha0 < 2.01 and 2.5 < sigma < 2.51


def test_premise_fails_at_section_v_and_holds_with_a_stronger_leak():
    k = np.full(4, 0.5)
    paper = theorem2_bound(ActivePassiveConfig(), D_SIM, k, "x", 0.5, 20.0, 30.1, 0.5)
    assert not paper.premise_holds   # ω = 0.0045 is too weak for V = ½‖e‖² + ½γ⁻¹‖p‖²
    strong = theorem2_bound(ActivePassiveConfig(omega_p=1.0), D_SIM, k, "x", 0.5, 20.0, 30.1, 0.5)
    c = strong.constants
    # By hand for K4 (L = 4I − J): λ_min(M) = α_p(β + k) = 20·0.501 = 10.02 (L's zero eigenvalue),
    # ℓ = ‖I − L‖₂ = |1 − 4| = 3; the premise λ_min(M)·ω > ℓ²/4 = 2.25 fails for ω = 0.0045
    # (0.045) and holds for ω = 1 (10.02).
    assert c["lambda_min_M"] == pytest.approx(20.0 * 0.501, rel=1e-12)
    assert c["ell"] == pytest.approx(3.0, rel=1e-12)
    assert paper.constants["lambda_min_M"] * 0.0045 < 2.25 < c["lambda_min_M"] * 1.0
    assert strong.premise_holds


def test_bad_arguments():
    with pytest.raises(ConfigError, match="component"):
        theorem2_bound(ActivePassiveConfig(), D_SIM, np.full(4, 0.5), "z", 0.5, 20.0, 30.1, 0.5)
    with pytest.raises(ConfigError, match="activations"):
        theorem2_bound(ActivePassiveConfig(), D_SIM, np.full(4, 1.5), "x", 0.5, 20.0, 30.1, 0.5)
