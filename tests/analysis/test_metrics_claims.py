"""Metrics and claim checks on constructed signals with known answers (each can fail)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehss_fmi.claims import piecewise_claims, robustness_claim, step_claims
from ehss_fmi.metrics import chattering_index, reaching_time, response_metrics, time_inside_for_good

T = np.arange(0, 15001) * 1e-4  # the paper scenarios' grid


def first_order(tau: float, amplitude: float = 1e-3) -> np.ndarray:
    return amplitude * (1.0 - np.exp(-T / tau))


def result(**columns: np.ndarray) -> np.ndarray:
    dtype = [("time", float)] + [(k.replace("__", "."), float) for k in columns]
    out = np.zeros(T.size, dtype=dtype)
    out["time"] = T
    for k, v in columns.items():
        out[k.replace("__", ".")] = v
    return out


def test_time_inside_for_good():
    inside = np.array([True, False, True, True])
    assert time_inside_for_good(np.arange(4.0), inside) == 2.0
    assert math.isnan(time_inside_for_good(np.arange(4.0), np.array([True, False])))
    assert time_inside_for_good(np.arange(3.0), np.ones(3, bool)) == 0.0


def test_first_order_step_metrics():
    """x = 1 - exp(-t/tau): 1 % settling at tau*ln(100), no overshoot."""
    tau = 0.05
    x = first_order(tau)
    s = -0.6 * np.exp(-T / 0.004)
    m = response_metrics(T, x, np.full(T.size, 1e-3), np.exp(-T / tau), x * 1e7, x * 1e4, s)
    assert m.settling_time == pytest.approx(tau * math.log(100), abs=1e-4)  # atol = one step
    assert m.reaching_time == pytest.approx(0.004 * math.log(100), abs=1e-4)
    assert m.overshoot_percent == 0.0
    assert m.steady_state_error == pytest.approx(1e-3 * math.exp(-1.5 / tau), rel=1e-9)
    assert reaching_time(T, s) == m.reaching_time


def test_chattering_index_counts_oscillations():
    pulse = np.sin(np.pi * T / 1.5)  # one smooth hump: TV = 2 * peak
    assert chattering_index(pulse) == pytest.approx(1.0, rel=1e-6)
    chatter = pulse + 0.2 * np.sign(np.sin(2 * np.pi * 200 * T))
    assert chattering_index(chatter) > 50


def step_result(x: np.ndarray, s: np.ndarray, u: np.ndarray) -> np.ndarray:
    return result(plant__x=x, controller__s=s, controller__e=x - 1e-3, plant__P_L=1e4 * np.ones_like(x),
                  plant__F_L=55.5 * np.ones_like(x), controller__u=u)


FIGS = {"s": "Fig. 2", "e": "Fig. 3", "x": "Fig. 4", "P_L": "Figs. 6-7", "u": "Fig. 8"}


def test_step_claims_pass_and_fail():
    good = step_result(first_order(0.05), -0.6 * np.exp(-T / 0.004), np.exp(-T / 0.05) * 0.01)
    assert all(c.passed for c in step_claims("200 kg", good, FIGS))
    slow_s = step_result(first_order(0.05), -0.6 * np.exp(-T / 0.05), np.exp(-T / 0.05) * 0.01)
    assert {c.key: c.passed for c in step_claims("200 kg", slow_s, FIGS)}["200 kg.reaching"] is False
    chatter = step_result(first_order(0.05), -0.6 * np.exp(-T / 0.004),
                          0.01 * np.sign(np.sin(2 * np.pi * 100 * T)))
    assert {c.key: c.passed for c in step_claims("200 kg", chatter, FIGS)}["200 kg.smooth_current"] is False
    short = step_result(first_order(0.05, 0.9e-3), -0.6 * np.exp(-T / 0.004), np.zeros(T.size) + 1e-3)
    verdicts = {c.key: c.passed for c in step_claims("200 kg", short, FIGS)}
    assert verdicts["200 kg.position"] is False and verdicts["200 kg.error"] is False


def test_robustness_claim_threshold_is_five_percent_of_the_step():
    a = result(plant__x=first_order(0.05))
    assert robustness_claim(a, result(plant__x=first_order(0.05) + 4.9e-5), "Figs").passed
    assert not robustness_claim(a, result(plant__x=first_order(0.05) + 5.1e-5), "Figs").passed


def test_piecewise_claims_judge_each_level():
    x_ref = np.where(T < 0.75, 1e-3, 2e-3)
    lag = 0.05
    x = np.where(T < 0.75, first_order(lag), 1e-3 + first_order(lag)[np.maximum(np.arange(T.size) - 7500, 0)])
    good = result(plant__x=x, reference__x_ref=x_ref, plant__P_L=np.zeros(T.size))
    tracking, pressure = piecewise_claims(good, 0.5)
    assert tracking.passed and pressure.passed
    stuck = result(plant__x=np.where(T < 0.75, x, 1e-3), reference__x_ref=x_ref, plant__P_L=np.full(T.size, 8e6))
    tracking, pressure = piecewise_claims(stuck, 0.5)
    assert not tracking.passed and not pressure.passed
