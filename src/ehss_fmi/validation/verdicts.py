"""The checks' verdicts: result records and the pure evaluation functions, which take
measured numbers (so each verdict can be tested on constructed inputs)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from .settings import Settings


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
