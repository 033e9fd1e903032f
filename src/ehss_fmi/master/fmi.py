"""Layer 3: FMI plumbing on FMPy.

One small interface, :class:`FmuInstance`, hides whether an FMU is an FMI 2.0
(``fmpy.fmi2.FMU2Slave``) or FMI 3.0 (``fmpy.fmi3.FMU3Slave``) co-simulation FMU.

Status policy (the single choke point is :meth:`FmuInstance._fail`):

* ok / warning -> the call is done; warnings are logged on the
  ``ehss_fmi.master.fmi`` logger together with the FMU's last message;
* discard -> :class:`~ehss_fmi.master.errors.StepDiscarded` (the algorithm decides);
* error / fatal -> :class:`~ehss_fmi.master.errors.FmuCallError` naming the component,
  the FMI function, the simulation time and the FMU's last log messages.

The hot-path calls (:meth:`FmuInstance.write_inputs`, :meth:`FmuInstance.read_outputs`,
:meth:`FmuInstance.do_step`) use FMPy's low-level ``fmi2GetReal(c, vr, nvr, value)``
style functions on ctypes arrays and numpy buffers prepared once by
:meth:`FmuInstance.configure_io`; they allocate nothing per call.
"""

from __future__ import annotations

import logging
import re
import shutil
import tempfile
import zipfile
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from ctypes import POINTER, byref, c_bool, c_double, c_uint
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import fmpy
import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.model_description import ModelDescription, ValidationError

from ..archive_limits import ArchiveLimitError, check_archive, extract_zip
from .errors import FmuCallError, FmuLoadError, StepDiscarded, TerminationRequested

_LOG = logging.getLogger(__name__)

#: FMI status codes (identical in FMI 2 and FMI 3).
OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
_STATUS_NAMES = ("ok", "warning", "discard", "error", "fatal", "pending")
_PY_LEVEL = {OK: logging.DEBUG, WARNING: logging.WARNING, DISCARD: logging.WARNING}

REAL_TYPES = frozenset({"Real", "Float64"})
"""Variable types exchanged by :meth:`FmuInstance.write_inputs`/``read_outputs``."""

DEFAULT_LOG_CAPACITY = 200
"""Number of FMU log messages kept per component."""


# --------------------------------------------------------------------------- description


@dataclass(frozen=True)
class VariableInfo:
    """What the master needs to know about one model variable."""

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    unit: str | None
    start: str | None

    @property
    def is_real(self) -> bool:
        """True for ``Real`` (FMI 2) and ``Float64`` (FMI 3) variables."""
        return self.type in REAL_TYPES


@dataclass(frozen=True)
class FmuDescription:
    """The parts of an FMU's ``modelDescription.xml`` used by the master.

    ``output_dependencies`` maps each output name to the names of the inputs it
    depends on directly (ModelStructure), or to ``None`` when the FMU does not say;
    ``None`` is treated conservatively as "depends on every input".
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


def describe_fmu(path: str | Path) -> FmuDescription:
    """Read an FMU's model description; every unusable file raises :class:`FmuLoadError`."""
    fmu_path = Path(path)
    if not fmu_path.is_file():
        raise FmuLoadError(fmu_path, "no such FMU file")
    if not zipfile.is_zipfile(fmu_path):
        raise FmuLoadError(fmu_path, "not an FMU (not a zip archive)")
    try:  # sizes and names, before anything is read from it
        check_archive(fmu_path)
    except (ArchiveLimitError, zipfile.BadZipFile, OSError) as exc:
        where = f"{exc.entry}: " if getattr(exc, "entry", None) else ""
        raise FmuLoadError(fmu_path, where + (getattr(exc, "reason", None) or str(exc))) from exc
    md = _read_model_description(fmu_path)
    if md.fmiMajorVersion not in (2, 3):
        raise FmuLoadError(fmu_path, f"FMI {md.fmiVersion} is not supported (need 2.0 or 3.0)")
    if md.coSimulation is None:
        raise FmuLoadError(
            fmu_path, "the FMU has no CoSimulation interface (model exchange only?)"
        )
    variables = {v.name: _variable_info(v) for v in md.modelVariables}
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
    )


