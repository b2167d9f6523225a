"""Parameters of the Lyapunov-like barrier functions of Sections III–IV.

`BarrierParams` holds exactly the numbers that enter equations (2)–(14):
``R`` is the radius in the connectivity constraint (2) (``R = R0 − r_a`` for the
nominal law (15), ``R_robust = R − ρ₁`` for the robust law (27), Assumption 4) and
``d_s`` the distance in the collision constraint (8) (``d_s`` or ``d_s_robust``,
Assumption 3).  Nothing here is corrected silently: an impossible value raises
`ParameterError` naming the field, the value and the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional


class ParameterError(ValueError):
    """A parameter violates a rule of the model; the message names field, value and rule."""


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(f"{name} = {value!r}: must be a finite number")
    return value


@dataclass(frozen=True)
class BarrierParams:
    """Numbers of the barrier model (2)–(14).

    R: connectivity radius entering (2), metres (> 0).
    x0: centre of the connectivity disc W_c, metres.
    d_s: safety distance between robots entering (8), metres (> 0).
    R_z: radius inside which collision avoidance is fully active (σ = 1), metres.
    R_s: sensing radius; σ = 0 beyond it (R_z < R_s).
    delta: exponent δ ≥ 1 of (13).
    d_s_human: safety distance to the human; None means the same as d_s.
    """

    R: float
    x0: tuple[float, float] = (0.0, 0.0)
    d_s: float = 2.1
    R_z: float = 3.0
    R_s: float = 6.0
    delta: float = 3.0
    d_s_human: Optional[float] = None

    def __post_init__(self) -> None:
        R = _finite("R", self.R)
        d_s = _finite("d_s", self.d_s)
        R_z = _finite("R_z", self.R_z)
        R_s = _finite("R_s", self.R_s)
        delta = _finite("delta", self.delta)
        if len(tuple(self.x0)) != 2:
            raise ParameterError(f"x0 = {self.x0!r}: must be a pair (x, y)")
        x0 = (_finite("x0[0]", self.x0[0]), _finite("x0[1]", self.x0[1]))
        for name, value in (("R", R), ("d_s", d_s), ("R_z", R_z), ("R_s", R_s)):
            if value <= 0.0:
                raise ParameterError(f"{name} = {value}: must be > 0")
        if not R_z < R_s:
            raise ParameterError(f"R_z = {R_z}, R_s = {R_s}: the bump (between (11) and (12)) needs R_z < R_s")
        if delta < 1.0:
            raise ParameterError(f"delta = {delta}: (13) needs δ ≥ 1")
        d_h = None
        if self.d_s_human is not None:
            d_h = _finite("d_s_human", self.d_s_human)
            if d_h <= 0.0:
                raise ParameterError(f"d_s_human = {d_h}: must be > 0")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "d_s", d_s)
        object.__setattr__(self, "R_z", R_z)
        object.__setattr__(self, "R_s", R_s)
        object.__setattr__(self, "delta", delta)
        object.__setattr__(self, "d_s_human", d_h)

    @property
    def d_s_h(self) -> float:
        """Safety distance to the human actually used (d_s_human, or d_s)."""
        return self.d_s if self.d_s_human is None else self.d_s_human

    def with_(self, **changes: float) -> "BarrierParams":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


def robust_params(
    nominal: BarrierParams, rho1: float, d_s: float, d_s_robust: Optional[float] = None, rho_track: float = 0.0,
    e_x: Optional[float] = None,
) -> BarrierParams:
    """Robust hyper-parameters of the law (27): R_robust = R − ρ₁ − ρ_track (Assumption 4)
    and d_s_robust (Assumption 3: ≥ d_s + 2ρ₁ + 2ρ_track; that value is the default).

    ρ_track is the tracking margin of a vehicle that lags its command
    (`estimation.vehicle.tracking_margin`): how far it goes on toward a barrier after
    the law turns it round.  It is 0 for the paper's single integrator, which gives
    Assumptions 3–4 exactly; a lag vehicle's robots and estimates can each overshoot by
    ρ_track, so a pair needs 2ρ_track more and the disc ρ_track less (Assumptions 3′–4′).

    ``nominal`` carries R = R0 − r_a; ``d_s`` is the true safety distance of Problem 1.
    A given d_s_robust is used as given, even below d_s + 2ρ₁ (the paper's printed
    parameters need it); `formsafe certify` (analysis.certify.checks) reports
    whether it satisfies Assumption 3.  A d_s_robust below d_s is refused.

    The human's disc: with ``e_x`` None (the paper's "similar arguments" of Theorem 4 (iii))
    it is enlarged by the robots' amount d_s_robust − d_s, which covers a robot–human pair
    only when the human-estimate error e_x ≤ ρ₁ + ρ_track.  With ``e_x`` given it is the
    pair's own sum d_s_h + ρ₁ + e_x + ρ_track: one robot's estimate error and overshoot, and
    the human's estimate error (the human does not lag a command).
    """
    rho1 = _finite("rho1", rho1)
    if rho1 < 0.0:
        raise ParameterError(f"rho1 = {rho1}: must be ≥ 0")
    rho_track = _finite("rho_track", rho_track)
    if rho_track < 0.0:
        raise ParameterError(f"rho_track = {rho_track}: must be ≥ 0")
    if d_s_robust is None:
        d_s_robust = d_s + 2.0 * rho1 + 2.0 * rho_track
    d_s_robust = _finite("d_s_robust", d_s_robust)
    if d_s_robust < d_s:
        raise ParameterError(f"d_s_robust = {d_s_robust}: must be ≥ d_s = {d_s}")
    R_robust = nominal.R - rho1 - rho_track
    if R_robust <= 0.0:
        raise ParameterError(f"R_robust = R − ρ₁ − ρ_track = {nominal.R} − {rho1:.6g} − {rho_track:.6g} = "
                             f"{R_robust:.6g}: must be > 0 (Assumption 4)")
    if e_x is not None:
        e_x = _finite("e_x", e_x)
        if e_x < 0.0:
            raise ParameterError(f"e_x = {e_x}: must be ≥ 0")
        d_h = nominal.d_s_h + rho1 + e_x + rho_track
        return replace(nominal, R=R_robust, d_s=d_s_robust, d_s_human=d_h)
    # The human's disc is enlarged by the same amount (Theorem 4 (iii), "similar arguments").
    d_h = None if nominal.d_s_human is None else nominal.d_s_human + (d_s_robust - d_s)
    return replace(nominal, R=R_robust, d_s=d_s_robust, d_s_human=d_h)


def rho1_from_sigma(sigma_x2: float, sigma_y2: float) -> float:
    """ρ₁ = 3·sqrt(σ_x² + σ_y²) of Assumption 3."""
    sx = _finite("sigma_x2", sigma_x2)
    sy = _finite("sigma_y2", sigma_y2)
    if sx < 0 or sy < 0:
        raise ParameterError(f"sigma_x2 = {sx}, sigma_y2 = {sy}: variances must be ≥ 0")
    return 3.0 * math.sqrt(sx + sy)
