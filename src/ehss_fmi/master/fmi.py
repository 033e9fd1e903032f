"""Layer 3: FMI plumbing on FMPy.

One class, :class:`FmuInstance`, drives FMI 2.0 (``fmpy.fmi2.FMU2Slave``) and FMI 3.0
(``fmpy.fmi3.FMU3Slave``) co-simulation FMUs. What differs between variable types and
FMI versions is data, not code: :data:`FMI2_TYPES` and :data:`FMI3_TYPES` give for each
type the FMI get/set functions, the ctypes element type and the numpy dtype; the same
closures read, write and record every type in both versions.

Status policy (the single choke point is :meth:`FmuInstance._fail`):

* ok / warning -> the call is done; warnings are logged on the
  ``ehss_fmi.master.fmi`` logger together with the FMU's last message;
* discard -> :class:`~ehss_fmi.master.errors.StepDiscarded` (the algorithm decides),
  except a discarded fmi2DoStep with fmi2Terminated true (and FMI 3.0's
  terminateSimulation): :class:`~ehss_fmi.master.errors.TerminationRequested`, at the
  time the FMU reached (the run ends normally there);
* error / fatal -> :class:`~ehss_fmi.master.errors.FmuCallError` naming the component,
  the FMI function, the simulation time and the FMU's last log messages.

The hot-path calls (:meth:`FmuInstance.write_inputs`, :meth:`FmuInstance.read_outputs`,
:meth:`FmuInstance.do_step`) call the ctypes functions behind FMPy's low-level
``fmi2GetReal(c, vr, nvr, value)`` style wrappers (FMPy set their argument and result
types; the status is checked here as FMPy's ``_call`` checks it, see
:meth:`FmuInstance._caller`) with arguments converted once, on buffers prepared once by
:meth:`FmuInstance.configure_io`: one call per FMI type in use (a Real-only FMU makes
exactly one get and one set call), no allocation per call for numeric types. With FMPy's
``fmiCallLogger`` set they go through the wrappers, so every call is logged.
"""

from __future__ import annotations

import enum
import itertools
import logging
import math
import os
import re
import shutil
import stat
import tempfile
import zipfile
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from ctypes import (
    POINTER,
    addressof,
    byref,
    c_bool,
    c_char_p,
    c_double,
    c_float,
    c_int,
    c_int8,
    c_int16,
    c_int32,
    c_int64,
    c_size_t,
    c_uint,
    c_uint8,
    c_uint16,
    c_uint32,
    c_uint64,
    c_void_p,
    cast,
    create_string_buffer,
    string_at,
)
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import fmpy
import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.model_description import ModelDescription, ValidationError

from .. import supervision
from ..archive_limits import ArchiveLimitError, Limits, check_zip, count_variables, extract_zip
from ..notes import NOTE
from ..terminal import escape_controls
from .errors import FmuCallError, FmuLoadError, StepDiscarded, TerminationRequested

_LOG = logging.getLogger(__name__)

#: FMI status codes (identical in FMI 2 and FMI 3).
OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
_STATUS_NAMES = ("ok", "warning", "discard", "error", "fatal", "pending")
_PY_LEVEL = {OK: logging.DEBUG, WARNING: logging.WARNING, DISCARD: logging.WARNING}

REAL_TYPES = frozenset({"Real", "Float64"})
"""The 64-bit floating-point types (FMI 2.0 ``Real``, FMI 3.0 ``Float64``)."""

DEFAULT_LOG_CAPACITY = 200

MAX_EVENT_ITERATIONS = 100
"""FMI 3.0 event mode: most fmi3UpdateDiscreteStates calls per event."""
"""Number of FMU log messages kept per component."""


# --------------------------------------------------------------------------- the type table


class Kind(enum.Enum):
    """What a value is, independent of its width."""

    FLOAT = "float"
    INTEGER = "integer"
    BOOLEAN = "boolean"
    STRING = "string"
    BINARY = "binary"


@dataclass(frozen=True)
class FmiType:
    """One FMI variable type: everything get, set and record need to know.

    ``value_type`` is the name shared across versions (FMI 2.0 ``Real`` is ``Float64``,
    ``Integer`` is ``Int32``): connections between equal value types need no conversion.
    ``ctype`` is the element of the array passed to ``get``/``set``; ``dtype`` the numpy
    dtype of recorded values (``object`` for String and Binary). ``bits``/``signed``
    describe integers (enumerations are integers of their FMI width).
    """

    name: str
    value_type: str
    get: str
    set: str
    ctype: Any
    dtype: np.dtype
    kind: Kind
    bits: int = 0
    signed: bool = True

    @property
    def numeric(self) -> bool:
        """Numbers and booleans (exchanged through numpy buffers of :attr:`buffer_dtype`)."""
        return self.kind not in (Kind.STRING, Kind.BINARY)

    @property
    def buffer_dtype(self) -> np.dtype | None:
        """numpy dtype of the exchange buffer (memory layout of ``ctype``); None for String/Binary."""
        return np.dtype(self.ctype) if self.numeric else None

    @property
    def store(self) -> str:
        """Key of the value store this type is exchanged through (equal ctypes share one)."""
        return self.buffer_dtype.str if self.numeric else self.kind.value

    @property
    def range(self) -> tuple[int, int] | None:
        """Smallest and largest integer value (integers and enumerations), else None."""
        if self.kind is not Kind.INTEGER:
            return None
        if self.signed:
            return -(2 ** (self.bits - 1)), 2 ** (self.bits - 1) - 1
        return 0, 2 ** self.bits - 1


def _t(name: str, value_type: str, fmi: str, suffix: str, ctype: Any, dtype: Any, kind: Kind,
       bits: int = 0, signed: bool = True) -> FmiType:
    return FmiType(name, value_type, f"{fmi}Get{suffix}", f"{fmi}Set{suffix}", ctype, np.dtype(dtype), kind,
                   bits, signed)


FMI2_TYPES: Mapping[str, FmiType] = MappingProxyType({
    "Real": _t("Real", "Float64", "fmi2", "Real", c_double, np.float64, Kind.FLOAT, 64),
    "Integer": _t("Integer", "Int32", "fmi2", "Integer", c_int, np.int32, Kind.INTEGER, 32),
    "Enumeration": _t("Enumeration", "Enumeration", "fmi2", "Integer", c_int, np.int32, Kind.INTEGER, 32),
    "Boolean": _t("Boolean", "Boolean", "fmi2", "Boolean", c_int, np.bool_, Kind.BOOLEAN),
    "String": _t("String", "String", "fmi2", "String", c_char_p, object, Kind.STRING),
})
"""FMI 2.0 types (``fmi2Boolean`` is a C int: its buffer is int32, its results bool)."""

FMI3_TYPES: Mapping[str, FmiType] = MappingProxyType({
    "Float32": _t("Float32", "Float32", "fmi3", "Float32", c_float, np.float32, Kind.FLOAT, 32),
    "Float64": _t("Float64", "Float64", "fmi3", "Float64", c_double, np.float64, Kind.FLOAT, 64),
    "Int8": _t("Int8", "Int8", "fmi3", "Int8", c_int8, np.int8, Kind.INTEGER, 8),
    "UInt8": _t("UInt8", "UInt8", "fmi3", "UInt8", c_uint8, np.uint8, Kind.INTEGER, 8, False),
    "Int16": _t("Int16", "Int16", "fmi3", "Int16", c_int16, np.int16, Kind.INTEGER, 16),
    "UInt16": _t("UInt16", "UInt16", "fmi3", "UInt16", c_uint16, np.uint16, Kind.INTEGER, 16, False),
    "Int32": _t("Int32", "Int32", "fmi3", "Int32", c_int32, np.int32, Kind.INTEGER, 32),
    "UInt32": _t("UInt32", "UInt32", "fmi3", "UInt32", c_uint32, np.uint32, Kind.INTEGER, 32, False),
    "Int64": _t("Int64", "Int64", "fmi3", "Int64", c_int64, np.int64, Kind.INTEGER, 64),
    "UInt64": _t("UInt64", "UInt64", "fmi3", "UInt64", c_uint64, np.uint64, Kind.INTEGER, 64, False),
    "Enumeration": _t("Enumeration", "Enumeration", "fmi3", "Int64", c_int64, np.int64, Kind.INTEGER, 64),
    "Boolean": _t("Boolean", "Boolean", "fmi3", "Boolean", c_bool, np.bool_, Kind.BOOLEAN),
    "String": _t("String", "String", "fmi3", "String", c_char_p, object, Kind.STRING),
    "Binary": _t("Binary", "Binary", "fmi3", "Binary", POINTER(c_uint8), object, Kind.BINARY),
})
"""FMI 3.0 types (enumerations are exchanged as Int64). Clock has no entry: refused."""

