"""Running an SSP archive: the scenario it describes, run through the ehss-fmi master."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Callable, Optional

from ..master import (Algorithm, Component, Connection, DefinitionError, Experiment, LoopSolver, StepControl, VariableRef,
                      describe_fmu)
from .archive import DEFAULT_MAX_BYTES
from .errors import SspFormatError
from .model import SspComponent, SspConnection, SspSystem
from .read import open_ssp
from .schema import SSD_NAME, PathLike


def _default_step(system: SspSystem) -> Optional[float]:
    steps = []
    for comp in system.components:
        de = describe_fmu(comp.fmu).model_description.defaultExperiment
        if de is not None and de.stepSize is not None:
            steps.append(float(de.stepSize))
    return min(steps) if steps else None


def _typed_parameters(system: SspSystem, comp: SspComponent) -> dict[str, Any]:
    """``comp``'s parameters with Enumeration item names replaced by their values (from
    the FMU's type definitions)."""
    desc = describe_fmu(comp.fmu)
    variables = {v.name: v for v in desc.model_description.modelVariables}
    values: dict[str, Any] = {}
    for name, value in comp.parameters.items():
        var = variables.get(name)
        declared = getattr(var, "declaredType", None)
        if var is not None and var.type == "Enumeration" and isinstance(value, str):
            items = {i.name: int(i.value) for i in (declared.items if declared is not None else [])}
            if value not in items:
                raise SspFormatError(system.archive, comp.source, f"component {comp.name!r}: parameter "
                                     f"{name} = {value!r} is not an item of its enumeration "
                                     f"({', '.join(items) or 'none declared'})")
            value = items[value]
        values[name] = value
    return values


def _declared_units(comp: SspComponent) -> dict[str, str]:
    """Units the archive gives Real connectors whose FMU variable has none: declared for
    the component (``Component.units``), as the scenario that was exported declared them."""
    variables = describe_fmu(comp.fmu).variables
    return {c.name: c.unit for c in comp.connectors
            if c.type == "Real" and c.unit and c.name in variables and not variables[c.name].unit}


DEFAULT_ALGORITHM = Algorithm.GAUSS_SEIDEL
"""The algorithm of an archive that names none (no ``algorithm=``, no annotation)."""


@dataclass(frozen=True)
class ExperimentChoice:
    """The step and algorithm a run of an archive uses, and where each came from."""

    step: float
    step_from: str
    algorithm: Algorithm
    algorithm_from: str

    def __str__(self) -> str:
        return (f"communication step {self.step:g} s ({self.step_from}), algorithm {self.algorithm.value} "
                f"({self.algorithm_from})")


def choose_experiment(system: SspSystem, step: Optional[float] = None,
                      algorithm: Optional[Algorithm] = None) -> ExperimentChoice:
    """Step: ``step``, else the ehss-fmi annotation's, else a vendor annotation's
    (OMSimulator's ``oms:FixedStepMaster stepSize``, OSP's ``baseStepSize``), else the
    smallest DefaultExperiment stepSize of the FMUs. Algorithm: ``algorithm``, else the
    ehss-fmi annotation's, else the vendor's (OSP: delayed Jacobi), else
    :data:`DEFAULT_ALGORITHM`."""
    s = system.settings
    vendor = f"{system.vendor} annotation" if system.vendor else "vendor annotation"
    steps = [(step, "given"), (s.step, "ehss-fmi annotation"), (system.vendor_step, vendor),
             (_default_step(system), "smallest FMU DefaultExperiment stepSize")]
    chosen = next(((v, why) for v, why in steps if v is not None), None)
    if chosen is None:
        raise SspFormatError(system.archive, SSD_NAME, "no communication step in the archive or its FMUs: give a step")
    algorithms = [(algorithm, "given"), (s.algorithm, "ehss-fmi annotation"), (system.vendor_algorithm, vendor),
                  (DEFAULT_ALGORITHM, "default")]
    algo, algo_from = next((a, why) for a, why in algorithms if a is not None)
    return ExperimentChoice(chosen[0], chosen[1], algo, algo_from)


