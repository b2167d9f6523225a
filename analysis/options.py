"""The command line's own checks of its options, made before any work starts.

Every number an option takes has a documented range inside which the command finishes
(a count of simulations, of seeds); a value outside it is refused in one line (exit 2)
naming the option, the value and the range, never clipped.
"""

from __future__ import annotations

MAX_SEEDS = 1000  # compare, predict: each seed is a whole simulation (a campaign is the tool for more)


class StackConfigError(ValueError):
    """The law, estimators and options do not go together (a clear bad-input error; raised by
    `analysis.stack`, defined here so that the CLI catches it without loading the stack)."""


class InputError(Exception):
    """A user error the CLI reports in one line with exit code 2."""


def check_count(option: str, value: int, most: int) -> None:
    """A count option (--seeds) lies in 1..most: a run of that many finishes."""
    if not 1 <= value <= most:
        raise InputError(f"{option} {value}: must be between 1 and {most}")
