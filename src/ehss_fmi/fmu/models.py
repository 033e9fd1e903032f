"""Every FMU model declared once: its variables and its physics hooks.

One :class:`ModelSpec` per model (:data:`PLANT`, :data:`SMC`, :data:`PID`,
:data:`REFERENCE`, :data:`CLOSED_LOOP`) holds the variables (causality, unit, start,
bounds, description, direct and initial dependencies, continuous states with their
derivatives), the default experiment, the FMI interfaces the model is exported with, and
the class of its physics hooks (a :class:`Core`). The thin FMI bindings generate the
model description and the entry points from it: :mod:`.facades` (FMI 2.0, PythonFMU) and
:mod:`.facades3` (FMI 3.0, pythonfmu3), as the Reference FMUs keep one ``model.c`` per
model and share the FMI plumbing. The cores hold no equations: every equation lives in
:mod:`..physics`.

Bundled into every FMU next to ``physics``: standard library and relative imports only.
"""

from __future__ import annotations

import bisect
import dataclasses
import enum
import math
import operator
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

from . import interface as _interface
from ..physics import pid as _pid
from ..physics import plant as _plant
from ..physics import reference as _reference
from ..physics import smc as _smc
from ..physics.parameters import (
    AccelerationSource,
    ParameterError,
    PidParameters,
    PlantParameters,
    SmcParameters,
    Smoothing,
)

__all__ = ["AccelerationSource", "Causality", "Core", "Experiment", "Interface",
           "ModelSpec", "ParameterError", "Smoothing", "Var", "MODELS", "N_BREAKPOINTS",
           "CLOSED_LOOP", "PID", "PLANT", "REFERENCE", "SMC"]

N_BREAKPOINTS = _interface.N_BREAKPOINTS
"""Breakpoint parameters t_1..t_8, x_1..x_8 of the piecewise-constant profile."""


TIME_EPSILON = 1e-9
"""Relative tolerance of a co-simulation step's currentCommunicationPoint against the FMU's
time (both bindings)."""


class StepInputs:
    """The inputs a co-simulation step checks: their ``names`` in the binding's values and
    :attr:`read`, which gives their values in one call (``values -> tuple``)."""

    __slots__ = ("names", "read")

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        if len(self.names) > 1:
            self.read = operator.itemgetter(*self.names)
        elif self.names:
            name = self.names[0]
            self.read = lambda values: (values[name],)
        else:
            self.read = lambda values: ()


def step_rejection(values: Mapping[str, Any], inputs: StepInputs, fmu_time: float,
                   current_time: float, step_size: float) -> Optional[str]:
    """Why a co-simulation step from ``current_time`` over ``step_size`` must be rejected
    (fmi2Discard / fmi3Discard, the FMU stays at ``fmu_time``), or None to take it: a
    non-finite time, a step that is not finite and > 0, a communication point that is not
    the FMU's time, a non-finite input (``inputs``: theirs in ``values``).

    Called at every step, so the usual case is short: a communication point equal to the
    FMU's time, or within ``TIME_EPSILON * step_size`` of it, needs no more of the
    tolerance test, and
    the inputs are checked through their sum
    (a NaN or an infinity among them makes it non-finite; only then, or when finite
    inputs overflow it, are they looked at one by one)."""
    if not (0.0 < step_size < _INF and _isfinite(current_time)):
        return (f"do_step(t = {current_time!r}, h = {step_size!r}) rejected: t must be finite "
                "and h finite and > 0")
    t = fmu_time
    if current_time != t:
        drift = abs(current_time - t)
        # (the tolerance is at least TIME_EPSILON * step_size: a smaller drift needs no max)
        if drift > TIME_EPSILON * step_size and drift > TIME_EPSILON * max(
                abs(t), abs(current_time), step_size):
            return (f"currentCommunicationPoint = {current_time!r} s but the FMU is at "
                    f"t = {t!r} s; step rejected")
    if inputs.names and not _isfinite(sum(inputs.read(values))):
        names = inputs.names
        bad = ", ".join(f"{n} = {values[n]!r}" for n in names if not _isfinite(values[n]))
        if bad:
            return f"non-finite input {bad} at t = {current_time!r} s; step rejected"
    return None


_isfinite = math.isfinite
_INF = math.inf


class Causality(enum.Enum):
    """FMI causality (member names are the FMI words). ``local`` variables exist only in
    model exchange (the spool state), so the FMI 2.0 co-simulation binding skips them."""

    parameter = "parameter"
    input = "input"
    output = "output"
    local = "local"


