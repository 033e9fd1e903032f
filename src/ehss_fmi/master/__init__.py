"""Co-simulation master on FMPy (layers 3-4).

Public API::

    from ehss_fmi.master import (System, Component, Connection, VariableRef,
                                 Experiment, Algorithm, Execution, simulate,
                                 Recorder, ProgressReporter)

See ``docs/master.md`` for the stepping semantics.
"""

from .actions import Action, ActionKind, Noise, Ramp
from .dependencies import Dependencies, Group, analyze
from .errors import (
    AlgebraicLoopError,
    DefinitionError,
    FmuCallError,
    FmuCrashed,
    FmuLoadError,
    MasterError,
    ParameterRejectedError,
    Problem,
    StepDiscarded,
    StepSizeTooSmall,
    SystemConsistencyError,
    TerminationRequested,
)
from .execution import Execution, Outcome, simulate
from .experiment import Algorithm, Experiment, LoopSolver, StepControl
from .fmi import FmuDescription, FmuInstance, LogMessage, VariableInfo, describe_fmu, open_fmu
from .isolation import IsolatedFmu, open_isolated_fmu
from .pacing import PacingReport
from .observers import (Observer, ObserverBinding, ProgressReporter, Recorder, ResultFormat, ResultNotInMemory,
                        ResultTooLarge)
from .system import Component, Connection, System, UnconnectedInput, ValidationReport, VariableRef

__all__ = [
    "Action",
    "ActionKind",
    "Noise",
    "PacingReport",
    "Ramp",
    "AlgebraicLoopError",
    "Algorithm",
    "Component",
    "Connection",
    "DefinitionError",
    "Dependencies",
    "Execution",
    "Experiment",
    "FmuCallError",
    "FmuCrashed",
    "FmuDescription",
    "FmuInstance",
    "IsolatedFmu",
    "FmuLoadError",
    "Group",
    "LogMessage",
    "LoopSolver",
    "MasterError",
    "Observer",
    "ObserverBinding",
    "Outcome",
    "ParameterRejectedError",
    "Problem",
    "ProgressReporter",
    "Recorder",
    "ResultFormat",
    "ResultNotInMemory",
    "ResultTooLarge",
    "StepControl",
    "StepDiscarded",
    "StepSizeTooSmall",
    "System",
    "SystemConsistencyError",
    "TerminationRequested",
    "UnconnectedInput",
    "ValidationReport",
    "VariableInfo",
    "VariableRef",
    "analyze",
    "describe_fmu",
    "open_fmu",
    "open_isolated_fmu",
    "simulate",
]
