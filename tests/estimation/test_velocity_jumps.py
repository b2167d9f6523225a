"""The active–passive estimator's certified e_v on a path with corners: each corner is a jump of
the human's velocity (`estimation.human_error_bounds(..., velocity_jumps=, jump_spacing=)`),
not a sustained acceleration of (jump)/dt.

The references here are worked out in the test: for one robot the error system of (17)–(20)
(module docstring of estimation.bounds: ė = −M e + p + u, M = (k0 − a) + α(β + k), no p for one
robot) is a scalar, a jump J at lag L leaves J·e^{−M·L}; for four robots the real estimator is
driven along a cornered path by an adversary that biases every velocity sample against the
coming corner, and its error is read both at the samples and against the velocity the human
has between them (the estimate is held over the step while the corner has already happened)."""

import math

import numpy as np

from estimation import ActivePassiveConfig, ActivePassiveEstimator, human_error_bounds, worst_case_bound

DT = 0.05
D_SIM = np.array([[0.0, 3.0], [-3.0, 0.0], [0.0, -3.0], [3.0, 0.0]])  # Section V-A offsets (activation 0.5 at 3 m)
# A cornered path: starts from rest, walks, stops 5 s, walks elsewhere, stops for good.
# The corners sit between samples (20.02 s is not a multiple of dt).
KNOTS = np.array([0.0, 20.02, 25.02, 45.02])
VELOCITIES = np.array([[0.4, 0.3], [0.0, 0.0], [-0.5, 0.0], [0.0, 0.0]])  # on [knot_i, knot_i+1), the last forever
SPACING = 5.0
# Section V's gains with the Δ̂ bound of the paper-sim presets (Δ̂_max = Δ_v = 0.1 m/s)
PAPER = ActivePassiveConfig(delta_hat_max_v=0.1)


class Path:
    """Piecewise-constant velocity: ``velocities[i]`` on [knots[i], knots[i+1]), the last forever."""

    def __init__(self, knots, velocities):
        self.knots, self.velocities = np.asarray(knots, float), np.asarray(velocities, float)
        self.jumps = np.diff(np.vstack([[0.0, 0.0], self.velocities]), axis=0)  # from rest: the first corner

    def velocity(self, t: float) -> np.ndarray:
        return self.velocities[int(np.searchsorted(self.knots, t, side="right")) - 1]

    def position(self, t: float) -> np.ndarray:
        ends = np.append(self.knots[1:], np.inf)
        spans = np.clip(np.minimum(ends, t) - self.knots, 0.0, None)
        return (self.velocities * spans[:, None]).sum(axis=0)

    def next_jump(self, t: float) -> np.ndarray:
        return self.jumps[min(int(np.searchsorted(self.knots, t, side="right")), len(self.jumps) - 1)]


CORNERED = Path(KNOTS, VELOCITIES)


def test_one_robot_a_jump_leaves_exactly_the_decaying_scalar_response():
    """n = 1, k = 1: the jump part of the bound (with jumps minus without) lies between the exact
    Σ J_(m)·e^{−M·max(m·T − dt, 0)} and the same with each lag rounded down to a sample (the
    bound's envelope is sample-wise), within the 1 % its sub-sample grid adds."""
    cfg = ActivePassiveConfig(R_k=5.5)  # R_k beyond the robot's 3 m: activation 1
    M = cfg.k0 - cfg.a + cfg.alpha_v * (cfg.beta + 1.0)
    jumps, spacing = [0.5, -0.3, 0.2], 0.12
    base = worst_case_bound(cfg, [[0.0, 3.0]], [1.0], "vx", DT, 0.1, 0.5, 0.0).bound
    with_jumps = worst_case_bound(cfg, [[0.0, 3.0]], [1.0], "vx", DT, 0.1, 0.5, 0.0, jumps=jumps,
                                  jump_spacing=spacing).bound
    sizes = sorted(map(abs, jumps), reverse=True)
    lags = [max(m * spacing - DT, 0.0) for m in range(len(sizes))]
    exact = sum(J * math.exp(-M * L) for J, L in zip(sizes, lags))
    on_samples = sum(J * math.exp(-M * DT * math.floor(L / DT + 1e-12)) for J, L in zip(sizes, lags))
    assert exact <= with_jumps - base <= 1.01 * on_samples, (exact, with_jumps - base, on_samples)
    assert with_jumps - base >= sizes[0]  # the latest corner counts whole: no estimator knows of it before a sample


