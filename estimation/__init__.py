"""formsafe estimation: the robots' own-position Kalman filter (26), the margins ρ₁ it
supports, the adaptive active–passive estimator of the human (17)–(23) with a low-pass
baseline, a set-membership estimator of the human with a certified set per sample, and the
estimator's error bounds (Theorem 2's (24), e_x and e_v of Theorem 4).

Imports nothing of the rest of the project (DESIGN.md: dependencies point one way).

The names below are loaded on first use (PEP 562): ``from estimation.config import ...`` (the
scenario loader) then costs config alone, not the estimators with SciPy and their Numba kernels.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "active_passive": ("ActivePassiveEstimator", "LowPassEstimator", "activation", "projection", "sensing_graph"),
    "bounds": ("HumanErrorBounds", "Theorem2Bound", "WorstCaseBound", "human_error_bounds", "theorem2_bound",
               "worst_case_bound"),
    "config": ("ActivePassiveConfig", "ConfigError", "KalmanConfig", "LowPassConfig", "SetMembershipConfig"),
    "kalman": ("KalmanFilter", "continuous_steady_state", "paper_covariance", "steady_state_gain"),
    "margins": ("probability_within", "rho1_filter", "rho1_paper", "rho_for_probability"),
    "measurements": ("human_measurements", "own_measurements"),
    "passthrough": ("MeasurementHumanEstimator", "MeasurementOwnEstimator"),
    "set_membership": ("SetMembershipEstimator", "a_priori_bounds", "path_accel_needed"),
}
_MODULE_OF = {name: mod for mod, names in _WHERE.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module 'estimation' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
