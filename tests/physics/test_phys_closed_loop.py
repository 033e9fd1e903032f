"""Closed-loop claims of the paper (section 5) with the sampled controller.

Sampled loop as in co-simulation: the SMC is evaluated at communication points every
1e-4 s and its current held (zero-order hold) while PlantIntegrator advances the plant
(true mass m). 1 mm ideal step at t = 0, printed smoothing mu/(2 pi) atan(10 s),
mu_0 = DEFAULT_MU_0, m_n = 135 kg.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from ehss_fmi.physics.parameters import DEFAULT_MU_0, PlantParameters, SmcParameters, Smoothing
from ehss_fmi.physics.plant import PlantIntegrator, PlantState, derivatives
from ehss_fmi.physics.reference import Step
from ehss_fmi.physics.smc import control

H = 1e-4        # communication step, s
T_END = 1.5     # s (the paper: x1 -> 0 within 1.5 s, Fig. 3)
STEP = 1e-3     # m
LAM, LAM0 = 20.0, 30.0


@functools.lru_cache(maxsize=None)
def closed_loop(m: float):
    """Arrays t, s, x1, x1', x1'', u, P_L at the communication points (about 0.5 s each)."""
    c = SmcParameters(mu_0=DEFAULT_MU_0, smoothing=Smoothing.PRINTED_ATAN)
    assert (c.lambda_, c.lambda_0, c.m_n) == (LAM, LAM0, 135.0)
    p = PlantParameters(m=m)
    integ = PlantIntegrator(p)
    ref = Step(STEP)
    state = PlantState()
    n = round(T_END / H)
    rows = []
    for i in range(n + 1):
        t = i * H
        out = control(c, state.x, state.v, state.P_L, ref.sample(t))
        a = derivatives(p, state, out.u, 0.0).v
        rows.append((t, out.s, state.x - STEP, state.v, a, out.u, state.P_L))
        if i < n:
            state = integ.advance(state, out.u, 0.0, H)
    return tuple(np.array(col) for col in zip(*rows))


MASSES = (20.0, 75.0, 200.0, 250.0)


def _reaching_time(t, s):
    """First time after which |s| stays below 1 % of |s(0)|."""
    above = np.nonzero(np.abs(s) >= 0.01 * abs(s[0]))[0]
    return t[above[-1] + 1]


def _settling_time(t, x1):
    """First time after which |x - 1 mm| stays within 1 % of 1 mm up to T_END."""
    outside = np.nonzero(np.abs(x1) > 0.01 * STEP)[0]
    return t[outside[-1] + 1]


@pytest.mark.parametrize("m", MASSES)
def test_switching_function_reaches_zero(m):
    t, s, *_ = closed_loop(m)
    assert s[0] == pytest.approx(-LAM * LAM0 * STEP, rel=1e-15)  # at rest: s = lambda lambda_o x1
    # Paper (Fig. 2, 200 kg): s reaches zero within 0.1 s. Measured here: 12.0, 16.5,
    # 2.3 and 9.4 ms for 20, 75, 200, 250 kg; the claim checked is the notes' 0.02 s.
    assert _reaching_time(t, s) <= 0.02


@pytest.mark.parametrize("m", MASSES)
def test_position_settles_and_stays(m):
    t, s, x1, *_ = closed_loop(m)
    # Measured: 0.370, 0.336, 0.217, 0.364 s for 20, 75, 200, 250 kg; x then stays
    # within 1 % of the step up to 1.5 s (the window is the whole remaining run).
    assert _settling_time(t, x1) <= 0.4
    assert abs(x1[-1]) <= 1e-4 * STEP  # x1 -> 0 within 1.5 s (Fig. 3): measured < 1e-8 m


@pytest.mark.parametrize("m", MASSES)
def test_pressure_and_current_stay_moderate_and_smooth(m):
    t, s, x1, v, a, u, P_L = closed_loop(m)
    # Figs. 6-8: P_L and F_L within limits, u smooth. A 1 mm step needs tens of kPa
    # (notes: 10-40 kPa) and currents of order 10 mA.
    assert np.max(np.abs(P_L)) < 0.01 * PlantParameters().P_s
    assert np.max(np.abs(u)) < 0.03
    # No chattering after the reaching phase: the current changes by less than 1 % of its
    # peak per communication step, and never reverses its increments back and forth
    # step after step (a chattering ZOH loop alternates the sign of du every step).
    late = t >= 0.05
    du = np.diff(u[late])
    assert np.max(np.abs(du)) < 0.01 * np.max(np.abs(u))
    alternations = np.count_nonzero(np.sign(du[1:]) * np.sign(du[:-1]) < 0)
    assert alternations < 20