class Interface(enum.Flag):
    """The FMI interfaces a model is exported with."""

    FMI2_CS = enum.auto()
    FMI3_ME = enum.auto()
    FMI3_CS = enum.auto()


@dataclasses.dataclass(frozen=True)
class Var:
    """One variable (SI units).

    Attributes:
        name: FMI name.
        causality: :class:`Causality`.
        description: text for the model description.
        unit: a key of :data:`.units.UNITS`, or None (dimensionless or non-physical).
        start: start value (parameters and inputs).
        min, max: inclusive bounds (None: unbounded). FMI bounds are inclusive, so
            "> 0" is written min = 0 and checked at initialization by the physics core.
        integer: an FMI Integer (Int32 in FMI 3.0), else Real (Float64).
        enum: for an enumeration-valued integer, the physics ``IntEnum`` it takes: the
            FMU declares it as an FMI Enumeration of that type (:func:`enum_items`);
            FMI 2.0 still reads and writes it with fmi2Get/SetInteger, FMI 3.0 with
            fmi3Get/SetInt64.
        depends_on: outputs: the inputs the output depends on directly.
        initial_depends_on: outputs: the inputs and parameters it depends on at
            initialization; None: ``depends_on`` plus every parameter.
        derivative: continuous states (model exchange): (unit, description) of the
            derivative ``der(<name>)``; None for other variables.
    """

    name: str
    causality: Causality
    description: str
    unit: Optional[str] = None
    start: Optional[float] = None
    min: Optional[float] = None
    max: Optional[float] = None
    integer: bool = False
    depends_on: Tuple[str, ...] = ()
    initial_depends_on: Optional[Tuple[str, ...]] = None
    derivative: Optional[Tuple[str, str]] = None
    enum: Optional[type] = None

    @property
    def is_state(self) -> bool:
        return self.derivative is not None


@dataclasses.dataclass(frozen=True)
class Experiment:
    """DefaultExperiment. ``tolerance`` is written for model exchange only (the FMI 2.0
    co-simulation FMUs take no tolerance: the plant's is its ``rtol`` parameter)."""

    start: float = 0.0
    stop: float = 1.5
    step: Optional[float] = None
    tolerance: Optional[float] = None


Outputs = Union[Mapping[str, float], Iterable[Tuple[str, float]]]
"""What :meth:`Core.outputs` returns."""


