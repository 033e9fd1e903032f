"""A run's figures drawn in forked processes, beside the simulation and each other.

Drawing and saving the figures of a run costs more than its simulation on our FMUs, and
a third of that is matplotlib's import and first-use costs (fonts, glyph caches, the
mathtext parser) and making the figures' axes and ticks. :class:`FigureWorkers` forks
one *figure process* before the simulation: on the other core, while the FMUs run, it
imports matplotlib, draws a small figure into memory (:func:`ehss_fmi.figures.warm_up`)
and makes the run's figures up to their data (its ``prepare``:
:func:`ehss_fmi.figures.prepare_shells`, which stops as soon as the figures are handed
over), then waits. When the run is over,
:meth:`FigureWorkers.draw` hands it the figures (:class:`~ehss_fmi.figures.FigureJob`,
pickled with the run's signals); it forks the other processes from itself (warm at once)
and shares the figures with them by weight, the largest first. Each writes its figures
(atomically, into the run's staging folder); the paths, or the first exception a job
raised, come back and are returned, or raised, here. A job may use what others drew (its
``uses``: their indexes; e.g. the overview, tiled from the panels' pixels): it runs in the
figure process once they are done, and gets their :class:`Drawn` data, which stays there.

Nothing outlives the run: the figure process ignores SIGINT (the run's own process
decides, as before), closes its copy of the run's output locks before anything else,
dies with the process that forked it (Linux: ``PR_SET_PDEATHSIG``; it is also listed
with the supervisor, :mod:`ehss_fmi.supervision`), as its helpers die with it, and
leaving the ``with`` block kills and reaps it if it is still there, so a failed or
interrupted run publishes nothing and a staging folder is never written to after it is
removed. A process that dies raises :class:`FigureProcessDied` (one line: its pid and
signal or exit status).

``EHSS_FMI_FIGURE_WORKERS=N`` sets the number of drawing processes of ``ehss-fmi run``
(``0``: in the run's own process, as :func:`ehss_fmi.run.run_scenario` does unless
asked). Standard library only here; matplotlib is imported by the figure process.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import struct
from functools import partial
from typing import Callable, NamedTuple, Sequence

from . import atomic, supervision

WORKERS_ENV = "EHSS_FMI_FIGURE_WORKERS"
"""Environment variable: the number of figure processes of ``ehss-fmi run`` (0: none)."""

_HEADER = struct.Struct("<Q")  # a message: its length (bytes), then its pickle
_READY = b"R"  # the figure process's first byte: it has dropped what it must not hold


class FigureProcessDied(RuntimeError):
    """A figure process ended without sending its figures (killed, crashed, exited)."""


class Drawn(NamedTuple):
    """The result of a job that other jobs use: its ``path`` (what :meth:`FigureWorkers.draw`
    returns for it) and ``data`` (what the jobs that use it get: e.g. its pixels)."""

    path: object
    data: object


def _uses(job: object) -> tuple[int, ...]:
    """The indexes of the jobs whose :class:`Drawn` data ``job`` takes (after its own
    arguments): its ``uses``, none for a plain callable."""
    return tuple(getattr(job, "uses", ()))


def _path(result: object) -> object:
    return result.path if isinstance(result, Drawn) else result


def _data(result: object) -> object:
    return result.data if isinstance(result, Drawn) else result


def _run_dependent(jobs: Sequence[object], results: list) -> None:
    """The jobs that use others' results, in order, into ``results`` (which holds the others')."""
    for index, job in enumerate(jobs):
        uses = _uses(job)
        if uses:
            if any(used >= index for used in uses):
                raise ValueError(f"figure job {index} uses {uses}: only jobs before it")
            results[index] = job(*[_data(results[used]) for used in uses])  # type: ignore[operator]


def run_in_order(jobs: Sequence[object]) -> list:
    """``jobs`` run here, one after the other (those with ``uses`` after the others); their
    paths in the order of ``jobs``."""
    results: list = [None if _uses(job) else job() for job in jobs]  # type: ignore[operator]
    _run_dependent(jobs, results)
    return [_path(result) for result in results]


def default_count() -> int:
    """The number of figure processes for a run: :data:`WORKERS_ENV` when set (a
    non-negative integer), else 2 where ``fork`` exists and this process may use at
    least 2 CPUs, else 0. Raises ValueError (naming the variable and value) when the
    variable is not a non-negative integer."""
    raw = os.environ.get(WORKERS_ENV)
    if raw is not None and raw.strip():
        try:
            count = int(raw)
        except ValueError:
            count = -1
        if count < 0:
            raise ValueError(f"{WORKERS_ENV}={raw!r}: must be a non-negative integer (0: draw in process)")
        return count if hasattr(os, "fork") else 0
    if not hasattr(os, "fork"):
        return 0
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return 2 if cpus >= 2 else 0


def _widen(fd: int) -> None:
    """Linux: a pipe buffer of 1 MiB (the figures' message, about 1.5 MB for the paper
    scenario, then passes in two writes instead of two dozen; a helper's reply, 3.5 MB of
    pixels, in four)."""
    try:
        import fcntl

        fcntl.fcntl(fd, 1031, 1 << 20)  # F_SETPIPE_SZ
    except (ImportError, OSError):
        pass


def _share(jobs: Sequence[object], count: int) -> list[list[tuple[int, object]]]:
    """``jobs`` (with their indexes) in ``count`` shares of about equal ``weight``: the
    largest first, each to the least loaded share; those with ``uses`` in none (they run
    after the others)."""
    shares: list[list[tuple[int, object]]] = [[] for _ in range(count)]
    loads = [0.0] * count
    independent = [i for i in range(len(jobs)) if not _uses(jobs[i])]
    for index in sorted(independent, key=lambda i: -getattr(jobs[i], "weight", 1.0)):
        least = loads.index(min(loads))
        shares[least].append((index, jobs[index]))
        loads[least] += getattr(jobs[index], "weight", 1.0)
    return [share for share in shares if share]


def _send_message(fd: int, value: object) -> None:
    """``value`` pickled, after its length, written whole to ``fd`` (blocking)."""
    try:
        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as error:  # noqa: BLE001 - e.g. an exception that does not pickle
        payload = pickle.dumps((False, RuntimeError(f"{value!r:.300} ({error})")))
    message = memoryview(_HEADER.pack(len(payload)) + payload)
    while message:
        message = message[os.write(fd, message):]


def _receive_message(fd: int) -> object | None:
    """The message read from ``fd`` up to its end of file (blocking); ``None`` when it is
    not whole (the writer died, or sent nothing)."""
    data = bytearray()
    while chunk := os.read(fd, 1 << 20):
        data += chunk
    if len(data) < _HEADER.size or len(data) != _HEADER.size + _HEADER.unpack_from(data)[0]:
        return None
    return pickle.loads(memoryview(data)[_HEADER.size:])


def _death(pid: int, status: int) -> FigureProcessDied:
    how = (f"was ended by {supervision.describe_signal(os.WTERMSIG(status))}" if os.WIFSIGNALED(status)
           else f"exited with status {os.WEXITSTATUS(status)}")
    return FigureProcessDied(f"the figure process (pid {pid}) {how} before it sent its figures")


class FigureWorkers:
    """Figures drawn by ``count`` processes: one forked by :meth:`start` (or on entering
    the ``with`` block), which warms matplotlib up and, when :meth:`draw` hands it the
    figures, forks the others from itself (warm too: one process warming up beside the
    simulation takes no core from it on 2 CPUs, two would). With ``count`` 0 (or where
    ``fork`` fails), :meth:`draw` draws in this process. ``prepare``: called in the figure
    process after the warm-up, while it waits, with a function that says whether the
    figures have been handed over (e.g. :func:`ehss_fmi.figures.prepare_shells`: the
    figures made ahead up to their data, which stops there: it only uses the time the
    process would wait); an exception it raises is ignored (the jobs make what it did
    not)."""

    def __init__(self, count: int, prepare: Callable[[Callable[[], bool]], object] | None = None) -> None:
        if count < 0:
            raise ValueError(f"count={count!r}: must be >= 0")
        self.count = count
        self.prepare = prepare
        self._pid: int | None = None
        self._to_child = self._from_child = -1

    def __enter__(self) -> "FigureWorkers":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        """Whether the figure process is there, waiting for :meth:`draw`."""
        return self._pid is not None

    def start(self) -> None:
        """Fork the figure process (it imports matplotlib and warms it up, then waits)."""
        if self.count == 0 or self._pid is not None:
            return
        supervision.prepare_helpers()
        job_r, job_w = os.pipe()
        reply_r, reply_w = os.pipe()
        _widen(job_w)
        parent = os.getpid()
        # no SIGINT/SIGTERM between the fork and the child's own handlers (it would run
        # the run's handlers there); pending ones reach this process once unblocked
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            pid = os.fork()
        except OSError:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            for fd in (job_r, job_w, reply_r, reply_w):
                os.close(fd)
            return
        if pid == 0:  # the figure process: never returns
            atomic.drop_inherited_locks()  # first: it must never hold the run's folder
            os.close(job_w)
            os.close(reply_r)
            _serve(job_r, reply_w, parent, self.prepare, mask)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        os.close(job_r)
        os.close(reply_w)
        supervision.created(pid, supervision.PROCESS)  # killed if this process dies
        self._pid, self._to_child, self._from_child = pid, job_w, reply_r
        # it says when it holds nothing of this process (the output locks): from here on
        # a crash of this process leaves no folder locked by it (a millisecond or less)
        try:
            ready = os.read(reply_r, 1) == _READY
        except BaseException:  # an interrupt: no figure process left behind
            self.close()
            raise
        if not ready:
            self.close()  # it died at once: the figures are drawn here

    def draw(self, jobs: Sequence[object]) -> list:
        """Run ``jobs`` (callables returning a path or a :class:`Drawn`, picklable:
        :class:`~ehss_fmi.figures.FigureJob`) and return their paths in the order of
        ``jobs``, shared between the processes by ``weight`` (a job with ``uses``: in the
        figure process, with the data of those jobs, once they are done); without the
        figure process, here one after the other (:func:`run_in_order`). Raises the first
        exception a job raised, or :class:`FigureProcessDied`."""
        if self._pid is None or not jobs:
            self.close()  # nothing to draw there: it need not wait any longer
            return run_in_order(jobs)
        try:
            to_child, self._to_child = self._to_child, -1
            try:
                _send_message(to_child, (list(jobs), self.count))
            except BrokenPipeError:
                pass  # it died: the reply pipe says so
            finally:
                os.close(to_child)
            reply = _receive_message(self._from_child)
            pid, status = self._reap(block=True)
            if reply is None:
                raise _death(pid, status)
            ok, value = reply  # type: ignore[misc]
            if not ok:
                raise value
            return value
        finally:
            self.close()

    def _reap(self, block: bool) -> tuple[int, int]:
        pid = self._pid
        assert pid is not None
        try:
            done, status = os.waitpid(pid, 0 if block else os.WNOHANG)
        except ChildProcessError:  # reaped elsewhere: the status is unknown
            done, status = pid, 0
        if done == pid:
            self._pid = None
            supervision.removed(pid)
        return pid, status

    def close(self) -> None:
        """Kill and reap the figure process if it is still there (not after :meth:`draw`);
        the processes it forked die with it."""
        for fd in (self._to_child, self._from_child):
            if fd >= 0:
                os.close(fd)
        self._to_child = self._from_child = -1
        if self._pid is None:
            return
        self._reap(block=False)
        if self._pid is not None:
            try:
                os.kill(self._pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._reap(block=True)


def _serve(job_fd: int, reply_fd: int, parent: int, prepare: Callable[[Callable[[], bool]], object] | None,
           mask: set) -> None:
    """The figure process: warm up, prepare, read the jobs, draw them with its helpers,
    reply, exit."""
    code = 0
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run's process decides
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        supervision.bind_to_parent(parent)
        os.write(reply_fd, _READY)
        from . import figures

        figures.warm_up()
        if prepare is not None:
            try:
                prepare(partial(_readable, job_fd))
            except Exception:  # noqa: BLE001 - only time is lost: each job makes its own figure
                pass
        request = _receive_message(job_fd)
        os.close(job_fd)
        if request is None:
            os._exit(0)  # the run ended without figures
        jobs, count = request  # type: ignore[misc]
        _send_message(reply_fd, _draw_shared(jobs, count, reply_fd))
    except BaseException:  # noqa: BLE001 - the run's process reports the death
        code = 1
    finally:
        os._exit(code)


def _readable(fd: int) -> bool:
    """Whether ``fd`` has something to read (or its end): the figures are being handed over."""
    return bool(select.select([fd], [], [], 0.0)[0])


def _draw_shared(jobs: list, count: int, reply_fd: int) -> tuple[bool, object]:
    """(True, the jobs' paths in order) or (False, the first exception): the first
    share drawn here, each other one in a process forked for it (which does not keep
    ``reply_fd``, this process's reply to the run: its end of file is this one's end),
    then the jobs that use others' results, here."""
    shares = _share(jobs, max(count, 1)) or [[]]
    helpers: list[tuple[int, int]] = []  # (pid, reply pipe) of those not yet collected
    me = os.getpid()
    try:
        for share in shares[1:]:
            read_fd, write_fd = os.pipe()
            _widen(write_fd)  # its reply: the panels' pixels for the overview, about 1 MB each
            pid = os.fork()
            if pid == 0:
                code = 0
                try:
                    os.close(read_fd)
                    os.close(reply_fd)
                    supervision.bind_to_parent(me)
                    _send_message(write_fd, _drawn(share))
                except BaseException:  # noqa: BLE001 - its parent reports the death
                    code = 1
                finally:
                    os._exit(code)
            os.close(write_fd)
            helpers.append((pid, read_fd))
        outcomes = [_drawn(shares[0])]
        while helpers:
            outcomes.append(_helper_result(*helpers[0]))
            helpers.pop(0)
        results: list = [None] * len(jobs)
        for ok, value in outcomes:
            if not ok:
                return False, value
            for index, result in value:  # type: ignore[union-attr]
                results[index] = result
        _run_dependent(jobs, results)
        return True, [_path(result) for result in results]
    except BaseException as error:  # noqa: BLE001 - handed to the run's process to raise
        return False, error
    finally:
        for pid, fd in helpers:  # not collected (an error here): end them
            os.close(fd)
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass


def _drawn(share: list) -> tuple[bool, object]:
    """(True, [(index, result), ...]) of ``share``, or (False, the exception of a job)."""
    try:
        return True, [(index, job()) for index, job in share]
    except BaseException as error:  # noqa: BLE001 - handed to the run's process to raise
        return False, error


def _helper_result(pid: int, fd: int) -> tuple[bool, object]:
    """A helper's reply (read to its end, the pipe then closed) once it has been reaped."""
    reply = _receive_message(fd)
    os.close(fd)
    _, status = os.waitpid(pid, 0)
    return reply if reply is not None else (False, _death(pid, status))  # type: ignore[return-value]