UNSUPPORTED_TYPES = frozenset({"Clock"})
"""Types the master refuses wherever they are used (connections, parameters, observers)."""


def fmi_types(fmi_version: int) -> Mapping[str, FmiType]:
    """The type table of FMI ``fmi_version`` (2 or 3)."""
    return FMI2_TYPES if fmi_version == 2 else FMI3_TYPES


def _integer_fits(source: FmiType, target: FmiType) -> bool:
    lo, hi = source.range  # type: ignore[misc]
    tlo, thi = target.range  # type: ignore[misc]
    return tlo <= lo and hi <= thi


def lossless(source: FmiType, target: FmiType) -> bool:
    """Whether every value of ``source`` is exactly representable in ``target``.

    Equal value types; Float32 -> Float64; integers (and enumerations, as integers of their
    width) into wider integer ranges; integers of up to 24 bits into Float32 and up to 53
    bits into Float64 (exact in the mantissa, so Int8/16 and their unsigned kin -> Float32,
    up to Int32/UInt32 -> Float64); Boolean -> any integer or float (false = 0, true = 1).
    String and Binary convert to nothing else.
    """
    if source.value_type == target.value_type:
        return True
    if source.kind in (Kind.STRING, Kind.BINARY) or target.kind in (Kind.STRING, Kind.BINARY):
        return False
    if target.kind is Kind.BOOLEAN:
        return False
    if source.kind is Kind.BOOLEAN:
        return True
    if source.kind is Kind.FLOAT:
        return target.kind is Kind.FLOAT and target.bits >= source.bits
    if target.kind is Kind.FLOAT:
        mantissa = 24 if target.bits == 32 else 53
        return source.bits - (1 if source.signed else 0) <= mantissa
    if target.value_type == "Enumeration":
        return False  # an integer is not an item
    return _integer_fits(source, target)


# --------------------------------------------------------------------------- description


@dataclass(frozen=True)
class VariableInfo:
    """What the master needs to know about one model variable.

    ``fmi_type`` is None for types the master refuses (Clock). ``dimensions`` is empty
    for scalars; each entry of an FMI 3.0 array is a fixed size or the name of the
    structural parameter that sets it (see :meth:`FmuDescription.shape`). ``items`` maps
    an enumeration's item names to their values.
    """

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    unit: str | None
    start: str | None
    fmi_type: FmiType | None = None
    dimensions: tuple[int | str, ...] = ()
    declared_type: str | None = None
    items: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def is_real(self) -> bool:
        """True for ``Real`` (FMI 2) and ``Float64`` (FMI 3) variables."""
        return self.type in REAL_TYPES

    @property
    def is_array(self) -> bool:
        """True for FMI 3.0 array variables (with ``<Dimension>`` elements)."""
        return bool(self.dimensions)


@dataclass(frozen=True)
class FmuDescription:
    """The parts of an FMU's ``modelDescription.xml`` used by the master.

    ``output_dependencies`` maps each output name to the names of the inputs it
    depends on directly (ModelStructure), or to ``None`` when the FMU does not say;
    ``None`` is treated conservatively as "depends on every input". ``unpacked_bytes``:
    what one extraction of the FMU writes (its entries' uncompressed sizes).
    """

    path: Path
    fmi_version: int
    model_name: str
    model_identifier: str
    guid: str
    variables: Mapping[str, VariableInfo]
    output_dependencies: Mapping[str, tuple[str, ...] | None]
    can_get_set_state: bool
    can_handle_variable_step: bool
    model_description: ModelDescription = field(repr=False, compare=False)
    unpacked_bytes: int = 0

    def inputs(self) -> tuple[VariableInfo, ...]:
        """Variables with causality ``input``, in model-description order."""
        return tuple(v for v in self.variables.values() if v.causality == "input")

    def outputs(self) -> tuple[VariableInfo, ...]:
        """Variables with causality ``output``, in model-description order."""
        return tuple(v for v in self.variables.values() if v.causality == "output")

    def depends_on(self, output: str, input_: str) -> bool:
        """Whether ``output`` has a direct (feedthrough) dependency on ``input_``."""
        deps = self.output_dependencies.get(output)
        return True if deps is None else input_ in deps

    def shape(self, name: str, parameters: Mapping[str, Any] | None = None) -> tuple[int, ...]:
        """Shape of variable ``name`` (``()`` for scalars). A dimension set by a structural
        parameter takes the value given in ``parameters``, else the parameter's start."""
        var = self.variables[name]
        given = parameters or {}
        shape = []
        for dim in var.dimensions:
            if isinstance(dim, int):
                shape.append(dim)
                continue
            value = given.get(dim)
            if value is None:
                start = self.variables[dim].start
                value = int(start) if start is not None else 0
            shape.append(int(value))
        return tuple(shape)

    def size(self, name: str, parameters: Mapping[str, Any] | None = None) -> int:
        """Number of values of variable ``name`` (1 for scalars)."""
        return math.prod(self.shape(name, parameters))


_DESCRIPTIONS: dict[tuple, FmuDescription] = {}
_DESCRIPTIONS_KEPT = 64


def describe_fmu(path: str | Path) -> FmuDescription:
    """Read an FMU's model description; every unusable file raises :class:`FmuLoadError`.

    Descriptions are immutable and kept per file (path, inode, size, modification time:
    a changed file is read again), so that a system of many components of one FMU, or
    the layers that each ask, read its model description once, not once per component.
    """
    fmu_path = Path(path)
    try:
        info = fmu_path.stat()
        key = (str(fmu_path.resolve()), info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns,
               Limits.from_env())  # another limit: checked again
    except (OSError, RuntimeError, ArchiveLimitError):
        key = None
    if key is not None and key in _DESCRIPTIONS:
        return _DESCRIPTIONS[key]
    description = _describe_fmu(fmu_path)
    if key is not None:
        if len(_DESCRIPTIONS) >= _DESCRIPTIONS_KEPT:
            _DESCRIPTIONS.pop(next(iter(_DESCRIPTIONS)))
        _DESCRIPTIONS[key] = description
    return description


def _describe_fmu(fmu_path: Path) -> FmuDescription:
    if not fmu_path.is_file():
        raise FmuLoadError(fmu_path, "no such FMU file")
    if not zipfile.is_zipfile(fmu_path):
        raise FmuLoadError(fmu_path, "not an FMU (not a zip archive)")
    try:  # sizes, names and the number of variables, before anything is read from it
        with zipfile.ZipFile(fmu_path) as zf:
            unpacked = check_zip(fmu_path, zf)
            count_variables(fmu_path, zf)
    except (ArchiveLimitError, zipfile.BadZipFile, OSError) as exc:
        where = f"{exc.entry}: " if getattr(exc, "entry", None) else ""
        raise FmuLoadError(fmu_path, where + (getattr(exc, "reason", None) or str(exc))) from exc
    md = _read_model_description(fmu_path)
    if md.fmiMajorVersion not in (2, 3):
        raise FmuLoadError(fmu_path, f"FMI {md.fmiVersion} is not supported (need 2.0 or 3.0)")
    if md.coSimulation is None:
        has = [name for name, part in (("ModelExchange", md.modelExchange),
                                        ("ScheduledExecution", getattr(md, "scheduledExecution", None))) if part]
        raise FmuLoadError(
            fmu_path, f"the FMU has no CoSimulation interface (it has {' and '.join(has) or 'none'}); "
                      "the master runs co-simulation FMUs only")
    by_vr = {v.valueReference: v.name for v in md.modelVariables}
    table = fmi_types(md.fmiMajorVersion)
    variables = {v.name: _variable_info(v, table, by_vr) for v in md.modelVariables}
    return FmuDescription(
        path=fmu_path.resolve(),
        fmi_version=md.fmiMajorVersion,
        model_name=md.modelName,
        model_identifier=md.coSimulation.modelIdentifier,
        guid=md.guid,
        variables=MappingProxyType(variables),
        output_dependencies=MappingProxyType(_output_dependencies(md)),
        can_get_set_state=bool(md.coSimulation.canGetAndSetFMUstate),
        can_handle_variable_step=bool(md.coSimulation.canHandleVariableCommunicationStepSize),
        model_description=md,
        unpacked_bytes=unpacked,
    )


