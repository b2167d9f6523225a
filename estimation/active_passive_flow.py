r"""Compiled update of the active–passive estimator (17)–(23): one Numba call per update.

It computes what `estimation.active_passive` documents, equation by equation, with no
NumPy temporaries: the sensing graph, the activations k_ih and the neighbours' sample ξ̂,
Δ̂ of (23) in closed form (the same formulas as the NumPy `_delta_hat_path`), then the
linear (ξ, p) part of (17)–(22) per component type (x/y share gains, v_x/v_y share gains)
over the augmented state [ξ, p, q, 1], q = Δ̂ − T on its exponential path, by one of:

* "exact" (small teams): the exact zero-order-hold flow, e^{hT} by Padé 13 with scaling
  and squaring (Higham 2005; the NumPy `_expm`), on the block-triangular structure
  T = [[A, C], [0, D]] with A = [[−M, I], [−γL, −γωI]] (2N × 2N), C the inputs' columns
  (nonzero in the ξ rows only) and D = diag(−λ, 0, …) diagonal: every product of two such
  matrices is (A₁A₂, A₁C₂ + C₁D₂, D₁D₂), a fifth of the dense work.  Where both columns
  of a type have the same path rates (always, unless (23)'s projection band splits the
  step) they share the path channels, as they share A.
* "chebyshev" (larger teams): the same flow e^{hT}y by its Chebyshev expansion on the
  spectrum's interval, e^{hT} = e^{−c}[I₀(c) + 2 Σ_k I_k(c) T_k(X)], X = (hT + cI)/c,
  c = ρh/2, by the three-term recurrence (one sparse sweep over the neighbour lists per
  term) and truncated where the tail 2 Σ_{k>m} e^{−c}I_k(c) falls below CHEB_TOL.
  Spectrum: block-triangular, so spec(T) = spec(A) ∪ {−λ_i} ∪ {0}.  An eigenvalue μ of A
  with eigenvector (ξ, p) satisfies (μ + m)(μ + γω) + γl = 0 with m = ξ*Mξ/ξ*ξ ≥ αl ≥ 0 and
  l = ξ*Lξ/ξ*ξ ≥ 0, so real μ lie in [−(λ_max(M) + γω), 0] and complex μ have real parts
  in half that range and |Im μ| ≤ (γ/α)·sqrt(1 + αω) (≈ 1 s⁻¹ at Section V's gains: a
  sliver around the interval, which the coefficients' decay absorbs).  ρ is Gershgorin's
  bound on λ_max(M) plus γω (and the largest path rate), an upper bound on the interval.
  The error against the exact flow is checked by test against solve_ivp.

The sensing graph is built here by a copy of `safety.neighbours`' cell grid (≤ R_s instead
of < R_s): DESIGN.md keeps estimation free of imports from the rest of the project; a test
requires both to give the same lists.  Large teams pass candidate lists (within R_s + skin,
reused by `ActivePassiveEstimator` while no robot moved more than skin/2) that `update`
filters by the current distance: the same graph, without the grid each update.
The kernels called from Python fill arrays the caller allocated and return numbers only:
Numba boxes a returned array through a Python call, where a pending Ctrl-C would surface
as a SystemError instead of KeyboardInterrupt.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SMALL_TEAM = 64      # all pairs up to here, a cell grid above (as safety.neighbours)
CHEB_TOL = 1e-8      # truncation of the Chebyshev series, relative to the state's size
CHEB_C_MAX = 40.0    # larger c = ρh/2 is split into substeps (≈ 50 terms each at most)
EXACT, CHEBYSHEV = 0, 1

PADE13 = np.array([64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
                   129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
                   40840800.0, 960960.0, 16380.0, 182.0, 1.0])
THETA13 = 5.371920351148152


# -- the sensing graph: a_ij = 1 iff ‖x_i − x_j‖ ≤ R_s, i ≠ j, finite rows only ---------------

@njit(cache=True)
def _finite(x, i):
    return np.isfinite(x[i, 0]) and np.isfinite(x[i, 1])


@njit(cache=True)
def _graph_all_pairs(x, R_s):
    N = x.shape[0]
    r2 = R_s * R_s
    start = np.zeros(N + 1, np.int64)
    cols = np.empty(N * max(N - 1, 0), np.int64)
    n = 0
    for i in range(N):
        if _finite(x, i):
            for j in range(N):
                if j != i and _finite(x, j) and (x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2 <= r2:
                    cols[n] = j
                    n += 1
        start[i + 1] = n
    return start, cols[:n]


@njit(cache=True)
def _cells(x, cell):
    """Counting sort of the finite rows into square cells of side ≥ cell (enlarged while there
    are more than 4N + 64): (nx, ny, first index per cell, robots in cell order)."""
    N = x.shape[0]
    ox, oy, mx, my = np.inf, np.inf, -np.inf, -np.inf
    for i in range(N):
        if _finite(x, i):
            ox, oy, mx, my = min(ox, x[i, 0]), min(oy, x[i, 1]), max(mx, x[i, 0]), max(my, x[i, 1])
    if ox > mx:
        ox = oy = mx = my = 0.0
    nx, ny = int((mx - ox) / cell) + 1, int((my - oy) / cell) + 1
    while nx * ny > 4 * N + 64:
        cell *= 2.0
        nx, ny = int((mx - ox) / cell) + 1, int((my - oy) / cell) + 1
    cell_of = np.full(N, -1, np.int64)
    first = np.zeros(nx * ny + 1, np.int64)
    for i in range(N):
        if _finite(x, i):
            cell_of[i] = min(int((x[i, 0] - ox) / cell), nx - 1) + nx * min(int((x[i, 1] - oy) / cell), ny - 1)
            first[cell_of[i] + 1] += 1
    for c in range(nx * ny):
        first[c + 1] += first[c]
    fill = first[:-1].copy()
    items = np.empty(first[nx * ny], np.int64)
    for i in range(N):
        if cell_of[i] >= 0:
            items[fill[cell_of[i]]] = i
            fill[cell_of[i]] += 1
    return nx, ny, first, items


@njit(cache=True)
def _stencil_pairs(xs, items, nx, ny, first, r2, I, J):
    """Each pair within r once, from the lower cell over the half stencil (own, east,
    north-west, north, north-east); stores up to len(I), returns the count."""
    cap, n = len(I), 0
    for cy in range(ny):
        for cx in range(nx):
            c = cx + nx * cy
            for st in range(5):
                gx = cx + (0 if st == 0 or st == 3 else (-1 if st == 2 else 1))
                gy = cy + (0 if st < 2 else 1)
                if gx < 0 or gx >= nx or gy >= ny:
                    continue
                g = gx + nx * gy
                for a in range(first[c], first[c + 1]):
                    for b in range(a + 1 if g == c else first[g], first[g + 1]):
                        if (xs[a, 0] - xs[b, 0]) ** 2 + (xs[a, 1] - xs[b, 1]) ** 2 <= r2:
                            if n < cap:
                                I[n], J[n] = items[a], items[b]
                            n += 1
    return n


@njit(cache=True)
def _rows(N, I, J, n):
    """Compressed rows, both directions, each row sorted (insertion: rows are short)."""
    start = np.zeros(N + 1, np.int64)
    for e in range(n):
        start[I[e] + 1] += 1
        start[J[e] + 1] += 1
    for i in range(N):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    cols = np.empty(2 * n, np.int64)
    for e in range(n):
        cols[fill[I[e]]] = J[e]
        fill[I[e]] += 1
        cols[fill[J[e]]] = I[e]
        fill[J[e]] += 1
    for i in range(N):
        for a in range(start[i] + 1, start[i + 1]):
            v, b = cols[a], a - 1
            while b >= start[i] and cols[b] > v:
                cols[b + 1] = cols[b]
                b -= 1
            cols[b + 1] = v
    return start, cols


@njit(cache=True)
def _graph_grid(x, R_s):
    """Cell grid of side ≥ R_s over the coordinates in cell order: linear in N at constant density."""
    N = x.shape[0]
    nx, ny, first, items = _cells(x, R_s * (1.0 + 1e-9))  # a pair at R_s never two cells apart
    xs = np.empty((len(items), 2))
    for e in range(len(items)):
        xs[e, 0], xs[e, 1] = x[items[e], 0], x[items[e], 1]
    cap = 8 * N + 16
    while True:
        I, J = np.empty(cap, np.int64), np.empty(cap, np.int64)
        n = _stencil_pairs(xs, items, nx, ny, first, R_s * R_s, I, J)
        if n <= cap:
            return _rows(N, I, J, n)
        cap = n


@njit(cache=True)
def sensing_lists(x, R_s):
    """The sensing graph of Section II (≤ R_s) as compressed rows (start, cols)."""
    return _graph_all_pairs(x, R_s) if x.shape[0] <= SMALL_TEAM else _graph_grid(x, R_s)


@njit(cache=True)
def fill_lists(x, r, start, cols):
    """`sensing_lists(x, r)` into the caller's start (N + 1) and cols; returns the number of
    entries (cols is not written when it has less room: the caller retries)."""
    st, co = sensing_lists(x, r)
    if len(co) <= len(cols):
        start[:] = st
        cols[:len(co)] = co
    return len(co)


@njit(cache=True)
def max_displacement2(x, anchor):
    """max_i ‖x_i − anchor_i‖² (inf when a row is not finite: the lists are then rebuilt)."""
    m = 0.0
    for i in range(x.shape[0]):
        d = (x[i, 0] - anchor[i, 0]) ** 2 + (x[i, 1] - anchor[i, 1]) ** 2
        m = max(m, d) if np.isfinite(d) else np.inf
    return m


@njit(cache=True)
def _within(x, R_s, cand_start, cand_cols):
    """The sensing graph (≤ R_s) from candidate lists holding every such pair (Verlet lists):
    the candidates filtered by the current distance, order kept."""
    N = x.shape[0]
    r2 = R_s * R_s
    start = np.zeros(N + 1, np.int64)
    cols = np.empty(len(cand_cols), np.int64)
    n = 0
    for i in range(N):
        for e in range(cand_start[i], cand_start[i + 1]):
            j = cand_cols[e]
            if (x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2 <= r2:
                cols[n] = j
                n += 1
        start[i + 1] = n
    return start, cols[:n]


# -- samples: activations, the neighbours' sample ξ̂, who is informed --------------------

@njit(cache=True)
def _samples(pos, vel, robots, R_s, R_k, start, cols):
    """k (N, 4), c̄ (N, 4) (0 where no sample), ξ̂ (N, 4) and informed (N, 4) of (19), (23)."""
    N = pos.shape[0]
    k = np.zeros((N, 4))
    cbar = np.zeros((N, 4))
    for i in range(N):
        d = math.sqrt((pos[i, 0] - robots[i, 0]) ** 2 + (pos[i, 1] - robots[i, 1]) ** 2)
        if np.isfinite(d):  # k_ih: the C¹ bump of the measured distance (no sample: passive)
            s = min(max((d - R_k) / (R_s - R_k), 0.0), 1.0)
            kp = 1.0 - 3.0 * s ** 2 + 2.0 * s ** 3
        else:
            kp = 0.0
        kv = kp if (np.isfinite(vel[i, 0]) and np.isfinite(vel[i, 1])) else 0.0
        k[i, 0], k[i, 1], k[i, 2], k[i, 3] = kp, kp, kv, kv
        for c in range(2):
            cbar[i, c] = pos[i, c] if np.isfinite(pos[i, c]) else 0.0
            cbar[i, 2 + c] = vel[i, c] if np.isfinite(vel[i, c]) else 0.0
    xi_hat = np.zeros((N, 4))
    informed = np.zeros((N, 4), np.bool_)
    for i in range(N):  # one pass over the neighbours; x and y (v_x and v_y) share k
        wp = wv = s0 = s1 = s2 = s3 = 0.0
        for e in range(start[i], start[i + 1]):
            j = cols[e]
            wp += k[j, 0]
            wv += k[j, 2]
            s0 += k[j, 0] * cbar[j, 0]
            s1 += k[j, 1] * cbar[j, 1]
            s2 += k[j, 2] * cbar[j, 2]
            s3 += k[j, 3] * cbar[j, 3]
        for c, w, s in ((0, wp, s0), (1, wp, s1), (2, wv, s2), (3, wv, s3)):
            xi_hat[i, c] = s / w if w > 0.0 else 0.0
            informed[i, c] = k[i, c] > 0.0 and w > 0.0
    return k, cbar, xi_hat, informed


# -- (23) in closed form ------------------------------------------------------------------

@njit(cache=True)
def _phi(y):
    """(e^y − 1)/y for y ≤ 0, continuous at 0."""
    return 1.0 + 0.5 * y if abs(y) < 1e-12 else math.expm1(y) / y


@njit(cache=True)
def _band_solution(u0, bb, rate, M, t, eps):
    """`active_passive._band_solution` for one element (the Bernoulli solution in the band)."""
    M_in = M / math.sqrt(1.0 + eps)
    t_in = 0.0 if u0 >= M_in else math.log((bb - u0) / (bb - M_in)) / rate
    tau = max(t - t_in, 0.0)
    us = max(u0, M_in)
    w0, d = M - us, bb - M
    u_ref = us
    w = w0
    for _ in range(2):
        c = rate * (1.0 + eps) * (M + u_ref) / (eps * M * M)
        x = c * d * tau
        w = w0 * math.exp(-max(x, 0.0)) / (math.exp(min(x, 0.0)) + w0 * c * tau * _phi(-abs(x)))
        u_ref = 0.5 * (us + (M - w))
    return M - w


@njit(cache=True)
def delta_hat_path(dh0, b, k, informed, Gamma, dmax, dt, eps):
    """(23) over one step with held samples (see `active_passive._delta_hat_path`): the path
    Δ̂(t) = T + (Δ̂(0) − T) e^{−λt} per element, Δ̂(dt), and whether the band was entered."""
    N = dh0.shape[0]
    T, lam, dh1 = np.empty((N, 4)), np.empty((N, 4)), np.empty((N, 4))
    forget = np.empty(4)  # e^{−Γ dt}: the same for every uninformed element of a column
    for c in range(4):
        forget[c] = math.exp(-Gamma[c] * dt)
    any_band = False
    for i in range(N):
        for c in range(4):
            rate = Gamma[c] * k[i, c] if informed[i, c] else Gamma[c]
            Tc = b[i, c] if informed[i, c] else 0.0
            d1 = Tc + (dh0[i, c] - Tc) * (math.exp(-rate * dt) if informed[i, c] else forget[c])
            sgn = 1.0 if b[i, c] > 0.0 else (-1.0 if b[i, c] < 0.0 else 0.0)
            u0, bb, u1 = sgn * dh0[i, c], abs(b[i, c]), sgn * d1
            M = dmax[c]
            M_in = M / math.sqrt(1.0 + eps)
            lam_c = rate
            if informed[i, c] and bb > M_in and u1 > M_in and u0 < bb:
                any_band = True
                ub = _band_solution(u0, bb, rate, M, dt, eps)
                Tb = min(bb, M)
                gap = Tb - u0
                ratio = min(max((Tb - ub) / max(gap, 1e-300), 1e-300), 1.0) if gap > 1e-12 * M else 1.0
                d1, Tc, lam_c = sgn * ub, sgn * Tb, -math.log(ratio) / dt
            T[i, c], lam[i, c], dh1[i, c] = Tc, lam_c, min(max(d1, -M), M)
    return T, lam, dh1, any_band


# -- the exact flow: block-triangular Padé 13 ------------------------------------------------

@njit(cache=True)
def _bmul(X, dx, Y, dy, out, dout, m):
    """Block-triangular product: with X = [A₁ | C₁], Y = [A₂ | C₂] (m × (m + q)) and diagonals
    dx, dy, out = [A₁A₂ | A₁C₂ + C₁D₂], dout = dx·dy."""
    q = X.shape[1] - m
    for i in range(m):
        for j in range(m):
            out[i, j] = 0.0
        for j in range(q):
            out[i, m + j] = X[i, m + j] * dy[j]
        for k in range(m):
            a = X[i, k]
            if a != 0.0:  # A is sparse (graph, identities); skipping exact zeros changes nothing
                for j in range(m + q):
                    out[i, j] += a * Y[k, j]
    for j in range(q):
        dout[j] = dx[j] * dy[j]


@njit(cache=True)
def _bcomb(out, dout, X, dx, Y, dy, Z, dz, cx, cy, cz, ci, m):
    """out = cx·X + cy·Y + cz·Z + ci·I on block triples (out may be X)."""
    for i in range(m):
        for j in range(X.shape[1]):
            out[i, j] = cx * X[i, j] + cy * Y[i, j] + cz * Z[i, j]
        out[i, i] += ci
    for j in range(dx.shape[0]):
        dout[j] = cx * dx[j] + cy * dy[j] + cz * dz[j] + ci


@njit(cache=True)
def _lu_solve(P, R):
    """P⁻¹R by Gaussian elimination with partial pivoting (P small and square); P, R overwritten."""
    m = P.shape[0]
    for col in range(m):
        piv = col
        for r in range(col + 1, m):
            if abs(P[r, col]) > abs(P[piv, col]):
                piv = r
        if P[piv, col] == 0.0:
            raise np.linalg.LinAlgError("singular Padé denominator in the active-passive flow")
        if piv != col:
            for j in range(m):
                P[col, j], P[piv, j] = P[piv, j], P[col, j]
            for j in range(R.shape[1]):
                R[col, j], R[piv, j] = R[piv, j], R[col, j]
        for r in range(col + 1, m):
            f = P[r, col] / P[col, col]
            if f != 0.0:
                for j in range(col, m):
                    P[r, j] -= f * P[col, j]
                for j in range(R.shape[1]):
                    R[r, j] -= f * R[col, j]
    for col in range(m - 1, -1, -1):
        for j in range(R.shape[1]):
            s = R[col, j]
            for c in range(col + 1, m):
                s -= P[col, c] * R[c, j]
            R[col, j] = s / P[col, col]
    return R


@njit(cache=True)
def block_expm(T, d, m):
    """e^T for T = [[A, C], [0, diag(d)]] given as T = [A | C] (m × (m + q)) and d (q): returns
    [E_A | E_C] and e^d; Padé 13 with scaling and squaring (the algorithm of the NumPy `_expm`,
    on the blocks: every product costs m²(m + q) instead of (m + q)³)."""
    q = T.shape[1] - m
    norm = 0.0  # the 1-norm of T: largest column sum
    for j in range(m + q):
        col = 0.0
        for i in range(m):
            col += abs(T[i, j])
        norm = max(norm, col + (abs(d[j - m]) if j >= m else 0.0))
    s = max(0, int(math.ceil(math.log2(norm / THETA13)))) if norm > 0.0 else 0
    f = 1.0 / 2.0 ** s
    a, da = T * f, d * f
    b = PADE13
    a2, a4, a6, w, u, z = (np.empty_like(T), np.empty_like(T), np.empty_like(T), np.empty_like(T),
                           np.empty_like(T), np.empty_like(T))
    d2, d4, d6, dw, du, dz = (np.empty_like(d), np.empty_like(d), np.empty_like(d), np.empty_like(d),
                              np.empty_like(d), np.empty_like(d))
    _bmul(a, da, a, da, a2, d2, m)
    _bmul(a2, d2, a2, d2, a4, d4, m)
    _bmul(a4, d4, a2, d2, a6, d6, m)
    _bcomb(z, dz, a6, d6, a4, d4, a2, d2, b[13], b[11], b[9], 0.0, m)
    _bmul(a6, d6, z, dz, w, dw, m)
    _bcomb(w, dw, w, dw, a6, d6, a4, d4, 1.0, b[7], b[5], b[1], m)
    _bcomb(w, dw, w, dw, a2, d2, a2, d2, 1.0, b[3], 0.0, 0.0, m)
    _bmul(a, da, w, dw, u, du, m)                               # u = a (a6 (…) + …)
    _bcomb(z, dz, a6, d6, a4, d4, a2, d2, b[12], b[10], b[8], 0.0, m)
    _bmul(a6, d6, z, dz, w, dw, m)
    _bcomb(w, dw, w, dw, a6, d6, a4, d4, 1.0, b[6], b[4], b[0], m)
    _bcomb(w, dw, w, dw, a2, d2, a2, d2, 1.0, b[2], 0.0, 0.0, m)  # v
    # r = (v − u)⁻¹(v + u) on the blocks: r_D = (v+u)_D/(v−u)_D, r_A = P_A⁻¹Q_A,
    # r_C = P_A⁻¹(Q_C − P_C r_D)
    P = np.empty((m, m))
    R = np.empty((m, m + q))
    rd = np.empty(q)
    for j in range(q):
        rd[j] = (dw[j] + du[j]) / (dw[j] - du[j])
    for i in range(m):
        for j in range(m):
            P[i, j] = w[i, j] - u[i, j]
            R[i, j] = w[i, j] + u[i, j]
        for j in range(q):
            R[i, m + j] = (w[i, m + j] + u[i, m + j]) - (w[i, m + j] - u[i, m + j]) * rd[j]
    r = _lu_solve(P, R)
    for _ in range(s):
        _bmul(r, rd, r, rd, a2, d2, m)
        r, rd, a2, d2 = a2, d2, r, rd
    return r, rd


@njit(cache=True)
def _flow_exact_type(start, cols, k, al, ga, gw, c0, beta, g, q0, lam, xi, p, h, t0, xi_out, p_out):
    """Exact flow over h of the type in columns t0, t0 + 1 of the (N, 4) arrays: per column c,
    ξ̇ = −Mξ + p − αK q_c + g_c, ṗ = −γLξ − γωp, q̇_c = −λ_c q_c; into xi_out, p_out."""
    n = xi.shape[0]
    shared = True
    for i in range(n):
        shared = shared and lam[i, t0] == lam[i, t0 + 1]
    q = n + 2 if shared else 2 * n + 2          # path channels (shared or per column), 2 constants
    d = np.zeros(q)
    W = np.zeros((q, 2))                         # the channels' initial values, per column
    sig = np.ones(2)
    for c in range(2):
        for i in range(n):
            sig[c] = max(sig[c], abs(g[i, t0 + c]) * h)  # scales the constant input (as the NumPy flow)
    const = (n, n + 1) if shared else (n, 2 * n + 1)
    m = 2 * n
    T = np.zeros((m, m + q))                     # [A | C] of the block-triangular generator, times h
    for i in range(n):
        deg = start[i + 1] - start[i]
        T[i, i] = -(al * deg + (c0 + al * (beta + k[i, t0]))) * h   # −M
        T[i, n + i] = h                                             # ξ ← p
        T[n + i, i] = -ga * deg * h                                 # −γL
        T[n + i, n + i] = -gw * h                                   # −γω
        for e in range(start[i], start[i + 1]):
            T[i, cols[e]] = al * h
            T[n + i, cols[e]] = ga * h
        for c in range(2):
            ch = i if (shared or c == 0) else n + 1 + i
            T[i, m + ch] = -al * k[i, t0] * h                       # −αK q
            d[ch] = -lam[i, t0 + c] * h
            W[ch, c] = q0[i, t0 + c]
            T[i, m + const[c]] = g[i, t0 + c] / sig[c] * h
    for c in range(2):
        W[const[c], c] = sig[c]
    E, _ = block_expm(T, d, m)
    for i in range(m):               # z(h) = E_A z(0) + E_C W
        for c in range(2):
            acc = 0.0
            for j in range(n):
                acc += E[i, j] * xi[j, t0 + c] + E[i, n + j] * p[j, t0 + c]
            for j in range(q):
                acc += E[i, m + j] * W[j, c]
            if i < n:
                xi_out[i, t0 + c] = acc
            else:
                p_out[i - n, t0 + c] = acc


# -- the Chebyshev flow ---------------------------------------------------------------------

@njit(cache=True)
def bessel_coefficients(c, tol):
    """a_k = e^{−c} I_k(c) (modified Bessel functions) for k = 0..m, m the first index with
    2 Σ_{k>m} a_k ≤ tol; Miller's backward recurrence I_{k−1} = I_{k+1} + (2k/c) I_k,
    normalised by e^c = I₀ + 2 Σ_{k≥1} I_k."""
    top = int(2.0 * c + 12.0 * math.sqrt(c + 1.0) + 40.0)
    v = np.zeros(top + 2)
    v[top] = 1e-30
    for k in range(top, 0, -1):
        v[k - 1] = v[k + 1] + (2.0 * k / c) * v[k]
        if v[k - 1] > 1e250:  # rescale: only the ratios matter
            v[k - 1:] *= 1e-250
    total = v[0] + 2.0 * v[1:].sum()
    a = v / total
    tail = 0.0
    m = top
    for k in range(top, 0, -1):
        tail += 2.0 * a[k]
        if tail > tol:
            m = k
            break
    return a[:m + 1].copy()


@njit(cache=True)
def _cheb_sweep(start, cols, M, slot, AK, G, LAM, alpha, gamma_, gw, scale, wk, first, live, prev, cur, acc,
                qprev, qcur, qacc):
    """One term of the Chebyshev recurrence for all four columns, in one pass over the robots.

    State rows (N, 8): ξ (columns 0–3) and p (4–7) of the four components; cur = V_k, prev =
    V_{k−1}, overwritten with V_{k+1} = 2XV_k − V_{k−1} (XV_k for the first term), which is
    added times wk to acc.  M (N, 4): the diagonal of M.  The path q and the held input (v_i
    of (21)) reach ξ only where k > 0: those robots have a row slot[i] ≥ 0 in the compact
    (A, 4) arrays AK = α k, G = g, LAM = λ and q's qprev, qcur, qacc (slot −1: a passive
    robot, whose factor α k is 0).  X = scale·T + I; the constant state is 1 in every V_k (X
    maps it to itself).  Columns whose type has no more terms (live false) are left alone.
    Compact rows keep what a sweep streams in the cache (64 B of state per robot and array;
    rows of 16 with the path columns of every robot were 2 MB per sweep at N = 4096)."""
    n = cur.shape[0]
    for i in range(n):
        s0 = s1 = s2 = s3 = 0.0  # Σ_j a_ij ξ_j per component (scalars: no allocation per robot)
        for e in range(start[i], start[i + 1]):
            j = cols[e]
            s0 += cur[j, 0]
            s1 += cur[j, 1]
            s2 += cur[j, 2]
            s3 += cur[j, 3]
        deg = float(start[i + 1] - start[i])
        a = slot[i]
        for c in range(4):
            if not live[c]:
                continue
            sc = s0 if c == 0 else (s1 if c == 1 else (s2 if c == 2 else s3))
            x, pp = cur[i, c], cur[i, 4 + c]
            tx = -M[i, c] * x + alpha[c] * sc + pp                         # (17)+(19)
            tp = -gamma_[c] * (deg * x - sc) - gw[c] * pp                 # (20), w_i = 0 (22)
            nx = scale[c] * tx + x
            npp = scale[c] * tp + pp
            if not first:
                nx, npp = 2.0 * nx - prev[i, c], 2.0 * npp - prev[i, 4 + c]
            if a >= 0 and AK[a, c] != 0.0:  # k > 0: the path q and the held sample enter
                qq = qcur[a, c]
                nx += scale[c] * (G[a, c] - AK[a, c] * qq) * (1.0 if first else 2.0)
                nq = qq - scale[c] * LAM[a, c] * qq
                if not first:
                    nq = 2.0 * nq - qprev[a, c]
                qprev[a, c] = nq
                qacc[a, c] += wk[c] * nq
            prev[i, c], prev[i, 4 + c] = nx, npp
            acc[i, c] += wk[c] * nx
            acc[i, 4 + c] += wk[c] * npp


@njit(cache=True)
def _rows8(flat, at, n):
    return flat[at:at + 8 * n].reshape((n, 8))


@njit(cache=True)
def _rows4(flat, at, n):
    return flat[at:at + 4 * n].reshape((n, 4))


@njit(cache=True)
def _flow_cheb(start, cols, k, alpha, gamma_, omega, c0, beta, g, q0, lam, xi, p, h, tol, xi_out, p_out, work):
    """The flow of `_flow_exact_type` for both types by the Chebyshev expansion (module
    docstring), into xi_out, p_out; returns the number of sweeps over the robots.  work
    (5, N, 16), C-contiguous: the caller's workspace, carved here into compact arrays (kept
    between updates: fresh large arrays every update cost page faults, ~0.5 ms at N = 4096)."""
    n = xi.shape[0]
    gw = gamma_ * omega
    flat = work.reshape(-1)
    M = flat[0:4 * n].reshape((n, 4))
    y, cur = _rows8(flat, 4 * n, n), _rows8(flat, 12 * n, n)
    prev, acc = _rows8(flat, 20 * n, n), _rows8(flat, 28 * n, n)
    slot = np.empty(n, np.int64)
    rho = np.zeros(4)
    na = 0
    for i in range(n):
        deg = start[i + 1] - start[i]
        slot[i] = -1
        for c in range(4):
            M[i, c] = alpha[c] * deg + (c0 + alpha[c] * (beta + k[i, c]))      # M_ii
            rho[c] = max(rho[c], M[i, c] + alpha[c] * deg)   # Gershgorin: λ_max(M) ≤ max_i M_ii + Σ_j |M_ij|
            rho[c] = max(rho[c], lam[i, c] - gw[c])            # the path channels' rates
            if alpha[c] * k[i, c] != 0.0 and slot[i] < 0:
                slot[i] = na
                na += 1
    AK, G = _rows4(flat, 36 * n, na), _rows4(flat, 40 * n, na)
    LAM, qy = _rows4(flat, 44 * n, na), _rows4(flat, 48 * n, na)
    qcur, qprev, qacc = _rows4(flat, 52 * n, na), _rows4(flat, 56 * n, na), _rows4(flat, 60 * n, na)
    for i in range(n):
        a = slot[i]
        if a >= 0:
            for c in range(4):
                AK[a, c], G[a, c], LAM[a, c], qy[a, c] = alpha[c] * k[i, c], g[i, c], lam[i, c], q0[i, c]
    for t0 in (0, 2):                                          # the two columns of a type share X
        r = max(rho[t0], rho[t0 + 1])
        rho[t0] = rho[t0 + 1] = max(r + gw[t0], 2e-3 / h)      # raising a bound keeps c ≥ 1e-3 (Miller)
    n_sub = max(1, int(math.ceil(rho.max() * h / 2.0 / CHEB_C_MAX)))
    hs = h / n_sub
    coef_p = bessel_coefficients(rho[0] * hs / 2.0, tol)
    coef_v = bessel_coefficients(rho[2] * hs / 2.0, tol)
    terms = max(len(coef_p), len(coef_v))
    scale = np.empty(4)
    for c in range(4):
        scale[c] = 2.0 / rho[c]                                # hs/c with c = ρ hs/2
    y[:, 0:4], y[:, 4:8] = xi, p
    wk = np.empty(4)
    live = np.empty(4, np.bool_)
    sweeps = 0
    for sub in range(n_sub):
        for c in range(4):
            a0 = coef_p[0] if c < 2 else coef_v[0]
            for i in range(n):
                acc[i, c], acc[i, 4 + c] = a0 * y[i, c], a0 * y[i, 4 + c]
            for a in range(na):
                qacc[a, c] = a0 * qy[a, c]
        cur[:] = y
        qcur[:] = qy
        for kk in range(1, terms):
            for c in range(4):
                cf = coef_p if c < 2 else coef_v
                live[c] = kk < len(cf)
                wk[c] = 2.0 * cf[kk] if live[c] else 0.0
            _cheb_sweep(start, cols, M, slot, AK, G, LAM, alpha, gamma_, gw, scale, wk, kk == 1, live, prev, cur, acc,
                        qprev, qcur, qacc)
            sweeps += 1
            cur, prev = prev, cur                              # V_{k+1} becomes V_k
            qcur, qprev = qprev, qcur
        y[:] = acc
        qy[:] = qacc
    xi_out[:] = y[:, 0:4]
    p_out[:] = y[:, 4:8]
    return sweeps


@njit(cache=True)
def _shifted(x, ox, oy):
    """x − origin, row by row (the same numbers as NumPy's broadcast subtraction)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i, 0] = x[i, 0] - ox
        out[i, 1] = x[i, 1] - oy
    return out


# -- one update ----------------------------------------------------------------------------

@njit(cache=True)
def update(xi, p, dh, pos, vel, robots, cand_start, cand_cols, par, gains, method, band_split, xi_out, p_out,
           dh_out, k_out, work):
    """(17)–(23) over dt with the samples held, into xi_out, p_out, dh_out (Δ̂) and k_out
    (they may be xi, p, dh themselves: an update in place); returns (substeps, sweeps).

    pos, vel, robots: (N, 2) with NaN (or inf) where a sample is missing; cand_start,
    cand_cols: candidate lists holding every pair within R_s (empty: the graph is built
    here); work (5, N, 16): a workspace for the Chebyshev flow (any contents); par = (dt, R_s,
    R_k, a, k0, β, projection ε, Chebyshev tolerance, origin x, origin y: pos and robots are
    taken relative to the origin first, where the leaks pull); gains (5, 4):
    α, γ, ω, Γ, Δ̂_max per column (x_h, y_h, v_xh, v_yh); method EXACT or CHEBYSHEV.  A step
    in which some Δ̂ enters the projection band is split in band_split (the path bends there)."""
    dt, R_s, R_k, a, k0, beta, eps, tol = par[0], par[1], par[2], par[3], par[4], par[5], par[6], par[7]
    pos, robots = _shifted(pos, par[8], par[9]), _shifted(robots, par[8], par[9])
    alpha, gamma, omega, Gamma, dmax = gains[0], gains[1], gains[2], gains[3], gains[4]
    if len(cand_start) == 0:
        start, cols = sensing_lists(robots, R_s)
    else:
        start, cols = _within(robots, R_s, cand_start, cand_cols)
    k, cbar, xi_hat, informed = _samples(pos, vel, robots, R_s, R_k, start, cols)
    b = cbar - xi_hat
    T, lam, dh1, band = delta_hat_path(dh, b, k, informed, Gamma, dmax, dt, eps)
    split = band_split if band else 1
    h = dt / split
    xi_out[:], p_out[:], dh_out[:], k_out[:] = xi, p, dh, k
    g = np.empty_like(k)
    q0 = np.empty_like(k)
    sweeps = 0
    for step in range(split):
        if split > 1:
            T, lam, dh1, _ = delta_hat_path(dh_out, b, k, informed, Gamma, dmax, h, eps)
        for i in range(k.shape[0]):
            for c in range(4):
                g[i, c] = alpha[c] * k[i, c] * (cbar[i, c] - T[i, c])   # the held input of (19) with (21)
                q0[i, c] = dh_out[i, c] - T[i, c]
        if method == EXACT:  # it writes rows while reading all of them: from a copy
            xi_in, p_in = xi_out.copy(), p_out.copy()
            for t0 in (0, 2):
                _flow_exact_type(start, cols, k, alpha[t0], gamma[t0], gamma[t0] * omega[t0], k0 - a, beta, g, q0,
                                 lam, xi_in, p_in, h, t0, xi_out, p_out)
        else:  # it reads its input into the workspace first
            sweeps += _flow_cheb(start, cols, k, alpha, gamma, omega, k0 - a, beta, g, q0, lam, xi_out, p_out, h, tol,
                                 xi_out, p_out, work)
        dh_out[:] = dh1
    return split, sweeps
