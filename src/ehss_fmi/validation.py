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
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time as _time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

# --------------------------------------------------------------------------- settings

P_S_DEFAULT = 10e6
"""Supply pressure of Table 1 (Pa); the plant check reports \\|P_L\\| / P_s."""


@dataclass(frozen=True)
class Segment:
    """From ``time`` (s) on, the plant's inputs are ``u`` (A) and ``F_ext`` (N)."""

    time: float
    u: float
    F_ext: float


PLANT_SCHEDULE: Tuple[Segment, ...] = (
    Segment(0.00, 0.01, 0.0),        # extend (about the paper's current level)
    Segment(0.03, -0.02, 0.0),       # retract, twice as fast
    Segment(0.06, 0.005, 0.0),       # small positive current
    Segment(0.09, 0.0, -30e3),       # valve closed, 30 kN load step: P_L peaks at 0.93 P_s
    Segment(0.16, 0.01, -30e3),      # extend against the load (sqrt(P_s - P_L) ~ 0.7 sqrt(P_s))
    Segment(0.20, -0.01, -30e3),     # retract under load (sqrt(P_s + P_L) > sqrt(P_s))
    Segment(0.24, 0.0, 0.0),         # load released, valve closed: P_L swings negative
    Segment(0.27, 0.02, 0.0),        # large positive current
)
"""Piecewise-constant inputs of the plant check (breakpoints on the 1e-3 s grid).

The 30 kN step load with the valve closed compresses the locked oil column: the
hydraulic mode (about 500 rad/s at 200 kg, damping ratio about 0.1) rings, and its first
pressure peak is about 1.7 times the static load pressure 30 kN / Omega = 0.54 P_s,
i.e. 0.93 P_s. Pushing the piston against the spring with the valve open would need
u * t of about 1.9 A s to reach 0.9 P_s (the flow vanishes as P_L -> P_s), far beyond
the currents of order 0.01 A the paper uses."""


@dataclass(frozen=True)
class Settings:
    """What :func:`run_validation` does. :func:`full_settings` / :func:`quick_settings`."""

    fmu_dir: Path = Path("fmus")
    scenario: Path = Path("scenarios/paper_step_200kg.toml")
    pid_scenario: Optional[Path] = Path("scenarios/paper_step_200kg_pid.toml")
    plant_fmu: Optional[Path] = None
    """An FMI 2.0 co-simulation plant replacing ``fmus/EhssPlant.fmu`` in checks 2-4
    (same variable names as ours); validated in check 1 as well."""
    build: bool = True
    rtol: float = 1e-10
    # check 2
    plant_steps: Tuple[float, ...] = (1e-5, 1e-4, 1e-3)
    plant_stop: float = 0.3
    plant_schedule: Tuple[Segment, ...] = PLANT_SCHEDULE
    plant_mass: float = 200.0
    plant_tolerance: float = 1e-6
    plant_min_pressure_ratio: float = 0.9
    # check 3
    masses: Tuple[float, ...] = (20.0, 135.0, 250.0)
    steps: Tuple[float, ...] = (2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)
    stop: float = 1.5
    asymptotic_max_step: float = 5e-4
    """Steps above this are outside the asymptotic range (the sampled SMC chatters at 1e-3
    s and settles late at 2e-3 s, model notes): they are reported, not checked."""
    order_band: Tuple[float, float] = (0.75, 1.5)
    chatter_after: float = 0.02
    shipped_config: bool = True
    """Also run the scenario as shipped (measured acceleration in s) at the finest step."""
    # check 4
    pid_K_i: float = 5.0
    pid_steps: Tuple[float, ...] = (1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)
    quick: bool = False


def full_settings(**changes) -> Settings:
    """The full study (what ``ehss-fmi validate`` runs)."""
    return replace(Settings(), **changes)


def quick_settings(**changes) -> Settings:
    """The reduced CI form (``--quick``): 20 and 250 kg, three steps, 0.3 s."""
    base = Settings(plant_stop=0.3, masses=(20.0, 250.0), steps=(5e-4, 2.5e-4, 1.25e-4), stop=0.3,
                    pid_steps=(5e-4, 2.5e-4, 1.25e-4), quick=True)
    return replace(base, **changes)


# --------------------------------------------------------------------------- results


@dataclass
class Check:
    """One check's verdict. ``failures`` say why it failed; ``notes`` explain numbers."""

    key: str
    title: str
    passed: bool
    failures: List[str] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)


@dataclass
class PlantStudy:
    """Check 2's numbers: relative errors per communication step and signal."""

    errors: Dict[float, Dict[str, float]]
    max_pressure_ratio: float
    wall: Dict[float, float] = field(default_factory=dict)
    curves: Optional[Dict[str, np.ndarray]] = None


@dataclass
class Series:
    """Max errors of one configuration over the communication steps (largest first)."""

    label: str
    steps: Tuple[float, ...]
    error_x: Tuple[float, ...]
    error_u: Tuple[float, ...]
    chatter: Tuple[float, ...] = ()
    wall: Tuple[float, ...] = ()

    @property
    def order_x(self) -> List[float]:
        return observed_orders(self.steps, self.error_x)

    @property
    def order_u(self) -> List[float]:
        return observed_orders(self.steps, self.error_u)


@dataclass
class AlgorithmPair:
    """Jacobi and Gauss-Seidel runs of one configuration; ``max_difference`` is
    max \\|x_GS - x_J\\| + max \\|u_GS - u_J\\| over every step (0 if bit-identical)."""

    label: str
    jacobi: Series
    gauss_seidel: Series
    max_difference: float
    stateless: bool


