"""The sliding-mode controller (eqs. 6-17) checked against finite differences along
independent (scipy) plant trajectories, and its building blocks checked analytically."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from _phys_reference import ATOL, plant_rhs, smooth_current
from ehss_fmi.physics.parameters import PlantParameters, SmcParameters, Smoothing
from ehss_fmi.physics.plant import LAMINAR_FRACTION
from ehss_fmi.physics.reference import ReferenceSample, Sine, SmoothStep, Step
from ehss_fmi.physics.smc import (
    control,
    current_from_new_control,
    drift,
    input_gain,
    switching_function,
    switching_term,
)

LAM, LAM0 = 20.0, 30.0          # lambda, lambda_o of the paper (section 5)
L, LL = LAM + LAM0, LAM * LAM0
REFERENCES = {
    # evaluated inside the transition, where x_d', x_d'', x_d''' are all non-zero
    "SmoothStep": SmoothStep(1e-3, 0.0, 0.05),
    "Sine": Sine(1e-3, 5.0, 0.4),
}
T_EVAL = np.linspace(0.005, 0.045, 41)
FD_STEP = 3e-6  # s


@functools.lru_cache(maxsize=None)
def _trajectory(m: float):
    """Open-loop plant response (true mass m) to the smooth current of _phys_reference,
    by DOP853 at rtol 1e-13 with a continuous 7th-order dense output."""
    p = PlantParameters(m=m)
    sol = solve_ivp(lambda t, y: plant_rhs(p, y, smooth_current(t), 0.0), (0.0, 0.06),
                    np.zeros(4), method="DOP853", rtol=1e-13, atol=ATOL * 0.1, dense_output=True)
    assert sol.success
    # The test trajectory must stay far from the laminar region, where plant_rhs differs.
    assert np.max(np.abs(sol.y[2])) < 0.1 * p.P_s
    return p, sol.sol


def _fd_and_model(m, ref, G=None, F=None):
    """(ds/dt by 5-point central differences, F + G*u_o) along the trajectory."""
    p, y_of = _trajectory(m)
    G = G or (lambda: input_gain(p, m))
    F = F or (lambda y, r: drift(p, m, LAM, LAM0, y[0], y[1], y[2], r))

    def s(t):
        y = y_of(t)
        return switching_function(p, m, LAM, LAM0, y[0], y[1], y[2], ref.sample(t))

    h = FD_STEP
    fd, model = [], []
    for t in T_EVAL:
        fd.append((-s(t + 2 * h) + 8 * s(t + h) - 8 * s(t - h) + s(t - 2 * h)) / (12 * h))
        y = y_of(t)
        u = smooth_current(t)
        u_o = u * math.sqrt(p.P_s - math.copysign(1.0, u) * y[2])  # eq. 6's new control
        model.append(F(y, ref.sample(t)) + G() * u_o)
    return np.array(fd), np.array(model)


def _relative(fd, model):
    # Relative to the largest measured |ds/dt| along the trajectory: ds/dt crosses zero,
    # so a pointwise relative error is meaningless there.
    return np.max(np.abs(fd - model)) / np.max(np.abs(fd))


@pytest.mark.parametrize("ref_name", REFERENCES)
@pytest.mark.parametrize("m", (20.0, 75.0, 200.0, 250.0))
def test_ds_dt_equals_F_plus_G_u_o(m, ref_name):
    fd, model = _fd_and_model(m, REFERENCES[ref_name])
    assert np.max(np.abs(fd)) > 100.0  # a non-trivial trajectory (|ds/dt| ~ 4e2..1.3e3 m/s^3)
    # Error budget: 5-point truncation (h*omega)^4/30 ~ 2e-12 at omega = 1600 rad/s;
    # dense-output error ~1e-13 of the state, amplified by the cancellation inside s
    # (Omega*P_L - b*v - k*x, terms ~1e3 times s) and divided by h*omega: ~1e-10.
    # Measured 1e-11 .. 3e-10. 1e-7 keeps a wide margin and is still 4 decades below the
    # smallest printed-paper error (test below).
    assert _relative(fd, model) < 1e-7


@pytest.mark.parametrize("m", (20.0, 200.0))
def test_printed_G_without_K_q_fails(m):
    p = PlantParameters(m=m)
    printed_G = lambda: 4.0 * p.Omega * p.beta_e / (m * p.V_t)  # noqa: E731  (paper, eq. 10)
    fd, model = _fd_and_model(m, REFERENCES["Sine"], G=printed_G)
    assert _relative(fd, model) > 1e3  # measured 1.8e6 .. 2.1e7: off by ~1/K_q ~ 1e6


@pytest.mark.parametrize("m", (20.0, 200.0))
def test_printed_last_term_of_F_fails(m):
    p = PlantParameters(m=m)

    def printed_F(y, r):  # lambda_o*m*(v - v_d) instead of lambda*lambda_o*m*(v - v_d)
        return drift(p, m, LAM, LAM0, y[0], y[1], y[2], r) - (LL - LAM0) * (y[1] - r.v)

    fd, model = _fd_and_model(m, REFERENCES["Sine"], F=printed_F)
    assert _relative(fd, model) > 1e-4  # measured 2.6e-2 .. 3.3e-2: 570*(v - v_d), v ~ mm/s


def test_printed_second_derivative_in_place_of_third_fails():
    m = 200.0
    p = PlantParameters(m=m)

    def printed_F(y, r):  # "-(L) m x_d'' - m x_d''" : x_d'' where x_d''' belongs
        return drift(p, m, LAM, LAM0, y[0], y[1], y[2], r) + r.j - r.a

    fd, model = _fd_and_model(m, REFERENCES["Sine"], F=printed_F)
    assert _relative(fd, model) > 1e-4  # measured 5.2e-2: |j_d - a_d| ~ A omega^3 = 31 m/s^3


# --- eq. 14: the bound on |Gamma(m) - Gamma(m_n)| ------------------------------------

def _gamma(p, m, x, v, P_L, ref):
    return drift(p, m, LAM, LAM0, x, v, P_L, ref) / input_gain(p, m)


def _random_samples(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield (rng.uniform(-5e-3, 5e-3), rng.uniform(-0.05, 0.05), rng.uniform(-2e6, 2e6),
               ReferenceSample(rng.uniform(-2e-3, 2e-3), rng.uniform(-0.05, 0.05),
                               rng.uniform(-5.0, 5.0), rng.uniform(-200.0, 200.0)))


def test_mu_bounds_the_mass_uncertainty_of_gamma():
    c = SmcParameters()
    p = c.nominal
    masses = np.concatenate([np.linspace(c.m_min, c.m_max, 47), [c.m_n]])
    worst = 0.0
    for x, v, P_L, ref in _random_samples(300, 2):
        mu = control(c, x, v, P_L, ref).mu
        bound = mu - c.mu_0
        g_n = _gamma(p, c.m_n, x, v, P_L, ref)
        for m in masses:
            d = abs(_gamma(p, m, x, v, P_L, ref) - g_n)
            # Rounding: Gamma sums terms up to ~1e3 times itself; 1e-12 of |Gamma| covers it.
            assert d <= bound * (1 + 1e-12) + 1e-12 * abs(g_n), (m, d, bound)
            worst = max(worst, d / bound)
    # The bound is tight: at m = m_min both terms reach it (m_n - m_min = m_max - m_n),
    # and for half of the samples their signs add. A bound using m_min^2, or missing a
    # term, would make this ratio smaller (or the assertion above fail).
    assert worst > 1 - 1e-9


def test_printed_bound_with_second_derivative_is_violated():
    c = SmcParameters()
    p = c.nominal
    pref = p.V_t / (4 * p.beta_e * p.Omega * p.K_q)  # K_q restored, only the x_d'' slip kept
    violated = 0
    for x, v, P_L, ref in _random_samples(200, 3):
        printed = c.mu_0 + pref * c.delta_m * (
            abs(p.b * p.k * x + p.b**2 * v - p.b * p.Omega * P_L) / (c.m_n * c.m_min)
            + abs(LL * v - L * ref.a - LL * ref.v - ref.a))
        d = abs(_gamma(p, c.m_min, x, v, P_L, ref) - _gamma(p, c.m_n, x, v, P_L, ref))
        violated += d > printed - c.mu_0
    assert violated > 20  # measured 58 of 200 (those where |j_d| matters)


# --- switching term (eq. 15 and its smoothings) -------------------------------------

MU, K = 37.0, 10.0
LIMIT = {Smoothing.PRINTED_ATAN: MU / 4, Smoothing.ATAN_2_OVER_PI: MU, Smoothing.SIGN: MU,
         Smoothing.SATURATION: MU, Smoothing.TANH: MU}
SLOPE_AT_0 = {Smoothing.PRINTED_ATAN: MU * K / (2 * math.pi),
              Smoothing.ATAN_2_OVER_PI: 2 * MU * K / math.pi,
              Smoothing.SATURATION: MU * K, Smoothing.TANH: MU * K}


@pytest.mark.parametrize("smoothing", list(Smoothing), ids=lambda s: s.name)
def test_switching_term(smoothing):
    f = lambda s: switching_term(smoothing, K, MU, s)  # noqa: E731
    s_grid = np.concatenate([-np.logspace(-9, 9, 181)[::-1], [0.0], np.logspace(-9, 9, 181)])
    values = np.array([f(float(s)) for s in s_grid])
    limit = LIMIT[smoothing]
    assert np.all(np.abs(values) <= limit)                                      # bounded
    assert all(f(-float(s)) == -f(float(s)) for s in s_grid)                     # odd
    assert np.all(np.diff(values) >= 0)                                          # monotone
    assert f(0.0) == 0.0
    # Limits: atan(k s) = pi/2 - 1/(k s) + ..., so at s = 1e9 the gap is ~1e-10 relative.
    assert f(1e9) == pytest.approx(limit, rel=1e-9)
    assert f(-1e9) == pytest.approx(-limit, rel=1e-9)
    if smoothing in SLOPE_AT_0:  # linear near 0: relative curvature error (k s)^2 ~ 1e-12
        assert f(1e-7) / 1e-7 == pytest.approx(SLOPE_AT_0[smoothing], rel=1e-9)
    else:
        assert f(1e-300) == MU and f(-1e-300) == -MU


def test_printed_smoothing_is_bounded_by_a_quarter_of_mu():
    # atan lies in (-pi/2, pi/2): mu/(2 pi) * pi/2 = mu/4, below the mu > |Delta Gamma| of the proof.
    values = [switching_term(Smoothing.PRINTED_ATAN, K, MU, s) for s in (1e3, 1e6, 1e12)]
    assert max(values) < MU / 4 and values[-1] == pytest.approx(MU / 4, rel=1e-12)
    assert switching_term(Smoothing.ATAN_2_OVER_PI, K, MU, 1e12) == pytest.approx(MU, rel=1e-12)


def test_saturation_boundary_layer():
    for s in (-0.2, -0.1, -0.05, 0.0, 0.03, 0.1, 0.1000001, 5.0):
        want = MU * max(-1.0, min(1.0, K * s))
        assert switching_term(Smoothing.SATURATION, K, MU, s) == pytest.approx(want, rel=1e-15, abs=1e-15)


def test_switching_term_rejects_unknown_smoothing():
    with pytest.raises(ValueError, match="smoothing"):
        switching_term(9, K, MU, 1.0)


# --- eq. 7 ---------------------------------------------------------------------------

def test_current_from_new_control_inverts_eq_6():
    p = PlantParameters()
    rng = np.random.default_rng(4)
    for _ in range(2000):
        u = rng.uniform(-0.05, 0.05)
        P_L = rng.uniform(-0.99, 0.99) * p.P_s
        u_o = u * math.sqrt(p.P_s - math.copysign(1.0, u) * P_L)
        # multiply, sqrt, divide: a few ulp
        assert current_from_new_control(p, u_o, P_L) == pytest.approx(u, rel=1e-15, abs=0.0)
    assert current_from_new_control(p, 0.0, 0.5 * p.P_s) == 0.0


@pytest.mark.parametrize("P_L", (1.0, 1.5, 3.0))
def test_current_from_new_control_floor(P_L):
    p = PlantParameters()
    floor = math.sqrt(LAMINAR_FRACTION * p.P_s)
    assert current_from_new_control(p, 2.0, P_L * p.P_s) == pytest.approx(2.0 / floor, rel=1e-15)
    assert current_from_new_control(p, -2.0, -P_L * p.P_s) == pytest.approx(-2.0 / floor, rel=1e-15)


# --- the control law as composed ----------------------------------------------------

def test_control_composes_its_parts():
    c = SmcParameters(smoothing=Smoothing.TANH)
    p = c.nominal
    for x, v, P_L, ref in _random_samples(50, 5):
        out = control(c, x, v, P_L, ref)
        assert out.s == switching_function(p, c.m_n, LAM, LAM0, x, v, P_L, ref)
        assert out.gamma_n == pytest.approx(_gamma(p, c.m_n, x, v, P_L, ref), rel=1e-12, abs=1e-12)
        assert out.u_o == pytest.approx(-out.gamma_n - switching_term(c.smoothing, K, out.mu, out.s),
                                        rel=1e-12, abs=1e-12)
        assert out.u == current_from_new_control(p, out.u_o, P_L)
        assert (out.e, out.e_dot) == (x - ref.x, v - ref.v)
        assert out.mu >= c.mu_0


@pytest.mark.parametrize("target", (1e-3, -1e-3))
def test_u_max_clamps(target):
    ref = Step(target).sample(0.0)
    free = control(SmcParameters(), 0.0, 0.0, 0.0, ref).u
    # At rest Gamma_n = 0 and u = mu_0/(2 pi) atan(10*600*target)/sqrt(P_s) ~ 1.4 mA.
    assert abs(free) > 1e-3 and math.copysign(1.0, free) == math.copysign(1.0, target)
    clamped = control(SmcParameters(u_max=1e-3), 0.0, 0.0, 0.0, ref).u
    assert clamped == math.copysign(1e-3, target)
    assert control(SmcParameters(u_max=1.0), 0.0, 0.0, 0.0, ref).u == free

