"""formsafe.safety: barrier functions (2)–(14), the laws (15) and (27), robust margins and the QP filter."""

from .params import BarrierParams, ParameterError, robust_params, rho1_from_sigma
from .barriers import (
    BarrierDomainError,
    barrier_distances,
    barrier_margins,
    barrier_function,
    bump,
    constraint_value,
    domain_violations,
    neighbour_lists,
    symbolic_barrier,
    value_and_gradient,
)
from .qp_filter import FeasibilityReport, QPFilter, QPInfo, goal_tracking_law

__all__ = [
    "BarrierParams", "ParameterError", "robust_params", "rho1_from_sigma",
    "BarrierDomainError", "barrier_distances", "barrier_margins", "barrier_function", "bump", "constraint_value",
    "domain_violations", "neighbour_lists",
    "symbolic_barrier", "value_and_gradient",
    "QPFilter", "QPInfo", "FeasibilityReport", "goal_tracking_law",
]
