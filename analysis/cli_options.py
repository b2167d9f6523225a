"""Options that several commands share, spelled one way everywhere.

`--vehicle-model FILE`: the vehicle model (a TOML file with a [vehicle] table, as `formsafe
identify` writes it) for simulate, compare, campaign and predict; the same as
``--set vehicle.file=FILE`` with FILE taken from the current folder (the older spelling,
kept).  `sim-vehicles --model FILE` is the same thing under its older name.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .scenario import ScenarioError


def add_vehicle_model_argument(p: argparse.ArgumentParser) -> None:
    """``--vehicle-model FILE`` (a [vehicle] table; the scenario's own otherwise)."""
    p.add_argument("--vehicle-model", type=Path, metavar="FILE",
                   help="a TOML file with a [vehicle] table to run with (= --set vehicle.file=FILE; default: the "
                        "scenario's [vehicle])")


def vehicle_model_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario override `--vehicle-model` stands for ({} when not given); a missing file
    is refused naming the option."""
    path = getattr(args, "vehicle_model", None)
    if path is None:
        return {}
    if not Path(path).is_file():
        raise ScenarioError("--vehicle-model", "vehicle.file", str(path), "no such file")
    return {"vehicle.file": str(Path(path).resolve())}
