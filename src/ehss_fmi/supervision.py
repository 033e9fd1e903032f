"""Commands in a supervised child process: an FMU that crashes the process (SIGSEGV,
``abort()``, ``exit()``) or does not return after an interrupt ends the command with one
line, nothing published and nothing left behind.

:func:`supervise` forks; the child runs the command as before (its own output, error
lines, interrupt handling and exit status) and the parent only waits, so the cost is one
``fork()`` and a pipe (docs/faults.md, "Crashes"). The child tells the parent, through
the pipe, what it created and must not leave behind (:func:`created`, :func:`removed`:
FMU extraction folders, temporary files, locked output directories, helper processes),
and the master writes a breadcrumb before each FMI call into memory shared with the
parent (:func:`label` once per call site, then ``CALL[0] = id`` and ``TIME[0] = t``: two
stores). When the child dies without saying that it finished, the parent removes what is
still listed, releases the output directories (their stages and locks) and returns a
:class:`Abort` naming the signal or exit status and the FMI call under way.

Interrupts: the first SIGINT or SIGTERM reaches the child (which stops at its next
communication point, as before); if it has not ended 5 s later (:data:`GRACE`;
``$EHSS_FMI_ABORT_GRACE``: :func:`grace_period`), or at a second signal, the parent kills it (and the helper processes it listed) and returns an
:class:`Abort` with ``signum`` set. Without a supervisor (scripts, tests, sweep workers)
every function here is a cheap no-op. Standard library only (layer 0).
"""

from __future__ import annotations

import errno
import mmap
import os
import select
import shutil
import signal
import sys
import tempfile
import threading
import time as _clock
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

GRACE = 5.0
"""Seconds between the first interrupt and killing a child that did not stop (s): the
default of :func:`grace_period`."""

GRACE_ENV = "EHSS_FMI_ABORT_GRACE"
"""``EHSS_FMI_ABORT_GRACE=0.3`` shortens (or lengthens) :data:`GRACE` (seconds, > 0)."""

DISABLE_ENV = "EHSS_FMI_SUPERVISE"
"""``EHSS_FMI_SUPERVISE=0`` runs commands in process (no crash line, no 5 s limit)."""

FILE, DIRECTORY, OUTPUT, PROCESS = "file", "dir", "output", "pid"
"""Kinds of what :func:`created` lists: removed (file, folder), released
(:class:`~ehss_fmi.atomic.OutputDirectory`: its stage and lock) or killed (process)."""

_SIGNALS = (signal.SIGINT, signal.SIGTERM)

# The breadcrumb: CALL[0] = label id of the FMI call the master started last (0: none),
# TIME[0] = its time (s). In a supervised child both are views of memory shared with the
# parent; otherwise of private memory (the stores cost the same and go nowhere).
CALL = memoryview(bytearray(4)).cast("i")
TIME = memoryview(bytearray(8)).cast("d")

_channel: int | None = None  # the child's end of the pipe to the supervisor
_labels: dict[tuple[str, str], int] = {}


class GraceSettingError(ValueError):
    """``$EHSS_FMI_ABORT_GRACE`` is not a number of seconds > 0."""


def grace_period() -> float:
    """The seconds a supervisor waits after the first interrupt before it kills a child
    that did not stop: ``$EHSS_FMI_ABORT_GRACE`` if set (finite, > 0), else :data:`GRACE`.
    Raises :class:`GraceSettingError` for any other value."""
    raw = os.environ.get(GRACE_ENV, "").strip()
    if not raw:
        return GRACE
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0.0 < value < float("inf"):
        raise GraceSettingError(f"${GRACE_ENV} = {raw!r}: not a number of seconds > 0 "
                                f"(the wait after an interrupt before a child that did not stop is killed; "
                                f"default {GRACE:g})")
    return value


def supervised() -> bool:
    """True in a supervised child (what :func:`created` and :func:`label` send is read)."""
    return _channel is not None


def _send(*fields: str) -> None:
    if _channel is None:
        return
    line = ("\t".join(f.replace("\t", " ").replace("\n", " ") for f in fields) + "\n").encode("utf-8", "replace")
    try:
        while line:  # short records (< PIPE_BUF) go in one atomic write
            line = line[os.write(_channel, line):]
    except OSError:
        pass  # the supervisor is gone: nothing to tell


def label(component: str, function: str) -> int:
    """The breadcrumb id of an FMI call site (``component``, ``function``): write it into
    ``CALL[0]`` (and the time into ``TIME[0]``) right before the call."""
    key = (component, function)
    found = _labels.get(key)
    if found is None:
        found = _labels[key] = len(_labels) + 1
        _send("L", str(found), component, function)
    return found