def _read_model_description(fmu_path: Path) -> ModelDescription:
    """FMPy's reader with its validator. Schema errors and the validator's problems that
    would make a run wrong are refused; the others give one warning each (see
    :func:`classify_problem`) and the FMU is read without the validator."""
    try:
        return fmpy.read_model_description(str(fmu_path))
    except KeyError as exc:  # zip without modelDescription.xml
        raise FmuLoadError(fmu_path, f"not an FMU ({exc.args[0]})") from exc
    except ValidationError as exc:
        return _tolerate(fmu_path, exc)
    except Exception as exc:  # FMPy and lxml raise bare Exception / XMLSyntaxError
        raise FmuLoadError(fmu_path, f"unreadable model description: {exc}") from exc


class Severity(enum.Enum):
    """What a problem FMPy's validator reports means for a run (:data:`VALIDATOR_PROBLEMS`)."""

    HARMLESS = "warning"
    """The run is not affected: one warning, the run goes on."""
    WRONG_RESULTS = "refused"
    """The master could exchange the wrong values: the FMU is refused."""


VALIDATOR_PROBLEMS: tuple[tuple[str, Severity, str], ...] = (
    (r"is of type \w+ and must have variability != \"continuous\"", Severity.HARMLESS,
     "variability only says when the value may change; the master exchanges it at communication points"),
    (r"has no start value", Severity.HARMLESS,
     "the master does not read the start value: the FMU's own value is used, and an input gets "
     "the value of its connection or parameter (0 when it has neither)"),
    (r"The combination causality=\"\w+\" and variability=\"\w+\"", Severity.HARMLESS,
     "the master uses the causality only"),
    (r"has initial=\"calculated\" but provides a start value", Severity.HARMLESS,
     "the master never sends that start value"),
    (r"has causality=\"independent\" but provides a start value", Severity.HARMLESS,
     "the master never sends a value to the independent variable"),
    (r"The unit \"[^\"]*\" of variable", Severity.HARMLESS,
     "the unit is taken by its name: connections convert only to and from units with a definition"),
    (r"The display unit", Severity.HARMLESS, "display units are not used"),
    (r"Exactly one independent variable must be defined", Severity.HARMLESS,
     "the master does not read the independent variable"),
    (r"The variable name \"[^\"]*\" .* is not unique", Severity.WRONG_RESULTS,
     "variables are looked up by name: a connection or parameter could reach the wrong one"),
    (r"has the same value reference as variable", Severity.WRONG_RESULTS,
     "a value set on one variable would change the other"),
)
"""FMPy's validator problems (:func:`fmpy.validation.validate_model_description`): a pattern
of its message, what it means for a run, and why (docs/interop.md has the table). A
problem no pattern matches gives a warning that says so."""


def classify_problem(problem: str) -> tuple[Severity, str]:
    """Severity and reason of one problem message of FMPy's validator."""
    for pattern, severity, reason in VALIDATOR_PROBLEMS:
        if re.search(pattern, problem):
            return severity, reason
    return Severity.HARMLESS, "not a problem the master knows to affect a run"


_WARNED: set[tuple[str, str]] = set()


def _tolerate(fmu_path: Path, error: ValidationError) -> ModelDescription:
    """After FMPy's validator refused ``fmu_path``: refuse schema errors and problems that
    make results wrong, warn once for each other problem and return the description."""
    from fmpy.validation import validate_model_description

    try:
        md = fmpy.read_model_description(str(fmu_path), validate=False)
    except Exception as exc:  # FMPy raises bare Exception / ValidationError while parsing
        raise FmuLoadError(fmu_path, f"invalid modelDescription.xml: {exc}") from exc
    found = list(validate_model_description(md))
    if not found or set(error.problems) - set(found):  # schema errors come before these checks
        raise FmuLoadError(fmu_path, f"invalid modelDescription.xml: {error}")
    judged = [(problem, *classify_problem(problem)) for problem in found]
    wrong = [(problem, reason) for problem, severity, reason in judged if severity is Severity.WRONG_RESULTS]
    if wrong:
        problem, reason = wrong[0]
        more = f" (and {len(wrong) - 1} more such problem(s))" if len(wrong) > 1 else ""
        raise FmuLoadError(fmu_path, f"modelDescription.xml: {problem} Refused: {reason}{more}")
    for problem, _severity, reason in judged:
        key = (str(fmu_path.resolve()), problem)
        if key not in _WARNED:
            _WARNED.add(key)
            _LOG.warning("%s: modelDescription.xml: %s Run anyway: %s (FMPy's validator flags this)",
                         fmu_path, problem, reason)
    return md


def _variable_info(v: Any, table: Mapping[str, FmiType], by_vr: Mapping[int, str]) -> VariableInfo:
    unit = v.unit
    declared = v.declaredType
    if unit is None and declared is not None:
        unit = declared.unit
    dims: list[int | str] = []
    for d in getattr(v, "dimensions", None) or ():
        if d.start is not None:
            dims.append(int(d.start))
        else:
            dims.append(by_vr[d.valueReference])
    items: dict[str, int] = {}
    if v.type == "Enumeration" and declared is not None:
        items = {item.name: int(item.value) for item in declared.items}
    return VariableInfo(
        name=v.name,
        value_reference=int(v.valueReference),
        type=v.type,
        causality=v.causality,
        variability=v.variability,
        unit=unit,
        start=v.start,
        fmi_type=table.get(v.type),
        dimensions=tuple(dims),
        declared_type=declared.name if declared is not None else None,
        items=MappingProxyType(items),
    )


def _output_dependencies(md: ModelDescription) -> dict[str, tuple[str, ...] | None]:
    deps: dict[str, tuple[str, ...] | None] = {}
    for unknown in md.outputs:
        if unknown.dependencies is None:
            deps[unknown.variable.name] = None
        else:
            deps[unknown.variable.name] = tuple(
                d.name for d in unknown.dependencies if d.causality == "input"
            )
    for v in md.modelVariables:  # outputs missing from ModelStructure: unknown
        if v.causality == "output":
            deps.setdefault(v.name, None)
    return deps


# --------------------------------------------------------------------------- logging


@dataclass(frozen=True)
class LogMessage:
    """One message an FMU sent through the FMI logger callback."""

    status: int
    category: str
    message: str
    order: int = field(default_factory=lambda: next(_ARRIVALS), compare=False)
    """Arrival number (process-wide): messages taken over later keep their place."""

    def __str__(self) -> str:
        label = _STATUS_NAMES[self.status] if 0 <= self.status < 6 else str(self.status)
        return f"[{label}] {self.category}: {self.message}"


_ARRIVALS = itertools.count()

FMU_RECORD = "fmu_message"
"""Attribute of the log records that carry an FMU's message: ``(component, status,
category, message)``, the text with its control characters escaped (what the CLI
counts, shows once and writes to ``fmu.log``)."""


