"""Layer 3: the process of an isolated FMU (started by :mod:`ehss_fmi.master.isolation`).

``python -m ehss_fmi.master.isolation_child REQUEST_FD REPLY_FD PARENT_PID PDEATHSIG``
(started through :data:`~ehss_fmi.master.isolation._BOOTSTRAP`, which ignores the signals
first) serves the requests of one :class:`~ehss_fmi.master.isolation.IsolatedFmu` with a real
:class:`~ehss_fmi.master.fmi.FmuInstance` (FMPy). It applies no status policy: a non-ok
status, a warning and every FMU log message go back to the parent, which applies it.
SIGINT and SIGTERM are ignored, and the process is started in a session of its own
(:func:`~ehss_fmi.master.isolation._spawn`): a Ctrl-C, or a SIGTERM sent to the whole
process group or control group (``kill -TERM -PGID``, a CI runner, systemd), is the
master's to handle (it stops at its next communication point and frees this FMU; after
an abort it kills this process). The process ends at the end of the request pipe, when
its parent dies (SIGKILL from the kernel with ``PDEATHSIG`` = 1, and a watch on the
parent's pid), or after ``CLOSE``.
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import sys
import threading
import time as _clock
from typing import Any

from .errors import FmuCallError, FmuLoadError, TerminationRequested
from .fmi import Channel, FmuInstance, LogBuffer, LogMessage, _decode, describe_fmu, fmi_types
from .isolation import (
    BUFFER_SIZE,
    EVENTS_SIZE,
    HEADER,
    OP_CALL,
    OP_CLOSE,
    OP_OPEN,
    OP_READ,
    OP_STEP,
    OP_WRITE,
    R_EVENTS,
    R_FAIL,
    R_OK,
    STEP,
    TIME,
    Layout,
    receive,
)

PARENT_POLL = 0.25
"""Seconds between two checks that the parent is alive."""

EXIT_PROTOCOL = 70
"""Exit status when the parent is gone or a request cannot be read."""


class _Reported(Exception):
    """A non-ok status, reported to the parent (which applies the status policy)."""

    def __init__(self, function: str, status: int, time: float | None) -> None:
        super().__init__(function, status, time)
        self.function, self.status, self.time = function, status, time


class _ForwardingLog(LogBuffer):
    """The child's log: each message is kept and queued for the parent, not logged here."""

    def __init__(self, component: str, capacity: int, events: list) -> None:
        super().__init__(component, capacity)
        self.events = events

    def append(self, status: int, category: bytes | None, message: bytes | None, echo: bool = True) -> None:
        self._messages.append(LogMessage(status, _decode(category), _decode(message)))
        self.events.append(("log", status, category, message))


class _ChildInstance(FmuInstance):
    """An FmuInstance whose status outcomes are reported instead of raised or logged."""

    def __init__(self, description: Any, name: str, capacity: int, events: list) -> None:
        super().__init__(description, name, capacity)
        self._events = events
        self.log = _ForwardingLog(name, capacity, events)

    def _fail(self, function: str, status: int, time: float | None) -> Exception:
        super()._fail(function, status, time)  # the flags close() and terminate() honour
        return _Reported(function, status, time)

    def _warned(self, function: str, time: float | None) -> None:
        self._events.append(("warn", function, time))


class _Forward(logging.Handler):
    """Every other log record of the child goes to the parent's logger of the same name."""

    def __init__(self, events: list) -> None:
        super().__init__(logging.INFO)
        self.events = events

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
        except (TypeError, ValueError):
            text = str(record.msg)
        self.events.append(("record", record.name, record.levelno, text))


