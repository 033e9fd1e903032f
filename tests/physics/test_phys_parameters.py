"""Parameter validation: every physical parameter checked for finiteness and sign."""

from __future__ import annotations

import math

import pytest

from ehss_fmi.physics.parameters import (
    ParameterError,
    PidParameters,
    PlantParameters,
    SmcParameters,
    Smoothing,
)

NON_FINITE = (math.nan, math.inf, -math.inf)
POSITIVE_PLANT = ("m", "V_t", "beta_e", "Omega", "P_s", "Cd_w_sqrt_rho", "K_v")
NON_NEGATIVE_PLANT = ("b", "k", "C_tm", "tau_v")


def _cases(names, bad_values):
    return [(n, v) for n in names for v in bad_values]


def _check(error: ParameterError, name: str, value: float) -> None:
    assert isinstance(error, ValueError)
    assert error.name == name
    assert error.value is value or error.value == value
    text = str(error)
    assert name in text
    assert repr(value) in text


def test_defaults_are_valid_and_match_table_1():
    p = PlantParameters().validate()
    assert (p.b, p.Omega, p.V_t, p.C_tm, p.k, p.beta_e) == (19.84e3, 5.55e-3, 1.75e-3, 1.5e-14, 70e3, 700e6)
    assert (p.Cd_w_sqrt_rho, p.P_s, p.K_v, p.tau_v) == (3.42e-5, 10e6, 0.03, 0.0)
    assert p.K_q == pytest.approx(3.42e-5 * 0.03, rel=1e-15)
    # 4*beta_e*Omega^2/V_t = 4*700e6*5.55e-3^2/1.75e-3 = 4.9284e7 N/m (model notes: 4.9e7).
    assert p.hydraulic_stiffness == pytest.approx(4.9284e7, rel=1e-12)
    c = SmcParameters().validate()
    assert c.delta_m == 115.0  # max|m - m_n| = 250 - 135 kg (paper, section 5)
    PidParameters().validate()


@pytest.mark.parametrize("name,value", _cases(POSITIVE_PLANT, (0.0, -1.0) + NON_FINITE))
def test_positive_plant_parameter_rejected(name, value):
    with pytest.raises(ParameterError) as info:
        PlantParameters().replace(**{name: value}).validate()
    _check(info.value, name, value)


@pytest.mark.parametrize("name,value", _cases(NON_NEGATIVE_PLANT, (-1e-30, -1.0) + NON_FINITE))
def test_non_negative_plant_parameter_rejected(name, value):
    with pytest.raises(ParameterError) as info:
        PlantParameters().replace(**{name: value}).validate()
    _check(info.value, name, value)


@pytest.mark.parametrize("name", NON_NEGATIVE_PLANT)
def test_non_negative_plant_parameter_accepts_zero(name):
    PlantParameters().replace(**{name: 0.0}).validate()


@pytest.mark.parametrize("value", ("200", None, True))
def test_non_number_rejected(value):
    with pytest.raises(ParameterError) as info:
        PlantParameters().replace(m=value).validate()
    assert info.value.name == "m" and repr(value) in str(info.value)


def test_replace_rejects_unknown_name():
    with pytest.raises(TypeError, match="mass"):
        PlantParameters().replace(mass=1.0)


SMC_POSITIVE = {"lambda_": "lambda", "lambda_0": "lambda_0", "m_min": "m_min", "m_n": "m_n",
                "m_max": "m_max", "mu_0": "mu_0", "smoothing_gain": "smoothing_gain"}


@pytest.mark.parametrize("field,value", _cases(SMC_POSITIVE, (0.0, -1.0) + NON_FINITE))
def test_positive_smc_parameter_rejected(field, value):
    with pytest.raises(ParameterError) as info:
        SmcParameters(**{field: value}).validate()
    _check(info.value, SMC_POSITIVE[field], value)


@pytest.mark.parametrize("value", (-1.0,) + NON_FINITE)
def test_u_max_rejected(value):
    with pytest.raises(ParameterError) as info:
        SmcParameters(u_max=value).validate()
    _check(info.value, "u_max", value)


@pytest.mark.parametrize("m_min,m_n,m_max,bad", [
    (136.0, 135.0, 250.0, "m_min"),   # m_min > m_n
    (20.0, 135.0, 134.0, "m_max"),    # m_n > m_max
    (20.0, 251.0, 250.0, "m_max"),
])
def test_mass_ordering(m_min, m_n, m_max, bad):
    with pytest.raises(ParameterError) as info:
        SmcParameters(m_min=m_min, m_n=m_n, m_max=m_max).validate()
    _check(info.value, bad, {"m_min": m_min, "m_max": m_max}[bad])
    assert "m_n" in str(info.value)


def test_mass_ordering_accepts_equality():
    SmcParameters(m_min=135.0, m_n=135.0, m_max=135.0).validate()


def test_smoothing_rejected():
    with pytest.raises(ParameterError) as info:
        SmcParameters(smoothing=7).validate()
    assert info.value.name == "smoothing" and "7" in str(info.value)
    for s in Smoothing:
        SmcParameters(smoothing=s).validate()


def test_smc_validates_its_nominal_plant():
    with pytest.raises(ParameterError) as info:
        SmcParameters(nominal=PlantParameters(beta_e=-1.0)).validate()
    _check(info.value, "beta_e", -1.0)


@pytest.mark.parametrize("name,value", _cases(("K_p", "K_i", "K_d", "u_max"), (-1.0,) + NON_FINITE))
def test_pid_parameter_rejected(name, value):
    with pytest.raises(ParameterError) as info:
        PidParameters(**{name: value}).validate()
    _check(info.value, name, value)
