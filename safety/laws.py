"""The gradient laws: nominal (15) u_i = v_h − ∇_{x_i}V_i|_X and robust (27)
u_i = v̂_h − ∇_{x_i}V_i|_X̂ evaluated at estimates with R_robust, d_s_robust.

`FormationController` is a robot team's controller: one `step` used unchanged by the
simulator and by the flight runtime.  Row i of every array belongs to robot i and is
computed only from robot i's own estimates and its neighbours' shared position
estimates, as in the paper (the graph of Section II).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .barriers import value_and_gradient
from .params import BarrierParams, ParameterError


@dataclass
class LawOutput:
    """One control step: u (N, 2) is the command, V (N,) the barrier values, grad (N, 2) ∇V_i;
    escape (N,) marks robots whose command came from relaxed radii (analysis.stack)."""

    u: NDArray[np.float64]
    V: NDArray[np.float64]
    grad: NDArray[np.float64]
    saturated: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    escape: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))


def saturate(u: NDArray[np.float64], max_speed: Optional[float]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Scale each row down to ‖u_i‖ ≤ max_speed, keeping its direction (None: no limit)."""
    if max_speed is None:
        return u, np.zeros(len(u), bool)
    speed = np.linalg.norm(u, axis=1)
    over = speed > max_speed
    scale = np.where(over, max_speed / np.maximum(speed, 1e-300), 1.0)
    return u * scale[:, None], over


class FormationController:
    """u_i = v_h − ∇_{x_i}V_i (15) or, fed estimates and robust parameters, (27).

    params: the BarrierParams entering (2) and (8) (nominal R, d_s for (15);
    R_robust, d_s_robust for (27)); offsets: (N, 2) formation offsets d_i;
    max_speed: optional input saturation (off by default, as in the paper);
    gain: k in u_i = v_h − k∇V_i (1 is the paper's law; V̇_i = −k‖∇V_i‖² in (16), so a
    larger k only speeds convergence and shrinks ρ₂ of (31) for the same e_v).
    """

    def __init__(self, params: BarrierParams, offsets: ArrayLike, max_speed: Optional[float] = None,
                 gain: float = 1.0):
        self.params = params
        self.offsets = np.asarray(offsets, dtype=float)
        if self.offsets.ndim != 2 or self.offsets.shape[1] != 2:
            raise ParameterError(f"offsets: expected shape (N, 2), got {self.offsets.shape}")
        if max_speed is not None and not (np.isfinite(max_speed) and max_speed > 0):
            raise ParameterError(f"max_speed = {max_speed}: must be a positive finite speed or None")
        self.max_speed = max_speed
        if not (np.isfinite(gain) and gain > 0):
            raise ParameterError(f"gain = {gain}: must be a positive finite number")
        self.gain = float(gain)

    @property
    def n_robots(self) -> int:
        return len(self.offsets)

    def step(self, positions: ArrayLike, human: ArrayLike, human_velocity: ArrayLike) -> LawOutput:
        """Command for every robot from (estimated) positions (N, 2), human position and
        velocity ((2,) shared or (N, 2) one estimate per robot).  Raises
        `BarrierDomainError` outside the barriers' domain, never returns NaN."""
        V, grad = value_and_gradient(positions, human, self.offsets, self.params)
        vh = np.asarray(human_velocity, dtype=float)
        if vh.shape != (self.n_robots, 2):  # np.broadcast_to costs 6 µs: only where it broadcasts
            vh = np.broadcast_to(vh, (self.n_robots, 2))
        if not np.isfinite(vh).all():
            raise ValueError("human_velocity is not finite")
        u, sat = saturate(vh - self.gain * grad, self.max_speed)
        return LawOutput(u=u, V=V, grad=grad, saturated=sat)