class Core:
    """The physics hooks of one model, called by the bindings and nothing else.

    ``v`` is the binding's name -> value mapping of the inputs and parameters; ``t`` the
    model's time. A core owns the internal state (a continuous state vector for model
    exchange, the PID's integral) and the parameter objects built by :meth:`setup`.
    """

    OUTPUTS: Tuple[str, ...] = ()
    """The names of what :meth:`output_values` returns, in its order: every output of the
    model once (the co-simulation cores)."""

    def setup(self, v: Mapping[str, Any], check: bool = True) -> None:
        """Build the physics objects from the parameters; with ``check``, validate them
        (raise :class:`ParameterError` naming the parameter and its value)."""
        raise NotImplementedError

    def start(self, v: Mapping[str, Any]) -> None:
        """Set the internal state to its initial value (end of initialization)."""

    def output_values(self, v: Mapping[str, Any], t: float) -> Sequence[float]:
        """Every output from the current inputs, parameters and state, in the order of
        :attr:`OUTPUTS` (a tuple: the FMI 2.0 binding reads it as it is)."""
        raise NotImplementedError

    def outputs(self, v: Mapping[str, Any], t: float) -> Outputs:
        """Every output from the current inputs, parameters and state: a mapping or an
        iterable of (name, value) pairs (what ``dict.update`` takes)."""
        return zip(self.OUTPUTS, self.output_values(v, t))

    def advance(self, v: Mapping[str, Any], t: float, h: float) -> None:
        """Co-simulation: advance the internal state from t to t + h, inputs held."""

    # --- model exchange ---------------------------------------------------------------

    def get_state(self) -> List[float]:
        return []

    def set_state(self, values: Sequence[float]) -> None:
        pass

    def nominals(self) -> List[float]:
        return []

    def evaluate(self, v: Mapping[str, Any], t: float) -> Tuple[Dict[str, float], Sequence[float]]:
        """Model exchange: (outputs, derivatives of the continuous states, in order)."""
        raise NotImplementedError

    def event(self, t: float) -> Optional[float]:
        """Handle a time event at t (latch what changes there); the next event time."""
        return None

    # --- FMU state ----------------------------------------------------------------------

    def save(self) -> Dict[str, Any]:
        """JSON-serializable internal state (a restored state replays bit for bit)."""
        return {}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Inverse of :meth:`save` (after :meth:`setup`)."""


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """One model: what the bindings export and the hooks they call."""

    name: str
    description: str
    variables: Tuple[Var, ...]
    core: type
    interfaces: Interface
    experiment: Experiment

    def __post_init__(self) -> None:
        names = [v.name for v in self.variables]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"{self.name}: variables declared twice: {duplicates}")
        known = set(names)
        for var in self.variables:
            for dep in var.depends_on + (var.initial_depends_on or ()):
                if dep not in known:
                    raise ValueError(f"{self.name}.{var.name} depends on unknown {dep!r}")

    def of(self, *causalities: Causality) -> Tuple[Var, ...]:
        return tuple(v for v in self.variables if v.causality in causalities)

    @property
    def states(self) -> Tuple[Var, ...]:
        """The continuous states (model exchange), in the order of the state vector."""
        return tuple(v for v in self.variables if v.is_state)


# --------------------------------------------------------------------------------------
# Declaration helpers


def _param(name: str, start: float, unit: Optional[str], description: str, *,
           min: Optional[float] = None, max: Optional[float] = None,
           integer: bool = False, enum: Optional[type] = None) -> Var:
    return Var(name, Causality.parameter, description, unit, start, min, max, integer,
               enum=enum)


def _spec(spec: _interface.ParameterSpec, prefix: str = "") -> Var:
    """A parameter from its shared declaration (:mod:`.interface`)."""
    return _param(spec.name, spec.start, spec.unit, prefix + spec.description, min=spec.min,
                  max=spec.max, integer=spec.integer, enum=spec.enum)


def _input(name: str, unit: str, description: str) -> Var:
    return Var(name, Causality.input, description, unit, 0.0)


def _output(name: str, unit: str, description: str, depends_on: Sequence[str] = (),
            initial_depends_on: Optional[Sequence[str]] = None,
            derivative: Optional[Tuple[str, str]] = None) -> Var:
    return Var(name, Causality.output, description, unit, depends_on=tuple(depends_on),
               initial_depends_on=None if initial_depends_on is None
               else tuple(initial_depends_on), derivative=derivative)


def _plant_parameter_vars(names: Sequence[str], prefix: str = "") -> Tuple[Var, ...]:
    return tuple(_spec(_interface.plant_parameter(name, prefix)) for name in names)


def _enum(kind: type, name: str, value: Any) -> Any:
    try:
        return kind(value)
    except ValueError:
        choices = ", ".join(f"{e.value} = {e.name}" for e in kind)
        raise ParameterError(name, value, f"must be one of {choices}") from None


_PLANT_OUTPUTS = _plant.PlantOutputs._fields
_SMC_OUTPUTS = _smc.SmcOutputs._fields
_PLANT_DEFAULTS = PlantParameters()
_PLANT_NAMES = tuple(_interface.PLANT_PARAMETER_TEXT)
_INITIAL_STATE = _plant.PlantState()


def _plant_parameters(v: Mapping[str, Any], names: Sequence[str], base: PlantParameters,
                      check: bool) -> PlantParameters:
    p = base.replace(**{n: float(v[n]) for n in names})
    return p.validate() if check else p


# --------------------------------------------------------------------------------------
# The plant's variables (shared by the plant and the closed loop)

_STATE_X = _output("x", "m", "load position x", (), ("x0",), derivative=("m/s", "dx/dt (eq. 1)"))
_STATE_V = _output("v", "m/s", "load velocity v = dx/dt", (), ("v0",),
                   derivative=("m/s2", "dv/dt (eq. 1)"))
_STATE_P_L = _output("P_L", "Pa", "load pressure P_L", (), ("P_L0",),
                     derivative=("Pa/s", "dP_L/dt (eq. 2)"))
_STATE_X_V = Var("x_v_state", Causality.local,
                 "spool displacement state of eq. 4 (model exchange only); frozen (derivative "
                 "0) and unused when tau_v = 0, where x_v = K_v*u", "m",
                 derivative=("m/s", "dx_v/dt (eq. 4); 0 when tau_v = 0"))
_A = _output("a", "m/s2", "load acceleration a = dv/dt (eq. 1)", ("F_ext",),
             ("F_ext", "x0", "v0", "P_L0", "m", "b", "k", "Omega"))
_F_L = _output("F_L", "N", "load force F_L = Omega*P_L", (), ("P_L0", "Omega"))
_Q_L = _output("Q_L", "m3/s", "load flow Q_L (eq. 3)", ("u",),
               ("u", "P_L0", "x_v0", "Cd_w_sqrt_rho", "P_s", "K_v", "tau_v"))
_X_V = _output("x_v", "m", "servo-valve spool displacement x_v (eq. 4, or K_v*u if tau_v = 0)",
               ("u",), ("u", "x_v0", "K_v", "tau_v"))
_F_EXT_TEXT = "external force on the load (disturbance; not in the paper)"
_INITIAL_STATE_VARS = (
    _param("x0", _INITIAL_STATE.x, "m", "initial position x(t0)"),
    _param("v0", _INITIAL_STATE.v, "m/s", "initial velocity v(t0)"),
    _param("P_L0", _INITIAL_STATE.P_L, "Pa", "initial load pressure P_L(t0)"),
    _param("x_v0", _INITIAL_STATE.x_v, "m",
           "initial spool displacement x_v(t0) (used only if tau_v > 0)"),
)


class _CylinderCore(Core):
    """The cylinder's state x, v, P_L, x_v (the spool state is frozen if tau_v = 0)."""

    def __init__(self) -> None:
        self.p = _PLANT_DEFAULTS
        self.state = _INITIAL_STATE

    def start(self, v: Mapping[str, Any]) -> None:
        self.state = _plant.PlantState(float(v["x0"]), float(v["v0"]), float(v["P_L0"]),
                                       float(v["x_v0"]))

    def get_state(self) -> List[float]:
        return list(self.state)

    def set_state(self, values: Sequence[float]) -> None:
        self.state = _plant.PlantState(*(float(x) for x in values))

    def nominals(self) -> List[float]:
        # The error-test scales of the physics integrator (absolute tolerance =
        # relative tolerance * nominal).
        return list(_plant.PlantIntegrator(self.p).nominal)


