"""The 200 kg paper scenario against an independent solution of the same closed loop.

Reference: the plant's equations (the physics core's ``derivatives``, eqs. 1-5)
integrated by scipy's DOP853 at rtol 1e-12 over each communication step, with the
current held at the value the SMC law (``physics.smc.control``) gives for the state at
the start of the step, the same sampled loop the co-simulation realises. Independent
of the FMUs, the bundled integrator and the master; the equations are shared, by
design (they live once, in the physics core).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehss_fmi.physics import smc
from ehss_fmi.physics.parameters import AccelerationSource, PlantParameters, SmcParameters
from ehss_fmi.physics.plant import PlantState, derivatives, outputs
from ehss_fmi.physics.reference import Step
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import load_scenario

from run_helpers import scenario_copy

STOP = 0.5
"""The transient and the sliding phase (x within 1 % from 0.29 s); keeps the test short."""


def sampled_loop(mass: float, h: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    plant = PlantParameters(m=mass)
    controller = SmcParameters()
    reference = Step(1e-3)
    state = np.zeros(4)
    xs, us = [state[0]], []
    for n in range(steps):
        s = PlantState(*state)
        a = outputs(plant, s, 0.0, 0.0).a  # measured acceleration: independent of u
        u = smc.control(controller, s.x, s.v, s.P_L, reference.sample(n * h), a).u
        us.append(u)
        sol = solve_ivp(lambda t, y: derivatives(plant, PlantState(*y), u, 0.0), (0.0, h), state,
                        method="DOP853", rtol=1e-12, atol=[1e-15, 1e-13, 1e-5, 1e-15])
        state = sol.y[:, -1]
        xs.append(state[0])
    return np.array(xs), np.array(us)


def test_paper_step_200kg_matches_scipy_sampled_loop(project_fmus, tmp_path):
    assert AccelerationSource.MEASURED == 0  # the scenario's acceleration_source = 0
    path = scenario_copy(tmp_path, "paper_step_200kg", project_fmus,
                         lambda t: t.replace("stop = 1.5", f"stop = {STOP}"))
    scenario = load_scenario(path)
    result = run_scenario(scenario, None, build=False).result
    h = scenario.experiment.step
    steps = round(STOP / h)
    time = result["time"]
    assert np.array_equal(time, np.arange(steps + 1) * h)  # exact grid t = n*h
    x_ref, u_ref = sampled_loop(200.0, h, steps)
    # Acceptance (issue 3): 1e-6 m. Both integrators are far tighter (1e-10 relative),
    # so the measured difference is ~1e-12 m; the bound leaves room for platform libm.
    assert np.max(np.abs(result["plant.x"] - x_ref)) < 1e-6
    assert np.max(np.abs(result["plant.x"] - x_ref)) < 1e-9
    # The current at each communication point is the one computed from the state at
    # that point: no extra one-step delay (a delay would differ by ~1 mA early on).
    assert np.max(np.abs(result["controller.u"][:-1] - u_ref)) < 1e-9
