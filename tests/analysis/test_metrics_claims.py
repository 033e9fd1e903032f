"""Metrics and claim checks on constructed signals with known answers (each can fail)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehss_fmi.claims import MissingRoleError, piecewise_claims, robustness_claim, step_claims
from ehss_fmi.master import VariableRef
from ehss_fmi.metrics import (METRIC_ROLES, chattering_index, format_metric, reaching_time,
                              response_metrics, role_metrics, time_inside_for_good)
from ehss_fmi.roles import Role, RoleBinding, RoleSignals

T = np.arange(0, 15001) * 1e-4  # the paper scenarios' grid


def first_order(tau: float, amplitude: float = 1e-3) -> np.ndarray:
    return amplitude * (1.0 - np.exp(-T / tau))


COLUMN_ROLES = {"plant.x": Role.POSITION, "reference.x_ref": Role.REFERENCE, "controller.u": Role.CURRENT,
                "plant.P_L": Role.LOAD_PRESSURE, "plant.F_L": Role.LOAD_FORCE,
                "controller.s": Role.SWITCHING_FUNCTION, "controller.e": Role.ERROR}


def result(**columns: np.ndarray) -> RoleSignals:
    """Role signals (SI units) of a result with these columns (``plant__x`` is plant.x)."""
    dtype = [("time", float)] + [(k.replace("__", "."), float) for k in columns]
    out = np.zeros(T.size, dtype=dtype)
    out["time"] = T
    for k, v in columns.items():
        out[k.replace("__", ".")] = v
    bindings = {COLUMN_ROLES[n]: RoleBinding(COLUMN_ROLES[n], VariableRef.parse(n), COLUMN_ROLES[n].unit)
                for n in out.dtype.names[1:]}
    return RoleSignals(out, bindings)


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


def test_role_metrics_equal_response_metrics_and_convert_units():
    """Metrics by role are response_metrics's numbers; a vendor's mm and mA convert to m and A."""
    x, s, u = first_order(0.05), -0.6 * np.exp(-T / 0.004), np.exp(-T / 0.05) * 0.01
    si = result(plant__x=x, reference__x_ref=np.full(T.size, 1e-3), controller__u=u,
                plant__P_L=x * 1e7, plant__F_L=x * 1e4, controller__s=s)
    by_role = role_metrics(si)
    assert by_role.missing == {}
    expected = response_metrics(T, x, np.full(T.size, 1e-3), u, x * 1e7, x * 1e4, s).to_dict()
    assert by_role.to_dict() == expected  # same arithmetic: bit-identical
    data = np.zeros(T.size, dtype=[("time", float), ("vendor.pos_mm", float), ("ref.sp_mm", float),
                                   ("vendor.i_mA", float)])
    data["time"], data["vendor.pos_mm"], data["ref.sp_mm"], data["vendor.i_mA"] = T, x * 1e3, 1.0, u * 1e3
    vendor = RoleSignals(data, {
        Role.POSITION: RoleBinding(Role.POSITION, VariableRef.parse("vendor.pos_mm"), "mm", 1e-3),
        Role.REFERENCE: RoleBinding(Role.REFERENCE, VariableRef.parse("ref.sp_mm"), "mm", 1e-3),
        Role.CURRENT: RoleBinding(Role.CURRENT, VariableRef.parse("vendor.i_mA"), "mA", 1e-3)})
    m = role_metrics(vendor)
    for key in ("settling_time", "overshoot_percent", "max_abs_u", "chattering_index", "u_sign_changes"):
        # mm -> m and mA -> A each round once: relative 1 ulp-level differences at most
        assert m.values[key] == pytest.approx(expected[key], rel=1e-12, abs=1e-15), key
    assert m.values["steady_state_error"] == pytest.approx(expected["steady_state_error"], rel=1e-6)
    # the roles the vendor scenario lacks are named, per metric
    assert m.missing_roles() == {"reaching_time": ["switching_function"], "max_abs_P_L": ["load_pressure"],
                                 "max_abs_F_L": ["load_force"]}
    assert m.values["reaching_time"] is None and set(m.values) == set(METRIC_ROLES)


def test_format_metric_units_and_precision():
    assert format_metric("settling_time", 0.286912) == "0.2869 s"
    assert format_metric("max_abs_u", 0.0134567) == "13.46 mA"
    assert format_metric("max_abs_P_L", 35512.3) == "35.51 kPa"
    assert format_metric("max_abs_F_L", 197.123) == "197.1 N"
    assert format_metric("steady_state_error", 1.05e-11) == "1.050e-11 m"
    assert format_metric("steady_state_error", 2.5e-7) == "250 nm"
    assert format_metric("u_sign_changes", 3) == "3"
    assert format_metric("chattering_index", 0.97213) == "0.9721"
    assert format_metric("reaching_time", None) == "undefined"


def test_claims_name_the_missing_role():
    no_s = result(plant__x=first_order(0.05))
    with pytest.raises(MissingRoleError, match="200 kg claims needs the role.s. switching_function"):
        step_claims("200 kg", no_s, FIGS)
