"""Layer 4: running a :class:`~ehss_fmi.master.system.System` (life cycle and loops)."""

from __future__ import annotations

import logging
import math
import time as _clock
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import interrupts
from . import capabilities, kernel
from .actions import Action, ActionPlan, Noise, action_problems
from .dependencies import Dependencies, analyze
from .errors import (
    AlgebraicLoopError,
    FmuCallError,
    FmuCrashed,
    FmuLoadError,
    ParameterRejectedError,
    Problem,
    StepDiscarded,
    SystemConsistencyError,
    TerminationRequested,
)
from .experiment import Algorithm, Experiment
from .fmi import Channel, FmiType, FmuDescription, FmuInstance, Kind, VariableInfo, open_fmu
from .observers import Observer, ObserverBinding
from .schedule import Feed, Override, PlanBuilder, Plans, Slot, Unit
from .system import System, VariableRef, resolve

if TYPE_CHECKING:  # imported where used: isolation, pacing and variable steps are options
    from .isolation import IsolatedFmu
    from .pacing import PacingReport

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Outcome:
    """How a run ended. ``time`` is the last consistent communication point (s).

    A run that an FMU asked to end (:class:`~ehss_fmi.master.errors.TerminationRequested`)
    is ``completed``, at the time that FMU reached; ``terminated_by`` names it and
    ``message`` says so."""

    completed: bool
    time: float
    steps: int
    message: str | None = None
    wall_time: float = 0.0
    rejected_steps: int = 0
    pacing: PacingReport | None = None
    """How a run paced to the wall clock kept up (None: not paced)."""
    terminated_by: str | None = None


