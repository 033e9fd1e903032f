"""Analytic checks of the stepping algorithms on mock FMUs.

The mock integrator is exact for an input held over the step
(x_{n+1} = x_n + h u_n), so the expected values below are exact
discrete-time solutions; tolerances only absorb floating-point rounding
(O(1) values, a few hundred operations: 1e-12 is generous, and every
compared effect is >= 1e-3).
"""

from __future__ import annotations

import numpy as np
import pytest

from ehss_fmi.master import (
    AlgebraicLoopError,
    Algorithm,
    Component,
    Connection,
    Execution,
    Experiment,
    LoopSolver,
    Recorder,
    System,
    simulate,
)

ROUNDING = 1e-12


def feedback_loop(fmus, k: float, gain: str = "MockGain") -> System:
    """x' = u, u = -k x: integrator and feedthrough gain in a loop."""
    return System(
        [Component("integ", fmus["MockIntegrator"], {"x0": 1.0}), Component("gain", fmus[gain], {"k": -k})],
        [Connection("integ.x", "gain.u"), Connection("gain.y", "integ.u")],
    )


def run(system: System, experiment: Experiment, variables: list[str]) -> np.ndarray:
    rec = Recorder(variables)
    outcome = simulate(system, experiment, [rec])
    assert outcome.completed, outcome.message
    return rec.result


@pytest.mark.parametrize("algorithm", [Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL])
def test_feedback_loop_matches_sampled_exponential(fmus, algorithm):
    k, h = 3.0, 0.01
    r = run(feedback_loop(fmus, k), Experiment(stop=1.0, step=h, algorithm=algorithm), ["integ.x", "gain.y"])
    n = np.arange(101)
    # the gain acts on x(t_n) at t_n (no extra delay): x_{n+1} = x_n (1 - k h)
    np.testing.assert_allclose(r["integ.x"], (1 - k * h) ** n, rtol=0, atol=ROUNDING)
    np.testing.assert_allclose(r["gain.y"], -k * r["integ.x"], rtol=0, atol=ROUNDING)
    # a one-step delay would give x_{n+1} = x_n - k h x_{n-1}: differs by ~1e-3 here
    assert np.max(np.abs(r["integ.x"] - np.exp(-k * r["time"]))) < 2e-2


def test_jacobi_delayed_adds_one_step_of_delay_on_feedthrough(fmus):
    """JACOBI_DELAYED (masters such as ecos): the gain's output reaches the integrator one
    step late: u_n = -k x_{n-1} (u_0 = -k x_0 from the ordered initial exchange), so
    x_{n+1} = x_n - k h x_{n-1}; the exact recurrence, not the sampled exponential."""
    k, h = 3.0, 0.01
    r = run(feedback_loop(fmus, k), Experiment(stop=1.0, step=h, algorithm=Algorithm.JACOBI_DELAYED),
            ["integ.x", "gain.y"])
    x = np.empty(101)
    x[0] = 1.0
    x[1] = x[0] - k * h * x[0]
    for n in range(1, 100):
        x[n + 1] = x[n] - k * h * x[n - 1]
    np.testing.assert_allclose(r["integ.x"], x, rtol=0, atol=ROUNDING)
    # recorded: the gain's output for its input of t_n (the integrator got the previous one)
    np.testing.assert_allclose(r["gain.y"], -k * r["integ.x"], rtol=0, atol=ROUNDING)
    # and it is not the undelayed loop (differs by ~1e-3 here)
    assert np.max(np.abs(r["integ.x"] - (1 - k * h) ** np.arange(101))) > 1e-4


@pytest.mark.parametrize("gain", ["MockPlainGain", "MockGain3"])
def test_missing_dependency_info_is_conservative_but_exact(fmus, gain):
    """No ModelStructure dependencies (PythonFMU default; FMI 3 mock): the gain
    counts as direct feedthrough; the loop is closed by the integrator."""
    k, h = 3.0, 0.01
    system = feedback_loop(fmus, k, gain)
    rec = Recorder(["integ.x"])
    with Execution(system, Experiment(stop=0.5, step=h), [rec]) as execution:
        assert execution.dependencies.feedthrough == {"integ": False, "gain": True}
        assert execution.dependencies.loops == ()
        assert execution.run().completed
    np.testing.assert_allclose(rec.result["integ.x"], (1 - k * h) ** np.arange(51), rtol=0, atol=ROUNDING)


def test_missing_dependency_info_makes_a_conservative_loop(fmus):
    """Two gains without dependency info: treated as an algebraic loop and iterated
    (y1 = k u1, u1 = y2 = k y1 -> fixed point 0 from any start)."""
    system = System(
        [Component("a", fmus["MockPlainGain"], {"k": 0.5}), Component("b", fmus["MockGain3"], {"k": 0.5})],
        [Connection("a.y", "b.u"), Connection("b.y", "a.u")],
    )
    rec = Recorder(["a.y", "b.y"])
    with Execution(system, Experiment(stop=0.02, step=0.01), [rec]) as execution:
        assert [g.members for g in execution.dependencies.loops] == [("a", "b")]
        assert execution.run().completed
    np.testing.assert_array_equal(rec.result["a.y"], 0.0)


def test_declared_dependencies_remove_the_false_loop(fmus):
    with Execution(feedback_loop(fmus, 1.0), Experiment(stop=0.1, step=0.01)) as execution:
        assert execution.dependencies.loops == ()
        assert execution.dependencies.order == ("integ", "gain")


