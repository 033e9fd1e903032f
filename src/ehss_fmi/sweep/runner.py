"""The real run function: one case through the scenario layer and the master.

:func:`run_case` loads the case's scenario, swaps the variant's FMUs, applies the
parameter overrides (``component.parameter``, SI units) to the system's components,
simulates it with the master recording the signals the metrics need, checks that they
are finite and returns :func:`ehss_fmi.metrics.response_metrics` as a dict.

It is a module-level function of an installed module, so Dask pickles it by reference.
Everything it needs from the scenario layer goes through :func:`load_system`, the one
seam to ``ehss_fmi.scenario``.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cases import Case
from .errors import DivergenceError, RunFailed


@dataclass(frozen=True)
class Signals:
    """Which recorded variables (``component.variable``) feed the metrics.

    ``s`` (the SMC's switching function) is ``None`` for controllers without one.
    Defaults are the FMU variable names of issue 2 with the usual component names.
    """

    x: str = "plant.x"
    x_ref: str = "reference.x_ref"
    u: str = "controller.u"
    P_L: str = "plant.P_L"
    F_L: str = "plant.F_L"
    s: str | None = "controller.s"


def load_system(path: str | Path) -> tuple[object, object, Signals]:
    """The (``master.System``, ``master.Experiment``, :class:`Signals`) of a scenario file.

    Raises:
        RunFailed: the scenario layer is missing, or the scenario cannot be loaded.
    """
    try:
        from .. import scenario as scenario_layer
    except ImportError as exc:
        raise RunFailed(f"the scenario layer (ehss_fmi.scenario) is not available: {exc}"
                        ) from None
    loaded = scenario_layer.load_scenario(Path(path))
    system = loaded.system
    experiment = loaded.experiment
    components = {c.name for c in system.components}
    s = "controller.s" if _has_output(system, "controller", "s") else None
    signals = Signals(s=s)
    missing = [name for name in (signals.x, signals.x_ref, signals.u, signals.P_L,
                                 signals.F_L) if name.split(".")[0] not in components]
    if missing:
        raise RunFailed(f"{path}: the scenario has no component for {', '.join(missing)}")
    return system, experiment, signals


def _has_output(system: object, component: str, variable: str) -> bool:
    try:
        description = system.description(component)
    except KeyError:
        return False
    names = getattr(description, "variables", None)
    if isinstance(names, Mapping):
        return variable in names
    return any(getattr(v, "name", None) == variable for v in (names or ()))


def apply_case(system: object, case: Case) -> object:
    """A new ``System`` with the case's FMU swaps and parameter overrides applied.

    Raises:
        RunFailed: an override or FMU swap names a component the system does not have.
    """
    from ..master import System

    by_name = {c.name: c for c in system.components}
    params: dict[str, dict[str, object]] = defaultdict(dict)
    for name, value in case.overrides().items():
        component, _, parameter = name.partition(".")
        params[component][parameter] = value
    base_dir = Path(case.base_dir) if case.base_dir else Path(case.scenario).parent
    unknown = sorted((set(params) | {c for c, _ in case.fmus}) - set(by_name))
    if unknown:
        raise RunFailed(f"no component {', '.join(map(repr, unknown))} in {case.scenario} "
                        f"(components: {', '.join(by_name)})")
    for component, fmu in case.fmus:
        path = Path(fmu)
        by_name[component] = by_name[component].replace(
            fmu_path=path if path.is_absolute() else base_dir / path)
    for component, values in params.items():
        by_name[component] = by_name[component].replace(parameters=values)
    return System(by_name.values(), system.connections)


def run_case(case: Case) -> dict[str, float | int | None]:
    """Run one case and return its response metrics (``ResponseMetrics.to_dict()``).

    Raises:
        RunFailed: the scenario cannot be loaded or the run did not complete.
        DivergenceError: a recorded signal is not finite.
        ehss_fmi.master.MasterError: FMU errors (recorded as the run's failure).
    """
    from ..master import Recorder, simulate
    from ..metrics import response_metrics

    system, experiment, signals = load_system(case.scenario)
    system = apply_case(system, case)
    names = [signals.x, signals.x_ref, signals.u, signals.P_L, signals.F_L]
    if signals.s is not None:
        names.append(signals.s)
    recorder = Recorder(names)
    outcome = simulate(system, experiment, [recorder])
    if not outcome.completed:
        raise RunFailed(f"the run stopped at t = {outcome.time} s: {outcome.message}")
    data = recorder.result
    columns = {name: np.asarray(data[name]) for name in names}
    bad = [name for name, values in columns.items() if not np.all(np.isfinite(values))]
    if bad:
        first = min(int(np.argmax(~np.isfinite(columns[name]))) for name in bad)
        raise DivergenceError(f"non-finite {', '.join(bad)} from t = "
                              f"{float(data['time'][first])} s")
    metrics = response_metrics(np.asarray(data["time"]), columns[signals.x],
                               columns[signals.x_ref], columns[signals.u],
                               columns[signals.P_L], columns[signals.F_L],
                               columns[signals.s] if signals.s is not None else None)
    return metrics.to_dict()