class Execution:
    """One run of a system; a context manager that always frees every FMU.

    ``with Execution(system, experiment, observers) as run: outcome = run.run()``
    validates (all problems at once), instantiates and initializes on entry and
    terminates/frees all FMUs and their extraction directories on exit, also
    when an error is raised.

    ``actions`` and ``noise`` (:mod:`ehss_fmi.master.actions`) are applied at their
    communication points; ``realtime`` (a factor, 1.0 = wall clock) paces the
    communication points to the wall clock (:mod:`ehss_fmi.master.pacing`).
    """

    def __init__(self, system: System, experiment: Experiment, observers: Sequence[Observer] = (),
                 actions: Sequence[Action] = (), noise: Sequence[Noise] = (),
                 realtime: float | None = None) -> None:
        self.system = system
        self.experiment = experiment
        self.actions = tuple(actions)
        self.noise = tuple(noise)
        self.pacer = None
        if realtime is not None:
            from .pacing import Pacer

            self.pacer = Pacer(realtime, experiment)
        self.observers = tuple(observers) + ((self.pacer,) if self.pacer is not None else ())
        self.action_plan: ActionPlan | None = None
        self.instances: list[FmuInstance | IsolatedFmu] = []
        self.units: list[Unit] = []
        self.values = np.zeros(0)
        self.index: dict[VariableRef, int] = {}
        self._plans: Plans | None = None
        self._initialized = False
        self._ran = False
        self._outcome: Outcome | None = None
        self.crash: FmuCrashed | None = None
        """An isolated FMU's process that died in terminate or freeInstance (raised on leaving ``with``)."""
        self.native_loop = False
        """Whether the fixed-step loop ran in C (:class:`ehss_fmi.master.kernel.NativeLoop`)."""

    # -- context manager
    def __enter__(self) -> Execution:
        # SIGINT/SIGTERM are only recorded while FMUs exist (ehss_fmi.interrupts); the
        # loops stop at the next communication point.
        self._deferral = interrupts.deferred()
        self._deferral.__enter__()
        try:
            self.open()
        except BaseException as error:
            self.close()
            self._deferral.__exit__(type(error), error, error.__traceback__)
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        try:
            self.close()
        finally:
            self._deferral.__exit__(exc_type, exc, tb)
        crash, self.crash = self.crash, None
        if crash is not None:
            if exc is not None:  # the error in flight says more; the crash is logged
                _LOG.warning("%s", crash)
                return
            if self._outcome is not None:  # the run was over: every point is recorded
                crash.reached, crash.steps = self._outcome.time, self._outcome.steps
            raise crash

    # -- set-up
    def open(self) -> None:
        """Validate, instantiate, set parameters and initialize (dependency order)."""
        descriptions = self._validate()
        if self.actions or self.noise:
            self.action_plan = ActionPlan(self.actions, self.noise, self.system, self.experiment)
        actuated = self.action_plan.input_targets if self.action_plan is not None else ()
        observed = [ref for obs in self.observers for ref in obs.variables()]
        self.dependencies = analyze([c.name for c in self.system.components], self.system.connections,
                                    descriptions, observed, actuated)
        if self.experiment.loop_solver.max_iterations == 0 and self.dependencies.loops:
            loop = self.dependencies.loops[0]
            raise AlgebraicLoopError(loop.variables, "algebraic loop not allowed (loop_solver.max_iterations = 0)")
        self._layout(descriptions)
        self._instantiate(descriptions)
        self._plans = self._build_plans()
        self._initialize()

    def _validate(self) -> dict[str, FmuDescription]:
        errors, warnings = self.system.problems()
        errors += self._experiment_problems()
        errors += action_problems(self.actions, self.noise, self.system, self.experiment)
        if errors:
            raise SystemConsistencyError(errors)
        actuated = {f"components.{z.target.component}.inputs.{z.target.name}" for z in self.actions + self.noise}
        # as System.validate() logs them; an input an action drives is no unconnected input
        self.system.log_warnings(w for w in warnings if w.path not in actuated)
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
        comp = next((c for c in self.system.components if c.name == ref.component), None)
        if comp is None:
            return [Problem(path, f"unknown component {ref.component!r} in {ref}")]
        try:
            desc = self.system.description(ref.component)
        except FmuLoadError:  # reported under components.<name>.fmu
            return []
        found = resolve(desc, ref.name, comp.parameters)
        if found is None:
            return [Problem(path, f"component {ref.component!r} has no variable {ref.name!r}")]
        if isinstance(found, str):
            return [Problem(path, f"{ref}: {found}")]
        if found.type is None:
            return [Problem(path, f"{ref} is a {found.variable.type} variable; the master does not support "
                                  f"{found.variable.type} variables")]
        return []

    def _variable_step_problems(self) -> list[Problem]:
        problems = []
        for comp in self.system.components:
            if comp.step_multiple != 1:
                problems.append(Problem(f"components.{comp.name}.step_multiple", "multi-rate is not supported with variable-step"))
        for i, ref in enumerate(self.experiment.step_control.outputs):
            path = f"experiment.step_control.outputs[{i}]"
            found = self._readable(ref, path)
            problems += found
            if not found and ref.component in {c.name for c in self.system.components}:
                try:
                    var = self.system.resolve(ref)
                except (FmuLoadError, ValueError):
                    continue
                if var.variable.type not in ("Real", "Float64") or var.size != 1:
                    problems.append(Problem(path, f"{ref} is {var.variable.type}"
                                                  f"{' of shape ' + str(var.value_shape) if var.size != 1 else ''}; "
                                                  "the step-size error is estimated on Real/Float64 scalars"))
        return problems

    def _layout(self, descriptions: dict[str, FmuDescription]) -> None:
        """Give every variable read or written a slot in a value store (one per FMI buffer
        type, outputs and inputs apart), grouped per component and FMI type so that each
        component makes one get and one set call per type."""
        system = self.system
        comps = system.components
        targets = {c.target.component: [] for c in system.connections}  # type: dict[str, list[str]]
        for c in system.connections:
            base = system.resolve(c.target).variable.name
            if base not in targets[c.target.component]:
                targets[c.target.component].append(base)
        for ref in self.action_plan.input_targets if self.action_plan is not None else ():
            targets.setdefault(ref.component, [])  # inputs actions drive are sent like connected ones
            if ref.name not in targets[ref.component]:
                targets[ref.component].append(ref.name)
        reads: dict[str, list[str]] = {c.name: [] for c in comps}
        wanted = [c.source for c in system.connections]
        wanted += [ref for obs in self.observers for ref in obs.variables()]
        if self.experiment.algorithm is Algorithm.VARIABLE_STEP:
            wanted += list(self.experiment.step_control.outputs)
        for ref in wanted:
            base = system.resolve(ref).variable.name
            if base in targets.get(ref.component, ()) or base in reads[ref.component]:
                continue  # connected inputs are recorded from what was sent
            reads[ref.component].append(base)
        sizes: dict[tuple[str, str], int] = {}
        groups: list[tuple[str, str, FmiType, list[str], int]] = []  # (component, side, type, names, start)
        for comp in comps:
            desc = descriptions[comp.name]
            for side, names in (("out", reads[comp.name]), ("in", targets.get(comp.name, []))):
                by_function: dict[str, list[str]] = {}
                for name in names:
                    t = desc.variables[name].fmi_type
                    by_function.setdefault(t.set if side == "in" else t.get, []).append(name)  # type: ignore[union-attr]
                for members in by_function.values():
                    t = desc.variables[members[0]].fmi_type
                    key = (side, t.store)  # type: ignore[union-attr]
                    groups.append((comp.name, side, t, members, sizes.get(key, 0)))  # type: ignore[arg-type]
                    sizes[key] = sizes.get(key, 0) + sum(desc.size(m, comp.parameters) for m in members)
        self.stores = {key: _new_store(key[1], n) for key, n in sizes.items()}
        self.slots: dict[tuple[str, str, str], Slot] = {}
        self._channels: dict[str, dict[str, list[Channel]]] = {c.name: {"in": [], "out": []} for c in comps}
        for name, side, t, members, start in groups:
            desc = descriptions[name]
            params = system.component(name).parameters
            store = self.stores[(side, t.store)]
            position = start
            for m in members:
                shape = desc.shape(m, params)
                self.slots[(name, side, m)] = Slot(store, position, math.prod(shape), t, shape)
                position += math.prod(shape)
            vrs = [desc.variables[m].value_reference for m in members]
            values = store[start:position] if t.numeric else store
            self._channels[name][side].append(Channel(t, vrs, values, position - start, 0 if t.numeric else start))
            if side == "in":
                for m in members:
                    _fill_start(self.slots[(name, side, m)], desc.variables[m], (params or {}).get(m))
        floats = self.stores.get(("out", np.dtype(np.float64).str))
        self.values = floats if floats is not None else np.zeros(0)
        for ref in wanted:
            slot = self.slot(ref)
            if slot.store is self.values and slot.size == 1:
                self.index.setdefault(ref, slot.index)

    def slot(self, ref: VariableRef) -> Slot:
        """Where the values of ``ref`` live: the value sent for connected inputs, else the
        value read from the FMU."""
        found = self.system.resolve(ref)
        base = found.variable.name
        whole = self.slots.get((ref.component, "in", base)) or self.slots[(ref.component, "out", base)]
        if found.element is None:
            return whole
        return Slot(whole.store, whole.index + found.element, 1, whole.type, ())

    def _instantiate(self, descriptions: dict[str, FmuDescription]) -> None:
        self._converted = self.system.converted_connections()  # unit conversions, once
        isolated = self.system.isolated()
        if isolated:
            from .isolation import IsolatedFmu
        # the processes of isolated FMUs start (import FMPy) side by side, then instantiate in order
        started: dict[str, IsolatedFmu] = {}
        try:
            for c in self.system.components:
                if c.name in isolated:
                    started[c.name] = IsolatedFmu(descriptions[c.name], c.name, event_mode=c.event_mode,
                                                  early_return=c.early_return)
            for i, comp in enumerate(self.system.components):
                desc = descriptions[comp.name]
                if comp.name in started:
                    instance: FmuInstance | IsolatedFmu = started.pop(comp.name)
                    self.instances.append(instance)
                    instance.instantiate()
                else:
                    instance = open_fmu(desc, comp.name, event_mode=comp.event_mode, early_return=comp.early_return)
                    self.instances.append(instance)
                self.units.append(self._unit(i, comp.name, comp.step_multiple, instance, desc))
        finally:
            for waiting in started.values():
                waiting.close()

    def _unit(self, i: int, name: str, k: int, instance: FmuInstance, desc: FmuDescription) -> Unit:
        incoming = [c for c in self._converted if c.target.component == name]
        feeds = []
        for c in incoming:
            src, dst = self.slot(c.source), self.slot(c.target)
            feeds += [Feed(Slot(dst.store, dst.index + j, 1, dst.type), Slot(src.store, src.index + j, 1, src.type),
                           c.scale, c.offset, dict(c.mapping) if c.mapping else None) for j in range(dst.size)]
        instance.configure_io(self._channels[name]["in"], self._channels[name]["out"])
        outputs = tuple(slot for (comp, side, _), slot in self.slots.items() if comp == name and side == "out")
        names = [c.name for c in self.system.components]
        drivers = frozenset(names.index(c.source.component) for c in incoming)
        plan = self.action_plan
        overrides = tuple(Override(self.slot(ref), plan.cells, k) for ref, k in plan.cell.items()
                          if ref.component == name) if plan is not None else ()
        return Unit(i, name, k, instance, outputs, tuple(feeds),
                    self.dependencies.feedthrough[name], drivers, self.dependencies.reread[name], overrides)

    def _build_plans(self) -> Plans:
        exp = self.experiment
        builder = PlanBuilder(self.units, self.dependencies.groups, exp.loop_solver, exp.step, exp.start, exp.steps,
                              exp.stop)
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
        if self.action_plan is not None:
            by_name = {c.name: inst for c, inst in zip(self.system.components, self.instances)}
            self.action_plan.bind(lambda component, parameter, value: by_name[component].set_value(parameter, value))
            self.action_plan.apply(0)
        self._exchange_all(exp.start)
        for comp, instance in zip(self.system.components, self.instances):
            self._guard_parameters(comp.name, comp.parameters or {}, instance.exit_initialization)
        self._initialized = True
        self._exchange_all(exp.start)
        binding = ObserverBinding({ref: self.slot(ref) for obs in self.observers for ref in obs.variables()}, exp)
        for obs in self.observers:
            obs.start(binding)
            obs.observe(0, exp.start)

    def _set_parameters(self, name: str, parameters: dict, instance: FmuInstance) -> None:
        structural, others = self.system.parameter_values(name)
        pname, value = "", None
        try:
            instance.configure(structural)
            for pname, value in others.items():
                instance.set_value(pname, value)
        except FmuCallError as exc:
            what = f"parameter {pname} = {value!r}" if pname else "structural parameters " + ", ".join(
                f"{k} = {v!r}" for k, v in structural.items())
            raise ParameterRejectedError(name, exc.function, exc.status, exc.time, exc.log,
                                         f"rejected {what}") from exc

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
        if self.pacer is not None:
            self.pacer.begin(began)
        if self.experiment.algorithm is Algorithm.VARIABLE_STEP:
            outcome = self._run_variable()
        else:
            outcome = self._run_fixed()
        outcome = Outcome(outcome.completed, outcome.time, outcome.steps, outcome.message,
                          _clock.perf_counter() - began, outcome.rejected_steps,
                          self.pacer.report() if self.pacer is not None else None, outcome.terminated_by)
        self._outcome = outcome
        for obs in self.observers:
            obs.finish(outcome.steps, outcome.time)
        if outcome.terminated_by is not None:
            _LOG.warning("run ended at t = %.12g s: component '%s' asked to terminate the simulation",
                         outcome.time, outcome.terminated_by)
        elif outcome.message:
            _LOG.warning("simulation stopped early: %s", outcome.message)
        return outcome

    def _terminated(self, request: TerminationRequested, steps: int, rejected: int = 0) -> Outcome:
        """An FMU asked to end the run at ``request.time``: read every output there (get
        calls only: FMI 2.0 allows nothing else after the discard) and let the observers
        see that point (step ``steps``), as fmusim and FMPy record it."""
        for unit in self.units:
            if unit.has_outputs:
                unit.read(request.time)
        for obs in self.observers:
            getattr(obs, "observe_end", obs.observe)(steps, request.time)
        return Outcome(True, request.time, steps, str(request), rejected_steps=rejected,
                       terminated_by=request.component)

    def _run_fixed(self) -> Outcome:
        exp = self.experiment
        plans = self._plans
        assert plans is not None
        steps, exchanges = plans.steps, plans.exchanges
        final = plans.final_exchange or plans.full_exchange
        phases = plans.phases
        t0, h, total = exp.start, exp.step, exp.steps
        observers = self.observers
        apply = self.action_plan.apply if self.action_plan is not None else None
        n = 0
        if interrupts.requested():
            raise interrupts.take(t0)
        native = kernel.NativeLoop.of(plans, observers, exp) if apply is None else None
        self.native_loop = native is not None
        if native is not None:  # the same calls, in C (ehss_fmi.master.kernel)
            try:
                native.run(interrupts)
            except StepDiscarded as stop:
                return Outcome(False, t0 + native.steps * h, native.steps, str(stop))
            except TerminationRequested as request:
                n = native.steps
                return self._terminated(request, n + 1 if request.time > t0 + n * h else n)
            return Outcome(True, exp.stop, total)
        try:
            for n in range(total):
                t = t0 + n * h
                for op in steps[n % phases]:
                    op(t)
                m = n + 1
                t = t0 + m * h if m < total else exp.stop  # the last step ends exactly on stop
                if apply is not None:
                    apply(m)
                for op in exchanges[m % phases] if m < total else final:
                    op(t)
                for obs in observers:
                    obs.observe(m, t)
                if interrupts.requested():
                    raise interrupts.take(t)
        except StepDiscarded as stop:
            return Outcome(False, t0 + n * h, n, str(stop))
        except FmuCrashed as crash:  # the observers hold the points up to t_n
            crash.reached, crash.steps = t0 + n * h, n
            raise
        except TerminationRequested as request:
            return self._terminated(request, n + 1 if request.time > t0 + n * h else n)
        return Outcome(True, exp.stop, total)

    def _run_variable(self) -> Outcome:
        exp = self.experiment
        from .variable_step import VariableStepper

        others = [store for (side, _), store in self.stores.items() if side == "out" and store is not self.values]
        stepper = VariableStepper(self.units, self.values, self._plans.full_exchange, exp, self.index, others)  # type: ignore[union-attr]
        plan = self.action_plan
        n = 0
        if interrupts.requested():
            raise interrupts.take(exp.start)
        try:
            for n in range(exp.steps):
                stepper.advance_interval(exp.time(n), exp.time(n + 1))
                if plan is not None and plan.changes_at(n + 1):
                    plan.apply(n + 1)  # then exchange again: inputs of t_{n+1} with the actions
                    self._exchange_all(exp.time(n + 1))
                for obs in self.observers:
                    obs.observe(n + 1, exp.time(n + 1))
                if interrupts.requested():
                    raise interrupts.take(exp.time(n + 1))
        except TerminationRequested as request:
            return self._terminated(request, n + 1 if request.time > exp.time(n) else n, stepper.rejected)
        except FmuCrashed as crash:
            crash.reached, crash.steps = exp.time(n), n
            raise
        return Outcome(True, exp.stop, exp.steps, rejected_steps=stepper.rejected)

    # -- tear-down
    def close(self) -> None:
        """Terminate (when initialized and healthy) and free every FMU; idempotent. An
        isolated FMU whose process dies meanwhile is kept in :attr:`crash`."""
        instances, self.instances = self.instances, []
        first_error: BaseException | None = None
        for instance in instances:
            try:
                if self._initialized:
                    instance.terminate()
            except FmuCallError as exc:
                first_error = first_error or exc
            except FmuCrashed as crash:
                self.crash = self.crash or crash
            finally:
                try:
                    instance.close()
                except FmuCrashed as crash:
                    self.crash = self.crash or crash
        self._closed_instances = tuple(instances)
        self._initialized = False
        if first_error is not None:
            _LOG.error("terminate failed: %s", first_error)

    @property
    def closed_instances(self) -> tuple[FmuInstance, ...]:
        """Instances freed by :meth:`close` (for diagnostics and tests)."""
        return getattr(self, "_closed_instances", ())