@dataclass
class Report:
    checks: List[Check]
    settings: Settings
    path: Optional[Path] = None
    wall_time: float = 0.0

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


# --------------------------------------------------------------------------- evaluation


def observed_orders(steps: Sequence[float], errors: Sequence[float]) -> List[float]:
    """p_i = log(e_i / e_{i+1}) / log(h_i / h_{i+1}) for successive steps (nan if an error
    is not positive and finite): the exponent p in e ~ C h^p between two refinements."""
    if len(steps) != len(errors):
        raise ValueError(f"{len(steps)} steps but {len(errors)} errors")
    out = []
    for (h0, e0), (h1, e1) in zip(zip(steps, errors), zip(steps[1:], errors[1:])):
        if not (e0 > 0 and e1 > 0 and math.isfinite(e0) and math.isfinite(e1)) or h0 == h1:
            out.append(math.nan)
        else:
            out.append(math.log(e0 / e1) / math.log(h0 / h1))
    return out


def evaluate_fmu_problems(problems: Mapping[str, Sequence[str]]) -> Check:
    """Check 1: every FMU validated with no problem (and at least one FMU)."""
    check = Check("fmus", "FMPy validation of every FMU", True)
    if not problems:
        check.passed = False
        check.failures.append("no FMU found")
    for name, found in problems.items():
        for problem in found:
            check.passed = False
            check.failures.append(f"{name}: {problem}")
    return check


def relative_error(values: np.ndarray, reference: np.ndarray) -> float:
    """max \\|values - reference\\| / max \\|reference\\| (inf if shapes differ or not finite)."""
    values, reference = np.asarray(values, float), np.asarray(reference, float)
    if values.shape != reference.shape or not np.all(np.isfinite(values)):
        return math.inf
    scale = float(np.max(np.abs(reference)))
    if scale == 0.0:
        return float(np.max(np.abs(values)))
    return float(np.max(np.abs(values - reference))) / scale


def evaluate_plant(study: PlantStudy, tolerance: float = 1e-6,
                   min_pressure_ratio: float = 0.9,
                   signals: Sequence[str] = ("x", "P_L")) -> Check:
    """Check 2: relative errors of ``signals`` at every step <= ``tolerance`` and the
    schedule reached \\|P_L\\| > ``min_pressure_ratio`` P_s (so the check covered it)."""
    check = Check("plant", "FMI 2.0 co-simulation plant against FMI 3.0 model exchange (CVode)",
                  True)
    if not study.errors:
        check.passed = False
        check.failures.append("no communication step was run")
    for step, errors in sorted(study.errors.items()):
        for name in signals:
            err = errors.get(name, math.inf)
            if not err <= tolerance:
                check.passed = False
                check.failures.append(f"step {step:g} s: relative error in {name} = {err:.3g} "
                                      f"> {tolerance:g}")
    if not study.max_pressure_ratio > min_pressure_ratio:
        check.passed = False
        check.failures.append(f"max |P_L|/P_s = {study.max_pressure_ratio:.3f} did not exceed "
                              f"{min_pressure_ratio:g}: the schedule missed the high-pressure regime")
    return check


def evaluate_series(series: Series, band: Tuple[float, float], asymptotic_max_step: float
                    ) -> List[str]:
    """Failures of one convergence series: over the steps <= ``asymptotic_max_step`` the
    errors in x and u decrease strictly and the finest halving's order lies in ``band``."""
    failures = []
    keep = [i for i, h in enumerate(series.steps) if h <= asymptotic_max_step * (1 + 1e-12)]
    if len(keep) < 2:
        return [f"{series.label}: fewer than two steps <= {asymptotic_max_step:g} s"]
    steps = [series.steps[i] for i in keep]
    for name, errors in (("x", series.error_x), ("u", series.error_u)):
        errs = [errors[i] for i in keep]
        if not all(math.isfinite(e) for e in errs):
            failures.append(f"{series.label}: non-finite error in {name}")
            continue
        for (h0, e0), (h1, e1) in zip(zip(steps, errs), zip(steps[1:], errs[1:])):
            if not e1 < e0:
                failures.append(f"{series.label}: error in {name} does not decrease from "
                                f"h = {h0:g} s ({e0:.3g}) to {h1:g} s ({e1:.3g})")
        order = observed_orders(steps[-2:], errs[-2:])[0]
        if not band[0] <= order <= band[1]:
            failures.append(f"{series.label}: observed order in {name} = {order:.3g} between "
                            f"h = {steps[-2]:g} and {steps[-1]:g} s, outside "
                            f"[{band[0]:g}, {band[1]:g}]")
    return failures


def evaluate_convergence(series: Sequence[Series], band: Tuple[float, float] = (0.75, 1.5),
                         asymptotic_max_step: float = 5e-4) -> Check:
    """Check 3: every series converges (see :func:`evaluate_series`)."""
    check = Check("closed_loop", "Closed loop: co-simulation against the continuous "
                                 "EhssClosedLoop (CVode)", True)
    if not series:
        check.passed = False
        check.failures.append("no closed-loop run")
    for s in series:
        failures = evaluate_series(s, band, asymptotic_max_step)
        check.failures.extend(failures)
        check.passed = check.passed and not failures
    return check


