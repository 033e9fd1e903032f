"""Co-simulation master on FMPy (layers 3-4).

Public API::

    from ehss_fmi.master import (System, Component, Connection, VariableRef,
                                 Experiment, Algorithm, Execution, simulate,
                                 Recorder, ProgressReporter)

See ``docs/master.md`` for the stepping semantics.

The names are imported from their submodules when first used (PEP 562), so that a
process that only needs a light part (the command line's ``Algorithm`` choices, the
error classes) does not import FMPy and numpy: ``ehss-fmi run`` parses its arguments in
a process that only waits for the supervised child doing the run, and that process
no longer imports (and tears down at exit) the whole master.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names as static checkers and readers see them
    from .actions import Action, ActionKind, Noise, Ramp
    from .dependencies import Dependencies, Group, analyze
    from .errors import (AlgebraicLoopError, DefinitionError, FmuCallError, FmuCrashed, FmuLoadError,
                         MasterError, ParameterRejectedError, Problem, StepDiscarded, StepSizeTooSmall,
                         SystemConsistencyError, TerminationRequested)
    from .execution import Execution, Outcome, simulate
    from .experiment import Algorithm, Experiment, LoopSolver, StepControl
    from .fmi import FmuDescription, FmuInstance, LogMessage, VariableInfo, describe_fmu, open_fmu
    from .isolation import IsolatedFmu, open_isolated_fmu
    from .observers import (Observer, ObserverBinding, ProgressReporter, Recorder, ResultFormat,
                            ResultNotInMemory, ResultTooLarge)
    from .pacing import PacingReport
    from .system import Component, Connection, System, UnconnectedInput, ValidationReport, VariableRef

_EXPORTS: dict[str, tuple[str, ...]] = {
    "actions": ("Action", "ActionKind", "Noise", "Ramp"),
    "dependencies": ("Dependencies", "Group", "analyze"),
    "errors": ("AlgebraicLoopError", "DefinitionError", "FmuCallError", "FmuCrashed", "FmuLoadError",
               "MasterError", "ParameterRejectedError", "Problem", "StepDiscarded", "StepSizeTooSmall",
               "SystemConsistencyError", "TerminationRequested"),
    "execution": ("Execution", "Outcome", "simulate"),
    "experiment": ("Algorithm", "Experiment", "LoopSolver", "StepControl"),
    "fmi": ("FmuDescription", "FmuInstance", "LogMessage", "VariableInfo", "describe_fmu", "open_fmu"),
    "isolation": ("IsolatedFmu", "open_isolated_fmu"),
    "pacing": ("PacingReport",),
    "observers": ("Observer", "ObserverBinding", "ProgressReporter", "Recorder", "ResultFormat",
                  "ResultNotInMemory", "ResultTooLarge"),
    "system": ("Component", "Connection", "System", "UnconnectedInput", "ValidationReport", "VariableRef"),
}
"""Submodule -> the public names it defines."""

_HOME = {name: module for module, names in _EXPORTS.items() for name in names}
_SUBMODULES = frozenset({*_EXPORTS, "capabilities", "isolation_child", "kernel", "schedule", "units",
                         "variable_step"})

__all__ = sorted(_HOME)


def __getattr__(name: str) -> Any:
    """A public name (imported from its submodule) or a submodule, on first use."""
    if name in _HOME:
        value = getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, *_SUBMODULES})
