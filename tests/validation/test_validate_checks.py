"""Each check's verdict on constructed inputs (no FMU runs): it passes on good numbers
and fails, naming the reason, on bad ones; the order estimate on synthetic data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehss_fmi.validation import (
    AlgorithmPair,
    PlantStudy,
    Segment,
    Series,
    evaluate_algorithms,
    evaluate_convergence,
    evaluate_fmu_problems,
    evaluate_plant,
    evaluate_series,
    input_signal,
    observed_orders,
    relative_error,
    schedule_value,
)

STEPS = (2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)


# ---------------------------------------------------------------- order of convergence

@pytest.mark.parametrize("p", [0.5, 1.0, 2.0, 3.0])
def test_observed_order_recovers_known_order(p):
    errors = [3.7e-4 * h**p for h in STEPS]
    orders = observed_orders(STEPS, errors)
    assert len(orders) == len(STEPS) - 1
    # e = C h^p exactly: the estimate is exact up to rounding of log().
    assert np.allclose(orders, p, rtol=0, atol=1e-12)


def test_observed_order_with_higher_order_term_tends_to_leading_order():
    # e = h + 50 h^2: the h^2 term matters at coarse steps (order > 1) and fades.
    errors = [h + 50.0 * h**2 for h in STEPS]
    orders = observed_orders(STEPS, errors)
    assert orders[0] > orders[-1] > 1.0
    assert all(a > b for a, b in zip(orders, orders[1:]))
    # leading correction: log2(1 + 50h*(1/2)...) ~ 50h/(1+50h) / ln 2 at h = 6.25e-5
    assert orders[-1] == pytest.approx(1.0 + math.log2((1 + 50 * 1.25e-4) / (1 + 50 * 6.25e-5)),
                                       abs=1e-12)


def test_observed_order_on_non_halving_steps():
    steps = (1e-3, 3e-4, 1e-4)
    orders = observed_orders(steps, [2.0 * h**1.0 for h in steps])
    assert np.allclose(orders, 1.0, atol=1e-12)


def test_observed_order_is_nan_for_zero_or_nonfinite_errors():
    orders = observed_orders((1e-3, 5e-4, 2.5e-4, 1.25e-4), (1e-6, 0.0, math.inf, 1e-7))
    assert all(math.isnan(o) for o in orders)


def test_observed_order_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="3 steps but 2 errors"):
        observed_orders((1e-3, 5e-4, 2.5e-4), (1.0, 0.5))


# ---------------------------------------------------------------- check 1

def test_fmu_check_passes_without_problems_and_fails_on_one():
    assert evaluate_fmu_problems({"a.fmu": [], "b.fmu": []}).passed
    bad = evaluate_fmu_problems({"a.fmu": [], "b.fmu": ["Variable x: unit missing"]})
    assert not bad.passed
    assert bad.failures == ["b.fmu: Variable x: unit missing"]


def test_fmu_check_fails_when_no_fmu_was_found():
    check = evaluate_fmu_problems({})
    assert not check.passed and check.failures == ["no FMU found"]


# ---------------------------------------------------------------- check 2

def _plant(errors, ratio=0.93):
    return PlantStudy({h: {"x": e, "v": e, "P_L": e} for h, e in errors.items()}, ratio)


def test_plant_check_bound_is_inclusive_and_strict_above():
    assert evaluate_plant(_plant({1e-5: 1e-6, 1e-4: 3e-9}), 1e-6).passed
    bad = evaluate_plant(_plant({1e-5: 1e-6, 1e-4: 1.0000001e-6}), 1e-6)
    assert not bad.passed
    assert "step 0.0001 s: relative error in x" in bad.failures[0]


def test_plant_check_fails_on_nan_error():
    assert not evaluate_plant(_plant({1e-3: math.nan})).passed


def test_plant_check_fails_when_high_pressure_regime_not_reached():
    check = evaluate_plant(_plant({1e-3: 1e-9}, ratio=0.85), min_pressure_ratio=0.9)
    assert not check.passed
    assert "max |P_L|/P_s = 0.850" in check.failures[0]


def test_plant_check_only_judges_requested_signals():
    study = PlantStudy({1e-3: {"x": 1e-9, "v": 1.0, "P_L": 1e-9}}, 0.95)
    assert evaluate_plant(study, 1e-6, signals=("x", "P_L")).passed
    assert not evaluate_plant(study, 1e-6, signals=("x", "v", "P_L")).passed


def test_relative_error_scales_by_the_reference_peak():
    ref = np.array([0.0, 2.0, -4.0])
    assert relative_error(ref + np.array([0.0, 0.0, 4e-6]), ref) == pytest.approx(1e-6, rel=1e-12)
    assert relative_error(np.array([0.0, np.nan, 1.0]), ref) == math.inf
    assert relative_error(ref[:2], ref) == math.inf


def test_input_signal_repeats_each_breakpoint_for_true_steps():
    schedule = (Segment(0.0, 0.01, 0.0), Segment(0.03, -0.02, 5.0))
    sig = input_signal(schedule, 0.1)
    assert sig["time"].tolist() == [0.0, 0.03, 0.03, 0.1]
    assert sig["u"].tolist() == [0.01, 0.01, -0.02, -0.02]
    assert sig["F_ext"].tolist() == [0.0, 0.0, 5.0, 5.0]
    # the co-simulation side holds the segment that starts at or before t
    assert schedule_value(schedule, 0.029).u == 0.01
    assert schedule_value(schedule, 0.03).u == -0.02


# ---------------------------------------------------------------- check 3

def _series(p_x, p_u, coarse_extra=0.0, label="SMC 200 kg"):
    ex = tuple(4e-3 * h**p_x for h in STEPS)
    eu = tuple(0.2 * h**p_u for h in STEPS)
    ex = (ex[0] + coarse_extra,) + ex[1:]
    return Series(label, STEPS, ex, eu)


def test_convergence_check_passes_at_order_one():
    check = evaluate_convergence([_series(1.0, 1.0)], (0.75, 1.5), 5e-4)
    assert check.passed, check.failures


def test_convergence_check_ignores_steps_above_the_asymptotic_range():
    # the 2e-3 s error is 100 times too large (chattering regime): not judged
    assert evaluate_convergence([_series(1.0, 1.0, coarse_extra=1.0)], (0.75, 1.5), 5e-4).passed


@pytest.mark.parametrize("p_x, p_u, what", [(2.0, 1.0, "order in x = 2"),
                                            (1.0, 0.5, "order in u = 0.5"),
                                            (0.0, 1.0, "error in x does not decrease")])
def test_convergence_check_fails_outside_the_band(p_x, p_u, what):
    check = evaluate_convergence([_series(p_x, p_u)], (0.75, 1.5), 5e-4)
    assert not check.passed
    assert any(what in f for f in check.failures), check.failures


def test_convergence_check_fails_on_a_stagnating_error():
    s = _series(1.0, 1.0)
    ex = list(s.error_x)
    ex[-1] = ex[-2]  # no improvement over the last halving
    s = Series(s.label, s.steps, tuple(ex), s.error_u)
    failures = evaluate_series(s, (0.75, 1.5), 5e-4)
    assert any("does not decrease" in f for f in failures)
    assert any("order in x = 0" in f for f in failures)


def test_convergence_check_needs_two_asymptotic_steps():
    s = Series("SMC", (2e-3, 1e-3), (1e-5, 5e-6), (1e-3, 5e-4))
    assert not evaluate_convergence([s], (0.75, 1.5), 5e-4).passed
    assert not evaluate_convergence([], (0.75, 1.5), 5e-4).passed


# ---------------------------------------------------------------- check 4

def test_algorithms_stateless_pair_must_coincide_exactly():
    s = _series(1.0, 1.0)
    assert evaluate_algorithms([AlgorithmPair("SMC", s, s, 0.0, True)]).passed
    bad = evaluate_algorithms([AlgorithmPair("SMC", s, s, 1e-18, True)])
    assert not bad.passed and "although the controller is stateless" in bad.failures[0]


def test_algorithms_stateful_pair_may_differ_but_must_converge():
    j, g = _series(1.0, 1.0), _series(1.0, 1.0)
    assert evaluate_algorithms([AlgorithmPair("PID", j, g, 1e-6, False)]).passed
    assert not evaluate_algorithms([AlgorithmPair("PID", j, _series(1.0, 2.0), 1e-6, False)]).passed