def evaluate_algorithms(pairs: Sequence[AlgorithmPair], band: Tuple[float, float] = (0.75, 1.5),
                        asymptotic_max_step: float = 5e-4) -> Check:
    """Check 4: with a stateless controller Gauss-Seidel and Jacobi give identical results
    (docs/master.md: the controller's step changes nothing); with a stateful one both
    converge (:func:`evaluate_series`)."""
    check = Check("algorithms", "Gauss-Seidel against Jacobi", True)
    if not pairs:
        check.passed = False
        check.failures.append("no Gauss-Seidel/Jacobi pair was run")
    for pair in pairs:
        if pair.stateless and not pair.max_difference == 0.0:
            check.passed = False
            check.failures.append(
                f"{pair.label}: Gauss-Seidel differs from Jacobi by {pair.max_difference:.3g} "
                "although the controller is stateless (its step cannot change its output)")
        for s in (pair.jacobi, pair.gauss_seidel):
            failures = evaluate_series(s, band, asymptotic_max_step)
            check.failures.extend(failures)
            check.passed = check.passed and not failures
    return check


# --------------------------------------------------------------------------- running FMUs


def _find(path: Path) -> Path:
    """``path`` as given, else relative to the source checkout (scenarios/ live there)."""
    if path.exists() or path.is_absolute():
        return path
    candidate = Path(__file__).resolve().parents[2] / path
    return candidate if candidate.exists() else path


def prepare_fmus(settings: Settings) -> List[Path]:
    """Rebuild the project's FMUs that are missing or stale; returns every FMU to validate.

    A file that carries no ehss-fmi build record (a vendor's FMU put in place of ours,
    under our file name) is never rebuilt or overwritten, as in ``ehss-fmi run``.
    """
    fmu_dir = Path(settings.fmu_dir)
    if settings.build:
        from .fmu import build, build3
        from .fmu.rebuild import refresh_project_fmu

        for path in [build.fmu_path(fmu_dir, m) for m in build.Model] + [
                fmu_dir / "fmi3" / f"{identifier}.fmu" for identifier, _ in build3.MODELS]:
            refresh_project_fmu(path, check=False)  # check 1 validates them all
    paths = sorted(fmu_dir.glob("*.fmu")) + sorted((fmu_dir / "fmi3").glob("*.fmu"))
    if settings.plant_fmu is not None and Path(settings.plant_fmu).resolve() not in {
            p.resolve() for p in paths}:
        paths.append(Path(settings.plant_fmu))
    return paths


def validate_fmus(paths: Sequence[Path]) -> Dict[str, List[str]]:
    """``fmpy validate`` (``fmpy.validation.validate_fmu``) of each FMU: name -> problems."""
    from fmpy.validation import validate_fmu

    out = {}
    for path in paths:
        try:
            out[str(path)] = list(validate_fmu(str(path)))
        except Exception as error:  # a broken file is a validation problem, not a crash
            out[str(path)] = [f"cannot be validated: {error}"]
    return out


def schedule_value(schedule: Sequence[Segment], t: float) -> Segment:
    """The segment in force at ``t`` (the last one starting at or before it)."""
    current = schedule[0]
    for seg in schedule:
        if seg.time <= t + 1e-12:
            current = seg
    return current


def input_signal(schedule: Sequence[Segment], stop: float) -> np.ndarray:
    """FMPy input table for ``schedule``: each breakpoint repeated (old value, new value),
    so FMPy's ``Input`` makes a true step there (an input event, after which CVode is
    re-initialized) instead of interpolating linearly between samples."""
    rows = []
    for i, seg in enumerate(schedule):
        if i > 0:
            prev = schedule[i - 1]
            rows.append((seg.time, prev.u, prev.F_ext))
        rows.append((seg.time, seg.u, seg.F_ext))
    rows.append((stop, schedule[-1].u, schedule[-1].F_ext))
    return np.array(rows, dtype=[("time", float), ("u", float), ("F_ext", float)])


def run_plant_cs(fmu: Path, schedule: Sequence[Segment], step: float, stop: float,
                 start_values: Optional[Mapping[str, float]] = None,
                 outputs: Sequence[str] = ("x", "v", "P_L")) -> np.ndarray:
    """An FMI 2.0 CS plant stepped with FMPy's low-level API, inputs from ``schedule``
    set at each communication point t_n = n*step and held over the step (zero-order
    hold, as the master does). Returns an (N+1, 1+len(outputs)) array: time, outputs."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = extract(str(fmu))
    n = int(round(stop / step))
    out = np.full((n + 1, 1 + len(outputs)), np.nan)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    try:
        slave.instantiate()
        try:
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            for name, value in (start_values or {}).items():
                slave.setReal([vr[name]], [float(value)])
            slave.exitInitializationMode()
            out_vrs = [vr[name] for name in outputs]
            in_vrs = [vr["u"], vr["F_ext"]]
            for i in range(n + 1):
                t = i * step
                out[i, 0] = t
                out[i, 1:] = slave.getReal(out_vrs)
                if i == n:
                    break
                seg = schedule_value(schedule, t)
                slave.setReal(in_vrs, [seg.u, seg.F_ext])
                slave.doStep(currentCommunicationPoint=t, communicationStepSize=step)
            slave.terminate()
        finally:
            slave.freeInstance()
    finally:
        shutil.rmtree(unzipped, ignore_errors=True)
    return out


def run_me(fmu: Path, stop: float, interval: float, rtol: float,
           start_values: Optional[Mapping[str, float]] = None,
           signal: Optional[np.ndarray] = None, outputs: Sequence[str] = ("x",)) -> np.ndarray:
    """An FMI 3.0 ME FMU under FMPy's CVode; results every ``interval`` (events not recorded)."""
    from fmpy import simulate_fmu

    return simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode",
                        relative_tolerance=rtol, stop_time=stop, output_interval=interval,
                        start_values=dict(start_values or {}), input=signal,
                        output=list(outputs), record_events=False)


