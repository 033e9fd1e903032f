"""A conventional PID position controller, the baseline the paper's related work uses.

    e = x_ref - x
    u = K_p*e + K_i*integral(e dt) + K_d*(v_ref - v)     (A)

The derivative acts on the measured velocity error, so no derivative filter is needed.
The controller is sampled: the integral advances by e*h over each communication step
(forward Euler, e held), and with a current limit u_max > 0 it stops integrating while
the output is saturated in the direction of e (clamping anti-windup).

Tuning at the nominal mass m_n = 135 kg: with the valve's flow gain the plant from u to
v is close to an integrator, v/u ~ K_q*sqrt(P_s)/Omega = 0.585 (m/s)/A, in series with
the lightly damped hydraulic mode (about 600 rad/s, damping ratio about 0.12 at 135 kg).
K_p = 30 A/m puts the crossover near 0.585*30 = 17.5 rad/s: measured on the sampled
loop (1e-4 s steps, 1 mm step), x settles within 1 % in 0.26 s with no overshoot at
20, 135 and 250 kg, and the gain margin at the resonance stays above 4 over 20-250 kg.
K_i = 0 by default: the valve integrates flow into position, so the loop is already of
type 1 and a proportional law has no steady-state error, even under a constant external
force (a steady position needs only the leakage flow C_tm*P_L, i.e. u ~ 0). An integral
term (K_i = 5 A/(m*s) measured: 0.9 % overshoot and a slow tail) only slows the
response; it is there for users whose plant has a flow offset. K_d = 0: the hydraulic
mode is damped by b, and velocity feedback would move the crossover.

Standard library only: this module is bundled into every FMU.
"""

from __future__ import annotations

from .parameters import PidParameters


class PidController:
    """Sampled PID with state ``integral`` (m*s)."""

    def __init__(self, c: PidParameters) -> None:
        self.c = c
        self.integral = 0.0

    def _unclamped(self, x: float, x_ref: float, v: float, v_ref: float) -> float:
        c = self.c
        return c.K_p * (x_ref - x) + c.K_i * self.integral + c.K_d * (v_ref - v)

    @staticmethod
    def tracking_errors(x: float, x_ref: float, v: float = 0.0, v_ref: float = 0.0) -> tuple[float, float]:
        """(x - x_ref, v - v_ref): the error states x1, x2 of eq. 6, in m and m/s, so that a
        PID run records the same e and e_dot as an SMC run (note: the PID acts on -x1)."""
        return x - x_ref, v - v_ref

    def output(self, x: float, x_ref: float, v: float = 0.0, v_ref: float = 0.0) -> float:
        """Valve current u (A) for position x (m), reference x_ref (m), velocities (m/s)."""
        u = self._unclamped(x, x_ref, v, v_ref)
        u_max = self.c.u_max
        if u_max > 0.0:
            u = max(-u_max, min(u_max, u))
        return u

    def advance(self, x: float, x_ref: float, h: float, v: float = 0.0, v_ref: float = 0.0) -> None:
        """Integrate the error held over a communication step of h seconds."""
        e = x_ref - x
        u_max = self.c.u_max
        if u_max > 0.0:
            u = self._unclamped(x, x_ref, v, v_ref)
            if (u >= u_max and e > 0.0) or (u <= -u_max and e < 0.0):
                return
        self.integral += e * h
