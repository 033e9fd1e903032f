"""Run one scenario end to end: FMUs ready, co-simulation, results, summary and figures.

This is what ``ehss-fmi run SCENARIO`` does, as a Python function::

    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.run import run_scenario

    scenario = load_scenario("scenarios/paper_step_200kg.toml")
    outputs = run_scenario(scenario, "out/paper_step_200kg")
    outputs.result["plant.x"]          # numpy structured array, 'time' first
    outputs.summary["metrics"]         # what summary.json holds
    outputs.signals[Role.POSITION]     # the [roles] signals, in SI units

Files in the output directory: ``results.csv`` (``results.npy`` with ``[output] format =
"npy"``), ``summary.json``, PNG figures, ``fmu.log`` (when the FMUs sent messages: each
distinct one in full, with counts) and
``manifest.json`` (written last: every file with its size and SHA-256). The directory is
published as a whole (:class:`ehss_fmi.atomic.OutputDirectory`): the files are written
into a hidden sibling that replaces the directory by a rename, so it holds a complete
run or what it held before; one run at a time may write it (a second one is refused,
naming the first). A run that fails, is interrupted or killed leaves it unchanged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .atomic import OutputDirectory, check_not_an_input, write_json
from .figure_workers import FigureProcessDied, FigureWorkers
from .figures import missing_panels
from .interrupts import Interrupted
from .master import FmuCrashed, Outcome, ProgressReporter, Recorder
from .master.fmi import log_to_file
from .master.actions import describe
from .metrics import METRIC_ROLES, role_metrics
from .names import check_name
from .notes import NOTE
from .roles import RoleSignals
from .scenario import Scenario

_LOG = logging.getLogger(__name__)

FMU_LOG_NAME = "fmu.log"
"""In a run's output folder when its FMUs sent messages or the master warned
(:class:`ehss_fmi.master.fmi.FmuLogFile`)."""

ProgressCallback = Callable[[float, float], None]
"""Called with (simulation time in s, fraction done in [0, 1])."""


class RunFailed(RuntimeError):
    """The co-simulation stopped before the scenario's stop time (e.g. an FMU discarded a step)."""


@dataclass(frozen=True)
class RunOutputs:
    """What one run produced."""

    scenario: Scenario
    result: np.ndarray
    outcome: Outcome
    summary: dict
    files: tuple[Path, ...]
    signals: RoleSignals | None = None
    """The result's ``[roles]`` signals in SI units (:class:`~ehss_fmi.roles.RoleSignals`)."""


def prepare_fmus(*scenarios: Scenario) -> list[Path]:
    """Build the project FMUs the scenarios refer to when they are missing or stale
    (:func:`ehss_fmi.fmu.rebuild.refresh_project_fmu`: a vendor's FMU under a project name
    is never touched). Returns the paths that were (re)built.

    A missing file is built only in an existing folder, never over a (dangling or
    looping) symbolic link, and one note (:mod:`ehss_fmi.notes`) names the FMUs built and their
    folder: a typo in a path must not go unnoticed, but an expected first build is no
    warning.
    """
    from .fmu.rebuild import refresh_project_fmu

    built: list[Path] = []
    created: list[Path] = []
    hashes: dict[bool, str] = {}  # the current source hashes: computed once for all files
    for scenario in scenarios:
        for comp in scenario.components:
            path = Path(comp.fmu_path)
            missing = not path.exists()
            if missing and (path.is_symlink() or not path.parent.is_dir()):
                continue  # the master reports "no such FMU file" for this component
            if path not in built and refresh_project_fmu(path, hashes=hashes):
                built.append(path)
                if missing:
                    created.append(path)
    if created:
        folders = {p.parent for p in created}
        where = (f"{', '.join(p.stem for p in created)} in {created[0].parent}/" if len(folders) == 1
                 else ", ".join(str(p) for p in created))
        source = scenarios[0].source.name if len(scenarios) == 1 else "the scenarios"
        _LOG.info("%s: built the missing project FMU(s) %s", source, where, extra=NOTE)
    _refuse_missing(scenarios)
    return built


