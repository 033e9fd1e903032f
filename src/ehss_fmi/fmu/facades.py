"""PythonFMU 0.7 co-simulation slaves for the plant, the two controllers and the reference.

The facades only adapt the physics core (:mod:`..physics`) to FMI 2.0: they declare the
variables (units, bounds, descriptions, dependencies), hold the inputs, parameters and
internal state between calls, check communication points and inputs, and write a
complete modelDescription.xml. Every equation lives in the physics core.

This module is bundled into each FMU next to a copy of ``physics`` under a package whose
name carries a hash of the sources (see docs/fmus.md), so it may import only the standard
library, ``pythonfmu`` and ``..physics`` (relatively).

Error statuses (measured on the PythonFMU 0.7.0 binary, see docs/fmus.md):

- a ``do_step`` that returns False gives fmi2Discard; the facades return False, with an
  fmi2Error log message, for a communication-point mismatch, a non-finite input or step,
  and an integrator failure. The FMU's state is left at the last good communication point.
- a Python exception in any callback gives fmi2Fatal; the binary then releases the
  instance, its class and its log queue once too often (a second time in
  fmi2FreeInstance), which crashes the host after a few such cycles. The facades raise
  only in ``exit_initialization_mode`` (an invalid parameter) and balance that extra
  release first (:meth:`EhssSlave._abort`); every other callback traps its errors.
- log messages reach the host only if it instantiated the FMU with loggingOn = true.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from typing import Any, ClassVar, Dict, List, Optional, Sequence, Tuple

from pythonfmu import Fmi2Slave, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability

from . import interface as _interface
from . import runtime as _rt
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

STATE_FORMAT = 1
"""Version of the FMU-state dictionary; a state of another format is refused."""

TIME_EPSILON = 1e-9
"""Relative tolerance on currentCommunicationPoint against the FMU's own time."""


# --------------------------------------------------------------------------------------
# Units: name -> SI base-unit exponents (kg, m, s, A), or None when an exponent would
# be fractional (FMI 2.0 BaseUnit exponents are integers).

from .units import BASE_UNIT_ORDER as _BASE_UNIT_ORDER  # noqa: E402
from .units import UNITS  # noqa: E402


# --------------------------------------------------------------------------------------
# Variable declarations


@dataclasses.dataclass(frozen=True)
class Var:
    """Declaration of one FMU variable (SI units).

    Attributes:
        name: FMI name.
        causality: "parameter", "input" or "output" (an Fmi2Causality member name).
        description: text for the modelDescription.
        unit: a key of :data:`UNITS`, or None for a dimensionless or non-physical value.
        start: start value (parameters and inputs).
        min, max: inclusive bounds written to the modelDescription (None: unbounded).
        integer: an FMI Integer (else Real).
        depends_on: outputs only: the inputs the output depends on directly
            (ModelStructure/Outputs).
        initial_depends_on: outputs only: the inputs and parameters the output depends
            on at initialization (ModelStructure/InitialUnknowns); None: ``depends_on``
            plus every parameter.
    """

    name: str
    causality: Fmi2Causality
    description: str
    unit: Optional[str] = None
    start: Optional[float] = None
    min: Optional[float] = None
    max: Optional[float] = None
    integer: bool = False
    depends_on: Tuple[str, ...] = ()
    initial_depends_on: Optional[Tuple[str, ...]] = None


def _param(name: str, start: float, unit: Optional[str], description: str, *,
           min: Optional[float] = None, max: Optional[float] = None, integer: bool = False) -> Var:
    return Var(name, Fmi2Causality.parameter, description, unit, start, min, max, integer)


def _input(name: str, unit: str, description: str, start: float = 0.0) -> Var:
    return Var(name, Fmi2Causality.input, description, unit, start)


def _output(name: str, unit: str, description: str, depends_on: Sequence[str] = (),
            initial_depends_on: Optional[Sequence[str]] = None) -> Var:
    return Var(name, Fmi2Causality.output, description, unit, depends_on=tuple(depends_on),
               initial_depends_on=None if initial_depends_on is None else tuple(initial_depends_on))


def _fmt(value: float) -> str:
    """Shortest text that reads back as the same float (or the integer)."""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# --------------------------------------------------------------------------------------
# The shared base class


