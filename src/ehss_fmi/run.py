"""Run one scenario end to end: FMUs ready, co-simulation, results, summary and figures.

This is what ``ehss-fmi run SCENARIO`` does, as a Python function::

    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.run import run_scenario

    scenario = load_scenario("scenarios/paper_step_200kg.toml")
    outputs = run_scenario(scenario, "out/paper_step_200kg")
    outputs.result["plant.x"]          # numpy structured array, 'time' first
    outputs.summary["metrics"]         # what summary.json holds

Files in the output directory: ``results.csv``, ``summary.json`` and PNG figures. Each
is written to a temporary name and renamed, so a file that exists is complete; a run
that fails leaves no results file behind.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .atomic import write_text
from .figures import paper_figures, scenario_plot
from .master import Outcome, ProgressReporter
from .metrics import response_metrics
from .scenario import Scenario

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
    (:func:`ehss_fmi.fmu.rebuild.refresh_project_fmu`: a vendor's FMU under a project name
    is never touched). Returns the paths that were (re)built."""
    from .fmu.rebuild import refresh_project_fmu

    return [Path(c.fmu_path) for c in scenario.components if refresh_project_fmu(c.fmu_path)]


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
    if build:
        prepare_fmus(scenario)
    recorder = scenario.recorder()
    observers: list = [recorder]
    if progress is not None:
        observers.append(ProgressReporter(progress))
    with scenario.execution(observers) as execution:
        outcome = execution.run()
    if not outcome.completed:
        raise RunFailed(f"{scenario.source}: run stopped at t = {outcome.time:g} s: {outcome.message}")
    result = recorder.result
    summary = summarize(scenario, result, outcome)
    files: list[Path] = []
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        recorder.write_csv(out / "results.csv")  # temporary name, then rename
        files.append(out / "results.csv")
        files.append(write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n"))
        if figures:
            files.extend(draw_figures(scenario, result, out))
    return RunOutputs(scenario, result, outcome, summary, tuple(files))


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
