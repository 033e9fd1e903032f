"""Cheap runners for the tests of the distribution mechanics (imported by the Dask
workers: this directory is put on their sys.path by ``SysPathPlugin``).

Each returns metrics that are exact functions of the case's parameters, so stores of
separate sweeps can be compared value by value.
"""

from __future__ import annotations

import math
import os
import signal
import time

from ehss_fmi.sweep.cases import Case

CRASH_MASS = 75.0
"""The mass (kg) for which :func:`crashing` kills its worker process."""

FAIL_MASS = 135.0
"""The mass (kg) for which :func:`crashing` raises."""

NAN_MASS = 250.0
"""The mass (kg) for which :func:`crashing` returns a non-finite metric."""


def analytic(case: Case) -> dict[str, float | int | None]:
    """Second-order-like numbers from the mass: settling ~ sqrt(m), no reaching time."""
    p = case.overrides()
    m = float(p.get("plant.m", 200.0))
    beta = float(p.get("plant.beta_e", 700e6))
    return {
        "reaching_time": None if case.variant == "pid" else 0.01 * math.sqrt(m),
        "settling_time": 0.004 * math.sqrt(m) * math.sqrt(700e6 / beta),
        "overshoot_percent": 0.0 if case.variant == "smc" else m / 25.0,
        "steady_state_error": 1e-9 * m,
        "max_abs_u": 0.01 + m * 1e-5,
        "max_abs_P_L": 4e4 * m / 200.0,
        "max_abs_F_L": 220.0 * m / 200.0,
        "chattering_index": 1.0 + (case.seed % 1000) / 1000.0,
        "u_sign_changes": int(m) % 7,
    }


def slow(case: Case) -> dict[str, float | int | None]:
    """:func:`analytic` after 0.05 s of sleep (runs stay in flight long enough to be
    interrupted)."""
    time.sleep(0.05)
    return analytic(case)


def crashing(case: Case) -> dict[str, float | int | None]:
    """:func:`analytic`, except: m = CRASH_MASS kills the worker process (SIGKILL),
    m = FAIL_MASS raises, m = NAN_MASS diverges (nan metric)."""
    m = float(case.overrides().get("plant.m", 200.0))
    if m == CRASH_MASS:
        os.kill(os.getpid(), signal.SIGKILL)
    if m == FAIL_MASS:
        raise FloatingPointError(f"solver blew up at m = {m} kg")
    out = analytic(case)
    if m == NAN_MASS:
        out["max_abs_u"] = math.nan
    return out


def exiting(case: Case) -> dict[str, float | int | None]:
    """``os._exit(1)`` for CRASH_MASS (a model that exits the process), else analytic."""
    if float(case.overrides().get("plant.m", 200.0)) == CRASH_MASS:
        os._exit(1)
    return analytic(case)


def physics(case: Case) -> dict[str, float | int | None]:
    """A CPU-bound run with the real physics (no FMUs): the plant under a PID for 0.1 s
    of simulated time, step 1 ms, and its response metrics (for the benchmark)."""
    import numpy as np

    from ehss_fmi.metrics import response_metrics
    from ehss_fmi.physics.parameters import PidParameters, PlantParameters
    from ehss_fmi.physics.pid import PidController
    from ehss_fmi.physics.plant import PlantIntegrator, PlantState, outputs

    p = PlantParameters(m=float(case.overrides().get("plant.m", 200.0)))
    integrator = PlantIntegrator(p, rtol=1e-8)
    pid = PidController(PidParameters())
    state = PlantState(0.0, 0.0, 0.0, 0.0)
    h, n, ref = 1e-3, 100, 1e-3
    rows = []
    for i in range(n + 1):
        u = pid.output(state.x, ref)
        out = outputs(p, state, u, 0.0)
        rows.append((i * h, out.x, ref, u, out.P_L, out.F_L))
        if i < n:
            state = integrator.advance(state, u, 0.0, h)
            pid.advance(state.x, ref, h)
    t, x, xr, u, pl, fl = (np.array(c) for c in zip(*rows))
    return response_metrics(t, x, xr, u, pl, fl).to_dict()


def crashing_no_kill(case: Case) -> dict[str, float | int | None]:
    """:func:`crashing` without the kill: m = FAIL_MASS raises, m = NAN_MASS diverges."""
    if float(case.overrides().get("plant.m", 200.0)) == CRASH_MASS:
        return analytic(case)
    return crashing(case)


def fmu_error(case: Case) -> dict[str, float | int | None]:
    """:func:`analytic`, except m = FAIL_MASS raises the master's ``FmuCallError``."""
    from ehss_fmi.master.errors import FmuCallError

    if float(case.overrides().get("plant.m", 200.0)) == FAIL_MASS:
        raise FmuCallError("plant", "fmi2DoStep", 3, 0.25, ["EhssPlant: step failed"])
    return analytic(case)


def warning(case: Case) -> dict[str, float | int | None]:
    """:func:`analytic`, logging on the package's logger what real runs log: the same
    warning in every run, an FMU's warning (the mass in it) 15 times, and at m = FAIL_MASS
    a second one of its own."""
    import logging

    log = logging.getLogger("ehss_fmi.master.system")
    m = float(case.overrides().get("plant.m", 200.0))
    for _ in range(3):
        log.warning("components.plant.inputs.u: unit mA, source unit A: converted")
    for i in range(15):
        logging.getLogger("ehss_fmi.master.fmi").warning("plant: [warning] step %d near the limit at m = %g", i, m)
    if m == FAIL_MASS:
        log.warning("m = %g kg is the nominal mass", m)
    return analytic(case)
