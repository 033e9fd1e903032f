"""Layer 6: ``ehss-fmi validate``, the FMUs checked against FMPy and against each other.

Four checks, each a :class:`Check` with a pass/fail verdict (see docs/validation.md):

1. ``fmus``: every FMU in ``fmus/`` and ``fmus/fmi3/`` (and a ``--plant`` FMU) passes
   ``fmpy validate`` with no problem. The project's FMUs are (re)built first when missing
   or stale.
2. ``plant``: the FMI 2.0 co-simulation plant, driven by a piecewise-constant current and
   external force (a schedule that takes \\|P_L\\| above 0.9 P_s), against the FMI 3.0
   model-exchange plant under FMPy's CVode (rtol 1e-10), at communication steps 1e-5,
   1e-4 and 1e-3 s: max relative error in x and P_L at most 1e-6.
3. ``closed_loop``: the co-simulation (FMI 2.0 plant + SMC + reference through the
   master) against the continuous ``EhssClosedLoop`` (FMI 3.0 ME, CVode), for several load
   masses and communication steps: max errors in x and u, their observed order of
   convergence (about 1 for the zero-order hold) and a log-log plot.
4. ``algorithms``: Gauss-Seidel against Jacobi at the same steps; for the stateless SMC
   they coincide bit for bit, for the PID (its integral is a state) both converge at
   order 1 with slightly different constants.

Python API::

    from ehss_fmi.validation import full_settings, quick_settings, run_validation
    report = run_validation(quick_settings(), "out/validation")
    report.passed, report.path, [c.passed for c in report.checks]

The pure evaluation functions (:func:`evaluate_fmu_problems`, :func:`evaluate_plant`,
:func:`evaluate_convergence`, :func:`evaluate_algorithms`, :func:`observed_orders`) take
measured numbers, so each verdict can be tested on constructed inputs.

The parts: :mod:`.settings` (what is run), :mod:`.verdicts` (results and verdicts),
:mod:`.fmus` (check 1), :mod:`.plant` (check 2), :mod:`.closed_loop` (checks 3 and 4),
:mod:`.report` (``validation.md`` and figures), :mod:`.run` (:func:`run_validation`).
The command line (``ehss-fmi validate``) is wired in :mod:`ehss_fmi.cli`.
"""

from __future__ import annotations

from .closed_loop import (CLOSED_LOOP_CONTROLLER, CLOSED_LOOP_REFERENCE, NOMINAL_MODEL, NOMINAL_NAMES,
                          PLANT_NAMES, ClosedLoopStudy, closed_loop_start_values, closed_loop_study,
                          pid_pair, pid_reference, retarget, run_cosim)
from .fmus import prepare_fmus, validate_fmus
from .plant import input_signal, plant_study, run_me, run_plant_cs, schedule_value
from .report import (convergence_figure, pair_table, plant_figure, plant_table, render_report,
                     series_table, write_text_atomic)
from .run import run_validation, task_count
from .settings import P_S_DEFAULT, PLANT_SCHEDULE, Segment, Settings, full_settings, quick_settings
from .verdicts import (AlgorithmPair, Check, PlantStudy, Report, Series, evaluate_algorithms,
                       evaluate_convergence, evaluate_fmu_problems, evaluate_plant, evaluate_series,
                       observed_orders, relative_error)

__all__ = [
    "AlgorithmPair", "CLOSED_LOOP_CONTROLLER", "CLOSED_LOOP_REFERENCE", "Check", "ClosedLoopStudy",
    "NOMINAL_MODEL", "NOMINAL_NAMES", "PLANT_NAMES", "PLANT_SCHEDULE", "P_S_DEFAULT", "PlantStudy",
    "Report", "Segment", "Series", "Settings", "closed_loop_start_values", "closed_loop_study",
    "convergence_figure", "evaluate_algorithms", "evaluate_convergence", "evaluate_fmu_problems",
    "evaluate_plant", "evaluate_series", "full_settings", "input_signal", "observed_orders",
    "pair_table", "pid_pair", "pid_reference", "plant_figure", "plant_study", "plant_table",
    "prepare_fmus", "quick_settings", "relative_error", "render_report", "retarget", "run_cosim",
    "run_me", "run_plant_cs", "run_validation", "schedule_value", "series_table", "task_count",
    "validate_fmus", "write_text_atomic",
]