def addresses() -> tuple[int, int]:
    """The memory addresses of ``CALL[0]`` (a C ``int``) and ``TIME[0]`` (a ``double``),
    for code in C that calls FMUs itself (the master's kernel) and leaves the same
    breadcrumbs."""
    import ctypes

    return (ctypes.addressof(ctypes.c_int.from_buffer(CALL)),
            ctypes.addressof(ctypes.c_double.from_buffer(TIME)))


def enter(call: int, time: float | None) -> None:
    """Breadcrumb of a call off the hot path (``time`` in s, None: unknown)."""
    TIME[0] = time if time is not None else float("nan")
    CALL[0] = call


def left() -> None:
    """No FMI call under way (after a call off the hot path returned)."""
    CALL[0] = 0


def created(path: str | os.PathLike | int, kind: str) -> None:
    """List ``path`` (a file, a folder, an output directory, or a process id) as made by
    this process and to be cleaned up by the supervisor if the process dies."""
    _send("+", kind, os.fspath(path) if not isinstance(path, int) else str(path))


def removed(path: str | os.PathLike | int) -> None:
    """``path`` (listed with :func:`created`) is cleaned up: nothing to do for it."""
    _send("-", os.fspath(path) if not isinstance(path, int) else str(path))


@contextmanager
def temporary_directory(prefix: str) -> Iterator[str]:
    """``tempfile.TemporaryDirectory(prefix=prefix)``, listed with :func:`created`; an
    ``ehss_`` prefix gets this process's pid (``ehss_p<pid>_...``), so that the folders a
    killed process left are recognised and removed by the next run
    (:func:`ehss_fmi.master.fmi.remove_stale_extractions`)."""
    if prefix.startswith("ehss_"):
        prefix = f"ehss_p{os.getpid()}_{prefix[len('ehss_'):]}"
    with tempfile.TemporaryDirectory(prefix=prefix) as path:
        created(path, DIRECTORY)
        try:
            yield path
        finally:
            removed(path)


def progress_line(open_: bool) -> None:
    """A progress bar line is open (unfinished) on stderr, or closed again."""
    _send("B", "1" if open_ else "0")


# --------------------------------------------------------------------------- parent side


@dataclass
class Abort:
    """Why a supervised child did not finish: killed by ``child_signal``, or exited with
    ``exit_status`` without finishing, or stopped by the supervisor after the interrupt
    ``signum`` (``forced``: at a second interrupt, else after :data:`GRACE`)."""

    component: str | None = None    # the FMI call under way, when there was one
    function: str | None = None
    time: float | None = None       # its time (s)
    child_signal: int | None = None
    exit_status: int | None = None
    signum: int | None = None
    forced: bool = False            # stopped at a second interrupt (``second``), not after the grace
    grace: float = GRACE            # the wait after the first interrupt (s; :func:`grace_period`)
    second: int | None = None
    timed_out: float | None = None  # killed after this wall-time limit (s; call_in_child)
    outputs: tuple[Path, ...] = ()  # output directories the child was writing
    progress_open: bool = False     # a progress bar line was left unfinished

    @property
    def call(self) -> str | None:
        """``component plant's fmi2DoStep``, when known."""
        if self.function is None:
            return None
        return f"component {self.component}'s {self.function}" if self.component else self.function

    def cause(self) -> str:
        """What ended the process, e.g. ``component plant crashed the process in fmi2DoStep
        at t = 0.01 s: SIGSEGV (segmentation fault)`` (for a crash or an exit)."""
        at = f" at t = {self.time:.6g} s" if self.time is not None else ""
        verb, how = describe_death(self.child_signal, self.exit_status)
        if self.function is None:
            return f"the process died outside any FMI call: {how}"
        if self.component:
            return f"component {self.component} {verb} the process in {self.function}{at}: {how}"
        return f"the process died in {self.function}{at}: {how}"

    def stuck(self) -> str:
        """What did not return, e.g. ``component plant did not return from fmi2DoStep at
        t = 0.01 s`` (for a process that was killed)."""
        at = f" at t = {self.time:.6g} s" if self.time is not None else ""
        if self.component:
            return f"component {self.component} did not return from {self.function}{at}"
        if self.function is not None:
            return f"{self.function} did not return{at}"
        return "the master was not in an FMI call"

    @property
    def exit_code(self) -> int:
        """1 for a crash; 128 + the signal number after an interrupt."""
        return 128 + self.signum if self.signum else 1


