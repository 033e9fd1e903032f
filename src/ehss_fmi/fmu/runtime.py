"""The Python side of every FMU call: statuses, errors and interrupts (standard library only).

This module is bundled into every FMU next to the bindings (see docs/fmus.md, "Errors and
statuses"). PythonFMU's binary can return only fmi2OK, fmi2Discard (``do_step`` returned
False) or fmi2Fatal (any exception, after which it releases the instance's Python objects
once too often); pythonfmu3's likewise fmi3Fatal, besides ``do_step``'s status. So no
exception may reach them: every method the binary calls is wrapped by :func:`entry_point`,
which turns an exception into a logged message, a status for the native loader
(``fmu/native/loader.c`` for FMI 2.0, ``loader3.c`` for FMI 3.0, which fronts every call and
returns that status to the host) and a fallback return value.

The side channel to the loader (:class:`Channel`) is two exported C functions of the FMU's own
loader library, found with ``ctypes`` from the resources directory:
``ehss_loader_report(status, message)`` (the status the current call returns is at least
``status``; the loader logs ``message`` through the host's logger, also with logging off) and
``ehss_loader_request_interrupt()`` (a SIGINT arrived during the call: the loader re-delivers it
with ``PyErr_SetInterrupt()`` once the call is back in C, so the host's interpreter raises
KeyboardInterrupt in the host's code, never in the FMU's).
"""

from __future__ import annotations

import enum
import functools
import os
import signal
import sys
import threading
import types
from typing import Any, Callable, Optional

__all__ = ["Status", "FmuStatusError", "Channel", "entry_point", "own_copy", "warn",
           "state_decoder"]


class Status(enum.IntEnum):
    """FMI statuses; the numbers are the same in FMI 2.0 (fmi2Status) and 3.0 (fmi3Status)."""

    OK = 0
    WARNING = 1
    DISCARD = 2
    ERROR = 3
    FATAL = 4


class FmuStatusError(Exception):
    """Raised by model code to end the current FMU call with ``status`` and log ``message``."""

    def __init__(self, status: Status, message: str) -> None:
        super().__init__(message)
        self.status = Status(status)
        self.message = message


# --------------------------------------------------------------------------------------
# The channel to the native loader


class Channel:
    """The link between one slave instance and the native loader that fronts its FMU.

    ``native`` is False (and :meth:`report` only logs through the slave) when the FMU has no
    loader: in the builder, in plain Python and in FMUs built without a C compiler.
    """

    __slots__ = ("native", "prefix", "_report", "_interrupt", "_bind", "_log")

    def __init__(self, prefix: str = "", report: Any = None, interrupt: Any = None,
                 bind: Any = None, log: Any = None) -> None:
        self.prefix = prefix
        self._report = report
        self._interrupt = interrupt
        self._bind = bind
        self._log = log
        self.native = report is not None

    @classmethod
    def open(cls, resources: Optional[str], model_identifier: str, *, hosted: bool = True,
             prefix: Optional[str] = None) -> "Channel":
        """The channel of the FMU whose resources folder is ``resources``; never raises.

        The loader is ``<resources>/../binaries/<platform>/<model_identifier>.so`` (platform
        ``linux64`` for FMI 2.0, ``x86_64-linux`` for FMI 3.0), looked up among the libraries
        already loaded (``RTLD_NOLOAD``): nothing new is ever loaded.
        """
        prefix = model_identifier if prefix is None else prefix
        if not hosted or not resources or sys.platform != "linux":
            return cls(prefix)
        root = os.path.dirname(os.path.normpath(resources))
        for platform in _PLATFORMS:
            path = os.path.join(root, "binaries", platform, f"{model_identifier}.so")
            try:
                import _ctypes

                protos = _prototypes()
                handle = _ctypes.dlopen(path, os.RTLD_NOLOAD | os.RTLD_LAZY)
                try:  # the host holds the library while the instance lives: drop our reference
                    report, interrupt, in_call = (proto(_ctypes.dlsym(handle, name))
                                                  for proto, name in zip(protos, _SYMBOLS))
                    bind, log = (_optional_symbol(_ctypes, handle, proto, name) for proto, name
                                 in zip(_optional_prototypes(), _OPTIONAL_SYMBOLS))
                finally:
                    _ctypes.dlclose(handle)
            except (ImportError, OSError, AttributeError):
                continue
            # The instance is created inside the loader's instantiate function: if the loader
            # does not see a call in progress, this is not the library that fronts us.
            if in_call():
                return cls(prefix, report, interrupt, bind, log)
        return cls(prefix)

    def report(self, slave: Any, status: Status, message: str) -> None:
        """Log ``message`` (prefixed with the model name) and make the current call return at
        least ``status`` (with the loader; without it the message is only logged)."""
        text = f"{self.prefix}: {message}" if self.prefix else message
        if self._report is not None:
            self._report(int(status), text.encode("utf-8", "replace"))
        else:
            slave._rt_log(status, message)

    @property
    def logs_natively(self) -> bool:
        """True if :meth:`log` goes through the loader (``ehss_loader_log``)."""
        return self._log is not None

    def log(self, slave: Any, status: Status, message: str) -> None:
        """Log ``message`` (prefixed with the model name) without changing the status the
        call returns: through the loader when it has ``ehss_loader_log``, else through
        ``slave._rt_log`` (PythonFMU's log queue)."""
        if self._log is not None:
            text = f"{self.prefix}: {message}" if self.prefix else message
            self._log(int(status), text.encode("utf-8", "replace"))
        else:
            slave._rt_log(status, message)

    def bind(self, get_real: Callable[..., Any], set_real: Callable[..., Any],
             do_step: Callable[..., Any]) -> bool:
        """Let the loader call these bound methods itself for fmi2GetReal, fmi2SetReal and
        fmi2DoStep (its fast path, see ``loader.c``); must be called while the instance is
        being created. False if the loader has no fast path (or it is turned off)."""
        if self._bind is None:
            return False
        return bool(self._bind(get_real, set_real, do_step))

    def request_interrupt(self) -> bool:
        """Ask the loader to re-deliver a deferred SIGINT after the call; False without one."""
        if self._interrupt is None:
            return False
        self._interrupt()
        return True