def simulate(system: System, experiment: Experiment, observers: Sequence[Observer] = (),
             actions: Sequence[Action] = (), noise: Sequence[Noise] = ()) -> Outcome:
    """Validate, initialize, run and free: ``with Execution(...) as e: return e.run()``."""
    with Execution(system, experiment, observers, actions, noise) as execution:
        return execution.run()


def _new_store(key: str, size: int) -> Any:
    """A value store: a numpy array of dtype ``key``, or a list for String/Binary."""
    if key == Kind.STRING.value:
        return [""] * size
    if key == Kind.BINARY.value:
        return [b""] * size
    return np.zeros(size, dtype=np.dtype(key))


def _fill_start(slot: Slot, var: VariableInfo, given: Any) -> None:
    """Initial content of an input slot: the scenario's value, else the XML start value
    (elements of an array input that no connection drives keep it)."""
    values: list[Any]
    if given is not None:
        values = list(given) if isinstance(given, (list, tuple)) else [given]
    elif var.start is not None:
        values = var.start.split() if slot.type.kind is not Kind.STRING else [var.start]
    else:
        return
    kind = slot.type.kind
    for j, raw in enumerate(values[: slot.size]):
        try:
            if kind is Kind.BOOLEAN:
                value: Any = raw if isinstance(raw, bool) else str(raw).lower() in ("true", "1")
            elif kind is Kind.FLOAT:
                value = float(raw)
            elif kind is Kind.INTEGER:
                value = int(float(raw))
            elif kind is Kind.BINARY:
                value = raw if isinstance(raw, bytes) else bytes.fromhex(str(raw))
            else:
                value = str(raw)
        except ValueError:
            continue  # an enumeration item name or an odd start: keep zero
        slot.store[slot.index + j] = value


__all__ = ["Dependencies", "Execution", "Outcome", "simulate"]
