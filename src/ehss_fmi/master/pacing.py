"""Layer 4: pacing a run to the wall clock (``ehss-fmi run --realtime [FACTOR]``).

With factor ``f`` (1.0 = wall clock, 2.0 = twice as fast), communication point ``t_n``
is not passed before ``began + (t_n - start) / f`` seconds of wall time, ``began`` being
the moment :meth:`Execution.run` starts: the master sleeps when it is early and runs on
when it is late. The sleep is cut into slices of at most :data:`SLICE` s and ends at once
when SIGINT/SIGTERM is requested (:mod:`ehss_fmi.interrupts`): Ctrl-C stays immediate.

A point reached later than its deadline by more than one communication step of wall
time (``step / f``), and at least :data:`LATE_TOLERANCE`, is an *overrun*: the run
could not keep up there. :class:`PacingReport` gives the achieved factor (simulated
time over wall time), the worst lag and the number of overruns.
"""

from __future__ import annotations

import math
import time as _clock
from dataclasses import asdict, dataclass

from .. import interrupts
from .errors import DefinitionError
from .experiment import Experiment
from .observers import ObserverBinding
from .system import VariableRef

SLICE = 0.01
"""Longest single sleep (s): how long a Ctrl-C may wait at most."""

LATE_TOLERANCE = 1e-3
"""A point later than this (s, or one step of wall time if longer) is an overrun."""


@dataclass(frozen=True)
class PacingReport:
    """How a paced run kept up. Times in s of wall time."""

    factor: float
    """The requested factor (simulated s per wall s)."""
    achieved_factor: float
    """Simulated time / wall time from the start of the run to the last point."""
    worst_lag: float
    """The largest delay of a point after its deadline (0: never late)."""
    overruns: int
    """Points later than their deadline by more than :attr:`tolerance`."""
    points: int
    tolerance: float

    @property
    def kept_up(self) -> bool:
        """True when no point was an overrun."""
        return self.overruns == 0

    def to_dict(self) -> dict:
        return {**asdict(self), "kept_up": self.kept_up}

    def warning(self) -> str | None:
        """A line saying that the run could not keep up (None when it did)."""
        if self.kept_up:
            return None
        return (f"real time x{self.factor:g}: could not keep up at {self.overruns} of {self.points} "
                f"communication points (worst lag {self.worst_lag * 1e3:.3g} ms, achieved "
                f"x{self.achieved_factor:.3g})")


class Pacer:
    """An observer that holds each communication point back until its wall-clock deadline."""

    def __init__(self, factor: float, experiment: Experiment) -> None:
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not math.isfinite(factor) \
                or factor <= 0:
            raise DefinitionError(f"realtime factor = {factor!r}: must be a finite number > 0")
        self.factor = float(factor)
        self.t0 = experiment.start
        self.tolerance = max(LATE_TOLERANCE, experiment.step / self.factor)
        self._began: float | None = None
        self._last = (self.t0, 0.0)
        self.worst_lag = 0.0
        self.overruns = 0
        self.points = 0

    def variables(self) -> tuple[VariableRef, ...]:
        return ()

    def start(self, binding: ObserverBinding) -> None:
        pass

    def begin(self, wall: float) -> None:
        """The run starts now (``wall``: a ``time.perf_counter()`` value)."""
        self._began = wall

    def observe(self, n: int, t: float) -> None:
        if self._began is None or n == 0:
            return
        deadline = self._began + (t - self.t0) / self.factor
        now = _clock.perf_counter()
        if now >= deadline:
            lag = now - deadline
            self.worst_lag = max(self.worst_lag, lag)
            if lag > self.tolerance:
                self.overruns += 1
        while now < deadline:
            if interrupts.requested():
                return  # the loop raises at this point
            _clock.sleep(min(SLICE, deadline - now))
            now = _clock.perf_counter()
        self.points += 1
        self._last = (t, now)

    def finish(self, n: int, t: float) -> None:
        pass

    def report(self) -> PacingReport:
        """The pacing of the run so far."""
        t, wall = self._last
        elapsed = wall - self._began if self._began is not None and wall else 0.0
        achieved = (t - self.t0) / elapsed if elapsed > 0 else math.inf
        return PacingReport(self.factor, achieved, self.worst_lag, self.overruns, self.points, self.tolerance)