def _refuse_missing(scenarios: Sequence[Scenario]) -> None:
    """A component FMU that still does not exist: one located error with a hint (only the
    project's own FMUs are built, and only in an existing folder)."""
    from .fmu.build import Model
    from .scenario import FormatProblem, ScenarioFormatError

    ours = sorted(f"{m.identifier}.fmu" for m in Model)
    for scenario in scenarios:
        for comp in scenario.components:
            path = Path(comp.fmu_path)
            if path.exists() or path.is_symlink():
                continue  # a dangling or looping link: the master says what it is
            folder = "" if path.parent.is_dir() else f"; its folder {path.parent} does not exist"
            if path.name in ours:
                if not folder:
                    continue  # a project FMU that could not be built: the build said why
                why = (f"no such FMU file ({path}){folder} (the project's FMUs are built when "
                       "missing, but only in an existing folder: is the path right?)")
            else:
                why = (f"no such FMU file ({path}){folder}; it is not one of the project's FMUs "
                       f"({', '.join(ours)}), which are built when missing: build or copy it "
                       "there first (the scenario's comments may say how)")
            raise ScenarioFormatError([FormatProblem.at(str(scenario.source), f"components.{comp.name}.fmu", why)])


def summarize(scenario: Scenario, result: np.ndarray, outcome: Outcome,
              bindings: dict | None = None, not_computed: str | None = None) -> dict:
    """The content of ``summary.json``: scenario, outcome, roles and response metrics.

    ``metrics`` holds every metric (None when undefined or not computable);
    ``metrics_missing_roles`` names, for each metric that could not be computed, the
    roles the scenario's ``[roles]`` table does not map (``panels_missing_roles`` the
    same for the paper's figure panels); ``metrics_invalid`` says, for each metric that
    is None although its roles are mapped, why (a signal that is not finite from some
    time on: an FMU sent nan or inf; the results are kept). ``bindings``: the scenario's
    resolved roles (:meth:`Scenario.role_bindings` when not given). ``not_computed``: why
    no metric could be computed at all (e.g. a result only on disk); it is stored as
    ``metrics_not_computed`` and every metric is None.
    """
    if bindings is None:
        bindings = scenario.role_bindings()
    signals = RoleSignals(result, bindings)
    if not_computed is None and len(result) == 0:
        not_computed = "the result has no rows"
    if not_computed is None:
        metrics = role_metrics(signals)
        values, missing, invalid = metrics.to_dict(), metrics.missing_roles(), metrics.invalid
    else:
        values, missing, invalid = {name: None for name in METRIC_ROLES}, {}, {}
    summary = {
        "scenario": scenario.name,
        "description": scenario.description,
        "source": str(scenario.source),
        "experiment": {
            "start": scenario.experiment.start,
            "stop": scenario.experiment.stop,
            "communication_step": scenario.experiment.step,
            "algorithm": scenario.experiment.algorithm.value,
        },
        "outcome": {
            "completed": outcome.completed,
            "time": outcome.time,
            "steps": outcome.steps,
            "wall_time_s": outcome.wall_time,
            "message": outcome.message,
        },
        "roles": {role.key: binding.to_dict() for role, binding in bindings.items()},
        "metrics": values,
        "metrics_missing_roles": missing,
        "metrics_invalid": invalid,
        "panels_missing_roles": missing_panels(signals),
        "parameters": {c.name: dict(c.parameters) for c in scenario.components},
        **describe(scenario.actions, scenario.noise),
    }
    if outcome.pacing is not None:
        summary["realtime"] = outcome.pacing.to_dict()
    if not_computed is not None:
        summary["metrics_not_computed"] = not_computed
    return summary


def warn_unitless_roles(scenario: Scenario, bindings: dict) -> list[str]:
    """Log (and return) a warning for each role whose variable has no unit at all: its
    values are taken as already in the role's SI unit, which a vendor's mA would not be."""
    warnings = [f"{scenario.source.name}: roles.{role.key} = \"{b.variable}\" has no unit (its FMU "
                f"declares none and the scenario gives none): taken as {role.unit}"
                for role, b in bindings.items() if b.unit is None]
    for text in warnings:
        _LOG.warning("%s", text)
    return warnings


