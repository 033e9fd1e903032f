"""pythonfmu3 (FMI 3.0) model-exchange facades: the plant and the continuous closed loop.

- :class:`EhssPlant`: the valve-controlled cylinder of eqs. 1-5 as an FMI 3.0 FMU that
  is both model exchange (the importer integrates the derivatives of
  :func:`physics.plant.derivatives`) and co-simulation (``do_step`` integrates with
  :class:`physics.plant.PlantIntegrator`, u and F_ext held). pythonfmu3 0.3.4 instantiates
  the same Python class for both interfaces.
- :class:`EhssClosedLoop`: plant + sliding-mode controller + reference as one
  continuous-time system (model exchange only): :func:`physics.smc.control` is evaluated
  inside every derivative evaluation, with the reference of :mod:`physics.reference`.

Continuous states (always four, in this order): ``x``, ``v``, ``P_L`` and ``x_v_state``.
FMI 3 needs a fixed number of states, so the spool state exists also when tau_v = 0;
its derivative is then 0 (as :func:`physics.plant.derivatives` returns) and it is not
used: the spool displacement is algebraic, x_v = K_v*u (eq. 5), and the output ``x_v``
is taken from :func:`physics.plant.outputs`, which picks the state or K_v*u.

Ideal jumps of the reference (STEP, PIECEWISE with transition = 0) are time events: the
reference value is latched at the last event instant and changes only in
``update_discrete_states``, which returns the next breakpoint as ``nextEventTime``; the
integrator therefore never sees a discontinuity inside a step. Smooth profiles are
sampled at the current time.

Error statuses (pythonfmu3 0.3.4 binary): a Python exception in any callback becomes
fmi3Fatal (logged with the exception text); only ``do_step`` can return another status
(its result's ``status``). An invalid parameter is therefore rejected in
``exit_initialization_mode`` by an fmi3Error log message naming it followed by an
exception (fmi3Fatal). The binary releases the instance, its class and its log queue
once when an exception is caught and again in fmi3FreeInstance; :meth:`_Model._fail`
takes one extra reference to each first, so that the host survives the later free.

This module is bundled into each FMU next to a copy of ``physics`` under a package whose
name carries a hash of the sources, so it imports only the standard library,
``pythonfmu3`` and ``..physics`` (relatively).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import uuid
import xml.etree.ElementTree as ET
from typing import Any, ClassVar, Dict, List, Optional, Sequence, Tuple

from pythonfmu3 import (
    CoSimulation,
    Fmi3SlaveBase,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3UpdateDiscreteStatesResult,
    Float64,
    Int32,
    ModelExchange,
)
from pythonfmu3.default_experiment import DefaultExperiment
from pythonfmu3.enums import Fmi3Causality, Fmi3Initial, Fmi3Variability

from . import interface as _interface
from ..physics import plant as _plant
from ..physics import reference as _reference
from ..physics import smc as _smc
from ..physics.parameters import (AccelerationSource, ParameterError, PlantParameters,
                                  SmcParameters, Smoothing)

# --------------------------------------------------------------------------------------
# Units: name -> SI base-unit exponents, or None where an exponent would be fractional
# (FMI 3.0 BaseUnit exponents are integers); the names follow the FMI 2.0 FMUs.

from .units import BASE_UNIT_ORDER as _BASE_UNIT_ORDER  # noqa: E402
from .units import UNITS  # noqa: E402

INSTANTIATION_TOKEN_NAMESPACE = uuid.UUID("6f1c3b52-4f3e-4c1e-9b8a-2d6a1f0e7c11")
"""uuid5 namespace of the instantiation tokens: token = uuid5(ns, "<package>/<model>")."""


@dataclasses.dataclass(frozen=True)
class Var:
    """Declaration of one FMI 3.0 variable.

    causality: "parameter", "input", "output", "local" or "independent".
    kind: "value" (a parameter or input, stored), "state" (a continuous state),
    "calculated" (computed from time, states, inputs and parameters), "time".
    derivative: for a state derivative, the name of its state.
    """

    name: str
    causality: str
    description: str
    unit: Optional[str] = None
    start: Optional[float] = None
    min: Optional[float] = None
    max: Optional[float] = None
    integer: bool = False
    kind: str = "value"
    derivative: Optional[str] = None


def _param(name: str, start: float, unit: Optional[str], description: str, *,
           min: Optional[float] = None, max: Optional[float] = None,
           integer: bool = False) -> Var:
    return Var(name, "parameter", description, unit, start, min, max, integer)


def _input(name: str, unit: str, description: str) -> Var:
    return Var(name, "input", description, unit, 0.0)


def _output(name: str, unit: str, description: str) -> Var:
    return Var(name, "output", description, unit, kind="calculated")


def _fmt(value: float) -> str:
    """Shortest text that reads back as the same number."""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


STATE_NAMES = ("x", "v", "P_L", "x_v_state")
"""The continuous states, in the order of fmi3GetContinuousStates."""

_STATE_VARS = (
    Var("x", "output", "load position x (continuous state)", "m", kind="state"),
    Var("v", "output", "load velocity v = dx/dt (continuous state)", "m/s", kind="state"),
    Var("P_L", "output", "load pressure P_L (continuous state)", "Pa", kind="state"),
    Var("x_v_state", "local", "spool displacement state of eq. 4 (continuous state); "
        "frozen (derivative 0) and unused when tau_v = 0, where x_v = K_v*u", "m",
        kind="state"),
    Var("der(x)", "local", "dx/dt (eq. 1)", "m/s", kind="calculated", derivative="x"),
    Var("der(v)", "local", "dv/dt (eq. 1)", "m/s2", kind="calculated", derivative="v"),
    Var("der(P_L)", "local", "dP_L/dt (eq. 2)", "Pa/s", kind="calculated", derivative="P_L"),
    Var("der(x_v_state)", "local", "dx_v/dt (eq. 4); 0 when tau_v = 0", "m/s",
        kind="calculated", derivative="x_v_state"),
)

_PLANT_DEFAULTS = PlantParameters()
_PLANT_NAMES = tuple(_interface.PLANT_PARAMETER_TEXT)


def _spec(spec: _interface.ParameterSpec) -> Var:
    """A parameter variable from its shared declaration (:mod:`.interface`)."""
    return _param(spec.name, spec.start, spec.unit, spec.description, min=spec.min,
                  max=spec.max, integer=spec.integer)


def _plant_parameter_vars() -> Tuple[Var, ...]:
    return tuple(_spec(_interface.plant_parameter(name)) for name in _PLANT_NAMES)


_INITIAL_STATE_VARS = (
    _param("x0", 0.0, "m", "initial position x(t0)"),
    _param("v0", 0.0, "m/s", "initial velocity v(t0)"),
    _param("P_L0", 0.0, "Pa", "initial load pressure P_L(t0)"),
    _param("x_v0", 0.0, "m", "initial spool displacement x_v(t0) (used only if tau_v > 0)"),
)


class _Get:
    __slots__ = ("_values", "_name")

    def __init__(self, values: Dict[str, Any], name: str) -> None:
        self._values, self._name = values, name

    def __call__(self) -> Any:
        return self._values[self._name]


# --------------------------------------------------------------------------------------
# The shared base class


class _Model(Fmi3SlaveBase, ModelExchange):
    """Variables, model description, initialization, states and errors of both FMUs.

    Subclasses set MODEL_NAME, DESCRIPTION, VARIABLES, DEFAULT_EXPERIMENT and implement
    :meth:`_setup` (validate parameters, raise ParameterError) and :meth:`_evaluate`
    (every calculated variable from time, states, inputs and parameters).
    """

    MODEL_NAME: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""
    VARIABLES: ClassVar[Tuple[Var, ...]] = ()
    DEFAULT_EXPERIMENT: ClassVar[DefaultExperiment] = DefaultExperiment(0.0, 1.0, None, 1e-8)
    CO_SIMULATION: ClassVar[bool] = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.modelName = self.MODEL_NAME
        self.description = self.DESCRIPTION
        self.author = "ehss-fmi"
        self.license = "MIT"
        self.default_experiment = self.DEFAULT_EXPERIMENT
        self._hosted = "logger" in kwargs  # the binary passes the host's logger
        self._aborting = False
        self.time = 0.0
        self._values: Dict[str, Any] = {}
        self._calculated: Dict[str, float] = {}
        self._specs: Dict[str, Var] = {}
        self._state: List[float] = [0.0, 0.0, 0.0, 0.0]
        self._initialized = False
        self._cache_key: Any = None
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="simulation time", getter=self._get_time),
                               nested=False)
        for spec in self.VARIABLES:
            self._specs[spec.name] = spec
            if spec.kind == "value":
                self._values[spec.name] = spec.start
                getter = _Get(self._values, spec.name)
                setter = self._setter(spec)
            elif spec.kind == "state":
                getter = self._state_getter(STATE_NAMES.index(spec.name))
                setter = self._refuse(spec.name)
            else:
                getter = self._calculated_getter(spec.name)
                setter = self._refuse(spec.name)
            kind = Int32 if spec.integer else Float64
            self.register_variable(kind(spec.name, description=spec.description,
                                        getter=getter, setter=setter), nested=False)

    # --- pieces provided by the models ---------------------------------------------------

    def _setup(self) -> None:
        """Validate the parameters (raise ParameterError) and prepare the evaluation."""
        raise NotImplementedError

    def _evaluate(self) -> Dict[str, float]:
        """Every calculated variable (outputs and der(...)) at the current point."""
        raise NotImplementedError

    def _initial_state(self) -> List[float]:
        v = self._values
        return [float(v["x0"]), float(v["v0"]), float(v["P_L0"]), float(v["x_v0"])]

    # --- getters and setters ---------------------------------------------------------

    def _get_time(self) -> float:
        return self.time

    def _state_getter(self, i: int):
        state = self._state

        def get() -> float:
            return state[i] if self._initialized else self._initial_state()[i]
        return get

    def _calculated_getter(self, name: str):
        def get() -> float:
            return self._current()[name]
        return get

    def _setter(self, spec: Var):
        values = self._values

        def set_(value: Any) -> None:
            if self._initialized and spec.causality == "parameter":
                self._log(Fmi3Status.error, f"{spec.name} is a fixed parameter (set before "
                                            f"initialization only); kept {values[spec.name]!r}")
                return
            values[spec.name] = int(value) if spec.integer else float(value)
        return set_

    def _refuse(self, name: str):
        def set_(value: Any) -> None:
            self._log(Fmi3Status.error, f"{name} is calculated by the model and cannot be "
                                        f"set (use fmi3SetContinuousStates for states)")
        return set_

    def _current(self) -> Dict[str, float]:
        key = (self.time, tuple(self._state), tuple(self._values.values()), self._initialized)
        if key != self._cache_key:
            if not self._initialized:
                # In initialization mode the outputs follow the parameters set so far.
                saved = list(self._state)
                self._state[:] = self._initial_state()
                try:
                    self._setup()
                    self._calculated = self._evaluate()
                except (ParameterError, ValueError, ArithmeticError) as error:
                    self._log(Fmi3Status.warning, f"outputs not computable yet ({error})")
                    self._calculated = {s.name: math.nan for s in self.VARIABLES
                                        if s.kind == "calculated"}
                finally:
                    self._state[:] = saved
            else:
                self._calculated = self._evaluate()
            self._cache_key = key
        return self._calculated

    # --- logging and errors ------------------------------------------------------------

    def _log(self, status: Fmi3Status, message: str) -> None:
        # The binary passes the message to the host's logger unchanged; keep it printable.
        self.log(f"{self.MODEL_NAME}: {message}", status)

    def _fail(self, error: Exception) -> None:
        """Log an fmi3Error message, then raise (the binary turns it into fmi3Fatal).

        pythonfmu3 0.3.4 releases the instance, its class and its log queue when it
        catches the exception, and again in fmi3FreeInstance: take one extra reference to
        each first so that the host survives the later free (the instance then leaks).
        """
        if isinstance(error, ParameterError):
            text = (f"invalid parameter {error.name} = {error.value!r}: {error.requirement}; "
                    "initialization rejected")
        else:
            text = str(error)
        self._log(Fmi3Status.error, text)
        if self._hosted and not self._aborting:
            self._aborting = True
            import ctypes

            for obj in (self, type(self), self.log_queue):
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
        raise error

    def _check_values(self) -> None:
        for spec in self.VARIABLES:
            if spec.kind != "value":
                continue
            value = self._values[spec.name]
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ParameterError(spec.name, value, "must be a finite number")
            if spec.causality == "parameter":
                if spec.min is not None and value < spec.min:
                    raise ParameterError(spec.name, value, f"must be >= {_fmt(spec.min)}")
                if spec.max is not None and value > spec.max:
                    raise ParameterError(spec.name, value, f"must be <= {_fmt(spec.max)}")

    # --- FMI callbacks ------------------------------------------------------------------

    def enter_initialization_mode(self) -> None:
        self._cache_key = None

    def exit_initialization_mode(self) -> None:
        try:
            self._setup()  # the physics core's own checks name the parameter
            self._check_values()  # declared bounds and finiteness, as a backstop
        except ParameterError as error:
            self._fail(error)
        self._state[:] = self._initial_state()
        self._initialized = True
        self._cache_key = None
        self._on_event()

    def _on_event(self) -> Fmi3UpdateDiscreteStatesResult:
        return Fmi3UpdateDiscreteStatesResult()

    def update_discrete_states(self) -> Fmi3UpdateDiscreteStatesResult:
        return self._on_event()

    def set_time(self, time: float) -> None:
        self.time = time

    def get_number_of_continuous_states(self) -> int:
        return len(STATE_NAMES)

    def get_continuous_states(self) -> List[float]:
        return list(self._state)

    def set_continuous_states(self, values: List[float]) -> None:
        self._state[:] = [float(v) for v in values]

    def get_continuous_state_derivatives(self) -> List[float]:
        current = self._current()
        return [current[f"der({name})"] for name in STATE_NAMES]

    def get_nominals_of_continuous_states(self, size: int) -> List[float]:
        # Scales of the error test (absolute tolerance = relative tolerance * nominal):
        # the physics integrator's own nominal magnitudes.
        p = getattr(self, "_p", None) or _PLANT_DEFAULTS
        return list(_plant.PlantIntegrator(p).nominal)[:size]

    def get_number_of_event_indicators(self) -> int:
        return 0

    def get_event_indicators(self) -> List[float]:
        return []

    def terminate(self) -> None:
        pass

    # --- FMU state (JSON) --------------------------------------------------------------

    def _internal_state(self) -> Dict[str, Any]:
        return {}

    def _restore_internal_state(self, state: Dict[str, Any]) -> None:
        pass

    def _get_fmu_state(self) -> Dict[str, Any]:
        return {"model": self.MODEL_NAME, "time": self.time, "values": dict(self._values),
                "state": list(self._state), "initialized": self._initialized,
                "internal": self._internal_state()}

    def _set_fmu_state(self, state: Dict[str, Any]) -> None:
        if not (isinstance(state, dict) and state.get("model") == self.MODEL_NAME):
            self._log(Fmi3Status.error, "FMU state of another model ignored")
            return
        self._values.update(state["values"])
        self.time = state["time"]
        self._state[:] = state["state"]
        self._initialized = state["initialized"]
        if self._initialized:
            self._setup()
        self._restore_internal_state(state["internal"])
        self._cache_key = None

    _fmu_state_to_bytes = staticmethod(_interface.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(_interface.state_from_bytes)

    # --- model description ------------------------------------------------------------

    @classmethod
    def instantiation_token(cls) -> str:
        """uuid5 of the bundle package name (which carries the source hash) and the model."""
        package = __name__.split(".")[0]
        return "{" + str(uuid.uuid5(INSTANTIATION_TOKEN_NAMESPACE,
                                    f"{package}/{cls.MODEL_NAME}")) + "}"

    generation_tool: ClassVar[str] = "ehss-fmi (pythonfmu3 0.3.4)"

    def to_xml(self, model_options: Optional[Dict[str, Any]] = None) -> ET.Element:
        """The complete FMI 3.0 modelDescription (reproducible: no date, fixed token)."""
        root = ET.Element("fmiModelDescription", {
            "fmiVersion": "3.0",
            "modelName": self.MODEL_NAME,
            "instantiationToken": self.instantiation_token(),
            "description": self.DESCRIPTION,
            "author": self.author,
            "license": self.license,
            "generationTool": self.generation_tool,
            "variableNamingConvention": "structured",
        })
        common = {
            "modelIdentifier": self.MODEL_NAME,
            "needsExecutionTool": False,
            "canBeInstantiatedOnlyOncePerProcess": False,
            "canGetAndSetFMUState": True,
            "canSerializeFMUState": True,
            "providesDirectionalDerivatives": False,
            "providesAdjointDerivatives": False,
        }
        common.update(model_options or {})

        def attrs(d: Dict[str, Any]) -> Dict[str, str]:
            return {k: (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in d.items()}

        ET.SubElement(root, "ModelExchange", attrs({**common, "needsCompletedIntegratorStep": False}))
        if self.CO_SIMULATION:
            ET.SubElement(root, "CoSimulation", attrs({
                **common, "canHandleVariableCommunicationStepSize": True,
                "maxOutputDerivativeOrder": 0, "hasEventMode": False}))

        units = ET.SubElement(root, "UnitDefinitions")
        for name in sorted({s.unit for s in self.VARIABLES if s.unit is not None} | {"s"}):
            unit = ET.SubElement(units, "Unit", {"name": name})
            exponents = UNITS[name]
            if exponents is not None:
                ET.SubElement(unit, "BaseUnit", {
                    k: str(exponents[k]) for k in _BASE_UNIT_ORDER if exponents.get(k)})

        categories = ET.SubElement(root, "LogCategories")
        for category, text in self.log_categories.items():
            ET.SubElement(categories, "Category", {"name": category, "description": text})

        ex = self.default_experiment
        ET.SubElement(root, "DefaultExperiment", {
            k: _fmt(v) for k, v in (("startTime", ex.start_time), ("stopTime", ex.stop_time),
                                    ("stepSize", ex.step_size), ("tolerance", ex.tolerance))
            if v is not None})

        variables = ET.SubElement(root, "ModelVariables")
        vr = {var.name: var.value_reference for var in self.vars.values()}
        ET.SubElement(variables, "Float64", {
            "name": "time", "valueReference": str(vr["time"]), "causality": "independent",
            "variability": "continuous", "description": "simulation time", "unit": "s"})
        for spec in self.VARIABLES:
            a = {"name": spec.name, "valueReference": str(vr[spec.name]),
                 "description": spec.description, "causality": spec.causality}
            if spec.causality == "parameter":
                a["variability"] = "fixed"
                a["initial"] = "exact"
            elif spec.integer:
                a["variability"] = "discrete"
            else:
                a["variability"] = "continuous"
            if spec.kind in ("state", "calculated"):
                a["initial"] = "calculated"
            if spec.unit is not None and not spec.integer:
                a["unit"] = spec.unit
            if spec.min is not None:
                a["min"] = _fmt(spec.min)
            if spec.max is not None:
                a["max"] = _fmt(spec.max)
            if spec.kind == "value":
                a["start"] = _fmt(self._values[spec.name])
            if spec.derivative is not None:
                a["derivative"] = str(vr[spec.derivative])
            ET.SubElement(variables, "Int32" if spec.integer else "Float64", a)

        structure = ET.SubElement(root, "ModelStructure")
        for spec in self.VARIABLES:
            if spec.causality == "output":
                ET.SubElement(structure, "Output", {"valueReference": str(vr[spec.name])})
        for name in STATE_NAMES:
            ET.SubElement(structure, "ContinuousStateDerivative",
                          {"valueReference": str(vr[f"der({name})"])})
        unknowns = sorted(vr[s.name] for s in self.VARIABLES if s.kind in ("state", "calculated"))
        for ref in unknowns:
            ET.SubElement(structure, "InitialUnknown", {"valueReference": str(ref)})
        return root


# --------------------------------------------------------------------------------------
# The plant


class EhssPlant(_Model, CoSimulation):
    """The valve-controlled cylinder of eqs. 1-5: model exchange (derivatives from
    :func:`physics.plant.derivatives`) and co-simulation (:class:`physics.plant.PlantIntegrator`)."""

    MODEL_NAME = "EhssPlant"
    DESCRIPTION = ("Electro-hydraulic servo system: valve-controlled cylinder with a load "
                   "mass (eqs. 1-5 of 'Sliding Mode Control for Electro-Hydraulic Servo "
                   "System', Table 1 in SI units), FMI 3.0. Model exchange: four continuous "
                   "states x, v, P_L, x_v_state. Co-simulation: inputs held over each "
                   "communication step, error-controlled Dormand-Prince 5(4). "
                   "Needs a CPython 3 runtime in the host process.")
    CO_SIMULATION = True
    DEFAULT_EXPERIMENT = DefaultExperiment(start_time=0.0, stop_time=0.5, step_size=1e-4,
                                           tolerance=1e-8)
    VARIABLES = (
        _input("u", "A", "valve current u"),
        _input("F_ext", "N", "external force on the load (disturbance; not in the paper)"),
    ) + _STATE_VARS[:3] + (
        _output("a", "m/s2", "load acceleration a = dv/dt (eq. 1)"),
        _output("F_L", "N", "load force F_L = Omega*P_L"),
        _output("Q_L", "m3/s", "load flow Q_L (eq. 3)"),
        _output("x_v", "m", "servo-valve spool displacement x_v (eq. 4, or K_v*u if tau_v = 0)"),
    ) + _STATE_VARS[3:] + _plant_parameter_vars() + _INITIAL_STATE_VARS + (
        _param("rtol", 1e-10, None, "co-simulation only: relative error tolerance of the plant "
               "integrator per substep, in (0, 1)", min=0.0, max=1.0),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._p = _PLANT_DEFAULTS
        self._integrator: Optional[_plant.PlantIntegrator] = None

    def _setup(self) -> None:
        v = self._values
        self._p = _PLANT_DEFAULTS.replace(**{n: v[n] for n in _PLANT_NAMES}).validate()
        rtol = v["rtol"]
        if not 0.0 < rtol < 1.0:
            raise ParameterError("rtol", rtol, "must be in (0, 1)")
        if self._integrator is None or self._integrator.p != self._p \
                or self._integrator.rtol != rtol:
            self._integrator = _plant.PlantIntegrator(self._p, rtol)

    def _evaluate(self) -> Dict[str, float]:
        p, v = self._p, self._values
        state = _plant.PlantState(*self._state)
        d = _plant.derivatives(p, state, v["u"], v["F_ext"])
        out = _plant.outputs(p, state, v["u"], v["F_ext"])._asdict()
        out.update({f"der({n})": value for n, value in zip(STATE_NAMES, d)})
        return out

    def do_step(self, current_time: float, step_size: float) -> Fmi3StepResult:
        if not self._initialized:
            self._log(Fmi3Status.error, "do_step before exit_initialization_mode")
            return Fmi3StepResult(status=Fmi3Status.error)
        v = self._values
        try:
            new = self._integrator.advance(_plant.PlantState(*self._state), v["u"], v["F_ext"],
                                           step_size)
        except (ValueError, ArithmeticError) as error:
            self._log(Fmi3Status.error, f"step from t = {current_time!r} s over "
                                        f"h = {step_size!r} s failed: {error}")
            return Fmi3StepResult(status=Fmi3Status.error)
        self._state[:] = list(new)
        self.time = current_time + step_size
        return Fmi3StepResult(status=Fmi3Status.ok)

    def _internal_state(self) -> Dict[str, Any]:
        return {"step_hint": self._integrator.step_hint if self._integrator else 0.0}

    def _restore_internal_state(self, state: Dict[str, Any]) -> None:
        if self._integrator is not None:
            self._integrator.step_hint = state["step_hint"]


# --------------------------------------------------------------------------------------
# The closed loop

N_BREAKPOINTS = _interface.N_BREAKPOINTS
"""Breakpoint parameters t_1..t_8, x_1..x_8 of the piecewise-constant profile."""

_SMOOTHING_TEXT = ", ".join(f"{s.value} = {s.name}" for s in Smoothing)
_SMC_DEFAULTS = SmcParameters()
_ACCELERATION_TEXT = ", ".join(f"{s.value} = {s.name}" for s in AccelerationSource)


def build_reference(v: Dict[str, Any]) -> Any:
    """The :mod:`physics.reference` profile described by the reference parameters."""
    return _reference.profile_from_parameters(v, N_BREAKPOINTS)


class EhssClosedLoop(_Model):
    """Plant (eqs. 1-5) + sliding-mode controller (eqs. 6-16, :func:`physics.smc.control`
    evaluated continuously) + reference, as one continuous-time model-exchange FMU."""

    MODEL_NAME = "EhssClosedLoop"
    DESCRIPTION = ("Electro-hydraulic servo system under sliding-mode position control, as "
                   "one continuous-time system (FMI 3.0 model exchange): plant eqs. 1-5, "
                   "controller eqs. 6-16 (corrected) evaluated in every derivative "
                   "evaluation, reference step / piecewise constant (time events) / smooth "
                   "step / sine. The controller knows the plant parameters except the mass "
                   "(it uses m_n). Needs a CPython 3 runtime in the host process.")
    DEFAULT_EXPERIMENT = DefaultExperiment(start_time=0.0, stop_time=1.5, tolerance=1e-8)
    VARIABLES = (
        _input("F_ext", "N", "external force on the load (disturbance, unknown to the "
                             "controller)"),
    ) + _STATE_VARS[:3] + (
        _output("a", "m/s2", "load acceleration a = dv/dt (eq. 1)"),
        _output("F_L", "N", "load force F_L = Omega*P_L"),
        _output("Q_L", "m3/s", "load flow Q_L (eq. 3)"),
        _output("x_v", "m", "servo-valve spool displacement x_v (eq. 4, or K_v*u if tau_v = 0)"),
        _output("u", "A", "valve current u (eq. 7), limited to u_max if u_max > 0"),
        _output("u_o", "A.sqrt(Pa)", "new control u_o = -Gamma_n - smoothed mu*sgn(s) (eq. 15)"),
        _output("s", "m/s2", "switching function s (eq. 8), acceleration per acceleration_source"),
        _output("e", "m", "position error e = x1 = x - x_d"),
        _output("e_dot", "m/s", "velocity error x2 = v - dx_d/dt"),
        _output("x_ref", "m", "desired position x_d(t)"),
        _output("v_ref", "m/s", "desired velocity dx_d/dt"),
    ) + _STATE_VARS[3:] + _plant_parameter_vars() + _INITIAL_STATE_VARS + tuple(
        _spec(spec) for spec in _interface.SMC_PARAMETERS + _interface.REFERENCE_PARAMETERS)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._p = _PLANT_DEFAULTS
        self._c = _SMC_DEFAULTS
        self._measured_acceleration = False
        self._reference: Any = None
        self._event_times: Tuple[float, ...] = ()
        self._latched_time: Optional[float] = None

    def _setup(self) -> None:
        v = self._values
        self._p = _PLANT_DEFAULTS.replace(**{n: v[n] for n in _PLANT_NAMES}).validate()
        try:
            smoothing = Smoothing(v["smoothing"])
        except ValueError:
            raise ParameterError("smoothing", v["smoothing"],
                                 f"must be one of {_SMOOTHING_TEXT}") from None
        self._c = SmcParameters(
            lambda_=v["lambda"], lambda_0=v["lambda_0"], m_n=v["m_n"], m_min=v["m_min"],
            m_max=v["m_max"], mu_0=v["mu_0"], smoothing=smoothing,
            smoothing_gain=v["smoothing_gain"], u_max=v["u_max"], nominal=self._p,
        ).validate()
        try:
            source = AccelerationSource(v["acceleration_source"])
        except ValueError:
            raise ParameterError("acceleration_source", v["acceleration_source"],
                                 f"must be one of {_ACCELERATION_TEXT}") from None
        self._measured_acceleration = source == AccelerationSource.MEASURED
        self._reference = build_reference(v)
        jumps = (isinstance(self._reference, _reference.PiecewiseConstant)
                 and self._reference.transition == 0.0)
        # Ideal jumps: the reference is piecewise constant, latched at events.
        self._event_times = self._reference.times if jumps else ()

    def _reference_sample(self) -> _reference.ReferenceSample:
        if self._event_times and self._latched_time is not None:
            return self._reference.sample(self._latched_time)
        return self._reference.sample(self.time)

    def _on_event(self) -> Fmi3UpdateDiscreteStatesResult:
        if not self._event_times:
            return Fmi3UpdateDiscreteStatesResult()
        self._latched_time = self.time
        self._cache_key = None
        i = bisect.bisect_right(self._event_times, self.time)
        if i < len(self._event_times):
            return Fmi3UpdateDiscreteStatesResult(nextEventTimeDefined=True,
                                                  nextEventTime=self._event_times[i])
        return Fmi3UpdateDiscreteStatesResult()

    def _evaluate(self) -> Dict[str, float]:
        p, F_ext = self._p, self._values["F_ext"]
        state = _plant.PlantState(*self._state)
        ref = self._reference_sample()
        # The acceleration (eq. 1) does not depend on u: "measuring" it is explicit.
        a = _plant.outputs(p, state, 0.0, F_ext).a if self._measured_acceleration else None
        ctl = _smc.control(self._c, state.x, state.v, state.P_L, ref, a)
        d = _plant.derivatives(p, state, ctl.u, F_ext)
        out = _plant.outputs(p, state, ctl.u, F_ext)._asdict()
        out.update({f"der({n})": value for n, value in zip(STATE_NAMES, d)})
        out.update(u=ctl.u, u_o=ctl.u_o, s=ctl.s, e=ctl.e, e_dot=ctl.e_dot, x_ref=ref.x,
                   v_ref=ref.v)
        return out

    def _internal_state(self) -> Dict[str, Any]:
        return {"latched_time": self._latched_time}

    def _restore_internal_state(self, state: Dict[str, Any]) -> None:
        self._latched_time = state["latched_time"]


MODELS: Tuple[type, ...] = (EhssPlant, EhssClosedLoop)
"""The FMI 3.0 model classes, in the order the builder writes them."""
