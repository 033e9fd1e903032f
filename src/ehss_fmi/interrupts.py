"""SIGINT and SIGTERM as requests the master honours between communication steps.

An interrupt must never be raised into FMU code (a PythonFMU slave runs in this
interpreter: a KeyboardInterrupt in its ``do_step`` becomes fmi2Fatal and abandons the
instance). :func:`handle_signals` (installed by the CLI, or by a script) replaces the
handlers of SIGINT and SIGTERM; inside a :func:`deferred` region (an open
:class:`~ehss_fmi.master.Execution`, from instantiation to freeing) a signal is only
recorded, and the master, which polls :func:`requested` after each communication
point, stops there by raising :class:`Interrupted` with that time. Outside such a region
the handler raises :class:`Interrupted` at once (drawing figures, writing files: every
writer in this project is atomic). :class:`Interrupted` is a KeyboardInterrupt, so code
that handles Ctrl-C keeps doing so. Without :func:`handle_signals` nothing changes.
Standard library only.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator, Optional

_pending = 0  # number of the first signal received inside a deferred region, 0: none
_depth = 0    # nesting depth of deferred regions


class Interrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT or SIGTERM; ``time`` is the last communication point
    reached (s), when known."""

    def __init__(self, signum: int, time: Optional[float] = None) -> None:
        super().__init__(signum)
        self.signum = signum
        self.time = time
        self.during: Optional[str] = None
        """What the command did when the signal came, if not the co-simulation (e.g.
        ``"writing the outputs"``: ``time`` is then where the run had ended)."""

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + signal number (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + self.signum

    @property
    def where(self) -> str:
        """`` at t = 0.02 s`` / `` at t = 1.5 s, while writing the outputs`` / ``""``."""
        at = f" at t = {self.time:.6g} s" if self.time is not None else ""
        return f"{at}, while {self.during}" if self.during else at

    def __str__(self) -> str:
        return f"interrupted{self.where} ({self.signal_name})"


def requested() -> int:
    """The signal number of a pending request (0: none). Cheap: polled every step."""
    return _pending


def take(time: Optional[float] = None) -> Interrupted:
    """The pending request as an exception to raise (and clear it)."""
    global _pending
    signum, _pending = _pending, 0
    return Interrupted(signum or signal.SIGINT, time)


@contextmanager
def deferred() -> Iterator[None]:
    """A region where the handlers only record signals (FMU code may run in it).

    Leaving the outermost region normally with a request still pending raises it.
    """
    global _depth
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
    if _depth == 0 and _pending:
        raise take()


def _handler(signum: int, frame: object) -> None:
    global _pending
    if _depth > 0:
        if not _pending:
            _pending = signum
        return
    raise Interrupted(signum)


@contextmanager
def handle_signals(signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """Install the deferring handlers for ``signals`` (main thread only; elsewhere a no-op)."""
    global _pending
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _pending = 0
