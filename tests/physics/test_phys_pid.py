"""The sampled PID baseline: analytic checks of output/advance and the anti-windup clamp."""

from __future__ import annotations

import numpy as np
import pytest

from ehss_fmi.physics.parameters import PidParameters, PlantParameters
from ehss_fmi.physics.pid import PidController
from ehss_fmi.physics.plant import PlantIntegrator, PlantState
from ehss_fmi.physics.reference import Step


def test_output_is_pure_and_matches_the_law():
    pid = PidController(PidParameters(K_p=30.0, K_i=5.0, K_d=0.2))
    pid.integral = 2e-4
    u = pid.output(0.4e-3, 1e-3, v=3e-3, v_ref=1e-3)
    # u = K_p e + K_i int(e) + K_d (v_ref - v) = 30*6e-4 + 5*2e-4 + 0.2*(-2e-3)
    assert u == pytest.approx(0.018 + 0.001 - 0.0004, rel=1e-14)
    assert pid.integral == 2e-4  # output() changes no state
    assert pid.output(0.4e-3, 1e-3, v=3e-3, v_ref=1e-3) == u


def test_advance_integrates_a_known_error_sequence():
    pid = PidController(PidParameters(K_p=0.0, K_i=7.0))
    rng = np.random.default_rng(6)
    errors = rng.uniform(-1e-3, 1e-3, 500)
    steps = rng.uniform(1e-5, 1e-3, 500)
    for e, h in zip(errors, steps):
        pid.advance(0.0, float(e), float(h))  # x = 0, x_ref = e: error e held over h
    want = float(np.sum(errors * steps))  # forward Euler with e held: sum e_k h_k
    # 500 additions of terms ~1e-6: rounding ~500 eps * sum|e h| ~ 1e-14 * 2.5e-4
    assert pid.integral == pytest.approx(want, rel=0, abs=1e-16)
    assert pid.output(0.0, 0.0) == pytest.approx(7.0 * want, rel=1e-15)


def test_anti_windup_clamp():
    c = PidParameters(K_p=30.0, K_i=50.0, u_max=0.01)
    pid = PidController(c)
    # e = 1 mm: K_p e = 0.03 A > u_max: saturated in the direction of e -> no integration.
    for _ in range(100):
        assert pid.output(0.0, 1e-3) == 0.01
        pid.advance(0.0, 1e-3, 1e-3)
    assert pid.integral == 0.0
    assert pid.output(0.0, -1e-3) == -0.01  # symmetric clamp
    # Unsaturated (K_p e = 3 mA): integrates normally.
    pid.advance(0.0, 1e-4, 1e-3)
    assert pid.integral == pytest.approx(1e-7, rel=1e-15)
    # Saturated but the error points back into range: integration continues (unwinding).
    pid.integral = 1e-3  # K_i*integral = 0.05 A: saturated high
    pid.advance(0.0, -1e-5, 1e-3)  # u = -3e-4 + 0.05 > u_max, but e < 0
    assert pid.integral == pytest.approx(1e-3 - 1e-8, rel=1e-15)
    # Without a limit there is no clamp.
    free = PidController(PidParameters(K_p=30.0, K_i=50.0))
    free.advance(0.0, 1e-3, 1e-3)
    assert free.integral == pytest.approx(1e-6, rel=1e-15)
    assert free.output(0.0, 1e-3) == pytest.approx(0.03 + 5e-5, rel=1e-14)


@pytest.mark.parametrize("m", (20.0, 250.0))
def test_default_tuning_settles_without_overshoot(m):
    # pid.py: with K_p = 30 A/m the loop is close to a first-order one with crossover
    # K_q sqrt(P_s)/Omega * K_p = 17.5 rad/s, so 1 % settling needs ln(100)/17.5 = 0.26 s.
    p = PlantParameters(m=m)
    pid = PidController(PidParameters())
    integ = PlantIntegrator(p)
    ref = Step(1e-3)
    state = PlantState()
    h = 1e-4
    xs = []
    for i in range(4000):
        r = ref.sample(i * h).x
        u = pid.output(state.x, r, v=state.v)
        pid.advance(state.x, r, h, v=state.v)
        state = integ.advance(state, u, 0.0, h)
        xs.append(state.x)
    xs = np.array(xs)
    outside = np.nonzero(np.abs(xs - 1e-3) > 1e-5)[0]
    settle = (outside[-1] + 2) * h
    # Measured 0.26 s; first-order estimate 0.263 s. 5 % margin for the hydraulic mode.
    assert settle == pytest.approx(np.log(100) / (p.K_q * np.sqrt(p.P_s) / p.Omega * 30.0), rel=0.05)
    assert np.max(xs) <= 1e-3 * (1 + 1e-3)  # no overshoot (0.1 % slack for the mode)
