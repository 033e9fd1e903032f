"""Reference signals: analytic derivatives against finite differences, continuity, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehss_fmi.physics.reference import (
    PiecewiseConstant,
    ReferenceSample,
    Sine,
    SmoothStep,
    Step,
    smooth_unit_step,
)

EPS = np.finfo(float).eps
# Sums of the absolute coefficients of h^(k), h = 35 t^4 - 84 t^5 + 70 t^6 - 20 t^7
# (derived by hand): bounds of |h^(k)| on [0, 1] and of the terms summed when h^(k) is
# evaluated (rounding). h' = 140 t^3 - 420 t^4 + 420 t^5 - 140 t^6, h'' = 420 t^2 - 1680 t^3
# + 2100 t^4 - 840 t^5, h''' = 840 t - 5040 t^2 + 8400 t^3 - 4200 t^4,
# h'''' = 840 - 10080 t + 25200 t^2 - 16800 t^3, h''''' = -10080 + 50400 t - 50400 t^2.
S = (209, 1120, 5040, 18480, 52920, 110880)


def _central(f, t, dt):
    return (f(t + dt) - f(t - dt)) / (2 * dt)


def _check_derivatives(ref, times, dt, trunc, rounding):
    """v, a, j against central differences of x, v, a.

    |FD - f'| <= dt^2/6 * max|f'''| + 2 * (rounding error of f) / dt;
    trunc[k] bounds |x_d^(k+3)|, rounding(k, t) the rounding error of component k.
    """
    worst = 0.0
    for t in times:
        s = ref.sample(t)
        for k, name in enumerate(("x", "v", "a")):
            fd = _central(lambda tt: getattr(ref.sample(tt), name), t, dt)
            tol = dt**2 / 6 * trunc[k] + 2 * rounding(k, t) / dt
            assert abs(fd - s[k + 1]) <= tol, (t, name, fd, s[k + 1], tol)
            worst = max(worst, abs(fd - s[k + 1]) / tol)
    return worst


def _smooth_bounds(A, d):
    """Truncation and rounding bounds for smooth steps of total |amplitude| A, duration d."""
    trunc = [A * S[k + 3] / d ** (k + 3) for k in range(3)]

    def rounding(k, t):
        # a few roundings of each polynomial term, plus the rounding of tau = (t - t_i)/d
        # (~eps*|t|/d) propagated through the next derivative.
        return 4 * EPS * (A * S[k] / d**k + A * S[k + 1] / d ** (k + 1) * (abs(t) + d))

    return trunc, rounding


def test_smooth_unit_step_polynomial():
    assert smooth_unit_step(0.0) == (0.0, 0.0, 0.0, 0.0)
    assert smooth_unit_step(1.0) == (1.0, 0.0, 0.0, 0.0)
    assert smooth_unit_step(-3.0) == (0.0, 0.0, 0.0, 0.0)
    assert smooth_unit_step(4.0) == (1.0, 0.0, 0.0, 0.0)
    h, h1, h2, h3 = smooth_unit_step(0.5)
    assert h == pytest.approx(0.5, abs=1e-15)          # odd symmetry about (1/2, 1/2)
    assert h1 == pytest.approx(35 / 16, rel=1e-14)     # h'(1/2) = 140/64
    assert h2 == pytest.approx(0.0, abs=1e-12)
    for tau in (1e-9, 1 - 1e-9):  # h', h'', h''' vanish continuously at both ends
        assert all(abs(d) < 1e-6 for d in smooth_unit_step(tau)[1:])


def test_smooth_step_derivatives():
    A, t0, d = 1e-3, 0.2, 0.05
    ref = SmoothStep(A, t0, d)
    # dt = 1e-4 d balances truncation against the rounding of the polynomial.
    worst = _check_derivatives(ref, t0 + d * np.linspace(0.01, 0.99, 33), 1e-4 * d,
                               *_smooth_bounds(A, d))
    assert worst > 1e-6  # the bound is not absurdly loose


def test_piecewise_with_transitions_derivatives_and_superposition():
    ref = PiecewiseConstant((0.1, 0.13, 0.3), (1e-3, -5e-4, 2e-3), initial=2e-4, transition=0.05)
    d = 0.05
    A = 8e-4 + 1.5e-3 + 2.5e-3  # sum of |jumps| bounds every superposed derivative
    dt = 1e-4 * d
    # keep the stencil off the transition ends (x_d'''' jumps there)
    times = [t for t in np.linspace(0.0, 0.4, 161)
             if all(abs(t - e) > 2 * dt for b in (0.1, 0.13, 0.3) for e in (b, b + d))]
    _check_derivatives(ref, times, dt, *_smooth_bounds(A, d))
    # overlapping transitions superpose: x_d = initial + sum(jump_i h((t - t_i)/d))
    want = 2e-4 + 8e-4 * smooth_unit_step(0.8)[0] - 1.5e-3 * smooth_unit_step(0.2)[0]
    assert ref.sample(0.14).x == pytest.approx(want, rel=1e-13)
    assert tuple(ref.sample(0.5)) == pytest.approx((2e-3, 0.0, 0.0, 0.0), abs=1e-18)
    assert ref.sample(0.05) == ReferenceSample(2e-4, 0.0, 0.0, 0.0)


def test_sine_derivatives():
    A, f, offset = 1e-3, 5.0, 2e-4
    w = 2 * math.pi * f
    ref = Sine(A, f, phase=0.4, offset=offset)
    trunc = [A * w**3, A * w**4, A * w**5]

    def rounding(k, t):  # sin/cos to ~1 ulp, argument w t + phase rounded by eps*|arg|
        return 4 * EPS * (A * w**k * (1 + abs(w * t) + 0.4) + (offset if k == 0 else 0.0))

    _check_derivatives(ref, np.linspace(0.0, 0.3, 31), 1e-5, trunc, rounding)
    s = ref.sample(0.0)
    assert s.x == pytest.approx(offset + A * math.sin(0.4), rel=1e-15)
    assert s.j == pytest.approx(-A * w**3 * math.cos(0.4), rel=1e-15)
    still = Sine(A, 0.0, phase=0.5).sample(3.0)
    assert tuple(still) == (A * math.sin(0.5), 0.0, 0.0, 0.0)


@pytest.mark.parametrize("end", ("start", "finish"))
def test_smooth_step_continuous_at_transition_ends(end):
    A, t0, d = 1e-3, 0.2, 0.05
    ref = SmoothStep(A, t0, d)
    te = t0 if end == "start" else t0 + d
    for eps in (1e-6, 1e-9):
        before, after = ref.sample(te - eps), ref.sample(te + eps)
        # Component k moves by at most 2 eps max|x_d^(k+1)| across the end (mean value
        # theorem on each side; x_d^(k+1) is bounded), plus rounding of the polynomial.
        for k in range(4):
            bound = 2 * eps * A * S[k + 1] / d ** (k + 1) + 4 * EPS * A * S[k] / d**k
            assert abs(after[k] - before[k]) <= bound, (k, eps)
    # t0 + d - t0 rounds to d*(1 - 2e-16): at the end itself only approximately the final
    # value (h'(1 - delta) ~ 140 delta^3); exactly the final value just after.
    at_end = ref.sample(t0 + d)
    for k, final in enumerate((A, 0.0, 0.0, 0.0)):  # polynomial rounding near tau = 1
        assert abs(at_end[k] - final) <= 4 * EPS * A * S[k] / d**k
    assert ref.sample(t0 + 1.001 * d) == ReferenceSample(A, 0.0, 0.0, 0.0)
    assert ref.sample(t0) == ReferenceSample(0.0, 0.0, 0.0, 0.0)


def test_ideal_step_values():
    ref = Step(1e-3, time=0.5, initial=2e-4)
    assert ref.sample(0.0) == ReferenceSample(2e-4, 0.0, 0.0, 0.0)
    assert ref.sample(math.nextafter(0.5, 0.0)) == ReferenceSample(2e-4, 0.0, 0.0, 0.0)
    final = ReferenceSample(2e-4 + 1e-3, 0.0, 0.0, 0.0)
    assert ref.sample(0.5) == final  # the new value at the jump itself
    assert ref.sample(7.0) == final
    pw = PiecewiseConstant((0.1, 0.4, 0.7), (1e-3, 3e-3, -1e-3))
    assert [pw.sample(t).x for t in (0.0, 0.1, 0.39, 0.4, 0.69, 0.7, 9.0)] == [
        0.0, 1e-3, 1e-3, 3e-3, 3e-3, -1e-3, -1e-3]
    assert all(pw.sample(t)[1:] == (0.0, 0.0, 0.0) for t in (0.1, 0.4, 0.5))


@pytest.mark.parametrize("make,match", [
    (lambda: PiecewiseConstant((0.1, 0.2), (1.0,)), "2 breakpoint times but 1 values"),
    (lambda: PiecewiseConstant((0.2, 0.2), (1.0, 2.0)), r"times\[1\]"),
    (lambda: PiecewiseConstant((0.3, 0.2), (1.0, 2.0)), r"times\[1\]"),
    (lambda: PiecewiseConstant((math.nan,), (1.0,)), r"times\[0\]"),
    (lambda: PiecewiseConstant((0.1,), (math.inf,)), r"values\[0\]"),
    (lambda: PiecewiseConstant((0.1,), (1.0,), initial=math.nan), "initial"),
    (lambda: PiecewiseConstant((0.1,), (1.0,), initial=-math.inf), "initial"),
    (lambda: Step(1e-3, 0.0, initial=math.nan), "initial"),
    (lambda: PiecewiseConstant((0.1,), (1.0,), transition=-1.0), "transition"),
    (lambda: PiecewiseConstant((0.1,), (1.0,), transition=math.nan), "transition"),
    (lambda: SmoothStep(1e-3, 0.0, 0.0), "duration"),
    (lambda: SmoothStep(1e-3, 0.0, -1.0), "duration"),
    (lambda: SmoothStep(1e-3, 0.0, math.nan), "duration"),
    (lambda: SmoothStep(1e-3, 0.0, math.inf), "transition"),
    (lambda: Sine(1e-3, -1.0), "frequency"),
    (lambda: Sine(math.nan, 1.0), "amplitude"),
    (lambda: Sine(1e-3, math.inf), "frequency"),
    (lambda: Sine(1e-3, 1.0, phase=math.inf), "phase"),
    (lambda: Sine(1e-3, 1.0, offset=math.nan), "offset"),
])
def test_invalid_reference_rejected(make, match):
    with pytest.raises(ValueError, match=match):
        make()