class _Server:
    def __init__(self, rfd: int, wfd: int) -> None:
        self.rfd, self.wfd = rfd, wfd
        self.events: list = []
        self.instance: _ChildInstance | None = None
        self.buffer = bytearray(BUFFER_SIZE)
        self.out = bytearray(BUFFER_SIZE)
        self.big = b""
        self.states: dict[int, Any] = {}
        self.next_state = 1
        self.steppers: list[Any] = []
        self.in_objects: list[Channel] = []
        self.out_objects: list[Channel] = []
        self.out_size = 0
        self.in_size = 0
        self.calls = {
            "enter_initialization": lambda *a: self.fmu.enter_initialization(*a),
            "exit_initialization": self._exit_initialization,
            "configure": lambda s: self.fmu.configure(s),
            "terminate": lambda: self.fmu.terminate(),
            "configure_io": self._configure_io,
            "stepper": self._stepper,
            "set_value": lambda n, v: self.fmu.set_value(n, v),
            "get_value": lambda n: self.fmu.get_value(n),
            "get_state": self._get_state,
            "set_state": lambda k: self.fmu.set_state(self.states[k]),
            "free_state": lambda k: self.fmu.free_state(self.states.pop(k)),
            "serialize_state": lambda k: self.fmu.serialize_state(self.states[k]),
            "deserialize_state": self._deserialize_state,
            "events": lambda: self.fmu.events,
            "terminated_at": lambda: self.fmu._terminated_at(),
        }

    @property
    def fmu(self) -> _ChildInstance:
        if self.instance is None:
            raise RuntimeError("the isolated FMU is not open")
        return self.instance

    # -- transport
    def recv(self) -> tuple[int, int]:
        """``(opcode, end)``: the payload is ``buffer[8:end]`` (then ``self.big``); EOF ends."""
        op, end, self.big = receive(self.rfd, self.buffer, memoryview(self.buffer))
        return op, end

    def payload(self, end: int) -> bytes:
        data = bytes(memoryview(self.buffer)[8:end])
        if self.big:
            data, self.big = data + self.big, b""
        return data

    def send(self, data: bytes | bytearray | memoryview) -> None:
        n = os.write(self.wfd, data)
        while n < len(data):
            n += os.write(self.wfd, memoryview(data)[n:])

    def reply(self, data: bytes | memoryview = b"") -> None:
        if self.events:
            events = pickle.dumps(self.events)
            self.events.clear()
            self.send(HEADER.pack(R_EVENTS, 4 + len(events) + len(data)) + EVENTS_SIZE.pack(len(events))
                      + events + bytes(data))
        else:
            self.send(HEADER.pack(R_OK, len(data)) + bytes(data))

    def fail(self, failure: tuple) -> None:
        data = pickle.dumps((list(self.events), failure))
        self.events.clear()
        self.send(HEADER.pack(R_FAIL, len(data)) + data)

    # -- the loop
    def serve(self) -> None:
        handlers = {OP_WRITE: self._write, OP_READ: self._read, OP_STEP: self._step}
        while True:
            try:
                op, end = self.recv()
            except (EOFError, OSError):
                return
            handler = handlers.get(op)
            try:
                if handler is not None:
                    handler(end)
                    continue
                if op == OP_CALL:
                    method, args = pickle.loads(self.payload(end))
                    self.reply(pickle.dumps(self.calls[method](*args)))
                elif op == OP_OPEN:
                    self._open(*pickle.loads(self.payload(end)))
                    self.reply()
                elif op == OP_CLOSE:
                    if self.instance is not None:
                        self.instance.close()
                    self.reply()
                    return
                else:
                    self.fail(("exception", "RuntimeError", f"unknown request {op}"))
            except _Reported as r:
                self.fail(("status", r.function, r.status, r.time))
            except TerminationRequested as t:
                self.fail(("terminate", t.time))
            except FmuCallError as e:
                self.fail(("error", e.function, e.status, e.time, e.detail))
            except FmuLoadError as e:
                self.fail(("load", e.path, e.reason))
            except Exception as e:  # noqa: BLE001 - relayed to the parent, which raises it
                self.fail(("exception", type(e).__name__, str(e)))

    # -- hot path
    def _write(self, end: int) -> None:
        (time,) = TIME.unpack_from(self.buffer, 8)
        if self.in_objects:
            items = pickle.loads(self.payload(end)[8 + self.in_size:])
            for ch, values in zip(self.in_objects, items):
                ch.values[:] = values
        self.fmu.write_inputs(time)  # numeric values are read where they arrived
        if self.events:
            self.reply()
        else:
            self.send(_EMPTY_OK)

    def _read(self, end: int) -> None:
        (time,) = TIME.unpack_from(self.buffer, 8)
        self.fmu.read_outputs(time)  # numeric values land in the reply
        size = self.out_size
        if self.out_objects or self.events:
            data = bytes(memoryview(self.out)[8:8 + size])
            if self.out_objects:
                data += pickle.dumps([list(ch.values) for ch in self.out_objects])
            self.reply(data)
            return
        HEADER.pack_into(self.out, 0, R_OK, size)
        self.send(memoryview(self.out)[:8 + size])

    def _step(self, end: int) -> None:
        index, time = STEP.unpack_from(self.buffer, 8)
        self.steppers[index](time)
        if self.events:
            self.reply()
        else:
            self.send(_EMPTY_OK)

    # -- calls
    def _open(self, path: str, name: str, capacity: int, event_mode: bool, early_return: bool) -> None:
        description = describe_fmu(path)
        instance = _ChildInstance(description, name, capacity, self.events)
        instance.event_mode, instance.early_return = event_mode, early_return
        try:
            instance.instantiate()
        except BaseException:
            instance.close()
            raise
        self.instance = instance

    def _exit_initialization(self) -> int:
        self.fmu.exit_initialization()
        return self.fmu.events

    def _configure_io(self, inputs: list, outputs: list) -> None:
        types = fmi_types(self.fmu.description.fmi_version)
        lin, lout = Layout(inputs, types), Layout(outputs, types)
        if 16 + lin.size > len(self.buffer):
            self.buffer = bytearray(16 + lin.size)
        if 8 + lout.size > len(self.out):
            self.out = bytearray(8 + lout.size)
        self.in_size, self.out_size = lin.size, lout.size
        ins = self._channels(inputs, lin, self.buffer, 16, types)
        outs = self._channels(outputs, lout, self.out, 8, types)
        self.in_objects = [ins[i] for i in lin.objects]
        self.out_objects = [outs[i] for i in lout.objects]
        self.fmu.configure_io(ins, outs)

    @staticmethod
    def _channels(specs: list, layout: Layout, buffer: bytearray, start: int, types: Any) -> list[Channel]:
        channels = []
        for (type_name, refs, n), view in zip(specs, layout.views(buffer, start)):
            t = types[type_name]
            if view is not None:
                channels.append(Channel(t, refs, view, n))
            else:
                empty: Any = b"" if t.name == "Binary" else ""
                channels.append(Channel(t, refs, [empty] * n, n))
        return channels

    def _stepper(self, step: float, stop: float | None, start: float | None = None) -> int:
        self.steppers.append(self.fmu.stepper(step, stop, start))
        return len(self.steppers) - 1

    def _get_state(self) -> int:
        key, self.next_state = self.next_state, self.next_state + 1
        self.states[key] = self.fmu.get_state()
        return key

    def _deserialize_state(self, data: bytes) -> int:
        key, self.next_state = self.next_state, self.next_state + 1
        self.states[key] = self.fmu.deserialize_state(data)
        return key