def _read_model_description(fmu_path: Path) -> ModelDescription:
    try:
        return fmpy.read_model_description(str(fmu_path))
    except KeyError as exc:  # zip without modelDescription.xml
        raise FmuLoadError(fmu_path, f"not an FMU ({exc.args[0]})") from exc
    except ValidationError as exc:
        raise FmuLoadError(fmu_path, f"invalid modelDescription.xml: {exc}") from exc
    except Exception as exc:  # FMPy and lxml raise bare Exception / XMLSyntaxError
        raise FmuLoadError(fmu_path, f"unreadable model description: {exc}") from exc


def _variable_info(v: Any) -> VariableInfo:
    unit = v.unit
    if unit is None and v.declaredType is not None:
        unit = v.declaredType.unit
    return VariableInfo(
        name=v.name,
        value_reference=int(v.valueReference),
        type=v.type,
        causality=v.causality,
        variability=v.variability,
        unit=unit,
        start=v.start,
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

    def __str__(self) -> str:
        label = _STATUS_NAMES[self.status] if 0 <= self.status < 6 else str(self.status)
        return f"[{label}] {self.category}: {self.message}"


class LogBuffer:
    """Bounded per-component buffer of FMU log messages (oldest dropped first).

    Every message is also forwarded to the Python logger ``ehss_fmi.master.fmi``
    (debug for ok, warning for warning/discard, error above), so nothing is lost
    even when the buffer wraps.
    """

    def __init__(self, component: str, capacity: int = DEFAULT_LOG_CAPACITY) -> None:
        self.component = component
        self._messages: deque[LogMessage] = deque(maxlen=capacity)

    def append(self, status: int, category: bytes | None, message: bytes | None) -> None:
        """Store one message (called from the C logger callback)."""
        entry = LogMessage(status, _decode(category), _decode(message))
        self._messages.append(entry)
        _LOG.log(_PY_LEVEL.get(status, logging.ERROR), "%s: %s", self.component, entry)

    def last(self, count: int = 5) -> tuple[str, ...]:
        """The ``count`` most recent messages as text, oldest first."""
        items = list(self._messages)[-count:] if count > 0 else []
        return tuple(str(m) for m in items)

    def __len__(self) -> int:
        return len(self._messages)


class _LogRouter:
    """Routes FMI 2 log messages to the buffer of the instance that sent them.

    FMPy's variadic-formatting proxy (``fmpy.logging.addLoggerProxy``) keeps ONE
    logger per process: the one installed last receives the messages of every
    instance. So every instance installs the same router and identifies itself
    through ``componentEnvironment`` (a small integer key), which FMI passes back
    with each message.
    """

    def __init__(self) -> None:
        self._sinks: dict[int, LogBuffer] = {}
        self._next = 1

    def register(self, sink: LogBuffer) -> int:
        key = self._next
        self._next += 1
        self._sinks[key] = sink
        return key

    def unregister(self, key: int) -> None:
        self._sinks.pop(key, None)

    def __call__(self, env: int | None, name: bytes | None, status: int, category: bytes,
                 message: bytes) -> None:
        sink = self._sinks.get(env or 0)
        if sink is None:  # an FMU that does not pass its environment back
            _LOG.log(_PY_LEVEL.get(status, logging.ERROR), "%s: [%s] %s: %s", _decode(name),
                     status, _decode(category), _decode(message))
            return
        sink.append(status, category, message)


_ROUTER = _LogRouter()


def _decode(raw: bytes | None) -> str:
    if raw is None:
        return ""
    return raw.decode("utf-8", errors="replace")


# --------------------------------------------------------------------------- instances


def _safe(name: str) -> str:
    """A component name as part of a folder name (any character outside [A-Za-z0-9_.-]
    becomes '_', so that a name from an SSD never becomes a path)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:40] or "fmu"


class FmuInstance:
    """One instantiated co-simulation FMU (base class; use :func:`open_fmu`).

    The FMU is extracted to a private temporary directory that :meth:`close`
    removes; :meth:`close` is idempotent and also frees the FMI instance.
    """

    def __init__(self, description: FmuDescription, name: str, log_capacity: int) -> None:
        self.description = description
        self.name = name
        self.log = LogBuffer(name, log_capacity)
        self.time: float | None = None  # last communication point seen
        self.unzip_dir = Path(tempfile.mkdtemp(prefix=f"ehss_{_safe(name)}_"))
        self._fmu: Any = None
        self._instantiated = False
        self._closed = False
        self._failed = False
        self._fatal = False
        try:
            extract_zip(description.path, self.unzip_dir)  # checked: names, sizes
            self._fmu = self._load()
        except ArchiveLimitError as exc:
            self.close()
            raise FmuLoadError(description.path, f"cannot extract: {exc.reason}") from exc
        except (OSError, zipfile.BadZipFile) as exc:
            self.close()
            raise FmuLoadError(description.path, f"cannot extract: {exc}") from exc
        except Exception as exc:  # FMPy raises bare Exception for missing binaries
            self.close()
            raise FmuLoadError(description.path, f"cannot load binary: {exc}") from exc
        self._in_vr = (c_uint * 0)()
        self._out_vr = (c_uint * 0)()
        self._n_in = self._n_out = 0
        self._in_ptr = self._out_ptr = None
        self._in_values = self._out_values = np.zeros(0)

    # -- subclass hooks
    def _load(self) -> Any:
        raise NotImplementedError

    def instantiate(self) -> None:
        """Create the FMI instance with a logger that fills :attr:`log`."""
        raise NotImplementedError

    def enter_initialization(self, start: float, stop: float, tolerance: float | None) -> None:
        """Set up the experiment (FMI 2) and enter initialization mode. Times in s."""
        raise NotImplementedError

    # -- status policy: the single choke point
    def _fail(self, function: str, status: int, time: float | None) -> Exception:
        """Build the exception for a non-ok status (the caller raises it)."""
        log = self.log.last()
        if status == DISCARD:
            return StepDiscarded(self.name, function, time if time is not None else float("nan"), log)
        self._failed = True
        self._fatal = self._fatal or status >= FATAL
        return FmuCallError(self.name, function, status, time, log)

    def _warned(self, function: str, time: float | None) -> None:
        last = self.log.last(1)
        _LOG.warning(
            "%s: %s returned warning at t=%s%s",
            self.name,
            function,
            time,
            f": {last[0]}" if last else "",
        )

    def _call(self, function: str, *args: Any, time: float | None = None) -> Any:
        """Call FMPy's low-level ``function`` with the status policy applied."""
        try:
            result = getattr(self._fmu, function)(*args)
        except FMICallException as exc:
            raise self._fail(function, exc.status, time) from None
        if result == WARNING and isinstance(result, int):
            self._warned(function, time)
        return result

    # -- exchange buffers
    def configure_io(
        self,
        inputs: Sequence[int],
        input_values: np.ndarray,
        outputs: Sequence[int],
        output_values: np.ndarray,
    ) -> None:
        """Bind the value references and float64 buffers used by the hot path.

        ``input_values``/``output_values`` are (views of) contiguous float64 arrays
        owned by the caller; :meth:`write_inputs` sends ``input_values`` and
        :meth:`read_outputs` fills ``output_values`` in place.
        """
        for arr, vrs in ((input_values, inputs), (output_values, outputs)):
            if arr.dtype != np.float64 or not arr.flags.c_contiguous or arr.size != len(vrs):
                raise ValueError("buffers must be contiguous float64 arrays matching the vrs")
        self._in_vr = (c_uint * len(inputs))(*inputs)
        self._out_vr = (c_uint * len(outputs))(*outputs)
        self._n_in, self._n_out = len(inputs), len(outputs)
        self._in_values, self._out_values = input_values, output_values
        self._in_ptr = input_values.ctypes.data_as(POINTER(c_double))
        self._out_ptr = output_values.ctypes.data_as(POINTER(c_double))
        self.write_inputs = self._transfer(self._set_name, self._set_real, self._in_vr, self._n_in, self._in_ptr)
        self.read_outputs = self._transfer(self._get_name, self._get_real, self._out_vr, self._n_out, self._out_ptr)

    def write_inputs(self, time: float) -> None:  # replaced per instance by configure_io
        """Send the configured input buffer to the FMU (one set call; ``time`` in s)."""
        raise RuntimeError("configure_io() first")

    def read_outputs(self, time: float) -> None:  # replaced per instance by configure_io
        """Fill the configured output buffer from the FMU (one get call; ``time`` in s)."""
        raise RuntimeError("configure_io() first")

    def _transfer(self, name: str, function: Any, vr: Any, n: int, ptr: Any) -> Callable[[float], None]:
        """Closure doing one preallocated get/set call (all lookups bound once)."""
        raise NotImplementedError

    def stepper(self, step: float) -> Callable[[float], None]:
        """Closure ``f(t)`` doing ``doStep(t, step)`` with the status policy (s)."""
        raise NotImplementedError

    def do_step(self, time: float, step: float) -> None:
        """Advance from communication point ``time`` by ``step`` (both in s)."""
        self.stepper(step)(time)

    # -- scalar access (initialization only; allocates)
    def set_value(self, name: str, value: float | int | bool) -> None:
        """Set one variable by name (parameters, start values)."""
        raise NotImplementedError

    def get_real(self, name: str) -> float:
        """Read one Real/Float64 variable by name."""
        raise NotImplementedError

    def _vr(self, name: str) -> int:
        return self.description.variables[name].value_reference

    # -- life cycle
    def exit_initialization(self) -> None:
        """Leave initialization mode."""
        raise NotImplementedError

    def get_state(self) -> Any:
        """Snapshot the FMU state (requires canGetAndSetFMUstate)."""
        raise NotImplementedError

    def set_state(self, state: Any) -> None:
        """Restore a snapshot taken with :meth:`get_state`."""
        raise NotImplementedError

    def free_state(self, state: Any) -> None:
        """Release a snapshot taken with :meth:`get_state`."""
        raise NotImplementedError

    def terminate(self) -> None:
        """Terminate the simulation run of this instance."""
        raise NotImplementedError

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
                self._fmu.freeInstance()
        finally:
            _ROUTER.unregister(getattr(self, "_log_key", 0))
            shutil.rmtree(self.unzip_dir, ignore_errors=True)

    def __enter__(self) -> FmuInstance:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class Fmi2Instance(FmuInstance):
    """FMI 2.0 co-simulation instance on ``fmpy.fmi2.FMU2Slave``."""

    def _load(self) -> Any:
        from fmpy.fmi2 import FMU2Slave

        return FMU2Slave(
            guid=self.description.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=self.description.model_identifier,
            instanceName=self.name,
        )

    def instantiate(self) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        self._log_key = _ROUTER.register(self.log)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(_ROUTER)
        callbacks.componentEnvironment = self._log_key
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        _add_logger_proxy(callbacks)
        self._callbacks = callbacks  # keep the C callbacks alive
        try:
            self._fmu.instantiate(callbacks=callbacks, loggingOn=True)
        except Exception as exc:  # FMPy raises bare Exception on a NULL instance
            raise FmuCallError(self.name, "fmi2Instantiate", FATAL, None, self.log.last(), str(exc)) from exc
        self._instantiated = True
        fmu = self._fmu
        self._c = fmu.component
        self._set_real, self._get_real, self._step = fmu.fmi2SetReal, fmu.fmi2GetReal, fmu.fmi2DoStep

    def enter_initialization(self, start: float, stop: float, tolerance: float | None) -> None:
        self.time = start
        defined = tolerance is not None
        self._call("fmi2SetupExperiment", self._c, defined, tolerance or 0.0, start, True, stop, time=start)
        self._call("fmi2EnterInitializationMode", self._c, time=start)

    def exit_initialization(self) -> None:
        self._call("fmi2ExitInitializationMode", self._c, time=self.time)

    _set_name, _get_name = "fmi2SetReal", "fmi2GetReal"

    def _transfer(self, name: str, function: Any, vr: Any, n: int, ptr: Any) -> Callable[[float], None]:
        c, fail, warned = self._c, self._fail, self._warned

        def transfer(time: float) -> None:
            try:
                status = function(c, vr, n, ptr)
            except FMICallException as exc:
                raise fail(name, exc.status, time) from None
            if status:
                warned(name, time)

        return transfer

    def stepper(self, step: float) -> Callable[[float], None]:
        c, fail, warned, do_step, me = self._c, self._fail, self._warned, self._step, self

        def advance(time: float) -> None:
            me.time = time
            try:
                status = do_step(c, time, step, 1)
            except FMICallException as exc:
                raise fail("fmi2DoStep", exc.status, time) from None
            if status:
                warned("fmi2DoStep", time)

        return advance

    def set_value(self, name: str, value: float | int | bool) -> None:
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real

        info = self.description.variables[name]
        vr = (c_uint * 1)(info.value_reference)
        if info.type == "Real":
            self._call("fmi2SetReal", self._c, vr, 1, (fmi2Real * 1)(float(value)), time=self.time)
        elif info.type in ("Integer", "Enumeration"):
            self._call("fmi2SetInteger", self._c, vr, 1, (fmi2Integer * 1)(int(value)), time=self.time)
        elif info.type == "Boolean":
            self._call("fmi2SetBoolean", self._c, vr, 1, (fmi2Boolean * 1)(bool(value)), time=self.time)
        else:
            raise TypeError(f"{self.name}.{name}: cannot set a {info.type} variable")

    def get_real(self, name: str) -> float:
        vr = (c_uint * 1)(self._vr(name))
        out = (c_double * 1)()
        self._call("fmi2GetReal", self._c, vr, 1, out, time=self.time)
        return float(out[0])

    def get_state(self) -> Any:
        from fmpy.fmi2 import fmi2FMUstate

        state = fmi2FMUstate()
        self._call("fmi2GetFMUstate", self._c, byref(state), time=self.time)
        return state

    def set_state(self, state: Any) -> None:
        self._call("fmi2SetFMUstate", self._c, state, time=self.time)

    def free_state(self, state: Any) -> None:
        self._call("fmi2FreeFMUstate", self._c, byref(state), time=self.time)

    def terminate(self) -> None:
        if self._instantiated and not self._failed:
            self._call("fmi2Terminate", self._c, time=self.time)


class Fmi3Instance(FmuInstance):
    """FMI 3.0 co-simulation instance on ``fmpy.fmi3.FMU3Slave``."""

    def _load(self) -> Any:
        from fmpy.fmi3 import FMU3Slave

        return FMU3Slave(
            guid=self.description.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=self.description.model_identifier,
            instanceName=self.name,
        )

    def instantiate(self) -> None:
        log = self.log

        def logger(_env: object, status: int, category: bytes, message: bytes) -> None:
            log.append(status, category, message)

        try:
            self._fmu.instantiate(loggingOn=True, logMessage=logger)
        except Exception as exc:  # FMPy raises bare Exception on a NULL instance
            raise FmuCallError(self.name, "fmi3InstantiateCoSimulation", FATAL, None, self.log.last(), str(exc)) from exc
        self._instantiated = True
        fmu = self._fmu
        self._c = fmu.component
        self._set_real, self._get_real, self._step = fmu.fmi3SetFloat64, fmu.fmi3GetFloat64, fmu.fmi3DoStep
        self._event, self._terminate_flag, self._early = c_bool(), c_bool(), c_bool()
        self._last_time = c_double()
        self._step_refs = (
            byref(self._event),
            byref(self._terminate_flag),
            byref(self._early),
            byref(self._last_time),
        )

    def enter_initialization(self, start: float, stop: float, tolerance: float | None) -> None:
        self.time = start
        defined = c_bool(tolerance is not None)
        self._call(
            "fmi3EnterInitializationMode", self._c, defined, tolerance or 0.0, start, c_bool(True), stop, time=start
        )

    def exit_initialization(self) -> None:
        self._call("fmi3ExitInitializationMode", self._c, time=self.time)

    _set_name, _get_name = "fmi3SetFloat64", "fmi3GetFloat64"

    def _transfer(self, name: str, function: Any, vr: Any, n: int, ptr: Any) -> Callable[[float], None]:
        c, fail, warned = self._c, self._fail, self._warned

        def transfer(time: float) -> None:
            try:
                status = function(c, vr, n, ptr, n)
            except FMICallException as exc:
                raise fail(name, exc.status, time) from None
            if status:
                warned(name, time)

        return transfer

    def stepper(self, step: float) -> Callable[[float], None]:
        c, fail, warned, do_step, me = self._c, self._fail, self._warned, self._step, self
        e, term, early, last = self._step_refs
        flag, name = self._terminate_flag, self.name

        def advance(time: float) -> None:
            me.time = time
            try:
                status = do_step(c, time, step, True, e, term, early, last)
            except FMICallException as exc:
                raise fail("fmi3DoStep", exc.status, time) from None
            if status:
                warned("fmi3DoStep", time)
            if flag.value:
                raise TerminationRequested(name, time)

        return advance

    def set_value(self, name: str, value: float | int | bool) -> None:
        info = self.description.variables[name]
        vr = (c_uint * 1)(info.value_reference)
        if info.type == "Float64":
            self._call("fmi3SetFloat64", self._c, vr, 1, (c_double * 1)(float(value)), 1, time=self.time)
        elif info.type == "Boolean":
            self._call("fmi3SetBoolean", self._c, vr, 1, (c_bool * 1)(bool(value)), 1, time=self.time)
        else:
            setter = getattr(self._fmu, f"set{info.type}", None)
            if setter is None:
                raise TypeError(f"{self.name}.{name}: cannot set a {info.type} variable")
            try:
                setter([info.value_reference], [value])
            except FMICallException as exc:
                raise self._fail(f"fmi3Set{info.type}", exc.status, self.time) from None

    def get_real(self, name: str) -> float:
        vr = (c_uint * 1)(self._vr(name))
        out = (c_double * 1)()
        self._call("fmi3GetFloat64", self._c, vr, 1, out, 1, time=self.time)
        return float(out[0])

    def get_state(self) -> Any:
        from fmpy.fmi3 import fmi3FMUState

        state = fmi3FMUState()
        self._call("fmi3GetFMUState", self._c, byref(state), time=self.time)
        return state

    def set_state(self, state: Any) -> None:
        self._call("fmi3SetFMUState", self._c, state, time=self.time)

    def free_state(self, state: Any) -> None:
        self._call("fmi3FreeFMUState", self._c, byref(state), time=self.time)

    def terminate(self) -> None:
        if self._instantiated and not self._failed:
            self._call("fmi3Terminate", self._c, time=self.time)


def _add_logger_proxy(callbacks: Any) -> None:
    """Let FMPy's native proxy format the variadic FMI 2 log messages."""
    try:
        from fmpy.logging import addLoggerProxy
    except (ImportError, OSError):  # proxy library missing: messages stay unformatted
        return
    addLoggerProxy(byref(callbacks))


def open_fmu(
    description: FmuDescription, name: str, log_capacity: int = DEFAULT_LOG_CAPACITY
) -> FmuInstance:
    """Extract, load and instantiate an FMU; close the result (or use ``with``)."""
    cls = Fmi2Instance if description.fmi_version == 2 else Fmi3Instance
    instance = cls(description, name, log_capacity)
    try:
        instance.instantiate()
    except BaseException:
        instance.close()
        raise
    return instance