def run_scenario(scenario: Scenario, out_dir: str | Path | None = None,
                 progress: ProgressCallback | None = None, figures: bool = True,
                 build: bool = True, realtime: float | None = None, force: bool = False,
                 isolate: bool = False, figure_workers: int = 0) -> RunOutputs:
    """Run ``scenario``; with ``out_dir`` write results.csv, summary.json and figures there
    (``figures`` False, or the scenario's ``[output] figures = false``: no figures).

    ``realtime``: pace the communication points to the wall clock by this factor (1.0 =
    wall clock); the outcome's ``pacing`` and summary.json's ``realtime`` say how it kept
    up, and a warning is logged when it could not. ``out_dir`` is replaced only when it
    is new, empty or holds exactly what an earlier run wrote (its manifest); ``force``
    replaces it anyway (the user's files in it go).

    ``isolate``: run every component's FMU in a process of its own
    (:meth:`Scenario.isolated`; components may also set ``isolate = true`` each). When an
    isolated FMU's process dies, the rows recorded up to the last completed communication
    point are written to :func:`partial_dir` (``<out>.partial/``: ``results.partial.csv``
    and a ``summary.json`` with ``"partial": true``); ``out_dir`` is left as it was.

    ``figure_workers``: draw the figures in this many processes, forked before the
    simulation so that matplotlib's import and warm-up run beside it
    (:mod:`ehss_fmi.figure_workers`; ``ehss-fmi run`` uses
    :func:`~ehss_fmi.figure_workers.default_count`, 2 on a machine of 2 or more CPUs);
    0: in this process.

    Raises:
        RunFailed: the run ended before the stop time (the outcome's message says why), or
            a figure process died.
        ehss_fmi.master.FmuCrashed: an isolated FMU's process died (its ``partial`` names
            the folder of the partial results).
        ehss_fmi.master.MasterError subclasses: invalid system, FMU errors (with the FMU's
            log), rejected parameters.
    """
    if isolate:
        scenario = scenario.isolated()
    figures = figures and scenario.output.figures  # [output] figures = false: none
    if out_dir is None:
        outputs, recorder = _simulate(scenario, progress, build, None, realtime)
        recorder.discard()
        return outputs
    check_output_names(scenario)
    out = Path(out_dir)
    with OutputDirectory(out, info={"source": str(scenario.source), "scenario": scenario.name},
                         force=force) as output:
        check_not_an_input(out, {"the scenario": scenario.source, **{  # even with force
            f"components.{c.name}.fmu": c.fmu_path for c in scenario.components}}, folder=True)
        with output.staging() as stage:  # hidden sibling of out, renamed onto it at the end
            # forked first: they import matplotlib while the FMUs run, and are ended
            # (killed if need be) before the stage is published or removed
            with FigureWorkers(figure_workers if figures else 0, _shells(scenario)) as workers:
                # rows are streamed into the staging folder (memory stays bounded)
                with log_to_file(stage / FMU_LOG_NAME):  # every FMU message, each in full once
                    outputs, recorder = _simulate(scenario, progress, build, stage / scenario.output.format.file_name,
                                                  realtime, partial_dir(out))
                try:
                    files = write_outputs(outputs, recorder, stage, figures, workers)
                except FigureProcessDied as died:
                    raise RunFailed(f"{scenario.source}: figures not drawn: {died}") from None
        files = [out / f.relative_to(stage) for f in files]
    return replace(outputs, files=tuple(files))


def partial_dir(out: str | Path) -> Path:
    """Where the partial results of a failed run to ``out`` go: ``<out>.partial`` beside it."""
    out = Path(out)
    return out.parent / f"{out.name}.partial"


