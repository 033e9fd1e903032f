"""FMI 2.0 co-simulation binding (PythonFMU 0.7): one generic slave for every model of
:mod:`.models`.

The binding holds no model knowledge: the variables, the physics hooks and the default
experiment come from each model's :class:`~.models.ModelSpec`; the binding turns them
into PythonFMU slaves (``EhssPlant``, ``SmcController``, ``PidController``,
``Reference``), a complete modelDescription.xml and the FMI entry points. The entry
points use value-reference tables computed once per class, so a get, set or step costs
a dictionary lookup per value and one call of the physics hook, not PythonFMU's
per-variable getter and setter objects.

Bundled into each FMU next to a copy of ``physics`` and ``models`` under a package whose
name carries a hash of the sources (see docs/fmus.md), so it imports only the standard
library, ``pythonfmu`` and its own package (relatively).

Errors and statuses: every entry point goes through :func:`.runtime.entry_point`, which
turns an exception into a logged message, a status for the native loader that fronts the
FMU (fmi2Error, fmi2Discard; see docs/fmus.md, "Errors and statuses") and a fallback
value, so no Python exception reaches PythonFMU's binary (which would return fmi2Fatal and
release the instance's objects once too often). Rejected steps (a communication-point
mismatch, a non-finite input or step, an integrator failure) are fmi2Discard with the state
left at the last good communication point; an invalid parameter is fmi2Error at
``exit_initialization_mode`` and every later step is refused.
"""

from __future__ import annotations

import math
import operator
import xml.etree.ElementTree as ET
from typing import Any, Callable, ClassVar, Dict, List, Optional, Tuple

from pythonfmu import Fmi2Slave, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability

from . import interface as _interface
from . import models as _models
from . import runtime as _rt
from .models import Causality, ModelSpec, ParameterError, Var
from .units import BASE_UNIT_ORDER as _BASE_UNIT_ORDER
from .units import UNITS

_CACHED_TUPLES = 64
"""Value-reference tuples remembered per model class (see ``get_real``, ``set_real``)."""

STATE_FORMAT = 1
"""Version of the FMU-state dictionary; a state of another format is refused."""

entry_point = _rt.entry_point
"""The runtime guard every FMI entry point goes through (:mod:`.runtime`)."""
_step_rejection = _models.step_rejection
_PER_CLASS = ("get_real", "set_real", "do_step", "_refresh")
"""Methods each model's slave class has a copy of (``__init_subclass__``)."""