def _step_multiple(system: SspSystem, comp: SspComponent, step: float) -> int:
    """A component's step multiple: the ehss-fmi annotation's, else its step hint (OSP's
    ``StepSizeHint``) over the step, rounded up (as libcosim does) unless it is within 1e-9
    relative of an integer."""
    hint = system.step_hints.get(comp.name)
    if comp.step_multiple != 1 or hint is None:
        return comp.step_multiple
    ratio = hint / step
    k = round(ratio)
    return max(1, k if abs(ratio - k) <= 1e-9 * max(1.0, ratio) else math.ceil(ratio))


def _items(system: SspSystem, ref: VariableRef) -> dict[str, int]:
    comp = system.component(ref.component)
    var = next((v for v in describe_fmu(comp.fmu).model_description.modelVariables if v.name == ref.name), None)
    declared = getattr(var, "declaredType", None)
    return {i.name: int(i.value) for i in (declared.items if declared is not None else [])}


def _connection(system: SspSystem, c: SspConnection) -> Connection:
    """The master's connection; enumeration item names of a mapping become values (from
    each end's FMU type definition). An SSP Enumeration is an integer (SSP 1.0, "Type
    Choice"), so Integer <-> Enumeration connections are allowed, as OMSimulator allows them."""
    if not c.mapping:
        return Connection(c.source, c.target, c.factor, c.offset, enumeration_as_integer=True)
    if not c.item_names:
        return Connection(c.source, c.target, mapping=c.mapping, enumeration_as_integer=True)
    source, target = _items(system, c.source), _items(system, c.target)
    pairs = []
    for a, b in c.mapping:
        for name, items, ref in ((a, source, c.source), (b, target, c.target)):
            if name not in items:
                raise SspFormatError(system.archive, SSD_NAME, f"EnumerationMappingTransformation {c.source} -> "
                                     f"{c.target}: {name!r} is not an item of {ref}'s enumeration "
                                     f"({', '.join(items) or 'none declared'})")
        pairs.append((source[a], target[b]))
    return Connection(c.source, c.target, mapping=tuple(pairs), enumeration_as_integer=True)


def to_scenario(system: SspSystem, *, variables: Optional[Sequence[str]] = None,
                step: Optional[float] = None, stop: Optional[float] = None,
                start: Optional[float] = None, algorithm: Optional[Algorithm] = None) -> Any:
    """A :class:`~ehss_fmi.scenario.Scenario` for an opened archive (FMU paths in its temp folder).

    Start and stop come from the SSD (DefaultExperiment), step and algorithm from
    :func:`choose_experiment`. Recorded variables: the annotation's list, else
    :meth:`SspSystem.default_outputs`; ``variables`` overrides both (names by component
    path: ``SuT.mass.x``).
    """
    from ..scenario import OutputSpec, PlotSpec, Scenario

    s = system.settings
    start = start if start is not None else (system.start if system.start is not None else 0.0)
    stop = stop if stop is not None else system.stop
    if stop is None:
        raise SspFormatError(system.archive, SSD_NAME, "no DefaultExperiment stopTime: give a stop time")
    choice = choose_experiment(system, step, algorithm)
    names = [c.name for c in system.components]
    components = tuple(Component(c.name, c.fmu, _typed_parameters(system, c), _step_multiple(system, c, choice.step),
                                 units=_declared_units(c), event_mode=c.event_mode, early_return=c.early_return,
                                 isolate=c.isolate) for c in system.components)
    connections = tuple(_connection(system, c) for c in system.connections)
    control = StepControl(
        rel_tolerance=s.tolerance or StepControl.rel_tolerance,
        abs_tolerance=s.abs_tolerance or StepControl.abs_tolerance,
        min_step=s.min_step or StepControl.min_step,
        outputs=tuple(VariableRef.parse(o, names) for o in s.error_outputs))
    loop = LoopSolver(max_iterations=LoopSolver.max_iterations if s.loop_max_iterations is None else s.loop_max_iterations,
                      rel_tolerance=s.loop_tolerance or LoopSolver.rel_tolerance)
    experiment = Experiment(stop=stop, step=choice.step, start=start, algorithm=choice.algorithm,
                            order=s.order, loop_solver=loop, step_control=control)
    if variables is not None:
        refs = tuple(VariableRef.parse(v, names) for v in variables)
    elif s.output_variables is not None:
        refs = tuple(VariableRef.parse(v, names) for v in s.output_variables)
    else:
        refs = system.default_outputs()
    interval = s.output_interval if variables is None else None
    plots = tuple(PlotSpec(n, x, y) for n, x, y in s.plots)
    actions, noise = _actions(system, names)
    return Scenario(system.name or system.archive.stem, s.description, system.archive, components,
                    connections, experiment, OutputSpec(refs, interval), plots, _roles(system), actions, noise)


