"""Parameters of the electro-hydraulic servo system and its controllers, in SI units.

Table 1 of the paper, with its unit slips corrected (see docs/model.md): ``b`` is a
viscous damping coefficient in N*s/m, ``k`` a spring stiffness in N/m, and
``Cd_w_sqrt_rho`` = C_d*w/sqrt(rho) in m^2*sqrt(m/kg) so that the load flow of eq. 3
comes out in m^3/s.

Standard library only: this module is bundled into every FMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum


class ParameterError(ValueError):
    """A parameter value that the model cannot run with.

    Attributes:
        name: the parameter's name (as in the FMUs, e.g. ``"beta_e"``).
        value: the rejected value.
    """

    def __init__(self, name: str, value: object, requirement: str) -> None:
        self.name = name
        self.value = value
        self.requirement = requirement
        super().__init__(f"parameter {name} = {value!r}: {requirement}")


def _finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, value, "must be a real number")
    if not math.isfinite(value):
        raise ParameterError(name, value, "must be finite")


def _positive(name: str, value: float) -> None:
    _finite(name, value)
    if value <= 0.0:
        raise ParameterError(name, value, "must be > 0")


def _non_negative(name: str, value: float) -> None:
    _finite(name, value)
    if value < 0.0:
        raise ParameterError(name, value, "must be >= 0")


@dataclass(frozen=True)
class PlantParameters:
    """Physical parameters of the valve-controlled cylinder (eqs. 1-5, Table 1).

    Attributes:
        m: load mass, kg (the paper varies it over 20-250 kg).
        b: viscous damping coefficient, N*s/m.
        Omega: ram area of the cylinder, m^2.
        V_t: total volume of cylinder and hoses, m^3.
        C_tm: total internal leakage coefficient, m^5/(N*s).
        k: spring stiffness, N/m.
        beta_e: effective bulk modulus, Pa.
        Cd_w_sqrt_rho: C_d*w/sqrt(rho), m^2*sqrt(m/kg).
        P_s: supply pressure, Pa.
        K_v: servo-valve gain, m/A (spool metres per ampere).
        tau_v: servo-valve time constant, s (eq. 4); 0 gives x_v = K_v*u (eq. 5).
    """

    m: float = 200.0
    b: float = 19.84e3
    Omega: float = 5.55e-3
    V_t: float = 1.75e-3
    C_tm: float = 1.5e-14
    k: float = 70e3
    beta_e: float = 700e6
    Cd_w_sqrt_rho: float = 3.42e-5
    P_s: float = 10e6
    K_v: float = 0.03
    tau_v: float = 0.0

    @property
    def K_q(self) -> float:
        """Flow gain per ampere, K_q = (C_d*w/sqrt(rho))*K_v, m^3/(s*A*sqrt(Pa))."""
        return self.Cd_w_sqrt_rho * self.K_v

    @property
    def hydraulic_stiffness(self) -> float:
        """4*beta_e*Omega^2/V_t, N/m: the oil column's spring rate."""
        return 4.0 * self.beta_e * self.Omega**2 / self.V_t

    def validate(self) -> "PlantParameters":
        """Check every parameter; raise :class:`ParameterError` naming the first bad one."""
        for name in ("m", "Omega", "V_t", "beta_e", "P_s", "Cd_w_sqrt_rho", "K_v"):
            _positive(name, getattr(self, name))
        for name in ("b", "k", "C_tm", "tau_v"):
            _non_negative(name, getattr(self, name))
        return self

    def replace(self, **changes: float) -> "PlantParameters":
        """A copy with some parameters changed (unknown names raise TypeError)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in changes:
            if name not in values:
                raise TypeError(f"PlantParameters has no parameter {name!r}")
        values.update(changes)
        return PlantParameters(**values)


class Smoothing(IntEnum):
    """How the switching term mu*sgn(s) of eq. 15 is made continuous.

    ``k`` below is ``SmcParameters.smoothing_gain``.

    PRINTED_ATAN: mu/(2*pi)*atan(k*s), as printed in the paper's simulation section.
        Bounded by mu/4, which is below the mu > |dGamma| that the proof of eq. 16
        needs; kept because it is what the paper simulated.
    ATAN_2_OVER_PI: 2*mu/pi*atan(k*s), bounded by mu: restores the proof's bound.
    SIGN: mu*sgn(s), the discontinuous law of eq. 15.
    SATURATION: mu*sat(k*s), boundary layer of half-width 1/k.
    TANH: mu*tanh(k*s).
    """

    PRINTED_ATAN = 0
    ATAN_2_OVER_PI = 1
    SIGN = 2
    SATURATION = 3
    TANH = 4


class AccelerationSource(IntEnum):
    """Where the SMC takes dx/dt^2 for the switching function s (eq. 8).

    MEASURED: the plant's measured acceleration (the SMC FMU's input ``a``). Then s is
        exactly eq. 8 and the sliding dynamics (eq. 17) do not depend on the load mass,
        which is what the paper's simulations show (Figs. 4 and 10 nearly equal).
    NOMINAL_MODEL: eq. 1 evaluated at the nominal mass m_n from x, v and P_L (no
        accelerometer). The sliding surface then depends on m/m_n.
    """

    MEASURED = 0
    NOMINAL_MODEL = 1


DEFAULT_MU_0 = 20.0
"""Default mu_0 of eq. 16, in A*sqrt(Pa) (the unit of u_o).

