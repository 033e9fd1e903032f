"""The plant (eqs. 1-5) and its integrator against independent numpy/scipy references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from _phys_reference import plant_rhs, smooth_current, solve_held
from ehss_fmi.physics.parameters import PlantParameters
from ehss_fmi.physics.plant import (
    LAMINAR_FRACTION,
    IntegrationError,
    PlantIntegrator,
    PlantState,
    derivatives,
    outputs,
    signed_root,
    static_equilibrium,
    valve_flow,
)

MASSES = (20.0, 135.0, 250.0)


# --- derivatives ------------------------------------------------------------------

@pytest.mark.parametrize("tau_v", (0.0, 2e-3))
@pytest.mark.parametrize("m", MASSES)
def test_derivatives_match_independent_rhs(m, tau_v):
    p = PlantParameters(m=m, tau_v=tau_v)
    rng = np.random.default_rng(1)
    for _ in range(200):
        y = (rng.uniform(-5e-3, 5e-3), rng.uniform(-0.05, 0.05), rng.uniform(-0.9, 0.9) * p.P_s,
             rng.uniform(-3e-4, 3e-4))
        u, F = rng.uniform(-0.01, 0.01), rng.uniform(-2e3, 2e3)
        got = np.array(derivatives(p, PlantState(*y), u, F))
        want = plant_rhs(p, y, u, F)
        # Same formulas in another order: agreement to rounding. Each component is a sum
        # of terms up to ~1e3 times larger than the result, hence 1e-12 of the largest term.
        scale = np.array([0.05, 1e4 / m, 4 * p.beta_e / p.V_t * 1e-3, 0.3]) * 1e-12
        assert np.all(np.abs(got - want) <= scale + 1e-13 * np.abs(want)), (got, want)
        if tau_v == 0.0:
            assert got[3] == 0.0


def test_outputs_are_consistent_with_derivatives():
    p = PlantParameters(m=75.0)
    st = PlantState(1e-3, 2e-3, 3e5, 0.0)
    out = outputs(p, st, 4e-3, 150.0)
    d = derivatives(p, st, 4e-3, 150.0)
    assert out.a == d.v
    assert out.F_L == p.Omega * st.P_L
    assert out.x_v == p.K_v * 4e-3
    assert out.Q_L == valve_flow(p, p.K_v * 4e-3, st.P_L)


# --- integrator against solve_ivp ---------------------------------------------------

def _compare_held(p, h, n, F_ext, method="DOP853"):
    """Run n communication steps of h with u held per step; return the per-component
    max error relative to that component's max magnitude along the reference."""
    integ = PlantIntegrator(p, rtol=1e-10)
    state, ref = PlantState(), np.zeros(4)
    got, want = [], []
    for i in range(n):
        u = float(smooth_current(i * h))
        state = integ.advance(state, u, F_ext, h)
        ref = solve_held(p, ref, u, F_ext, h, method)
        got.append(np.array(state))
        want.append(ref)
    got, want = np.array(got), np.array(want)
    scale = np.max(np.abs(want), axis=0)
    scale[scale == 0.0] = 1.0
    return np.max(np.abs(got - want), axis=0) / scale


@pytest.mark.parametrize("h,n", [(1e-5, 200), (1e-4, 60), (1e-3, 20)])
@pytest.mark.parametrize("tau_v,F_ext", [(0.0, 0.0), (2e-3, 0.0), (0.0, 800.0)],
                         ids=["ideal-valve", "tau_v", "F_ext"])
def test_advance_matches_solve_ivp(h, n, tau_v, F_ext):
    p = PlantParameters(m=200.0, tau_v=tau_v)
    err = _compare_held(p, h, n, F_ext)
    # Local error per substep <= 1e-10 (mixed norm); measured global errors are
    # 1e-15 .. 1e-10 relative to the component's range. 1e-7 leaves room for error
    # accumulation over many substeps while still catching any O(h^4) formula slip.
    assert np.all(err <= 1e-7), err