class PlantCore(_CylinderCore):
    """Eqs. 1-5: outputs and derivatives from :mod:`physics.plant`; co-simulation steps
    by :class:`physics.plant.PlantIntegrator` with u and F_ext held."""

    def __init__(self) -> None:
        super().__init__()
        self.integrator: Optional[_plant.PlantIntegrator] = None

    def setup(self, v: Mapping[str, Any], check: bool = True) -> None:
        self.p = _plant_parameters(v, _PLANT_NAMES, _PLANT_DEFAULTS, check)
        if not check:
            return
        rtol = v["rtol"]
        if not 0.0 < rtol < 1.0:
            raise ParameterError("rtol", rtol, "must be in (0, 1)")
        self.integrator = _plant.PlantIntegrator(self.p, rtol)

    OUTPUTS = _PLANT_OUTPUTS

    def output_values(self, v: Mapping[str, Any], t: float) -> _plant.PlantOutputs:
        return _plant.outputs(self.p, self.state, v["u"], v["F_ext"])

    def advance(self, v: Mapping[str, Any], t: float, h: float) -> None:
        self.state = self.integrator.advance(self.state, v["u"], v["F_ext"], h)

    def evaluate(self, v: Mapping[str, Any], t: float) -> Tuple[Dict[str, float], Sequence[float]]:
        u, F_ext = v["u"], v["F_ext"]
        return (_plant.outputs(self.p, self.state, u, F_ext)._asdict(),
                _plant.derivatives(self.p, self.state, u, F_ext))

    def save(self) -> Dict[str, Any]:
        integrator = self.integrator
        if integrator is None:
            return {"state": list(self.state), "step_hint": 0.0}
        return {"state": list(self.state), "step_hint": integrator.step_hint,
                "steps_accepted": integrator.steps_accepted,
                "steps_rejected": integrator.steps_rejected}

    def restore(self, state: Mapping[str, Any]) -> None:
        self.state = _plant.PlantState(*state["state"])
        if self.integrator is not None:
            self.integrator.step_hint = state["step_hint"]
            self.integrator.steps_accepted = state.get("steps_accepted", 0)
            self.integrator.steps_rejected = state.get("steps_rejected", 0)