class _Child:
    """The parent's view of the child: what it listed, its breadcrumb labels."""

    def __init__(self, pid: int, read_fd: int, shared: mmap.mmap) -> None:
        self.pid = pid
        self.fd = read_fd
        self.shared = shared
        self.buffer = b""
        self.labels: dict[int, tuple[str, str]] = {}
        self.listed: dict[str, str] = {}  # path -> kind, in creation order
        self.done: int | None = None
        self.result: bytes | None = None
        self.progress = False
        self.eof = False

    def drain(self) -> None:
        while True:
            try:
                data = os.read(self.fd, 65536)
            except BlockingIOError:
                return
            except OSError:
                return
            if not data:
                self.eof = True
                return
            self.buffer += data
            *lines, self.buffer = self.buffer.split(b"\n")
            for raw in lines:
                self._record(raw.decode("utf-8", "replace").split("\t"))

    def _record(self, fields: list[str]) -> None:
        tag = fields[0]
        if tag == "L" and len(fields) == 4:
            self.labels[int(fields[1])] = (fields[2], fields[3])
        elif tag == "+" and len(fields) == 3:
            self.listed[fields[2]] = fields[1]
        elif tag == "-" and len(fields) == 2:
            self.listed.pop(fields[1], None)
        elif tag == "B" and len(fields) == 2:
            self.progress = fields[1] == "1"
        elif tag == "D" and len(fields) == 2:
            self.done = int(fields[1])
        elif tag == "R" and len(fields) == 2:
            import base64

            self.result = base64.b64decode(fields[1])

    def breadcrumb(self) -> tuple[str | None, str | None, float | None]:
        call = memoryview(self.shared)[:4].cast("i")[0]
        t = memoryview(self.shared)[8:16].cast("d")[0]
        component, function = self.labels.get(call, (None, None))
        return component, function, (None if t != t else t)

    def kill(self) -> None:
        """SIGKILL the (live, not yet reaped) child and the helper processes it listed: the
        child first, so that it does not see its helpers die (and clean up half way)."""
        _kill(self.pid)
        self.kill_helpers()

    def kill_helpers(self) -> None:
        """SIGKILL the helper processes the child listed, and wait (at most
        :data:`HELPER_WAIT` s) until they are gone: a helper forked by the child (a figure
        process, an isolated FMU's process) holds the child's open files, among them the
        lock of its output directory, until it has died."""
        pids = [int(path) for path, kind in self.listed.items() if kind == PROCESS]
        for pid in pids:
            _kill(pid)
        deadline = _clock.monotonic() + HELPER_WAIT
        while any(process_alive(pid) for pid in pids) and _clock.monotonic() < deadline:
            _clock.sleep(0.005)

    def clean_up(self) -> None:
        """Remove what the dead child listed; release its output directories."""
        for path, kind in reversed(list(self.listed.items())):
            try:
                if kind == FILE:
                    os.unlink(path)
                elif kind == DIRECTORY:
                    shutil.rmtree(path, ignore_errors=True)
                elif kind == OUTPUT:
                    _release_output(Path(path))
            except OSError:
                pass

    def outputs(self) -> tuple[Path, ...]:
        return tuple(Path(p) for p, kind in self.listed.items() if kind == OUTPUT)


HELPER_WAIT = 5.0
"""Seconds the supervisor waits for killed helper processes to be gone (s)."""


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs: a zombie (dead, not yet reaped, e.g. a supervised
    child whose killed parent left it to an init that does not reap, or a killed helper of
    a dead child) is dead: it holds no files any more."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # someone else's live process (or not a pid): not ours to judge
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat_file:
            state = stat_file.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in (b"Z", b"X")


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except OSError:
        pass


def _release_output(target: Path) -> None:
    """Take and drop the lock of ``target``: removes a dead writer's stage and lock."""
    from .atomic import OutputDirectory, OutputError

    try:
        with OutputDirectory(target, replace=False):
            pass
    except OutputError:
        pass  # another writer holds it now: its business


def enabled() -> bool:
    """Whether :func:`supervise` forks here: POSIX, the main thread, not disabled, and
    stdout and stderr real files (a child's output would not reach an in-memory stream,
    such as pytest's ``capsys``)."""
    if not (hasattr(os, "fork") and hasattr(signal, "sigtimedwait")
            and threading.current_thread() is threading.main_thread()
            and os.environ.get(DISABLE_ENV, "1").strip().lower() not in ("0", "no", "false", "off")):
        return False
    try:
        sys.stdout.fileno()
        sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
        return False
    return True