def _subsample(ref_time: np.ndarray, step: float, ref_step: float, n_points: int) -> np.ndarray:
    """Indices of the reference grid at t_n = n*step (``step`` a multiple of ``ref_step``)."""
    k = int(round(step / ref_step))
    if abs(k * ref_step - step) > 1e-9 * step:
        raise ValueError(f"step {step!r} is not a multiple of {ref_step!r}")
    idx = np.arange(n_points) * k
    if idx[-1] >= len(ref_time):
        raise ValueError(f"reference has {len(ref_time)} points, need {idx[-1] + 1}")
    return idx


def plant_study(settings: Settings, progress: Callable[[str], None] = lambda s: None
                ) -> PlantStudy:
    """Check 2's runs: one CVode reference on the finest grid, one CS run per step."""
    fmu2 = Path(settings.plant_fmu or Path(settings.fmu_dir) / "EhssPlant.fmu")
    fmu3 = Path(settings.fmu_dir) / "fmi3" / "EhssPlant.fmu"
    schedule, stop = settings.plant_schedule, settings.plant_stop
    finest = min(settings.plant_steps)
    start = {"m": settings.plant_mass}
    ref = run_me(fmu3, stop, finest, settings.rtol, start, input_signal(schedule, stop),
                 ("x", "v", "P_L"))
    progress("plant: CVode reference")
    errors, wall = {}, {}
    curves = {"time": ref["time"], "x": ref["x"], "P_L": ref["P_L"]}
    for step in settings.plant_steps:
        t0 = _time.perf_counter()
        cs = run_plant_cs(fmu2, schedule, step, stop, start)
        wall[step] = _time.perf_counter() - t0
        idx = _subsample(ref["time"], step, finest, len(cs))
        if np.max(np.abs(ref["time"][idx] - cs[:, 0])) > 1e-9:
            raise RuntimeError("reference and co-simulation grids disagree")
        errors[step] = {name: relative_error(cs[:, j + 1], ref[name][idx])
                        for j, name in enumerate(("x", "v", "P_L"))}
        progress(f"plant: step {step:g} s")
    p_s = P_S_DEFAULT
    max_ratio = float(np.max(np.abs(ref["P_L"]))) / p_s
    return PlantStudy(errors, max_ratio, wall, curves)


# --------------------------------------------------------------------------- closed loop

CLOSED_LOOP_CONTROLLER = ("lambda", "lambda_0", "m_n", "m_min", "m_max", "mu_0", "smoothing",
                          "smoothing_gain", "u_max")
CLOSED_LOOP_REFERENCE = ("profile", "amplitude", "offset", "step_time", "duration", "frequency",
                         "phase", "transition", "n_breakpoints") + tuple(
    f"{c}_{i}" for c in "tx" for i in range(1, 9))
PLANT_NAMES = ("m", "b", "Omega", "V_t", "C_tm", "k", "beta_e", "Cd_w_sqrt_rho", "P_s", "K_v",
               "tau_v", "x0", "v0", "P_L0", "x_v0")
NOMINAL_NAMES = ("b", "Omega", "V_t", "C_tm", "k", "beta_e", "Cd_w_sqrt_rho", "P_s", "K_v")
NOMINAL_MODEL = 1
"""SmcController ``acceleration_source`` = NOMINAL_MODEL: s from eq. 1 at m_n, as the
closed-loop FMU does by default: the convergence study runs both sides this way, because
the measured-acceleration loop at 20 kg chatters at steps of 2.5e-4 s and above."""


def retarget(scenario, fmu_dir: Path, plant_fmu: Optional[Path] = None):
    """``scenario`` with the project's FMI 2.0 FMUs taken from ``fmu_dir`` (by file name)
    and, if given, ``plant_fmu`` as the plant."""
    from .fmu.build import Model

    ours = {m.filename for m in Model}
    for comp in scenario.components:
        if Path(comp.fmu_path).name in ours:
            scenario = scenario.with_component(
                comp.name, fmu=(Path(fmu_dir) / Path(comp.fmu_path).name).resolve())
    if plant_fmu is not None:
        scenario = scenario.with_component("plant", fmu=Path(plant_fmu).resolve())
    return scenario


def closed_loop_start_values(scenario, mass: float) -> Tuple[Dict[str, float], List[str]]:
    """EhssClosedLoop parameters equivalent to ``scenario`` (plant, controller, reference
    components) at load mass ``mass``, and the differences that cannot be mirrored."""
    from .physics.parameters import PlantParameters

    plant = dict(scenario.component("plant").parameters)
    controller = dict(scenario.component("controller").parameters)
    reference = dict(scenario.component("reference").parameters)
    values: Dict[str, float] = {k: v for k, v in plant.items() if k in PLANT_NAMES}
    values["m"] = mass
    values.update({k: v for k, v in controller.items() if k in CLOSED_LOOP_CONTROLLER})
    values.update({k: v for k, v in reference.items() if k in CLOSED_LOOP_REFERENCE})
    notes = []
    defaults = PlantParameters()
    for name in NOMINAL_NAMES:
        plant_value = plant.get(name, getattr(defaults, name))
        ctl_value = controller.get(name, getattr(defaults, name))
        if plant_value != ctl_value:
            notes.append(f"controller's nominal {name} = {ctl_value!r} differs from the plant's "
                         f"{plant_value!r}; EhssClosedLoop uses the plant's for both")
    source = controller.get("acceleration_source", 0)
    if source != NOMINAL_MODEL:
        notes.append("the scenario's SmcController takes d2x/dt2 in s from the plant's measured "
                     "acceleration (acceleration_source = 0); the convergence study runs both "
                     "sides with acceleration_source = 1 (eq. 1 at m_n), whose sampled loop is "
                     "in its asymptotic range from 5e-4 s at every mass; the shipped "
                     "configuration is compared with EhssClosedLoop(acceleration_source = 0) "
                     "at the finest step below")
    for name in sorted(set(controller) - set(CLOSED_LOOP_CONTROLLER) - set(NOMINAL_NAMES)
                       - {"acceleration_source"}):
        notes.append(f"controller parameter {name} has no EhssClosedLoop counterpart")
    return values, notes


