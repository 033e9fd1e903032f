"""Parameter declarations shared by the FMI 2.0 and FMI 3.0 facades.

Names, start values, units, descriptions and bounds of the plant, SMC and reference
parameters, declared once so that ``EhssPlant``/``SmcController``/``Reference`` (FMI 2.0)
and ``EhssPlant``/``EhssClosedLoop`` (FMI 3.0) describe the same parameter the same way.
Bundled into every FMU, so standard library only (and relative imports of ``physics``).
"""

from __future__ import annotations

import json
from typing import Any, Dict, NamedTuple, Optional, Tuple

from ..physics import reference as _reference
from ..physics.parameters import AccelerationSource, PlantParameters, SmcParameters, Smoothing


class ParameterSpec(NamedTuple):
    """One parameter: start value, unit (None: dimensionless) and bounds in SI units."""

    name: str
    start: float
    unit: Optional[str]
    description: str
    min: Optional[float] = None
    max: Optional[float] = None
    integer: bool = False
    enum: Optional[type] = None


def _enum_spec(name: str, enum: type, default: int, text: str) -> ParameterSpec:
    values = [int(e) for e in enum]
    return ParameterSpec(name, int(default), None, text, min(values), max(values), True, enum)


def _choices(enum: type) -> str:
    return ", ".join(f"{e.value} = {e.name.lower()}" for e in enum)


_PLANT = PlantParameters()
PLANT_PARAMETER_TEXT = {
    "m": ("kg", "load mass m (the paper uses 20-250 kg)"),
    "b": ("N.s/m", "viscous damping coefficient b (Table 1)"),
    "Omega": ("m2", "ram area of the cylinder Omega (Table 1)"),
    "V_t": ("m3", "total volume of cylinder and hoses V_t (Table 1)"),
    "C_tm": ("m5/(N.s)", "total internal leakage coefficient C_tm (Table 1)"),
    "k": ("N/m", "spring stiffness k (Table 1)"),
    "beta_e": ("Pa", "effective bulk modulus beta_e (Table 1)"),
    "Cd_w_sqrt_rho": ("m2.sqrt(m/kg)", "valve coefficient C_d*w/sqrt(rho) (Table 1)"),
    "P_s": ("Pa", "supply pressure P_s (Table 1)"),
    "K_v": ("m/A", "servo-valve gain K_v, spool metres per ampere (Table 1)"),
    "tau_v": ("s", "servo-valve time constant tau_v (eq. 4); 0 gives x_v = K_v*u (eq. 5)"),
}
"""Plant parameter name -> (unit, description); the start values are Table 1's."""

POSITIVE_PLANT = ("m", "Omega", "V_t", "beta_e", "P_s", "Cd_w_sqrt_rho", "K_v")
"""Plant parameters that must be > 0 (the others must be >= 0)."""


def plant_parameter(name: str, prefix: str = "") -> ParameterSpec:
    """The declaration of plant parameter ``name`` (Table 1 default, bound by its sign)."""
    unit, text = PLANT_PARAMETER_TEXT[name]
    bound = "(> 0)" if name in POSITIVE_PLANT else "(>= 0)"
    return ParameterSpec(name, getattr(_PLANT, name), unit, f"{prefix}{text} {bound}", min=0.0)


