"""Checks 3 and 4: the co-simulated closed loop against the continuous EhssClosedLoop
(CVode), its convergence in the communication step, Gauss-Seidel against Jacobi, the PID."""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .fmus import _find
from .plant import _subsample, run_me
from .settings import Settings
from .verdicts import AlgorithmPair, Series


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
    from ..fmu.build import Model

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
    from ..physics.parameters import PlantParameters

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
    from ..master import Recorder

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
    from ..master import Algorithm
    from ..scenario import load_scenario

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
                progress(f"closed loop {mass:g} kg: {algorithm.value} {step:g} s")
            runs[algorithm] = (Series(f"SMC {mass:g} kg ({algorithm.value})", steps,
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

    from ..physics import plant as _plant
    from ..physics.parameters import PlantParameters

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
    from ..master import Algorithm
    from ..scenario import load_scenario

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
            progress(f"PID: {algorithm.value} {step:g} s")
        out[algorithm] = Series(f"PID K_i = {settings.pid_K_i:g} ({algorithm.value})",
                                steps, tuple(ex), tuple(eu), (), tuple(wall))
        results[algorithm] = res_list
    diff = max(_max_abs(a["plant.x"], b["plant.x"]) + _max_abs(a["controller.u"], b["controller.u"])
               for a, b in zip(results[Algorithm.JACOBI], results[Algorithm.GAUSS_SEIDEL]))
    return AlgorithmPair(f"PID 200 kg, K_i = {settings.pid_K_i:g} A/(m s)",
                         out[Algorithm.JACOBI], out[Algorithm.GAUSS_SEIDEL], diff, stateless=False)
