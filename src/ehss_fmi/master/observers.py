"""Layer 4: observers (recording, progress), kept apart from the algorithm.

An observer declares the variables it reads; the execution includes them in
the per-FMU get calls and calls :meth:`Observer.observe` at every
communication point ``t_n`` after the exchange, when all values are
consistent. Observers read values, never write them.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from .errors import DefinitionError
from .experiment import Experiment, steps_in
from .schedule import ctypes_view
from .system import VariableRef


@dataclass(frozen=True)
class ObserverBinding:
    """What an observer gets at the start: the value vector and where each variable lives."""

    values: np.ndarray
    index: Mapping[VariableRef, int]
    experiment: Experiment


class Observer(Protocol):
    """Interface of every observer."""

    def variables(self) -> tuple[VariableRef, ...]:
        """Variables this observer reads."""

    def start(self, binding: ObserverBinding) -> None:
        """Called once after initialization, before ``observe(0, start)``."""

    def observe(self, n: int, t: float) -> None:
        """Called at communication point ``n`` (time ``t`` in s)."""

    def finish(self, n: int, t: float) -> None:
        """Called once with the last communication point reached."""


class Recorder:
    """Stores chosen variables every ``interval`` seconds (a multiple of the step).

    The result is a numpy structured array with a ``time`` column first and one
    ``component.variable`` column per variable, as ``fmpy.util.plot_result``
    and ``fmpy.util.write_csv`` expect. Storage is preallocated at start; the
    final point is always recorded.
    """

    def __init__(self, variables: Sequence[VariableRef | str], interval: float | None = None) -> None:
        self._variables = tuple(VariableRef.parse(v) for v in variables)
        if len(set(self._variables)) != len(self._variables):
            raise DefinitionError("recorder: a variable is listed twice")
        if interval is not None and not interval > 0:
            raise DefinitionError(f"recorder interval = {interval!r}: must be > 0")
        self._interval = interval
        self._names = ["time"] + [str(v) for v in self._variables]
        self._data = np.zeros((0, len(self._names)))
        self._rows = 0
        self._every = 1
        self._last = 0

    def variables(self) -> tuple[VariableRef, ...]:
        return self._variables

    def start(self, binding: ObserverBinding) -> None:
        exp = binding.experiment
        self._every = 1 if self._interval is None else steps_in(self._interval, exp.step, "recorder interval")
        self._last = exp.steps
        rows = self._last // self._every + 1 + (1 if self._last % self._every else 0)
        self._data = np.full((rows, len(self._names)), np.nan)
        # element-wise copies through ctypes views: no numpy scalars per sample
        self._flat = ctypes_view(self._data)
        self._values = ctypes_view(binding.values)
        self._columns = tuple((j + 1, binding.index[v]) for j, v in enumerate(self._variables))
        self._width = len(self._names)
        self._rows = 0

    def observe(self, n: int, t: float) -> None:
        if n % self._every == 0 or n == self._last:
            flat, values = self._flat, self._values
            base = self._rows * self._width
            flat[base] = t
            for column, i in self._columns:
                flat[base + column] = values[i]
            self._rows += 1

    def finish(self, n: int, t: float) -> None:
        """Nothing to do; :attr:`result` exposes the rows recorded so far."""

    @property
    def interval_steps(self) -> int:
        """Output interval in communication steps (valid after start)."""
        return self._every

    @property
    def result(self) -> np.ndarray:
        """Recorded rows as a structured array (``time`` first)."""
        dtype = np.dtype([(name, np.float64) for name in self._names])
        block = np.ascontiguousarray(self._data[: self._rows])
        return block.view(dtype).reshape(self._rows)

    def write_csv(self, path: str | Path) -> Path:
        """Write the result as CSV atomically (temp file in the same folder, then rename)."""
        target = Path(path)
        header = ",".join(f'"{n}"' for n in self._names)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as handle:
                np.savetxt(handle, self._data[: self._rows], delimiter=",", header=header, comments="", fmt="%.17g")
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return target


class ProgressReporter:
    """Calls ``callback(t, fraction)`` about ``updates`` times per run (t in s).

    The CLI wraps a tqdm bar around the callback. ``fraction`` is in [0, 1].
    """

    def __init__(self, callback: Callable[[float, float], None], updates: int = 100) -> None:
        if updates < 1:
            raise DefinitionError(f"updates = {updates!r}: must be >= 1")
        self._callback = callback
        self._updates = updates
        self._every = 1
        self._total = 1

    def variables(self) -> tuple[VariableRef, ...]:
        return ()

    def start(self, binding: ObserverBinding) -> None:
        self._total = binding.experiment.steps
        self._every = max(1, self._total // self._updates)

    def observe(self, n: int, t: float) -> None:
        if n % self._every == 0:
            self._callback(t, n / self._total)

    def finish(self, n: int, t: float) -> None:
        if n % self._every != 0:
            self._callback(t, n / self._total)