def write_partial(scenario: Scenario, recorder: Recorder, crash: FmuCrashed, bindings: dict,
                  target: Path) -> Path:
    """Publish the rows of a run that an isolated FMU's crash ended into ``target``
    (whole, as a run's folder): ``results.partial.csv`` (``.npy`` with ``[output] format =
    "npy"``) and ``summary.json`` with ``"partial": true``, the failure, and no metrics
    (``metrics_not_computed``)."""
    reached = crash.reached if crash.reached is not None else scenario.experiment.start
    outcome = Outcome(False, reached, crash.steps or 0, str(crash))
    result = recorder.result if recorder.in_memory else recorder.empty_result()
    summary = summarize(scenario, result, outcome, bindings,
                        f"partial results of a failed run (up to t = {reached:g} s)")
    summary["partial"] = True
    summary["failure"] = str(crash)
    info = {"source": str(scenario.source), "scenario": scenario.name, "partial": True}
    with OutputDirectory(target, info=info) as output:
        with output.staging() as stage:
            recorder.write_result(stage / f"results.partial.{scenario.output.format.value}")
            write_json(stage / "summary.json", summary)
    crash.partial = str(target)
    return target


def check_output_names(scenario: Scenario) -> None:
    """Refuse plot names that would become paths outside the output directory
    (:mod:`ehss_fmi.names`; scenario files are checked, with their key, when loaded) or
    the file of one of the paper's figures (``x`` would replace figures/x.png)."""
    from .figures import RESERVED_STEMS
    from .scenario import FormatProblem, ScenarioFormatError

    reserved = {stem.casefold() for stem in RESERVED_STEMS}
    for i, plot in enumerate(scenario.plots):
        check_name(plot.name, f"{scenario.source}: plots[{i}].name")
        if plot.name.casefold() in reserved:
            raise ScenarioFormatError([FormatProblem(
                str(scenario.source), f"plots[{i}].name", plot.name,
                f"figures/{plot.name}.png is a paper figure of every run (reserved: "
                f"{', '.join(sorted(RESERVED_STEMS))}); choose another name")])


def _simulate(scenario: Scenario, progress: ProgressCallback | None, build: bool,
              stream_to: Path | None, realtime: float | None = None,
              partial_to: Path | None = None) -> tuple[RunOutputs, Recorder]:
    if build:
        prepare_fmus(scenario)
    bindings = scenario.role_bindings()  # bad [roles] or [[plots]]: refused before the run
    warn_unitless_roles(scenario, bindings)
    recorder = scenario.recorder(stream_to)
    observers: list = [recorder]
    if progress is not None:
        observers.append(ProgressReporter(progress))
    outcome = None
    try:
        try:
            with scenario.execution(observers, realtime) as execution:
                outcome = execution.run()
            late = outcome.pacing.warning() if outcome.pacing is not None else None
            if late:
                _LOG.warning("%s: %s", scenario.source.name, late)
        except Interrupted as stop:  # SIGINT/SIGTERM: FMUs freed, nothing published
            if stop.time is None and outcome is not None:
                stop.time = outcome.time
            raise
        except FmuCrashed as crash:  # an isolated FMU's process died: keep what was recorded
            if partial_to is not None and crash.reached is not None:
                try:
                    write_partial(scenario, recorder, crash, bindings, partial_to)
                except OSError as exc:  # e.g. a folder of the user's there: the crash is the news
                    _LOG.warning("%s: partial results not written: %s", partial_to, exc)
            raise
        if not outcome.completed:
            raise RunFailed(f"{scenario.source}: run stopped at t = {outcome.time:g} s: {outcome.message}")
        # a result too large for memory is only on disk: no metrics, no figures
        result = recorder.result if recorder.in_memory else recorder.empty_result()
        signals = RoleSignals(result, bindings)
        reason = None if recorder.in_memory else (
            f"the result ({recorder.rows} rows) is larger than the recorder's memory limit: "
            f"it is in {scenario.output.format.file_name} only")
        summary = summarize(scenario, result, outcome, bindings, reason)
        invalid = summary["metrics_invalid"]
        if invalid:
            _LOG.warning("%s: %d metric(s) not computed: %s; the results are kept",
                         scenario.source, len(invalid), "; ".join(dict.fromkeys(invalid.values())))
    except BaseException:
        recorder.discard()
        raise
    return RunOutputs(scenario, result, outcome, summary, (), signals), recorder


