r"""Adaptive active–passive estimator of the human's state (17)–(23), and a low-pass baseline.

Each robot i runs, for each component c(t) ∈ {x_h, y_h, v_xh, v_yh} separately (Section IV-A),
a sensor state ξ_i (its estimate of c), an integral action p_i and an uncertainty estimate
Δ̂_i.  The seed's (19)–(23) are garbled; this is the reading implemented, equation by equation.
Sums run over the sensing graph, a_ij = 1 iff ‖x_i − x_j‖ ≤ R_s (i ≠ j); L is its Laplacian.

(17)  ξ̇_i = a ξ_i + η_i.
(18)  An active robot samples the human: c̄_i = c + Δ_i with |Δ_i| ≤ Δ̄ (Assumption 1:
      uniform in ±Δ_p or ±Δ_v per coordinate, a fresh draw per robot and sample).  The seed
      writes the measured innovation as ξ̄_i − c_h; here it is ξ_i − c̄_i (the sensor state is
      the robot's own software state, known exactly; only the human is seen with uncertainty).
(19)  η_i = −k0 ξ_i − α[Σ_j a_ij(ξ_i − ξ_j) + β ξ_i] + p_i − α k_ih (ξ_i − c̄_i) + v_i.
      The seed puts β_i ξ_i inside the sum; it is taken once (H(G) = L + B + K of Theorem 2).
      With a = k0 (the paper's 1 = 1) the drift a ξ_i is cancelled exactly; k0 − a > 0 and
      β > 0 are leaks that bias ξ toward 0 by a fraction ≈ (k0 − a + αβ)/(α k_ih) of c.
(20)  ṗ_i = −γ[Σ_j a_ij(ξ_i − ξ_j) + ω p_i] + w_i,  p_i(0) = 0  (ω p_i taken once, not per
      neighbour).  At equilibrium p = −L ξ/ω: the integral action multiplies the consensus
      gain by ≈ 1 + 1/(αω), so passive robots follow the active ones closely.
(21)  v_i = −α k_ih Δ̂_i: it turns the innovation into ξ_i − (c̄_i − Δ̂_i), i.e. the sample
      corrected by its estimated uncertainty.  The seed's other terms of (21), k0Δ̂_i +
      α[Σ(Δ̂_i − Δ̂_j) + β_iΔ̂_i], and (22) cancel uncertainty on the exchanged sensor states
      ξ̄_j; robots exchange ξ_j exactly here, so those terms are identically zero:
(22)  w_i = 0.
(23)  Δ̂̇_i = Γ Proj(Δ̂_i, τ_i) with τ_i = k_ih (c̄_i − ξ̂_i − Δ̂_i) when robot i and at least one
      neighbour sense the human, τ_i = −Δ̂_i otherwise.  ξ̂_i = Σ_j a_ij k_jh c̄_j / Σ_j a_ij k_jh
      is the neighbours' sample of c, so Δ̂_i → the part of Δ_i that differs from the
      neighbours' (a stable gradient law; the seed's factor −a gives a = 1 the wrong sign).
      The common part of the uncertainty is not identifiable from samples of the human
      alone (a common sensor bias looks exactly like a displaced human); a law driven by
      c̄_i − ξ_i instead would let Δ̂ absorb the human's own motion.  Proj is the smooth
      projection onto |Δ̂| ≤ Δ̂_max (tolerance ε = PROJ_EPS): Proj(θ, y) = y·(1 − f(θ)) when
      f(θ) > 0 and θy > 0, else y, with f(θ) = ((1 + ε)θ² − Δ̂_max²)/(ε Δ̂_max²).
      For i.i.d. samples Δ̂ cannot cancel the noise (its rate bound Δ̄_d is 2Δ̄/dt); it removes
      the slow relative part, the network averages the rest.

Activation k_ih: C¹ bump of the robot-to-human distance d_i measured by robot i,
k = 1 for d ≤ R_k, 1 − 3s² + 2s³ with s = (d − R_k)/(R_s − R_k) in between, 0 for d ≥ R_s
(zero slope at both ends).  The seed's reading is R_k = 0 ("1 at the robot"); R_k > 0
(`ActivePassiveConfig.R_k`) is a plateau option.  A robot without a finite sample of a component has k = 0 for it (passive).

Time discretisation: samples (c̄, k_ih, the graph, ξ̂) are held over dt (zero-order hold).
(23) does not involve ξ or p, so Δ̂ is solved first, element by element, in closed form: exactly
where it is linear (Δ̂ → c̄ − ξ̂ at rate Γk_ih, or → 0 at rate Γ), and where the projection acts
by an exact Bernoulli solution in the band |Δ̂| > Δ̂_max/sqrt(1+ε) with the factor (Δ̂_max + |Δ̂|)
frozen at its mean (< 2.5 % variation across the band; Δ̂ within 1e-4·Δ̂_max of the ODE).  Over
the step Δ̂(t) = T + (Δ̂(0) − T)e^{−λt} (exact off the band; matched at the end in it), so
|Δ̂(t)| ≤ Δ̂_max at every t.  (17)–(22) are then linear in (ξ, p) with that input and are
advanced per component type (x/y share gains, v_x/v_y share gains; both columns at once):
  * "exact" (N ≤ N_EXACT_MAX = 8): the exact flow, one matrix exponential of the 4N+2 augmented
    matrix per type (Padé 13 with scaling and squaring), recomputed every step as the graph
    and k_ih change;
  * "chebyshev" (larger teams): the same flow by its Chebyshev expansion on the spectrum's
    interval, truncated at a relative tail of 1e-8 (about 20–30 sparse sweeps per update at
    Section V's gains; `estimation.active_passive_flow`);
  * "radau": the same flow by RADAU_SUBSTEPS = 4 steps of the (2,3) Padé approximant of e^z
    (Radau IIA's stability function: L-stable, order 5, ≤ 1.6e-5 of a transient's amplitude
    for any real eigenvalue), solved through a symmetric N × N system per pole (dense);
  * "euler": explicit Euler substeps h ≤ 0.5/s of all of (17)–(23), s a Gershgorin bound on
    the stiffness, Δ̂ clipped to ±Δ̂_max after each (sparse).
"auto" (the default) takes exact for N ≤ N_EXACT_MAX and chebyshev above.  Exact and
chebyshev run as one compiled call per update (`estimation.active_passive_flow`);
``compiled=False`` runs the NumPy implementation instead, with its own "auto" (exact, radau
up to N_RADAU_MAX = 64, euler above): the readable reference the compiled update is tested
against.  Radau and Euler run in NumPy either way.
A step in which some Δ̂ enters the band is split in BAND_SPLIT = 8 (the path bends there).
Against a solve_ivp reference (tests/estimation/test_est_integration.py): exact ≤ 1e-9 m,
chebyshev ≤ 1e-6 m, radau ≤ 2e-4 m, Euler ≈ 1e-2 m at Section V's gains (also on a 100-robot grid,
where Euler is 5e-4 m off); in a band-bound run ≤ 2e-3 m.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse
from scipy.linalg.lapack import dgetrf, dgetri, zgetrf, zgetri
from scipy.spatial import cKDTree

from . import active_passive_flow as _flow
from .config import ActivePassiveConfig, ConfigError, LowPassConfig

PROJ_EPS = 0.1


def activation(distance: ArrayLike, R_s: float, R_k: float = 0.0) -> NDArray[np.float64]:
    """k_ih of (19): 1 for d ≤ R_k, C¹ cubic down to 0 at R_s, 0 beyond; NaN distance → 0."""
    d = np.asarray(distance, dtype=float)
    s = np.clip((np.nan_to_num(d, nan=np.inf) - R_k) / (R_s - R_k), 0.0, 1.0)
    return 1.0 - 3.0 * s ** 2 + 2.0 * s ** 3


def projection(theta: NDArray, y: NDArray, theta_max: NDArray, eps: float = PROJ_EPS) -> NDArray:
    """Smooth projection operator Proj(θ, y) for scalars (elementwise), bound θ_max."""
    f = ((1.0 + eps) * theta ** 2 - theta_max ** 2) / (eps * theta_max ** 2)
    shrink = (f > 0.0) & (theta * y > 0.0)
    return np.where(shrink, y * (1.0 - np.minimum(f, 1.0)), y)


def sensing_graph(positions: ArrayLike, R_s: float) -> NDArray[np.float64]:
    """Adjacency a_ij = 1 iff ‖x_i − x_j‖ ≤ R_s, i ≠ j (rows with non-finite positions: none)."""
    x = np.asarray(positions, dtype=float)
    diff = x[:, None, :] - x[None, :, :]
    with np.errstate(invalid="ignore"):
        A = (np.einsum("ijk,ijk->ij", diff, diff) <= R_s * R_s).astype(float)
    np.fill_diagonal(A, 0.0)
    return A


def _graph_operator(positions: NDArray, R_s: float):
    """(adjacency operator, degrees (N,1)): dense for small teams, sparse from a k-d tree
    for large ones (each robot has few neighbours within R_s)."""
    n = len(positions)
    if n <= 64:
        A = sensing_graph(positions, R_s)
        return A, A.sum(axis=1, keepdims=True)
    ok = np.all(np.isfinite(positions), axis=1)
    idx = np.flatnonzero(ok)
    pairs = cKDTree(positions[ok]).query_pairs(R_s, output_type="ndarray")
    i, j = idx[pairs[:, 0]], idx[pairs[:, 1]]
    A = sparse.csr_matrix((np.ones(2 * len(i)), (np.r_[i, j], np.r_[j, i])), shape=(n, n))
    return A, np.asarray(A.sum(axis=1))


def _check_inputs(n: int, pos, vel, robots) -> tuple[NDArray, NDArray, NDArray]:
    out = []
    for name, v in (("pos_meas", pos), ("vel_meas", vel), ("robot_positions", robots)):
        a = np.asarray(v, dtype=float)
        if a.shape != (n, 2):
            raise ValueError(f"{name}: shape {a.shape}, expected ({n}, 2)")
        out.append(np.where(np.isfinite(a), a, np.nan))
    return out[0], out[1], out[2]


def _initial(meas: NDArray, name: str) -> NDArray:
    """Start from each robot's own sample; robots without one take the mean of the others'
    (the sensed information exchanged over the connected graph of Assumption 2)."""
    ok = np.all(np.isfinite(meas), axis=1)
    if not ok.any():
        raise ValueError(f"{name}: no robot has a finite sample of the human at reset; nothing to start from")
    x = meas.copy()
    x[~ok] = meas[ok].mean(axis=0)
    return x


# Sizes at which `ActivePassiveEstimator` switches integrator (integrator="auto").  Compiled:
# the exact flow up to N_EXACT_MAX (the paper's teams get the exact flow, which the bounds of
# `estimation.bounds` certify; its block exponential costs O(N³): 15 µs at N = 4, 55 µs at
# N = 8), the Chebyshev flow above (O(N), ~1e-8 relative; 8–11 µs there).  NumPy
# (compiled=False): the dense N × N inverses of the rational scheme stop paying off against
# sparse Euler above N_RADAU_MAX (benchmarks/bench_estimation.py).
N_EXACT_MAX = 8
N_RADAU_MAX = 64
RADAU_SUBSTEPS = 4
BAND_SPLIT = 8
INTEGRATORS = ("auto", "exact", "chebyshev", "radau", "euler")
COMPILED = ("exact", "chebyshev")
VERLET_SKIN = 0.25  # of R_s: the compiled update's reused candidate lists (`_candidates`)
_NO_LISTS = (np.zeros(0, np.int64), np.zeros(0, np.int64))


def _radau_partial_fractions():
    """Poles z_j and residues c_j of the (2,3) Padé approximant of e^z (the stability function
    of the 3-stage Radau IIA method, L-stable, order 5): R(z) = Σ_j c_j / (z − z_j)."""
    P = np.array([1.0, 2.0 / 5.0, 1.0 / 20.0])
    Q = np.array([1.0, -3.0 / 5.0, 3.0 / 20.0, -1.0 / 60.0])
    poles = np.roots(Q[::-1])
    res = np.polyval(P[::-1], poles) / np.polyval(np.polyder(Q[::-1]), poles)
    real = int(np.argmin(np.abs(poles.imag)))
    cplx = int(np.argmax(poles.imag))
    return poles[real].real, res[real].real, poles[cplx], res[cplx]


RADAU_Z1, RADAU_C1, RADAU_Z2, RADAU_C2 = _radau_partial_fractions()


PADE13 = np.array([64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
                   129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
                   40840800.0, 960960.0, 16380.0, 182.0, 1.0])


def _expm(a: NDArray) -> NDArray:
    """e^a for a stack of small matrices: Padé 13 with scaling and squaring (Higham 2005), in
    numpy matmul and solve only.  scipy.linalg.expm computes the same, but its LAPACK solve
    wakes OpenBLAS threads, which on a busy machine costs milliseconds per call."""
    norm = float(np.abs(a).sum(axis=-2).max())
    s = max(0, math.ceil(math.log2(norm / 5.371920351148152))) if norm > 0 else 0
    a = a / 2.0 ** s
    b = PADE13
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    r = np.linalg.solve(v - u, v + u)
    for _ in range(s):
        r = r @ r
    return r


def _inverse(a: NDArray) -> NDArray:
    """a⁻¹ by LAPACK getrf + getri (real or complex) called directly: the scipy wrappers'
    overhead dominates at these sizes, and getrs with few right-hand sides (as potrf/potri)
    wakes OpenBLAS threads, milliseconds per call on a busy machine, so the substeps multiply
    by the inverse instead."""
    getrf, getri = (zgetrf, zgetri) if np.iscomplexobj(a) else (dgetrf, dgetri)
    lu, piv, info = getrf(a)
    if info == 0:
        inv, info = getri(lu, piv)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular resolvent in the active-passive update (LAPACK info {info})")
    return inv


def _phi(y: NDArray) -> NDArray:
    """(e^y − 1)/y for y ≤ 0, continuous at 0."""
    small = np.abs(y) < 1e-12
    return np.where(small, 1.0 + 0.5 * y, np.expm1(y) / np.where(small, 1.0, y))


def _band_solution(u0, bb, rate, dmax, t, eps: float = PROJ_EPS):
    """|Δ̂| after time t for elements whose (23) drives them outward into the projection band
    (sign-flipped so the target bb = |c̄ − ξ̂| > 0 and the motion is increasing).

    Below M_in = Δ̂_max/sqrt(1+ε) the motion is linear, u' = rate (bb − u), solved exactly up
    to the entry time; in the band u' = rate (bb − u)(1 − f(u)) = c (bb − u)(M − u)(M + u) with
    c = rate (1+ε)/(ε M²).  With w = M − u and (M + u) frozen at the path's mean value (it varies
    by < 2.5 % across the band; one fixed-point pass picks the mean), w' = −c' w (w + d),
    d = bb − M, a Bernoulli equation solved in closed form, overflow-free for either sign of d."""
    M = dmax
    M_in = M / math.sqrt(1.0 + eps)
    t_in = np.where(u0 >= M_in, 0.0, np.log((bb - u0) / (bb - M_in)) / rate)
    tau = np.maximum(t - t_in, 0.0)
    us = np.maximum(u0, M_in)
    w0, d = M - us, bb - M
    u_ref = us
    for _ in range(2):
        c = rate * (1.0 + eps) * (M + u_ref) / (eps * M * M)
        x = c * d * tau
        w = w0 * np.exp(-np.maximum(x, 0.0)) / (np.exp(np.minimum(x, 0.0)) + w0 * c * tau * _phi(-np.abs(x)))
        u_ref = 0.5 * (us + (M - w))
    return M - w


def _delta_hat_path(dh0, b, k, informed, Gamma, dmax, dt):
    """(23) over one step with held samples: Δ̂(t) = T + (Δ̂(0) − T) e^{−λt} per element, and Δ̂(dt).

    (23) does not involve ξ or p, so it is solved first, element by element: exactly where it is
    linear (uninformed: T = 0, λ = Γ; informed: T = c̄ − ξ̂, λ = Γ k_ih); where the projection
    acts (outward motion into |Δ̂| > Δ̂_max/sqrt(1+ε)) by `_band_solution`, and T, λ are then the
    fixed point T = ±min(|c̄ − ξ̂|, Δ̂_max) and the rate that reproduces Δ̂(dt) exactly.  The path
    stays between Δ̂(0) and Δ̂(dt), so |Δ̂(t)| ≤ Δ̂_max throughout (bounds.py relies on it)."""
    rate = np.where(informed, Gamma * k, Gamma)
    T = np.where(informed, b, 0.0)
    decay = np.exp(-rate * dt)
    dh1 = T + (dh0 - T) * decay
    sgn = np.sign(b)
    u0, bb, u1 = sgn * dh0, np.abs(b), sgn * dh1
    M_in = dmax / math.sqrt(1.0 + PROJ_EPS)
    band = informed & (bb > M_in) & (u1 > M_in) & (u0 < bb)
    lam = rate.copy()
    if band.any():
        ub = _band_solution(u0[band], bb[band], rate[band], dmax[band], dt)
        Tb = np.minimum(bb[band], dmax[band])
        gap = Tb - u0[band]   # > 0 unless already at the fixed point (then the path is constant)
        ratio = np.where(gap > 1e-12 * dmax[band], np.clip((Tb - ub) / np.maximum(gap, 1e-300), 1e-300, 1.0), 1.0)
        s = sgn[band]
        dh1[band], T[band], lam[band] = s * ub, s * Tb, -np.log(ratio) / dt
    return T, lam, np.clip(dh1, -dmax, dmax), bool(band.any())



class ActivePassiveEstimator:
    """(17)–(23) for N robots and the 4 components at once; ``position``/``velocity`` (N,2)
    are each robot's own estimate of x_h and v_h.

    integrator: "exact" (zero-order-hold flow by a matrix exponential), "chebyshev" (the same
    flow by a Chebyshev expansion, sparse), "radau" (the same flow by an L-stable order-5
    rational approximation, RADAU_SUBSTEPS substeps), "euler" (explicit Euler substeps of the
    whole of (17)–(23)), or "auto" (see the module docstring and `method_for`).  compiled:
    exact and chebyshev as one Numba call per update (default), or the NumPy implementation
    (compiled=False: exact, radau, euler; the reference of the tests).  origin: the point the
    position components are estimated relative to (where the leaks k0 − a and β of (19)
    pull; the stack uses the workspace centre x0).  ``method`` and ``substeps`` report what the
    last update used (for chebyshev, ``substeps`` counts the sparse sweeps of both types)."""

    def __init__(self, n_robots: int, config: Optional[ActivePassiveConfig] = None, integrator: str = "auto",
                 compiled: bool = True, origin: ArrayLike = (0.0, 0.0)):
        if int(n_robots) < 1:
            raise ConfigError("n_robots", n_robots, "must be ≥ 1")
        self._origin = np.array(origin, dtype=float)
        self._origin.flags.writeable = False  # fixed: the compiled update's parameters hold it too
        if self._origin.shape != (2,) or not np.all(np.isfinite(self._origin)):
            raise ConfigError("origin", origin, "must be a finite point [x, y]")
        if integrator not in INTEGRATORS:
            raise ConfigError("integrator", integrator, f"must be one of {', '.join(INTEGRATORS)}")
        if integrator == "chebyshev" and not compiled:
            raise ConfigError("integrator", integrator, "is compiled only (compiled=True)")
        self.compiled = bool(compiled)
        self.n = int(n_robots)
        self.config = cfg = config or ActivePassiveConfig()
        self.integrator = integrator
        gp, gv = cfg.position_gains(), cfg.velocity_gains()
        # Columns: x_h, y_h, v_xh, v_yh; "types" (position, velocity) share gains.
        self.alpha = np.array([gp.alpha, gp.alpha, gv.alpha, gv.alpha])
        self.gamma = np.array([gp.gamma, gp.gamma, gv.gamma, gv.gamma])
        self.omega = np.array([gp.omega, gp.omega, gv.omega, gv.omega])
        self.Gamma = np.array([gp.Gamma, gp.Gamma, gv.Gamma, gv.Gamma])
        self.dmax = np.array([gp.delta_hat_max, gp.delta_hat_max, gv.delta_hat_max, gv.delta_hat_max])
        self.xi = np.full((self.n, 4), np.nan)
        self.p = np.zeros((self.n, 4))
        self.delta_hat = np.zeros((self.n, 4))
        self.k = np.zeros((self.n, 4))
        self.substeps = 0
        self.method = ""
        self._idx_big, self._idx_aug = self._exact_layout(self.n)
        self._diag = np.arange(self.n)
        self._Gamma_b, self._dmax_b = (np.ascontiguousarray(np.broadcast_to(v, (self.n, 4))) for v in (self.Gamma, self.dmax))
        # the compiled update's parameters: (dt, R_s, R_k, a, k0, β, ε, tolerance, origin) and gains per column
        self._par = np.array([0.0, cfg.R_s, cfg.R_k, cfg.a, cfg.k0, cfg.beta, PROJ_EPS, _flow.CHEB_TOL, *self.origin])
        self._checked_state: Optional[tuple] = None  # the state arrays `_own_state` last checked
        self._verlet: Optional[tuple[NDArray, NDArray, NDArray]] = None  # (anchor, start, cols)
        self.lists_built = 0
        self._work: Optional[NDArray] = None  # the Chebyshev flow's workspace
        self._gains = np.stack([self.alpha, self.gamma, self.omega, self.Gamma, self.dmax])

    @staticmethod
    def _exact_layout(n: int):
        """Flat positions of the per-step entries of `_flow_exact`'s augmented matrix (size 4N+2:
        ξ, p, then per column c the path block q_c and its constant) and of its initial state."""
        i, size = np.arange(n), 4 * n + 2
        b0, b1 = 2 * n, 3 * n + 1                                  # path blocks of columns 0 and 1
        # I (ξ ← p), −γω (p ← p), −αK (ξ ← q_0, q_1), −λ (q_c ← q_c), g_c/σ_c (ξ ← constant_c)
        rows = np.concatenate([i, n + i, i, i, b0 + i, b1 + i, i, i])
        cols = np.concatenate([n + i, n + i, b0 + i, b1 + i, b0 + i, b1 + i, np.full(n, b0 + n), np.full(n, b1 + n)])
        aug_rows = np.concatenate([i, n + 1 + i, [n, 2 * n + 1]])
        aug_cols = np.concatenate([np.zeros(n, int), np.ones(n, int), [0, 1]])
        return rows * size + cols, aug_rows * 2 + aug_cols

    @property
    def origin(self) -> NDArray[np.float64]:
        """The point the position components are estimated relative to (read-only)."""
        return self._origin

    @property
    def position(self) -> NDArray[np.float64]:
        return self.xi[:, :2] + self.origin

    def _local(self, pos_meas: ArrayLike, robot_positions: ArrayLike) -> tuple[NDArray, NDArray]:
        """Positions relative to `origin`: the leaks k0 − a and β of (19) pull ξ toward 0, so
        the frame's origin is where they pull; a shared point (the workspace centre) keeps the
        estimator translation invariant, as the rest of the loop is."""
        out = []
        for name, v in (("pos_meas", pos_meas), ("robot_positions", robot_positions)):
            a = np.asarray(v, dtype=float)
            if a.shape != (self.n, 2):
                raise ValueError(f"{name}: shape {a.shape}, expected ({self.n}, 2)")
            out.append(a - self.origin)
        return out[0], out[1]

    @property
    def velocity(self) -> NDArray[np.float64]:
        return self.xi[:, 2:]

    def reset(self, pos_meas: ArrayLike, vel_meas: ArrayLike, robot_positions: ArrayLike) -> None:
        """ξ_i(0) from the first samples, p_i(0) = 0, Δ̂_i(0) = 0."""
        pos_meas, robot_positions = self._local(pos_meas, robot_positions)
        pos, vel, _ = _check_inputs(self.n, pos_meas, vel_meas, robot_positions)
        self.xi = np.hstack([_initial(pos, "pos_meas"), _initial(vel, "vel_meas")])
        self.p[:] = 0.0
        self.delta_hat[:] = 0.0

    def _activation(self, pos: NDArray, vel: NDArray, robots: NDArray) -> NDArray:
        k_pos = activation(np.linalg.norm(pos - robots, axis=1), self.config.R_s, self.config.R_k)
        k_vel = np.where(np.all(np.isfinite(vel), axis=1), k_pos, 0.0)
        return np.column_stack([k_pos, k_pos, k_vel, k_vel])

    def _stiffness(self, deg: float) -> float:
        """Gershgorin bound on the stiffness of (17)–(23) for a graph of maximum degree deg."""
        cfg = self.config
        s = (cfg.k0 - cfg.a) + self.alpha * (2.0 * deg + cfg.beta + 1.0) + self.gamma * (2.0 * deg + self.omega) + self.Gamma
        return float(np.max(s)) + 1.0

    def method_for(self, n: int) -> str:
        """The integrator used for a team of n robots."""
        if self.integrator != "auto":
            return self.integrator
        if self.compiled:
            return "exact" if n <= N_EXACT_MAX else "chebyshev"
        return "exact" if n <= N_EXACT_MAX else "radau" if n <= N_RADAU_MAX else "euler"

    def update(self, pos_meas: ArrayLike, vel_meas: ArrayLike, robot_positions: ArrayLike, dt: float) -> None:
        """Advance (17)–(23) over dt seconds with these samples held; NaN rows are passive robots."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt = {dt!r}: must be a finite number > 0")
        method = self.method_for(self.n)
        if self.compiled and method in COMPILED:
            return self._update_compiled(pos_meas, vel_meas, robot_positions, float(dt), method)
        pos_meas, robot_positions = self._local(pos_meas, robot_positions)
        pos, vel, robots = _check_inputs(self.n, pos_meas, vel_meas, robot_positions)
        A, deg = _graph_operator(robots, self.config.R_s)
        k = self._activation(pos, vel, robots)
        cbar = np.nan_to_num(np.hstack([pos, vel]))  # multiplied by k = 0 where missing
        w = A @ k                                    # neighbours' total activation per component
        xi_hat = np.divide(A @ (k * cbar), w, out=np.zeros_like(w), where=w > 0)
        informed = (k > 0) & (w > 0)
        if method == "euler":
            self._update_euler(A, deg, k, cbar, xi_hat, informed, dt)
        else:
            A = A.toarray() if sparse.issparse(A) else A
            lap = np.diag(deg[:, 0]) - A
            b = cbar - xi_hat
            # Where the projection acts, Δ̂'s path bends (linear, then held near the bound); one
            # exponential per step would misplace the bend, so the step is split.
            path = _delta_hat_path(self.delta_hat, b, k, informed, self._Gamma_b, self._dmax_b, dt)
            split = BAND_SPLIT if path[3] else 1
            h = dt / split
            cache: dict = {"dt": dt}
            xi, p, dh = self.xi, self.p, self.delta_hat
            for _ in range(split):
                if split > 1:
                    path = _delta_hat_path(dh, b, k, informed, self._Gamma_b, self._dmax_b, h)
                T, lam, dh1, _band = path
                xi, p = self._flow(method, lap, k, self.alpha * k * (cbar - T), dh - T, lam, xi, p, h, cache)
                dh = dh1
            self.xi, self.p, self.delta_hat = xi, p, dh
            self.substeps = split * (1 if method == "exact" else max(1, RADAU_SUBSTEPS // split))
        self.k, self.method = k, method

    def _update_compiled(self, pos_meas, vel_meas, robot_positions, dt: float, method: str) -> None:
        """The whole update in one compiled call (`estimation.active_passive_flow.update`), which
        also takes the samples to the `origin` frame; missing or non-finite samples are handled
        there (k = 0), as NaN rows are here."""
        arrays = []
        for name, v in (("pos_meas", pos_meas), ("vel_meas", vel_meas), ("robot_positions", robot_positions)):
            a = np.ascontiguousarray(v, dtype=float)
            if a.shape != (self.n, 2):
                raise ValueError(f"{name}: shape {a.shape}, expected ({self.n}, 2)")
            arrays.append(a)
        # In place, as the Kalman filter updates its mean: fresh state arrays every update cost
        # cache misses and page faults (0.2 ms at N = 4096), and so would a fresh workspace.
        state = (self.xi, self.p, self.delta_hat, self.k)
        if self._checked_state is None or any(a is not b for a, b in zip(state, self._checked_state)):
            self._own_state()
        self._par[0] = dt
        if self._work is None:
            self._work = np.empty((5, self.n if method == "chebyshev" else 1, 16))
        split, sweeps = _flow.update(self.xi, self.p, self.delta_hat, *arrays, *self._candidates(arrays[2]), self._par,
                                     self._gains, _flow.EXACT if method == "exact" else _flow.CHEBYSHEV, BAND_SPLIT,
                                     self.xi, self.p, self.delta_hat, self.k, self._work)
        self.method = method
        self.substeps = split if method == "exact" else sweeps

    def _own_state(self) -> None:
        """Make the state arrays float64, C-contiguous and writeable (the compiled update writes
        them in place), copying those that are not; remembered, so that an update checks only
        that they are still the same objects (the flag lookups cost 4 µs per update at N = 4)."""
        for name in ("xi", "p", "delta_hat", "k"):
            a = getattr(self, name)
            if not (a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable):
                setattr(self, name, np.array(a, dtype=float))
        self._checked_state = (self.xi, self.p, self.delta_hat, self.k)

    def _candidates(self, robots: NDArray) -> tuple[NDArray, NDArray]:
        """Verlet lists for the compiled update: every pair within R_s + skin when built, reused
        while no robot moved more than skin/2 (then every pair now within R_s is in them; the
        update filters them by the current distance, so the graph is exactly the fresh one).
        Small teams build their graph in the update (empty lists)."""
        if self.n <= _flow.SMALL_TEAM:
            return _NO_LISTS
        skin = VERLET_SKIN * self.config.R_s
        if self._verlet is not None and _flow.max_displacement2(robots, self._verlet[0]) < (0.5 * skin) ** 2:
            return self._verlet[1], self._verlet[2]
        start, cols = np.empty(self.n + 1, np.int64), np.empty(32 * self.n, np.int64)
        n = _flow.fill_lists(robots, self.config.R_s + skin, start, cols)
        if n > len(cols):
            cols = np.empty(n, np.int64)
            _flow.fill_lists(robots, self.config.R_s + skin, start, cols)
        self._verlet = (robots.copy(), start, cols[:n])
        self.lists_built += 1
        return start, cols[:n]

    def _typed(self, x: NDArray) -> NDArray:
        """(N, 4) → (2 types, N, 2 columns): type 0 = (x_h, y_h), type 1 = (v_xh, v_yh)."""
        return x.reshape(self.n, 2, 2).transpose(1, 0, 2)

    def _untyped(self, x: NDArray) -> NDArray:
        return x.transpose(1, 0, 2).reshape(self.n, 4)

    def _linear_blocks(self, lap: NDArray, k: NDArray):
        """Per type: M = (k0 − a)I + α(L + βI + K) of (17)+(19), α K, γ, γω (broadcast shapes)."""
        cfg = self.config
        al, ga, gw = self.alpha[::2, None, None], self.gamma[::2, None, None], (self.gamma * self.omega)[::2, None, None]
        kt = k[:, ::2].T                                                   # (2, N)
        M = al * lap
        M[:, self._diag, self._diag] += (cfg.k0 - cfg.a) + al[:, :, 0] * (cfg.beta + kt)
        return M, al[:, :, 0] * kt, ga, gw

    def _flow(self, method, lap, k, g, q0, lam, xi, p, h, cache):
        """(ξ, p) after h seconds of the linear part of (17)–(20) by the chosen integrator."""
        if method == "exact":
            return self._flow_exact(lap, k, g, q0, lam, xi, p, h)
        return self._flow_radau(lap, k, g, q0, lam, xi, p, h, cache)

    def _flow_exact(self, lap, k, g, q0, lam, xi, p, dt):
        """Exact flow of the linear (ξ, p) system of (17)–(20) over dt with c̄ held and Δ̂ on its
        exponential path: per type one matrix exponential of the augmented matrix
        [[A, E_x, E_y], [0, J_x, 0], [0, 0, J_y]], A = [[−M, I], [−γL, −γωI]], J_c = diag(−λ_c, 0)
        (the path Δ̂ − T and a constant state), E_c = [[−αK, g_c/σ_c], [0, 0]]; σ_c scales the
        constant input so the exponential's norm, hence its squarings, is set by A."""
        n = self.n
        M, aK, ga, gw = self._linear_blocks(lap, k)
        g, q0, lam = self._typed(g), self._typed(q0), self._typed(lam)
        sig = np.maximum(1.0, np.abs(g).max(axis=1) * dt)                    # (2 types, 2 columns)
        size = 4 * n + 2
        big, aug0 = np.zeros((2, size * size)), np.zeros((2, (2 * n + 2) * 2))
        big[:, self._idx_big] = np.concatenate(
            [np.ones((2, n)), np.repeat(-gw[:, :, 0], n, axis=1), -aK, -aK, -lam[:, :, 0], -lam[:, :, 1],
             g[:, :, 0] / sig[:, 0, None], g[:, :, 1] / sig[:, 1, None]], axis=1)
        aug0[:, self._idx_aug] = np.concatenate([q0[:, :, 0], q0[:, :, 1], sig], axis=1)
        big, aug0 = big.reshape(2, size, size), aug0.reshape(2, 2 * n + 2, 2)
        big[:, :n, :n] = -M
        big[:, n:2 * n, :n] = -ga * lap
        E = _expm(big * dt)
        z0 = np.concatenate([self._typed(xi), self._typed(p)], axis=1)
        z1 = E[:, :2 * n, :2 * n] @ z0 + E[:, :2 * n, 2 * n:] @ aug0
        return self._untyped(z1[:, :n]), self._untyped(z1[:, n:])

    def _flow_radau(self, lap, k, g, q0, lam, xi, p, dt, cache):
        """The same augmented linear flow as `_flow_exact`, advanced by substeps
        y ← R(hÃ) y (RADAU_SUBSTEPS per update in all), R the (2,3) Padé approximant of e^z
        (Radau IIA: L-stable, order 5), in partial fractions R(hÃ) = Σ_j (c_j/h)(Ã − s_j I)⁻¹,
        s_j = z_j/h.  Each resolvent is solved by eliminating p, the path and the constant:
        [M + sI + γ/(γω + s) L] ξ = …, a symmetric N × N system whose inverse is formed once
        per update, type and pole (one real, one complex; ``cache`` keeps them across calls)."""
        n = self.n
        m = max(1, round(RADAU_SUBSTEPS * dt / cache["dt"]))
        h = dt / m
        M, aK, ga, gw = self._linear_blocks(lap, k)
        aK = aK[:, :, None]
        g, q, lam = self._typed(g), self._typed(q0), self._typed(lam)
        s = np.array([RADAU_Z1, RADAU_Z2])[:, None, None, None] / h        # (pole, type, ·, ·)
        a = 1.0 / (gw + s)
        if h not in cache:
            # pole 0 is real: factor it in real arithmetic (a quarter of the complex work)
            diag = np.arange(n)
            S1 = M + (ga * a[0].real) * lap
            S1[:, diag, diag] += s[0, 0, 0, 0].real
            S2 = M + (ga * a[1]) * lap
            S2[:, diag, diag] += s[1, 0, 0, 0]
            cache[h] = (np.stack([_inverse(S1[t]) for t in range(2)]), np.stack([_inverse(S2[t]) for t in range(2)]))
        lus = cache[h]
        d = 1.0 / (lam + s)
        gs = g / s
        c = np.array([RADAU_C1, 2.0 * RADAU_C2])[:, None, None, None] / h
        xi, p = self._typed(xi), self._typed(p)
        for _ in range(m):
            # (Ã − s_j I)⁻¹ (ξ, p, q, 1) for both poles and types: q, the constant and p eliminated.
            xq = -q * d
            rhs = -xi - p * a - aK * xq - gs
            x_xi = np.array([lus[0] @ rhs[0].real, lus[1] @ rhs[1]])
            x_p = -(p + ga * (lap @ x_xi)) * a
            xi, p, q = ((c * x).sum(axis=0).real for x in (x_xi, x_p, xq))
        return self._untyped(xi), self._untyped(p)

    def _update_euler(self, A, deg, k, cbar, xi_hat, informed, dt) -> None:
        """Explicit Euler substeps h ≤ 0.5/s of the whole of (17)–(23), Δ̂ clipped to ±Δ̂_max."""
        cfg = self.config
        n_sub = max(1, math.ceil(dt * self._stiffness(float(deg.max(initial=0.0))) / 0.5))
        h = dt / n_sub
        xi, p, dh = self.xi, self.p, self.delta_hat
        for _ in range(n_sub):
            lap = deg * xi - A @ xi                                                      # Σ_j a_ij(ξ_i − ξ_j)
            eta = (-cfg.k0 * xi - self.alpha * (lap + cfg.beta * xi) + p
                   - self.alpha * k * (xi - cbar) - self.alpha * k * dh)                # (19) with v_i of (21)
            p_dot = -self.gamma * (lap + self.omega * p)                                 # (20), w_i = 0 (22)
            tau = np.where(informed, k * (cbar - xi_hat - dh), -dh)
            dh_dot = self.Gamma * projection(dh, tau, self.dmax)                          # (23)
            xi = xi + h * (cfg.a * xi + eta)                                             # (17)
            p = p + h * p_dot
            dh = np.clip(dh + h * dh_dot, -self.dmax, self.dmax)
        self.xi, self.p, self.delta_hat, self.substeps = xi, p, dh, n_sub


class LowPassEstimator:
    """Baseline: each robot low-passes its own samples (no network).  Between samples the
    position estimate moves with the velocity estimate (when configured); a robot without a
    sample keeps its prediction."""

    def __init__(self, n_robots: int, config: Optional[LowPassConfig] = None):
        if int(n_robots) < 1:
            raise ConfigError("n_robots", n_robots, "must be ≥ 1")
        self.n = int(n_robots)
        self.config = config or LowPassConfig()
        self.position = np.full((self.n, 2), np.nan)
        self.velocity = np.full((self.n, 2), np.nan)

    def reset(self, pos_meas: ArrayLike, vel_meas: ArrayLike, robot_positions: ArrayLike) -> None:
        pos, vel, _ = _check_inputs(self.n, pos_meas, vel_meas, robot_positions)
        self.position, self.velocity = _initial(pos, "pos_meas"), _initial(vel, "vel_meas")

    def update(self, pos_meas: ArrayLike, vel_meas: ArrayLike, robot_positions: ArrayLike, dt: float) -> None:
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt = {dt!r}: must be a finite number > 0")
        pos, vel, _ = _check_inputs(self.n, pos_meas, vel_meas, robot_positions)
        if self.config.predict_with_velocity:
            self.position = self.position + self.velocity * dt
        for est, z, tau in ((self.position, pos, self.config.tau_p), (self.velocity, vel, self.config.tau_v)):
            ok = np.all(np.isfinite(z), axis=1)
            est[ok] += (1.0 - math.exp(-dt / tau)) * (z[ok] - est[ok])
