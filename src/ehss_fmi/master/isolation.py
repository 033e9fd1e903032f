"""Layer 3: an FMU in a process of its own (``isolate = true``).

:class:`IsolatedFmu` has the methods and attributes of
:class:`~ehss_fmi.master.fmi.FmuInstance` that the master uses (life cycle, the hot-path
closures of :meth:`~IsolatedFmu.configure_io` and :meth:`~IsolatedFmu.stepper`, access by
name, FMU state get/set/free/serialize); each call is one request to a child process,
:mod:`ehss_fmi.master.isolation_child` (run by :data:`_BOOTSTRAP`), that holds a real
:class:`~ehss_fmi.master.fmi.FmuInstance` and makes the FMI calls with FMPy.

Status policy: the child applies none. It reports each non-ok status (function, status,
time) and each FMU log message; the parent appends the messages to its own
:class:`~ehss_fmi.master.fmi.LogBuffer` and raises through the same choke point as in
process (:meth:`FmuInstance._fail`, :meth:`FmuInstance._warned`), so an isolated FMU
raises the same :class:`~ehss_fmi.master.errors.StepDiscarded` /
:class:`~ehss_fmi.master.errors.FmuCallError` /
:class:`~ehss_fmi.master.errors.TerminationRequested` with the same text.

When the child dies (a signal such as SIGSEGV, or ``exit()`` in the FMU) the call raises
:class:`~ehss_fmi.master.errors.FmuCrashed` naming the component, the FMI function, the
time and the signal. The child never outlives the master: it asks the kernel for SIGKILL
when its parent dies (``PR_SET_PDEATHSIG``, Linux), watches its parent's pid, ends at
the end of its request pipe, and the master kills every live child at exit
(:func:`kill_children`, also called by an abort). Interrupts are the master's alone: the
child runs in a session of its own (no terminal's Ctrl-C reaches it) and ignores SIGINT
and SIGTERM (a SIGTERM to the whole process or control group does not end it), so an
interrupted run stops as in process (exit status 130 or 143, the FMU freed), never
as a crash of the component.

Protocol (two pipes, strictly one reply per request): every message is an 8-byte header
``<II`` (opcode or reply kind, payload length) and a payload. The hot path is binary
and fixed in layout (:class:`Layout`): ``WRITE`` carries the time (``<d``) and the raw
bytes of every numeric input channel, 8-byte aligned, in channel order (String and
Binary values pickled after them); ``READ`` carries the time and its reply the raw bytes
of every output channel; ``STEP`` carries a stepper index and the time (``<Id``). One
request per master operation: all the set calls of one component's input exchange, all
its get calls, one doStep. Rare calls (initialization, access by name, states) are
pickled. A reply is ``OK`` (the data), ``EVENTS`` (pickled log messages and warnings,
then the data) or ``FAIL`` (pickled events and the failure).
"""

from __future__ import annotations

import atexit
import logging
import os
import pickle
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import weakref
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import supervision
from .errors import FmuCallError, FmuCrashed, FmuLoadError, TerminationRequested
from .fmi import (
    DEFAULT_LOG_CAPACITY,
    EXTRACTION_PREFIX,
    Channel,
    FmuDescription,
    FmuInstance,
    LogBuffer,
    _safe,
    fmi_types,
)

HEADER = struct.Struct("<II")
TIME = struct.Struct("<d")
STEP = struct.Struct("<Id")
EVENTS_SIZE = struct.Struct("<I")

# requests
OP_OPEN, OP_CALL, OP_IO, OP_STEPPER, OP_WRITE, OP_READ, OP_STEP, OP_CLOSE = range(1, 9)
# replies
R_OK, R_EVENTS, R_FAIL = range(3)

BUFFER_SIZE = 1 << 16
"""Bytes of the preallocated receive buffers (larger messages are read in pieces)."""

CLOSE_TIMEOUT = 10.0
"""Seconds a child may take to exit after it replied to the last request (then killed)."""