_SMC = SmcParameters()
SMC_PARAMETERS: Tuple[ParameterSpec, ...] = (
    ParameterSpec("lambda", _SMC.lambda_, "1/s", "lambda of eq. 8 (> 0)", min=0.0),
    ParameterSpec("lambda_0", _SMC.lambda_0, "1/s", "lambda_o of eq. 8 (> 0)", min=0.0),
    ParameterSpec("m_n", _SMC.m_n, "kg", "nominal mass m_n used in Gamma_n and s "
                                         "(m_min <= m_n <= m_max)", min=0.0),
    ParameterSpec("m_min", _SMC.m_min, "kg", "lower bound of the load mass (> 0)", min=0.0),
    ParameterSpec("m_max", _SMC.m_max, "kg", "upper bound of the load mass", min=0.0),
    ParameterSpec("mu_0", _SMC.mu_0, "A.sqrt(Pa)", "mu_o of eq. 16 (> 0)", min=0.0),
    _enum_spec("smoothing", Smoothing, _SMC.smoothing,
               f"replacement of sgn(s) in eq. 15: {_choices(Smoothing)} "
               "(0: mu/(2 pi)*atan(k s) as printed; 1: 2 mu/pi*atan(k s); 2: mu*sgn(s); "
               "3: mu*sat(k s); 4: mu*tanh(k s); k = smoothing_gain)"),
    ParameterSpec("smoothing_gain", _SMC.smoothing_gain, "s2/m",
                  "gain k of the smoothing (boundary layer 1/k for saturation) (> 0)", min=0.0),
    ParameterSpec("u_max", _SMC.u_max, "A", "current limit |u| <= u_max; 0: no limit", min=0.0),
    _enum_spec("acceleration_source", AccelerationSource, AccelerationSource.NOMINAL_MODEL,
               f"where s takes d2x/dt2 from: {_choices(AccelerationSource)} (0: the measured "
               "acceleration a; 1: eq. 1 at the nominal mass m_n from x, v and P_L)"),
)
"""The sliding-mode controller's own parameters (eqs. 8, 13-16)."""

N_BREAKPOINTS = 8
"""Breakpoint parameters t_1..t_8, x_1..x_8 of the piecewise-constant profile."""

_BREAK_TIMES = (0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4, 2.8)
_BREAK_VALUES = (1e-3, 2e-3, 0.5e-3, 1.5e-3, 0.0, 1e-3, -1e-3, 0.0)

REFERENCE_PARAMETERS: Tuple[ParameterSpec, ...] = (
    _enum_spec("profile", _reference.Profile, _reference.Profile.STEP,
               f"reference profile: {_choices(_reference.Profile)}"),
    ParameterSpec("amplitude", 1e-3, "m", "step height (STEP, SMOOTH_STEP) or sine amplitude (SINE)"),
    ParameterSpec("offset", 0.0, "m", "value before the step or first breakpoint; sine offset"),
    ParameterSpec("step_time", 0.0, "s", "time of the step (STEP) or start of the smooth step "
                                         "(SMOOTH_STEP)"),
    ParameterSpec("duration", 0.05, "s", "duration of the smooth step (SMOOTH_STEP) (> 0)", min=0.0),
    ParameterSpec("frequency", 1.0, "Hz", "sine frequency (SINE) (>= 0)", min=0.0),
    ParameterSpec("phase", 0.0, "rad", "sine phase at t = 0 (SINE)"),
    ParameterSpec("transition", 0.0, "s", "PIECEWISE: 0 for ideal jumps, else the duration of "
                                          "a smooth step at each breakpoint (>= 0)", min=0.0),
    ParameterSpec("n_breakpoints", 4, None, f"number of breakpoints used by PIECEWISE "
                                            f"(1..{N_BREAKPOINTS})", 1, N_BREAKPOINTS, True),
) + tuple(
    ParameterSpec(f"t_{i}", _BREAK_TIMES[i - 1], "s",
                  f"PIECEWISE: time of breakpoint {i} (strictly increasing)")
    for i in range(1, N_BREAKPOINTS + 1)
) + tuple(
    ParameterSpec(f"x_{i}", _BREAK_VALUES[i - 1], "m", f"PIECEWISE: x_d from t_{i} on")
    for i in range(1, N_BREAKPOINTS + 1)
)
"""The reference generator's parameters (:func:`physics.reference.profile_from_parameters`)."""


def state_to_bytes(state: Dict[str, Any]) -> bytes:
    """A facade's FMU state as serialized bytes (canonical JSON: equal states, equal bytes)."""
    return json.dumps(state, sort_keys=True).encode("utf-8")


def state_from_bytes(data: bytes) -> Dict[str, Any]:
    """The inverse of :func:`state_to_bytes`."""
    return json.loads(data.decode("utf-8"))