def run_cosim(scenario, step: float, stop: float, algorithm, variables: Sequence[str],
              order: Optional[Tuple[str, ...]] = None) -> Tuple[np.ndarray, float]:
    """Run ``scenario`` through the master with ``step``, ``stop`` and ``algorithm``;
    returns (structured result every step, wall time)."""
    from .master import Recorder

    sc = scenario.with_experiment(step=step, stop=stop, algorithm=algorithm, order=order)
    recorder = Recorder(list(variables))
    t0 = _time.perf_counter()
    with sc.execution([recorder]) as execution:
        outcome = execution.run()
    wall = _time.perf_counter() - t0
    if not outcome.completed:
        raise RuntimeError(f"co-simulation (step {step:g} s) stopped at t = {outcome.time:g} s: "
                           f"{outcome.message}")
    return recorder.result, wall


def _max_abs(a: np.ndarray, b: np.ndarray) -> float:
    d = np.abs(np.asarray(a, float) - np.asarray(b, float))
    return float(np.max(d)) if np.all(np.isfinite(d)) else math.inf


@dataclass
class ClosedLoopStudy:
    series: List[Series]                     # Jacobi, one per mass
    pairs: List[AlgorithmPair]               # Jacobi vs Gauss-Seidel, per mass + PID
    notes: List[str]
    reference_chatter: Dict[float, float]    # mass -> max |s|/|s(0)| after chatter_after (CVode)
    shipped: Dict[float, Tuple[float, float, float]]  # mass -> (step, max dx, max du)
    reference_wall: Dict[float, float] = field(default_factory=dict)


def _chatter(time: np.ndarray, s: np.ndarray, after: float) -> float:
    s0 = abs(float(s[0]))
    tail = np.abs(s[time >= after - 1e-12])
    return float(np.max(tail)) / s0 if s0 > 0 and tail.size else math.nan


def closed_loop_study(settings: Settings, progress: Callable[[str], None] = lambda s: None
                      ) -> ClosedLoopStudy:
    """Checks 3 and 4: co-simulations against the CVode closed loop (and the PID runs)."""
    from .master import Algorithm
    from .scenario import load_scenario

    base = retarget(load_scenario(_find(Path(settings.scenario))), settings.fmu_dir,
                    settings.plant_fmu)
    fmu3 = Path(settings.fmu_dir) / "fmi3" / "EhssClosedLoop.fmu"
    steps = tuple(sorted(settings.steps, reverse=True))
    finest = steps[-1]
    series, pairs, notes = [], [], []
    chatter_ref, shipped, ref_wall = {}, {}, {}
    variables = ("plant.x", "controller.u", "controller.s")
    for mass in settings.masses:
        values, mass_notes = closed_loop_start_values(base, mass)
        for note in mass_notes:
            if note not in notes:
                notes.append(note)
        t0 = _time.perf_counter()
        ref = run_me(fmu3, settings.stop, finest, settings.rtol, values, None, ("x", "u", "s"))
        ref_wall[mass] = _time.perf_counter() - t0
        chatter_ref[mass] = _chatter(ref["time"], ref["s"], settings.chatter_after)
        progress(f"closed loop {mass:g} kg: CVode reference")
        scenario = (base.with_component("plant", parameters={"m": mass})
                    .with_component("controller", parameters={"acceleration_source": NOMINAL_MODEL}))
        runs = {}
        for algorithm in (Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL):
            ex, eu, ch, wall, results = [], [], [], [], []
            for step in steps:
                res, w = run_cosim(scenario, step, settings.stop, algorithm, variables)
                idx = _subsample(ref["time"], step, finest, len(res))
                ex.append(_max_abs(res["plant.x"], ref["x"][idx]))
                eu.append(_max_abs(res["controller.u"], ref["u"][idx]))
                ch.append(_chatter(res["time"], res["controller.s"], settings.chatter_after))
                wall.append(w)
                results.append(res)
                progress(f"closed loop {mass:g} kg: {algorithm.name.lower()} {step:g} s")
            runs[algorithm] = (Series(f"SMC {mass:g} kg ({algorithm.name.lower()})", steps,
                                      tuple(ex), tuple(eu), tuple(ch), tuple(wall)), results)
        (sj, rj), (sg, rg) = runs[Algorithm.JACOBI], runs[Algorithm.GAUSS_SEIDEL]
        sj.label = f"SMC {mass:g} kg"
        diff = max(_max_abs(a["plant.x"], b["plant.x"]) + _max_abs(a["controller.u"], b["controller.u"])
                   for a, b in zip(rj, rg))
        series.append(sj)
        pairs.append(AlgorithmPair(f"SMC {mass:g} kg", sj, sg, diff, stateless=True))
        if settings.shipped_config:
            # the shipped configuration against EhssClosedLoop configured the same way
            source = base.component("controller").parameters.get("acceleration_source", NOMINAL_MODEL)
            shipped_ref = run_me(fmu3, settings.stop, finest, settings.rtol,
                                 dict(values, acceleration_source=source), None, ("x", "u", "s"))
            shipped_sc = base.with_component("plant", parameters={"m": mass})
            res, _ = run_cosim(shipped_sc, finest, settings.stop, Algorithm.JACOBI, variables)
            idx = _subsample(shipped_ref["time"], finest, finest, len(res))
            shipped[mass] = (finest, _max_abs(res["plant.x"], shipped_ref["x"][idx]),
                             _max_abs(res["controller.u"], shipped_ref["u"][idx]))
            progress(f"closed loop {mass:g} kg: shipped configuration")
    if settings.pid_scenario is not None:
        pairs.append(pid_pair(settings, progress))
    return ClosedLoopStudy(series, pairs, notes, chatter_ref, shipped, ref_wall)


