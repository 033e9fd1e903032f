"""EhssClosedLoop (FMI 3.0 model exchange): the paper's claims under CVode, agreement with
a scipy solution of (physics plant + physics SMC evaluated continuously), time events of
the piecewise reference, parameter errors."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from scipy.integrate import solve_ivp

from ehss_fmi.physics import plant, reference, smc
from ehss_fmi.physics.parameters import PlantParameters, SmcParameters

OUTPUTS = ["x", "v", "P_L", "F_L", "u", "s", "e", "e_dot", "x_ref"]


def simulate(fmu, stop, interval, **start):
    return simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode",
                        relative_tolerance=1e-10, stop_time=stop, output_interval=interval,
                        start_values=start, output=OUTPUTS)


def scipy_closed_loop(m, profile, times, breaks=()):
    """x(t) of plant + SMC from the physics core, the control law evaluated continuously;
    integrated piecewise between the reference's jumps (``breaks``)."""
    p = PlantParameters(m=m)
    c = SmcParameters(nominal=p)

    def rhs(t, y, t_ref):
        ref = profile.sample(t if t_ref is None else t_ref)
        u = smc.control(c, y[0], y[1], y[2], ref).u
        return list(plant.derivatives(p, plant.PlantState(*y), u, 0.0))

    edges = [0.0] + [b for b in breaks if 0.0 < b < times[-1]] + [times[-1]]
    y0 = [0.0, 0.0, 0.0, 0.0]
    x = np.empty_like(times)
    for a, b in zip(edges[:-1], edges[1:]):
        inside = (times >= a) & (times <= b)
        sol = solve_ivp(rhs, (a, b), y0, method="DOP853", rtol=1e-12,
                        atol=[1e-15, 1e-14, 1e-7, 1e-16], dense_output=True,
                        args=(a if breaks else None,))
        assert sol.success
        x[inside] = sol.sol(times[inside])[0]
        y0 = sol.y[:, -1]
    return x


@pytest.mark.parametrize("m", [200.0, 75.0])
def test_step_sliding_and_settling(closed_loop_fmu, m):
    res = simulate(closed_loop_fmu, 1.5, 1e-4, m=m)
    t, s, x = res["time"], res["s"], res["x"]
    s0 = abs(s[0])
    assert s0 == pytest.approx(20.0 * 30.0 * 1e-3)  # lambda*lambda_0*|x1(0)|
    late = t >= 0.02
    assert np.max(np.abs(s[late])) < 0.01 * s0
    outside = np.abs(x - 1e-3) > 0.01 * 1e-3
    settle = t[np.nonzero(outside)[0][-1] + 1]
    assert settle <= 0.4
    assert np.all(res["x_ref"] == 1e-3)
    assert np.allclose(res["F_L"], 5.55e-3 * res["P_L"], rtol=1e-14, atol=0)
    assert np.allclose(res["e"], x - 1e-3, rtol=0, atol=1e-18)


def test_step_matches_scipy_of_physics_plant_and_smc(closed_loop_fmu):
    times = np.linspace(0.0, 0.5, 501)
    res = simulate(closed_loop_fmu, 0.5, 1e-3)
    x_ref = scipy_closed_loop(200.0, reference.Step(1e-3), times)
    # CVode's relative tolerance 1e-10 with an absolute floor of 1e-10 * 1 mm (the
    # nominal of x) bounds the local error near 1e-13 m; the global error over the
    # transient (~1e3 steps, error propagation damped by the sliding dynamics) stays
    # orders of magnitude below 1e-8 m = 1e-5 of the step.
    assert np.max(np.abs(res["x"] - x_ref)) < 1e-8


def test_smooth_step_matches_scipy(closed_loop_fmu):
    times = np.linspace(0.0, 0.3, 301)
    res = simulate(closed_loop_fmu, 0.3, 1e-3, profile=2, step_time=0.01, duration=0.05)
    x_ref = scipy_closed_loop(200.0, reference.SmoothStep(1e-3, 0.01, 0.05), times)
    assert np.max(np.abs(res["x"] - x_ref)) < 1e-8


def test_piecewise_reference_uses_time_events(closed_loop_fmu):
    res = simulate(closed_loop_fmu, 1.0, 1e-3, profile=1, n_breakpoints=4)
    t = res["time"]
    # FMPy records both sides of each time event: the jump happens exactly at t_i.
    for t_i, before, after in [(0.4, 1e-3, 2e-3), (0.8, 2e-3, 0.5e-3)]:
        rows = np.nonzero(np.abs(t - t_i) < 1e-12)[0]
        assert len(rows) >= 2, f"no event at {t_i}"
        assert res["x_ref"][rows[0]] == before and res["x_ref"][rows[-1]] == after
    # The regular output grid (without the duplicated event rows).
    keep = np.ones(len(t), bool)
    for t_i in (0.4, 0.8):
        keep[np.nonzero(np.abs(t - t_i) < 1e-12)[0][:-1]] = False
    times = t[keep]
    profile = reference.PiecewiseConstant((0.0, 0.4, 0.8, 1.2), (1e-3, 2e-3, 0.5e-3, 1.5e-3))
    x_ref = scipy_closed_loop(200.0, profile, times, breaks=(0.4, 0.8))
    assert np.max(np.abs(res["x"][keep] - x_ref)) < 1e-8


@pytest.mark.parametrize("name, value, text", [
    ("m", -1.0, "invalid parameter m = -1.0"),
    ("m_n", 300.0, "invalid parameter m_max = 250.0: must be >= m_n = 300.0"),
    ("smoothing", 7, "invalid parameter smoothing = 7"),
    ("t_2", -1.0, "invalid parameter t_2 = -1.0"),
])
def test_bad_parameter_gives_error_status_naming_it(closed_loop_fmu, name, value, text):
    messages = []

    def logger(env, status, category, message):
        messages.append((status, message.decode()))

    start = {name: value}
    if name == "t_2":
        start["profile"] = 1
    with pytest.raises(FMICallException) as info:
        simulate_fmu(str(closed_loop_fmu), fmi_type="ModelExchange", stop_time=0.01,
                     start_values=start, logger=logger)
    assert info.value.status == 3  # fmi3Error, not pythonfmu3's fmi3Fatal
    assert any(text in m for s, m in messages if s == 3), messages


def test_measured_acceleration_makes_the_response_independent_of_the_mass(closed_loop_fmu):
    """acceleration_source = 0 (as the paper scenarios): s is exactly eq. 8 and the
    sliding dynamics (eq. 17) do not depend on m, so 75 kg and 200 kg responses differ
    only in the short reaching phase (measured 2.8 um); with the nominal-model
    acceleration the sliding surface scales with m/m_n (measured 109 um)."""
    import fmpy

    def x(mass: float, source: int) -> np.ndarray:
        return fmpy.simulate_fmu(str(closed_loop_fmu), fmi_type="ModelExchange", solver="CVode",
                                 relative_tolerance=1e-10, stop_time=1.5, output_interval=1e-3,
                                 start_values={"m": mass, "acceleration_source": source},
                                 output=["x"])["x"]

    measured = np.max(np.abs(x(75.0, 0) - x(200.0, 0)))
    nominal = np.max(np.abs(x(75.0, 1) - x(200.0, 1)))
    assert measured < 1e-5          # < 1 % of the 1 mm step
    assert nominal > 5e-5           # > 5 % of the step: the option changes the system