_EMPTY_OK = HEADER.pack(R_OK, 0)


def _die_with_parent(parent: int) -> None:
    """Linux: the kernel sends SIGKILL to this process when the thread that started it ends."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _watch_parent(parent: int) -> None:
    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(EXIT_PROTOCOL)
            _clock.sleep(PARENT_POLL)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str]) -> int:
    """Serve one isolated FMU; the exit status is 0 after ``CLOSE`` or the end of the pipe."""
    rfd, wfd, parent, pdeathsig = int(argv[0]), int(argv[1]), int(argv[2]), argv[3] == "1"
    for signum in (signal.SIGINT, signal.SIGTERM):  # the master's to handle: it ends this process
        signal.signal(signum, signal.SIG_IGN)
    if pdeathsig:
        _die_with_parent(parent)
    _watch_parent(parent)
    server = _Server(rfd, wfd)
    root = logging.getLogger()
    root.handlers[:] = [_Forward(server.events)]
    root.setLevel(logging.INFO)
    logging.captureWarnings(True)
    try:
        server.serve()
    except (BrokenPipeError, EOFError):
        return EXIT_PROTOCOL
    return 0


def _exit_now(code: int) -> None:
    """End without the interpreter's shutdown (the FMU is freed; nothing else to do):
    flush what the FMU or Python printed, then ``_exit``. Fast, and no library's
    exit handlers run after its instance is gone (docs/fmus.md, "Exit")."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, ValueError):
        pass
    os._exit(code)


if __name__ == "__main__":
    _exit_now(main(sys.argv[1:]))