def _adversarial_run(cfg: ActivePassiveConfig, dv: float, path: Path = CORNERED, T: float = 60.0):
    """Per step the held estimate's largest error per component and in norm, against the velocity
    at the sample and every velocity the human has until the next sample.  Every velocity sample
    is biased by Δ_v against the sign of the next corner's jump (the adversary knows the path);
    positions are sampled exactly."""
    est = ActivePassiveEstimator(4, cfg)
    est.reset(np.tile(path.position(0.0), (4, 1)), np.tile(path.velocity(0.0), (4, 1)), D_SIM)
    comp, norm = np.zeros(2), 0.0
    for k in range(round(T / DT)):
        t = k * DT
        bias = -dv * np.sign(path.next_jump(t))
        xh = path.position(t)
        est.update(np.tile(xh, (4, 1)), np.tile(path.velocity(t) + bias, (4, 1)), xh + D_SIM, DT)
        held = est.velocity  # used until the next update
        t1 = t + DT
        seen = [path.velocity(t1)] + [path.velocities[i] for i, kt in enumerate(path.knots) if t1 < kt < t1 + DT]
        for v in seen:
            comp = np.maximum(comp, np.abs(held - v).max(axis=0))
            norm = max(norm, float(np.linalg.norm(held - v, axis=1).max()))
    return comp, norm


def _bounds(cfg, dv, **jumps):
    return human_error_bounds(cfg, D_SIM, [0.0, 0.0], DT, 0.0, dv, [0.0, 0.0], 30.0,
                              speed_max=float(np.linalg.norm(CORNERED.velocities, axis=1).max()), accel_max=0.0, **jumps)


def test_the_corners_bound_holds_against_an_adversary_and_is_reached_to_within_a_factor_two():
    cfg, dv = PAPER, PAPER.delta_hat_max_v
    b = _bounds(cfg, dv, velocity_jumps=CORNERED.jumps, jump_spacing=SPACING)
    comp, norm = _adversarial_run(cfg, dv)
    bx, by = b.components["vx"].bound, b.components["vy"].bound
    assert comp[0] <= bx and comp[1] <= by and norm <= b.e_v, (comp, norm, bx, by, b.e_v)
    # Tight: the adversary gets the corner's whole jump plus its bias, more than half the bound
    # (measured 0.60 of 0.86 m/s in x); the sustained-acceleration reading (jump/dt = 10 m/s²)
    # gave 1.7 m/s in x, a third.
    assert comp[0] >= 0.6 * bx and norm >= 0.5 * b.e_v, (comp, norm, bx, b.e_v)
    assert comp[0] >= abs(CORNERED.jumps[:, 0]).max() + 0.9 * dv


def test_a_bound_that_leaves_the_corners_out_is_broken_at_the_first_corner():
    """The same run against the bound of a path without corners (constant velocity): the error
    just after a corner exceeds it, so the corners' term is what makes the bound hold."""
    cfg, dv = PAPER, PAPER.delta_hat_max_v
    smooth = _bounds(cfg, dv)
    comp, norm = _adversarial_run(cfg, dv, T=22.0)
    assert comp[0] > smooth.components["vx"].bound and norm > smooth.e_v, (comp, norm, smooth.e_v)


def test_corners_closer_than_the_declared_spacing_are_not_covered():
    """The spacing is an input the bound trusts.  A human who speeds up from rest to 1 m/s in
    0.2 s, written as ten corners of 0.1 m/s every 0.02 s (several between two samples): the
    real estimator's error exceeds the bound that takes them 5 s apart and stays within the one
    that takes them 0.02 s apart."""
    cfg = PAPER
    ramp = Path(np.arange(11) * 0.02, [[0.1 * (i + 1), 0.0] for i in range(10)] + [[1.0, 0.0]])
    comp, _ = _adversarial_run(cfg, 0.0, ramp, T=3.0)

    def bound(spacing):
        return worst_case_bound(cfg, D_SIM, np.full(4, 0.5), "vx", DT, 0.0, 1.0, 0.0, jumps=ramp.jumps[:, 0],
                                jump_spacing=spacing).bound

    assert bound(5.0) < comp[0] <= bound(0.02), (bound(5.0), comp[0], bound(0.02))
