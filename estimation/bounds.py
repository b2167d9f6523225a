r"""Error bounds of the active–passive estimator: Theorem 2's (24), and a certified worst case.

Error system (per component, frozen graph and activation).  With e_i = ξ_i − c and the
reading of (17)–(23) in `estimation.active_passive` (L1 = 0 removes c from the coupling):

    ė = −M e + p + u,   ṗ = −γ (L e + ω p),   M = (k0 − a) I + α (L + β I + K),
    u_i = α k_ih (Δ_i − Δ̂_i) − (k0 − a + αβ) c − ċ,

so |u_i| ≤ α k_ih κ₂ + (k0 − a + αβ) c_max + ċ_max with κ₂ = Δ̄ + Δ̂_max (projection keeps
|Δ̂| ≤ Δ̂_max whatever Δ̂ does, so Δ̂ enters as a bounded input).

Theorem 2, (24): ‖e_ξ‖ ≤ sqrt(γ₁/γ₀ κ₁² + Γ⁻¹/γ₀ κ₂²), γ₀ = ½min(1, γ⁻¹), γ₁ = ½max(1, γ⁻¹),
κ₁ = α₂/(2α₀) + (α₂²/(4α₀²) + 2Γ⁻¹α₂η₂/α₀)^{1/2}, κ₂ = Δ̄ + Δ̂_max, α₀ = min(α₁, σ),
α₁ = λ_min(H(G) + μI).  The transcription leaves these undefined or garbled; chosen here:
  * H(G) = L + B + K (Laplacian, leaks β_i, activations k_ih): the matrix of (19);
  * the printed "α₂ ≜ λ_min(H(G) + μI)" is read as α₁ (α₀ = min(α₁, σ) needs it);
  * σ (never defined) = the decay rate of (23)'s uncertainty error: Γ·min_i k̃_i with
    k̃_i = k_ih for robots whose update is driven, 1 for robots that only forget;
  * α₂ in κ₁ (printed twice, once as "≜ Δ̄_d") = the size of the forcing, ‖u‖₂ bound above;
  * η₂ = Δ̄_d, the rate bound of the uncertainty: 2Δ̄/dt for a fresh draw every sample.
The seed gives no proof, and (24) is the ultimate bound of V = ½‖e‖² + ½γ⁻¹‖p‖² + ½Γ⁻¹‖Δ̃‖²
only if V̇ ≤ −α₀(‖e‖² + ‖p‖²) + …; `theorem2_bound` reports whether that decrease holds
(`premise_holds`, the 2×2 test [[λ_min(M), −ℓ/2], [−ℓ/2, ω]] ≻ 0 with ℓ = ‖I − L‖₂).  At
Section V's parameters it does not (ω = 0.0045 is too weak a leak), so (24) is reported but
not relied on.

Certified bound (`worst_case_bound`).  For frozen graph and activations, e and p evolve
linearly, ż = A_c z + B u with |u_j(t)| ≤ ū_j at all times: ū_j = α k_j κ₂' + (k0 − a + αβ) c_max
+ ċ_max, κ₂' = κ₂ + ċ_max·dt (the held sample is up to dt old).  The bound depends on the map
the estimator runs (`ActivePassiveEstimator.method_for(N)`):
  * "exact" (N ≤ N_EXACT_MAX, the paper's teams): the estimator's states are the exact flow of
    (17)–(22) with held samples, and Δ̂ follows a path with |Δ̂(t)| ≤ Δ̂_max at every t (not
    only at sample times), so the continuous-time ℓ∞ gain applies:
    |e_i(t)| ≤ Σ_j ∫₀^∞ |(e^{A_c r})_ij| dr ū_j + sup_t Σ_j |(e^{A_c t})_ij| e₀.
    Both are bounded from above, never approximated: with h = dt/FLOW_FINE, E_h = e^{A_c h},
    F = E_h^FLOW_FINE = e^{A_c dt} and G = e^{|A_c| h} (elementwise |e^{A_c τ}| ≤ e^{|A_c| τ} ≤ G
    for τ ≤ h), |e^{A_c (k dt + i h + τ)}| ≤ |F^k| |E_h^i| G, so
    ∫₀^∞ |e^{A_c r}| dr ≤ Σ_k |F^k| W with W = h Σ_i |E_h^i| G, and sup_t |e^{A_c t}| ≤
    sup_k |F^k| G_sup with G_sup = max_i |E_h^i| G.  G overestimates by ≈ ‖A_c‖h (≈ 3 % at
    Section V's gains).  "chebyshev" (the default above N_EXACT_MAX) and "radau" integrate the
    same flow up to their approximations (a relative 1e-8 tail of the Chebyshev series; ≤ 2·10⁻⁵
    of a step's transient for Radau; `estimation.active_passive`): the flow bound is reported
    for them, certified only up to that error.
  * "euler" (chosen explicitly): the discrete map I + hA_c of the Euler substeps, with
    per-substep input bound h ū: |e_i(s)| ≤ Σ_j sup_r |(F^r)_ij| e₀ + Σ_j Σ_r |(F^r)_ij| h ū_j.
Jumps of c (the corners of a piecewise-linear path: v_h changes at once) are not a rate: each
adds J·sup_t |(e^{A_c t} b)_i| along the one direction b = [1_n; 0] that a common jump of every
robot's error takes, the latest corner whole and the earlier ones at their lag
(`_JumpEnvelopes`; the Euler map takes them as the rate max J/dt).
Either is exact worst-case arithmetic (the ℓ∞ gain) for a frozen graph and frozen
activations; it is not a proof when they change.  It is a worst case over adversarial
uncertainty: random uniform noise averages out and the errors seen are several times smaller.
e_x = sqrt(b_x² + b_y²), e_v = sqrt(b_vx² + b_vy²) (Theorem 4's ‖x_h − x̂_h‖ ≤ e_x, ‖v_h − v̂_h‖ ≤ e_v).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from scipy.linalg import expm

from .active_passive import ActivePassiveEstimator, activation, sensing_graph
from .config import ActivePassiveConfig, ConfigError, check_nonnegative, check_positive

COMPONENTS = {"x": 0, "y": 1, "vx": 2, "vy": 3}
FLOW_FINE = 256


def _gains(cfg: ActivePassiveConfig, component: str):
    if component not in COMPONENTS:
        raise ConfigError("component", component, f"must be one of {', '.join(COMPONENTS)}")
    return cfg.position_gains() if COMPONENTS[component] < 2 else cfg.velocity_gains()


def _laplacian(A: NDArray) -> NDArray:
    return np.diag(A.sum(axis=1)) - A


def _k_vector(k: ArrayLike, n: int) -> NDArray:
    k = np.asarray(k, dtype=float)
    if k.shape != (n,) or np.any(k < 0.0) or np.any(k > 1.0):
        raise ConfigError("k", k.tolist(), f"activations must be {n} numbers in [0, 1]")
    return k


def forcing_bound(cfg: ActivePassiveConfig, component: str, k: NDArray, delta_bar: float,
                  c_max: float, rate_max: float, dt: float = 0.0) -> NDArray:
    """Per-robot bound on |u_i|: α k_i (Δ̄ + Δ̂_max + ċ_max·dt) + (k0 − a + αβ) c_max + ċ_max."""
    g = _gains(cfg, component)
    kappa2 = delta_bar + g.delta_hat_max + rate_max * dt
    return g.alpha * k * kappa2 + (cfg.k0 - cfg.a + g.alpha * cfg.beta) * c_max + rate_max


@dataclass(frozen=True)
class Theorem2Bound:
    """(24) with the constants chosen in the module docstring."""

    bound: float
    premise_holds: bool
    constants: dict = field(default_factory=dict)


def theorem2_bound(cfg: ActivePassiveConfig, positions: ArrayLike, k: ArrayLike, component: str,
                   delta_bar: float, delta_bar_d: float, c_max: float, rate_max: float) -> Theorem2Bound:
    """Theorem 2's bound (24) for the graph of ``positions`` and activations ``k`` (N,)."""
    A = sensing_graph(positions, cfg.R_s)
    n = len(A)
    k = _k_vector(k, n)
    g = _gains(cfg, component)
    L = _laplacian(A)
    H = L + cfg.beta * np.eye(n) + np.diag(k)
    alpha1 = float(np.linalg.eigvalsh(H + cfg.mu * np.eye(n)).min())
    driven = k > 0
    sigma = g.Gamma * float(np.min(np.where(driven, k, 1.0)))
    alpha0 = min(alpha1, sigma)
    alpha2 = float(np.linalg.norm(forcing_bound(cfg, component, k, delta_bar, c_max, rate_max)))
    eta2, Ginv = float(delta_bar_d), 1.0 / g.Gamma
    kappa1 = alpha2 / (2 * alpha0) + math.sqrt(alpha2 ** 2 / (4 * alpha0 ** 2) + 2 * Ginv * alpha2 * eta2 / alpha0)
    kappa2 = delta_bar + g.delta_hat_max
    gamma0, gamma1 = 0.5 * min(1.0, 1.0 / g.gamma), 0.5 * max(1.0, 1.0 / g.gamma)
    bound = math.sqrt(gamma1 / gamma0 * kappa1 ** 2 + Ginv / gamma0 * kappa2 ** 2)
    M = (cfg.k0 - cfg.a) * np.eye(n) + g.alpha * H
    m = float(np.linalg.eigvalsh(0.5 * (M + M.T)).min())
    ell = float(np.linalg.norm(np.eye(n) - L, 2))
    premise = m > 0 and m * g.omega > ell ** 2 / 4.0
    consts = dict(alpha0=alpha0, alpha1=alpha1, alpha2=alpha2, sigma=sigma, eta2=eta2, kappa1=kappa1,
                  kappa2=kappa2, gamma0=gamma0, gamma1=gamma1, lambda_min_M=m, ell=ell)
    return Theorem2Bound(bound, bool(premise), consts)


