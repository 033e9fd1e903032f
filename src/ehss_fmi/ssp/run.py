"""Running an SSP archive: the scenario it describes, run through the ehss-fmi master."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Callable, Optional

from ..master import (Algorithm, Component, Connection, DefinitionError, Experiment, LoopSolver, StepControl, VariableRef,
                      describe_fmu)
from .archive import DEFAULT_MAX_BYTES
from .errors import SspFormatError
from .model import SspComponent, SspSystem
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


def to_scenario(system: SspSystem, *, variables: Optional[Sequence[str]] = None,
                step: Optional[float] = None, stop: Optional[float] = None,
                start: Optional[float] = None, algorithm: Optional[Algorithm] = None) -> Any:
    """A :class:`~ehss_fmi.scenario.Scenario` for an opened archive (FMU paths in its temp folder).

    Defaults come from the SSD (DefaultExperiment, the ehss-fmi annotation), then from the
    FMUs (the smallest DefaultExperiment stepSize). Recorded variables: the annotation's
    list, else :meth:`SspSystem.default_outputs`; ``variables`` overrides both.
    """
    from ..scenario import OutputSpec, PlotSpec, Scenario

    s = system.settings
    start = start if start is not None else (system.start if system.start is not None else 0.0)
    stop = stop if stop is not None else system.stop
    for value in (s.step, system.vendor_step):
        if step is None:
            step = value
    step = step if step is not None else _default_step(system)
    if stop is None:
        raise SspFormatError(system.archive, SSD_NAME, "no DefaultExperiment stopTime: give a stop time")
    if step is None:
        raise SspFormatError(system.archive, SSD_NAME, "no communication step in the archive or its FMUs: give a step")
    components = tuple(Component(c.name, c.fmu, _typed_parameters(system, c), c.step_multiple,
                                 units=_declared_units(c)) for c in system.components)
    connections = tuple(Connection(c.source, c.target, c.factor, c.offset) for c in system.connections)
    control = StepControl(
        rel_tolerance=s.tolerance or StepControl.rel_tolerance,
        abs_tolerance=s.abs_tolerance or StepControl.abs_tolerance,
        min_step=s.min_step or StepControl.min_step,
        outputs=tuple(VariableRef.parse(o) for o in s.error_outputs))
    loop = LoopSolver(max_iterations=LoopSolver.max_iterations if s.loop_max_iterations is None else s.loop_max_iterations,
                      rel_tolerance=s.loop_tolerance or LoopSolver.rel_tolerance)
    experiment = Experiment(stop=stop, step=step, start=start,
                            algorithm=algorithm or s.algorithm or Algorithm.GAUSS_SEIDEL,
                            order=s.order, loop_solver=loop, step_control=control)
    if variables is not None:
        refs = tuple(VariableRef.parse(v) for v in variables)
    elif s.output_variables is not None:
        refs = tuple(VariableRef.parse(v) for v in s.output_variables)
    else:
        refs = system.default_outputs()
    interval = s.output_interval if variables is None else None
    plots = tuple(PlotSpec(n, x, y) for n, x, y in s.plots)
    return Scenario(system.name or system.archive.stem, s.description, system.archive, components,
                    connections, experiment, OutputSpec(refs, interval), plots, _roles(system))


def _roles(system: SspSystem) -> dict:
    """The annotation's ``ehss:Role`` entries as ``Scenario.roles``."""
    from ..roles import ROLE_KEYS, Role

    roles = {}
    for key, variable in system.settings.roles:
        if key not in ROLE_KEYS:
            raise SspFormatError(system.archive, SSD_NAME, f"ehss-fmi annotation: unknown role {key!r} "
                                                           f"(roles: {', '.join(ROLE_KEYS)})")
        try:
            roles[Role.from_key(key)] = VariableRef.parse(variable)
        except DefinitionError:
            raise SspFormatError(system.archive, SSD_NAME, f"ehss-fmi annotation: role {key} = {variable!r}: "
                                                           "must be 'component.variable'") from None
    return roles


ProgressCallback = Callable[[float, float], None]


def run_ssp(path: PathLike, out_dir: Optional[PathLike] = None, progress: Optional[ProgressCallback] = None, *,
            variables: Optional[Sequence[str]] = None, step: Optional[float] = None,
            stop: Optional[float] = None, algorithm: Optional[Algorithm] = None,
            figures: bool = True, max_bytes: int = DEFAULT_MAX_BYTES, isolate: bool = False) -> Any:
    """Run an SSP archive through the ehss-fmi master, like ``run_scenario`` for a TOML file.

    Returns a :class:`ehss_fmi.run.RunOutputs` whose ``scenario.source`` is the archive
    (its FMU paths pointed into a temporary folder that no longer exists). With
    ``out_dir``: results.csv, summary.json, figures. Overrides: ``variables`` (recorded
    outputs), ``step``, ``stop``, ``algorithm``; ``isolate``: every FMU in a process of its own.

    Raises:
        UnsafeArchiveError, SspFormatError: see :func:`open_ssp`.
        ehss_fmi.run.RunFailed, ehss_fmi.master.MasterError: as ``run_scenario``.
    """
    from ..run import run_scenario

    with open_ssp(path, max_bytes=max_bytes) as system:
        scenario = to_scenario(system, variables=variables, step=step, stop=stop, algorithm=algorithm)
        return run_scenario(scenario, out_dir, progress, figures=figures, build=False, isolate=isolate)