def pid_reference(scenario, K_i: float, stop: float, step: float) -> Dict[str, np.ndarray]:
    """The continuous PID loop (u = K_p e + K_i int e + K_d (v_ref - v), integral a state)
    solved by scipy DOP853 (rtol 1e-12) with ``physics.plant.derivatives``, on t = n*step."""
    from scipy.integrate import solve_ivp

    from .physics import plant as _plant
    from .physics.parameters import PlantParameters

    pp = {k: v for k, v in scenario.component("plant").parameters.items() if k in PLANT_NAMES
          and k not in ("x0", "v0", "P_L0", "x_v0")}
    p = PlantParameters(**pp)
    c = dict(scenario.component("controller").parameters)
    K_p, K_d = c.get("K_p", 30.0), c.get("K_d", 0.0)
    if c.get("u_max", 0.0) > 0.0:
        raise ValueError("pid_reference: a current limit (u_max > 0) is not modelled")
    r = dict(scenario.component("reference").parameters)
    if r.get("profile", 0) != 0 or r.get("step_time", 0.0) != 0.0:
        raise ValueError("pid_reference: only a step at t = 0 is modelled")
    x_ref = r.get("offset", 0.0) + r.get("amplitude", 1e-3)

    def current(y):
        return K_p * (x_ref - y[0]) + K_i * y[4] + K_d * (0.0 - y[1])

    def rhs(_t, y):
        d = _plant.derivatives(p, _plant.PlantState(*y[:4]), current(y), 0.0)
        return [*d, x_ref - y[0]]

    n = int(round(stop / step))
    times = np.arange(n + 1) * step
    sol = solve_ivp(rhs, (0.0, max(stop, float(times[-1]))), [0.0, 0.0, 0.0, 0.0, 0.0], method="DOP853", rtol=1e-12,
                    atol=[1e-15, 1e-13, 1e-6, 1e-15, 1e-16], t_eval=times)
    if not sol.success:
        raise RuntimeError(f"pid_reference: {sol.message}")
    return {"time": times, "x": sol.y[0], "u": np.array([current(y) for y in sol.y.T])}


def pid_pair(settings: Settings, progress: Callable[[str], None] = lambda s: None
             ) -> AlgorithmPair:
    """The PID scenario with K_i > 0 (a state in the controller) under both algorithms."""
    from .master import Algorithm
    from .scenario import load_scenario

    base = retarget(load_scenario(_find(Path(settings.pid_scenario))), settings.fmu_dir,
                    settings.plant_fmu)
    scenario = base.with_component("controller", parameters={"K_i": settings.pid_K_i})
    steps = tuple(sorted(settings.pid_steps, reverse=True))
    ref = pid_reference(scenario, settings.pid_K_i, settings.stop, steps[-1])
    out, results = {}, {}
    for algorithm in (Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL):
        ex, eu, wall, res_list = [], [], [], []
        for step in steps:
            res, w = run_cosim(scenario, step, settings.stop, algorithm,
                               ("plant.x", "controller.u"))
            idx = _subsample(ref["time"], step, steps[-1], len(res))
            ex.append(_max_abs(res["plant.x"], ref["x"][idx]))
            eu.append(_max_abs(res["controller.u"], ref["u"][idx]))
            wall.append(w)
            res_list.append(res)
            progress(f"PID: {algorithm.name.lower()} {step:g} s")
        out[algorithm] = Series(f"PID K_i = {settings.pid_K_i:g} ({algorithm.name.lower()})",
                                steps, tuple(ex), tuple(eu), (), tuple(wall))
        results[algorithm] = res_list
    diff = max(_max_abs(a["plant.x"], b["plant.x"]) + _max_abs(a["controller.u"], b["controller.u"])
               for a, b in zip(results[Algorithm.JACOBI], results[Algorithm.GAUSS_SEIDEL]))
    return AlgorithmPair(f"PID 200 kg, K_i = {settings.pid_K_i:g} A/(m s)",
                         out[Algorithm.JACOBI], out[Algorithm.GAUSS_SEIDEL], diff, stateless=False)


# --------------------------------------------------------------------------- report