class LogBuffer:
    """Bounded per-component buffer of FMU log messages (oldest dropped first).

    Every message is also forwarded to the Python logger ``ehss_fmi.master.fmi``
    (debug for ok, warning for warning/discard, error above) with the attribute
    :data:`FMU_RECORD`, so nothing is lost even when the buffer wraps. The text is the
    FMU's with control characters escaped (:func:`ehss_fmi.terminal.escape_controls`):
    an FMU's bytes never reach a terminal raw.
    """

    def __init__(self, component: str, capacity: int = DEFAULT_LOG_CAPACITY) -> None:
        self.component = component
        self._messages: deque[LogMessage] = deque(maxlen=capacity)
        self.received = 0
        """Messages received so far."""
        self.warnings = 0
        """Messages of status warning received so far."""

    def append(self, status: int, category: bytes | None, message: bytes | None, echo: bool = True) -> None:
        """Store one message (called from the C logger callback); ``echo``: also log it."""
        entry = LogMessage(status, _decode(category), _decode(message))
        self._messages.append(entry)
        self.received += 1
        self.warnings += status == WARNING
        if echo:
            _log_fmu_message(self.component, entry)

    def adopt(self, entries: Sequence[LogMessage]) -> None:
        """Take over messages that reached no buffer, in their order of arrival."""
        merged = sorted([*self._messages, *entries], key=lambda m: m.order)
        self._messages = deque(merged, maxlen=self._messages.maxlen)

    def last(self, count: int = 5) -> tuple[str, ...]:
        """The ``count`` most recent messages as text, oldest first."""
        items = list(self._messages)[-count:] if count > 0 else []
        return tuple(str(m) for m in items)

    def for_error(self, count: int = 5) -> tuple[str, ...]:
        """What an error line shows: the ``count`` most recent messages, oldest first,
        without the ok-status ones when a message of another status is there (an ok
        message such as the native loader's "the host process already provides Python"
        says nothing about the failure; ``fmu.log`` and ``--debug`` keep every message)."""
        items = list(self._messages)
        failing = [m for m in items if m.status != OK]
        chosen = (failing or items)[-count:] if count > 0 else []
        return tuple(str(m) for m in chosen)

    def __len__(self) -> int:
        return len(self._messages)


class _LogRouter:
    """Routes FMI 2 log messages to the buffer of the instance that sent them.

    FMPy's variadic-formatting proxy (``fmpy.logging.addLoggerProxy``) keeps ONE
    logger per process: the one installed last receives the messages of every
    instance. So every instance installs the same router and identifies itself
    through ``componentEnvironment`` (a small integer key), which FMI passes back
    with each message.

    Some FMUs pass another ``componentEnvironment`` (20-sim's do) or another instance
    name. Such a message goes to the instance whose component pointer it passes, else to
    the instance of that name, else to the only live instance, else it waits in
    :attr:`orphans` (marked with the name it came with) until the next failed call takes
    it (:meth:`FmuInstance._fail`: the message most likely came from the call that failed).
    """

    def __init__(self) -> None:
        self._sinks: dict[int, LogBuffer] = {}
        self._components: dict[int, LogBuffer] = {}
        self._next = 1
        self.orphans: deque[LogMessage] = deque(maxlen=DEFAULT_LOG_CAPACITY)

    def register(self, sink: LogBuffer) -> int:
        key = self._next
        self._next += 1
        self._sinks[key] = sink
        return key

    def register_component(self, component: int | None, sink: LogBuffer) -> None:
        """Also route messages whose environment is the instance's fmi2Component."""
        if component:
            self._components[component] = sink

    def unregister(self, key: int) -> None:
        sink = self._sinks.pop(key, None)
        self._components = {c: s for c, s in self._components.items() if s is not sink}
        if not self._sinks:
            self.orphans.clear()  # no instance left that could have sent them

    def _sink(self, env: int | None, name: bytes | None) -> LogBuffer | None:
        sink = self._sinks.get(env or 0) or self._components.get(env or 0)
        if sink is not None:
            return sink
        named = [s for s in self._sinks.values() if s.component == _decode(name)]
        if len(named) == 1:
            return named[0]
        return next(iter(self._sinks.values())) if len(self._sinks) == 1 else None

    def __call__(self, env: int | None, name: bytes | None, status: int, category: bytes,
                 message: bytes) -> None:
        sink = self._sink(env, name)
        if sink is None:  # no instance of that environment or name: the failing call takes it
            _log_fmu_message(_decode(name), LogMessage(status, _decode(category), _decode(message)))
            sent = _decode(name)
            self.orphans.append(LogMessage(status, _decode(category), _decode(message)
                                           + f" (logged as {sent!r}, with an unknown componentEnvironment)"))
            return
        sink.append(status, category, message)

    def take_orphans(self, sink: LogBuffer) -> None:
        """Move the messages no instance could be found for into ``sink`` (already logged)."""
        sink.adopt(list(self.orphans))
        self.orphans.clear()


_ROUTER = _LogRouter()
_ROUTER_C: list[Any] = []


def _router_logger(logger_type: Any) -> Any:
    """The router as one C function for the whole process, never freed: FMPy's proxy
    keeps the logger installed last for every FMI 2 instance (also FMPy's own default
    callbacks), so a per-instance function would dangle once its instance is gone."""
    if not _ROUTER_C:
        _ROUTER_C.append(logger_type(_ROUTER))
    return _ROUTER_C[0]


def _decode(raw: bytes | None) -> str:
    """An FMU's bytes as text, control characters escaped."""
    if raw is None:
        return ""
    return escape_controls(raw.decode("utf-8", errors="replace"))


def _log_fmu_message(component: str, entry: LogMessage) -> None:
    level = _PY_LEVEL.get(entry.status, logging.ERROR)
    if _LOG.isEnabledFor(level):
        _LOG.log(level, "%s: %s", component, entry, extra={
            FMU_RECORD: (component, entry.status, entry.category, entry.message)})


FMU_LOG_LIMIT = 64 * 1024**2
"""Largest ``fmu.log`` (bytes): what comes after is counted, not written."""


class FmuLogFile(logging.Handler):
    """Writes the FMUs' messages (records with :data:`FMU_RECORD`) and the master's
    warnings to a file: each distinct message in full, once, numbered; at the end how
    often each repeated one came. At most ``limit`` bytes (then one line says how many
    messages were left out). The file is created with the first message."""

    def __init__(self, path: str | Path, limit: int = FMU_LOG_LIMIT) -> None:
        super().__init__(logging.DEBUG)
        self.path = Path(path)
        self.limit = limit
        self.written = 0
        self.dropped = 0
        self._counts: dict[tuple, list[int]] = {}  # key -> [number, count]
        self._stream: Any = None

    def emit(self, record: logging.LogRecord) -> None:
        fields = getattr(record, FMU_RECORD, None)
        key = fields if fields is not None else (record.getMessage(),)
        seen = self._counts.get(key)
        if seen is not None:
            seen[1] += 1
            return
        self._counts[key] = [len(self._counts) + 1, 1]
        text = f"#{len(self._counts)} {record.levelname.lower()}: {record.getMessage()}\n"
        if self.written + len(text) > self.limit:
            self.dropped += 1
            return
        self._write(text)

    def _write(self, text: str) -> None:
        if self._stream is None:
            self._stream = open(self.path, "a", encoding="utf-8")
        self._stream.write(text)
        self.written += len(text)

    def close(self) -> None:
        repeated = [(n, c) for n, c in self._counts.values() if c > 1]
        if repeated:
            self._write("".join(f"#{n} came {c} times\n" for n, c in repeated))
        if self.dropped:
            self._write(f"... {self.dropped} more distinct message(s) not written (the limit of "
                        f"{self.limit} bytes of this file)\n")
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        super().close()


@contextmanager
def log_to_file(path: str | Path) -> Iterator[FmuLogFile]:
    """While in the block, the FMU messages and warnings that the master logs (logger
    ``ehss_fmi.master``, at its level) also go to ``path`` (:class:`FmuLogFile`)."""
    logger = logging.getLogger("ehss_fmi.master")
    handler = FmuLogFile(path)
    logger.addHandler(handler)
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        handler.close()


# --------------------------------------------------------------------------- instances