#: The platform folders of the loaders: FMI 2.0's, FMI 3.0's.
_PLATFORMS = ("linux64", "x86_64-linux")
_SYMBOLS = ("ehss_loader_report", "ehss_loader_request_interrupt", "ehss_loader_in_call")
_PROTOS: Optional[tuple] = None
_OPTIONAL_SYMBOLS = ("ehss_loader_bind", "ehss_loader_log")
"""Exports of newer loaders (fast path, log without status); absent in older ones."""
_OPTIONAL_PROTOS: Optional[tuple] = None


def _optional_prototypes() -> tuple:
    """Prototypes of :data:`_OPTIONAL_SYMBOLS`. ``ehss_loader_bind`` takes Python objects,
    so it is called as a PYFUNCTYPE: with the GIL held."""
    global _OPTIONAL_PROTOS
    if _OPTIONAL_PROTOS is None:
        import ctypes

        _OPTIONAL_PROTOS = (ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.py_object, ctypes.py_object,
                                              ctypes.py_object),
                            ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.c_char_p))
    return _OPTIONAL_PROTOS


def _optional_symbol(_ctypes: Any, handle: Any, proto: Any, name: str) -> Any:
    try:
        return proto(_ctypes.dlsym(handle, name))
    except OSError:  # not exported by this loader
        return None


def _prototypes() -> tuple:
    """The C prototypes of :data:`_SYMBOLS`, made once (a ctypes.CDLL per instance would
    leak a function-pointer class per instantiation)."""
    global _PROTOS
    if _PROTOS is None:
        import ctypes

        _PROTOS = (ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.c_char_p),
                   ctypes.CFUNCTYPE(None), ctypes.CFUNCTYPE(ctypes.c_int))
    return _PROTOS


_NO_CHANNEL = Channel()


def _channel(slave: Any) -> Channel:
    return getattr(slave, "_rt_channel", None) or _NO_CHANNEL


def warn(slave: Any, message: str) -> None:
    """Log a warning (e.g. a clamp) and let the call return at least fmi2Warning; the call
    goes on."""
    _channel(slave).report(slave, Status.WARNING, message)


# --------------------------------------------------------------------------------------
# SIGINT deferral, shared by every copy of this module in the process (each FMU bundles its
# own copy under a hash-named package; one handler serves them all)

_SHARED_NAME = "_ehss_fmi_runtime_sigint_v1"
_GUARD_NAME = "_ehss_fmi_entry_point_guard"
"""The code name of every guard of :func:`entry_point`: a frame of this name on the main
thread's stack is an FMU call in progress (see :func:`_shared`)."""