def test_advance_matches_radau():
    # An implicit reference (different method family) for the stiffest mass.
    err = _compare_held(PlantParameters(m=20.0), 1e-4, 30, 300.0, method="Radau")
    assert np.all(err <= 1e-7), err


def test_step_hint_makes_replay_bit_identical():
    p = PlantParameters()
    a = PlantIntegrator(p)
    s1 = a.advance(PlantState(), 5e-3, 0.0, 1e-3)
    hint = a.step_hint
    s2 = a.advance(s1, -2e-3, 0.0, 1e-3)
    b = PlantIntegrator(p)
    b.step_hint = hint
    assert b.advance(s1, -2e-3, 0.0, 1e-3) == s2


# --- static equilibrium -----------------------------------------------------------

@pytest.mark.parametrize("F_ext,x", [(0.0, 1e-3), (1000.0, 1e-3), (-500.0, -2e-3), (0.0, 0.0)])
def test_static_equilibrium_is_a_rest_point(F_ext, x):
    p = PlantParameters()
    P_L, u = static_equilibrium(p, F_ext, x)
    assert P_L == pytest.approx((p.k * x - F_ext) / p.Omega, rel=1e-15)
    d = derivatives(p, PlantState(x, 0.0, P_L, p.K_v * u), u, F_ext)
    # dv/dt: Omega*P_L - k*x + F_ext cancels to rounding of terms ~1e3 N -> 1e-13*1e3/m.
    assert abs(d.v) <= 1e-12
    # dP/dt: leakage C_tm*P_L ~ 1e-9 m^3/s balances Q_L; rounding 1e-16 of each, times 4*beta/V_t.
    assert abs(d.P_L) <= 4 * p.beta_e / p.V_t * 1e-24
    assert d.x == 0.0


def test_long_simulation_converges_to_static_equilibrium():
    # With Table 1's leakage the slow mode has a time constant of ~3e4 s (Omega^2/(C_tm*k));
    # a leaky cylinder (C_tm = 2e-9) brings it to ~0.5 s so that 6 s suffice.
    p = PlantParameters(m=200.0, C_tm=2e-9)
    F_ext, x_eq = 1000.0, 1e-3
    P_eq, u_eq = static_equilibrium(p, F_ext, x_eq)
    # Slow eigenvalue from the linearisation about the equilibrium (see the cubic below).
    K_c = p.K_q * abs(u_eq) / (2.0 * math.sqrt(p.P_s - math.copysign(1.0, u_eq) * P_eq))
    slow = min(np.roots(_characteristic_polynomial(p, K_c)), key=abs).real
    integ = PlantIntegrator(p)
    state = PlantState()
    errors = {}
    for i in range(1, 601):
        state = integ.advance(state, u_eq, F_ext, 1e-2)
        if i in (300, 600):
            errors[i] = state.x - x_eq
    assert abs(errors[600]) <= 1e-5 * x_eq       # measured 5.6e-6
    assert abs(state.P_L - P_eq) <= 1e-6 * abs(P_eq)
    # Decay between 3 s and 6 s follows exp(slow*3 s); slow ~ -2.02 1/s. The faster modes
    # (~ -178 1/s and beyond) are gone by 3 s, so the ratio agrees to ~1e-6.
    assert errors[600] / errors[300] == pytest.approx(math.exp(3.0 * slow), rel=1e-4)


# --- linearisation ----------------------------------------------------------------

def _characteristic_polynomial(p, K_c=0.0):
    """det(sI - A) of the linearised 3-state plant (tau_v = 0), derived by hand:

    A = [[0, 1, 0], [-k/m, -b/m, Omega/m], [0, -4 beta Omega/V_t, -c]],
    c = 4 beta (C_tm + K_c)/V_t, K_c = -dQ_L/dP_L (flow-pressure coefficient):
    s^3 + (b/m + c) s^2 + (b c/m + (k + 4 beta Omega^2/V_t)/m) s + k c/m.
    """
    c = 4.0 * p.beta_e * (p.C_tm + K_c) / p.V_t
    return [1.0, p.b / p.m + c, p.b * c / p.m + (p.k + p.hydraulic_stiffness) / p.m, p.k * c / p.m]