_CHILD_MODULE = "ehss_fmi.master.isolation_child"
_BOOTSTRAP = ("import runpy, signal; [signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)]; "
              f"runpy.run_module({_CHILD_MODULE!r}, run_name='__main__', alter_sys=True)")
"""``python -c`` of the child: SIGINT and SIGTERM ignored before the imports of the master and
FMPy (half a second), then the module as ``python -m`` would run it."""
_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


def _align(n: int) -> int:
    return (n + 7) & ~7


class Layout:
    """Where each channel's values sit in a hot-path message (both processes compute it
    from the same ``(type name, value references, number of values)`` specs).

    Numeric channels: ``sections[i] = (offset, count, dtype)``, offsets from the start of
    the data, 8-byte aligned; ``size`` bytes in all. String and Binary channels
    (``objects``: their indices) follow, pickled as one list of lists.
    """

    def __init__(self, specs: Sequence[tuple[str, Sequence[int], int]], types: Mapping[str, Any]) -> None:
        self.sections: list[tuple[int, int, np.dtype] | None] = []
        self.objects: list[int] = []
        offset = 0
        for i, (type_name, _refs, n_values) in enumerate(specs):
            t = types[type_name]
            if t.numeric:
                dtype = t.buffer_dtype
                self.sections.append((offset, n_values, dtype))
                offset = _align(offset + n_values * dtype.itemsize)
            else:
                self.sections.append(None)
                self.objects.append(i)
        self.size = offset

    def views(self, buffer: bytearray, start: int) -> list[np.ndarray | None]:
        """numpy views of the numeric sections in ``buffer`` (data beginning at ``start``)."""
        return [None if s is None else np.frombuffer(buffer, s[2], s[1], start + s[0]) for s in self.sections]


def receive(fd: int, buffer: bytearray, view: memoryview) -> tuple[int, int, bytes]:
    """Read one message into ``buffer`` (``view``: a memoryview of it):
    ``(opcode or reply kind, end, rest)``; the payload is ``buffer[8:end]`` followed by
    ``rest`` (a message longer than the buffer). EOFError at the end of the pipe."""
    n = os.readv(fd, (buffer,))
    while n < 8:
        if n == 0:
            raise EOFError
        more = os.readv(fd, (view[n:],))
        if more == 0:
            raise EOFError
        n += more
    kind, length = HEADER.unpack_from(buffer)
    end = 8 + length
    full = end if end <= len(buffer) else len(buffer)
    while n < full:
        more = os.readv(fd, (view[n:full],))
        if more == 0:
            raise EOFError
        n += more
    return kind, full, (read_rest(fd, end - full) if end > full else b"")


def read_rest(fd: int, left: int) -> bytes:
    """The ``left`` bytes of a message longer than the receive buffer."""
    parts = []
    while left:
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            raise EOFError
        parts.append(chunk)
        left -= len(chunk)
    return b"".join(parts)


def channel_specs(channels: Sequence[Channel]) -> list[tuple[str, list[int], int]]:
    """What the child needs to rebuild ``channels``: type name, value references, values."""
    return [(ch.type.name, list(ch.refs), ch.n_values) for ch in channels]


# --------------------------------------------------------------------------- children


_CHILDREN: dict[int, subprocess.Popen] = {}
_CHILDREN_LOCK = threading.RLock()  # re-entrant: kill_children() may run in a signal handler
_LIVE: weakref.WeakSet[IsolatedFmu] = weakref.WeakSet()


def kill_children() -> int:
    """SIGKILL every live child of this process's isolated FMUs (at exit, on abort);
    returns how many were killed. Safe in any state, also from a signal handler."""
    with _CHILDREN_LOCK:
        children = list(_CHILDREN.values())
        _CHILDREN.clear()
    for proc in children:
        try:
            proc.kill()
        except OSError:
            pass
    for proc in children:
        try:
            proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            pass
    return len(children)