def _reduced_generator(cfg: ActivePassiveConfig, g, A: NDArray, k: NDArray) -> NDArray:
    """A_c of (e, q) with p = U q, U an orthonormal basis of 1⊥: the mean of p obeys
    d/dt(1ᵀp) = −γω 1ᵀp, is never excited by e and starts at 0, so it is dropped."""
    n = len(A)
    L = _laplacian(A)
    M = (cfg.k0 - cfg.a) * np.eye(n) + g.alpha * (L + cfg.beta * np.eye(n) + np.diag(k))
    U = np.linalg.svd(np.eye(n) - np.full((n, n), 1.0 / n))[0][:, : n - 1]
    return np.block([[-M, U], [-g.gamma * U.T @ L, -g.gamma * g.omega * np.eye(n - 1)]])


def _reduced_map(cfg: ActivePassiveConfig, g, A: NDArray, k: NDArray, h: float) -> NDArray:
    """One Euler substep I + h A_c of (e, q)."""
    Ac = _reduced_generator(cfg, g, A, k)
    return np.eye(len(Ac)) + h * Ac


def _flow_sums(Ac: NDArray, n: int, dt: float, tol: float, max_iter: int, fine: int = FLOW_FINE,
               jump_envelopes: bool = False):
    """Upper bounds on ∫₀^∞ |e^{A_c r}|_ee dr and sup_t of the rows of |e^{A_c t}|_ee, and the
    tail factor, on the grid t = k dt + i h + τ, h = dt/fine, τ ∈ [0, h] (module docstring):
    |e^{A_c t}| ≤ |F^k E_h^i| G with F = e^{A_c dt}, E_h = e^{A_c h}, G = e^{|A_c| h}.
    With ``jump_envelopes``, also what a jump of c needs (`_JumpEnvelopes`; else None)."""
    d, h = len(Ac), dt / fine
    Eh, G = expm(Ac * h), expm(np.abs(Ac) * h)
    window = [np.eye(d)]
    for _ in range(fine - 1):
        window.append(Eh @ window[-1])
    window = np.hstack(window)                                         # (d, fine·d)
    F = Eh @ window[:, -d:]
    P, S, sup_T, norm_sum, norm_max = np.eye(d), np.zeros((n, n)), np.zeros(n), 0.0, 0.0
    rows = []
    drift = (G - np.eye(d))[:, :n].sum(axis=1)  # |(e^{A_c τ} − I) b| ≤ (G − I)|b| for b = [1_n; 0], τ ≤ h
    for _ in range(max_iter):
        X = np.abs(P[:n] @ window).reshape(n, fine, d) @ G[:, :n]     # (n, fine, n)
        S += h * X.sum(axis=1)
        per_sample = X.sum(axis=2).max(axis=1)
        sup_T = np.maximum(sup_T, per_sample)
        if jump_envelopes:
            Y = (P[:n] @ window).reshape(n, fine, d)
            rows.append((np.abs(Y[:, :, :n].sum(axis=2)) + np.abs(Y) @ drift).max(axis=1))
        norm = float(np.abs(P).sum(axis=1).max())
        norm_sum, norm_max = norm_sum + norm, max(norm_max, norm)
        P = F @ P
        theta = float(np.abs(P).sum(axis=1).max())
        if theta < tol:
            W = h * (np.abs(window).reshape(d, fine, d).sum(axis=1) @ G)
            tail = theta / (1.0 - theta) * norm_sum * float(W[:, :n].sum(axis=1).max())
            if not jump_envelopes:
                return S, sup_T, tail, None
            window_max = float((np.abs(window).reshape(d, fine, d) @ G).sum(axis=2).max())
            beyond = theta / (1.0 - theta) * norm_max * window_max
            return S, sup_T, tail, _JumpEnvelopes(dt, np.array(rows), beyond)
    raise ConfigError("max_iter", max_iter, "the impulse response did not decay: the estimator is not stable here")