PLANT = ModelSpec(
    name="EhssPlant",
    description=("Electro-hydraulic servo system: valve-controlled cylinder with a load mass "
                 "(eqs. 1-5 of 'Sliding Mode Control for Electro-Hydraulic Servo System', "
                 "Table 1 in SI units). Co-simulation: inputs held over each communication "
                 "step and integrated with an error-controlled Dormand-Prince 5(4) method. "
                 "Model exchange (FMI 3.0): four continuous states x, v, P_L, x_v_state. "
                 "Needs a CPython 3 runtime in the host process."),
    variables=(
        _input("u", "A", "valve current u"),
        _input("F_ext", "N", _F_EXT_TEXT),
        _STATE_X, _STATE_V, _A, _STATE_P_L, _F_L, _Q_L, _X_V, _STATE_X_V,
    ) + _plant_parameter_vars(_PLANT_NAMES) + _INITIAL_STATE_VARS + (
        _param("rtol", 1e-10, None, "relative error tolerance of the plant integrator per "
               "substep (co-simulation), in (0, 1)", min=0.0, max=1.0),
    ),
    core=PlantCore,
    interfaces=Interface.FMI2_CS | Interface.FMI3_ME | Interface.FMI3_CS,
    # 1.5 s is the paper's horizon; 1e-4 s a communication step at which the sampled
    # SMC loop still slides (docs/model.md); the tolerance is model exchange's.
    experiment=Experiment(0.0, 1.5, 1e-4, 1e-8),
)


# --------------------------------------------------------------------------------------
# The sliding-mode controller

_SMC_DEFAULTS = SmcParameters()
_SMC_NOMINAL_NAMES = tuple(n for n in _PLANT_NAMES if n not in ("m", "tau_v"))
_SMC_INPUTS = ("x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref", "j_ref")
_SMC_S_INPUTS = ("x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref")
_SMC_GAIN_INPUTS = ("x", "v", "P_L", "v_ref", "a_ref", "j_ref")
_SMC_REFERENCE = operator.itemgetter("x_ref", "v_ref", "a_ref", "j_ref")  # a ReferenceSample's
_new_tuple = tuple.__new__


def _smc_parameters(v: Mapping[str, Any], nominal: PlantParameters,
                    check: bool) -> Tuple[SmcParameters, bool]:
    """The controller's parameters and whether s takes the measured acceleration."""
    c = SmcParameters(
        lambda_=float(v["lambda"]), lambda_0=float(v["lambda_0"]), m_n=float(v["m_n"]),
        m_min=float(v["m_min"]), m_max=float(v["m_max"]), mu_0=float(v["mu_0"]),
        smoothing=v["smoothing"], smoothing_gain=float(v["smoothing_gain"]),
        u_max=float(v["u_max"]), nominal=nominal)
    if check:
        c = c.validate()
    c = dataclasses.replace(c, smoothing=_enum(Smoothing, "smoothing", c.smoothing))
    source = _enum(AccelerationSource, "acceleration_source", v["acceleration_source"])
    return c, source is AccelerationSource.MEASURED


_SMC_U = _output("u", "A", "valve current u (eq. 7), limited to u_max if u_max > 0", _SMC_INPUTS)
_SMC_S = _output("s", "m/s2", "switching function s (eq. 8), with the measured acceleration a "
                              "or eq. 1 at the nominal mass m_n (acceleration_source)",
                 _SMC_S_INPUTS)
_SMC_U_O = _output("u_o", "A.sqrt(Pa)",
                   "new control u_o = -Gamma_n - smoothed mu*sgn(s) (eq. 15)", _SMC_INPUTS)
_E = _output("e", "m", "position error e = x1 = x - x_d", ("x", "x_ref"))
_E_DOT = _output("e_dot", "m/s", "velocity error x2 = v - dx_d/dt", ("v", "v_ref"))


class SmcCore(Core):
    """Eqs. 6-16 (corrected): :func:`physics.smc.control` of the inputs currently set."""

    def __init__(self) -> None:
        self.c = _SMC_DEFAULTS
        self.measured = False

    def setup(self, v: Mapping[str, Any], check: bool = True) -> None:
        nominal = _plant_parameters(v, _SMC_NOMINAL_NAMES, _SMC_DEFAULTS.nominal, False)
        self.c, self.measured = _smc_parameters(v, nominal, check)

    OUTPUTS = _SMC_OUTPUTS

    def output_values(self, v: Mapping[str, Any], t: float) -> _smc.SmcOutputs:
        # ReferenceSample(x_ref, v_ref, a_ref, j_ref), made in C (the named tuple's own
        # __new__ is a Python function)
        ref = _new_tuple(_reference.ReferenceSample, _SMC_REFERENCE(v))
        return _smc.control(self.c, v["x"], v["v"], v["P_L"], ref,
                            v["a"] if self.measured else None)