def waiting_calls() -> list[tuple[str, str, float | None, int]]:
    """``(component, FMI function, time in s, pid)`` of every isolated FMU whose reply the
    master is waiting for right now: what did not return when a run hangs."""
    calls = []
    for fmu in list(_LIVE):
        waiting = fmu.waiting  # read once: the master's thread may clear it meanwhile
        if waiting is not None:
            calls.append((fmu.name, waiting[0], waiting[1], fmu.pid))
    return calls


def live_children() -> tuple[int, ...]:
    """Process ids of the live children (for diagnostics and tests)."""
    with _CHILDREN_LOCK:
        return tuple(_CHILDREN)


atexit.register(kill_children)


def _spawn(name: str, tmp: Path) -> tuple[subprocess.Popen, int, int]:
    """Start a child; returns it with the parent's ends of the request and reply pipes."""
    req_r, req_w = os.pipe()
    rep_r, rep_w = os.pipe()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (_PACKAGE_ROOT, env.get("PYTHONPATH")) if p)
    env["TMPDIR"] = str(tmp)  # the FmuInstance's extraction folder goes inside: removed with it
    main = threading.current_thread() is threading.main_thread()
    args = [sys.executable, "-c", _BOOTSTRAP, str(req_r), str(rep_w), str(os.getpid()), "1" if main else "0"]
    try:
        # a session of its own: a terminal's Ctrl-C or a group's SIGTERM reaches the master only
        proc = subprocess.Popen(args, pass_fds=(req_r, rep_w), stdin=subprocess.DEVNULL, env=env, close_fds=True,
                                start_new_session=True)
    except BaseException:
        os.close(req_w)
        os.close(rep_r)
        raise
    finally:
        os.close(req_r)
        os.close(rep_w)
    with _CHILDREN_LOCK:
        _CHILDREN[proc.pid] = proc
    return proc, req_w, rep_r


class IsolatedState:
    """An FMU state held by the child (an id); free it with :meth:`IsolatedFmu.free_state`."""

    __slots__ = ("key",)

    def __init__(self, key: int) -> None:
        self.key = key

    def __repr__(self) -> str:
        return f"IsolatedState({self.key})"