def _fd_jacobian(p, y, u):
    steps = (1e-6, 1e-5, 1.0)  # m, m/s, Pa
    J = np.zeros((3, 3))
    for j, d in enumerate(steps):
        yp, ym = list(y), list(y)
        yp[j] += d
        ym[j] -= d
        fp = derivatives(p, PlantState(*yp), u, 0.0)
        fm = derivatives(p, PlantState(*ym), u, 0.0)
        J[:, j] = (np.array(fp[:3]) - np.array(fm[:3])) / (2 * d)
    return J


@pytest.mark.parametrize("m", MASSES)
@pytest.mark.parametrize("u,P_L", [(0.0, 0.0), (0.02, 2e6), (-0.05, 4e6)], ids=["rest", "Kc+", "Kc-"])
def test_linearisation_matches_characteristic_polynomial(m, u, P_L):
    p = PlantParameters(m=m)
    y = (1e-3, 0.0, P_L, p.K_v * u)
    J = _fd_jacobian(p, y, u)
    K_c = 0.0 if u == 0.0 else p.K_q * abs(u) / (2.0 * math.sqrt(p.P_s - math.copysign(1.0, u) * P_L))
    got = np.sort_complex(np.linalg.eigvals(J))
    want = np.sort_complex(np.roots(_characteristic_polynomial(p, K_c)))
    # Eigenvalue solvers are backward stable: absolute error ~ eps*||A||; the FD Jacobian
    # is exact for the linear terms and O((1 Pa/drop)^2) ~ 1e-14 for the root. Hence
    # 1e-9 relative to the spectral radius (the slow real root is ~3e-5 1/s at rest).
    radius = np.max(np.abs(want))
    assert np.max(np.abs(got - want)) <= 1e-9 * radius, (got, want)
    osc = want[np.argmax(np.abs(want.imag))]
    assert osc.imag > 0 or np.conj(osc) in want
    if u == 0.0:
        # omega_h = sqrt(4 beta Omega^2/(V_t m) + k/m) is |lambda| of the pair when c = 0.
        # Here c = 4 beta C_tm/V_t = 0.024 1/s; by Vieta |lambda|^2 = omega_h^2 + b c/m
        # - (b/m)|r| with the slow root |r| ~ 3.4e-5 1/s, a relative shift of |lambda|
        # of b c/(2 m omega_h^2) <= 5e-6 over 20-250 kg: tolerance 1e-5.
        omega_h = math.sqrt(4 * p.beta_e * p.Omega**2 / (p.V_t * m) + p.k / m)
        assert abs(osc) == pytest.approx(omega_h, rel=1e-5)
        # Damping ratio of the pair ~ b/(2 m omega_h); c shifts -2 Re(lambda) by c/(b/m) <= 3e-4.
        assert -osc.real / abs(osc) == pytest.approx(p.b / (2 * m * omega_h), rel=1e-3)


def test_hydraulic_frequencies_quoted_in_the_notes():
    # "about 500 rad/s at 200 kg and 1600 rad/s at 20 kg" (model notes; used for step sizes)
    w = lambda m: math.sqrt((PlantParameters().hydraulic_stiffness + 70e3) / m)  # noqa: E731
    assert 490 < w(200.0) < 500 and 1565 < w(20.0) < 1575


# --- finiteness and the orifice law beyond its printed domain -----------------------

@pytest.mark.parametrize("u,P_L", [
    (0.01, 1.5e7), (-0.01, -1.5e7),     # reverse flow: |P_L| beyond P_s on the active edge
    (0.01, 1e7), (-0.01, -1e7),         # zero pressure drop
    (0.0, 5e6), (0.0, -2e7),            # closed valve
    (1e6, 0.0), (-1e6, 9.99e6),         # absurd currents (a real valve saturates near 10 mA)
])
def test_derivatives_finite_everywhere(u, P_L):
    p = PlantParameters()
    d = derivatives(p, PlantState(1e-3, 0.01, P_L, 0.0), u, 0.0)
    assert all(math.isfinite(c) for c in d)