def write_outputs(outputs: RunOutputs, recorder: Recorder, out: Path, figures: bool = True,
                  workers: FigureWorkers | None = None) -> list[Path]:
    """results.csv (or results.npy), summary.json and (``figures``) the figures of a run,
    into ``out`` (the figures by ``workers`` when given)."""
    files: list[Path] = []
    try:
        name = outputs.scenario.output.format.file_name  # results.csv unless [output] format = "npy"
        files.append(recorder.write_result(out / name))  # a streamed temporary file is renamed
        files.append(write_json(out / "summary.json", outputs.summary))  # standard JSON: no NaN
        if figures and recorder.in_memory:
            files.extend(draw_figures(outputs.scenario, outputs.result, out, outputs.signals, workers))
    except Interrupted as stop:  # the co-simulation had ended: say so, not just its time
        if stop.time is None:
            stop.time = outputs.outcome.time
        stop.during = stop.during or "writing the outputs"
        raise
    finally:
        recorder.discard()
    return files


def draw_figures(scenario: Scenario, result: np.ndarray, out_dir: Path,
                 signals: RoleSignals | None = None, workers: FigureWorkers | None = None) -> Sequence[Path]:
    """The paper's panels (those whose roles the scenario maps) and the scenario's own plots
    (their variables are recorded and checked by :meth:`Scenario.role_bindings`), in
    display units, labelled with the variables' descriptions; drawn by ``workers`` when
    given (the same files)."""
    from .figures import FigureJob, paper_figure_jobs, scenario_plot

    if signals is None:
        signals = RoleSignals(result, scenario.role_bindings())
    title = figure_title(scenario)
    system = scenario.system()
    jobs = paper_figure_jobs(signals, out_dir / "figures", title)
    for plot in scenario.plots:
        x = None if plot.x == "time" else _curve(system, plot.x)
        jobs.append(FigureJob(scenario_plot, (result, x,
                                              [_curve(system, y) for y in plot.y],
                                              out_dir / "figures" / f"{plot.name}.png",
                                              _plot_title(scenario, plot)), 1.6))  # 65 ms
    if workers is not None and result.nbytes > FIGURE_PROCESS_BYTES:
        workers.close()  # a copy of a result this large would double the run's memory
    return (workers or FigureWorkers(0)).draw(jobs)


FIGURE_PROCESS_BYTES = 64 * 2**20
"""Largest result (bytes in memory) whose figures the figure process draws: it gets a
pickled copy; a larger one is drawn in the run's process (the recorder keeps up to 1 GiB)."""


def figure_title(scenario: Scenario) -> str:
    """The title of a run's paper figures: the scenario's name and description."""
    return f"{scenario.name}: {scenario.description}" if scenario.description else scenario.name


def _plot_title(scenario: Scenario, plot) -> str:
    """The title of a ``[[plots]]`` entry's figure."""
    return f"{plot.name} - {scenario.name}"


def _shells(scenario: Scenario) -> Callable[..., None]:
    """What a figure process makes ahead for ``scenario`` (until the figures are handed
    over: the function it returns takes ``stop``): the paper figures of the roles its
    ``[roles]`` declare and its ``[[plots]]``, and their time axes for its start and stop
    time (:func:`ehss_fmi.figures.prepare_shells`)."""
    from functools import partial

    from .figures import PAPER_PANELS, prepare_shells

    panels = [p for p in PAPER_PANELS if all(role in scenario.roles for role in p.roles)]
    plot_titles = [_plot_title(scenario, plot) for plot in scenario.plots]
    time_range = (scenario.experiment.start, scenario.experiment.stop)
    return partial(prepare_shells, panels, figure_title(scenario), plot_titles, time_range)


def _curve(system, name: str):
    """A ``[[plots]]`` variable with its description and unit (:class:`ehss_fmi.figures.Curve`)."""
    from .figures import Curve
    from .master import VariableRef

    ref = VariableRef.parse(name)
    unit = system.variable_unit(ref)
    return Curve(name, system.variable_description(ref), unit.definition, unit.name)
