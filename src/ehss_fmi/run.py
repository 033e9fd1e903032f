"""Run one scenario end to end: FMUs ready, co-simulation, results, summary and figures.

This is what ``ehss-fmi run SCENARIO`` does, as a Python function::

    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.run import run_scenario

    scenario = load_scenario("scenarios/paper_step_200kg.toml")
    outputs = run_scenario(scenario, "out/paper_step_200kg")
    outputs.result["plant.x"]          # numpy structured array, 'time' first
    outputs.summary["metrics"]         # what summary.json holds

Files in the output directory: ``results.csv``, ``summary.json``, PNG figures and
``manifest.json`` (written last: every file with its size and SHA-256). The directory is
published as a whole (:class:`ehss_fmi.atomic.OutputDirectory`): the files are written
into a hidden sibling that replaces the directory by a rename, so it holds a complete
run or what it held before; one run at a time may write it (a second one is refused,
naming the first). A run that fails, is interrupted or killed leaves it unchanged.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .atomic import OutputDirectory, write_text
from .figures import paper_figures, scenario_plot
from .interrupts import Interrupted
from .master import Outcome, ProgressReporter, Recorder
from .metrics import response_metrics
from .names import check_name
from .scenario import Scenario

_LOG = logging.getLogger(__name__)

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


def prepare_fmus(scenario: Scenario) -> list[Path]:
    """Build the project FMUs a scenario refers to when they are missing or stale
    (:func:`ehss_fmi.fmu.build.refresh_project_fmu`: a vendor's FMU under a project name
    is never touched). Returns the paths that were (re)built.

    A missing file is built only in an existing folder, never over a (dangling or
    looping) symbolic link, and a warning says so: a typo in a path must not go unnoticed.
    """
    from .fmu.build import refresh_project_fmu

    built = []
    for comp in scenario.components:
        path = Path(comp.fmu_path)
        missing = not path.exists()
        if missing and (path.is_symlink() or not path.parent.is_dir()):
            continue  # the master reports "no such FMU file" for this component
        if refresh_project_fmu(path):
            built.append(path)
            if missing:
                _LOG.warning("%s: components.%s.fmu = %s did not exist: built the project's "
                             "%s FMU there", scenario.source, comp.name, path, path.stem)
    return built


def summarize(scenario: Scenario, result: np.ndarray, outcome: Outcome) -> dict:
    """The content of ``summary.json``: scenario, outcome and response metrics."""
    names = set(result.dtype.names)

    def column(name: str) -> np.ndarray | None:
        return np.asarray(result[name], dtype=float) if name in names else None

    needed = ("plant.x", "reference.x_ref", "controller.u", "plant.P_L", "plant.F_L")
    missing = [n for n in needed if n not in names]
    metrics = None
    if not missing and len(result) > 1:
        metrics = response_metrics(
            column("time"), column("plant.x"), column("reference.x_ref"), column("controller.u"),
            column("plant.P_L"), column("plant.F_L"), column("controller.s")).to_dict()
    return {
        "scenario": scenario.name,
        "description": scenario.description,
        "source": str(scenario.source),
        "experiment": {
            "start": scenario.experiment.start,
            "stop": scenario.experiment.stop,
            "communication_step": scenario.experiment.step,
            "algorithm": scenario.experiment.algorithm.name.lower(),
        },
        "outcome": {
            "completed": outcome.completed,
            "time": outcome.time,
            "steps": outcome.steps,
            "wall_time_s": outcome.wall_time,
            "message": outcome.message,
        },
        "metrics": metrics,
        "metrics_missing_columns": missing,
        "parameters": {c.name: dict(c.parameters) for c in scenario.components},
    }


def run_scenario(scenario: Scenario, out_dir: str | Path | None = None,
                 progress: ProgressCallback | None = None, figures: bool = True,
                 build: bool = True) -> RunOutputs:
    """Run ``scenario``; with ``out_dir`` write results.csv, summary.json and figures there.

    Raises:
        RunFailed: the run ended before the stop time (the outcome's message says why).
        ehss_fmi.master.MasterError subclasses: invalid system, FMU errors (with the FMU's
            log), rejected parameters.
    """
    if out_dir is None:
        return _simulate(scenario, progress, build)[0]
    check_output_names(scenario)
    out = Path(out_dir)
    with OutputDirectory(out, info={"source": str(scenario.source), "scenario": scenario.name}) as output:
        outputs, recorder = _simulate(scenario, progress, build)
        with output.staging() as stage:
            files = write_outputs(outputs, recorder, stage, figures)
        files = [out / f.relative_to(stage) for f in files]
    return RunOutputs(outputs.scenario, outputs.result, outputs.outcome, outputs.summary, tuple(files))


def check_output_names(scenario: Scenario) -> None:
    """Refuse plot names that would become paths outside the output directory
    (:mod:`ehss_fmi.names`; scenario files are checked, with their key, when loaded)."""
    for i, plot in enumerate(scenario.plots):
        check_name(plot.name, f"{scenario.source}: plots[{i}].name")


def _simulate(scenario: Scenario, progress: ProgressCallback | None, build: bool) -> tuple[RunOutputs, Recorder]:
    if build:
        prepare_fmus(scenario)
    recorder = scenario.recorder()
    observers: list = [recorder]
    if progress is not None:
        observers.append(ProgressReporter(progress))
    outcome = None
    try:
        with scenario.execution(observers) as execution:
            outcome = execution.run()
    except Interrupted as stop:  # SIGINT/SIGTERM: FMUs freed, nothing written
        if stop.time is None and outcome is not None:
            stop.time = outcome.time
        raise
    if not outcome.completed:
        raise RunFailed(f"{scenario.source}: run stopped at t = {outcome.time:g} s: {outcome.message}")
    result = recorder.result
    summary = summarize(scenario, result, outcome)
    return RunOutputs(scenario, result, outcome, summary, ()), recorder


def write_outputs(outputs: RunOutputs, recorder: Recorder, out: Path, figures: bool = True) -> list[Path]:
    """results.csv, summary.json and (``figures``) the figures of a run, into ``out``."""
    files: list[Path] = []
    try:
        recorder.write_csv(out / "results.csv")
        files.append(out / "results.csv")
        files.append(write_text(out / "summary.json", json.dumps(outputs.summary, indent=2) + "\n"))
        if figures:
            files.extend(draw_figures(outputs.scenario, outputs.result, out))
    except Interrupted as stop:
        if stop.time is None:
            stop.time = outputs.outcome.time
        raise
    return files


def draw_figures(scenario: Scenario, result: np.ndarray, out_dir: Path) -> Sequence[Path]:
    """The paper's panels (those the result has columns for) and the scenario's own plots."""
    files = list(paper_figures(result, out_dir / "figures", scenario.name))
    names = set(result.dtype.names)
    for plot in scenario.plots:
        ys = [y for y in plot.y if y in names]
        if plot.x in names and ys:
            files.append(scenario_plot(result, plot.x, ys, out_dir / "figures" / f"{plot.name}.png",
                                       f"{plot.name} - {scenario.name}"))
    return files