def _safe(name: str) -> str:
    """A component name as part of a folder name (any character outside [A-Za-z0-9_.-]
    becomes '_', so that a name from an SSD never becomes a path)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:40] or "fmu"


class Channel:
    """One get or set call: value references of one FMI type and where their values live.

    ``values`` is a contiguous numpy array of the type's :attr:`FmiType.buffer_dtype`
    (numeric types; usually a view of a master-owned store) or, for String and Binary, a
    Python list whose items ``offset .. offset + n_values`` hold ``str`` / ``bytes``.
    ``n_values`` counts array elements (FMI 3.0 ``nValues``).
    """

    def __init__(self, fmi_type: FmiType, refs: Sequence[int], values: Any, n_values: int | None = None,
                 offset: int = 0) -> None:
        self.type = fmi_type
        self.refs = (c_uint * len(refs))(*refs)
        self.n_refs = len(refs)
        self.n_values = len(refs) if n_values is None else n_values
        self.values = values
        self.offset = offset
        if fmi_type.numeric:
            if (not isinstance(values, np.ndarray) or values.dtype != fmi_type.buffer_dtype
                    or not values.flags.c_contiguous or values.size != self.n_values):
                raise ValueError(f"{fmi_type.name} channel needs a contiguous {fmi_type.buffer_dtype} array "
                                 f"of {self.n_values} values")
        elif len(values) < offset + self.n_values:
            raise ValueError(f"{fmi_type.name} channel needs a list of at least {offset + self.n_values} items")


class NativeKind(enum.IntEnum):
    """What a :class:`NativeCall` calls (the numbering of ``EHSS_*`` in kernel.c)."""

    GET_SET2 = 0  # fmi2Get/SetX(c, vr, nvr, values)
    GET_SET3 = 1  # fmi3Get/SetX(c, vr, nvr, values, nValues)
    DO_STEP2 = 2  # fmi2DoStep(c, t, h, noSetFMUStatePriorToCurrentPoint = true)
    DO_STEP3 = 5  # fmi3DoStep(c, t, h, true, &eventHandlingNeeded, &terminateSimulation, &earlyReturn, &lastSuccessfulTime)


@dataclass(frozen=True)
class NativeCall:
    """One hot-path FMI call as data, for a loop in C (:mod:`ehss_fmi.master.kernel`): the
    C function's address and the arguments the Python closure passes (addresses of the
    value-reference array and of the value buffer, which the closure keeps alive). The
    status goes through ``instance``'s policy (``name``: the FMI function)."""

    kind: NativeKind
    function: int
    component: int
    instance: FmuInstance
    name: str
    refs: int = 0
    n_refs: int = 0
    values: int = 0
    n_values: int = 0
    step: float = 0.0
    last_from: float = math.inf
    """From this communication point on (s) the step is :func:`final_step` to ``stop``."""
    stop: float = math.inf
    origin: float = math.nan
    """The start of the time grid (s): each step ends on the next grid point
    (:func:`grid_step`); NaN: every step is ``step``."""
    flags: tuple[int, ...] = ()
    """fmi3DoStep: the addresses of its four output arguments."""


def _c_function(call: Any) -> int | None:
    """The address of a ctypes function returning ``int`` (FMPy's raw FMI function), else None."""
    if getattr(call, "restype", None) is not c_int:
        return None
    return cast(call, c_void_p).value


EXTRACTION_PREFIX = "ehss_"
"""Extraction folders are ``$TMPDIR/ehss_p<pid>_<component>_<random>``."""
_EXTRACTION_NAME = re.compile(rf"{EXTRACTION_PREFIX}p([0-9]+)_[A-Za-z0-9_.-]+")
_STALE_CHECKED: list[bool] = []


def _folder_size(path: Path) -> int:
    """Bytes of the regular files under ``path``; what vanishes meanwhile counts 0 (the
    supervisor of the dead process, or another run, may be removing the folder too)."""
    total = 0
    for folder, _dirs, files in os.walk(path):  # os.walk skips folders it cannot list
        for name in files:
            try:
                info = os.lstat(os.path.join(folder, name))
            except OSError:
                continue
            if stat.S_ISREG(info.st_mode):
                total += info.st_size
    return total


def remove_stale_extractions(directory: str | Path | None = None) -> list[Path]:
    """Remove the FMU extraction folders of ours that a killed process left behind.

    A folder in ``directory`` (default: the temporary directory) named as
    :data:`EXTRACTION_PREFIX` folders are, owned by this user, whose process (the pid in
    its name) no longer exists. A live process's folders are never touched. Logs one
    note with the count and size; returns the removed folders.
    """
    root = Path(directory) if directory is not None else Path(tempfile.gettempdir())
    uid = os.geteuid() if hasattr(os, "geteuid") else None
    removed: list[Path] = []
    size = 0
    try:
        entries = list(os.scandir(root))
    except OSError:
        return removed
    for entry in entries:
        match = _EXTRACTION_NAME.fullmatch(entry.name)
        if match is None or int(match.group(1)) == os.getpid():
            continue
        try:
            info = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if not stat.S_ISDIR(info.st_mode) or (uid is not None and info.st_uid != uid):
            continue
        if supervision.process_alive(int(match.group(1))):
            continue
        path = Path(entry.path)
        size += _folder_size(path)
        shutil.rmtree(path, ignore_errors=True)
        if not path.exists():
            removed.append(path)
    if removed:
        # expected after a kill: a note (its own logger: the CLI hides this module's INFO records)
        logging.getLogger("ehss_fmi.master.cleanup").info(
            "removed %d FMU extraction folder(s) (%.1f MB) that killed runs left in %s",
            len(removed), size / 1e6, root, extra=NOTE)
    return removed


_PLATFORM_FOLDERS = frozenset({fmpy.platform, fmpy.platform_tuple})
"""The ``binaries/`` folders FMPy loads from here: FMI 2.0 ``linux64``, FMI 3.0 ``x86_64-linux``."""


def needed_to_load(entry: str) -> bool:
    """Whether an FMU's entry (a normalized name, ``a/b/c``) is extracted to load it:
    every entry but ``documentation/`` and the ``binaries/`` of other platforms (FMPy
    loads ``binaries/<platform>/<modelIdentifier>``, with that folder as the working
    directory while it loads). The archive checks still cover every entry."""
    top, _, rest = entry.partition("/")
    if top == "documentation":
        return False
    return top != "binaries" or not rest or rest.partition("/")[0] in _PLATFORM_FOLDERS


