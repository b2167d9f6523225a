"""Progress bars of the long commands (simulate, compare, demo, certify, campaign, fly).

One rule for every command: a bar on stderr when stderr is a terminal, none when it is not
(a log file, a pipe, CI), unless asked with ``--progress`` or refused with ``--no-progress``.
Bars never write to stdout, which carries the commands' results.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Optional, TextIO


def add_progress_arguments(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--no-progress`` (default: a bar only on a terminal)."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("--progress", dest="progress", action="store_const", const=True, default=None,
                       help="progress bar on stderr even when it is not a terminal")
    group.add_argument("--no-progress", dest="progress", action="store_const", const=False,
                       help="no progress bar (default: one when stderr is a terminal)")


def wants_progress(args: argparse.Namespace, stream: Optional[TextIO] = None) -> bool:
    """The flag when given, else whether ``stream`` (stderr) is a terminal."""
    choice = getattr(args, "progress", None)
    if choice is not None:
        return bool(choice)
    stream = sys.stderr if stream is None else stream
    return bool(getattr(stream, "isatty", lambda: False)())


def progress_bar(enabled: bool, total: float, desc: str, unit: str, **options: Any) -> Any:
    """A tqdm bar on stderr, or None when progress is off (callers test for None)."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, **{"leave": False, **options})
