"""The valve-controlled cylinder: eqs. 1-5 of the paper, and an error-controlled integrator.

State: x (m), v = dx/dt (m/s), P_L (Pa), x_v (m). Inputs: the valve current u (A) and
an external force F_ext (N) acting on the load (not in the paper; a disturbance input).

    m*dv/dt            = Omega*P_L - b*v - k*x + F_ext                      (eq. 1)
    (V_t/(4*beta_e))*dP_L/dt = -Omega*v - C_tm*P_L + Q_L                    (eq. 2)
    Q_L                = Cd_w_sqrt_rho * x_v * root(P_s - sgn(x_v)*P_L)     (eq. 3)
    tau_v*dx_v/dt      = -x_v + K_v*u                                       (eq. 4)
    x_v                = K_v*u                 when tau_v = 0               (eq. 5)

Departure from the printed paper: eq. 3's square root is undefined when
P_s - sgn(x_v)*P_L < 0. Physically the flow through the metering edge then reverses,
so ``root`` is the signed root sgn(D)*sqrt(|D|), with a linear (laminar) segment for
|D| < LAMINAR_FRACTION*P_s so that its slope stays finite at D = 0. For
|D| >= LAMINAR_FRACTION*P_s (every operating point of the paper) it is exactly eq. 3.

Standard library only: this module is bundled into every FMU.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .parameters import PlantParameters

LAMINAR_FRACTION = 1e-4
"""Pressure drops below LAMINAR_FRACTION*P_s use a linear (laminar) orifice law."""


class PlantState(NamedTuple):
    """State of the plant: position x (m), velocity v (m/s), load pressure P_L (Pa),
    spool displacement x_v (m)."""

    x: float = 0.0
    v: float = 0.0
    P_L: float = 0.0
    x_v: float = 0.0


class PlantOutputs(NamedTuple):
    """Measured quantities: x (m), v (m/s), a (m/s^2), P_L (Pa), F_L = Omega*P_L (N),
    Q_L (m^3/s), x_v (m)."""

    x: float
    v: float
    a: float
    P_L: float
    F_L: float
    Q_L: float
    x_v: float


def signed_root(pressure_drop: float, laminar_drop: float) -> float:
    """sgn(D)*sqrt(|D|) for |D| >= laminar_drop, D/sqrt(laminar_drop) inside (Pa^0.5).

    Continuous, odd, finite slope at 0; equals sqrt(D) for D >= laminar_drop.
    """
    magnitude = abs(pressure_drop)
    if magnitude >= laminar_drop:
        root = math.sqrt(magnitude)
        return root if pressure_drop >= 0.0 else -root
    return pressure_drop / math.sqrt(laminar_drop)


def valve_pressure_drop(p: PlantParameters, x_v: float, P_L: float) -> float:
    """P_s - sgn(x_v)*P_L, Pa: the pressure drop across the metering edge in use."""
    if x_v > 0.0:
        return p.P_s - P_L
    if x_v < 0.0:
        return p.P_s + P_L
    return p.P_s


def valve_flow(p: PlantParameters, x_v: float, P_L: float) -> float:
    """Load flow Q_L of eq. 3, m^3/s, finite for every P_L (reverse flow when the drop < 0)."""
    drop = valve_pressure_drop(p, x_v, P_L)
    return p.Cd_w_sqrt_rho * x_v * signed_root(drop, LAMINAR_FRACTION * p.P_s)


def spool_position(p: PlantParameters, state: PlantState, u: float) -> float:
    """Spool displacement in effect, m: the state x_v (eq. 4), or K_v*u when tau_v = 0 (eq. 5)."""
    return state.x_v if p.tau_v > 0.0 else p.K_v * u


def derivatives(p: PlantParameters, state: PlantState, u: float, F_ext: float) -> PlantState:
    """Time derivatives of the state for valve current u (A) and external force F_ext (N).

    Eqs. 1-5. The returned tuple holds (dx/dt, dv/dt, dP_L/dt, dx_v/dt); dx_v/dt is 0
    when tau_v = 0 (x_v then follows K_v*u algebraically).
    """
    x, v, P_L, x_v = state
    x_v_eff = x_v if p.tau_v > 0.0 else p.K_v * u
    Q_L = valve_flow(p, x_v_eff, P_L)
    dv = (p.Omega * P_L - p.b * v - p.k * x + F_ext) / p.m
    dP_L = 4.0 * p.beta_e / p.V_t * (-p.Omega * v - p.C_tm * P_L + Q_L)
    dx_v = (-x_v + p.K_v * u) / p.tau_v if p.tau_v > 0.0 else 0.0
    return PlantState(v, dv, dP_L, dx_v)


def outputs(p: PlantParameters, state: PlantState, u: float, F_ext: float) -> PlantOutputs:
    """The measured outputs at ``state`` (a depends on F_ext; Q_L and, for tau_v = 0, x_v on u)."""
    x_v = spool_position(p, state, u)
    a = (p.Omega * state.P_L - p.b * state.v - p.k * state.x + F_ext) / p.m
    return PlantOutputs(
        x=state.x,
        v=state.v,
        a=a,
        P_L=state.P_L,
        F_L=p.Omega * state.P_L,
        Q_L=valve_flow(p, x_v, state.P_L),
        x_v=x_v,
    )


def static_equilibrium(p: PlantParameters, F_ext: float, x: float) -> tuple[float, float]:
    """Load pressure (Pa) and current (A) that hold the load still at position x.

    From eq. 1 with v = a = 0: P_L = (k*x - F_ext)/Omega; from eq. 2 with dP_L/dt = 0:
    Q_L = C_tm*P_L, inverted through eq. 3.
    """
    P_L = (p.k * x - F_ext) / p.Omega
    flow = p.C_tm * P_L
    if flow == 0.0:
        return P_L, 0.0
    # Q_L = Cd_w_sqrt_rho*K_v*u*root(P_s - sgn(u)*P_L): the sign of u is the sign of the flow.
    drop = p.P_s - P_L if flow > 0.0 else p.P_s + P_L
    u = flow / (p.Cd_w_sqrt_rho * p.K_v * signed_root(drop, LAMINAR_FRACTION * p.P_s))
    return P_L, u


# Dormand-Prince 5(4) coefficients (Dormand & Prince 1980), first same as last.
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
# Error weights: 5th-order minus embedded 4th-order solution.
_E = (
    71 / 57600,
    0.0,
    -71 / 16695,
    71 / 1920,
    -17253 / 339200,
    22 / 525,
    -1 / 40,
)


class IntegrationError(ArithmeticError):
    """The plant integrator could not meet its tolerance (step size underflow)."""


class PlantIntegrator:
    """Adaptive Dormand-Prince 5(4) integration of eqs. 1-5 with u and F_ext held.

    The error of each substep is kept below ``rtol`` in a mixed norm: component i is
    scaled by rtol*(|y_i| + nominal_i), with nominal magnitudes from the parameters
    (x: 1 mm, v: 1 mm/s, P_L: 1e-3*P_s, x_v: 1e-3*K_v), so that states that pass through
    zero are still controlled. ``step_hint`` (s) carries the last accepted substep to
    the next call; an FMU saves it with its state so that a restored state replays
    bit-identically.
    """

    SAFETY = 0.9
    MIN_FACTOR = 0.2
    MAX_FACTOR = 5.0

    def __init__(self, p: PlantParameters, rtol: float = 1e-10) -> None:
        if not (0.0 < rtol < 1.0):
            raise ValueError(f"rtol = {rtol!r}: must be in (0, 1)")
        self.p = p
        self.rtol = rtol
        self.nominal = (1e-3, 1e-3, 1e-3 * p.P_s, 1e-3 * p.K_v)
        self.step_hint = 0.0
        self.steps_accepted = 0
        self.steps_rejected = 0

    def _error_ratio(self, y: tuple, y_new: tuple, err: list) -> float:
        rtol = self.rtol
        worst = 0.0
        for yi, yn, ei, ni in zip(y, y_new, err, self.nominal):
            if not (math.isfinite(yn) and math.isfinite(ei)):
                # An overflowed stage: reject the step (an inf/inf or nan ratio would
                # otherwise compare False below and the non-finite state be accepted).
                return math.inf
            scale = rtol * (max(abs(yi), abs(yn)) + ni)
            ratio = abs(ei) / scale
            if ratio > worst:
                worst = ratio
        return worst

    def advance(self, state: PlantState, u: float, F_ext: float, h: float) -> PlantState:
        """Integrate from the current time over ``h`` seconds with u (A), F_ext (N) held.

        Raises:
            ValueError: h <= 0 or an input is not finite.
            IntegrationError: the step size underflowed (the solution is not finite).
        """
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"communication step h = {h!r}: must be finite and > 0")
        if not (math.isfinite(u) and math.isfinite(F_ext)):
            raise ValueError(f"inputs u = {u!r}, F_ext = {F_ext!r}: must be finite")
        p = self.p
        y = tuple(state)
        if p.tau_v == 0.0:
            y = (y[0], y[1], y[2], p.K_v * u)
        f = lambda yy: derivatives(p, PlantState(*yy), u, F_ext)  # noqa: E731
        t = 0.0
        dt = self.step_hint if self.step_hint > 0.0 else self._initial_step(h)
        k1 = f(y)
        n = len(y)
        while t < h:
            step = h - t
            truncated = dt >= step
            if not truncated:
                step = dt
            ks = [k1]
            for stage in range(1, 7):
                a = _A[stage]
                yi = tuple(
                    y[i] + step * sum(a[j] * ks[j][i] for j in range(stage)) for i in range(n)
                )
                ks.append(f(yi))
            y_new = yi
            err = [step * sum(_E[j] * ks[j][i] for j in range(7)) for i in range(n)]
            ratio = self._error_ratio(y, y_new, err)
            if ratio <= 1.0:
                t = h if truncated else t + step
                y = y_new
                k1 = ks[6]
                self.steps_accepted += 1
                if not truncated:
                    growth = self.MAX_FACTOR if ratio == 0.0 else self.SAFETY * ratio**-0.2
                    dt = step * min(self.MAX_FACTOR, growth)
            else:
                shrink = self.SAFETY * ratio**-0.2 if math.isfinite(ratio) else 0.0
                dt = step * max(self.MIN_FACTOR, shrink)
                self.steps_rejected += 1
                if dt < 1e-14 * h:
                    raise IntegrationError(
                        f"plant integrator step underflow (dt = {dt:.3g} s) with u = {u!r} A, "
                        f"F_ext = {F_ext!r} N from state {tuple(state)!r}"
                    )
        self.step_hint = dt
        return PlantState(*y)

    def _initial_step(self, h: float) -> float:
        """First substep guess from the fastest time scale of the linearised plant, s."""
        p = self.p
        rate = (
            math.sqrt(p.hydraulic_stiffness / p.m)
            + p.b / p.m
            + 4.0 * p.beta_e * p.C_tm / p.V_t
            + (1.0 / p.tau_v if p.tau_v > 0.0 else 0.0)
        )
        return min(h, 0.01 / rate)