def _g(value: float, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}g}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> List[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def plant_table(study: PlantStudy) -> List[str]:
    rows = [[f"{h:g}", _g(e["x"]), _g(e["v"]), _g(e["P_L"]), _g(study.wall.get(h, math.nan), 2)]
            for h, e in sorted(study.errors.items())]
    return _table(["step (s)", "rel. error x", "rel. error v", "rel. error P_L", "CS wall (s)"],
                  rows)


def series_table(s: Series, with_chatter: bool = True) -> List[str]:
    ox, ou = [math.nan] + s.order_x, [math.nan] + s.order_u
    header = ["step (s)", "max \\|Δx\\| (m)", "order x", "max \\|Δu\\| (A)", "order u"]
    if with_chatter and s.chatter:
        header.append("max \\|s\\|/\\|s(0)\\| after 0.02 s")
    header.append("wall (s)")
    rows = []
    for i, h in enumerate(s.steps):
        row = [f"{h:g}", _g(s.error_x[i]), _g(ox[i]), _g(s.error_u[i]), _g(ou[i])]
        if with_chatter and s.chatter:
            row.append(_g(s.chatter[i]))
        row.append(_g(s.wall[i], 2) if s.wall else "-")
        rows.append(row)
    return _table(header, rows)


def pair_table(pair: AlgorithmPair) -> List[str]:
    j, g = pair.jacobi, pair.gauss_seidel
    rows = []
    for i, h in enumerate(j.steps):
        rows.append([f"{h:g}", _g(j.error_x[i], 4), _g(g.error_x[i], 4),
                     _g(g.error_x[i] / j.error_x[i] if j.error_x[i] else math.nan, 4),
                     _g(j.error_u[i], 4), _g(g.error_u[i], 4),
                     _g(g.error_u[i] / j.error_u[i] if j.error_u[i] else math.nan, 4)])
    return _table(["step (s)", "Jacobi \\|Δx\\| (m)", "GS \\|Δx\\| (m)", "GS/J x",
                   "Jacobi \\|Δu\\| (A)", "GS \\|Δu\\| (A)", "GS/J u"], rows)


def convergence_figure(series: Sequence[Series], pairs: Sequence[AlgorithmPair], path: Path
                       ) -> Path:
    """Log-log plot of max |Δx| and max |Δu| against the communication step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    extra = [p for p in pairs if not p.stateless]
    for ax, attr, unit in ((axes[0], "error_x", "m"), (axes[1], "error_u", "A")):
        for s in series:
            ax.loglog(s.steps, getattr(s, attr), "o-", label=s.label)
        for p in extra:
            ax.loglog(p.jacobi.steps, getattr(p.jacobi, attr), "s--", label=p.jacobi.label)
            ax.loglog(p.gauss_seidel.steps, getattr(p.gauss_seidel, attr), "x:",
                      label=p.gauss_seidel.label)
        if series:
            s = series[0]
            h = np.array(s.steps)
            e = np.array(getattr(s, attr))
            anchor = e[-1] / h[-1]
            ax.loglog(h, anchor * h, "k--", lw=0.8, label="slope 1")
        ax.set_xlabel("communication step h (s)")
        ax.set_ylabel(f"max |{attr[-1]}_cosim - {attr[-1]}_CVode| ({unit})")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_title("position x")
    axes[1].set_title("valve current u")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plant_figure(study: PlantStudy, schedule: Sequence[Segment], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = study.curves
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    t = c["time"]
    axes[0].plot(t, c["x"] * 1e3)
    axes[0].set_ylabel("x (mm)")
    axes[1].plot(t, c["P_L"] / P_S_DEFAULT)
    axes[1].axhline(0.9, color="k", lw=0.6, ls="--")
    axes[1].set_ylabel("P_L / P_s")
    u = [schedule_value(schedule, ti).u for ti in t]
    f = [schedule_value(schedule, ti).F_ext / 1e3 for ti in t]
    axes[2].step(t, u, where="post", label="u (A)")
    ax2 = axes[2].twinx()
    ax2.step(t, f, where="post", color="C1", label="F_ext (kN)")
    axes[2].set_ylabel("u (A)")
    ax2.set_ylabel("F_ext (kN)")
    axes[2].set_xlabel("time (s)")
    axes[0].set_title("plant check: CVode reference (FMI 3.0 ME, rtol 1e-10)")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def write_text_atomic(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def render_report(report: Report, fmu_problems: Mapping[str, Sequence[str]],
                  plant: Optional[PlantStudy], loop: Optional[ClosedLoopStudy],
                  figures: Mapping[str, str]) -> str:
    s = report.settings
    lines = ["# Validation report", "",
             f"`ehss-fmi validate{' --quick' if s.quick else ''}`: "
             f"**{'PASSED' if report.passed else 'FAILED'}** "
             f"({sum(c.passed for c in report.checks)}/{len(report.checks)} checks), "
             f"{report.wall_time:.0f} s wall.", ""]
    lines += _table(["check", "result"], [[c.title, "pass" if c.passed else "**FAIL**"]
                                           for c in report.checks])
    checks = {c.key: c for c in report.checks}

    def verdict(key: str) -> List[str]:
        c = checks.get(key)
        if c is None:
            return []
        out = [""] + [f"- FAIL: {f}" for f in c.failures] + [f"- {n}" for n in c.notes]
        return out

    lines += ["", "## 1. FMPy validation", ""]
    lines += _table(["FMU", "problems"], [[f"`{name}`", "; ".join(p) if p else "none"]
                                          for name, p in fmu_problems.items()])
    lines += verdict("fmus")
    lines += ["", "## 2. Plant: FMI 2.0 co-simulation against FMI 3.0 model exchange", "",
              f"Piecewise-constant u and F_ext (held over each communication step), "
              f"m = {s.plant_mass:g} kg, 0-{s.plant_stop:g} s; reference: FMPy CVode, "
              f"rtol {s.rtol:g}, inputs given with repeated time points (true steps). "
              f"Relative error = max \\|Δ\\| / max \\|reference\\| over the communication "
              f"points; required <= {s.plant_tolerance:g} for x and P_L.", ""]
    lines += _table(["from t (s)", "u (A)", "F_ext (N)"],
                    [[f"{g.time:g}", f"{g.u:g}", f"{g.F_ext:g}"] for g in s.plant_schedule])
    if plant is not None:
        lines += ["", f"max \\|P_L\\| / P_s = {plant.max_pressure_ratio:.3f}", ""]
        lines += plant_table(plant)
        if "plant" in figures:
            lines += ["", f"![plant check]({figures['plant']})"]
    lines += verdict("plant")
    lines += ["", "## 3. Closed loop: co-simulation against the continuous closed loop", ""]
    if loop is not None:
        lines += [f"Scenario `{s.scenario}` with the plant mass changed, 0-{s.stop:g} s, "
                  f"Jacobi; reference: `EhssClosedLoop` (FMI 3.0 ME) under CVode, rtol "
                  f"{s.rtol:g}, same controller and reference parameters. Orders from "
                  f"successive halvings; checked over h <= {s.asymptotic_max_step:g} s: errors "
                  f"decrease and the finest order lies in [{s.order_band[0]:g}, "
                  f"{s.order_band[1]:g}].", ""]
        lines += [f"- {n}" for n in loop.notes]
        for series in loop.series:
            mass = float(series.label.split()[1])
            lines += ["", f"### {series.label}", "",
                      f"CVode: max \\|s\\|/\\|s(0)\\| after {s.chatter_after:g} s = "
                      f"{_g(loop.reference_chatter.get(mass, math.nan))}, "
                      f"{loop.reference_wall.get(mass, math.nan):.1f} s wall.", ""]
            lines += series_table(series)
        if loop.shipped:
            lines += ["", "### The scenario as shipped (measured acceleration in s)", "",
                      "The scenario's own acceleration_source (0: s uses the plant's measured "
                      "acceleration) against EhssClosedLoop with the same acceleration_source, "
                      "at the finest step:", ""]
            lines += _table(["m (kg)", "step (s)", "max \\|Δx\\| (m)", "max \\|Δu\\| (A)"],
                            [[f"{m:g}", f"{v[0]:g}", _g(v[1]), _g(v[2])]
                             for m, v in loop.shipped.items()])
        if "convergence" in figures:
            lines += ["", f"![convergence]({figures['convergence']})"]
    lines += verdict("closed_loop")
    lines += ["", "## 4. Gauss-Seidel against Jacobi", ""]
    if loop is not None:
        for pair in loop.pairs:
            lines += ["", f"### {pair.label}", "",
                      f"max \\|x_GS - x_J\\| + max \\|u_GS - u_J\\| over all steps: "
                      f"{pair.max_difference:.3g}"
                      + (" (stateless controller: must be 0)" if pair.stateless else ""), ""]
            lines += pair_table(pair)
    lines += verdict("algorithms")
    lines += ["", "## Settings", "", "```json",
              json.dumps({k: (str(v) if isinstance(v, Path) else v) for k, v in
                          s.__dict__.items() if k != "plant_schedule"}, indent=1, default=str),
              "```", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- driver


def run_validation(settings: Settings, out_dir, progress: Optional[Callable[[str], None]] = None
                   ) -> Report:
    """Run the four checks, write ``out_dir/validation.md`` (atomically) and figures."""
    progress = progress or (lambda s: None)
    out = Path(out_dir)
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


def _task_count(settings: Settings) -> int:
    n = 1 + 1 + len(settings.plant_steps)
    per_mass = 1 + 2 * len(settings.steps) + (1 if settings.shipped_config else 0)
    n += len(settings.masses) * per_mass
    if settings.pid_scenario is not None:
        n += 2 * len(settings.pid_steps)
    return n


def _handler(args: argparse.Namespace) -> int:
    make = quick_settings if args.quick else full_settings
    changes = {"fmu_dir": args.fmus, "build": args.build}
    if args.plant is not None:
        changes["plant_fmu"] = args.plant
    settings = make(**changes)
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=_task_count(settings), file=sys.stderr, unit="run",
                   desc="validate", dynamic_ncols=True)

    def progress(text: str) -> None:
        if bar is not None:
            bar.set_postfix_str(text, refresh=False)
            bar.update(1)

    try:
        report = run_validation(settings, args.out, progress)
    finally:
        if bar is not None:
            bar.close()
    if not args.quiet:
        for check in report.checks:
            print(f"{'pass' if check.passed else 'FAIL'}  {check.title}", file=sys.stderr)
            for failure in check.failures:
                print(f"      {failure}", file=sys.stderr)
    print(report.path)
    return 0 if report.passed else 1


def add_validate_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``ehss-fmi validate`` (sets ``handler``)."""
    parser = subparsers.add_parser(
        "validate", help="validate the FMUs (FMPy), the plant and the closed loop against "
                         "CVode, convergence study",
        description="Run the validation checks and write DIR/validation.md with tables and "
                    "figures; exit status 1 if a check fails (docs/validation.md).")
    parser.add_argument("--out", type=Path, default=Path("out/validation"),
                        help="output directory (default: out/validation/)")
    parser.add_argument("--quick", action="store_true",
                        help="reduced form for CI: 20 and 250 kg, steps 5e-4, 2.5e-4, 1.25e-4 s, "
                             "0.3 s simulated")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.add_argument("--fmus", type=Path, default=Path("fmus"),
                        help="FMU directory (FMI 2.0 FMUs, FMI 3.0 ones under fmi3/; "
                             "default: fmus/)")
    parser.add_argument("--plant", type=Path, default=None,
                        help="an FMI 2.0 co-simulation plant FMU (e.g. a vendor's) to check "
                             "instead of FMUS/EhssPlant.fmu")
    parser.add_argument("--build", action=argparse.BooleanOptionalAction, default=True,
                        help="(re)build missing or stale project FMUs first (default: on)")
    parser.set_defaults(handler=_handler)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Stand-alone entry (``python -m ehss_fmi.validation``) until the CLI wires it in."""
    parser = argparse.ArgumentParser(prog="ehss-fmi")
    sub = parser.add_subparsers(dest="command")
    add_validate_parser(sub)
    args = parser.parse_args(["validate", *(sys.argv[1:] if argv is None else argv)])
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