class FmuInstance:
    """One instantiated FMI 2.0 or 3.0 co-simulation FMU (use :func:`open_fmu`).

    The FMU is extracted (what loading needs: :func:`needed_to_load`) to a private
    temporary directory that :meth:`close` removes; :meth:`close` is idempotent and
    also frees the FMI instance. The first instance of a process removes the extraction
    folders that killed processes left (:func:`remove_stale_extractions`).
    """

    def __init__(self, description: FmuDescription, name: str, log_capacity: int) -> None:
        self.description = description
        self.name = name
        self.fmi3 = description.fmi_version == 3
        self.types = fmi_types(description.fmi_version)
        self.log = LogBuffer(name, log_capacity)
        self._warned_at = 0  # warning messages of the FMU that explained a warning status
        self.time: float | None = None  # last communication point seen
        if not _STALE_CHECKED:
            _STALE_CHECKED.append(True)
            remove_stale_extractions()
        self.unzip_dir = Path(tempfile.mkdtemp(prefix=f"{EXTRACTION_PREFIX}p{os.getpid()}_{_safe(name)}_"))
        supervision.created(self.unzip_dir, supervision.DIRECTORY)  # removed if the process dies
        self._fmu: Any = None
        self._instantiated = False
        self._closed = False
        self._failed = False
        self._fatal = False
        self.structural_values: Mapping[str, Any] = {}
        self.event_mode = False    # FMI 3.0: instantiate with eventModeUsed (set before instantiate)
        self.early_return = False  # FMI 3.0: instantiate with earlyReturnAllowed
        self.events = 0            # event iterations handled (event mode)
        try:
            extract_zip(description.path, self.unzip_dir, select=needed_to_load)  # checked: names, sizes
            supervision.enter(supervision.label(name, "loading its binary"), None)
            self._fmu = self._load()
            supervision.left()
        except ArchiveLimitError as exc:
            self.close()
            raise FmuLoadError(description.path, f"cannot extract: {exc.reason}") from exc
        except (OSError, zipfile.BadZipFile) as exc:
            self.close()
            raise FmuLoadError(description.path, f"cannot extract: {exc}") from exc
        except Exception as exc:  # FMPy raises bare Exception for missing binaries
            self.close()
            raise FmuLoadError(description.path, f"cannot load binary: {exc}") from exc

    def _fn(self, suffix: str) -> str:
        return f"fmi{3 if self.fmi3 else 2}{suffix}"

    def _load(self) -> Any:
        if self.fmi3:
            from fmpy.fmi3 import FMU3Slave as slave
        else:
            from fmpy.fmi2 import FMU2Slave as slave
        return slave(
            guid=self.description.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=self.description.model_identifier,
            instanceName=self.name,
        )

    def instantiate(self) -> None:
        """Create the FMI instance with a logger that fills :attr:`log`."""
        function = self._fn("InstantiateCoSimulation" if self.fmi3 else "Instantiate")
        supervision.enter(supervision.label(self.name, function), None)
        try:
            if self.fmi3:
                log = self.log

                def logger(_env: object, status: int, category: bytes, message: bytes) -> None:
                    log.append(status, category, message)

                # event mode and early return only when the component asks (capabilities.py)
                self._fmu.instantiate(loggingOn=True, logMessage=logger, eventModeUsed=self.event_mode,
                                      earlyReturnAllowed=self.early_return)
            else:
                self._fmu.instantiate(callbacks=self._fmi2_callbacks(), loggingOn=True)
        except Exception as exc:  # FMPy raises bare Exception on a NULL instance
            raise FmuCallError(self.name, function, FATAL, None, self.log.for_error(), str(exc)) from exc
        finally:
            supervision.left()
        self._instantiated = True
        self._c = self._fmu.component
        if not self.fmi3:
            _ROUTER.register_component(self._c, self.log)
        self._step = getattr(self._fmu, self._fn("DoStep"))
        if self.fmi3:
            self._event, self._terminate_flag, self._early = c_bool(), c_bool(), c_bool()
            self._last_time = c_double()
            self._step_refs = (byref(self._event), byref(self._terminate_flag), byref(self._early),
                               byref(self._last_time))

    def _fmi2_callbacks(self) -> Any:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        self._log_key = _ROUTER.register(self.log)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _router_logger(fmi2CallbackLoggerTYPE)
        callbacks.componentEnvironment = self._log_key
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        _add_logger_proxy(callbacks)
        self._callbacks = callbacks  # keep the C callbacks alive
        return callbacks

    # -- status policy: the single choke point
    def _fail(self, function: str, status: int, time: float | None) -> Exception:
        """Build the exception for a non-ok status (the caller raises it). A discarded
        fmi2DoStep after which fmi2GetBooleanStatus(fmi2Terminated) is true and
        fmi2LastSuccessfulTime is past the step's start is the FMU asking to end the run:
        :class:`TerminationRequested` at that time. One that got no further than the start
        is a refused step whatever fmi2Terminated says (PythonFMU says true after every
        refused step)."""
        if _ROUTER.orphans:
            _ROUTER.take_orphans(self.log)
        log = self.log.for_error()
        if status == DISCARD:
            if function == "fmi2DoStep" and time is not None:
                reached = self._terminated_at()
                if reached is not None and reached > time:
                    return TerminationRequested(self.name, reached)
            return StepDiscarded(self.name, function, time if time is not None else float("nan"), log)
        self._failed = True
        self._fatal = self._fatal or status >= FATAL
        return FmuCallError(self.name, function, status, time, log)

    def _terminated_at(self) -> float | None:
        """FMI 2.0 after a discarded doStep: fmi2LastSuccessfulTime (s; NaN if the FMU does not
        say) when fmi2GetBooleanStatus(fmi2Terminated) is true, else None."""
        from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

        terminated, reached = c_int(0), c_double(math.nan)
        try:
            self._fmu.fmi2GetBooleanStatus(self._c, fmi2Terminated, byref(terminated))
        except (FMICallException, AttributeError):  # an FMU that cannot tell: a plain discard
            return None
        if not terminated.value:
            return None
        try:
            self._fmu.fmi2GetRealStatus(self._c, fmi2LastSuccessfulTime, byref(reached))
        except (FMICallException, AttributeError):
            return math.nan  # not past the start: a refused step
        return reached.value

    def _warned(self, function: str, time: float | None) -> None:
        """A call returned warning: said unless the FMU said it itself (a warning message of
        its own for this status, counted: the C kernel reports a segment's warnings after
        the segment, its messages came during it)."""
        used = getattr(self, "_warned_at", 0)  # also for classes that share this method
        explained = self.log.warnings > used
        self._warned_at = used + 1 if explained else self.log.warnings
        last = self.log.last(1)
        _LOG.log(logging.DEBUG if explained else logging.WARNING,
                 "%s: %s returned warning at t=%s%s", self.name, function, time,
                 f": {last[0]}" if last else "",
                 extra={FMU_RECORD: (self.name, WARNING, function, "returned warning"
                                     + (f": {last[0]}" if last else ""))})

    def _caller(self, function: str) -> Callable[..., int]:
        """What the hot path calls for ``function``: a callable returning its FMI status,
        which the caller checks as FMPy's ``_call`` would (above warning is a failure).

        That is the ctypes function behind FMPy's wrapper (argument and result types set by
        FMPy): the same call without FMPy's two Python frames. When FMPy logs the calls
        (``fmiCallLogger`` set) or exposes no such function, it is FMPy's wrapper, with
        its exception turned back into the status."""
        functions = getattr(self._fmu, "_functions", None)
        raw = functions.get(function) if isinstance(functions, dict) else None
        if (getattr(self._fmu, "fmiCallLogger", None) is None
                and getattr(raw, "restype", None) is c_int):
            return raw
        wrapper = getattr(self._fmu, function)

        def through_fmpy(*args: Any) -> int:
            try:
                return wrapper(*args)
            except FMICallException as exc:
                return exc.status

        return through_fmpy

    def _call(self, function: str, *args: Any, time: float | None = None) -> Any:
        """Call FMPy's low-level ``function`` with the status policy applied."""
        supervision.enter(supervision.label(self.name, function), time)
        try:
            result = getattr(self._fmu, function)(*args)
        except FMICallException as exc:
            raise self._fail(function, exc.status, time) from None
        finally:
            supervision.left()
        if result == WARNING and isinstance(result, int):
            self._warned(function, time)
        return result

    # -- life cycle
    def enter_initialization(self, start: float, stop: float, tolerance: float | None) -> None:
        """Set up the experiment (FMI 2) and enter initialization mode. Times in s."""
        self.time = start
        if self.fmi3:
            self._call("fmi3EnterInitializationMode", self._c, c_bool(tolerance is not None), tolerance or 0.0,
                       start, c_bool(True), stop, time=start)
        else:
            self._call("fmi2SetupExperiment", self._c, tolerance is not None, tolerance or 0.0, start, True, stop,
                       time=start)
            self._call("fmi2EnterInitializationMode", self._c, time=start)

    def exit_initialization(self) -> None:
        """Leave initialization mode (with event mode used: through event mode to step mode)."""
        self._call(self._fn("ExitInitializationMode"), self._c, time=self.time)
        if self.fmi3 and self.event_mode:
            self._handle_events(self.time, enter=False)

    def _handle_events(self, time: float | None, enter: bool = True) -> None:
        """FMI 3.0 event mode: (enter it,) update discrete states until they settle, back
        to step mode. A terminate request raises :class:`TerminationRequested`."""
        if enter:
            self._call("fmi3EnterEventMode", self._c, time=time)
        flags = [c_bool() for _ in range(5)]
        next_time = c_double()
        for _ in range(MAX_EVENT_ITERATIONS):
            self._call("fmi3UpdateDiscreteStates", self._c, *(byref(f) for f in flags), byref(next_time), time=time)
            if flags[1].value:
                raise TerminationRequested(self.name, time if time is not None else float("nan"))
            if not flags[0].value:
                break
        else:
            raise FmuCallError(self.name, "fmi3UpdateDiscreteStates", ERROR, time, self.log.for_error(),
                               f"discrete states still need an update after {MAX_EVENT_ITERATIONS} iterations")
        self.events += 1
        self._call("fmi3EnterStepMode", self._c, time=time)

    def _after_step(self, time: float, step: float) -> None:
        """FMI 3.0, slow path after a doStep that asked for event handling or returned early:
        handle the event (event mode), then finish the interval from lastSuccessfulTime."""
        end = time + step
        while True:
            if self._event.value and self.event_mode:
                self._handle_events(self._last_time.value)
            if not (self._early.value and self.early_return):
                return
            reached = self._last_time.value
            if reached >= end - 1e-12 * max(abs(end), step):
                return
            self._early.value = self._event.value = False
            supervision.enter(supervision.label(self.name, "fmi3DoStep"), reached)
            try:
                status = self._step(self._c, reached, end - reached, True, *self._step_refs)
            except FMICallException as exc:
                raise self._fail("fmi3DoStep", exc.status, reached) from None
            if status:
                self._warned("fmi3DoStep", reached)
            if self._terminate_flag.value:
                raise TerminationRequested(self.name, self._last_time.value if self._early.value else end)

    def configure(self, structural: Mapping[str, Any]) -> None:
        """FMI 3.0: set structural parameters in configuration mode (before initialization)."""
        if not structural:
            return
        if not self.fmi3:
            raise TypeError(f"{self.name}: structural parameters are FMI 3.0 only")
        self.structural_values = dict(structural)
        self._call("fmi3EnterConfigurationMode", self._c, time=self.time)
        for name, value in structural.items():
            self.set_value(name, value)
        self._call("fmi3ExitConfigurationMode", self._c, time=self.time)

    # -- exchange (hot path)
    def configure_io(self, inputs: Sequence[Channel], outputs: Sequence[Channel]) -> None:
        """Bind the channels used by the hot path: :meth:`write_inputs` makes one set call
        per input channel, :meth:`read_outputs` one get call per output channel."""
        self.write_inputs = self._sequence([self._transfer(ch, write=True) for ch in inputs])
        self.read_outputs = self._sequence([self._transfer(ch, write=False) for ch in outputs])

    @staticmethod
    def _sequence(calls: list[Callable[[float], None]]) -> Callable[[float], None]:
        """One operation making ``calls`` in order; its ``native`` attribute is the calls as
        :class:`NativeCall` data when each has them, else None (see :meth:`_transfer`)."""
        if len(calls) == 1:
            return calls[0]
        if not calls:
            def nothing(time: float) -> None:
                return None

            nothing.native = ()  # type: ignore[attr-defined]
            return nothing
        calls_ = tuple(calls)

        def each(time: float) -> None:
            for call in calls_:
                call(time)

        natives = [getattr(call, "native", None) for call in calls_]
        each.native = (None if any(n is None for n in natives)  # type: ignore[attr-defined]
                       else tuple(c for n in natives for c in n))
        return each

    def write_inputs(self, time: float) -> None:  # replaced per instance by configure_io
        """Send the configured input values to the FMU (one set call per type; ``time`` in s)."""
        raise RuntimeError("configure_io() first")

    def read_outputs(self, time: float) -> None:  # replaced per instance by configure_io
        """Fill the configured output values from the FMU (one get call per type; ``time`` in s)."""
        raise RuntimeError("configure_io() first")

    def _transfer(self, channel: Channel, write: bool) -> Callable[[float], None]:
        """Closure doing one get/set call of ``channel`` (all lookups bound once)."""
        t = channel.type
        name = t.set if write else t.get
        c, fail, warned = self._c, self._fail, self._warned
        vr, nvr, n = channel.refs, channel.n_refs, channel.n_values
        crumb, site = supervision.CALL, supervision.label(self.name, name)  # the breadcrumb
        if t.numeric:
            ptr = channel.values.ctypes.data_as(POINTER(t.ctype))
            call = self._caller(name)
            # ctypes objects of the declared types: ctypes converts none of them per call
            args = ((c_void_p(c), vr, c_size_t(nvr), ptr, c_size_t(n)) if self.fmi3
                    else (c_void_p(c), vr, c_size_t(nvr), ptr))

            def transfer(time: float) -> None:
                crumb[0] = site
                status = call(*args)
                if status:
                    if status > WARNING:
                        raise fail(name, status, time)
                    warned(name, time)

            address = _c_function(call)
            transfer.native = None if address is None else (NativeCall(  # type: ignore[attr-defined]
                NativeKind.GET_SET3 if self.fmi3 else NativeKind.GET_SET2, address, c or 0, self, name,
                addressof(vr), nvr, channel.values.ctypes.data, n),)
            return transfer
        return self._object_transfer(channel, name, getattr(self._fmu, name), write)

    def _object_transfer(self, channel: Channel, name: str, function: Any, write: bool) -> Callable[[float], None]:
        """String and Binary: copied between the FMU's buffers and Python ``str``/``bytes``."""
        c, fail, warned = self._c, self._fail, self._warned
        vr, nvr, n = channel.refs, channel.n_refs, channel.n_values
        store, first = channel.values, channel.offset
        binary = channel.type.kind is Kind.BINARY
        raw = (channel.type.ctype * n)()
        sizes = (c_size_t * n)()
        if binary:
            args = (c, vr, nvr, sizes, raw, n)
        else:
            args = (c, vr, nvr, raw, n) if self.fmi3 else (c, vr, nvr, raw)
        keep: list[Any] = [None] * n
        crumb, site = supervision.CALL, supervision.label(self.name, name)

        def call(time: float) -> None:
            crumb[0] = site
            try:
                status = function(*args)
            except FMICallException as exc:
                raise fail(name, exc.status, time) from None
            if status:
                warned(name, time)

        if write:
            def put(time: float) -> None:
                for j in range(n):
                    value = store[first + j]
                    if binary:
                        data = bytes(value)
                        buf = (c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")
                        keep[j] = buf
                        raw[j] = cast(buf, POINTER(c_uint8))
                        sizes[j] = len(data)
                    else:
                        raw[j] = str(value).encode("utf-8")
                call(time)

            return put

        def get(time: float) -> None:
            call(time)
            for j in range(n):
                if binary:
                    store[first + j] = string_at(raw[j], sizes[j]) if sizes[j] else b""
                else:
                    text = raw[j]
                    store[first + j] = text.decode("utf-8", errors="replace") if text is not None else ""

        return get

    def stepper(self, step: float, stop: float | None = None, start: float | None = None) -> Callable[[float], None]:
        """Closure ``f(t)`` doing ``doStep(t, step)`` with the status policy (s). With
        ``start`` (and ``stop``), the communication points are ``start + n*step`` and each
        step ends on the next one (:func:`grid_step`), the last exactly on ``stop``
        (:func:`final_step`)."""
        c, fail, warned, me = self._c, self._fail, self._warned, self
        do_step = self._caller(self._fn("DoStep"))
        crumb, clock, site = supervision.CALL, supervision.TIME, supervision.label(self.name, self._fn("DoStep"))
        last_from = math.inf if stop is None else stop - 1.5 * step
        origin = math.nan if start is None else start
        if not self.fmi3:
            component, h, no_prior = c_void_p(c), c_double(step), c_int(1)

            def advance2(time: float) -> None:
                me.time = clock[0] = time
                crumb[0] = site
                status = do_step(component, time, h if origin != origin else grid_step(time, origin, step)
                                 if time < last_from else final_step(time, stop), no_prior)
                if status:
                    if status > WARNING:
                        raise fail("fmi2DoStep", status, time)
                    warned("fmi2DoStep", time)

            address = _c_function(do_step)
            advance2.native = None if address is None else (NativeCall(  # type: ignore[attr-defined]
                NativeKind.DO_STEP2, address, c or 0, self, "fmi2DoStep", step=step, last_from=last_from,
                stop=math.inf if stop is None else stop, origin=origin),)
            return advance2
        e, term, early, last = self._step_refs
        flag, name = self._terminate_flag, self.name
        event_flag, early_flag = self._event, self._early
        slow = self._after_step if (self.event_mode or self.early_return) else None

        reached = self._last_time

        def advance3(time: float) -> None:
            me.time = clock[0] = time
            crumb[0] = site
            h = (step if origin != origin else grid_step(time, origin, step)) if time < last_from \
                else final_step(time, stop)
            status = do_step(c, time, h, True, e, term, early, last)
            if status:
                if status > WARNING:
                    raise fail("fmi3DoStep", status, time)
                warned("fmi3DoStep", time)
            if flag.value:  # the step is done (to lastSuccessfulTime if it returned early)
                raise TerminationRequested(name, reached.value if early_flag.value else time + h)
            if slow is not None and (event_flag.value or early_flag.value):
                slow(time, h)

        address = _c_function(do_step)
        advance3.native = None if address is None or slow is not None else (NativeCall(  # type: ignore[attr-defined]
            NativeKind.DO_STEP3, address, c or 0, self, "fmi3DoStep", step=step, last_from=last_from,
            stop=math.inf if stop is None else stop, origin=origin,
            flags=tuple(addressof(x) for x in (event_flag, flag, early_flag, reached))),)
        return advance3

    def step_end(self, time: float, step: float, stop: float | None, origin: float = math.nan) -> float:
        """Where a step from ``time`` (s) after which the FMU asked to end the run got to:
        lastSuccessfulTime after an early return, else the end of the step (as
        :meth:`stepper`'s closure says in its :class:`TerminationRequested`)."""
        last_from = math.inf if stop is None else stop - 1.5 * step
        if self._early.value:
            return self._last_time.value
        if time >= last_from:
            return time + final_step(time, stop)  # type: ignore[arg-type]
        return time + (step if origin != origin else grid_step(time, origin, step))

    def do_step(self, time: float, step: float) -> None:
        """Advance from communication point ``time`` by ``step`` (both in s)."""
        self.stepper(step)(time)

    # -- access by name (initialization, tests; allocates)
    def _channel(self, name: str, values: Sequence[Any] | None = None) -> Channel:
        info = self.description.variables[name]
        if info.fmi_type is None:
            raise TypeError(f"{self.name}.{name}: {info.type} variables are not supported")
        t = info.fmi_type
        n = self._size(name)
        if t.numeric:
            buf = np.zeros(n, dtype=t.buffer_dtype)
            if values is not None:
                buf[:] = values
            return Channel(t, [info.value_reference], buf, n)
        return Channel(t, [info.value_reference], list(values) if values is not None else [None] * n, n)

    def _size(self, name: str) -> int:
        return self.description.size(name, self.structural_values)

    def set_value(self, name: str, value: Any) -> None:
        """Set one variable by name (parameters, start values): a scalar, or a flat
        sequence for an array. Numbers must already be exact for integer types."""
        info = self.description.variables[name]
        t = info.fmi_type
        if t is None:
            raise TypeError(f"{self.name}.{name}: cannot set a {info.type} variable")
        values = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value]
        convert = {Kind.FLOAT: float, Kind.INTEGER: int, Kind.BOOLEAN: bool, Kind.STRING: str,
                   Kind.BINARY: bytes}[t.kind]
        channel = self._channel(name, [convert(v) for v in values])
        self._transfer(channel, write=True)(self.time)  # type: ignore[arg-type]

    def get_value(self, name: str) -> Any:
        """Read one variable by name: a Python scalar, or a list for an array."""
        channel = self._channel(name)
        self._transfer(channel, write=False)(self.time)  # type: ignore[arg-type]
        values = channel.values.tolist() if isinstance(channel.values, np.ndarray) else channel.values
        if channel.type.kind is Kind.BOOLEAN:
            values = [bool(v) for v in values]
        return values if self.description.variables[name].is_array else values[0]

    def get_real(self, name: str) -> float:
        """Read one Real/Float64 variable by name."""
        return float(self.get_value(name))

    def _vr(self, name: str) -> int:
        return self.description.variables[name].value_reference

    # -- FMU state
    def get_state(self) -> Any:
        """Snapshot the FMU state (requires canGetAndSetFMUstate)."""
        state = self._state_type()()
        self._call(self._fn("GetFMUState" if self.fmi3 else "GetFMUstate"), self._c, byref(state), time=self.time)
        return state

    def set_state(self, state: Any) -> None:
        """Restore a snapshot taken with :meth:`get_state`."""
        self._call(self._fn("SetFMUState" if self.fmi3 else "SetFMUstate"), self._c, state, time=self.time)

    def free_state(self, state: Any) -> None:
        """Release a snapshot taken with :meth:`get_state`."""
        self._call(self._fn("FreeFMUState" if self.fmi3 else "FreeFMUstate"), self._c, byref(state), time=self.time)

    def serialize_state(self, state: Any) -> bytes:
        """The bytes of a snapshot taken with :meth:`get_state` (requires canSerializeFMUstate)."""
        size = c_size_t()
        if self.fmi3:
            self._call("fmi3SerializedFMUStateSize", self._c, state, byref(size), time=self.time)
            buffer = create_string_buffer(size.value)
            self._call("fmi3SerializeFMUState", self._c, state, cast(buffer, POINTER(c_uint8)), size, time=self.time)
        else:
            self._call("fmi2SerializedFMUstateSize", self._c, state, byref(size), time=self.time)
            buffer = create_string_buffer(size.value)
            self._call("fmi2SerializeFMUstate", self._c, state, buffer, size, time=self.time)
        return buffer.raw

    def deserialize_state(self, data: bytes) -> Any:
        """A snapshot made from the bytes of :meth:`serialize_state` (restore it with
        :meth:`set_state`, release it with :meth:`free_state`)."""
        state = self._state_type()()
        buffer = create_string_buffer(bytes(data), size=len(data))
        if self.fmi3:
            self._call("fmi3DeserializeFMUState", self._c, cast(buffer, POINTER(c_uint8)), len(data), byref(state),
                       time=self.time)
        else:
            self._call("fmi2DeSerializeFMUstate", self._c, buffer, len(data), byref(state), time=self.time)
        return state

    def _state_type(self) -> Any:
        if self.fmi3:
            from fmpy.fmi3 import fmi3FMUState
            return fmi3FMUState
        from fmpy.fmi2 import fmi2FMUstate
        return fmi2FMUstate

    def terminate(self) -> None:
        """Terminate the simulation run of this instance."""
        if self._instantiated and not self._failed:
            self._call(self._fn("Terminate"), self._c, time=self.time)

    @property
    def closed(self) -> bool:
        """True once the instance is freed and its extraction directory removed."""
        return self._closed

    def close(self) -> None:
        """Free the FMI instance and the library, remove the extraction directory.

        Safe after errors: after fmi2Error no terminate is attempted, only the
        instance is freed; after fmi2Fatal not even that (FMI 2.0, section 2.1.3).
        """
        if self._closed:
            return
        self._closed = True
        try:
            # After fmi2Fatal/fmi3Fatal the standard allows no further call, not even
            # freeInstance: the instance is abandoned (a leak, not a crash of the host).
            if self._fmu is not None and self._instantiated and not self._fatal:
                self._instantiated = False
                supervision.enter(supervision.label(self.name, self._fn("FreeInstance")), self.time)
                self._fmu.freeInstance()
        finally:
            supervision.left()
            _ROUTER.unregister(getattr(self, "_log_key", 0))
            shutil.rmtree(self.unzip_dir, ignore_errors=True)
            supervision.removed(self.unzip_dir)

    def __enter__(self) -> FmuInstance:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def grid_step(time: float, start: float, step: float) -> float:
    """The step from communication point ``time`` to the next, ``start + (n+1)*step`` (s):
    as fmusim and FMPy step, so that the FMU's ``time + h`` is that point (exactly, when
    the subtraction is exact: Sterbenz), not ``time + step`` an ulp off it."""
    return (start + (round((time - start) / step) + 1) * step) - time


