"""Running the four checks and writing the report (:func:`run_validation`)."""

from __future__ import annotations

import logging
import time as _time
from pathlib import Path
from typing import Callable, Dict, List, Optional

from .closed_loop import closed_loop_study
from .fmus import prepare_fmus, validate_fmus
from .plant import plant_study
from .report import convergence_figure, plant_figure, render_report, write_text_atomic
from .settings import Settings
from .verdicts import (Check, Report, evaluate_algorithms, evaluate_convergence, evaluate_fmu_problems,
                       evaluate_plant)


def run_validation(settings: Settings, out_dir, progress: Optional[Callable[[str], None]] = None,
                   force: bool = False) -> Report:
    """Run the four checks, write ``out_dir/validation.md`` and figures.

    ``out_dir`` is published as a whole (:class:`ehss_fmi.atomic.OutputDirectory`): it
    holds a complete report or what it held before; a folder holding files that no
    earlier ehss-fmi run wrote is not replaced unless ``force``.
    """
    from ..atomic import OutputDirectory

    out = Path(out_dir)
    with OutputDirectory(out, info={"source": "validation", "scenario": "validate"},
                         force=force) as output:
        with output.staging() as stage:
            report = _run_validation(settings, stage, progress)
    report.path = out / "validation.md"
    return report


def _run_validation(settings: Settings, out: Path, progress: Optional[Callable[[str], None]]
                    ) -> Report:
    progress = progress or (lambda s: None)
    t_start = _time.perf_counter()
    checks: List[Check] = []
    fmu_problems: Dict[str, List[str]] = {}
    plant = loop = None
    figures: Dict[str, str] = {}
    master_log = logging.getLogger("ehss_fmi.master")
    old_level = master_log.level
    master_log.setLevel(logging.ERROR)   # the unconnected F_ext input is expected
    try:
        try:
            paths = prepare_fmus(settings)
            fmu_problems = validate_fmus(paths)
            checks.append(evaluate_fmu_problems(fmu_problems))
        except Exception as error:
            checks.append(Check("fmus", "FMPy validation of every FMU", False,
                                [f"building or validating the FMUs failed: {error}"]))
        progress("FMPy validation")
        try:
            plant = plant_study(settings, progress)
            checks.append(evaluate_plant(plant, settings.plant_tolerance,
                                         settings.plant_min_pressure_ratio))
            figures["plant"] = plant_figure(plant, settings.plant_schedule,
                                            out / "figures" / "plant.png").relative_to(out).as_posix()
        except Exception as error:
            checks.append(Check("plant", "FMI 2.0 co-simulation plant against FMI 3.0 model "
                                         "exchange (CVode)", False, [f"run failed: {error}"]))
        try:
            loop = closed_loop_study(settings, progress)
            conv = evaluate_convergence(loop.series, settings.order_band,
                                        settings.asymptotic_max_step)
            checks.append(conv)
            checks.append(evaluate_algorithms(loop.pairs, settings.order_band,
                                              settings.asymptotic_max_step))
            figures["convergence"] = convergence_figure(
                loop.series, loop.pairs, out / "figures" / "convergence.png").relative_to(out).as_posix()
        except Exception as error:
            checks.append(Check("closed_loop", "Closed loop: co-simulation against the "
                                               "continuous EhssClosedLoop (CVode)", False,
                                [f"run failed: {error}"]))
            checks.append(Check("algorithms", "Gauss-Seidel against Jacobi", False,
                                ["not run: the closed-loop study failed"]))
    finally:
        master_log.setLevel(old_level)
    report = Report(checks, settings, wall_time=_time.perf_counter() - t_start)
    text = render_report(report, fmu_problems, plant, loop, figures)
    report.path = write_text_atomic(out / "validation.md", text)
    return report


def task_count(settings: Settings) -> int:
    n = 1 + 1 + len(settings.plant_steps)
    per_mass = 1 + 2 * len(settings.steps) + (1 if settings.shipped_config else 0)
    n += len(settings.masses) * per_mass
    if settings.pid_scenario is not None:
        n += 2 * len(settings.pid_steps)
    return n