def supervise(body: Callable[[], int]) -> int | Abort:
    """Run ``body`` (returning an exit status) in a supervised child process.

    Returns the child's exit status when it finished (whatever the status), else an
    :class:`Abort`. Where :func:`enabled` is false, returns ``body()``.
    """
    if not enabled():
        return body()
    grace = grace_period()
    shared = mmap.mmap(-1, mmap.PAGESIZE)
    _prctl()
    read_fd, write_fd = os.pipe()
    try:
        import fcntl

        fcntl.fcntl(write_fd, 1031, 1 << 20)  # F_SETPIPE_SZ: room for many records
    except (ImportError, OSError):
        pass
    watched = {*_SIGNALS, signal.SIGCHLD}
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    parent = os.getpid()
    previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, watched)
    try:
        pid = os.fork()
    except OSError:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)
        os.close(read_fd)
        os.close(write_fd)
        return body()
    if pid == 0:
        os.close(read_fd)
        _become_child(write_fd, shared, previous_mask, parent)
        code = 1
        try:
            code = body()
        finally:
            _finish_child(code)
    os.close(write_fd)
    os.set_blocking(read_fd, False)
    try:
        return _watch(_Child(pid, read_fd, shared), watched, grace)
    finally:
        os.close(read_fd)
        _discard_pending(watched)
        signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)


def call_in_child(function: Callable[[], object], timeout: float | None = None) -> object:
    """``function()`` in a forked child process (from any thread); its result (pickled)
    or an :class:`Abort` when the child crashed, exited, or ran longer than ``timeout``
    seconds (then it is killed: ``timed_out``). An exception ``function`` raises is
    raised here. Without ``os.fork``, ``function()`` runs here."""
    if not hasattr(os, "fork"):
        return function()
    import base64
    import pickle

    shared = mmap.mmap(-1, mmap.PAGESIZE)
    _prctl()  # resolved here, not in each child
    read_fd, write_fd = os.pipe()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:
        os.close(read_fd)
        _become_child(write_fd, shared, None, parent)
        try:
            try:
                payload = pickle.dumps((True, function()))
            except BaseException as exc:  # noqa: BLE001 - handed to the caller to raise
                payload = pickle.dumps((False, exc))
            _send("R", base64.b64encode(payload).decode("ascii"))
        finally:
            os._exit(0)
    os.close(write_fd)
    os.set_blocking(read_fd, False)
    child = _Child(pid, read_fd, shared)
    deadline = None if timeout is None else _clock.monotonic() + timeout
    timed_out = False
    try:
        status = None
        while status is None:
            wait = 0.5 if deadline is None else max(0.0, min(0.5, deadline - _clock.monotonic()))
            select.select([read_fd], [], [], wait)  # returns at the child's exit (EOF)
            child.drain()
            status = _reap(pid) if child.eof else _reaped(pid)
            if status is None and deadline is not None and _clock.monotonic() >= deadline:
                child.kill()
                status, timed_out = _reap(pid), True
        child.drain()
    finally:
        os.close(read_fd)
    if child.result is not None and os.WIFEXITED(status):
        ok, value = pickle.loads(child.result)
        if not ok:
            raise value
        return value
    component, function_name, t = child.breadcrumb()
    abort = Abort(component, function_name, t, outputs=child.outputs())
    if timed_out:
        abort.timed_out = timeout
    elif os.WIFSIGNALED(status):
        abort.child_signal = os.WTERMSIG(status)
    else:
        abort.exit_status = os.WEXITSTATUS(status)
    child.kill_helpers()
    child.clean_up()
    return abort


def _become_child(write_fd: int, shared: mmap.mmap, mask: set | None, parent: int) -> None:
    global _channel, CALL, TIME
    _channel = write_fd
    CALL = memoryview(shared)[:4].cast("i")
    TIME = memoryview(shared)[8:16].cast("d")
    TIME[0] = float("nan")
    _labels.clear()
    _set_parent_death_signal()
    if os.getppid() != parent:  # the supervisor died before the death signal was set
        os._exit(1)
    if mask is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


_PRCTL: list = []


def _prctl() -> object:
    """libc's ``prctl`` (Linux), or None; looked up once, before forking."""
    if not _PRCTL:
        found = None
        if sys.platform.startswith("linux"):
            try:
                import ctypes

                found = ctypes.CDLL(None).prctl
            except (OSError, AttributeError):
                found = None
        _PRCTL.append(found)
    return _PRCTL[0]


