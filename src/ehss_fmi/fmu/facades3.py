"""FMI 3.0 binding (pythonfmu3 0.3.4): one generic model class for every model of
:mod:`.models` exported as FMI 3.0.

The binding holds no model knowledge: variables, continuous states, physics hooks and
the default experiment come from each :class:`~.models.ModelSpec`. A model declared with
``Interface.FMI3_ME`` becomes a model-exchange class (the importer integrates the
derivatives of the hooks' :meth:`~.models.Core.evaluate`), with ``Interface.FMI3_CS``
also a co-simulation one (``do_step`` calls :meth:`~.models.Core.advance`); pythonfmu3
instantiates the same Python class for both interfaces.

- :class:`EhssPlant`: eqs. 1-5, model exchange and co-simulation.
- :class:`EhssClosedLoop`: plant + sliding-mode controller + reference as one
  continuous-time system (model exchange only).

Continuous states: the spec's states in order, each with a derivative ``der(<name>)``
(for the cylinder ``x``, ``v``, ``P_L``, ``x_v_state``; the spool state is frozen and
unused when tau_v = 0, see docs/fmi3.md). Time events: the hooks' :meth:`event` latches
what changes at an event and returns the next event time, which
``update_discrete_states`` passes on as ``nextEventTime``.

Errors and statuses: every entry point (the typed getters and setters included) goes
through :func:`.runtime.entry_point`. The FMI 3.0 native loader (``fmu/native/loader3.c``)
fronts pythonfmu3's binary, checks every argument before any Python runs and returns the
status the runtime reports (fmi3Error for an invalid parameter, fmi3Discard for a rejected
step). Without the loader (an FMU built without a C compiler) the binary can return a
status other than OK only from ``do_step`` (its result's ``status``) and fmi3Fatal for an
exception: a problem is then only logged and the call returns a fallback, except an
invalid parameter in ``exit_initialization_mode``, which is raised (fmi3Fatal; the runtime
first takes the extra references the binary's exception path releases, so the host
survives the free).

Bundled into each FMU next to ``physics`` and ``models`` under a package whose name
carries a hash of the sources, so it imports only the standard library, ``pythonfmu3``
and its own package (relatively).
"""

from __future__ import annotations

import math
import uuid
import xml.etree.ElementTree as ET
from typing import Any, Callable, ClassVar, Dict, List, Optional, Sequence, Tuple

from pythonfmu3 import (
    CoSimulation,
    Fmi3SlaveBase,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3UpdateDiscreteStatesResult,
    Float64,
    Enumeration,
    Int32,
    ModelExchange,
)
from pythonfmu3.default_experiment import DefaultExperiment
from pythonfmu3.enums import Fmi3Causality, Fmi3Variability

from . import interface as _interface
from . import models as _models
from . import runtime as _rt
from .models import Causality, Interface, ModelSpec, ParameterError, Var
from .units import BASE_UNIT_ORDER as _BASE_UNIT_ORDER
from .units import UNITS

STATE_FORMAT = 1
"""Version of the FMU-state dictionary; a state of another format is refused."""

INSTANTIATION_TOKEN_NAMESPACE = uuid.UUID("6f1c3b52-4f3e-4c1e-9b8a-2d6a1f0e7c11")
"""uuid5 namespace of the instantiation tokens: token = uuid5(ns, "<package>/<model>")."""

_VALUE, _STATE, _CALCULATED, _DERIVATIVE = "value", "state", "calculated", "derivative"


entry_point = _rt.entry_point
"""The runtime guard every FMI entry point goes through (:mod:`.runtime`)."""


def fmi3_variables(spec: ModelSpec) -> Tuple[Tuple[Var, str, int], ...]:
    """(variable, kind, index) in value-reference order after ``time``: the spec's
    variables, with the state derivatives right after the last state. ``kind`` is
    value (parameter or input), state, calculated (output) or derivative; ``index`` is
    the position in the state vector for states and derivatives, else -1."""
    states = spec.states
    out: List[Tuple[Var, str, int]] = []
    last = max((i for i, v in enumerate(spec.variables) if v.is_state), default=-1)
    for i, var in enumerate(spec.variables):
        if var.is_state:
            out.append((var, _STATE, states.index(var)))
        elif var.causality in (Causality.parameter, Causality.input):
            out.append((var, _VALUE, -1))
        else:
            out.append((var, _CALCULATED, -1))
        if i == last:
            for j, state in enumerate(states):
                unit, text = state.derivative
                out.append((Var(f"der({state.name})", Causality.local, text, unit),
                            _DERIVATIVE, j))
    return tuple(out)


