"""SIGTERM and SIGHUP end a run the way Ctrl-C does.

A run killed by its supervisor (``kill``, a closed terminal, a CI timeout) must keep what
it finished and, in flight, land the vehicles, exactly as after Ctrl-C.  The CLI turns
both signals into `Terminated`, a KeyboardInterrupt, so every ``except
KeyboardInterrupt`` path (the simulator's, the campaign's, the certifier's) runs; the
process then exits 128 + the signal's number (143 for SIGTERM, 129 for SIGHUP) instead of
130.  The flight runtime installs its own handlers for the duration of a flight
(`flight.runtime`): there a signal only sets a flag that the control loop reads, so no
MAVSDK call or log write is cut in half.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Optional

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """A run ended by SIGINT, SIGTERM or SIGHUP (`signal_name`, `exit_code` = 128 + signum)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.signal_name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        self.exit_code = 128 + int(signum)


_received: list[int] = []  # every signal `_raise` saw, in order (see `lost_interruption`)


def _raise(signum: int, _frame: object) -> None:
    _received.append(int(signum))
    raise Terminated(signum)


def install_termination_handlers() -> None:
    """SIGINT, SIGTERM and SIGHUP raise `Terminated` in the main thread (a KeyboardInterrupt:
    exit 130 for Ctrl-C, 128 + signum for the others) and are remembered, so that one whose
    exception Python swallowed is still seen (`lost_interruption`).  A no-op outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return
    _received.clear()
    for sig in SIGNALS:
        signal.signal(sig, _raise)
    if sys.unraisablehook is not _unraisable:
        global _default_unraisable
        _default_unraisable = sys.unraisablehook
        sys.unraisablehook = _unraisable


_default_unraisable = sys.unraisablehook


def _unraisable(info: "sys.UnraisableHookArgs") -> None:
    """A signal's KeyboardInterrupt raised inside a finaliser: one line instead of Python's
    "Exception ignored" traceback (the run ends as interrupted through `lost_interruption`);
    anything else goes to Python's own hook."""
    if isinstance(info.exc_value, Terminated):
        print(f"formsafe: {info.exc_value.signal_name} arrived inside a finaliser, where Python cannot raise it; "
              "the command goes on to its end, then exits as interrupted", file=sys.stderr, flush=True)
        return
    _default_unraisable(info)


def lost_interruption() -> Optional[Terminated]:
    """The first signal received, as a `Terminated`, or None when none arrived.

    Called where a run ends *without* a KeyboardInterrupt: a signal received there was lost.  Python
    runs a signal's handler at the next bytecode of the main thread, and when that bytecode belongs to
    a finaliser (``__del__``, a weakref callback run by the garbage collector) the KeyboardInterrupt
    it raises is printed as "Exception ignored" and dropped; the run would go on to its end and exit
    as if the user had never pressed Ctrl-C.  The caller ends it as interrupted instead."""
    return Terminated(_received[0]) if _received else None


def forget_signals() -> None:
    """Forget the signals received (the end of a command run in-process: the next starts clean)."""
    _received.clear()


def is_interruption(exc: BaseException) -> bool:
    """A Ctrl-C that arrived while compiled (Numba) code handed a value back to Python comes out
    as a SystemError whose cause is the KeyboardInterrupt: it is an interruption, not a failure."""
    seen: Optional[BaseException] = exc
    for _ in range(16):  # a chain, not a cycle: bounded
        if seen is None:
            return False
        if isinstance(seen, KeyboardInterrupt):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def interruption_of(exc: BaseException) -> KeyboardInterrupt:
    """The KeyboardInterrupt (or Terminated) inside an interruption's chain."""
    seen: Optional[BaseException] = exc
    while seen is not None and not isinstance(seen, KeyboardInterrupt):
        seen = seen.__cause__ or seen.__context__
    return seen if seen is not None else KeyboardInterrupt()


def exit_code_of(exc: BaseException) -> int:
    """130 for Ctrl-C, 128 + signum for a `Terminated`."""
    return int(getattr(exc, "exit_code", 130))


class StopFlag:
    """Signals set a flag instead of raising (for the flight loop): `requested` holds the
    first signal's number, `count` how many arrived.  With ``raising`` set (the setup stages,
    where every wait is a plain poll), a signal also raises `Terminated`.  A context manager
    that restores the previous handlers; outside the main thread it installs nothing."""

    def __init__(self) -> None:
        self.requested: Optional[int] = None
        self.count = 0
        self.raising = False
        self._old: dict[int, object] = {}

    def _set(self, signum: int, _frame: object) -> None:
        self.count += 1
        if self.requested is None:
            self.requested = int(signum)
        if self.raising and _frame is not None:
            raise Terminated(signum)

    def request(self, signum: int = signal.SIGINT) -> None:
        """As if the signal had arrived (a KeyboardInterrupt raised by the process itself)."""
        self._set(signum, None)

    @property
    def name(self) -> str:
        if self.requested is None:
            return ""
        return "Ctrl-C" if self.requested == signal.SIGINT else signal.Signals(self.requested).name

    @property
    def exit_code(self) -> int:
        return 128 + int(self.requested or signal.SIGINT)

    def __enter__(self) -> "StopFlag":
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                self._old[sig] = signal.signal(sig, self._set)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)  # type: ignore[arg-type]
        self._old = {}