class EhssSlave(Fmi2Slave):
    """Base of the four slaves: variables, model description, time, state, errors.

    Subclasses set :attr:`VARIABLES` and implement :meth:`_initialize`,
    :meth:`_compute_outputs`, :meth:`_advance`, :meth:`_internal_state` and
    :meth:`_restore_internal_state`.
    """

    MODEL_NAME: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""
    VARIABLES: ClassVar[Tuple[Var, ...]] = ()

    AUTHOR: ClassVar[str] = "ehss-fmi contributors"
    LICENSE: ClassVar[str] = "MIT"
    DEFAULT_EXPERIMENT: ClassVar[DefaultExperiment] = DefaultExperiment(
        start_time=0.0, stop_time=1.5, step_size=1e-4)
    """1.5 s is the paper's horizon; 1e-4 s a communication step at which the sampled
    SMC loop still slides (docs/model.md)."""

    generation_tool: ClassVar[str] = "PythonFMU 0.7.0 (ehss-fmi)"
    """Written as generationTool; the builder overrides it with the exact versions."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.modelName = self.MODEL_NAME
        self.default_experiment = self.DEFAULT_EXPERIMENT
        # Inside an FMU the PythonFMU binary passes the host's logger callback; a plain
        # Python instantiation (tests, the builder) does not.
        self._hosted = "logger" in kwargs
        self.generation_date_and_time: Optional[str] = None
        self._values: Dict[str, float] = {}
        self._specs: Dict[str, Var] = {}
        for spec in self.VARIABLES:
            self._specs[spec.name] = spec
            self._values[spec.name] = spec.start if spec.start is not None else (
                0 if spec.integer else 0.0
            )
            kind = Integer if spec.integer else Real
            variability = (Fmi2Variability.fixed if spec.causality == Fmi2Causality.parameter
                           else (Fmi2Variability.discrete if spec.integer
                                 else Fmi2Variability.continuous))
            getter = self._values.__getitem__
            # pythonfmu calls getter() and setter(value): bind the name without a
            # reference to self (no reference cycle, so a freed instance is released at once).
            self.register_variable(
                kind(spec.name, causality=spec.causality, variability=variability,
                     description=spec.description,
                     getter=_Bound(getter, spec.name), setter=_Setter(self._values, spec.name)),
                nested=False,
            )
        self._time = 0.0
        self._initialized = False
        self._failure: Optional[str] = None
        self._outputs_stale = True
        # the side channel to the native loader that fronts this FMU (fmi2Error etc.)
        self._rt_channel = _rt.Channel.open(kwargs.get("resources"), self.MODEL_NAME,
                                            hosted=self._hosted)

    # --- the parts a model provides -----------------------------------------------------

    def _initialize(self) -> None:
        """Validate the parameters (raise ParameterError) and set up the internal state."""
        raise NotImplementedError

    def _compute_outputs(self) -> Dict[str, float]:
        """Outputs from the current inputs, parameters and state."""
        raise NotImplementedError

    def _advance(self, h: float) -> None:
        """Advance the internal state over a communication step of h seconds."""

    def _internal_state(self) -> Dict[str, Any]:
        """JSON-serializable internal state (beyond time and variable values)."""
        return {}

    def _restore_internal_state(self, state: Dict[str, Any]) -> None:
        """Inverse of :meth:`_internal_state`."""

    # --- helpers --------------------------------------------------------------------

    def _log(self, status: Fmi2Status, message: str) -> None:
        # The binary hands the message to the FMI logger as a printf format.
        self.log(f"{self.MODEL_NAME}: {message}".replace("%", "%%"), status)

    def value(self, name: str) -> float:
        """Current value of a variable by name."""
        return self._values[name]

    def _names(self, causality: Fmi2Causality) -> List[str]:
        return [s.name for s in self.VARIABLES if s.causality == causality]

    def _check_parameters_finite(self) -> None:
        for spec in self.VARIABLES:
            if spec.causality != Fmi2Causality.parameter:
                continue
            value = self._values[spec.name]
            if spec.integer:
                if not isinstance(value, int) or isinstance(value, bool):
                    raise ParameterError(spec.name, value, "must be an integer")
            elif not (_is_number(value) and math.isfinite(value)):
                raise ParameterError(spec.name, value, "must be a finite real number")

    def _check_parameter_bounds(self) -> None:
        for spec in self.VARIABLES:
            if spec.causality != Fmi2Causality.parameter:
                continue
            value = self._values[spec.name]
            if spec.min is not None and value < spec.min:
                raise ParameterError(spec.name, value, f"must be >= {_fmt(spec.min)}")
            if spec.max is not None and value > spec.max:
                raise ParameterError(spec.name, value, f"must be <= {_fmt(spec.max)}")

    def _nonfinite_inputs(self) -> List[str]:
        return [f"{n} = {self._values[n]!r}" for n in self._names(Fmi2Causality.input)
                if not math.isfinite(self._values[n])]

    def _abort(self, error: ParameterError) -> None:
        """Reject the initialization: fmi2Error through the native loader (see
        :mod:`.runtime`), naming the parameter and its value; every later step is refused."""
        self._failure = str(error)
        raise _rt.FmuStatusError(_rt.Status.ERROR, f"invalid parameter {error.name} = "
                                 f"{error.value!r}: {error.requirement}; initialization rejected")

    def _reject_step(self, message: str) -> bool:
        """End do_step with fmi2Discard and a message (the state stays where it was)."""
        self._rt_channel.report(self, _rt.Status.DISCARD, message)
        return False

    def _rt_log(self, status: "_rt.Status", message: str) -> None:
        """How :mod:`.runtime` logs without the loader (through PythonFMU's log queue)."""
        self._log(Fmi2Status(int(status)), message)

    # --- FMI callbacks ------------------------------------------------------------------

    @_rt.entry_point()
    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None) -> None:
        self._time = float(start_time)
        self._outputs_stale = True

    @_rt.entry_point()
    def enter_initialization_mode(self) -> None:
        self._outputs_stale = True

    @_rt.entry_point(raise_without_loader=True)
    def exit_initialization_mode(self) -> None:
        try:
            self._check_parameters_finite()
            self._initialize()  # the physics core's own checks name the parameter
            self._check_parameter_bounds()  # the declared min/max, as a backstop
        except ParameterError as error:
            self._abort(error)
        self._initialized = True
        self._outputs_stale = True

    @_rt.entry_point(fallback=False)
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._failure is not None:
            return self._reject_step(f"cannot step: {self._failure}")
        if not self._initialized:
            return self._reject_step("do_step before exit_initialization_mode")
        if not (math.isfinite(step_size) and step_size > 0.0 and math.isfinite(current_time)):
            return self._reject_step(f"do_step(t = {current_time!r}, h = {step_size!r}) "
                                     "rejected: t must be finite and h finite and > 0")
        tol = TIME_EPSILON * max(abs(self._time), abs(current_time), step_size)
        if abs(current_time - self._time) > tol:
            return self._reject_step(f"currentCommunicationPoint = {current_time!r} s but the "
                                     f"FMU is at t = {self._time!r} s; step rejected")
        bad = self._nonfinite_inputs()
        if bad:
            return self._reject_step(f"non-finite input {', '.join(bad)} at t = "
                                     f"{current_time!r} s; step rejected")
        try:
            self._advance(step_size)
        except (ValueError, ArithmeticError) as error:
            return self._reject_step(f"step from t = {current_time!r} s over "
                                     f"h = {step_size!r} s failed: {error}")
        self._time = current_time + step_size
        self._outputs_stale = True
        return True

    def _refresh_outputs(self) -> None:
        if not self._outputs_stale:
            return
        self._outputs_stale = False
        try:
            outputs = self._compute_outputs()
        except (ValueError, ArithmeticError, TypeError) as error:
            self._log(Fmi2Status.error, f"outputs not computable ({error}); set to NaN")
            outputs = {n: math.nan for n in self._names(Fmi2Causality.output)}
        self._values.update(outputs)

    @_rt.entry_point(fallback=lambda self, vrs: [math.nan] * len(vrs))
    def get_real(self, vrs: List[int]) -> List[float]:
        self._refresh_outputs()
        return super().get_real(vrs)

    @_rt.entry_point(fallback=lambda self, vrs: [0] * len(vrs))
    def get_integer(self, vrs: List[int]) -> List[int]:
        self._refresh_outputs()
        return super().get_integer(vrs)

    def _set(self, vrs: List[int], values: List[Any], setter) -> None:
        frozen = []
        if self._initialized:
            for vr in vrs:
                spec = self._specs[self.vars[vr].name]
                if spec.causality != Fmi2Causality.input:
                    frozen.append((spec.name, self._values[spec.name]))
        setter(vrs, values)
        for name, old in frozen:
            if self._values[name] != old:
                self._log(Fmi2Status.error, f"{name} is a fixed parameter (set before "
                                            f"initialization only); kept {old!r}")
                self._values[name] = old
        self._outputs_stale = True

    @_rt.entry_point()
    def set_real(self, vrs: List[int], values: List[float]) -> None:
        self._set(vrs, [float(v) for v in values], super().set_real)

    @_rt.entry_point()
    def set_integer(self, vrs: List[int], values: List[int]) -> None:
        self._set(vrs, [int(v) for v in values], super().set_integer)

    # --- FMU state --------------------------------------------------------------------

    @_rt.entry_point()
    def _get_fmu_state(self) -> Dict[str, Any]:
        return {
            "format": STATE_FORMAT,
            "model": self.MODEL_NAME,
            "time": self._time,
            "initialized": self._initialized,
            "failure": self._failure,
            "values": dict(self._values),
            "internal": self._internal_state(),
        }

    @_rt.entry_point()
    def _set_fmu_state(self, state: Dict[str, Any]) -> None:
        if not (isinstance(state, dict) and state.get("format") == STATE_FORMAT
                and state.get("model") == self.MODEL_NAME):
            raise _rt.FmuStatusError(_rt.Status.ERROR, "FMU state of another model or format "
                                                       "refused")
        self._values.update(state["values"])
        self._time = state["time"]
        self._initialized = state["initialized"]
        self._failure = state["failure"]
        if self._initialized and self._failure is None:
            try:
                self._initialize()
            except ParameterError as error:
                self._failure = str(error)
        self._restore_internal_state(state["internal"])
        self._outputs_stale = True

    _fmu_state_to_bytes = staticmethod(_interface.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(_interface.state_from_bytes)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # bytes that are not a state of this model decode to None: fmi2Error in the loader
        cls._fmu_state_from_bytes = staticmethod(_rt.state_decoder(
            _interface.state_from_bytes, cls.MODEL_NAME, STATE_FORMAT))

    # --- model description ------------------------------------------------------------

    def to_xml(self, model_options: Optional[Dict[str, Any]] = None) -> ET.Element:
        """The complete modelDescription: units, bounds, dependencies, DefaultExperiment.

        ``model_options`` override CoSimulation attributes (FMI names, bool values).
        """
        attrib = {
            "fmiVersion": "2.0",
            "modelName": self.MODEL_NAME,
            "guid": str(self.guid),
            "description": self.DESCRIPTION,
            "author": self.AUTHOR,
            "version": self.version,
            "license": self.LICENSE,
            "generationTool": self.generation_tool,
            "generationDateAndTime": self.generation_date_and_time,
            "variableNamingConvention": "structured",
            "numberOfEventIndicators": "0",
        }
        root = ET.Element("fmiModelDescription",
                          {k: v for k, v in attrib.items() if v})

        options: Dict[str, Any] = {
            "modelIdentifier": self.MODEL_NAME,
            "needsExecutionTool": False,
            "canHandleVariableCommunicationStepSize": True,
            "canInterpolateInputs": False,
            "maxOutputDerivativeOrder": 0,
            "canRunAsynchronuously": False,
            "canBeInstantiatedOnlyOncePerProcess": False,
            "canNotUseMemoryManagementFunctions": True,
            "canGetAndSetFMUstate": True,
            "canSerializeFMUstate": True,
            "providesDirectionalDerivative": False,
        }
        options.update(model_options or {})
        ET.SubElement(root, "CoSimulation", {
            k: (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in options.items()
        })

        used = sorted({s.unit for s in self.VARIABLES if s.unit is not None})
        units = ET.SubElement(root, "UnitDefinitions")
        for name in used:
            unit = ET.SubElement(units, "Unit", {"name": name})
            exponents = UNITS[name]
            if exponents is not None:
                ET.SubElement(unit, "BaseUnit", {
                    k: str(exponents[k]) for k in _BASE_UNIT_ORDER if exponents.get(k)
                })

        categories = ET.SubElement(root, "LogCategories")
        for category, text in self.log_categories.items():
            ET.SubElement(categories, "Category", {"name": category, "description": text})

        ex = self.default_experiment
        ET.SubElement(root, "DefaultExperiment", {
            k: _fmt(v) for k, v in (("startTime", ex.start_time), ("stopTime", ex.stop_time),
                                    ("stepSize", ex.step_size), ("tolerance", ex.tolerance))
            if v is not None
        })

        variables = ET.SubElement(root, "ModelVariables")
        index = {}
        for i, var in enumerate(self.vars.values()):
            spec = self._specs[var.name]
            index[spec.name] = i + 1
            sv = {
                "name": spec.name,
                "valueReference": str(var.value_reference),
                "description": spec.description,
                "causality": spec.causality.name,
                "variability": var.variability.name,
            }
            if spec.causality == Fmi2Causality.parameter:
                sv["initial"] = "exact"
            elif spec.causality == Fmi2Causality.output:
                sv["initial"] = "calculated"
            node = ET.SubElement(variables, "ScalarVariable", sv)
            typed: Dict[str, str] = {}
            if spec.unit is not None and not spec.integer:
                typed["unit"] = spec.unit
            if spec.min is not None:
                typed["min"] = _fmt(spec.min)
            if spec.max is not None:
                typed["max"] = _fmt(spec.max)
            if spec.causality != Fmi2Causality.output:
                typed["start"] = _fmt(self._values[spec.name])
            ET.SubElement(node, "Integer" if spec.integer else "Real", typed)

        structure = ET.SubElement(root, "ModelStructure")
        outputs = [s for s in self.VARIABLES if s.causality == Fmi2Causality.output]
        parameters = self._names(Fmi2Causality.parameter)
        if outputs:
            node = ET.SubElement(structure, "Outputs")
            for spec in outputs:
                ET.SubElement(node, "Unknown", {
                    "index": str(index[spec.name]),
                    "dependencies": " ".join(str(index[d]) for d in spec.depends_on),
                })
            node = ET.SubElement(structure, "InitialUnknowns")
            for spec in sorted(outputs, key=lambda s: index[s.name]):
                deps = (spec.initial_depends_on if spec.initial_depends_on is not None
                        else spec.depends_on + tuple(parameters))
                ET.SubElement(node, "Unknown", {
                    "index": str(index[spec.name]),
                    "dependencies": " ".join(str(i) for i in sorted(index[d] for d in deps)),
                })
        return root


class _Bound:
    """getter() -> values[name], without a reference to the slave."""

    __slots__ = ("_get", "_name")

    def __init__(self, get, name: str) -> None:
        self._get = get
        self._name = name

    def __call__(self) -> Any:
        return self._get(self._name)


class _Setter:
    """setter(value): values[name] = value, without a reference to the slave."""

    __slots__ = ("_values", "_name")

    def __init__(self, values: Dict[str, Any], name: str) -> None:
        self._values = values
        self._name = name

    def __call__(self, value: Any) -> None:
        self._values[self._name] = value


# --------------------------------------------------------------------------------------
# Shared parameter declarations

_PLANT_DEFAULTS = PlantParameters()

def _spec(spec: _interface.ParameterSpec) -> Var:
    """A parameter variable from its shared declaration (:mod:`.interface`). FMI bounds are
    inclusive: "> 0" is written as min = 0 and checked at initialization."""
    return _param(spec.name, spec.start, spec.unit, spec.description, min=spec.min,
                  max=spec.max, integer=spec.integer)


def _plant_parameter_vars(names: Sequence[str], prefix: str = "") -> Tuple[Var, ...]:
    return tuple(_spec(_interface.plant_parameter(name, prefix)) for name in names)


def _plant_parameters(values: Dict[str, float], names: Sequence[str],
                      base: PlantParameters) -> PlantParameters:
    return base.replace(**{n: float(values[n]) for n in names})


# --------------------------------------------------------------------------------------
# The plant

_PLANT_NAMES = tuple(_interface.PLANT_PARAMETER_TEXT)
_INITIAL_STATE = _plant.PlantState()


class EhssPlant(EhssSlave):
    """The valve-controlled cylinder of eqs. 1-5, integrated over each communication step
    by :class:`physics.plant.PlantIntegrator` with u and F_ext held."""

    MODEL_NAME = "EhssPlant"
    DESCRIPTION = ("Electro-hydraulic servo system: valve-controlled cylinder with a load "
                   "mass (eqs. 1-5 of 'Sliding Mode Control for Electro-Hydraulic Servo "
                   "System', Table 1 in SI units). Inputs held over each communication step "
                   "and integrated with an error-controlled Dormand-Prince 5(4) method. "
                   "Needs a CPython 3 runtime in the host process.")
    VARIABLES = (
        _input("u", "A", "valve current u"),
        _input("F_ext", "N", "external force on the load (disturbance; not in the paper)"),
        _output("x", "m", "load position x", (), ("x0",)),
        _output("v", "m/s", "load velocity v = dx/dt", (), ("v0",)),
        _output("a", "m/s2", "load acceleration a = dv/dt (eq. 1)", ("F_ext",),
                ("F_ext", "x0", "v0", "P_L0", "m", "b", "k", "Omega")),
        _output("P_L", "Pa", "load pressure P_L", (), ("P_L0",)),
        _output("F_L", "N", "load force F_L = Omega*P_L", (), ("P_L0", "Omega")),
        _output("Q_L", "m3/s", "load flow Q_L (eq. 3)", ("u",),
                ("u", "P_L0", "x_v0", "Cd_w_sqrt_rho", "P_s", "K_v", "tau_v")),
        _output("x_v", "m", "servo-valve spool displacement x_v (eq. 4, or K_v*u if tau_v = 0)",
                ("u",), ("u", "x_v0", "K_v", "tau_v")),
    ) + _plant_parameter_vars(_PLANT_NAMES) + (
        _param("x0", _INITIAL_STATE.x, "m", "initial position x(t0)"),
        _param("v0", _INITIAL_STATE.v, "m/s", "initial velocity v(t0)"),
        _param("P_L0", _INITIAL_STATE.P_L, "Pa", "initial load pressure P_L(t0)"),
        _param("x_v0", _INITIAL_STATE.x_v, "m",
               "initial spool displacement x_v(t0) (used only if tau_v > 0)"),
        _param("rtol", 1e-10, None,
               "relative error tolerance of the plant integrator per substep, in (0, 1)",
               min=0.0, max=1.0),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._p = _PLANT_DEFAULTS
        self._state = _INITIAL_STATE
        self._integrator: Optional[_plant.PlantIntegrator] = None

    def _initial_state(self) -> _plant.PlantState:
        v = self._values
        return _plant.PlantState(float(v["x0"]), float(v["v0"]), float(v["P_L0"]), float(v["x_v0"]))

    def _initialize(self) -> None:
        self._p = _plant_parameters(self._values, _PLANT_NAMES, _PLANT_DEFAULTS).validate()
        rtol = self._values["rtol"]
        if not 0.0 < rtol < 1.0:
            raise ParameterError("rtol", rtol, "must be in (0, 1)")
        self._integrator = _plant.PlantIntegrator(self._p, rtol)
        self._state = self._initial_state()

    def _compute_outputs(self) -> Dict[str, float]:
        if self._initialized:
            p, state = self._p, self._state
        else:
            p = _plant_parameters(self._values, _PLANT_NAMES, _PLANT_DEFAULTS)
            state = self._initial_state()
        return _plant.outputs(p, state, self._values["u"], self._values["F_ext"])._asdict()

    def _advance(self, h: float) -> None:
        self._state = self._integrator.advance(self._state, self._values["u"],
                                               self._values["F_ext"], h)

    def _internal_state(self) -> Dict[str, Any]:
        if self._integrator is None:
            return {"state": list(self._state), "step_hint": 0.0}
        return {"state": list(self._state), "step_hint": self._integrator.step_hint,
                "steps_accepted": self._integrator.steps_accepted,
                "steps_rejected": self._integrator.steps_rejected}

    def _restore_internal_state(self, state: Dict[str, Any]) -> None:
        self._state = _plant.PlantState(*state["state"])
        if self._integrator is not None:
            self._integrator.step_hint = state["step_hint"]
            self._integrator.steps_accepted = state.get("steps_accepted", 0)
            self._integrator.steps_rejected = state.get("steps_rejected", 0)


# --------------------------------------------------------------------------------------
# The sliding-mode controller

_SMC_DEFAULTS = SmcParameters()
_SMC_NOMINAL_NAMES = tuple(n for n in _PLANT_NAMES if n not in ("m", "tau_v"))
_SMC_INPUTS = ("x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref", "j_ref")
_ACCELERATION_TEXT = ", ".join(f"{s.value} = {s.name}" for s in AccelerationSource)


class SmcController(EhssSlave):
    """The sliding-mode controller of eqs. 6-16 (corrected), evaluated by
    :func:`physics.smc.control` from the inputs currently set (direct feedthrough)."""

    MODEL_NAME = "SmcController"
    DESCRIPTION = ("Sliding-mode position controller for the electro-hydraulic servo system "
                   "(eqs. 6-16 of the paper, with the corrections of docs/model.md). "
                   "Stateless: outputs follow the current inputs (direct feedthrough). "
                   "Needs a CPython 3 runtime in the host process.")
    VARIABLES = (
        _input("x", "m", "measured load position x"),
        _input("v", "m/s", "measured load velocity v"),
        _input("P_L", "Pa", "measured load pressure P_L (x3)"),
        _input("a", "m/s2", "measured load acceleration (used by s if acceleration_source = "
                            "MEASURED)"),
        _input("x_ref", "m", "desired position x_d"),
        _input("v_ref", "m/s", "desired velocity dx_d/dt"),
        _input("a_ref", "m/s2", "desired acceleration d2x_d/dt2"),
        _input("j_ref", "m/s3", "desired jerk d3x_d/dt3"),
        _output("u", "A", "valve current u (eq. 7), limited to u_max if u_max > 0", _SMC_INPUTS),
        _output("s", "m/s2", "switching function s (eq. 8), with the measured acceleration a "
                             "or eq. 1 at the nominal mass m_n (acceleration_source)",
                ("x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref")),
        _output("u_o", "A.sqrt(Pa)", "new control u_o = -Gamma_n - smoothed mu*sgn(s) (eq. 15)",
                _SMC_INPUTS),
        _output("e", "m", "position error e = x1 = x - x_d", ("x", "x_ref")),
        _output("e_dot", "m/s", "velocity error x2 = v - dx_d/dt", ("v", "v_ref")),
        _output("mu", "A.sqrt(Pa)", "switching gain mu = mu_0 + bound on |Delta Gamma| (eq. 16)",
                ("x", "v", "P_L", "v_ref", "a_ref", "j_ref")),
        _output("gamma_n", "A.sqrt(Pa)", "nominal equivalent control Gamma_n (eq. 13)",
                ("x", "v", "P_L", "v_ref", "a_ref", "j_ref")),
    ) + tuple(_spec(spec) for spec in _interface.SMC_PARAMETERS) + _plant_parameter_vars(
        _SMC_NOMINAL_NAMES, "controller's nominal ")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._c = _SMC_DEFAULTS
        self._source = AccelerationSource.NOMINAL_MODEL

    def _parameters(self) -> SmcParameters:
        v = self._values
        return SmcParameters(
            lambda_=float(v["lambda"]), lambda_0=float(v["lambda_0"]), m_n=float(v["m_n"]),
            m_min=float(v["m_min"]), m_max=float(v["m_max"]), mu_0=float(v["mu_0"]),
            smoothing=v["smoothing"], smoothing_gain=float(v["smoothing_gain"]),
            u_max=float(v["u_max"]),
            nominal=_plant_parameters(v, _SMC_NOMINAL_NAMES, _SMC_DEFAULTS.nominal),
        )

    def _initialize(self) -> None:
        c = self._parameters().validate()
        self._c = dataclasses.replace(c, smoothing=Smoothing(c.smoothing))
        self._source = self._acceleration_source()

    def _acceleration_source(self) -> AccelerationSource:
        value = self._values["acceleration_source"]
        try:
            return AccelerationSource(value)
        except ValueError:
            raise ParameterError("acceleration_source", value,
                                 f"must be one of {_ACCELERATION_TEXT}") from None

    def _compute_outputs(self) -> Dict[str, float]:
        if self._initialized:
            c, source = self._c, self._source
        else:
            c, source = self._parameters(), self._acceleration_source()
        v = self._values
        ref = _reference.ReferenceSample(v["x_ref"], v["v_ref"], v["a_ref"], v["j_ref"])
        measured = v["a"] if source == AccelerationSource.MEASURED else None
        out = _smc.control(c, v["x"], v["v"], v["P_L"], ref, measured)
        return out._asdict()


# --------------------------------------------------------------------------------------
# The PID controller

_PID_DEFAULTS = PidParameters()
_PID_INPUTS = ("x", "x_ref", "v", "v_ref")


class PidController(EhssSlave):
    """The sampled PID of :mod:`physics.pid`: u from the current inputs (direct
    feedthrough), the integral advanced over each communication step with the error held."""

    MODEL_NAME = "PidController"
    DESCRIPTION = ("PID position controller for the electro-hydraulic servo system, "
                   "u = K_p*(x_ref - x) + K_i*integral(x_ref - x) + K_d*(v_ref - v), "
                   "with clamping anti-windup under a current limit. "
                   "Needs a CPython 3 runtime in the host process.")
    VARIABLES = (
        _input("x", "m", "measured load position x"),
        _input("x_ref", "m", "desired position x_d"),
        _input("v", "m/s", "measured load velocity v (used if K_d > 0)"),
        _input("v_ref", "m/s", "desired velocity dx_d/dt (used if K_d > 0)"),
        _output("u", "A", "valve current u", _PID_INPUTS,
                _PID_INPUTS + ("K_p", "K_i", "K_d", "u_max")),
        _output("e", "m", "position error e = x1 = x - x_d (as the SMC's e)", ("x", "x_ref"),
                ("x", "x_ref")),
        _output("e_dot", "m/s", "velocity error x2 = v - dx_d/dt (as the SMC's e_dot)",
                ("v", "v_ref"), ("v", "v_ref")),
        _param("K_p", _PID_DEFAULTS.K_p, "A/m", "proportional gain (>= 0)", min=0.0),
        _param("K_i", _PID_DEFAULTS.K_i, "A/(m.s)", "integral gain (>= 0)", min=0.0),
        _param("K_d", _PID_DEFAULTS.K_d, "A.s/m", "derivative gain on v_ref - v (>= 0)", min=0.0),
        _param("u_max", _PID_DEFAULTS.u_max, "A",
               "current limit |u| <= u_max with clamping anti-windup; 0: no limit", min=0.0),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._pid = _pid.PidController(_PID_DEFAULTS)

    def _parameters(self) -> PidParameters:
        v = self._values
        return PidParameters(K_p=float(v["K_p"]), K_i=float(v["K_i"]), K_d=float(v["K_d"]),
                             u_max=float(v["u_max"]))

    def _initialize(self) -> None:
        integral = self._pid.integral if self._initialized else 0.0
        self._pid = _pid.PidController(self._parameters().validate())
        self._pid.integral = integral

    def _inputs(self) -> Tuple[float, float, float, float]:
        v = self._values
        return v["x"], v["x_ref"], v["v"], v["v_ref"]

    def _compute_outputs(self) -> Dict[str, float]:
        controller = self._pid if self._initialized else _pid.PidController(self._parameters())
        x, x_ref, v, v_ref = self._inputs()
        e, e_dot = controller.tracking_errors(x, x_ref, v, v_ref)
        return {"u": controller.output(x, x_ref, v, v_ref), "e": e, "e_dot": e_dot}

    def _advance(self, h: float) -> None:
        x, x_ref, v, v_ref = self._inputs()
        self._pid.advance(x, x_ref, h, v, v_ref)

    def _internal_state(self) -> Dict[str, Any]:
        return {"integral": self._pid.integral}

    def _restore_internal_state(self, state: Dict[str, Any]) -> None:
        self._pid.integral = state["integral"]


# --------------------------------------------------------------------------------------
# The reference

N_BREAKPOINTS = _interface.N_BREAKPOINTS
_REFERENCE_PARAMETERS = tuple(spec.name for spec in _interface.REFERENCE_PARAMETERS)


class Reference(EhssSlave):
    """Desired position x_d(t) and its first three derivatives, from
    :mod:`physics.reference`, sampled at the FMU's current communication point."""

    MODEL_NAME = "Reference"
    DESCRIPTION = ("Desired-position generator for the electro-hydraulic servo system: "
                   "step, piecewise constant, smooth step (septic, continuous up to the "
                   "third derivative) or sine; outputs x_d and its first three derivatives "
                   "at each communication point. Needs a CPython 3 runtime in the host process.")
    VARIABLES = (
        _output("x_ref", "m", "desired position x_d(t)", (), _REFERENCE_PARAMETERS),
        _output("v_ref", "m/s", "desired velocity dx_d/dt", (), _REFERENCE_PARAMETERS),
        _output("a_ref", "m/s2", "desired acceleration d2x_d/dt2", (), _REFERENCE_PARAMETERS),
        _output("j_ref", "m/s3", "desired jerk d3x_d/dt3", (), _REFERENCE_PARAMETERS),
    ) + tuple(_spec(spec) for spec in _interface.REFERENCE_PARAMETERS)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._profile: Any = None

    def _build(self) -> Any:
        return _reference.profile_from_parameters(self._values, N_BREAKPOINTS)

    def _initialize(self) -> None:
        self._profile = self._build()  # ParameterError names the parameter at fault

    def _compute_outputs(self) -> Dict[str, float]:
        profile = self._profile if self._initialized else self._build()
        x, v, a, j = profile.sample(self._time)
        return {"x_ref": x, "v_ref": v, "a_ref": a, "j_ref": j}


SLAVES: Tuple[type, ...] = (EhssPlant, SmcController, PidController, Reference)
"""The four slave classes, in the order the builder writes them."""