SMC = ModelSpec(
    name="SmcController",
    description=("Sliding-mode position controller for the electro-hydraulic servo system "
                 "(eqs. 6-16 of the paper, with the corrections of docs/model.md). "
                 "Stateless: outputs follow the current inputs (direct feedthrough). "
                 "Needs a CPython 3 runtime in the host process."),
    variables=(
        _input("x", "m", "measured load position x"),
        _input("v", "m/s", "measured load velocity v"),
        _input("P_L", "Pa", "measured load pressure P_L (x3)"),
        _input("a", "m/s2", "measured load acceleration (used by s if acceleration_source = "
                            "MEASURED)"),
        _input("x_ref", "m", "desired position x_d"),
        _input("v_ref", "m/s", "desired velocity dx_d/dt"),
        _input("a_ref", "m/s2", "desired acceleration d2x_d/dt2"),
        _input("j_ref", "m/s3", "desired jerk d3x_d/dt3"),
        _SMC_U, _SMC_S, _SMC_U_O, _E, _E_DOT,
        _output("mu", "A.sqrt(Pa)", "switching gain mu = mu_0 + bound on |Delta Gamma| "
                                    "(eq. 16)", _SMC_GAIN_INPUTS),
        _output("gamma_n", "A.sqrt(Pa)", "nominal equivalent control Gamma_n (eq. 13)",
                _SMC_GAIN_INPUTS),
    ) + tuple(_spec(s) for s in _interface.SMC_PARAMETERS)
    + _plant_parameter_vars(_SMC_NOMINAL_NAMES, "controller's nominal "),
    core=SmcCore,
    interfaces=Interface.FMI2_CS,
    experiment=Experiment(0.0, 1.5, 1e-4),
)


# --------------------------------------------------------------------------------------
# The PID controller

_PID_DEFAULTS = PidParameters()
_PID_INPUTS = ("x", "x_ref", "v", "v_ref")


class PidCore(Core):
    """:class:`physics.pid.PidController`: u from the current inputs, the integral
    advanced over each communication step with the error held."""

    def __init__(self) -> None:
        self.pid = _pid.PidController(_PID_DEFAULTS)

    def setup(self, v: Mapping[str, Any], check: bool = True) -> None:
        c = PidParameters(K_p=float(v["K_p"]), K_i=float(v["K_i"]), K_d=float(v["K_d"]),
                          u_max=float(v["u_max"]))
        integral = self.pid.integral
        self.pid = _pid.PidController(c.validate() if check else c)
        self.pid.integral = integral

    def start(self, v: Mapping[str, Any]) -> None:
        self.pid.integral = 0.0

    OUTPUTS = ("u", "e", "e_dot")

    def output_values(self, v: Mapping[str, Any], t: float) -> Tuple[float, float, float]:
        x, x_ref, vel, v_ref = v["x"], v["x_ref"], v["v"], v["v_ref"]
        e, e_dot = self.pid.tracking_errors(x, x_ref, vel, v_ref)
        return self.pid.output(x, x_ref, vel, v_ref), e, e_dot

    def advance(self, v: Mapping[str, Any], t: float, h: float) -> None:
        self.pid.advance(v["x"], v["x_ref"], h, v["v"], v["v_ref"])

    def save(self) -> Dict[str, Any]:
        return {"integral": self.pid.integral}

    def restore(self, state: Mapping[str, Any]) -> None:
        self.pid.integral = state["integral"]


PID = ModelSpec(
    name="PidController",
    description=("PID position controller for the electro-hydraulic servo system, "
                 "u = K_p*(x_ref - x) + K_i*integral(x_ref - x) + K_d*(v_ref - v), "
                 "with clamping anti-windup under a current limit. "
                 "Needs a CPython 3 runtime in the host process."),
    variables=(
        _input("x", "m", "measured load position x"),
        _input("x_ref", "m", "desired position x_d"),
        _input("v", "m/s", "measured load velocity v (used if K_d > 0)"),
        _input("v_ref", "m/s", "desired velocity dx_d/dt (used if K_d > 0)"),
        _output("u", "A", "valve current u", _PID_INPUTS,
                _PID_INPUTS + ("K_p", "K_i", "K_d", "u_max")),
        dataclasses.replace(_E, description="position error e = x1 = x - x_d (as the SMC's e)",
                            initial_depends_on=("x", "x_ref")),
        dataclasses.replace(_E_DOT, description="velocity error x2 = v - dx_d/dt (as the "
                                                "SMC's e_dot)", initial_depends_on=("v", "v_ref")),
        _param("K_p", _PID_DEFAULTS.K_p, "A/m", "proportional gain (>= 0)", min=0.0),
        _param("K_i", _PID_DEFAULTS.K_i, "A/(m.s)", "integral gain (>= 0)", min=0.0),
        _param("K_d", _PID_DEFAULTS.K_d, "A.s/m", "derivative gain on v_ref - v (>= 0)", min=0.0),
        _param("u_max", _PID_DEFAULTS.u_max, "A",
               "current limit |u| <= u_max with clamping anti-windup; 0: no limit", min=0.0),
    ),
    core=PidCore,
    interfaces=Interface.FMI2_CS,
    experiment=Experiment(0.0, 1.5, 1e-4),
)


