"""The own-position Kalman filter of a lagging vehicle (estimation.kalman.VehicleKalmanFilter):
consistent when its model is the truth's, its steady state against a scalar Riccati
recursion written out here, and what (26) as printed does on the same vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.config import KalmanConfig
from estimation.kalman import KalmanFilter, VehicleKalmanFilter
from estimation.vehicle import VehicleDynamics, VehicleModel

MODEL = VehicleModel(model="lag", gain=[0.98, 0.99], delay=[0.2, 0.17], tau_fast=[0.34, 0.36], tau_slow=[5.0, 6.6],
                     alpha=[0.63, 0.68], wander_std=[0.28, 0.14], wander_tau=[2.7, 2.5],
                     position_error_std=[0.23, 0.12], position_error_tau=[3.4, 3.2])
R = 0.02


def _run(n: int = 400, steps: int = 1200, filt=None, seed: int = 4):
    """n vehicles under random held commands; measurement = reported position + N(0, R)."""
    rng = np.random.default_rng(seed)
    dyn = VehicleDynamics(MODEL, np.zeros((n, 2)), rng)
    kf = filt or VehicleKalmanFilter(n, KalmanConfig(sigma_eps=[[R, 0], [0, R]], margin="filter"), MODEL, dt=0.05)
    u = np.zeros((n, 2))
    nees, err = [], []
    for k in range(steps):
        z = dyn.reported_position + rng.normal(0.0, math.sqrt(R), (n, 2))
        if k == 0:
            kf.reset(z)
        else:
            kf.update(z)
        if k > 100:  # past the start
            nees.append(kf.nees(dyn.x))
            err.append(np.linalg.norm(dyn.x - kf.mean, axis=1))
        if k % 30 == 0:
            u = rng.uniform(-1, 1, (n, 2))
        dyn.command(u)
        kf.predict(u, 0.05)
        dyn.advance(0.05)
    return kf, np.array(nees), np.array(err)


def test_nees_is_chi_square_2_when_the_model_is_right():
    kf, nees, _ = _run()
    assert nees.mean() == pytest.approx(2.0, rel=0.06)  # E[χ²₂] = 2; 440 000 samples, correlated in time
    assert (nees <= -2 * math.log(1 - 0.9973)).mean() == pytest.approx(0.9973, abs=0.002)


def test_steady_state_against_a_scalar_riccati_recursion():
    """Per axis the state [x, w, b] with z = x + b + ε; the recursion below is written out from
    the model's exact discretisation (OU steps of w, its integral and b) over dt = 0.05."""
    kf = VehicleKalmanFilter(1, KalmanConfig(sigma_eps=[[R, 0], [0, R]]), MODEL, dt=0.05)
    got = np.sqrt(np.diag(kf.steady_covariance()))
    for a, (sw, tw, sb, tb) in enumerate([(0.28, 2.7, 0.23, 3.4), (0.14, 2.5, 0.12, 3.2)]):
        h = 0.05
        e = math.exp(-h / tw)
        F = np.array([[1, -tw * (1 - e), 0], [0, e, 0], [0, 0, math.exp(-h / tb)]])
        vi = sw ** 2 * tw ** 2 * (2 * h / tw - 3 + 4 * e - e * e)
        cwi = sw ** 2 * tw * (1 - e) ** 2
        Q = np.array([[vi, -cwi, 0], [-cwi, sw ** 2 * (1 - e * e), 0], [0, 0, sb ** 2 * (1 - math.exp(-2 * h / tb))]])
        H = np.array([1.0, 0.0, 1.0])
        P = np.diag([1.0, sw ** 2, sb ** 2])
        for _ in range(4000):
            K = P @ H / (H @ P @ H + R)
            post = (np.eye(3) - np.outer(K, H)) @ P
            P = F @ post @ F.T + Q
        assert got[a] == pytest.approx(math.sqrt(post[0, 0]), rel=1e-6)


def test_the_paper_filter_drifts_on_a_lagging_wandering_vehicle():
    """(26) as printed (x̂̇ = u, Σ → 0) stops listening and drifts by metres where the vehicle
    filter stays within a few tenths; its own ρ₁(t) then claims centimetres."""
    n = 60
    paper = KalmanFilter(n, KalmanConfig(sigma_eps=[[R, 0], [0, R]], margin="filter"), dt=0.05)
    _, _, err_paper = _run(n=n, steps=2200, filt=paper, seed=8)
    _, _, err_vehicle = _run(n=n, steps=2200, seed=8)
    assert np.percentile(err_paper[-1], 50) > 1.0
    assert np.percentile(err_vehicle[-1], 99) < 1.0
    assert paper.rho1() < 0.05 < np.percentile(err_paper[-1], 50)


def test_dropped_samples_are_skipped_and_the_covariance_grows():
    kf = VehicleKalmanFilter(2, KalmanConfig(sigma_eps=[[R, 0], [0, R]]), MODEL, dt=0.05)
    kf.reset([[0.0, 0.0], [1.0, 1.0]])
    for _ in range(100):
        kf.predict([[0.5, 0.0], [0.5, 0.0]], 0.05)
        kf.update([[np.nan, np.nan], [1.0, 1.0]])
    assert kf.cov[0, 0, 0] > 10 * kf.cov[1, 0, 0]
    assert np.all(np.isfinite(kf.mean))
    with pytest.raises(ValueError, match="first sample must be finite"):
        kf.reset([[np.nan, 0.0], [0.0, 0.0]])


def test_the_normalised_innovation_is_nan_for_every_robot_without_a_sample_this_update():
    """nis is this update's: a robot that sampled nothing (a NaN row) has NaN, and an update
    in which no robot sampled leaves no earlier value behind for the consistency check to
    count again."""
    kf = VehicleKalmanFilter(2, KalmanConfig(sigma_eps=[[R, 0], [0, R]]), MODEL, dt=0.05)
    kf.reset([[0.0, 0.0], [1.0, 1.0]])
    kf.predict([[0.5, 0.0], [0.5, 0.0]], 0.05)
    kf.update([[0.1, 0.0], [1.0, 1.0]])
    assert np.all(np.isfinite(kf.nis)) and kf.nis[0] > kf.nis[1]  # 0.1 m off its prediction; robot 1 on it (dead time 0.2 s)
    kf.predict([[0.5, 0.0], [0.5, 0.0]], 0.05)
    kf.update([[np.nan, np.nan], [1.05, 1.0]])
    assert np.isnan(kf.nis[0]) and np.isfinite(kf.nis[1])
    kf.predict([[0.5, 0.0], [0.5, 0.0]], 0.05)
    kf.update(np.full((2, 2), np.nan))
    assert np.isnan(kf.nis).all()
