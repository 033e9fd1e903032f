"""Sliding-mode position controller: eqs. 6-16 of the paper, as corrected in docs/model.md.

Error states (eq. 6): x1 = x - x_d, x2 = dx/dt - dx_d/dt, x3 = P_L, and the new control
u_o = u*sqrt(P_s - sgn(u)*x3) (A*sqrt(Pa)).

    s_o = x2 + lambda_o*x1
    s   = dx2/dt + (lambda + lambda_o)*x2 + lambda*lambda_o*x1                 (eq. 8)
    ds/dt = F + G*u_o                                                          (eq. 10)
    u_o = -Gamma_n - mu*sgn(s)   (sgn replaced by a smoothing, see Smoothing)  (eq. 15)
    mu  = mu_o + bound on |Delta Gamma|                                        (eq. 16)
    u   = u_o / sqrt(P_s - sgn(u_o)*x3)                                        (eq. 7)

With L = lambda + lambda_o, K_q = Cd_w_sqrt_rho*K_v and K_h = 4*beta_e*Omega^2/V_t:

    G = 4*beta_e*Omega*K_q/(m*V_t)
    F = (1/m)*B(m),  Gamma = F/G = V_t/(4*beta_e*Omega*K_q) * B(m),
    B(m) = (b*k/m - L*k)*x + (-K_h + b^2/m - k - L*b)*v
         + (-4*beta_e*C_tm*Omega/V_t - b*Omega/m + L*Omega)*x3
         - L*m*a_d - m*j_d + lambda*lambda_o*m*(v - v_d)

where v_d, a_d, j_d are the first three derivatives of x_d. Departures from the printed
paper (each checked by finite differences in tests/physics/test_smc.py):

1. G and Gamma_n carry K_q; the paper prints G = 4*Omega*beta_e/(m*V_t), which is
   inconsistent with its own eqs. 6 and 7.
2. The last term of F is lambda*lambda_o*m*(v - v_d); the paper prints lambda_o*m*(...).
3. One "m*a_d" (and one "a_d" in eq. 14) is the third derivative m*j_d.
4. Eq. 14's bound therefore reads, with Delta m = max|m - m_n| and m_min:
   V_t*Delta_m/(4*beta_e*Omega*K_q*m_n*m_min)*|b*k*x + b^2*v - b*Omega*x3|
   + V_t*Delta_m/(4*beta_e*Omega*K_q)*|lambda*lambda_o*(v - v_d) - L*a_d - j_d|.
5. The controller does not know m: dx2/dt in s is evaluated with the nominal mass m_n
   from the measured x, v and P_L (no external force is known to it).
6. Eq. 7 divides by sqrt(P_s - sgn(u_o)*x3); the drop is floored at
   LAMINAR_FRACTION*P_s so that u stays finite when |P_L| approaches P_s.

Standard library only: this module is bundled into every FMU.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .parameters import PlantParameters, SmcParameters, Smoothing
from .plant import LAMINAR_FRACTION
from .reference import ReferenceSample


class SmcOutputs(NamedTuple):
    """One evaluation of the control law.

    u: valve current, A. s: switching function, m/s^2. u_o: new control, A*sqrt(Pa).
    e: x1 = x - x_d, m. e_dot: x2 = v - v_d, m/s. mu: switching gain, A*sqrt(Pa).
    gamma_n: nominal equivalent control Gamma_n, A*sqrt(Pa).
    """

    u: float
    s: float
    u_o: float
    e: float
    e_dot: float
    mu: float
    gamma_n: float


def _bracket(p: PlantParameters, m: float, L: float, lam_lam0: float, x: float, v: float,
             P_L: float, ref: ReferenceSample) -> float:
    """B(m) of the module docstring (N/s: a force rate)."""
    K_h = p.hydraulic_stiffness
    return (
        (p.b * p.k / m - L * p.k) * x
        + (-K_h + p.b**2 / m - p.k - L * p.b) * v
        + (-4.0 * p.beta_e * p.C_tm * p.Omega / p.V_t - p.b * p.Omega / m + L * p.Omega) * P_L
        - L * m * ref.a
        - m * ref.j
        + lam_lam0 * m * (v - ref.v)
    )


def input_gain(p: PlantParameters, m: float) -> float:
    """G of eq. 10 for mass m, (m/s^3)/(A*sqrt(Pa)), with the K_q the paper omits."""
    return 4.0 * p.beta_e * p.Omega * p.K_q / (m * p.V_t)


def drift(p: PlantParameters, m: float, lambda_: float, lambda_0: float, x: float, v: float,
          P_L: float, ref: ReferenceSample) -> float:
    """F of eq. 10 for mass m (corrected), m/s^3: ds/dt = F + G*u_o."""
    return _bracket(p, m, lambda_ + lambda_0, lambda_ * lambda_0, x, v, P_L, ref) / m


def switching_function(p: PlantParameters, m: float, lambda_: float, lambda_0: float,
                       x: float, v: float, P_L: float, ref: ReferenceSample) -> float:
    """s of eq. 8, m/s^2, with dx2/dt evaluated from eq. 1 at mass m (no external force)."""
    x1 = x - ref.x
    x2 = v - ref.v
    x2_dot = (p.Omega * P_L - p.b * v - p.k * x) / m - ref.a
    return x2_dot + (lambda_ + lambda_0) * x2 + lambda_ * lambda_0 * x1


def switching_term(smoothing: Smoothing, gain: float, mu: float, s: float) -> float:
    """The term that replaces mu*sgn(s) in eq. 15, A*sqrt(Pa)."""
    if smoothing == Smoothing.PRINTED_ATAN:
        return mu / (2.0 * math.pi) * math.atan(gain * s)
    if smoothing == Smoothing.ATAN_2_OVER_PI:
        return 2.0 * mu / math.pi * math.atan(gain * s)
    if smoothing == Smoothing.SIGN:
        return mu if s > 0.0 else (-mu if s < 0.0 else 0.0)
    if smoothing == Smoothing.SATURATION:
        return mu * max(-1.0, min(1.0, gain * s))
    if smoothing == Smoothing.TANH:
        return mu * math.tanh(gain * s)
    raise ValueError(f"smoothing = {smoothing!r}: not a Smoothing value")


def current_from_new_control(p: PlantParameters, u_o: float, P_L: float) -> float:
    """Eq. 7: u = u_o / sqrt(P_s - sgn(u_o)*P_L), A (drop floored, see note 6)."""
    if u_o == 0.0:
        return 0.0
    drop = p.P_s - P_L if u_o > 0.0 else p.P_s + P_L
    return u_o / math.sqrt(max(drop, LAMINAR_FRACTION * p.P_s))


def control(c: SmcParameters, x: float, v: float, P_L: float, ref: ReferenceSample,
            acceleration: float | None = None) -> SmcOutputs:
    """Evaluate the sliding-mode control law for measured x (m), v (m/s), P_L (Pa).

    Eqs. 8, 13, 15, 16 and 7 (corrected, see the module docstring). ``c.nominal`` holds
    the controller's plant parameters; the mass it uses is ``c.m_n``. With a measured
    ``acceleration`` (m/s^2) the switching function uses it for dx2/dt instead of eq. 1
    at the nominal mass (note 5), so that s, and the sliding dynamics of eq. 17, no
    longer depend on the load mass.
    """
    p = c.nominal
    lam, lam0 = c.lambda_, c.lambda_0
    L = lam + lam0
    lam_lam0 = lam * lam0
    m_n = c.m_n
    if acceleration is None:
        s = switching_function(p, m_n, lam, lam0, x, v, P_L, ref)
    else:
        s = (acceleration - ref.a) + L * (v - ref.v) + lam_lam0 * (x - ref.x)
    prefactor = p.V_t / (4.0 * p.beta_e * p.Omega * p.K_q)
    gamma_n = prefactor * _bracket(p, m_n, L, lam_lam0, x, v, P_L, ref)
    mass_term = abs(p.b * p.k * x + p.b**2 * v - p.b * p.Omega * P_L) / (m_n * c.m_min)
    reference_term = abs(lam_lam0 * (v - ref.v) - L * ref.a - ref.j)
    mu = c.mu_0 + prefactor * c.delta_m * (mass_term + reference_term)
    u_o = -gamma_n - switching_term(c.smoothing, c.smoothing_gain, mu, s)
    u = current_from_new_control(p, u_o, P_L)
    if c.u_max > 0.0:
        u = max(-c.u_max, min(c.u_max, u))
    return SmcOutputs(u=u, s=s, u_o=u_o, e=x - ref.x, e_dot=v - ref.v, mu=mu, gamma_n=gamma_n)
