"""Layer 4: running a :class:`~ehss_fmi.master.system.System` (life cycle and loops)."""

from __future__ import annotations

import logging
import time as _clock
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from . import capabilities
from .dependencies import Dependencies, analyze
from .errors import (
    AlgebraicLoopError,
    FmuCallError,
    FmuLoadError,
    ParameterRejectedError,
    Problem,
    StepDiscarded,
    SystemConsistencyError,
    TerminationRequested,
)
from .experiment import Algorithm, Experiment
from .fmi import FmuDescription, FmuInstance, open_fmu
from .observers import Observer, ObserverBinding
from .schedule import PlanBuilder, Plans, Unit
from .system import System, VariableRef
from .variable_step import VariableStepper

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Outcome:
    """How a run ended. ``time`` is the last consistent communication point (s)."""

    completed: bool
    time: float
    steps: int
    message: str | None = None
    wall_time: float = 0.0
    rejected_steps: int = 0


class Execution:
    """One run of a system; a context manager that always frees every FMU.

    ``with Execution(system, experiment, observers) as run: outcome = run.run()``
    validates (all problems at once), instantiates and initializes on entry and
    terminates/frees all FMUs and their extraction directories on exit, also
    when an error is raised.
    """

    def __init__(self, system: System, experiment: Experiment, observers: Sequence[Observer] = ()) -> None:
        self.system = system
        self.experiment = experiment
        self.observers = tuple(observers)
        self.instances: list[FmuInstance] = []
        self.units: list[Unit] = []
        self.values = np.zeros(0)
        self.index: dict[VariableRef, int] = {}
        self._plans: Plans | None = None
        self._initialized = False
        self._ran = False

    # -- context manager
    def __enter__(self) -> Execution:
        try:
            self.open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # -- set-up
    def open(self) -> None:
        """Validate, instantiate, set parameters and initialize (dependency order)."""
        descriptions = self._validate()
        observed = [ref for obs in self.observers for ref in obs.variables()]
        self.dependencies = analyze([c.name for c in self.system.components], self.system.connections,
                                    descriptions, observed)
        if self.experiment.loop_solver.max_iterations == 0 and self.dependencies.loops:
            loop = self.dependencies.loops[0]
            raise AlgebraicLoopError(loop.variables, "algebraic loop not allowed (loop_solver.max_iterations = 0)")
        self._layout(descriptions)
        self._instantiate(descriptions)
        self._plans = self._build_plans()
        self._initialize()

    def _validate(self) -> dict[str, FmuDescription]:
        errors, _warnings = self.system.problems()
        errors += self._experiment_problems()
        if errors:
            raise SystemConsistencyError(errors)
        self.system.validate()  # logs the warnings
        return {c.name: self.system.description(c.name) for c in self.system.components}

    def _experiment_problems(self) -> list[Problem]:
        names = [c.name for c in self.system.components]
        problems: list[Problem] = []
        order = self.experiment.order
        if order is not None:
            for i, name in enumerate(order):
                if name not in names:
                    problems.append(Problem(f"experiment.order[{i}]", f"unknown component {name!r}"))
                elif order.index(name) != i:
                    problems.append(Problem(f"experiment.order[{i}]", f"component {name!r} listed twice"))
            missing = [n for n in names if n not in order]
            if missing:
                problems.append(Problem("experiment.order", f"missing component(s) {', '.join(missing)}"))
        for i, obs in enumerate(self.observers):
            for j, ref in enumerate(obs.variables()):
                problems += self._readable(ref, f"observers[{i}].variables[{j}]")
        if self.experiment.algorithm is Algorithm.VARIABLE_STEP:
            problems += self._variable_step_problems()
        problems += capabilities.experiment_problems(
            self.system.components, self.system.describe_or_error,
            self.experiment.algorithm is Algorithm.VARIABLE_STEP, self.experiment.steps)
        return problems

    def _readable(self, ref: VariableRef, path: str) -> list[Problem]:
        try:
            desc = self.system.description(ref.component)
        except KeyError:
            return [Problem(path, f"unknown component {ref.component!r} in {ref}")]
        except FmuLoadError:  # reported under components.<name>.fmu
            return []
        var = desc.variables.get(ref.name)
        if var is None:
            return [Problem(path, f"component {ref.component!r} has no variable {ref.name!r}")]
        if not var.is_real:
            return [Problem(path, f"{ref} is {var.type}; only Real/Float64 can be observed")]
        return []

    def _variable_step_problems(self) -> list[Problem]:
        problems = []
        for comp in self.system.components:
            if comp.step_multiple != 1:
                problems.append(Problem(f"components.{comp.name}.step_multiple", "multi-rate is not supported with variable-step"))
        for i, ref in enumerate(self.experiment.step_control.outputs):
            problems += self._readable(ref, f"experiment.step_control.outputs[{i}]")
        return problems

    def _read_lists(self, descriptions: dict[str, FmuDescription]) -> dict[str, list[str]]:
        reads: dict[str, list[str]] = {c.name: [] for c in self.system.components}
        wanted = [c.source for c in self.system.connections]
        wanted += [ref for obs in self.observers for ref in obs.variables()]
        if self.experiment.algorithm is Algorithm.VARIABLE_STEP:
            wanted += list(self.experiment.step_control.outputs)
        for ref in wanted:
            if ref.name not in reads[ref.component]:
                reads[ref.component].append(ref.name)
        return reads

    def _layout(self, descriptions: dict[str, FmuDescription]) -> None:
        reads = self._read_lists(descriptions)
        position = 0
        self._slices: dict[str, tuple[int, int]] = {}
        for comp in self.system.components:
            names = reads[comp.name]
            self._slices[comp.name] = (position, position + len(names))
            for k, name in enumerate(names):
                self.index[VariableRef(comp.name, name)] = position + k
            position += len(names)
        self.values = np.zeros(position)
        self._reads = reads

    def _instantiate(self, descriptions: dict[str, FmuDescription]) -> None:
        self._converted = self.system.converted_connections()  # unit conversions, once
        for i, comp in enumerate(self.system.components):
            desc = descriptions[comp.name]
            instance = open_fmu(desc, comp.name)
            self.instances.append(instance)
            self.units.append(self._unit(i, comp.name, comp.step_multiple, instance, desc))

    def _unit(self, i: int, name: str, k: int, instance: FmuInstance, desc: FmuDescription) -> Unit:
        incoming = [c for c in self._converted if c.target.component == name]
        start, stop = self._slices[name]
        source = np.array([self.index[c.source] for c in incoming], dtype=np.intp)
        in_values = np.zeros(len(incoming))
        converts = any(c.converts for c in incoming)
        scale = np.array([c.scale for c in incoming]) if converts else None
        offset = np.array([c.offset for c in incoming]) if converts else None
        instance.configure_io(
            [desc.variables[c.target.name].value_reference for c in incoming],
            in_values,
            [desc.variables[v].value_reference for v in self._reads[name]],
            self.values[start:stop],
        )
        names = [c.name for c in self.system.components]
        drivers = frozenset(names.index(c.source.component) for c in incoming)
        return Unit(i, name, k, instance, self.values, start, stop, source, in_values, scale, offset,
                    self.dependencies.feedthrough[name], drivers, self.dependencies.reread[name])

    def _build_plans(self) -> Plans:
        exp = self.experiment
        builder = PlanBuilder(self.units, self.dependencies.groups, exp.loop_solver, exp.step, exp.start, exp.steps)
        if exp.algorithm is Algorithm.GAUSS_SEIDEL:
            return builder.gauss_seidel(exp.order or self.dependencies.order)
        if exp.algorithm is Algorithm.JACOBI_DELAYED:
            return builder.jacobi_delayed()
        return builder.jacobi()

    def _initialize(self) -> None:
        exp = self.experiment
        for comp, instance in zip(self.system.components, self.instances):
            self._set_parameters(comp.name, comp.parameters or {}, instance)
        for comp, instance in zip(self.system.components, self.instances):
            self._guard_parameters(comp.name, comp.parameters or {}, lambda i=instance: i.enter_initialization(exp.start, exp.stop, exp.tolerance))
        self._exchange_all(exp.start)
        for comp, instance in zip(self.system.components, self.instances):
            self._guard_parameters(comp.name, comp.parameters or {}, instance.exit_initialization)
        self._initialized = True
        self._exchange_all(exp.start)
        binding = ObserverBinding(self.values, dict(self.index), exp)
        for obs in self.observers:
            obs.start(binding)
            obs.observe(0, exp.start)

    def _set_parameters(self, name: str, parameters: dict, instance: FmuInstance) -> None:
        for pname, value in parameters.items():
            try:
                instance.set_value(pname, value)
            except FmuCallError as exc:
                raise ParameterRejectedError(name, exc.function, exc.status, exc.time, exc.log,
                                             f"rejected parameter {pname} = {value!r}") from exc

    @staticmethod
    def _guard_parameters(name: str, parameters: dict, call: object) -> None:
        try:
            call()  # type: ignore[operator]
        except FmuCallError as exc:
            if not parameters:
                raise
            listed = ", ".join(f"{k} = {v!r}" for k, v in parameters.items())
            raise ParameterRejectedError(name, exc.function, exc.status, exc.time, exc.log,
                                         f"initialization failed with parameters {listed}") from exc

    def _exchange_all(self, t: float) -> None:
        assert self._plans is not None
        for op in self._plans.full_exchange:
            op(t)

    # -- running
    def run(self) -> Outcome:
        """Step from start to stop. Discard/termination requests stop cleanly.

        Returns an :class:`Outcome`; fmi2Error/fmi2Fatal raise
        :class:`~ehss_fmi.master.errors.FmuCallError` (leave the ``with`` block
        to free the FMUs).
        """
        if not self._initialized or self._ran:
            raise RuntimeError("run() needs a freshly opened execution (use 'with Execution(...)')")
        self._ran = True
        began = _clock.perf_counter()
        if self.experiment.algorithm is Algorithm.VARIABLE_STEP:
            outcome = self._run_variable()
        else:
            outcome = self._run_fixed()
        outcome = Outcome(outcome.completed, outcome.time, outcome.steps, outcome.message,
                          _clock.perf_counter() - began, outcome.rejected_steps)
        for obs in self.observers:
            obs.finish(outcome.steps, outcome.time)
        if outcome.message:
            _LOG.warning("simulation stopped early: %s", outcome.message)
        return outcome

    def _run_fixed(self) -> Outcome:
        exp = self.experiment
        plans = self._plans
        assert plans is not None
        steps, exchanges = plans.steps, plans.exchanges
        final = plans.final_exchange or plans.full_exchange
        phases = plans.phases
        t0, h, total = exp.start, exp.step, exp.steps
        observers = self.observers
        n = 0
        try:
            for n in range(total):
                t = t0 + n * h
                for op in steps[n % phases]:
                    op(t)
                m = n + 1
                t = t0 + m * h
                for op in exchanges[m % phases] if m < total else final:
                    op(t)
                for obs in observers:
                    obs.observe(m, t)
        except (StepDiscarded, TerminationRequested) as stop:
            return Outcome(False, t0 + n * h, n, str(stop))
        return Outcome(True, t0 + total * h, total)

    def _run_variable(self) -> Outcome:
        exp = self.experiment
        stepper = VariableStepper(self.units, self.values, self._plans.full_exchange, exp, self.index)  # type: ignore[union-attr]
        n = 0
        try:
            for n in range(exp.steps):
                stepper.advance_interval(exp.time(n), exp.time(n + 1))
                for obs in self.observers:
                    obs.observe(n + 1, exp.time(n + 1))
        except TerminationRequested as stop:
            return Outcome(False, exp.time(n), n, str(stop), rejected_steps=stepper.rejected)
        return Outcome(True, exp.stop, exp.steps, rejected_steps=stepper.rejected)

    # -- tear-down
    def close(self) -> None:
        """Terminate (when initialized and healthy) and free every FMU; idempotent."""
        instances, self.instances = self.instances, []
        first_error: BaseException | None = None
        for instance in instances:
            try:
                if self._initialized:
                    instance.terminate()
            except FmuCallError as exc:
                first_error = first_error or exc
            finally:
                instance.close()
        self._closed_instances = tuple(instances)
        self._initialized = False
        if first_error is not None:
            _LOG.error("terminate failed: %s", first_error)

    @property
    def closed_instances(self) -> tuple[FmuInstance, ...]:
        """Instances freed by :meth:`close` (for diagnostics and tests)."""
        return getattr(self, "_closed_instances", ())


def simulate(system: System, experiment: Experiment, observers: Sequence[Observer] = ()) -> Outcome:
    """Validate, initialize, run and free: ``with Execution(...) as e: return e.run()``."""
    with Execution(system, experiment, observers) as execution:
        return execution.run()


__all__ = ["Dependencies", "Execution", "Outcome", "simulate"]
