"""Progress of the long commands (simulate, compare, demo, certify, campaign, fly, report,
predict, identify).

One rule for every command: a bar on stderr when stderr is a terminal; when it is not (a
log file, a pipe, CI) one plain line per stage on stderr instead (`progress_choice` gives
"lines", `progress_bar` a `LineProgress`), so that a long run is never silent; ``--progress``
asks for the bar anyway, ``--no-progress`` turns both off.  Progress never writes to
stdout, which carries the commands' results.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Optional, TextIO, Union

Progress = Union[bool, str]  # True: bars; "lines": one line per stage; False: nothing


def add_progress_arguments(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--no-progress`` (default: a bar only on a terminal)."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("--progress", dest="progress", action="store_const", const=True, default=None,
                       help="progress bar on stderr even when it is not a terminal")
    group.add_argument("--no-progress", dest="progress", action="store_const", const=False,
                       help="no progress at all (default: a bar when stderr is a terminal, else one line per "
                            "stage on stderr)")


def wants_progress(args: argparse.Namespace, stream: Optional[TextIO] = None) -> bool:
    """The flag when given, else whether ``stream`` (stderr) is a terminal."""
    choice = getattr(args, "progress", None)
    if choice is not None:
        return bool(choice)
    stream = sys.stderr if stream is None else stream
    return bool(getattr(stream, "isatty", lambda: False)())


def progress_choice(args: argparse.Namespace, stream: Optional[TextIO] = None) -> Progress:
    """True (bars) for --progress or a terminal, False for --no-progress, else "lines"."""
    if getattr(args, "progress", None) is None and not wants_progress(args, stream):
        return "lines"
    return wants_progress(args, stream)


def progress_bar(enabled: Progress, total: float, desc: str, unit: str, **options: Any) -> Any:
    """A tqdm bar on stderr (enabled True), a `LineProgress` ("lines"), or None when progress
    is off (callers test for None)."""
    if not enabled:
        return None
    if enabled == "lines":
        return LineProgress(total, desc, unit, initial=options.get("initial", 0))
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, **{"leave": False, **options})


def stage(bar: Any, text: str) -> None:
    """One stage of a command done: the bar's (or the line's) postfix says which."""
    if bar is not None:
        bar.set_postfix_str(text)
        bar.update(1)


def inner(progress: Progress) -> Progress:
    """What a stage passes to the work inside it: its bars, but no lines (one line per stage
    of the command, not per step of every run inside it)."""
    return progress is True


class LineProgress:
    """The bar's interface (update, set_postfix_str, close) as plain lines on stderr: one per
    unit when there are few (sections, runs, seeds), else one per quarter, and one at the end."""

    def __init__(self, total: float, desc: str, unit: str, initial: int = 0, stream: Optional[TextIO] = None):
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self.postfix, self.stream, self.t0 = "", stream or sys.stderr, time.monotonic()
        self.every = 1 if total <= 50 else max(1, int(total) // 4)
        self._say(f"started, {int(total)} {unit}(s)" + (f", {initial} done before" if initial else ""))

    def _say(self, text: str) -> None:
        print(f"{self.desc}: {text} ({time.monotonic() - self.t0:.1f} s)", file=self.stream, flush=True)

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        self.postfix = text

    def update(self, n: int = 1) -> None:
        before, self.n = self.n, self.n + n
        if self.n // self.every > before // self.every and self.n < self.total:
            self._say(f"{self.n}/{int(self.total)} {self.unit}(s)" + (f", {self.postfix}" if self.postfix else ""))

    def close(self) -> None:
        self._say(f"{self.n}/{int(self.total)} {self.unit}(s) done" + (f", {self.postfix}" if self.postfix else ""))