class _Model(Fmi3SlaveBase, ModelExchange):
    """The FMI 3.0 model of one :class:`~.models.ModelSpec` (the subclass's ``SPEC``)."""

    SPEC: ClassVar[Optional[ModelSpec]] = None
    MODEL_NAME: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""
    VARIABLES: ClassVar[Tuple[Tuple[Var, str, int], ...]] = ()
    DEFAULT_EXPERIMENT: ClassVar[Optional[DefaultExperiment]] = None
    CO_SIMULATION: ClassVar[bool] = False
    _INPUTS: ClassVar[Tuple[str, ...]] = ()
    _STEP_INPUTS: ClassVar[_models.StepInputs] = _models.StepInputs(())

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        spec = cls.SPEC
        if spec is None:
            return
        cls.MODEL_NAME = spec.name
        cls.DESCRIPTION = spec.description
        cls.VARIABLES = fmi3_variables(spec)
        cls.CO_SIMULATION = Interface.FMI3_CS in spec.interfaces
        cls._INPUTS = tuple(v.name for v in spec.variables if v.causality is Causality.input)
        cls._STEP_INPUTS = _models.StepInputs(cls._INPUTS)
        cls._fmu_state_from_bytes = staticmethod(_rt.state_decoder(
            _interface.state_from_bytes, spec.name, STATE_FORMAT))
        e = spec.experiment
        cls.DEFAULT_EXPERIMENT = DefaultExperiment(e.start, e.stop, e.step, e.tolerance)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.modelName = self.MODEL_NAME
        self.description = self.DESCRIPTION
        self.author = "ehss-fmi"
        self.license = "MIT"
        self.default_experiment = self.DEFAULT_EXPERIMENT
        self._hosted = "logger" in kwargs  # the binary passes the host's logger
        # the native loader's side channel (only logs without the loader)
        self._rt_channel = _rt.Channel.open(kwargs.get("resources"), self.MODEL_NAME,
                                            hosted=self._hosted)
        self.time = 0.0
        self._values: Dict[str, Any] = {}
        self._core = self.SPEC.core()
        self._initialized = False
        self._cache_key: Any = None
        self._cache: Tuple[Dict[str, float], Sequence[float]] = ({}, ())
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="simulation time", getter=self._get_time),
                               nested=False)
        for var, kind, index in self.VARIABLES:
            if kind == _VALUE:
                self._values[var.name] = var.start
                getter, setter = _Get(self._values, var.name), self._setter(var)
            elif kind == _STATE:
                getter, setter = self._state_getter(index), self._refuse(var.name)
            elif kind == _DERIVATIVE:
                getter, setter = self._derivative_getter(index), self._refuse(var.name)
            else:
                getter, setter = self._calculated_getter(var.name), self._refuse(var.name)
            # an Enumeration is read and written with fmi3Get/SetInt64 (pythonfmu3
            # dispatches get_int64/set_int64 on the Enumeration class)
            kind_type = _Enumeration if var.enum is not None else Int32 if var.integer else Float64
            self.register_variable(kind_type(var.name, description=var.description,
                                             getter=getter, setter=setter), nested=False)

    # --- getters and setters ---------------------------------------------------------

    def _get_time(self) -> float:
        return self.time

    def _state_getter(self, i: int) -> Callable[[], float]:
        def get() -> float:
            if self._initialized:
                return self._core.get_state()[i]
            preview = self.SPEC.core()
            preview.start(self._values)
            return preview.get_state()[i]
        return get

    def _calculated_getter(self, name: str) -> Callable[[], float]:
        def get() -> float:
            return self._current()[0][name]
        return get

    def _derivative_getter(self, i: int) -> Callable[[], float]:
        def get() -> float:
            return self._current()[1][i]
        return get

    def _setter(self, var: Var) -> Callable[[Any], None]:
        values = self._values

        def set_(value: Any) -> None:
            if self._initialized and var.causality is Causality.parameter:
                raise _rt.FmuStatusError(_rt.Status.ERROR, f"{var.name} is a fixed parameter "
                                         "(set before initialization only); kept "
                                         f"{values[var.name]!r}")
            values[var.name] = int(value) if var.integer else float(value)
        return set_

    def _refuse(self, name: str) -> Callable[[Any], None]:
        def set_(value: Any) -> None:
            raise _rt.FmuStatusError(_rt.Status.ERROR, f"{name} is calculated by the model and "
                                     "cannot be set (use fmi3SetContinuousStates for states)")
        return set_

    def _current(self) -> Tuple[Dict[str, float], Sequence[float]]:
        """(outputs, derivatives) at the current time, states, inputs and parameters."""
        core = self._core
        key = (self.time, tuple(core.get_state()), tuple(self._values.values()),
               self._initialized)
        if key != self._cache_key:
            if self._initialized:
                self._cache = core.evaluate(self._values, self.time)
            else:
                # In initialization mode the outputs follow the parameters set so far.
                try:
                    preview = self.SPEC.core()
                    preview.setup(self._values, check=False)
                    preview.start(self._values)
                    self._cache = preview.evaluate(self._values, self.time)
                except (ValueError, ArithmeticError, TypeError) as error:
                    self._log(Fmi3Status.warning, f"outputs not computable yet ({error})")
                    names = [v.name for v, kind, _ in self.VARIABLES if kind == _CALCULATED]
                    self._cache = (dict.fromkeys(names, math.nan),
                                   [math.nan] * len(self.SPEC.states))
            self._cache_key = key
        return self._cache

    # --- logging and errors ------------------------------------------------------------

    def _log(self, status: Fmi3Status, message: str) -> None:
        # The binary passes the message to the host's logger unchanged; keep it printable.
        self.log(f"{self.MODEL_NAME}: {message}", status)

    def _rt_log(self, status: "_rt.Status", message: str) -> None:
        """How :mod:`.runtime` logs (through pythonfmu3's log queue)."""
        self._log(Fmi3Status(int(status)), message)

    # --- FMI callbacks ------------------------------------------------------------------

    @entry_point()
    def enter_initialization_mode(self) -> None:
        self._cache_key = None

    @entry_point(raise_without_loader=True)
    def exit_initialization_mode(self) -> None:
        spec, values = self.SPEC, self._values
        try:
            _models.check_parameter_values(spec, values)
            self._core.setup(values)  # the physics core's own checks name the parameter
            _models.check_parameter_bounds(spec, values)  # declared bounds, as a backstop
        except ParameterError as error:
            # logged; then (no loader) an exception: fmi3Fatal, references balanced first
            raise _rt.FmuStatusError(_rt.Status.ERROR, f"invalid parameter {error.name} = "
                                     f"{error.value!r}: {error.requirement}; "
                                     "initialization rejected") from None
        self._core.start(values)
        self._initialized = True
        self._on_event()

    def _on_event(self) -> Fmi3UpdateDiscreteStatesResult:
        next_time = self._core.event(self.time)
        self._cache_key = None
        if next_time is None:
            return Fmi3UpdateDiscreteStatesResult()
        return Fmi3UpdateDiscreteStatesResult(nextEventTimeDefined=True, nextEventTime=next_time)

    @entry_point()
    def update_discrete_states(self) -> Fmi3UpdateDiscreteStatesResult:
        return self._on_event()

    @entry_point()
    def set_time(self, time: float) -> None:
        self.time = time

    @entry_point()
    def get_number_of_continuous_states(self) -> int:
        return len(self.SPEC.states)

    @entry_point()
    def get_continuous_states(self) -> List[float]:
        return self._core.get_state()

    @entry_point()
    def set_continuous_states(self, values: List[float]) -> None:
        self._core.set_state(values)

    @entry_point()
    def get_continuous_state_derivatives(self) -> List[float]:
        return list(self._current()[1])

    @entry_point()
    def get_nominals_of_continuous_states(self, size: int) -> List[float]:
        return self._core.nominals()[:size]

    @entry_point()
    def get_number_of_event_indicators(self) -> int:
        return 0

    @entry_point()
    def get_event_indicators(self) -> List[float]:
        return []

    @entry_point()
    def terminate(self) -> None:
        pass

    # --- FMU state (JSON) --------------------------------------------------------------

    @entry_point()
    def _get_fmu_state(self) -> Dict[str, Any]:
        return {"model": self.MODEL_NAME, "format": STATE_FORMAT, "time": self.time,
                "values": dict(self._values),
                "state": self._core.get_state(), "initialized": self._initialized,
                "internal": self._core.save()}

    @entry_point()
    def _set_fmu_state(self, state: Dict[str, Any]) -> None:
        if not (isinstance(state, dict) and state.get("model") == self.MODEL_NAME
                and state.get("format") == STATE_FORMAT):
            raise _rt.FmuStatusError(_rt.Status.ERROR, "FMU state of another model or format "
                                     "ignored")
        self._values.update(state["values"])
        self.time = state["time"]
        self._core.set_state(state["state"])
        self._initialized = state["initialized"]
        if self._initialized:
            self._core.setup(self._values)
        self._core.restore(state["internal"])
        self._cache_key = None

    _fmu_state_to_bytes = staticmethod(_interface.state_to_bytes)
    # set per model (__init_subclass__): bytes that are no state of the model give None,
    # which the loader turns into fmi3Error
    _fmu_state_from_bytes: ClassVar[Any] = None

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
        used = {v.unit for v, _, _ in self.VARIABLES if v.unit is not None} | {"s"}
        for name in sorted(used):
            unit = ET.SubElement(units, "Unit", {"name": name})
            exponents = UNITS[name]
            if exponents is not None:
                ET.SubElement(unit, "BaseUnit", {
                    k: str(exponents[k]) for k in _BASE_UNIT_ORDER if exponents.get(k)})

        enums = _models.enum_types([v for v, _, _ in self.VARIABLES])
        if enums:
            types = ET.SubElement(root, "TypeDefinitions")
            for kind in enums:
                node = ET.SubElement(types, "EnumerationType", {
                    "name": kind.__name__, "description": _models.enum_description(kind)})
                for item, value, text in _models.enum_items(kind):
                    ET.SubElement(node, "Item", {"name": item, "value": str(value),
                                                 "description": text})

        categories = ET.SubElement(root, "LogCategories")
        for category, text in self.log_categories.items():
            ET.SubElement(categories, "Category", {"name": category, "description": text})

        ex = self.default_experiment
        ET.SubElement(root, "DefaultExperiment", {
            k: _models.fmt(v) for k, v in (("startTime", ex.start_time),
                                           ("stopTime", ex.stop_time),
                                           ("stepSize", ex.step_size),
                                           ("tolerance", ex.tolerance)) if v is not None})

        variables = ET.SubElement(root, "ModelVariables")
        vr = {var.name: var.value_reference for var in self.vars.values()}
        ET.SubElement(variables, "Float64", {
            "name": "time", "valueReference": str(vr["time"]), "causality": "independent",
            "variability": "continuous", "description": "simulation time", "unit": "s"})
        for var, kind, index in self.VARIABLES:
            description = var.description + (" (continuous state)" if kind == _STATE else "")
            a = {"name": var.name, "valueReference": str(vr[var.name]),
                 "description": description, "causality": var.causality.value}
            if var.enum is not None:
                a["declaredType"] = var.enum.__name__
            if var.causality is Causality.parameter:
                a["variability"] = "fixed"
                a["initial"] = "exact"
            elif var.integer:
                a["variability"] = "discrete"
            else:
                a["variability"] = "continuous"
            if kind != _VALUE:
                a["initial"] = "calculated"
            if var.unit is not None and not var.integer:
                a["unit"] = var.unit
            if var.min is not None:
                a["min"] = _models.fmt(var.min)
            if var.max is not None:
                a["max"] = _models.fmt(var.max)
            if kind == _VALUE:
                a["start"] = _models.fmt(self._values[var.name])
            if kind == _DERIVATIVE:
                a["derivative"] = str(vr[self.SPEC.states[index].name])
            tag = "Enumeration" if var.enum is not None else "Int32" if var.integer else "Float64"
            ET.SubElement(variables, tag, a)

        structure = ET.SubElement(root, "ModelStructure")
        for var, kind, _ in self.VARIABLES:
            if var.causality is Causality.output:
                ET.SubElement(structure, "Output", {"valueReference": str(vr[var.name])})
        for state in self.SPEC.states:
            ET.SubElement(structure, "ContinuousStateDerivative",
                          {"valueReference": str(vr[f"der({state.name})"])})
        unknowns = sorted(vr[v.name] for v, kind, _ in self.VARIABLES if kind != _VALUE)
        for ref in unknowns:
            ET.SubElement(structure, "InitialUnknown", {"valueReference": str(ref)})
        return root

    # co-simulation (models with Interface.FMI3_CS)

    def _reject_step(self, message: str) -> Fmi3StepResult:
        """End do_step with fmi3Discard and a message (the FMU stays where it was)."""
        self._rt_channel.report(self, _rt.Status.DISCARD, message)
        return Fmi3StepResult(status=Fmi3Status.discard)

    @entry_point(fallback=lambda self, *args: Fmi3StepResult(status=Fmi3Status.error))
    def do_step(self, current_time: float, step_size: float) -> Fmi3StepResult:
        if not self._initialized:
            raise _rt.FmuStatusError(_rt.Status.ERROR, "do_step before exit_initialization_mode")
        values = self._values
        problem = _models.step_rejection(values, self._STEP_INPUTS, self.time, current_time,
                                         step_size)
        if problem is not None:
            return self._reject_step(problem)
        try:
            self._core.advance(values, current_time, step_size)
        except (ValueError, ArithmeticError) as error:
            return self._reject_step(f"step from t = {current_time!r} s over "
                                     f"h = {step_size!r} s failed: {error}")
        self.time = current_time + step_size
        return Fmi3StepResult(status=Fmi3Status.ok)


