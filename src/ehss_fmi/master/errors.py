"""Exception classes of the co-simulation master (layers 3 and 4)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Problem:
    """One located problem of a system definition.

    ``path`` names the offending item the way the user wrote it, e.g.
    ``connections[2].target`` or ``components.plant.parameters.m``.
    """

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class MasterError(Exception):
    """Base class of every error raised by ``ehss_fmi.master``."""


class DefinitionError(MasterError, ValueError):
    """A malformed definition object (bad value of a single field)."""


class _ProblemList(MasterError):
    """An error that carries every located problem found at once."""

    def __init__(self, problems: Iterable[Problem], headline: str) -> None:
        self.problems: tuple[Problem, ...] = tuple(problems)
        if len(self.problems) == 1:  # one problem, one line
            super().__init__(f"{headline}: {self.problems[0]}")
            return
        lines = [f"{headline} ({len(self.problems)} problems):"]
        lines.extend(f"  {p}" for p in self.problems)
        super().__init__("\n".join(lines))


class SystemConsistencyError(_ProblemList):
    """The parts of a system do not fit together (raised by ``validate()``)."""

    def __init__(self, problems: Iterable[Problem]) -> None:
        super().__init__(problems, "inconsistent co-simulation system")


class FmuLoadError(MasterError):
    """An FMU file cannot be used (missing, not a zip, no co-simulation, ...)."""

    def __init__(self, path: object, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class FmuCallError(MasterError):
    """An FMI function returned fmi2Error/fmi2Fatal (or fmi3 equivalent)."""

    def __init__(
        self,
        component: str,
        function: str,
        status: int,
        time: float | None,
        log: Sequence[str],
        detail: str = "",
    ) -> None:
        self.component = component
        self.function = function
        self.status = status
        self.time = time
        self.log = tuple(log)
        super().__init__(self._compose(detail))

    def _compose(self, detail: str) -> str:
        label = _STATUS_LABELS.get(self.status, f"status {self.status}")
        when = "" if self.time is None else f" at t={self.time:.12g} s"
        text = f"component '{self.component}': {self.function} returned {label}{when}"
        if detail:
            text += f" ({detail})"
        if self.log:
            text += "; last FMU log messages:\n" + "\n".join(
                f"    {line}" for line in self.log
            )
        else:
            text += "; the FMU logged no message"
        return text


class ParameterRejectedError(FmuCallError):
    """The FMU refused a parameter value while it was being initialized."""


class StepDiscarded(MasterError):
    """fmi2Discard from ``doStep``: the step was not completed."""

    def __init__(self, component: str, function: str, time: float, log: Sequence[str]):
        self.component = component
        self.function = function
        self.time = time
        self.log = tuple(log)
        last = f": {self.log[-1]}" if self.log else ""
        super().__init__(
            f"component '{component}' discarded {function} at t={time:.12g} s{last}"
        )


class TerminationRequested(MasterError):
    """An FMI 3 FMU set terminateSimulation in ``fmi3DoStep``."""

    def __init__(self, component: str, time: float) -> None:
        self.component = component
        self.time = time
        super().__init__(
            f"component '{component}' requested termination at t={time:.12g} s"
        )


class AlgebraicLoopError(MasterError):
    """An algebraic loop was not solved (not allowed, or did not converge)."""

    def __init__(self, variables: Sequence[str], reason: str) -> None:
        self.variables = tuple(variables)
        super().__init__(f"algebraic loop over {', '.join(self.variables)}: {reason}")


class StepSizeTooSmall(MasterError):
    """Variable-step control needed a step below the configured minimum."""


_STATUS_LABELS = {1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}