def final_step(time: float, stop: float) -> float:
    """The step from ``time`` that ends exactly on ``stop`` (s): ``stop - time``, one ulp
    less if ``time + (stop - time)`` would round above ``stop`` (FMUs that refuse a
    ``t + h`` past their stopTime, as 20-sim's do)."""
    h = stop - time
    return h if time + h <= stop else math.nextafter(h, 0.0)


def _add_logger_proxy(callbacks: Any) -> None:
    """Let FMPy's native proxy format the variadic FMI 2 log messages."""
    try:
        from fmpy.logging import addLoggerProxy
    except (ImportError, OSError):  # proxy library missing: messages stay unformatted
        return
    addLoggerProxy(byref(callbacks))


def open_fmu(
    description: FmuDescription, name: str, log_capacity: int = DEFAULT_LOG_CAPACITY,
    *, event_mode: bool = False, early_return: bool = False,
) -> FmuInstance:
    """Extract, load and instantiate an FMU; close the result (or use ``with``).
    ``event_mode``/``early_return``: FMI 3.0 eventModeUsed/earlyReturnAllowed (checked
    against the FMU's flags by :mod:`ehss_fmi.master.capabilities`)."""
    instance = FmuInstance(description, name, log_capacity)
    instance.event_mode, instance.early_return = bool(event_mode), bool(early_return)
    try:
        instance.instantiate()
    except BaseException:
        instance.close()
        raise
    return instance