class EhssSlave(Fmi2Slave):
    """The FMI 2.0 slave of one :class:`~.models.ModelSpec` (the subclass's ``SPEC``)."""

    SPEC: ClassVar[Optional[ModelSpec]] = None
    MODEL_NAME: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""
    VARIABLES: ClassVar[Tuple[Var, ...]] = ()
    _OUTPUT_READERS: ClassVar[Dict[Any, Any]] = {}
    _READERS: ClassVar[Dict[Any, Any]] = {}
    _WRITERS: ClassVar[Dict[Any, Optional[Tuple[str, ...]]]] = {}
    """The FMI 2.0 variables, in value-reference order (the spec's without its locals)."""

    AUTHOR: ClassVar[str] = "ehss-fmi contributors"
    LICENSE: ClassVar[str] = "MIT"
    DEFAULT_EXPERIMENT: ClassVar[Optional[DefaultExperiment]] = None

    generation_tool: ClassVar[str] = "PythonFMU 0.7.0 (ehss-fmi)"
    """Written as generationTool; the builder overrides it with the exact versions."""

    # value-reference tables, computed per class by __init_subclass__
    _REAL: ClassVar[Dict[int, str]] = {}
    _INTEGER: ClassVar[Dict[int, str]] = {}
    _REAL_INPUTS: ClassVar[Dict[int, str]] = {}
    _INTEGER_INPUTS: ClassVar[Dict[int, str]] = {}
    _INPUTS: ClassVar[Tuple[str, ...]] = ()
    _STEP_INPUTS: ClassVar[_models.StepInputs] = _models.StepInputs(())
    _OUTPUTS: ClassVar[Tuple[str, ...]] = ()
    _CORE_OUTPUTS: ClassVar[Tuple[str, ...]] = ()
    """The outputs in the order the core computes them (``Core.OUTPUTS``)."""
    _OUTPUT_INDEX: ClassVar[Dict[int, int]] = {}
    """value reference of an output -> its index in :attr:`_CORE_OUTPUTS`."""
    _NAN_OUTPUTS: ClassVar[Tuple[float, ...]] = ()
    _ADVANCES: ClassVar[bool] = True
    """False for a core without a state of its own (``Core.advance`` not overridden): its
    steps only move the time."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        spec = cls.SPEC
        if spec is None:
            return
        cls.MODEL_NAME = spec.name
        cls.DESCRIPTION = spec.description
        cls.VARIABLES = tuple(v for v in spec.variables if v.causality is not Causality.local)
        e = spec.experiment
        cls.DEFAULT_EXPERIMENT = DefaultExperiment(start_time=e.start, stop_time=e.stop,
                                                   step_size=e.step)
        table = list(enumerate(cls.VARIABLES))
        cls._REAL = {vr: v.name for vr, v in table if not v.integer}
        cls._INTEGER = {vr: v.name for vr, v in table if v.integer}
        cls._REAL_INPUTS = {vr: v.name for vr, v in table
                            if not v.integer and v.causality is Causality.input}
        cls._INTEGER_INPUTS = {vr: v.name for vr, v in table
                               if v.integer and v.causality is Causality.input}
        cls._INPUTS = tuple(v.name for v in cls.VARIABLES if v.causality is Causality.input)
        cls._STEP_INPUTS = _models.StepInputs(cls._INPUTS)
        cls._OUTPUTS = tuple(v.name for v in cls.VARIABLES if v.causality is Causality.output)
        cls._CORE_OUTPUTS = tuple(spec.core.OUTPUTS)
        if sorted(cls._CORE_OUTPUTS) != sorted(cls._OUTPUTS):
            raise ValueError(f"{spec.name}: the core computes the outputs {cls._CORE_OUTPUTS}, "
                             f"the model declares {cls._OUTPUTS}")
        position = {name: i for i, name in enumerate(cls._CORE_OUTPUTS)}
        cls._OUTPUT_INDEX = {vr: position[v.name] for vr, v in table
                             if v.causality is Causality.output and not v.integer}
        cls._NAN_OUTPUTS = (math.nan,) * len(cls._CORE_OUTPUTS)
        cls._ADVANCES = spec.core.advance is not _models.Core.advance
        # the methods of every step, as this class's own code (specialized for it alone
        # while the models run side by side; see runtime.own_copy)
        for name in _PER_CLASS:
            if name not in cls.__dict__:  # (a subclass's own definition is its own already)
                setattr(cls, name, _rt.own_copy(getattr(cls, name)))
        # value-reference tuple -> reader of those Reals (of the outputs' tuple if they are
        # all outputs, else of the values) / names of those Real inputs (the native loader
        # passes the same tuples at every call; lists are never cached)
        cls._OUTPUT_READERS = {}
        cls._READERS = {}
        cls._WRITERS = {}
        # bytes that are not a state of this model decode to None: fmi2Error in the loader
        cls._fmu_state_from_bytes = staticmethod(_rt.state_decoder(
            _interface.state_from_bytes, spec.name, STATE_FORMAT))

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.modelName = self.MODEL_NAME
        self.default_experiment = self.DEFAULT_EXPERIMENT
        # Inside an FMU the PythonFMU binary passes the host's logger callback; a plain
        # Python instantiation (tests, the builder) does not.
        self._hosted = "logger" in kwargs
        self.generation_date_and_time: Optional[str] = None
        values: Dict[str, Any] = {}
        self._values = values
        for var in self.VARIABLES:
            values[var.name] = var.start if var.start is not None else (0 if var.integer else 0.0)
            parameter = var.causality is Causality.parameter
            variability = (Fmi2Variability.fixed if parameter else
                           Fmi2Variability.discrete if var.integer else Fmi2Variability.continuous)
            kind = Integer if var.integer else Real
            # Listed for PythonFMU's bookkeeping (``vars``); the entry points below do
            # not go through these accessors. They hold the values, not the slave, so a
            # freed instance has no reference cycle and is released at once.
            self.register_variable(
                kind(var.name, causality=Fmi2Causality[var.causality.name],
                     variability=variability, description=var.description,
                     getter=_Get(values, var.name), setter=_Set(values, var.name)),
                nested=False)
        self._core = self.SPEC.core() if self.SPEC is not None else None
        self._time = 0.0
        self._initialized = False
        self._failure: Optional[str] = None
        # The outputs as last computed, in the core's order (_CORE_OUTPUTS), and whether
        # _values holds them too: get_real reads this tuple and writes the values only when
        # something else reads them (_synced_values). _stale: the inputs, the parameters,
        # the state or the time changed since.
        self._outputs: Any = tuple(values[name] for name in self._CORE_OUTPUTS)
        self._synced = True
        self._stale = True
        # the class's tables of every call, as attributes of the instance (which the
        # interpreter reads in a specialized instruction; a class attribute read through an
        # instance is a generic look-up in CPython 3.11)
        self._output_readers = self._OUTPUT_READERS
        self._writers = self._WRITERS
        self._step_inputs = self._STEP_INPUTS
        self._advances = self._ADVANCES
        # the side channel to the native loader that fronts this FMU (fmi2Error etc.)
        self._rt_channel = _rt.Channel.open(kwargs.get("resources"), self.MODEL_NAME,
                                            hosted=self._hosted)
        # the loader calls these itself, skipping PythonFMU's layer (loader.c, "the fast path")
        self._rt_channel.bind(self.get_real, self.set_real, self.do_step)

    # --- helpers --------------------------------------------------------------------

    def _log(self, status: Fmi2Status, message: str) -> None:
        channel = getattr(self, "_rt_channel", None)
        if channel is not None and channel.logs_natively:  # through the loader, at once
            channel.log(self, _rt.Status(int(status)), message)
            return
        # The binary hands the message to the FMI logger as a printf format.
        self.log(f"{self.MODEL_NAME}: {message}".replace("%", "%%"), status)

    def value(self, name: str) -> Any:
        """Current value of a variable by name (an output as last computed)."""
        return self._synced_values()[name]

    def _synced_values(self) -> Dict[str, Any]:
        """The values, with the outputs last computed written into them."""
        if not self._synced:
            self._values.update(zip(self._CORE_OUTPUTS, self._outputs))
            self._synced = True
        return self._values

    def _rt_log(self, status: "_rt.Status", message: str) -> None:
        """How :mod:`.runtime` logs without the loader (through PythonFMU's log queue)."""
        self._log(Fmi2Status(int(status)), message)

    def _reject_step(self, message: str) -> bool:
        """End do_step with fmi2Discard and a message (the state stays where it was)."""
        self._rt_channel.report(self, _rt.Status.DISCARD, message)
        return False

    def _unknown(self, vrs: List[int], table: Dict[int, str], kind: str) -> None:
        """An unknown value reference: fmi2Error (the native loader refuses it before any
        Python runs; this is the check for hosts without it)."""
        bad = [vr for vr in vrs if vr not in table]
        raise _rt.FmuStatusError(_rt.Status.ERROR, f"value reference "
                                 f"{bad[0] if bad else vrs!r} is not a {kind} variable")

    def _refuse_set(self, name: str, value: Any) -> None:
        """A set of a variable that may not be set now: keep the old value, log an error."""
        old = self._synced_values()[name]
        if value == old:
            return
        if self._specs_by_name()[name].causality is Causality.output:
            self._log(Fmi2Status.error, f"{name} is an output and cannot be set; kept {old!r}")
        else:
            self._log(Fmi2Status.error, f"{name} is a fixed parameter (set before "
                                        f"initialization only); kept {old!r}")

    @classmethod
    def _specs_by_name(cls) -> Dict[str, Var]:
        return {v.name: v for v in cls.VARIABLES}

    def _refresh(self) -> Any:
        """Outputs from the inputs currently set (direct feedthrough), as a tuple in the
        core's order; kept until the inputs, parameters, state or time change."""
        values = self._values
        try:
            if self._initialized:
                outputs = self._core.output_values(values, self._time)
            else:  # before initialization: from the parameters set so far
                core = self.SPEC.core()
                core.setup(values, check=False)
                core.start(values)
                outputs = core.output_values(values, self._time)
        except (ValueError, ArithmeticError, TypeError) as error:
            self._log(Fmi2Status.error, f"outputs not computable ({error}); set to NaN")
            outputs = self._NAN_OUTPUTS
        self._outputs = outputs
        self._synced = False
        self._stale = False
        return outputs

    # --- FMI callbacks ------------------------------------------------------------------

    @entry_point()
    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None) -> None:
        self._time = float(start_time)
        self._stale = True

    @entry_point()
    def enter_initialization_mode(self) -> None:
        self._stale = True

    @entry_point(raise_without_loader=True)
    def exit_initialization_mode(self) -> None:
        spec, values = self.SPEC, self._values
        try:
            _models.check_parameter_values(spec, values)
            self._core.setup(values)  # the physics core's own checks name the parameter
            _models.check_parameter_bounds(spec, values)  # the declared bounds, a backstop
        except ParameterError as error:
            # fmi2Error through the native loader (fmi2Fatal without it, see .runtime);
            # every later step is refused
            self._failure = str(error)
            raise _rt.FmuStatusError(_rt.Status.ERROR, f"invalid parameter {error.name} = "
                                     f"{error.value!r}: {error.requirement}; "
                                     "initialization rejected") from None
        self._core.start(values)
        self._initialized = True
        self._stale = True

    @entry_point(fallback=False)
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._failure is not None or not self._initialized:
            return self._reject_step(f"cannot step: {self._failure}" if self._failure
                                     else "do_step before exit_initialization_mode")
        values = self._values
        problem = _step_rejection(values, self._step_inputs, self._time, current_time,
                                  step_size)
        if problem is not None:
            return self._reject_step(problem)
        if self._advances:
            try:
                self._core.advance(values, current_time, step_size)
            except (ValueError, ArithmeticError) as error:
                return self._reject_step(f"step from t = {current_time!r} s over "
                                         f"h = {step_size!r} s failed: {error}")
        self._time = current_time + step_size
        self._stale = True
        return True

    @entry_point()
    def terminate(self) -> None:
        pass

    @entry_point(fallback=lambda self, vrs: [math.nan] * len(vrs))
    def get_real(self, vrs: List[int]) -> List[float]:
        outputs = self._refresh() if self._stale else self._outputs
        try:
            return self._output_readers[vrs](outputs)
        except (KeyError, TypeError):  # not seen yet, not all outputs, or a list
            return self._read_real(vrs)

    def _read_real(self, vrs: Any) -> Any:
        """get_real of value references that are not a cached tuple of outputs: a tuple of
        outputs is cached with a reader of the outputs' tuple, another tuple with one of
        the values; a list (PythonFMU's binary) is read as it is."""
        values, table = self._synced_values(), self._REAL
        try:
            return self._READERS[vrs](values)
        except (KeyError, TypeError):
            pass
        try:
            names = [table[vr] for vr in vrs]
        except KeyError:
            self._unknown(vrs, table, "Real")
            raise
        if isinstance(vrs, tuple) and len(self._OUTPUT_READERS) + len(self._READERS) < _CACHED_TUPLES:
            index = self._OUTPUT_INDEX
            if all(vr in index for vr in vrs):
                self._OUTPUT_READERS[vrs] = _output_reader([index[vr] for vr in vrs])
            else:
                self._READERS[vrs] = _reader(names)
        return [values[n] for n in names]

    @entry_point(fallback=lambda self, vrs: [0] * len(vrs))
    def get_integer(self, vrs: List[int]) -> List[int]:
        values, table = self._synced_values(), self._INTEGER
        try:
            return [values[table[vr]] for vr in vrs]
        except KeyError:
            self._unknown(vrs, table, "Integer")
            raise

    def _set(self, vrs: List[int], values: List[Any], table: Dict[int, str],
             inputs: Dict[int, str], convert: type, kind: str) -> None:
        store = self._synced_values()  # (an output set before initialization stays set)
        allowed = inputs if self._initialized else table
        self._stale = True  # first: a later value reference may be refused after earlier stores
        for vr, value in zip(vrs, values):
            name = allowed.get(vr)
            if name is not None:
                store[name] = convert(value)
            elif vr in table:
                self._refuse_set(table[vr], convert(value))
            else:
                self._unknown(vrs, table, kind)

    @entry_point()
    def set_real(self, vrs: List[int], values: List[float]) -> None:
        if self._initialized:  # the common case: inputs only
            try:
                names = self._writers[vrs]
            except (KeyError, TypeError):  # not seen yet, or a list (PythonFMU's binary)
                names = self._real_input_names(vrs)
            if names is not None:
                if len(names) == 1:
                    self._values[names[0]] = float(values[0])
                else:
                    self._values.update(zip(names, map(float, values)))
                self._stale = True
                return
        self._set(vrs, values, self._REAL, self._REAL_INPUTS, float, "Real")

    def _real_input_names(self, vrs: Any) -> Optional[Tuple[str, ...]]:
        """The Real inputs ``vrs`` name, or None if any is not one (then :meth:`_set`
        refuses it with the right message)."""
        inputs = self._REAL_INPUTS
        names = tuple(inputs[vr] for vr in vrs if vr in inputs)
        found = names if len(names) == len(vrs) else None
        if isinstance(vrs, tuple) and len(self._WRITERS) < _CACHED_TUPLES:
            self._WRITERS[vrs] = found
        return found

    @entry_point()
    def set_integer(self, vrs: List[int], values: List[int]) -> None:
        self._set(vrs, values, self._INTEGER, self._INTEGER_INPUTS, int, "Integer")

    # no Boolean or String variables: any value reference is unknown

    @entry_point(fallback=lambda self, vrs: [False] * len(vrs))
    def get_boolean(self, vrs: List[int]) -> List[bool]:
        self._unknown(vrs, {}, "Boolean")
        return []

    @entry_point(fallback=lambda self, vrs: [""] * len(vrs))
    def get_string(self, vrs: List[int]) -> List[str]:
        self._unknown(vrs, {}, "String")
        return []

    @entry_point()
    def set_boolean(self, vrs: List[int], values: List[bool]) -> None:
        self._unknown(vrs, {}, "Boolean")

    @entry_point()
    def set_string(self, vrs: List[int], values: List[str]) -> None:
        self._unknown(vrs, {}, "String")

    # --- FMU state --------------------------------------------------------------------

    @entry_point()
    def _get_fmu_state(self) -> Dict[str, Any]:
        return {
            "format": STATE_FORMAT,
            "model": self.MODEL_NAME,
            "time": self._time,
            "initialized": self._initialized,
            "failure": self._failure,
            "values": dict(self._synced_values()),
            "internal": self._core.save(),
        }

    @entry_point()
    def _set_fmu_state(self, state: Dict[str, Any]) -> None:
        if not (isinstance(state, dict) and state.get("format") == STATE_FORMAT
                and state.get("model") == self.MODEL_NAME):
            raise _rt.FmuStatusError(_rt.Status.ERROR, "FMU state of another model or format "
                                                       "refused")
        self._stale = True  # first: a failing setup or restore must not leave old outputs served
        self._synced_values().update(state["values"])
        self._time = state["time"]
        self._initialized = state["initialized"]
        self._failure = state["failure"]
        if self._initialized and self._failure is None:
            try:
                self._core.setup(self._values)
            except ParameterError as error:
                self._failure = str(error)
        self._core.restore(state["internal"])

    _fmu_state_to_bytes = staticmethod(_interface.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(_interface.state_from_bytes)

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
        root = ET.Element("fmiModelDescription", {k: v for k, v in attrib.items() if v})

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
            k: (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in options.items()})

        units = ET.SubElement(root, "UnitDefinitions")
        for name in sorted({v.unit for v in self.VARIABLES if v.unit is not None}):
            unit = ET.SubElement(units, "Unit", {"name": name})
            exponents = UNITS[name]
            if exponents is not None:
                ET.SubElement(unit, "BaseUnit", {
                    k: str(exponents[k]) for k in _BASE_UNIT_ORDER if exponents.get(k)})

        enums = _models.enum_types(self.VARIABLES)
        if enums:
            types = ET.SubElement(root, "TypeDefinitions")
            for kind in enums:
                simple = ET.SubElement(types, "SimpleType", {
                    "name": kind.__name__, "description": _models.enum_description(kind)})
                node = ET.SubElement(simple, "Enumeration")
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
                                           ("stepSize", ex.step_size)) if v is not None})

        variables = ET.SubElement(root, "ModelVariables")
        index: Dict[str, int] = {}
        for i, (var, spec) in enumerate(zip(self.vars.values(), self.VARIABLES)):
            index[spec.name] = i + 1
            sv = {"name": spec.name, "valueReference": str(var.value_reference),
                  "description": spec.description, "causality": spec.causality.value,
                  "variability": var.variability.name}
            if spec.causality is Causality.parameter:
                sv["initial"] = "exact"
            elif spec.causality is Causality.output:
                sv["initial"] = "calculated"
            node = ET.SubElement(variables, "ScalarVariable", sv)
            typed: Dict[str, str] = {}
            if spec.enum is not None:
                typed["declaredType"] = spec.enum.__name__
            if spec.unit is not None and not spec.integer:
                typed["unit"] = spec.unit
            if spec.min is not None:
                typed["min"] = _models.fmt(spec.min)
            if spec.max is not None:
                typed["max"] = _models.fmt(spec.max)
            if spec.causality is not Causality.output:
                typed["start"] = _models.fmt(self._values[spec.name])
            tag = "Enumeration" if spec.enum is not None else "Integer" if spec.integer else "Real"
            ET.SubElement(node, tag, typed)

        structure = ET.SubElement(root, "ModelStructure")
        outputs = [v for v in self.VARIABLES if v.causality is Causality.output]
        parameters = tuple(v.name for v in self.VARIABLES if v.causality is Causality.parameter)
        if outputs:
            node = ET.SubElement(structure, "Outputs")
            for spec in outputs:
                ET.SubElement(node, "Unknown", {
                    "index": str(index[spec.name]),
                    "dependencies": " ".join(str(index[d]) for d in spec.depends_on)})
            node = ET.SubElement(structure, "InitialUnknowns")
            for spec in sorted(outputs, key=lambda s: index[s.name]):
                deps = (spec.initial_depends_on if spec.initial_depends_on is not None
                        else spec.depends_on + parameters)
                ET.SubElement(node, "Unknown", {
                    "index": str(index[spec.name]),
                    "dependencies": " ".join(str(i) for i in sorted(index[d] for d in deps))})
        return root