class IsolatedFmu:
    """An FMU instantiated in a child process, driven like :class:`FmuInstance`
    (use :func:`open_isolated_fmu`). :meth:`close` is idempotent and also ends the child."""

    # the status policy: the very same choke point as in process
    _fail = FmuInstance._fail
    _warned = FmuInstance._warned
    _fn = FmuInstance._fn
    _size = FmuInstance._size

    def __init__(self, description: FmuDescription, name: str, log_capacity: int = DEFAULT_LOG_CAPACITY,
                 *, event_mode: bool = False, early_return: bool = False) -> None:
        self.description = description
        self.name = name
        self.fmi3 = description.fmi_version == 3
        self.types = fmi_types(description.fmi_version)
        self.log = LogBuffer(name, log_capacity)
        self.time: float | None = None
        self.structural_values: Mapping[str, Any] = {}
        self.event_mode, self.early_return = bool(event_mode), bool(early_return)
        self._events = 0
        self.isolated = True
        self.pid: int | None = None
        self._failed = self._fatal = False
        self._closed = False
        self._dead = False
        self._steppers: dict[tuple[float, float | None, float | None], Callable[[float], None]] = {}
        # named as FmuInstance's folders (remove_stale_extractions cleans up after a killed master)
        self.unzip_dir = Path(tempfile.mkdtemp(prefix=f"{EXTRACTION_PREFIX}p{os.getpid()}_iso_{_safe(name)}_"))
        supervision.created(self.unzip_dir, supervision.DIRECTORY)  # removed if this process dies
        self._buffer = bytearray(BUFFER_SIZE)
        self._view = memoryview(self._buffer)
        self._big: bytes = b""
        try:
            self._proc, self._out, self._in = _spawn(name, self.unzip_dir)
        except OSError as exc:
            shutil.rmtree(self.unzip_dir, ignore_errors=True)
            raise FmuLoadError(description.path, f"cannot start the process of an isolated FMU: {exc}") from exc
        self.pid = self._proc.pid
        self.waiting: tuple[str, float | None] | None = None
        """``(FMI function, time)`` of the request whose reply is awaited (None: none)."""
        _LIVE.add(self)
        supervision.created(self.pid, supervision.PROCESS)  # killed with this process by a supervisor

    # -- transport
    def _send(self, data: bytes | bytearray | memoryview, function: str, time: float | None) -> None:
        try:
            n = os.write(self._out, data)
            while n < len(data):
                n += os.write(self._out, memoryview(data)[n:])
        except OSError:
            raise self._crashed(function, time) from None

    def _recv(self, function: str, time: float | None) -> tuple[int, int]:
        """Read one reply: ``(kind, end)``; the payload is ``buffer[8:end]`` (and, when
        longer than the buffer, continues in ``self._big``)."""
        try:
            kind, end, self._big = receive(self._in, self._buffer, self._view)
        except (EOFError, OSError):
            raise self._crashed(function, time) from None
        return kind, end

    def _roundtrip(self, data: bytes | bytearray, function: str, time: float | None) -> tuple[int, int]:
        """Send one request, read its reply (``(kind, end)`` as :meth:`_recv`)."""
        if self._dead:
            raise FmuCrashed(self.name, function, time, *self._death())
        self.waiting = (function, time)
        supervision.enter(supervision.label(self.name, function), time)  # the call under way
        try:
            self._send(data, function, time)
            return self._recv(function, time)
        except BaseException as exc:
            if not isinstance(exc, FmuCrashed):
                self._abandon()  # interrupted half way: the pipe is out of step
            raise
        finally:
            self.waiting = None

    def _payload(self, end: int) -> bytes:
        data = bytes(self._view[8:end])
        if self._big:
            data, self._big = data + self._big, b""
        return data

    def _exchange(self, op: int, payload: bytes, function: str, time: float | None) -> bytes:
        """One request and its reply (events replayed, failures raised): the reply's data."""
        kind, end = self._roundtrip(HEADER.pack(op, len(payload)) + payload, function, time)
        data = self._payload(end)
        if kind == R_OK:
            return data
        return self._settle(kind, data, function, time)

    def _settle(self, kind: int, data: bytes, function: str, time: float | None) -> bytes:
        """Replay the events of an ``EVENTS`` or ``FAIL`` reply; raise a failure; return the data."""
        if kind == R_EVENTS:
            (size,) = EVENTS_SIZE.unpack_from(data)
            self._replay(pickle.loads(data[4:4 + size]))
            return data[4 + size:]
        events, failure = pickle.loads(data)
        self._replay(events)
        raise self._failure(failure, function, time)

    def _replay(self, events: Sequence[tuple]) -> None:
        for event in events:
            if event[0] == "log":
                self.log.append(event[1], event[2], event[3])
            elif event[0] == "warn":
                self._warned(event[1], event[2])
            else:
                logging.getLogger(event[1]).log(event[2], "%s", event[3])

    def _failure(self, failure: tuple, function: str, time: float | None) -> BaseException:
        what = failure[0]
        if what == "status":  # the status policy, here
            return self._fail(failure[1], failure[2], failure[3])
        if what == "error":  # raised by the master's own checks in the child (with a detail)
            return FmuCallError(self.name, failure[1], failure[2], failure[3], self.log.for_error(), failure[4])
        if what == "terminate":
            return TerminationRequested(self.name, failure[1])
        if what == "load":
            return FmuLoadError(self.description.path, failure[2])
        if what == "exception":
            kind = {"TypeError": TypeError, "ValueError": ValueError, "KeyError": KeyError,
                    "OverflowError": OverflowError, "RuntimeError": RuntimeError}.get(failure[1], RuntimeError)
            return kind(failure[2])
        return RuntimeError(f"{self.name}: isolated FMU: unknown reply {failure!r}")

    def _terminated_at(self) -> float | None:
        """FMI 2.0, after a discarded doStep: asked of the FMU in the child (the status
        policy, :meth:`FmuInstance._fail`, needs it)."""
        return self._call("terminated_at", function="fmi2GetBooleanStatus", time=self.time)

    def _crashed(self, function: str, time: float | None) -> FmuCrashed:
        self._dead = True
        return FmuCrashed(self.name, function, time, *self._death())

    def _death(self) -> tuple[int | None, int | None]:
        """``(signal, exit code)`` of the child, which has closed its pipe (waited for)."""
        proc = self._proc
        try:
            code = proc.wait(timeout=CLOSE_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        self._forget()
        return (-code, None) if code < 0 else (None, code)

    def _forget(self) -> None:
        with _CHILDREN_LOCK:
            _CHILDREN.pop(self._proc.pid, None)

    def _abandon(self) -> None:
        """Kill the child (no further request is possible)."""
        self._dead = True
        try:
            self._proc.kill()
            self._proc.wait(timeout=CLOSE_TIMEOUT)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self._forget()

    def _call(self, method: str, *args: Any, function: str, time: float | None = None) -> Any:
        data = self._exchange(OP_CALL, pickle.dumps((method, args)), function, time)
        return pickle.loads(data)

    # -- life cycle
    def instantiate(self) -> None:
        """Load the FMU in the child and instantiate it (its log messages arrive here)."""
        function = self._fn("InstantiateCoSimulation" if self.fmi3 else "Instantiate")
        spec = (str(self.description.path), self.name, self.log._messages.maxlen, self.event_mode, self.early_return)
        self._exchange(OP_OPEN, pickle.dumps(spec), function, None)

    def enter_initialization(self, start: float, stop: float, tolerance: float | None) -> None:
        """As :meth:`FmuInstance.enter_initialization` (times in s)."""
        self.time = start
        self._call("enter_initialization", start, stop, tolerance, function=self._fn("EnterInitializationMode"),
                   time=start)

    def exit_initialization(self) -> None:
        """As :meth:`FmuInstance.exit_initialization`."""
        self._events = self._call("exit_initialization", function=self._fn("ExitInitializationMode"), time=self.time)

    @property
    def events(self) -> int:
        """Event iterations handled (FMI 3.0 event mode), as counted by the child."""
        if not (self._dead or self._closed):
            self._events = self._call("events", function="events", time=self.time)
        return self._events

    def configure(self, structural: Mapping[str, Any]) -> None:
        """As :meth:`FmuInstance.configure` (FMI 3.0 structural parameters)."""
        if structural:
            self._call("configure", dict(structural), function="fmi3EnterConfigurationMode", time=self.time)
            self.structural_values = dict(structural)

    def terminate(self) -> None:
        """Terminate the simulation run of this instance (not after a failure or a crash)."""
        if not self._dead and not self._failed and not self._closed:
            self._call("terminate", function=self._fn("Terminate"), time=self.time)

    @property
    def closed(self) -> bool:
        """True once the child has ended and the extraction directory is removed."""
        return self._closed

    def close(self) -> None:
        """Free the instance in the child, end the child, remove the extraction directory."""
        if self._closed:
            return
        self._closed = True
        try:
            if not self._dead:
                self._exchange(OP_CLOSE, b"", self._fn("FreeInstance"), self.time)
                try:
                    self._proc.wait(timeout=CLOSE_TIMEOUT)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait()
        finally:
            self._dead = True
            self._forget()
            for fd in (self._out, self._in):
                try:
                    os.close(fd)
                except OSError:
                    pass
            shutil.rmtree(self.unzip_dir, ignore_errors=True)
            supervision.removed(self.unzip_dir)
            if self._proc.poll() is not None:
                supervision.removed(self.pid)

    def __enter__(self) -> IsolatedFmu:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- exchange (hot path)
    def configure_io(self, inputs: Sequence[Channel], outputs: Sequence[Channel]) -> None:
        """Bind the channels of the hot path: :meth:`write_inputs` sends every input
        channel in one request, :meth:`read_outputs` fills every output channel from one."""
        self._call("configure_io", channel_specs(inputs), channel_specs(outputs), function="configure_io")
        need = 16 + max(Layout(channel_specs(inputs), self.types).size, Layout(channel_specs(outputs), self.types).size)
        if need > len(self._buffer):
            self._buffer = bytearray(need)
            self._view = memoryview(self._buffer)
        self.write_inputs = self._writer(list(inputs)) if inputs else _nothing
        self.read_outputs = self._reader(list(outputs)) if outputs else _nothing

    def write_inputs(self, time: float) -> None:  # replaced per instance by configure_io
        """Send the configured input values (one request; ``time`` in s)."""
        raise RuntimeError("configure_io() first")

    def read_outputs(self, time: float) -> None:  # replaced per instance by configure_io
        """Fill the configured output values (one request; ``time`` in s)."""
        raise RuntimeError("configure_io() first")

    def _functions(self, channels: Sequence[Channel], write: bool) -> str:
        names = list(dict.fromkeys(ch.type.set if write else ch.type.get for ch in channels))
        return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]

    def _writer(self, channels: list[Channel]) -> Callable[[float], None]:
        layout = Layout(channel_specs(channels), self.types)
        function = self._functions(channels, write=True)
        message = bytearray(16 + layout.size)
        HEADER.pack_into(message, 0, OP_WRITE, 8 + layout.size)
        copies = [(view, ch.values) for view, ch in zip(layout.views(message, 16), channels) if view is not None]
        objects = [channels[i] for i in layout.objects]
        roundtrip, settle, pack_time = self._roundtrip, self._settle, TIME.pack_into
        me = self

        def write(time: float) -> None:
            pack_time(message, 8, time)
            for view, values in copies:
                view[:] = values
            if objects:
                extra = pickle.dumps([ch.values[ch.offset:ch.offset + ch.n_values] for ch in objects])
                data: Any = message + extra
                HEADER.pack_into(data, 0, OP_WRITE, 8 + layout.size + len(extra))
            else:
                data = message
            kind, end = roundtrip(data, function, time)
            if kind != R_OK or end != 8:
                settle(kind, me._payload(end), function, time)

        return write

    def _reader(self, channels: list[Channel]) -> Callable[[float], None]:
        layout = Layout(channel_specs(channels), self.types)
        function = self._functions(channels, write=False)
        request = bytearray(16)
        HEADER.pack_into(request, 0, OP_READ, 8)
        copies = [(ch.values, view) for view, ch in zip(layout.views(self._buffer, 8), channels) if view is not None]
        sections = [(ch.values, s) for s, ch in zip(layout.sections, channels) if s is not None]
        objects = [channels[i] for i in layout.objects]
        fixed = 8 + layout.size
        roundtrip, settle, pack_time = self._roundtrip, self._settle, TIME.pack_into
        me = self

        def read(time: float) -> None:
            pack_time(request, 8, time)
            kind, end = roundtrip(request, function, time)
            if kind == R_OK and not objects and end == fixed:
                for values, view in copies:
                    values[:] = view
                return
            data = me._payload(end)
            if kind != R_OK:
                data = settle(kind, data, function, time)
            for values, (offset, count, dtype) in sections:
                values[:] = np.frombuffer(data, dtype, count, offset)
            if objects:
                for ch, items in zip(objects, pickle.loads(data[layout.size:])):
                    ch.values[ch.offset:ch.offset + ch.n_values] = items

        return read

    def stepper(self, step: float, stop: float | None = None, start: float | None = None) -> Callable[[float], None]:
        """Closure ``f(t)`` doing ``doStep(t, step)`` in the child (s); with ``start`` and
        ``stop``, each step ends on the grid and the last exactly on ``stop`` (as
        :meth:`FmuInstance.stepper`)."""
        found = self._steppers.get((step, stop, start))
        if found is not None:
            return found
        index = self._call("stepper", step, stop, start, function="stepper")
        function = self._fn("DoStep")
        request = bytearray(8 + STEP.size)
        HEADER.pack_into(request, 0, OP_STEP, STEP.size)
        roundtrip, settle, pack = self._roundtrip, self._settle, STEP.pack_into
        me = self

        def advance(time: float) -> None:
            me.time = time
            pack(request, 8, index, time)
            kind, end = roundtrip(request, function, time)
            if kind != R_OK or end != 8:
                settle(kind, me._payload(end), function, time)

        self._steppers[(step, stop, start)] = advance
        return advance

    def do_step(self, time: float, step: float) -> None:
        """Advance from communication point ``time`` by ``step`` (both in s)."""
        self.stepper(step)(time)

    # -- access by name
    def set_value(self, name: str, value: Any) -> None:
        """As :meth:`FmuInstance.set_value`."""
        info = self.description.variables[name]
        function = info.fmi_type.set if info.fmi_type is not None else self._fn("Set")
        if isinstance(value, np.ndarray):
            value = value.tolist()
        self._call("set_value", name, value, function=function, time=self.time)

    def get_value(self, name: str) -> Any:
        """As :meth:`FmuInstance.get_value`."""
        info = self.description.variables[name]
        function = info.fmi_type.get if info.fmi_type is not None else self._fn("Get")
        return self._call("get_value", name, function=function, time=self.time)

    def get_real(self, name: str) -> float:
        """Read one Real/Float64 variable by name."""
        return float(self.get_value(name))

    # -- FMU state (held by the child)
    def get_state(self) -> IsolatedState:
        """Snapshot the FMU state (in the child)."""
        return IsolatedState(self._call("get_state", function=self._fn("GetFMUState" if self.fmi3 else "GetFMUstate"),
                                        time=self.time))

    def set_state(self, state: IsolatedState) -> None:
        """Restore a snapshot taken with :meth:`get_state`."""
        self._call("set_state", state.key, function=self._fn("SetFMUState" if self.fmi3 else "SetFMUstate"),
                   time=self.time)

    def free_state(self, state: IsolatedState) -> None:
        """Release a snapshot taken with :meth:`get_state`."""
        self._call("free_state", state.key, function=self._fn("FreeFMUState" if self.fmi3 else "FreeFMUstate"),
                   time=self.time)

    def serialize_state(self, state: IsolatedState) -> bytes:
        """The bytes of a snapshot (requires canSerializeFMUstate)."""
        return self._call("serialize_state", state.key,
                          function=self._fn("SerializeFMUState" if self.fmi3 else "SerializeFMUstate"), time=self.time)

    def deserialize_state(self, data: bytes) -> IsolatedState:
        """A snapshot made from the bytes of :meth:`serialize_state`."""
        return IsolatedState(self._call("deserialize_state", bytes(data),
                                        function=self._fn("DeserializeFMUState" if self.fmi3 else "DeSerializeFMUstate"),
                                        time=self.time))


def _nothing(time: float) -> None:
    return None


def open_isolated_fmu(description: FmuDescription, name: str, log_capacity: int = DEFAULT_LOG_CAPACITY,
                      *, event_mode: bool = False, early_return: bool = False) -> IsolatedFmu:
    """As :func:`~ehss_fmi.master.fmi.open_fmu`, in a process of its own; close the result."""
    instance = IsolatedFmu(description, name, log_capacity, event_mode=event_mode, early_return=early_return)
    try:
        instance.instantiate()
    except BaseException:
        instance.close()
        raise
    return instance


__all__ = ["IsolatedFmu", "IsolatedState", "Layout", "kill_children", "live_children", "open_isolated_fmu",
           "waiting_calls"]