The paper does not give mu_0. With the printed smoothing, mu_0 = 20 makes |s| fall
below 1 % of |s(0)| within 0.02 s and x settle within 1 % of a 1 mm step in 0.2-0.4 s
for 20-250 kg (see docs/model.md and the reproduce report)."""


@dataclass(frozen=True)
class SmcParameters:
    """Sliding-mode controller parameters (eqs. 8, 13-16).

    Attributes:
        lambda_: lambda of eq. 8, 1/s (``lambda`` in the FMU).
        lambda_0: lambda_o of eq. 8, 1/s.
        m_n: nominal mass used in Gamma_n (eq. 13), kg.
        m_min, m_max: mass bounds of the uncertainty (eq. 14), kg.
        mu_0: mu_o of eq. 16, A*sqrt(Pa).
        smoothing: the continuous replacement of sgn(s).
        smoothing_gain: k in atan(k*s), tanh(k*s), sat(k*s), s^2/m (1/(m/s^2)).
        u_max: current limit |u| <= u_max, A; 0 disables the limit.
        nominal: the controller's own (nominal) plant parameters; its ``m`` is unused.
    """

    lambda_: float = 20.0
    lambda_0: float = 30.0
    m_n: float = 135.0
    m_min: float = 20.0
    m_max: float = 250.0
    mu_0: float = DEFAULT_MU_0
    smoothing: Smoothing = Smoothing.PRINTED_ATAN
    smoothing_gain: float = 10.0
    u_max: float = 0.0
    nominal: PlantParameters = field(default_factory=PlantParameters)

    @property
    def delta_m(self) -> float:
        """max |m - m_n| over [m_min, m_max], kg (115 kg for the paper's values)."""
        return max(self.m_max - self.m_n, self.m_n - self.m_min)

    def validate(self) -> "SmcParameters":
        """Check every parameter; raise :class:`ParameterError` naming the first bad one."""
        _positive("lambda", self.lambda_)
        _positive("lambda_0", self.lambda_0)
        _positive("m_min", self.m_min)
        _positive("m_n", self.m_n)
        _positive("m_max", self.m_max)
        if self.m_min > self.m_n:
            raise ParameterError("m_min", self.m_min, f"must be <= m_n = {self.m_n!r}")
        if self.m_n > self.m_max:
            raise ParameterError("m_max", self.m_max, f"must be >= m_n = {self.m_n!r}")
        _positive("mu_0", self.mu_0)
        try:
            Smoothing(self.smoothing)
        except ValueError:
            allowed = ", ".join(f"{s.value} ({s.name})" for s in Smoothing)
            raise ParameterError("smoothing", self.smoothing, f"must be one of {allowed}") from None
        _positive("smoothing_gain", self.smoothing_gain)
        _non_negative("u_max", self.u_max)
        self.nominal.validate()
        return self


@dataclass(frozen=True)
class PidParameters:
    """PID position controller, u = K_p*e + K_i*int(e) + K_d*de/dt, e = x_ref - x.

    The derivative acts on the measured velocity error (v_ref - v) when the plant's
    velocity is connected, which needs no filter; this is the form the FMU uses.
    Defaults are tuned at the nominal mass (135 kg), see :mod:`.pid`.

    Attributes:
        K_p: proportional gain, A/m.
        K_i: integral gain, A/(m*s).
        K_d: derivative gain, A*s/m.
        u_max: current limit, A; 0 disables it (and the anti-windup clamp).
    """

    K_p: float = 30.0
    K_i: float = 0.0
    K_d: float = 0.0
    u_max: float = 0.0

    def validate(self) -> "PidParameters":
        """Check every parameter; raise :class:`ParameterError` naming the first bad one."""
        for name in ("K_p", "K_i", "K_d", "u_max"):
            _non_negative(name, getattr(self, name))
        return self
