"""A load-force disturbance scheduled by [[actions]] against an independent closed loop.

The case is none of the shipped ones: 120 kg, a 1 mm step, and on the plant's F_ext a
ramp from 0 to -2 kN over 0.05 s starting at 0.1 s, released at 0.2 s (``until``), then
a 500 N step from 0.25 s. The reference is the sampled loop written out here: the
plant's equations (the physics core's ``derivatives``, eqs. 1-5) integrated by scipy's
DOP853 at rtol 1e-12 over each communication step with the current and the force held,
the SMC law (``physics.smc.control``) evaluated on the state at the start of the step,
with the measured acceleration of that state under that step's force; the force of
each step is computed below from the action's definition, not by the master. Independent
of the FMUs, the bundled integrator, the master and ehss_fmi.master.actions.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ehss_fmi.physics import smc
from ehss_fmi.physics.parameters import PlantParameters, SmcParameters
from ehss_fmi.physics.plant import PlantState, derivatives, outputs
from ehss_fmi.physics.reference import Step
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import load_scenario

from run_helpers import scenario_copy

STOP, H, MASS = 0.3, 1e-4, 120.0

ACTIONS = """
[[actions]]
at = 0.1
target = "plant.F_ext"
ramp = { to = -2000.0, duration = 0.05 }
until = 0.2
[[actions]]
at = 0.25
target = "plant.F_ext"
set = 500.0
"""


def force(n: int) -> float:
    """F_ext (N) held over the step from t_n = n * H, from the action's definition."""
    if 1000 <= n < 2000:
        return -2000.0 * min(1.0, (n - 1000) / 500)
    return 500.0 if n >= 2500 else 0.0


def sampled_loop(steps: int) -> tuple[np.ndarray, np.ndarray]:
    plant = PlantParameters(m=MASS)
    controller = SmcParameters()
    reference = Step(1e-3)
    state = np.zeros(4)
    xs, us = [state[0]], []
    for n in range(steps):
        s, f = PlantState(*state), force(n)
        a = outputs(plant, s, 0.0, f).a  # measured acceleration, with the force of this step
        u = smc.control(controller, s.x, s.v, s.P_L, reference.sample(n * H), a).u
        us.append(u)
        sol = solve_ivp(lambda t, y: derivatives(plant, PlantState(*y), u, f), (0.0, H), state,
                        method="DOP853", rtol=1e-12, atol=[1e-15, 1e-13, 1e-5, 1e-15])
        state = sol.y[:, -1]
        xs.append(state[0])
    return np.array(xs), np.array(us)


def test_load_force_actions_match_an_independent_closed_loop(project_fmus, tmp_path):
    path = scenario_copy(tmp_path, "paper_step_200kg", project_fmus,
                         lambda t: t.replace("stop = 1.5", f"stop = {STOP}").replace("m = 200.0", f"m = {MASS}")
                         .replace('variables = ["plant.x"', 'variables = ["plant.F_ext", "plant.x"') + ACTIONS)
    result = run_scenario(load_scenario(path), None, build=False).result
    steps = round(STOP / H)
    # the force sent at each point (the ramp's fraction k * 1e-4 / 0.05 against k / 500: an ulp)
    np.testing.assert_allclose(result["plant.F_ext"][:-1], [force(n) for n in range(steps)], rtol=0, atol=1e-9)
    x_ref, u_ref = sampled_loop(steps)
    # The disturbance moves x by ~0.3 mm; both integrators are far tighter (1e-10
    # relative), so the difference is round-off (measured ~1e-12 m); 1e-9 m leaves room
    # for platform libm.
    assert np.max(np.abs(result["plant.x"] - 1e-3)[1500:]) > 1e-4  # the force acted
    assert np.max(np.abs(result["plant.x"] - x_ref)) < 1e-9
    # the current at each point is computed from the state and the force at that point
    assert np.max(np.abs(result["controller.u"][:-1] - u_ref)) < 1e-9
