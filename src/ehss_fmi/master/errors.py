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
        self.detail = detail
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
    """An FMU asked to end the run: FMI 2.0 ``fmi2Discard`` from ``fmi2DoStep`` with
    ``fmi2Terminated`` true, FMI 3.0 ``terminateSimulation``. ``time``: where it stopped (s)."""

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


class FmuCrashed(MasterError):
    """The process of an isolated FMU died (a signal such as SIGSEGV, or an exit) while
    it executed ``function`` for component ``component`` at ``time`` (s; None before the
    first communication point). ``signal``: the signal number that ended it, else None
    and ``exit_code`` holds its exit status. ``reached``: the last communication point
    (s) the run completed, set by the master; ``partial``: where the run's partial
    results were written (set by :func:`ehss_fmi.run.run_scenario`). One line.
    """

    def __init__(self, component: str, function: str, time: float | None, signal: int | None,
                 exit_code: int | None) -> None:
        self.component = component
        self.function = function
        self.time = time
        self.signal = signal
        self.exit_code = exit_code
        self.reached: float | None = None
        self.steps: int | None = None
        self.partial: str | None = None
        super().__init__(component, function, time, signal, exit_code)

    @property
    def cause(self) -> str:
        """``SIGSEGV`` (the signal's name), or ``exit status 3``."""
        if self.signal is not None:
            import signal as _signal

            try:
                return _signal.Signals(self.signal).name
            except ValueError:
                return f"signal {self.signal}"
        return f"exit status {self.exit_code}"

    def __str__(self) -> str:
        """As the supervisor says it of an FMU that crashed the command's own process
        (:meth:`ehss_fmi.supervision.Abort.cause`), its process named: ``component plant
        crashed its isolated process in fmi2DoStep at t = 0.03 s: SIGSEGV (segmentation
        fault)``, or ``... ended its isolated process ...: exit status 3 (exit() called
        before the work was done)``."""
        from ..supervision import describe_death

        when = "" if self.time is None else f" at t = {self.time:.12g} s"
        verb, how = describe_death(self.signal, self.exit_code)
        text = f"component {self.component} {verb} its isolated process in {self.function}{when}: {how}"
        if self.partial is not None:
            text += f"; partial results up to t = {self.reached:.12g} s in {self.partial}"
        return text


class StepSizeTooSmall(MasterError):
    """Variable-step control needed a step below the configured minimum."""


_STATUS_LABELS = {1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}