def _reader(keys: List[Any]) -> Callable[[Any], Tuple[Any, ...]]:
    """``store -> (store[key] for key in keys)`` as a tuple (the values: a dictionary)."""
    if len(keys) > 1:
        return operator.itemgetter(*keys)
    key = keys[0]
    return lambda store: (store[key],)


def _output_reader(indices: List[int]) -> Callable[[Tuple[Any, ...]], Tuple[Any, ...]]:
    """``outputs -> (outputs[i] for i in indices)`` as a tuple, in one C call: a slice of
    the outputs' tuple where the indices follow each other (the usual case: the value
    references of a model's outputs in order), else an item per index."""
    first = indices[0]
    if indices == list(range(first, first + len(indices))):
        return operator.itemgetter(slice(first, first + len(indices)))
    return operator.itemgetter(*indices)


class _Get:
    """getter() -> values[name], without a reference to the slave (PythonFMU's own
    accessors, which the entry points do not use: an output reads as last written to the
    values, see ``EhssSlave._synced_values``)."""

    __slots__ = ("_values", "_name")

    def __init__(self, values: Dict[str, Any], name: str) -> None:
        self._values, self._name = values, name

    def __call__(self) -> Any:
        return self._values[self._name]


class _Set:
    """setter(value): values[name] = value, without a reference to the slave."""

    __slots__ = ("_values", "_name")

    def __init__(self, values: Dict[str, Any], name: str) -> None:
        self._values, self._name = values, name

    def __call__(self, value: Any) -> None:
        self._values[self._name] = value


def slave_class(spec: ModelSpec) -> type:
    """The PythonFMU slave class of a model (its name is the modelIdentifier)."""
    return type(spec.name, (EhssSlave,), {"SPEC": spec, "__module__": __name__,
                                          "__qualname__": spec.name,
                                          "__doc__": f"FMI 2.0 slave of {spec.name}: "
                                                     f"{spec.description}"})


EhssPlant = slave_class(_models.PLANT)
SmcController = slave_class(_models.SMC)
PidController = slave_class(_models.PID)
Reference = slave_class(_models.REFERENCE)

SLAVES: Tuple[type, ...] = (EhssPlant, SmcController, PidController, Reference)
"""The four slave classes, in the order the builder writes them."""