# --------------------------------------------------------------------------------------
# The reference

_REFERENCE_PARAMETERS = tuple(s.name for s in _interface.REFERENCE_PARAMETERS)
_X_REF = _output("x_ref", "m", "desired position x_d(t)", (), _REFERENCE_PARAMETERS)
_V_REF = _output("v_ref", "m/s", "desired velocity dx_d/dt", (), _REFERENCE_PARAMETERS)


class ReferenceCore(Core):
    """:mod:`physics.reference` sampled at the model's time."""

    def __init__(self) -> None:
        self.profile: Any = None

    def setup(self, v: Mapping[str, Any], check: bool = True) -> None:
        self.profile = _reference.profile_from_parameters(v, N_BREAKPOINTS)

    OUTPUTS = ("x_ref", "v_ref", "a_ref", "j_ref")

    def output_values(self, v: Mapping[str, Any], t: float) -> _reference.ReferenceSample:
        return self.profile.sample(t)


REFERENCE = ModelSpec(
    name="Reference",
    description=("Desired-position generator for the electro-hydraulic servo system: "
                 "step, piecewise constant, smooth step (septic, continuous up to the "
                 "third derivative) or sine; outputs x_d and its first three derivatives "
                 "at each communication point. Needs a CPython 3 runtime in the host process."),
    variables=(
        _X_REF, _V_REF,
        _output("a_ref", "m/s2", "desired acceleration d2x_d/dt2", (), _REFERENCE_PARAMETERS),
        _output("j_ref", "m/s3", "desired jerk d3x_d/dt3", (), _REFERENCE_PARAMETERS),
    ) + tuple(_spec(s) for s in _interface.REFERENCE_PARAMETERS),
    core=ReferenceCore,
    interfaces=Interface.FMI2_CS,
    experiment=Experiment(0.0, 1.5, 1e-4),
)


# --------------------------------------------------------------------------------------
# The closed loop (plant + SMC + reference as one continuous system)


class ClosedLoopCore(_CylinderCore):
    """:func:`physics.smc.control` evaluated inside every derivative evaluation of
    :func:`physics.plant.derivatives`; ideal jumps of the reference are time events (the
    reference is latched at the last event instant)."""

    def __init__(self) -> None:
        super().__init__()
        self.c = _SMC_DEFAULTS
        self.measured = False
        self.reference: Any = None
        self.event_times: Tuple[float, ...] = ()
        self.latched_time: Optional[float] = None

    def setup(self, v: Mapping[str, Any], check: bool = True) -> None:
        self.p = _plant_parameters(v, _PLANT_NAMES, _PLANT_DEFAULTS, check)
        # The controller knows the plant's parameters except the mass (it uses m_n).
        self.c, self.measured = _smc_parameters(v, self.p, check)
        self.reference = _reference.profile_from_parameters(v, N_BREAKPOINTS)
        jumps = (isinstance(self.reference, _reference.PiecewiseConstant)
                 and self.reference.transition == 0.0)
        self.event_times = self.reference.times if jumps else ()

    def _reference_sample(self, t: float) -> _reference.ReferenceSample:
        if self.event_times and self.latched_time is not None:
            return self.reference.sample(self.latched_time)
        return self.reference.sample(t)

    def evaluate(self, v: Mapping[str, Any], t: float) -> Tuple[Dict[str, float], Sequence[float]]:
        p, F_ext, state = self.p, v["F_ext"], self.state
        ref = self._reference_sample(t)
        # The acceleration (eq. 1) does not depend on u: "measuring" it is explicit.
        a = _plant.outputs(p, state, 0.0, F_ext).a if self.measured else None
        ctl = _smc.control(self.c, state.x, state.v, state.P_L, ref, a)
        out = _plant.outputs(p, state, ctl.u, F_ext)._asdict()
        out.update(u=ctl.u, u_o=ctl.u_o, s=ctl.s, e=ctl.e, e_dot=ctl.e_dot, x_ref=ref.x,
                   v_ref=ref.v)
        return out, _plant.derivatives(p, state, ctl.u, F_ext)

    def outputs(self, v: Mapping[str, Any], t: float) -> Outputs:
        return self.evaluate(v, t)[0]

    def event(self, t: float) -> Optional[float]:
        if not self.event_times:
            return None
        self.latched_time = t
        i = bisect.bisect_right(self.event_times, t)
        return self.event_times[i] if i < len(self.event_times) else None

    def save(self) -> Dict[str, Any]:
        return {"latched_time": self.latched_time}

    def restore(self, state: Mapping[str, Any]) -> None:
        self.latched_time = state["latched_time"]


