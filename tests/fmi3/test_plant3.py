"""EhssPlant (FMI 3.0): model exchange under CVode against an independent scipy solution,
co-simulation against model exchange, and parameter errors."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from scipy.integrate import solve_ivp

# Table 1 of the paper in SI units (docs/model notes), written out here on purpose: the
# reference below does not use the project's physics code.
M, B, OMEGA, V_T, C_TM, K = 200.0, 19.84e3, 5.55e-3, 1.75e-3, 1.5e-14, 70e3
BETA_E, CDW, P_S, K_V = 700e6, 3.42e-5, 10e6, 0.03
STOP = 0.2


def reference_rhs(u: float, F_ext: float, tau_v: float):
    """Eqs. 1-5 as stated in the model notes, for a held current u (A)."""

    def f(t, y):
        x, v, P_L, x_v = y
        xv = x_v if tau_v > 0.0 else K_V * u
        Q_L = CDW * xv * np.sqrt(P_S - np.sign(xv) * P_L)
        dv = (OMEGA * P_L - B * v - K * x + F_ext) / M
        dP = 4.0 * BETA_E / V_T * (-OMEGA * v - C_TM * P_L + Q_L)
        dxv = (-x_v + K_V * u) / tau_v if tau_v > 0.0 else 0.0
        return [v, dv, dP, dxv]

    return f


def simulate_me(fmu, u, F_ext, tau_v, times):
    return simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode",
                        relative_tolerance=1e-10, stop_time=STOP,
                        output_interval=times[1] - times[0],
                        start_values={"u": u, "F_ext": F_ext, "tau_v": tau_v},
                        output=["x", "v", "P_L", "x_v", "Q_L", "a", "F_L"])


@pytest.mark.parametrize("u, F_ext, tau_v", [(0.01, 0.0, 0.0), (-0.02, 500.0, 0.0),
                                              (0.01, 0.0, 2e-3)])
def test_me_matches_independent_scipy_solution(plant_fmu, u, F_ext, tau_v):
    times = np.linspace(0.0, STOP, 201)
    res = simulate_me(plant_fmu, u, F_ext, tau_v, times)
    assert np.allclose(res["time"], times, rtol=0, atol=1e-12)
    ref = solve_ivp(reference_rhs(u, F_ext, tau_v), (0.0, STOP), [0.0, 0.0, 0.0, 0.0],
                    method="DOP853", rtol=1e-12, atol=[1e-16, 1e-15, 1e-8, 1e-17],
                    t_eval=times)
    assert ref.success
    for i, name in enumerate(("x", "v", "P_L")):
        scale = np.max(np.abs(ref.y[i]))
        error = np.max(np.abs(res[name] - ref.y[i])) / scale
        # CVode's local error is controlled to 1e-10 (relative, with absolute floors
        # 1e-10 times the nominals); the global error accumulated over ~1e2 decay times
        # of the fastest mode stays some 10-100 times above that.
        assert error < 1e-7, f"{name}: relative error {error:.2e}"
    x_v_ref = ref.y[3] if tau_v > 0.0 else np.full_like(times, K_V * u)
    assert np.max(np.abs(res["x_v"] - x_v_ref)) < 1e-7 * abs(K_V * u)
    assert np.allclose(res["F_L"], OMEGA * res["P_L"], rtol=1e-14, atol=0)


def test_co_simulation_matches_model_exchange(plant_fmu):
    times = np.linspace(0.0, STOP, 201)
    me = simulate_me(plant_fmu, 0.01, 200.0, 0.0, times)
    cs = simulate_fmu(str(plant_fmu), fmi_type="CoSimulation", stop_time=STOP,
                      output_interval=1e-3, start_values={"u": 0.01, "F_ext": 200.0},
                      output=["x", "v", "P_L"])
    assert np.allclose(cs["time"], times, rtol=0, atol=1e-12)
    for name in ("x", "v", "P_L"):
        error = np.max(np.abs(cs[name] - me[name])) / np.max(np.abs(me[name]))
        assert error < 1e-7, f"{name}: CS vs ME relative difference {error:.2e}"


@pytest.mark.parametrize("fmi_type", ["ModelExchange", "CoSimulation"])
@pytest.mark.parametrize("name, value", [("m", -1.0), ("tau_v", -1e-3), ("rtol", 2.0)])
def test_bad_parameter_gives_error_status_naming_it(plant_fmu, fmi_type, name, value):
    messages = []

    def logger(env, status, category, message):
        messages.append((status, message.decode()))

    with pytest.raises(FMICallException) as info:
        simulate_fmu(str(plant_fmu), fmi_type=fmi_type, stop_time=0.01,
                     start_values={name: value}, logger=logger)
    assert info.value.function == "fmi3ExitInitializationMode"
    assert info.value.status == 3  # fmi3Error (the loader; pythonfmu3 alone: fmi3Fatal)
    errors = [m for s, m in messages if s == 3]
    assert any(f"invalid parameter {name} = {value!r}" in m for m in errors), messages


def test_co_simulation_fmu_state_replays_bit_identically(plant_fmu, tmp_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(plant_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(plant_fmu), str(tmp_path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="s")
    fmu.instantiate()
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.setFloat64([vr["u"]], [0.01])
    t, h = 0.0, 1e-3
    for _ in range(5):
        fmu.doStep(t, h)
        t += h
    state = fmu.getFMUState()
    blob = fmu.serializeFMUState(state)
    first = []
    for _ in range(5):
        fmu.doStep(t + len(first) * h, h)
        first.append(fmu.getFloat64([vr["x"], vr["P_L"]]))
    fmu.setFMUState(fmu.deserializeFMUState(blob))
    again = []
    for _ in range(5):
        fmu.doStep(t + len(again) * h, h)
        again.append(fmu.getFloat64([vr["x"], vr["P_L"]]))
    assert again == first
    fmu.freeFMUState(state)
    fmu.terminate()
    fmu.freeInstance()
