"""formsafe estimation: the robots' own-position Kalman filter (26), the margins ρ₁ it
supports, the adaptive active–passive estimator of the human (17)–(23) with a low-pass
baseline, a set-membership estimator of the human with a certified set per sample, and the
estimator's error bounds (Theorem 2's (24), e_x and e_v of Theorem 4).

Imports nothing of the rest of the project (DESIGN.md: dependencies point one way).
"""

from .active_passive import (ActivePassiveEstimator, LowPassEstimator, activation, projection,
                             sensing_graph)
from .bounds import (HumanErrorBounds, Theorem2Bound, WorstCaseBound, human_error_bounds, theorem2_bound,
                     worst_case_bound)
from .config import ActivePassiveConfig, ConfigError, KalmanConfig, LowPassConfig, SetMembershipConfig
from .kalman import KalmanFilter, continuous_steady_state, paper_covariance, steady_state_gain
from .margins import probability_within, rho1_filter, rho1_paper, rho_for_probability
from .measurements import human_measurements, own_measurements
from .passthrough import MeasurementHumanEstimator, MeasurementOwnEstimator
from .set_membership import SetMembershipEstimator, a_priori_bounds, path_accel_needed

__all__ = [
    "ActivePassiveConfig", "ActivePassiveEstimator", "ConfigError", "HumanErrorBounds", "KalmanConfig",
    "KalmanFilter", "LowPassConfig", "LowPassEstimator", "MeasurementHumanEstimator", "MeasurementOwnEstimator", "Theorem2Bound", "WorstCaseBound", "activation",
    "continuous_steady_state", "human_error_bounds", "human_measurements", "own_measurements",
    "paper_covariance", "probability_within", "projection", "rho1_filter", "rho1_paper",
    "rho_for_probability", "SetMembershipConfig", "SetMembershipEstimator", "a_priori_bounds", "path_accel_needed", "sensing_graph", "steady_state_gain", "theorem2_bound", "worst_case_bound",
]