@dataclass(frozen=True)
class _JumpEnvelopes:
    """What the jumps of c contribute (the corners of the human's path: v_h changes at once).

    Split c = c̃ + (c − c̃), c̃ the value of c at the latest sample (the held sample's noiseless
    part).  The estimator's state ξ depends on the samples only, so ẽ = ξ − c̃ obeys the error
    system with c̃ in place of c and no stale sample: a jump J of c̃ at a sample time moves
    every robot's ẽ by the same −J (ξ is continuous), the state b = [1_n; 0] of (e, q) times
    −J; and c − c̃ is −J from the corner to the next sample (≤ dt), 0 after.  So at any t,
    with the latest corner at lag L₀ and the m-th before it at least m·spacing older (taken
    in by the estimator at most dt after it happened):
        |e_i(t)| ≤ Σ_m J_m · unit(max(m·spacing − dt, 0))_i,
    where unit(L) ≥ sup_{t ≥ L} |(Φ(t) b)_i| and unit(0) ≥ |(Φ(0) b)_i| = 1 covers the latest
    corner both before the sample takes it in (J itself) and after.  With the sizes sorted
    largest first the sum bounds every order of the corners (the rearrangement inequality
    against a non-increasing envelope).  On [t0, t0 + h], |Φ(t) b| ≤ |Φ(t0) b| + |Φ(t0)|(G − I) b
    (``rows``: the sample-wise sups, (K, n)); past the K samples summed, ``beyond`` =
    θ/(1−θ)·max_r ‖F^r‖_∞·max_i ‖|E_h^i| G‖_∞ ≥ ‖e^{A_c t}‖_∞.  The direction b matters: the
    consensus of e does not drive p (L·1 = 0), so it decays at the leaks' and the activations'
    rate, not at the network's slowest."""

    dt: float
    rows: NDArray
    beyond: float

    def unit(self, lag: float) -> NDArray:
        k = int(math.floor(max(lag, 0.0) / self.dt))
        if k >= len(self.rows):
            return np.full(self.rows.shape[1], self.beyond)
        return np.maximum(self.rows[k:].max(axis=0), self.beyond)

    def bound(self, jumps: NDArray, spacing: float) -> NDArray:
        """Per robot, sup_t |e_i(t)| due to jumps of sizes ``jumps`` at least ``spacing`` s apart."""
        out = np.zeros(self.rows.shape[1])
        for m, J in enumerate(np.sort(np.abs(np.asarray(jumps, float)))[::-1]):
            out += J * self.unit(m * spacing - self.dt)
        return out