def test_reverse_flow_sign_and_magnitude():
    p = PlantParameters()
    x_v = 3e-4
    # P_L = 1.5 P_s with the supply edge open: oil flows from the chamber back to supply.
    q = valve_flow(p, x_v, 1.5 * p.P_s)
    assert q == pytest.approx(-p.Cd_w_sqrt_rho * x_v * math.sqrt(0.5 * p.P_s), rel=1e-14)
    q = valve_flow(p, -x_v, -1.5 * p.P_s)
    assert q == pytest.approx(+p.Cd_w_sqrt_rho * x_v * math.sqrt(0.5 * p.P_s), rel=1e-14)
    # Inside the normal domain it is exactly eq. 3.
    assert valve_flow(p, x_v, 2e6) == pytest.approx(p.Cd_w_sqrt_rho * x_v * math.sqrt(8e6), rel=1e-15)
    assert valve_flow(p, 0.0, 2e7) == 0.0


def test_signed_root_continuous_at_laminar_boundary():
    ld = LAMINAR_FRACTION * 10e6
    r = math.sqrt(ld)
    for eps in (1e-3, 1e-9, 1e-14):
        for sign in (1.0, -1.0):
            inside = signed_root(sign * ld * (1 - eps), ld)
            outside = signed_root(sign * ld * (1 + eps), ld)
            # Both slopes are <= 1/sqrt(ld), so the jump across the boundary is <= 2*eps*sqrt(ld)
            # (plus rounding of sqrt).
            assert abs(outside - inside) <= 2 * eps * r + 4e-16 * r
            assert math.copysign(1.0, inside) == sign
    assert signed_root(ld, ld) == r and signed_root(-ld, ld) == -r
    assert signed_root(0.0, ld) == 0.0
    assert signed_root(4 * ld, ld) == 2 * r
    assert signed_root(-0.5 * ld, ld) == -0.5 * r
    xs = np.linspace(-3 * ld, 3 * ld, 2001)
    ys = [signed_root(float(x), ld) for x in xs]
    assert np.all(np.diff(ys) > 0)  # strictly increasing: no fold in the orifice law


def test_integrator_stays_finite_through_reverse_flow():
    p = PlantParameters(m=20.0)
    integ = PlantIntegrator(p)
    state = PlantState(0.0, 0.0, 1.2 * p.P_s, 0.0)
    for _ in range(10):
        state = integ.advance(state, 0.02, 0.0, 1e-4)
        assert all(math.isfinite(c) for c in state)
    # The reversed flow and the load both pull P_L back below P_s.
    assert state.P_L < p.P_s


@pytest.mark.parametrize("u,F_ext,h", [
    (math.nan, 0.0, 1e-4), (math.inf, 0.0, 1e-4), (0.0, -math.inf, 1e-4), (0.0, math.nan, 1e-4),
    (0.0, 0.0, 0.0), (0.0, 0.0, -1e-4), (0.0, 0.0, math.nan), (0.0, 0.0, math.inf),
])
def test_advance_rejects_bad_inputs(u, F_ext, h):
    with pytest.raises(ValueError, match="must be finite"):
        PlantIntegrator(PlantParameters()).advance(PlantState(), u, F_ext, h)


@pytest.mark.parametrize("rtol", (0.0, -1e-9, 1.0, math.nan))
def test_integrator_rejects_bad_rtol(rtol):
    with pytest.raises(ValueError, match="rtol"):
        PlantIntegrator(PlantParameters(), rtol=rtol)


@pytest.mark.parametrize("u", (1e200, 1e300))
def test_overflowing_input_raises_instead_of_returning_nan(u):
    # The derivative overflows to inf; before the fix the error ratio became inf/inf = nan,
    # compared False with the tolerance, and a NaN state was accepted.
    with pytest.raises(IntegrationError, match="underflow"):
        PlantIntegrator(PlantParameters()).advance(PlantState(), u, 0.0, 1e-4)