def _impulse_response_l1(A):
    """int_0^inf |g|, g the impulse response of A x'' + L x' + LL x (closed form)."""
    r1, r2 = np.roots([A, LAM + LAM0, LAM * LAM0])
    tt = np.linspace(0.0, 5.0, 500001)
    g = ((np.exp(r1 * tt) - np.exp(r2 * tt)) / (A * (r1 - r2))).real
    return np.sum(np.abs(g)) * (tt[1] - tt[0]), (r1, r2)


def _homogeneous(A, x0, v0, tt):
    r1, r2 = np.roots([A, LAM + LAM0, LAM * LAM0]).astype(complex)
    c1, c2 = np.linalg.solve(np.array([[1, 1], [r1, r2]]), np.array([x0, v0], dtype=complex))
    return (c1 * np.exp(r1 * tt) + c2 * np.exp(r2 * tt)).real


T_SLIDE = 0.05  # s, well after the reaching phase for every mass


@pytest.mark.parametrize("m", (135.0,) + MASSES)
def test_sliding_phase_dynamics(m):
    """After reaching, x1 follows (m/m_n) x1'' + (lambda+lambda_o) x1' + lambda lambda_o x1 = s.

    The controller evaluates dx2/dt in s with its nominal mass (it measures no
    acceleration): s = (m/m_n) x1'' + L x1' + LL x1 for a step (x_d'' = 0). At m = m_n
    this is eq. 17 of the paper (roots -20 and -30 1/s); otherwise the sliding dynamics
    depend on the true mass (20 kg: roots -12.5 and -325 1/s; 200 kg: -16.9 +- 11.0j).
    """
    t, s, x1, v, a, *_ = closed_loop(m)
    A = m / 135.0
    # The identity itself, at every sample (exact: the same formula in another order).
    assert np.max(np.abs(A * a + (LAM + LAM0) * v + LAM * LAM0 * x1 - s)) <= 1e-9 * abs(s[0])
    i0 = np.searchsorted(t, T_SLIDE)
    tt = t[i0:] - t[i0]
    l1, roots = _impulse_response_l1(A)
    # |x1 - homogeneous solution| <= int|g| * sup|s| (variation of constants). s is only
    # sampled; between samples it moves by far less than its sampled maximum, hence 2x.
    bound = 2.0 * l1 * np.max(np.abs(s[i0:]))
    deviation = np.max(np.abs(x1[i0:] - _homogeneous(A, x1[i0], v[i0], tt)))
    assert deviation <= bound
    # Not vacuous: s is ~0 by then, the bound is 0.3 % (135 kg) .. 2.5 % (20 kg) of x1(t0).
    assert bound < 0.05 * abs(x1[i0])
    if m != 135.0:
        # eq. 17 as printed (A = 1) does NOT describe the loop when m != m_n: its
        # prediction misses by 5e-2 .. 8.5e-2 of x1(t0), 15-36x the deviation of the
        # mass-dependent equation and beyond the (2x) bound.
        dev17 = np.max(np.abs(x1[i0:] - _homogeneous(1.0, x1[i0], v[i0], tt)))
        assert dev17 > 10 * deviation and dev17 > bound
    else:
        # decay rate: after 0.3 s the e^{-30 t} mode has decayed 20x more than e^{-20 t}:
        # x1 decays at the slower root lambda = 20 1/s.
        j = np.searchsorted(t, 0.3)
        k = np.searchsorted(t, 0.4)
        rate = -np.log(x1[k] / x1[j]) / (t[k] - t[j])
        assert rate == pytest.approx(LAM, rel=0.02)


@pytest.mark.parametrize("F_ext", (100.0, -500.0))
def test_constant_external_force_leaves_a_steady_error(F_ext):
    """A known limitation, documented in docs/model.md: the controller computes dx2/dt
    from the model with m_n and knows no external force, so its s is
    s = (m x'' - F_ext)/m_n + L x1' + LL x1. At rest s ~ 0 then needs
    x1 = (F_ext/m_n + s)/LL ~ F_ext/(m_n LL): 1.23 mm per 100 N, more than the step."""
    m = 200.0
    p = PlantParameters(m=m)
    c = SmcParameters()
    integ = PlantIntegrator(p)
    ref = Step(STEP)
    state = PlantState()
    for i in range(10000):  # 1 s: the sliding dynamics (slowest ~ -16.9 1/s) have settled
        out = control(c, state.x, state.v, state.P_L, ref.sample(i * H))
        state = integ.advance(state, out.u, F_ext, H)
    x1 = state.x - STEP
    assert abs(state.v) < 1e-6
    # exact at rest (v = x'' = 0), up to the ~1e-6 m/s residual velocity times L/LL
    assert x1 == pytest.approx((F_ext / c.m_n + out.s) / (LAM * LAM0), abs=1e-7)
    # s does not quite reach 0 (|s| ~ 0.02-0.06 m/s^2, the printed atan's small gain);
    # the force term dominates: measured x1 = 0.97 F_ext/(m_n LL) for both signs
    assert x1 == pytest.approx(F_ext / (c.m_n * LAM * LAM0), rel=0.05)