def _guarded_accessor(name: str, fallback: Any) -> Any:
    """pythonfmu3's typed get_*/set_* through the runtime guard."""
    def accessor(self: Any, *args: Any) -> Any:
        return getattr(super(_Model, self), name)(*args)
    accessor.__name__ = accessor.__qualname__ = name
    return entry_point(fallback=fallback)(accessor)


for _type, _zero in (("float64", math.nan), ("int32", 0), ("int64", 0), ("uint64", 0),
                     ("boolean", False), ("string", "")):
    setattr(_Model, f"get_{_type}", _guarded_accessor(
        f"get_{_type}", lambda self, vrs, _zero=_zero: [_zero] * len(vrs)))
    setattr(_Model, f"set_{_type}", _guarded_accessor(f"set_{_type}", None))


class _Enumeration(Enumeration):
    """A scalar Enumeration. pythonfmu3 0.3.4's get_int64/set_int64 ask every variable
    for ``dimensions`` and ``size``, which its Enumeration class (unlike Int64) lacks."""

    @property
    def dimensions(self) -> List[Any]:
        return []

    def size(self, vars: Any) -> int:
        return 1


class _Get:
    __slots__ = ("_values", "_name")

    def __init__(self, values: Dict[str, Any], name: str) -> None:
        self._values, self._name = values, name

    def __call__(self) -> Any:
        return self._values[self._name]


def model_class(spec: ModelSpec) -> type:
    """The pythonfmu3 class of a model (model exchange, and co-simulation if declared)."""
    bases = (_Model, CoSimulation) if Interface.FMI3_CS in spec.interfaces else (_Model,)
    return type(spec.name, bases, {"SPEC": spec, "__module__": __name__,
                                   "__qualname__": spec.name,
                                   "__doc__": f"FMI 3.0 model of {spec.name}: "
                                              f"{spec.description}"})


EhssPlant = model_class(_models.PLANT)
EhssClosedLoop = model_class(_models.CLOSED_LOOP)

MODELS: Tuple[type, ...] = (EhssPlant, EhssClosedLoop)
"""The FMI 3.0 model classes, in the order the builder writes them."""
