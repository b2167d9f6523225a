"""The leader of a flight: a predefined trajectory (the paper's experiment, Section V-B)
or another MAVLink vehicle (the paper's ground rover), and the human measurements of
Assumption 1 (ii) taken from it.

`--leader trajectory:FILE` reads a t,x,y CSV through the scenario loader's own reader
(so a malformed file is refused with the same message, before anything connects);
`--leader vehicle:URL` connects one more MAVLink system whose telemetry, mapped into
the world frame, is the human's true state.  Either way each robot's measurement is the
truth plus the scenario's uniform uncertainty ±Δ_p, ±Δ_v per coordinate, drawn from the
run's `numpy.random.Generator`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from analysis.scenario import HumanPath, Scenario, load_trajectory_csv


class LeaderSpecError(ValueError):
    """A --leader argument that cannot be used (names the value and the rule)."""


@dataclass(frozen=True)
class LeaderSpec:
    """kind "trajectory" (path: HumanPath) or "vehicle" (url); "scenario" uses the scenario's own path."""

    kind: str
    path: Optional[HumanPath] = None
    url: Optional[str] = None
    source: str = ""

    def describe(self) -> str:
        if self.kind == "vehicle":
            return f"MAVLink vehicle at {self.url}"
        t_end = float(self.path.times[-1]) if self.path is not None else float("nan")
        return f"trajectory {self.source}: {len(self.path.times)} points over {t_end:.1f} s"


def parse_leader(text: Optional[str], scenario: Scenario) -> LeaderSpec:
    """Parse ``trajectory:FILE`` | ``vehicle:URL`` (None: the scenario's own human path)."""
    if text is None:
        return LeaderSpec("trajectory", path=scenario.human_path, source=f"{scenario.source} [human]")
    kind, sep, rest = text.partition(":")
    if not sep or not rest:
        raise LeaderSpecError(f"--leader {text!r}: expected trajectory:FILE or vehicle:URL")
    if kind == "trajectory":
        return LeaderSpec("trajectory", path=load_trajectory_csv(Path(rest), "--leader"), source=rest)
    if kind == "vehicle":
        return LeaderSpec("vehicle", url=rest, source=rest)
    raise LeaderSpecError(f"--leader {text!r}: kind {kind!r} must be 'trajectory' or 'vehicle'")


def human_measurements(rng: np.random.Generator, scenario: Scenario, n: int, xh: NDArray,
                       vh: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each robot's measurement (N, 2) of the human's position and velocity: the truth plus
    U(−Δ_p, Δ_p) and U(−Δ_v, Δ_v) per coordinate (Assumption 1 (ii))."""
    dp, dv = scenario.get("noise.delta_p"), scenario.get("noise.delta_v")
    z_p = np.asarray(xh, float) + rng.uniform(-1.0, 1.0, (n, 2)) * dp
    z_v = np.asarray(vh, float) + rng.uniform(-1.0, 1.0, (n, 2)) * dv
    return z_p, z_v