def ramp_system(fmus, src_multiple: int = 1, integ_multiple: int = 1) -> System:
    """y = t integrated: x' = t."""
    return System(
        [
            Component("src", fmus["MockSource"], {"a": 1.0}, step_multiple=src_multiple),
            Component("integ", fmus["MockIntegrator"], step_multiple=integ_multiple),
        ],
        [Connection("src.y", "integ.u")],
    )


def test_jacobi_and_gauss_seidel_differ_where_they_must(fmus):
    h, n = 0.1, 10
    jac = run(ramp_system(fmus), Experiment(stop=1.0, step=h, algorithm=Algorithm.JACOBI), ["integ.x"])
    gs = run(ramp_system(fmus), Experiment(stop=1.0, step=h, order=("src", "integ")), ["integ.x"])
    # Jacobi: u = t_n over [t_n, t_n+1]; Gauss-Seidel after src stepped: u = t_{n+1}
    assert jac["integ.x"][-1] == pytest.approx(h * h * n * (n - 1) / 2, abs=ROUNDING)  # 0.45
    assert gs["integ.x"][-1] == pytest.approx(h * h * n * (n + 1) / 2, abs=ROUNDING)  # 0.55


def test_gauss_seidel_equals_jacobi_when_the_consumer_steps_first(fmus):
    jac = run(ramp_system(fmus), Experiment(stop=1.0, step=0.1, algorithm=Algorithm.JACOBI), ["integ.x", "src.y"])
    gs = run(ramp_system(fmus), Experiment(stop=1.0, step=0.1, order=("integ", "src")), ["integ.x", "src.y"])
    np.testing.assert_array_equal(jac, gs)


def test_multi_rate_slow_consumer(fmus):
    """integ steps every 3 macro steps (3h; last step shortened to h), u = t_n."""
    h = 0.1
    r = run(ramp_system(fmus, integ_multiple=3), Experiment(stop=1.0, step=h, algorithm=Algorithm.JACOBI), ["integ.x"])
    # steps from t=0, 0.3, 0.6 (3h each) and 0.9 (h); outputs held between its points
    expected = [0, 0, 0, 0, 0, 0, 0.09, 0.09, 0.09, 0.27, 0.36]
    np.testing.assert_allclose(r["integ.x"], expected, rtol=0, atol=ROUNDING)


@pytest.mark.parametrize("algorithm", [Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL])
def test_multi_rate_slow_producer_is_held_not_peeked(fmus, algorithm):
    """src steps every 2 macro steps; the fast integrator sees t_{2m} held
    (never the value at the end of the slow step before its time)."""
    h = 0.1
    order = ("integ", "src") if algorithm is Algorithm.GAUSS_SEIDEL else None
    r = run(ramp_system(fmus, src_multiple=2), Experiment(stop=1.0, step=h, algorithm=algorithm, order=order), ["integ.x"])
    held = [h * (n - n % 2) for n in range(10)]
    assert r["integ.x"][-1] == pytest.approx(h * sum(held), abs=ROUNDING)  # 0.4


def test_time_grid_is_start_plus_n_times_step(fmus):
    t0, h, n = 0.1, 0.1, 30
    r = run(ramp_system(fmus), Experiment(start=t0, stop=t0 + n * h, step=h), ["src.y"])
    grid = t0 + np.arange(n + 1) * h
    np.testing.assert_array_equal(r["time"], grid)
    accumulated = np.cumsum(np.r_[t0, np.full(n, h)])
    assert np.any(accumulated != grid)  # the check above can fail for t += h


def two_gains(fmus, k1: float, k2: float, b1: float = 1.0, b2: float = 2.0) -> System:
    return System(
        [Component("g1", fmus["MockGain"], {"k": k1, "b": b1}), Component("g2", fmus["MockGain"], {"k": k2, "b": b2})],
        [Connection("g1.y", "g2.u"), Connection("g2.y", "g1.u")],
    )


def test_algebraic_loop_solved_to_the_analytic_fixed_point(fmus):
    k1, k2, b1, b2 = 0.5, -0.8, 1.0, 2.0
    y1 = (k1 * b2 + b1) / (1 - k1 * k2)
    y2 = k2 * y1 + b2
    exp = Experiment(stop=0.02, step=0.01, loop_solver=LoopSolver(rel_tolerance=1e-12, abs_tolerance=1e-14))
    r = run(two_gains(fmus, k1, k2, b1, b2), exp, ["g1.y", "g2.y"])
    # contraction 0.4: the error after the last sweep is <= 0.4/0.6 * 1e-12 |y|
    np.testing.assert_allclose(r["g1.y"], y1, rtol=1e-11)
    np.testing.assert_allclose(r["g2.y"], y2, rtol=1e-11)


def test_non_contractive_loop_is_reported_by_name(fmus):
    execution = Execution(two_gains(fmus, 2.0, 2.0), Experiment(stop=0.02, step=0.01))
    with pytest.raises(AlgebraicLoopError) as info:
        with execution:
            execution.run()
    assert set(info.value.variables) == {"g1.y->g2.u", "g2.y->g1.u"}
    assert "did not converge in 50 iterations" in str(info.value)
    assert all(inst.closed for inst in execution.closed_instances)


def test_loops_can_be_forbidden(fmus):
    exp = Experiment(stop=0.02, step=0.01, loop_solver=LoopSolver(max_iterations=0))
    execution = Execution(two_gains(fmus, 0.5, 0.5), exp)
    with pytest.raises(AlgebraicLoopError, match="not allowed") as info:
        execution.__enter__()
    assert "g1.y->g2.u" in info.value.variables
    assert execution.instances == []  # refused before instantiating anything
