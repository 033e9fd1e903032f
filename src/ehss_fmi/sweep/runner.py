"""The real run function: one case through the scenario layer and the master.

:func:`run_case` loads the case's scenario, swaps the variant's FMUs, applies the
parameter overrides (``component.parameter``, SI units) to the system's components,
simulates it with the master recording the variables of the scenario's ``[roles]``
(:mod:`ehss_fmi.roles`), checks that they are finite and returns
:func:`ehss_fmi.metrics.role_metrics` as a dict: a metric whose roles the scenario does
not map is ``None`` (undefined, as the reaching time of a PID run: no switching function).

It is a module-level function of an installed module, so Dask pickles it by reference.
Everything it needs from the scenario layer goes through :func:`load_scenario`, the
one seam to ``ehss_fmi.scenario``.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .cases import Case
from .errors import DivergenceError, RunFailed
from .store import END_TIME


def load_scenario(path: str | Path) -> object:
    """The validated ``ehss_fmi.scenario.Scenario`` of a file (the seam to layer 5).

    Raises:
        RunFailed: the scenario layer is missing.
        ehss_fmi.scenario.ScenarioFormatError: the file is not a valid scenario.
    """
    try:
        from ..scenario import load_scenario as load
    except ImportError as exc:
        raise RunFailed(f"the scenario layer (ehss_fmi.scenario) is not available: {exc}"
                        ) from None
    return load(Path(path))


def apply_case(scenario: object, case: Case) -> object:
    """A new scenario with the case's FMU swaps and parameter overrides applied
    (``Scenario.with_component``; FMU paths relative to the spec's directory) and its
    action and noise fields (``Scenario.with_field``: ``"actions[0].set"``).

    Raises:
        RunFailed: an override or FMU swap names a component the scenario lacks.
        ehss_fmi.scenario.ScenarioFormatError: an action or noise field the scenario lacks.
    """
    from .spec import is_action_field

    names = [c.name for c in scenario.components]
    params: dict[str, dict[str, object]] = defaultdict(dict)
    dotted = sorted((n for n in names if "." in n), key=len, reverse=True)  # nested SSP paths: longest first
    overrides = case.overrides()
    for name, value in overrides.items():
        if is_action_field(name):
            scenario = scenario.with_field(name, value)  # "actions[0].set", "noise[0].std"
            continue
        component = next((n for n in dotted if name.startswith(n + ".")), None)
        if component is not None:
            parameter = name[len(component) + 1:]
        else:
            component, _, parameter = name.partition(".")
        params[component][parameter] = value
    unknown = sorted((set(params) | {c for c, _ in case.fmus}) - set(names))
    if unknown:
        raise RunFailed(f"no component {', '.join(map(repr, unknown))} in {case.scenario} "
                        f"(components: {', '.join(names)})")
    base_dir = Path(case.base_dir) if case.base_dir else Path(case.scenario).parent
    for component, fmu in case.fmus:
        path = Path(fmu)
        scenario = scenario.with_component(
            component, fmu=path if path.is_absolute() else (base_dir / path).resolve())
    for component, values in params.items():
        scenario = scenario.with_component(component, parameters=values)
    return scenario


def metrics_missing_roles(cases: Sequence[Case]) -> dict[str, dict[str, list[str]]]:
    """For each variant, the requested metrics its scenario's ``[roles]`` cannot feed:
    variant -> metric -> the missing role keys (variants with none are left out). Reads
    each variant's scenario once (no FMU is run); one that does not load is left to its
    runs to report."""
    from ..master import MasterError
    from ..metrics import METRIC_ROLES

    found: dict[str, dict[str, list[str]]] = {}
    seen: set[str] = set()
    for case in cases:
        if case.variant in seen:
            continue
        seen.add(case.variant)
        try:
            roles = set(load_scenario(case.scenario).roles)
        except (MasterError, RunFailed, OSError):  # reported by the variant's runs
            continue
        missing = {m: [r.key for r in METRIC_ROLES[m] if r not in roles] for m in case.metrics
                   if m in METRIC_ROLES and any(r not in roles for r in METRIC_ROLES[m])}
        if missing:
            found[case.variant] = missing
    return found


def run_case(case: Case) -> dict[str, float | int | None]:
    """Run one case and return its response metrics (``RoleMetrics.to_dict()``) and, under
    :data:`~ehss_fmi.sweep.store.END_TIME`, the time the run ended at (s). With
    ``case.isolate`` every component's FMU runs in a process of its own.

    Raises:
        RunFailed: the scenario cannot be loaded or the run did not complete.
        DivergenceError: a recorded signal is not finite.
        ehss_fmi.master.MasterError: FMU errors (recorded as the run's failure), also
            ``FmuCrashed`` when the process of an isolated FMU died.
    """
    from ..master import Recorder, simulate
    from ..metrics import METRIC_ROLES, role_metrics
    from ..roles import RoleSignals

    scenario = apply_case(load_scenario(case.scenario), case)
    if case.isolate:
        scenario = scenario.isolated()
    needed = {role for roles in METRIC_ROLES.values() for role in roles}
    bindings = {r: b for r, b in scenario.role_bindings().items() if r in needed}
    names = list(dict.fromkeys(str(b.variable) for b in bindings.values()))
    if not names:
        raise RunFailed(f"{case.scenario}: the scenario maps no [roles]: no metric can be computed")
    recorder = Recorder(names)
    outcome = simulate(scenario.system(), scenario.experiment, [recorder], scenario.actions, scenario.noise)
    if not outcome.completed:
        raise RunFailed(f"the run stopped at t = {outcome.time} s: {outcome.message}")
    data = recorder.result
    columns = {name: np.asarray(data[name]) for name in names}
    bad = [name for name, values in columns.items() if not np.all(np.isfinite(values))]
    if bad:
        first = min(int(np.argmax(~np.isfinite(columns[name]))) for name in bad)
        raise DivergenceError(f"non-finite {', '.join(bad)} from t = "
                              f"{float(data['time'][first])} s")
    # an FMU that asked to terminate ended an ok run early: its end time goes to the store
    return {**role_metrics(RoleSignals(data, bindings)).to_dict(), END_TIME: outcome.time}


def check_parameter_names(spec: object, source: str | Path | None = None) -> None:
    """Refuse a spec whose grid, draw or variant parameter names a component or a variable
    that the variant's scenario and FMUs lack (run before any run, and by ``--dry-run``).

    ``source``: the spec's path as the user gave it (default: ``spec.file``). Only the
    model descriptions are read (no FMU is run). A scenario that does not load,
    or an FMU that cannot be read, is left to its runs to report.

    Raises:
        SweepSpecError: located at the key, e.g. ``grid."plant.mm"``, with close matches.
    """
    import difflib

    from ..master import MasterError
    from ..master.fmi import describe_fmu
    from .errors import SweepSpecError
    from .cases import sample_cases
    from .spec import _key_path

    firsts = {case.variant: case for case in sample_cases(spec)}  # one case per variant
    source = source or spec.file or "<string>"
    described: dict[Path, object] = {}
    mc = spec.monte_carlo.parameters if spec.monte_carlo else ()
    varied = [(("grid", a.name), a.name) for a in spec.grid]
    varied += [(("monte_carlo", "parameters", p.name), p.name) for p in mc]
    for index, variant in enumerate(spec.variants):
        case = firsts.get(variant.name)
        if case is None:
            continue
        try:
            scenario = load_scenario(case.scenario)
        except (MasterError, RunFailed, OSError):
            continue
        fmus = {c.name: Path(c.fmu_path) for c in scenario.components}
        base_dir = Path(case.base_dir) if case.base_dir else Path(case.scenario).parent
        for component, fmu in case.fmus:
            path = Path(fmu)
            fmus[component] = path if path.is_absolute() else (base_dir / path).resolve()
        names = varied + [(("variants", index, "parameters", n), n) for n, _ in variant.parameters]
        for key, name in names:
            component, _, parameter = name.partition(".")
            where = f"variant {variant.name}" if len(spec.variants) > 1 else Path(case.scenario).name
            if component not in fmus:
                raise SweepSpecError(source, _key_path(key), name,
                                     f"no component {component!r} in {where} (components: "
                                     f"{', '.join(fmus)})")
            path = fmus[component]
            if path not in described:
                try:
                    described[path] = describe_fmu(path)
                except (MasterError, OSError):
                    described[path] = None
            description = described[path]
            if description is None or parameter in description.variables:
                continue
            close = difflib.get_close_matches(parameter, list(description.variables), n=3)
            hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
            raise SweepSpecError(source, _key_path(key), name,
                                 f"component {component} ({path.name}, {where}) has no variable "
                                 f"{parameter!r}{hint}")
