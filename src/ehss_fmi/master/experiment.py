"""Layer 4: experiment settings (time grid, algorithm, loop and step control)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .errors import DefinitionError

if TYPE_CHECKING:
    from .system import VariableRef

GRID_TOLERANCE = 1e-9
"""Relative tolerance when checking that an interval is an integer number of steps."""


class Algorithm(enum.Enum):
    """Co-simulation stepping algorithm (see docs/master.md for the semantics)."""

    GAUSS_SEIDEL = "gauss-seidel"
    JACOBI = "jacobi"
    JACOBI_DELAYED = "jacobi-delayed"
    """Jacobi without resolving direct feedthrough in the exchange: after a step every
    output is read, then every input written, so a feedthrough path (controller u from
    plant x) reaches its target one communication step late. Offered to reproduce masters
    that work this way (ecos, for example); not recommended for feedback loops."""
    VARIABLE_STEP = "variable-step"


def _finite(label: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DefinitionError(f"{label} = {value!r}: must be a finite number")
    return float(value)


MAX_STEPS = 10**9
"""Most communication steps (or output rows) one run may have: at a few microseconds per
step and FMU, 1e9 steps already take hours; more is a mistyped step size."""


class StepLimitError(DefinitionError):
    """An interval that would need more than :data:`MAX_STEPS` steps (refused up front)."""


def steps_in(span: float, step: float, label: str) -> int:
    """The integer ``n`` with ``span == n * step``; raise :class:`DefinitionError` otherwise
    (:class:`StepLimitError` above :data:`MAX_STEPS`)."""
    ratio = span / step if step > 0 else math.inf
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        raise StepLimitError(
            f"{label}: {span!r} s in steps of {step!r} s is {ratio:.3g} steps, more than the limit of "
            f"{MAX_STEPS:.0e}; use a larger step")
    n = round(ratio)
    if n < 1 or abs(n * step - span) > GRID_TOLERANCE * max(abs(span), step):
        raise DefinitionError(f"{label}: {span!r} s is not a positive integer multiple of {step!r} s")
    return n


@dataclass(frozen=True)
class LoopSolver:
    """Fixed-point iteration for algebraic loops among direct-feedthrough variables.

    Converged when every loop output changes by at most
    ``abs_tolerance + rel_tolerance * |y|`` between two sweeps.
    ``max_iterations = 0`` forbids loops: they are reported instead.
    """

    max_iterations: int = 50
    rel_tolerance: float = 1e-10
    abs_tolerance: float = 1e-12

    def __post_init__(self) -> None:
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, int) or self.max_iterations < 0:
            raise DefinitionError(f"max_iterations = {self.max_iterations!r}: must be an integer >= 0")
        for label in ("rel_tolerance", "abs_tolerance"):
            if _finite(label, getattr(self, label)) < 0:
                raise DefinitionError(f"{label} = {getattr(self, label)!r}: must be >= 0")


@dataclass(frozen=True)
class StepControl:
    """Step-doubling error control for :attr:`Algorithm.VARIABLE_STEP`.

    The error of a step H is estimated by comparing one step H with two steps
    H/2 on ``outputs`` (empty: every connected output), scaled by
    ``abs_tolerance + rel_tolerance * |y|``; a step is accepted when that
    scaled error is <= 1. Step sizes in s; the communication step of the
    experiment is the largest step.
    """

    rel_tolerance: float = 1e-4
    abs_tolerance: float = 1e-8
    min_step: float = 1e-12
    outputs: tuple[VariableRef, ...] = ()
    safety: float = 0.9
    max_growth: float = 2.0
    min_shrink: float = 0.2

    def __post_init__(self) -> None:
        outputs = tuple(self.outputs)
        if outputs:  # imported here: the CLI reads Algorithm without FMPy (ehss_fmi.master)
            from .system import VariableRef

            outputs = tuple(VariableRef.parse(o) for o in outputs)
        object.__setattr__(self, "outputs", outputs)
        for label in ("rel_tolerance", "abs_tolerance", "min_step", "safety", "max_growth", "min_shrink"):
            if _finite(label, getattr(self, label)) < 0:
                raise DefinitionError(f"{label} = {getattr(self, label)!r}: must be >= 0")
        if self.rel_tolerance == 0 and self.abs_tolerance == 0:
            raise DefinitionError("rel_tolerance and abs_tolerance cannot both be 0")
        if not 0 < self.min_shrink < 1 or self.max_growth < 1 or not 0 < self.safety <= 1:
            raise DefinitionError("need 0 < min_shrink < 1, max_growth >= 1 and 0 < safety <= 1")


@dataclass(frozen=True)
class Experiment:
    """Time grid and algorithm of one run. Times in s.

    Communication points are ``t_n = start + n * step`` for
    ``n = 0 .. steps`` (computed, never accumulated). ``order`` fixes the
    Gauss-Seidel order (component names); ``None`` derives it from the
    dependencies.
    """

    stop: float
    step: float
    start: float = 0.0
    algorithm: Algorithm = Algorithm.GAUSS_SEIDEL
    order: tuple[str, ...] | None = None
    loop_solver: LoopSolver = LoopSolver()
    step_control: StepControl = StepControl()
    tolerance: float | None = None

    def __post_init__(self) -> None:
        start = _finite("start", self.start)
        stop = _finite("stop", self.stop)
        step = _finite("step", self.step)
        if step <= 0:
            raise DefinitionError(f"step = {self.step!r}: must be > 0")
        if stop <= start:
            raise DefinitionError(f"stop = {self.stop!r}: must be > start = {self.start!r}")
        if not isinstance(self.algorithm, Algorithm):
            hint = next((f" (Algorithm.{a.name} is {a.value!r})" for a in Algorithm if a.value == self.algorithm), "")
            raise DefinitionError(f"algorithm = {self.algorithm!r}: must be an ehss_fmi.master.Algorithm, "
                                  f"one of {', '.join('Algorithm.' + a.name for a in Algorithm)}{hint}")
        if self.order is not None:
            object.__setattr__(self, "order", tuple(self.order))
        if self.tolerance is not None and _finite("tolerance", self.tolerance) <= 0:
            raise DefinitionError(f"tolerance = {self.tolerance!r}: must be > 0")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "stop", stop)
        object.__setattr__(self, "step", step)
        steps_in(stop - start, step, "stop - start")

    @property
    def steps(self) -> int:
        """Number of communication steps ``N`` (``stop == start + N * step``)."""
        return steps_in(self.stop - self.start, self.step, "stop - start")

    def time(self, n: int) -> float:
        """Communication point ``t_n = start + n * step`` in s; ``t_N`` is ``stop`` itself
        (``start + N * step`` can differ from it by an ulp)."""
        t = self.start + n * self.step
        return self.stop if n >= 1 and abs(t - self.stop) <= GRID_TOLERANCE * max(abs(self.stop), self.step) else t