def _shared() -> Any:
    """The process-wide deferral state: ``depth`` (calls in progress that count themselves:
    guards of older copies of this module, and this copy's if an older copy made the
    state), ``pending`` (a SIGINT arrived during a call), ``previous`` (the host's
    handler) and ``handler``. The handler made here defers a SIGINT while ``depth`` > 0 or
    while a frame named :data:`_GUARD_NAME` is on the stack it interrupts (``guard_name``
    says it does; an older copy's handler only looks at ``depth``)."""
    shared = sys.modules.get(_SHARED_NAME)
    if shared is None:
        import types

        shared = types.ModuleType(_SHARED_NAME, "SIGINT deferral of ehss-fmi FMUs")
        shared.depth = [0]          # counted FMU calls in progress on the main thread
        shared.pending = [False]    # a SIGINT arrived during one
        shared.previous = [None]    # the host's handler, called outside FMU calls
        shared.guard_name = _GUARD_NAME

        def handler(signum: int, frame: Any) -> None:
            if shared.depth[0] > 0 or _in_guard(frame, _GUARD_NAME):
                shared.pending[0] = True
                return
            previous = shared.previous[0]
            if callable(previous):
                previous(signum, frame)
            else:
                raise KeyboardInterrupt

        handler._ehss_deferring = True  # type: ignore[attr-defined]
        shared.handler = handler
        sys.modules[_SHARED_NAME] = shared
    return shared


def _in_guard(frame: Any, name: str) -> bool:
    """True if ``frame`` or a frame it was called from runs a guard named ``name``."""
    while frame is not None:
        if frame.f_code.co_name == name:
            return True
        frame = frame.f_back
    return False


_S = _shared()
_MAIN_IDENT = threading.main_thread().ident
_get_ident = threading.get_ident
# The C function under signal.getsignal: the same handler object, without the conversion
# of SIG_DFL/SIG_IGN to the Handlers enum that costs signal.getsignal ~3 us per FMU call.
_getsignal = getattr(signal, "_signal", signal).getsignal
_SIGINT = signal.SIGINT


def _install_handler() -> None:
    """Put the deferring handler in front of the host's Python SIGINT handler (if it has one:
    SIG_DFL and SIG_IGN are left alone, there is nothing to defer then). Only the main
    thread can set a handler, and only there does a handler run."""
    if _get_ident() != _MAIN_IDENT:
        return
    current = _getsignal(_SIGINT)
    if current is _S.handler or not callable(current):
        return
    _S.previous[0] = current
    try:
        signal.signal(_SIGINT, _S.handler)
    except (ValueError, OSError):  # not the main thread of the main interpreter
        pass


def _deliver_later(channel: Channel) -> None:
    """Re-deliver a deferred SIGINT to the host once the FMU call has returned."""
    if channel.request_interrupt():
        return
    # No loader: interrupt the main thread from a helper thread shortly after; the handler
    # defers it again if the main thread is in another FMU call by then.
    import _thread

    def later() -> None:
        import time

        time.sleep(0.001)
        _thread.interrupt_main()

    threading.Thread(target=later, name="ehss-fmi deferred SIGINT", daemon=True).start()


# --------------------------------------------------------------------------------------
# The entry-point guard


def _fallback_value(fallback: Any, slave: Any, args: tuple) -> Any:
    return fallback(slave, *args) if callable(fallback) else fallback


