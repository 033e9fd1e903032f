"""Requirements 9 and 10: the plant FMU matches an independent scipy solution of eqs. 1-5,
and every FMU's outputs equal direct calls of the physics core."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehss_fmi.fmu.build import Model
from ehss_fmi.physics import pid, plant, reference, smc
from ehss_fmi.physics.parameters import PidParameters, PlantParameters, SmcParameters, Smoothing
from fmu_harness import Instance

# --- requirement 9: an independent reference -------------------------------------------

# Table 1 in SI units (docs/model-notes), written out here on purpose.
TABLE_1 = dict(b=19.84e3, Omega=5.55e-3, V_t=1.75e-3, C_tm=1.5e-14, k=70e3, beta_e=700e6,
               Cd_w_sqrt_rho=3.42e-5, P_s=10e6, K_v=0.03)
HOLD = 1e-3
"""The inputs change every HOLD seconds (a multiple of every communication step tested)."""
T_END = 0.03


def held_inputs(j: int) -> tuple[float, float]:
    """(u in A, F_ext in N) over [j*HOLD, (j+1)*HOLD)."""
    return 0.012 * math.sin(0.7 * j) + 0.004, 150.0 * ((j % 3) - 1)


def servo_rhs(m: float):
    """dy/dt for y = (x, v, P_L) with the valve current u and force F_ext held, tau_v = 0:

        m*dv/dt = Omega*P_L - b*v - k*x + F_ext
        V_t/(4*beta_e)*dP_L/dt = -Omega*v - C_tm*P_L + Q_L
        Q_L = (C_d*w/sqrt(rho))*K_v*u*sqrt(P_s - sgn(u)*P_L)
    """
    c = TABLE_1

    def rhs(t, y, u, F_ext):
        x, v, P_L = y
        drop = c["P_s"] - math.copysign(1.0, u) * P_L
        assert drop > 1e-3 * c["P_s"], "the reference assumes forward flow"
        Q_L = c["Cd_w_sqrt_rho"] * c["K_v"] * u * math.sqrt(drop)
        dv = (c["Omega"] * P_L - c["b"] * v - c["k"] * x + F_ext) / m
        dP = 4.0 * c["beta_e"] / c["V_t"] * (-c["Omega"] * v - c["C_tm"] * P_L + Q_L)
        return [v, dv, dP]

    return rhs


def scipy_reference(m: float) -> np.ndarray:
    """(x, v, P_L) at t = HOLD, 2*HOLD, ..., T_END."""
    rhs = servo_rhs(m)
    y = np.zeros(3)
    rows = []
    for j in range(round(T_END / HOLD)):
        u, F = held_inputs(j)
        sol = solve_ivp(rhs, (j * HOLD, (j + 1) * HOLD), y, method="DOP853", rtol=1e-10,
                        atol=[1e-20, 1e-18, 1e-10], args=(u, F))
        assert sol.success
        y = sol.y[:, -1]
        rows.append(y.copy())
    return np.array(rows)


def fmu_run(inst: Instance, h: float) -> np.ndarray:
    per_hold = round(HOLD / h)
    rows = []
    for j in range(round(T_END / HOLD)):
        u, F = held_inputs(j)
        for _ in range(per_hold):
            inst.set(u=u, F_ext=F)
            inst.step(h)
        rows.append(inst.get(["x", "v", "P_L"]))
    return np.array(rows)


@pytest.mark.parametrize("m", [200.0, 20.0])
@pytest.mark.parametrize("h", [1e-5, 1e-4, 1e-3])
def test_plant_matches_an_independent_scipy_solution(extracted, m, h):
    ref = scipy_reference(m)
    inst = Instance(extracted[Model.PLANT])
    inst.initialize(m=m)
    got = fmu_run(inst, h)
    inst.free()
    scale = np.max(np.abs(ref), axis=0)
    error = np.max(np.abs(got - ref), axis=0) / scale
    print(f"m = {m} kg, h = {h} s: relative error x {error[0]:.2e}, v {error[1]:.2e}, "
          f"P_L {error[2]:.2e}")
    assert np.all(scale > 0)
    assert np.all(error <= 1e-7), error


# --- requirement 10: FMU outputs == physics core ---------------------------------------


def test_plant_fmu_equals_the_core(extracted):
    p = PlantParameters(m=75.0, tau_v=2e-3)
    integrator = plant.PlantIntegrator(p, 1e-9)
    state = plant.PlantState(x=1e-4, v=0.0, P_L=1e3, x_v=1e-5)
    inst = Instance(extracted[Model.PLANT])
    inst.initialize(m=75.0, tau_v=2e-3, rtol=1e-9, x0=1e-4, P_L0=1e3, x_v0=1e-5)
    names = list(plant.PlantOutputs._fields)
    for j in range(60):
        u, F = held_inputs(j)
        inst.set(u=u, F_ext=F)
        assert inst.get(names) == list(plant.outputs(p, state, u, F))
        inst.step(1e-4)
        state = integrator.advance(state, u, F, 1e-4)
        assert inst.get(names) == list(plant.outputs(p, state, u, F))
    inst.free()


@pytest.mark.parametrize("smoothing", list(Smoothing))
def test_smc_fmu_equals_the_core(extracted, smoothing):
    c = SmcParameters(smoothing=smoothing, u_max=0.02, m_n=150.0, mu_0=25.0,
                      nominal=PlantParameters(b=2e4))
    inst = Instance(extracted[Model.SMC])
    inst.initialize(smoothing=int(smoothing), u_max=0.02, m_n=150.0, mu_0=25.0, b=2e4)
    rng = random.Random(int(smoothing))
    names = ["u", "s", "u_o", "e", "e_dot", "mu", "gamma_n"]
    for _ in range(40):
        x, v, P_L = rng.uniform(-2e-3, 2e-3), rng.uniform(-0.02, 0.02), rng.uniform(-5e4, 5e4)
        ref = reference.ReferenceSample(*(rng.uniform(-1, 1) * s for s in (1e-3, 1e-2, 1.0, 50.0)))
        inst.set(x=x, v=v, P_L=P_L, x_ref=ref.x, v_ref=ref.v, a_ref=ref.a, j_ref=ref.j)
        expected = smc.control(c, x, v, P_L, ref)
        assert inst.get(names) == [getattr(expected, n) for n in names]
        inst.step(1e-4)
    inst.free()


def test_pid_fmu_equals_the_core(extracted):
    c = PidParameters(K_p=40.0, K_i=8.0, K_d=0.3, u_max=0.01)
    core = pid.PidController(c)
    inst = Instance(extracted[Model.PID])
    inst.initialize(K_p=40.0, K_i=8.0, K_d=0.3, u_max=0.01)
    rng = random.Random(7)
    for _ in range(80):
        x, x_ref = rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3)
        v, v_ref = rng.uniform(-1e-2, 1e-2), rng.uniform(-1e-2, 1e-2)
        inst.set(x=x, x_ref=x_ref, v=v, v_ref=v_ref)
        assert inst.get(["u"]) == [core.output(x, x_ref, v, v_ref)]
        inst.step(1e-3)
        core.advance(x, x_ref, 1e-3, v, v_ref)
        assert inst.get(["u"]) == [core.output(x, x_ref, v, v_ref)]
    assert core.integral != 0.0
    inst.free()


PROFILES = [
    ({"profile": 0, "amplitude": 2e-3, "step_time": 0.01, "offset": 1e-4},
     reference.Step(2e-3, 0.01, 1e-4)),
    ({"profile": 2, "amplitude": 1e-3, "step_time": 0.005, "duration": 0.02},
     reference.SmoothStep(1e-3, 0.005, 0.02)),
    ({"profile": 3, "amplitude": 5e-4, "frequency": 12.0, "phase": 0.3, "offset": 1e-3},
     reference.Sine(5e-4, 12.0, 0.3, 1e-3)),
    ({"profile": 1, "n_breakpoints": 3, "t_1": 0.002, "t_2": 0.01, "t_3": 0.03, "x_1": 1e-3,
      "x_2": -1e-3, "x_3": 5e-4, "transition": 0.004},
     reference.PiecewiseConstant((0.002, 0.01, 0.03), (1e-3, -1e-3, 5e-4), 0.0, 0.004)),
    ({"profile": 1}, reference.PiecewiseConstant((0.0, 0.4, 0.8, 1.2),
                                                 (1e-3, 2e-3, 0.5e-3, 1.5e-3))),
]


@pytest.mark.parametrize("parameters,core", PROFILES)
def test_reference_fmu_equals_the_core(extracted, parameters, core):
    inst = Instance(extracted[Model.REFERENCE])
    inst.initialize(start_time=-0.001, **parameters)
    names = ["x_ref", "v_ref", "a_ref", "j_ref"]
    assert inst.get(names) == list(core.sample(-0.001))
    h = 5e-4
    for n in range(1, 100):
        inst.step(h)
        # The FMU samples at its own time, t0 + sum of steps as the master passes them.
        assert inst.get(names) == list(core.sample(inst.time))
    inst.free()