def _impulse_sums(F: NDArray, n: int, tol: float, max_iter: int, block: int = 256):
    """Σ_r |(F^r)_ee|, sup_r of its row sums, and the geometric tail factor θ/(1−θ)·Σ_q‖F^q‖_∞
    (θ = ‖F^R‖_∞ at the stopping power R), summing powers a block at a time."""
    d = len(F)
    powers = np.empty((block, d, d))
    powers[0] = np.eye(d)
    for r in range(1, block):
        powers[r] = F @ powers[r - 1]
    F_block = F @ powers[-1]
    S, sup_T, norm_sum = np.zeros((n, n)), np.zeros(n), 0.0
    for _ in range(max(1, max_iter // block)):
        ee = np.abs(powers[:, :n, :n])
        S += ee.sum(axis=0)
        sup_T = np.maximum(sup_T, ee.sum(axis=2).max(axis=0))
        norms = np.abs(powers).sum(axis=2).max(axis=1)
        norm_sum += float(norms.sum())
        powers = F_block @ powers
        theta = float(np.abs(powers[0]).sum(axis=1).max())
        if theta < tol:
            return S, sup_T, theta / (1.0 - theta) * norm_sum
    raise ConfigError("max_iter", max_iter, "the impulse response did not decay: the estimator is not stable here")


@dataclass(frozen=True)
class WorstCaseBound:
    """Certified sup_t |e_i(t)| per robot for one component (frozen graph and activations).
    ``integrator``: the map it certifies; ``substeps``: Euler substeps per dt (1 for the flow)."""

    per_robot: NDArray
    transient: NDArray
    steady: NDArray
    substeps: int
    integrator: str = "exact"

    @property
    def bound(self) -> float:
        return float(self.per_robot.max())


def worst_case_bound(cfg: ActivePassiveConfig, positions: ArrayLike, k: ArrayLike, component: str, dt: float,
                     delta_bar: float, c_max: float, rate_max: float, e0_max: float | None = None,
                     tol: float = 1e-9, max_iter: int = 2_000_000, integrator: str | None = None,
                     jumps: ArrayLike | None = None, jump_spacing: float = 0.0) -> WorstCaseBound:
    """ℓ∞ worst case of the estimator's error e = ξ − c (see the module docstring).

    e0_max: bound on the initial error (default Δ̄: every robot starts from a sample or the
    mean of samples).  integrator: the estimator's ("exact", "chebyshev", "radau", "euler"; default the one
    `ActivePassiveEstimator` uses for this N).  The impulse response is summed until
    ‖F^r‖_∞ < tol; the rest is bounded geometrically and added.
    jumps: sizes |Δc| of c's jumps (a path's corners), at least ``jump_spacing`` s apart, on top
    of the sustained rate bound ``rate_max`` (`_JumpEnvelopes`); the Euler map takes each as
    the sustained rate max|Δc|/dt instead."""
    dt = check_positive("dt", dt)
    for name, v in (("delta_bar", delta_bar), ("c_max", c_max), ("rate_max", rate_max),
                    ("jump_spacing", jump_spacing)):
        check_nonnegative(name, v)
    jumps = _jump_sizes(jumps)
    A = sensing_graph(positions, cfg.R_s)
    n = len(A)
    k = _k_vector(k, n)
    g = _gains(cfg, component)
    probe = ActivePassiveEstimator(n, cfg, integrator=integrator or "auto")
    method = probe.method_for(n)
    if method == "euler" and len(jumps):
        rate_max, jumps = rate_max + float(jumps.max()) / dt, jumps[:0]
    u = forcing_bound(cfg, component, k, delta_bar, c_max, rate_max, dt)
    e0 = delta_bar if e0_max is None else check_nonnegative("e0_max", e0_max)
    jump_part = np.zeros(n)
    if method == "euler":
        n_sub = max(1, math.ceil(dt * probe._stiffness(float(A.sum(axis=1).max(initial=0.0))) / 0.5))
        h = dt / n_sub
        S, sup_T, tail_factor = _impulse_sums(_reduced_map(cfg, g, A, k, h), n, tol, max_iter)
        u = h * u
    else:
        n_sub = 1
        S, sup_T, tail_factor, env = _flow_sums(_reduced_generator(cfg, g, A, k), n, dt, tol,
                                                max_iter // FLOW_FINE + 1, jump_envelopes=len(jumps) > 0)
        if env is not None:
            jump_part = env.bound(jumps, jump_spacing)
    transient = sup_T * e0
    steady = S @ u + tail_factor * float(u.max()) + jump_part
    return WorstCaseBound(transient + steady, transient, steady, n_sub, method)


def _jump_sizes(jumps: ArrayLike | None) -> NDArray:
    if jumps is None:
        return np.zeros(0)
    sizes = np.abs(np.asarray(jumps, dtype=float)).reshape(-1)
    if not np.all(np.isfinite(sizes)):
        raise ConfigError("jumps", sizes.tolist(), "every jump size must be a finite number")
    return sizes


@dataclass(frozen=True)
class HumanErrorBounds:
    """e_x and e_v of Theorem 4 from the per-component worst cases."""

    e_x: float
    e_v: float
    components: dict


def human_error_bounds(cfg: ActivePassiveConfig, robot_positions: ArrayLike, human_position: ArrayLike, dt: float,
                       delta_p: float, delta_v: float, workspace_center: ArrayLike, R0: float,
                       speed_max: float, accel_max: float,
                       estimator_origin: ArrayLike = (0.0, 0.0), velocity_jumps: ArrayLike | None = None,
                       jump_spacing: float = 0.0) -> HumanErrorBounds:
    """Certified e_x, e_v for robots frozen at ``robot_positions`` around the human (activations
    from the true distances).  c_max: |x_h − o| ≤ |x0 − o| + R0 per coordinate, o the
    estimator's ``origin`` (where its leaks pull; the human stays in W_c), |v_h| ≤ speed_max;
    rates: speed_max for positions, accel_max (sustained) for velocities, and ``velocity_jumps``
    (m, 2): the changes of v_h at the path's corners, at least ``jump_spacing`` s apart."""
    x = np.asarray(robot_positions, float)
    k = activation(np.linalg.norm(x - np.asarray(human_position, float), axis=1), cfg.R_s, cfg.R_k)
    x0 = np.asarray(workspace_center, float) - np.asarray(estimator_origin, float)
    jumps = np.zeros((0, 2)) if velocity_jumps is None else np.asarray(velocity_jumps, float).reshape(-1, 2)
    comps = {}
    for name, idx in COMPONENTS.items():
        if idx < 2:
            comps[name] = worst_case_bound(cfg, x, k, name, dt, delta_p, abs(x0[idx]) + R0, speed_max)
        else:
            comps[name] = worst_case_bound(cfg, x, k, name, dt, delta_v, speed_max, accel_max,
                                           jumps=jumps[:, idx - 2], jump_spacing=jump_spacing)
    e_x = math.hypot(comps["x"].bound, comps["y"].bound)
    e_v = math.hypot(comps["vx"].bound, comps["vy"].bound)
    return HumanErrorBounds(e_x, e_v, comps)