_CLOSED_LOOP_OUTPUTS = ("F_ext",)  # every output depends on F_ext at most (through a)

CLOSED_LOOP = ModelSpec(
    name="EhssClosedLoop",
    description=("Electro-hydraulic servo system under sliding-mode position control, as "
                 "one continuous-time system (FMI 3.0 model exchange): plant eqs. 1-5, "
                 "controller eqs. 6-16 (corrected) evaluated in every derivative "
                 "evaluation, reference step / piecewise constant (time events) / smooth "
                 "step / sine. The controller knows the plant parameters except the mass "
                 "(it uses m_n). Needs a CPython 3 runtime in the host process."),
    variables=(
        _input("F_ext", "N", "external force on the load (disturbance, unknown to the "
                             "controller)"),
        _STATE_X, _STATE_V, _STATE_P_L,
        _A, _F_L,
    ) + tuple(dataclasses.replace(var, depends_on=_CLOSED_LOOP_OUTPUTS, initial_depends_on=None)
              for var in (_Q_L, _X_V, _SMC_U, _SMC_U_O, _SMC_S))
    + tuple(dataclasses.replace(var, depends_on=(), initial_depends_on=None)
            for var in (_E, _E_DOT, _X_REF, _V_REF))
    + (_STATE_X_V,) + _plant_parameter_vars(_PLANT_NAMES) + _INITIAL_STATE_VARS
    + tuple(_spec(s) for s in _interface.SMC_PARAMETERS + _interface.REFERENCE_PARAMETERS),
    core=ClosedLoopCore,
    interfaces=Interface.FMI3_ME,
    experiment=Experiment(0.0, 1.5, None, 1e-8),
)


MODELS: Tuple[ModelSpec, ...] = (PLANT, SMC, PID, REFERENCE, CLOSED_LOOP)
"""Every model, in the order the builders write them."""


def enum_items(kind: type) -> Tuple[Tuple[str, int, str], ...]:
    """(item name, value, description) of an FMI Enumeration declared from a physics
    ``IntEnum``: the member names lower-cased (``Smoothing.PRINTED_ATAN`` is the item
    ``printed_atan``), in value order."""
    return tuple((e.name.lower(), int(e), f"{kind.__name__}.{e.name}")
                 for e in sorted(kind, key=int))


def enum_types(variables: Sequence[Var]) -> Tuple[type, ...]:
    """The enumeration types the variables use, each once, in order of first use."""
    out: List[type] = []
    for var in variables:
        if var.enum is not None and var.enum not in out:
            out.append(var.enum)
    return tuple(out)


def enum_description(kind: type) -> str:
    """The first line of an enumeration type's docstring."""
    return (kind.__doc__ or kind.__name__).strip().splitlines()[0]


def is_number(value: Any) -> bool:
    """A real number (int or float, not bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def fmt(value: float) -> str:
    """Shortest text that reads back as the same float (or the integer)."""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def check_parameter_values(spec: ModelSpec, v: Mapping[str, Any]) -> None:
    """Every parameter a finite number of its declared type (before the physics core's
    checks, which assume numbers)."""
    for var in spec.of(Causality.parameter):
        value = v[var.name]
        if var.integer:
            if not isinstance(value, int) or isinstance(value, bool):
                raise ParameterError(var.name, value, "must be an integer")
        elif not (is_number(value) and math.isfinite(value)):
            raise ParameterError(var.name, value, "must be a finite real number")


def check_parameter_bounds(spec: ModelSpec, v: Mapping[str, Any]) -> None:
    """The declared min/max (a backstop behind the physics core's checks, which name the
    stricter requirement)."""
    for var in spec.of(Causality.parameter):
        value = v[var.name]
        if var.min is not None and value < var.min:
            raise ParameterError(var.name, value, f"must be >= {fmt(var.min)}")
        if var.max is not None and value > var.max:
            raise ParameterError(var.name, value, f"must be <= {fmt(var.max)}")
