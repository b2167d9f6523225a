"""formsafe.safety: barrier functions (2)–(14), the laws (15) and (27), robust margins and the QP filter.

The names below are loaded on first use (PEP 562): ``from safety import BarrierParams`` (the
scenario loader, so every `formsafe` command, ``--help`` included) then costs safety/params.py
alone, not the barriers' Numba kernels and the QP filter's solvers.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "params": ("BarrierParams", "ParameterError", "robust_params", "rho1_from_sigma"),
    "barriers": ("BarrierDomainError", "barrier_distances", "barrier_margins", "barrier_function", "bump",
                 "constraint_value", "domain_violations", "neighbour_lists", "symbolic_barrier", "value_and_gradient"),
    "qp_filter": ("FeasibilityReport", "QPFilter", "QPInfo", "goal_tracking_law"),
}
_MODULE_OF = {name: mod for mod, names in _WHERE.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module 'safety' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