def entry_point(fallback: Any = None, *, raise_without_loader: bool = False
                ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorate a slave method that PythonFMU's binary calls.

    - :class:`FmuStatusError` ends the call with its status: the message is logged and the
      status reported to the loader, and the method returns ``fallback`` (a value, or a
      callable ``fallback(self, *args)``, e.g. a list of NaN for ``get_real``).
    - Any other exception is an internal error: logged with its type and text, reported as
      fmi2Error, ``fallback`` returned.
    - Without a loader, an error of an entry point with ``raise_without_loader`` re-raises
      (PythonFMU then returns fmi2Fatal; see :func:`_raise_balanced`).
    - SIGINT during the call is deferred and re-delivered after it (see the module doc).

    The guard runs around every FMI call, so its normal path is one check that the
    deferring handler is in place, a ``try`` and one look at ``pending``: the handler finds
    the call in progress by the guard's frame on the stack it interrupts (the code name
    :data:`_GUARD_NAME`), so the guard keeps no count and asks for no thread identity; the
    one- and two-argument methods ``get_real``, ``set_real``, ``do_step`` have guards
    without ``*args`` packing; the failure paths are in :func:`_guard_failed` and
    :func:`_pass_on`. Where an older copy of this module made the process's deferral state
    (its handler looks only at the count), the guards count their calls as it expects
    (:func:`_counting_guard`).
    """

    def decorate(method: Callable[..., Any]) -> Callable[..., Any]:
        name = method.__name__
        pending, handler = _S.pending, _S.handler
        getsignal, sigint, install, pass_on = _getsignal, _SIGINT, _install_handler, _pass_on
        arity = _fixed_arity(method)

        def failed(self: Any, error: BaseException, args: tuple) -> Any:
            return _guard_failed(self, name, error, fallback, args, raise_without_loader)

        # each guard's code is named _GUARD_NAME (_ehss_fmi_entry_point_guard): the handler
        # looks for that name on the stack
        if getattr(_S, "guard_name", None) != _GUARD_NAME:
            guarded = _counting_guard(method, failed)
        elif arity == 1:
            def _ehss_fmi_entry_point_guard(self: Any, a: Any) -> Any:
                if getsignal(sigint) is not handler:
                    install()
                try:
                    return method(self, a)
                except BaseException as error:  # noqa: BLE001 - see _guard_failed
                    return failed(self, error, (a,))
                finally:
                    if pending[0]:
                        pass_on(self)
            guarded = _ehss_fmi_entry_point_guard
        elif arity == 2:
            def _ehss_fmi_entry_point_guard(self: Any, a: Any, b: Any) -> Any:  # type: ignore[misc]
                if getsignal(sigint) is not handler:
                    install()
                try:
                    return method(self, a, b)
                except BaseException as error:  # noqa: BLE001 - see _guard_failed
                    return failed(self, error, (a, b))
                finally:
                    if pending[0]:
                        pass_on(self)
            guarded = _ehss_fmi_entry_point_guard
        else:
            def _ehss_fmi_entry_point_guard(self: Any, *args: Any, **kwargs: Any) -> Any:  # type: ignore[misc]
                if getsignal(sigint) is not handler:
                    install()
                try:
                    return method(self, *args, **kwargs)
                except BaseException as error:  # noqa: BLE001 - see _guard_failed
                    return failed(self, error, args)
                finally:
                    if pending[0]:
                        pass_on(self)
            guarded = _ehss_fmi_entry_point_guard

        # a code object of its own: the interpreter specializes each instruction for what
        # it meets (here: the one method it calls), see own_copy
        guarded.__code__ = guarded.__code__.replace()
        functools.update_wrapper(guarded, method)
        guarded._rt_entry_point = True  # type: ignore[attr-defined]
        guarded._rt_options = (fallback, raise_without_loader)  # type: ignore[attr-defined]
        return guarded

    return decorate


def own_copy(function: Callable[..., Any]) -> Callable[..., Any]:
    """A copy of ``function`` whose code object is its own (for an entry point made by
    :func:`entry_point`: of the method, guarded anew with the same options).

    CPython (3.11 and later) specializes each bytecode instruction in place for the types
    and attributes it meets, and gives up where it meets several: a method that the slave
    classes of several models share (get_real, set_real, do_step of the FMI 2.0 binding)
    runs generic attribute look-ups and calls when those models run side by side, as in a
    co-simulation. A copy per class keeps every one of them specialized."""
    options = getattr(function, "_rt_options", None)
    method = function.__wrapped__ if options is not None else function  # type: ignore[attr-defined]
    copy = types.FunctionType(method.__code__.replace(), method.__globals__, method.__name__,
                              method.__defaults__, method.__closure__)
    copy.__kwdefaults__ = method.__kwdefaults__
    functools.update_wrapper(copy, method)
    del copy.__wrapped__  # a copy, not a wrapper
    if options is None:
        return copy
    fallback, raise_without_loader = options
    return entry_point(fallback, raise_without_loader=raise_without_loader)(copy)


def _pass_on(slave: Any) -> None:
    """A SIGINT was deferred: pass it on if the guard that calls this ends the outermost
    FMU call of the main thread (a call on another thread, or one inside another FMU
    call, leaves it to the outermost call's guard)."""
    if _get_ident() != _MAIN_IDENT or _S.depth[0] > 0:
        return
    # 0: here, 1: the guard, its f_back: its caller (None when a C host called it directly:
    # the loader's fast path or PythonFMU's binary, with no Python frame below)
    if _in_guard(sys._getframe(1).f_back, _GUARD_NAME):
        return
    _S.pending[0] = False
    _deliver_later(_channel(slave))


def _counting_guard(method: Callable[..., Any],
                    failed: Callable[[Any, BaseException, tuple], Any]) -> Callable[..., Any]:
    """The guard where an older copy of this module made the deferral state: its handler
    defers while ``depth`` > 0, so calls on the main thread count themselves."""
    depth, pending, handler = _S.depth, _S.pending, _S.handler

    def guarded(self: Any, *args: Any, **kwargs: Any) -> Any:
        if _get_ident() != _MAIN_IDENT:
            try:
                return method(self, *args, **kwargs)
            except BaseException as error:  # noqa: BLE001 - see _guard_failed
                return failed(self, error, args)
        if _getsignal(_SIGINT) is not handler:
            _install_handler()
        depth[0] += 1
        try:
            return method(self, *args, **kwargs)
        except BaseException as error:  # noqa: BLE001 - see _guard_failed
            return failed(self, error, args)
        finally:
            depth[0] -= 1
            if pending[0] and not depth[0]:  # the outermost call is over: pass a SIGINT on
                pending[0] = False
                _deliver_later(_channel(self))

    return guarded


def _fixed_arity(method: Callable[..., Any]) -> int:
    """The number of arguments after ``self`` if ``method`` takes exactly that many
    positional arguments (no defaults, ``*args``, keywords); else -1."""
    code = getattr(method, "__code__", None)
    if code is None or getattr(method, "__defaults__", None) or getattr(method, "__kwdefaults__", None):
        return -1
    if code.co_flags & 0x0C or code.co_kwonlyargcount:  # CO_VARARGS | CO_VARKEYWORDS
        return -1
    return code.co_argcount - 1


def _guard_failed(slave: Any, name: str, error: BaseException, fallback: Any, args: tuple,
                  raise_without_loader: bool) -> Any:
    """What the guard does with an exception of an entry point (see :func:`entry_point`).
    ``SystemExit`` and other non-``Exception`` errors are internal errors too: nothing may
    reach PythonFMU's binary."""
    if isinstance(error, FmuStatusError):
        return _failed(slave, name, error.status, error.message, error, fallback, args,
                       raise_without_loader)
    if isinstance(error, KeyboardInterrupt):  # the host's own handler raised it in here
        _S.pending[0] = True
        return _failed(slave, name, Status.ERROR, f"{name} interrupted before it finished; "
                       "the interrupt is passed on to the host", error, fallback, args, False)
    return _failed(slave, name, Status.ERROR,
                   f"internal error in {name}: {type(error).__name__}: {error}",
                   error, fallback, args, raise_without_loader)


def _failed(slave: Any, name: str, status: Status, message: str, error: BaseException,
            fallback: Any, args: tuple, raise_without_loader: bool) -> Any:
    channel = _channel(slave)
    channel.report(slave, status, message)
    if raise_without_loader and not channel.native and status >= Status.ERROR:
        _raise_balanced(slave, error)
    return _fallback_value(fallback, slave, args)


def _raise_balanced(slave: Any, error: BaseException) -> None:
    """Without the loader the only way to report an error is an exception (fmi2Fatal).
    PythonFMU then releases the instance, its class and its log queue once, and
    fmi2FreeInstance releases them again: take one extra reference to each first, so that
    freeing after fmi2Fatal is safe (a host that never frees leaks one instance)."""
    if not getattr(slave, "_hosted", False):
        raise error
    try:
        import ctypes

        incref = ctypes.pythonapi.Py_IncRef
    except (ImportError, AttributeError):
        return  # raising could crash the host later: report nothing more
    for obj in (slave, type(slave), slave.log_queue):
        incref(ctypes.py_object(obj))
    raise error


def state_decoder(decode: Callable[[bytes], Any], model_name: str, state_format: int
                  ) -> Callable[[bytes], Any]:
    """A ``_fmu_state_from_bytes`` that returns None for bytes that are not a state of
    ``model_name`` in ``state_format`` (never raises). The loader turns None into fmi2Error."""

    def from_bytes(data: bytes) -> Any:
        try:
            state = decode(data)
        except Exception:  # noqa: BLE001 - garbage of any kind
            return None
        if not (isinstance(state, dict) and state.get("model") == model_name
                and state.get("format") == state_format):
            return None
        return state

    return from_bytes