def _set_parent_death_signal() -> None:
    """Linux: the child is killed when the thread that forked it ends (the supervisor
    dies), so that no orphan keeps a hung FMU."""
    prctl = _prctl()
    if prctl is not None:
        prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG


def prepare_helpers() -> None:
    """Before forking helper processes (:func:`bind_to_parent`): look up what they need."""
    _prctl()


def bind_to_parent(parent: int) -> None:
    """In a helper process just forked by ``parent``: be killed when the thread that
    forked it ends (Linux), and end now if ``parent`` is gone already."""
    _set_parent_death_signal()
    if os.getppid() != parent:
        os._exit(1)


def _finish_child(code: int) -> None:
    """Flush, tell the supervisor the exit status, and end the child (never returns)."""
    import logging

    try:
        logging.shutdown()
    except Exception:  # noqa: BLE001 - the child ends regardless
        pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    _send("D", str(code if isinstance(code, int) else 1))
    # os._exit: the child skips the interpreter's shutdown (its exit handlers and
    # PythonFMU's library destructors: docs/fmus.md, "Exit"); the parent exits normally.
    os._exit(code if isinstance(code, int) else 1)


def _watch(child: _Child, watched: set, grace: float) -> int | Abort:
    first: int | None = None      # the first interrupt
    second: int | None = None
    deadline: float | None = None
    stopped: str | None = None    # "grace": not ended `grace` s after it, "forced": 2nd interrupt
    while True:
        timeout = 0.2 if deadline is None else max(0.0, min(0.2, deadline - _clock.monotonic()))
        info = signal.sigtimedwait(watched, timeout)
        child.drain()
        status = _reaped(child.pid)
        if status is not None:
            break
        if info is not None and info.si_signo in _SIGNALS:
            if first is None:
                first = info.si_signo
                deadline = _clock.monotonic() + grace
                if info.si_code != _SI_KERNEL:  # a terminal's Ctrl-C reached the child too
                    _forward(child.pid, first)
            else:
                stopped, second = "forced", info.si_signo
        if stopped is None and deadline is not None and _clock.monotonic() >= deadline:
            stopped = "grace"
        if stopped is not None:
            child.kill()
            status = _reap(child.pid)
            break
    child.drain()
    if stopped is None and child.done is not None and os.WIFEXITED(status) \
            and os.WEXITSTATUS(status) == child.done:
        return child.done
    component, function, t = child.breadcrumb()
    abort = Abort(component, function, t, outputs=child.outputs(), progress_open=child.progress)
    if stopped is not None:
        abort.signum, abort.forced, abort.second, abort.grace = first, stopped == "forced", second, grace
    elif os.WIFSIGNALED(status):
        abort.child_signal = os.WTERMSIG(status)
    else:
        abort.exit_status = os.WEXITSTATUS(status)
    child.kill_helpers()  # helper processes it listed, if any are left
    child.clean_up()
    return abort


_SI_KERNEL = 0x80


def _forward(pid: int, signum: int) -> None:
    try:
        os.kill(pid, signum)
    except OSError:
        pass


def _reaped(pid: int) -> int | None:
    try:
        done, status = os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        return 0
    return status if done else None


def _reap(pid: int) -> int:
    while True:
        try:
            return os.waitpid(pid, 0)[1]
        except ChildProcessError:
            return 0
        except OSError as exc:
            if exc.errno != errno.EINTR:
                raise


def _discard_pending(watched: set) -> None:
    """Consume signals that arrived after the child ended (they must not reach the
    parent's handlers when the mask is restored)."""
    while signal.sigtimedwait(watched, 0) is not None:
        pass


def describe_death(signum: int | None, exit_status: int | None) -> tuple[str, str]:
    """(verb, how) of a process that died in an FMU's call: ``("crashed", "SIGSEGV
    (segmentation fault)")`` for a signal, else ``("ended", "exit status 3 (exit() called
    before the work was done)")`` (the words of :meth:`Abort.cause` and of
    :class:`ehss_fmi.master.FmuCrashed`, for an FMU in the command's process or its own)."""
    if signum is not None:
        return "crashed", describe_signal(signum)
    return "ended", f"exit status {exit_status} (exit() called before the work was done)"


def describe_signal(signum: int) -> str:
    """``SIGSEGV (segmentation fault)``."""
    try:
        name = signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"
    text = signal.strsignal(signum) if hasattr(signal, "strsignal") else None
    return f"{name} ({text[0].lower() + text[1:]})" if text else name