def _actions(system: SspSystem, names: Sequence[str]) -> tuple[tuple, tuple]:
    """The annotation's ``ehss:Action`` and ``ehss:Noise`` entries as ``Scenario.actions``,
    ``Scenario.noise`` (targets by component path)."""
    from ..master import Action, Noise, Ramp

    actions, noise = [], []
    for kind, entries in (("Action", system.settings.actions), ("Noise", system.settings.noise)):
        for i, entry in enumerate(entries):
            try:
                target = VariableRef.parse(entry["target"], names)
                if kind == "Noise":
                    noise.append(Noise(target, entry["std"], entry["seed"], entry["band"], entry["sample_time"]))
                    continue
                ramp = entry.get("ramp")
                actions.append(Action(entry["at"], target, set=entry.get("set"), add=entry.get("add"),
                                      ramp=Ramp(ramp["to"], ramp["duration"], ramp["from"]) if ramp else None,
                                      until=entry.get("until")))
            except DefinitionError as exc:
                raise SspFormatError(system.archive, SSD_NAME,
                                     f"ehss-fmi annotation: ehss:{kind} [{i}] ({entry['target']}): {exc}") from None
    return tuple(actions), tuple(noise)


def _roles(system: SspSystem) -> dict:
    """The annotation's ``ehss:Role`` entries as ``Scenario.roles``."""
    from ..roles import ROLE_KEYS, Role

    roles = {}
    for key, variable in system.settings.roles:
        if key not in ROLE_KEYS:
            raise SspFormatError(system.archive, SSD_NAME, f"ehss-fmi annotation: unknown role {key!r} "
                                                           f"(roles: {', '.join(ROLE_KEYS)})")
        try:
            roles[Role.from_key(key)] = VariableRef.parse(variable, [c.name for c in system.components])
        except DefinitionError:
            raise SspFormatError(system.archive, SSD_NAME, f"ehss-fmi annotation: role {key} = {variable!r}: "
                                                           "must be 'component.variable'") from None
    return roles


ProgressCallback = Callable[[float, float], None]


def run_ssp(path: PathLike, out_dir: Optional[PathLike] = None, progress: Optional[ProgressCallback] = None, *,
            variables: Optional[Sequence[str]] = None, step: Optional[float] = None,
            stop: Optional[float] = None, algorithm: Optional[Algorithm] = None,
            figures: bool = True, max_bytes: int = DEFAULT_MAX_BYTES, start: Optional[float] = None,
            parameter_set: Optional[str] = None,
            on_choice: Optional[Callable[[ExperimentChoice], None]] = None, force: bool = False,
            isolate: bool = False, figure_workers: int = 0) -> Any:
    """Run an SSP archive through the ehss-fmi master, like ``run_scenario`` for a TOML file.

    Returns a :class:`ehss_fmi.run.RunOutputs` whose ``scenario.source`` is the archive
    (its FMU paths pointed into a temporary folder that no longer exists). With
    ``out_dir``: results.csv, summary.json, figures (``force``: as ``run_scenario``).
    Overrides: ``variables`` (recorded outputs), ``start``, ``stop``, ``step``,
    ``algorithm``; ``parameter_set`` applies only the parameter sets of that name (default:
    every binding, in SSP's order of priority). ``on_choice`` is told the step and algorithm
    chosen (:class:`ExperimentChoice`) before the run. ``isolate``: every FMU in a process
    of its own. ``figure_workers``: as ``run_scenario``.

    Raises:
        UnsafeArchiveError, SspFormatError: see :func:`open_ssp`.
        ehss_fmi.run.RunFailed, ehss_fmi.master.MasterError: as ``run_scenario``.
    """
    from ..run import run_scenario

    with open_ssp(path, max_bytes=max_bytes, parameter_set=parameter_set) as system:
        scenario = to_scenario(system, variables=variables, step=step, stop=stop, start=start, algorithm=algorithm)
        if on_choice is not None:
            on_choice(choose_experiment(system, step, algorithm))
        return run_scenario(scenario, out_dir, progress, figures=figures, build=False, force=force,
                            isolate=isolate, figure_workers=figure_workers)
