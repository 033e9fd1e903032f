"""Running the cases of a sweep on Dask, storing each result as it arrives.

The client submits at most ``max_in_flight`` tasks at a time (``client.submit`` +
``distributed.as_completed``) and tops the window up as results arrive, so a sweep of
thousands of runs never floods the scheduler. Each task runs
:func:`execute_case`, which turns a runner's exception or non-finite metrics into a
failed result; a run that kills its worker process comes back as ``KilledWorker``
(after ``allowed-failures`` + 1 attempts) and is stored as failed too.

Runs of the default runner (real FMUs), and every run when a ``run_timeout`` is set, go
in a forked child of the worker (:func:`ehss_fmi.supervision.call_in_child`): an FMU
that crashes or exits the process fails that run with the component, the FMI call and
the signal, and a run longer than ``run_timeout`` is killed and stored failed with the
simulated time it reached; the worker itself goes on with the next run.
"""

from __future__ import annotations

import contextlib
import logging
import math
import numbers
import os
import sys
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace

from distributed.diagnostics.plugin import WorkerPlugin

from .cases import Case
from .errors import SweepError
from .store import END_TIME, ResultStore, RunResult, Status, one_line

Runner = Callable[[Case], Mapping[str, object]]
"""A run function: a case in, metric name -> value out (module-level, picklable)."""

Callback = Callable[[Case, RunResult], None]

ALLOWED_FAILURES = 1
"""``distributed.scheduler.allowed-failures`` of the embedded cluster: a case that kills
its worker is tried twice, then recorded as failed."""

KILLED_SUBMISSIONS = 2
"""How often a case whose task ended in ``KilledWorker`` is submitted in all before it is
recorded failed. A worker that dies takes every task it holds with it, so a healthy case
queued behind a crashing one can be blamed; a fresh submission clears its count, while a
case that really kills its worker does so again."""

WORKERLESS_TIMEOUT_S = 180.0
"""How long a sweep with runs pending waits for a cluster that has no worker (a nanny
restarting a worker takes seconds; 60 s at most under ``restart_workers``) before it
stops with :class:`SweepError` instead of waiting forever."""

WORKER_CHECK_INTERVAL_S = 5.0
"""How often, while no run completes, the sweep asks the scheduler for its workers."""

WINDOW_PER_THREAD = 4
"""Default tasks in flight per worker thread. More than 2 per thread makes Dask treat
the tasks as root tasks and queue them on the scheduler (``worker-saturation`` 1.0 in
the embedded cluster), so a worker holds one task at a time."""

RUN_WARNINGS_KEPT = 10
"""Distinct warnings a run brings back from its worker (:class:`_RunWarnings`)."""

SWEEP_WARNINGS_SHOWN = 20
"""Distinct warnings of the runs that a sweep shows (:class:`_WarningDigest`)."""

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- in the worker


def _plain(value: object) -> float | int | None:
    """A metric value as a Python float/int (numpy scalars included) or None."""
    if value is None:
        return None
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    raise TypeError(f"not a number: {value!r}")


def _worker_address() -> str | None:
    try:
        from distributed import get_worker

        return get_worker().address
    except ValueError:  # not inside a Dask worker (direct call)
        return None


def _taints_process(exc: BaseException) -> bool:
    """Whether an error came out of an FMU call (``ehss_fmi.master.FmuCallError`` and
    ``StepDiscarded``): a PythonFMU slave that raised can leave the interpreter corrupted
    (docs/master.md), so its worker process is restarted."""
    errors = sys.modules.get("ehss_fmi.master.errors")
    if errors is None:
        return False
    return isinstance(exc, (errors.FmuCallError, errors.StepDiscarded))


def execute_case(runner: Runner, case: Case, run_timeout: float | None = None,
                 own_process: bool = False) -> RunResult:
    """Run one case with ``runner`` and judge the outcome (this is the Dask task).

    A run fails when the runner raises, when it returns no value for a requested
    metric, or when a metric is not finite (nan or +-inf: the simulation diverged).
    ``None`` is a valid value (undefined, e.g. no reaching time for a PID run).

    With ``own_process`` or a ``run_timeout`` (s, wall time) the run goes in a forked
    child process: a crash (signal, ``exit()``) or a run longer than ``run_timeout``
    (killed) is a failed result naming the FMI call under way and the simulated time.
    """
    if not (own_process or run_timeout is not None):
        return _judged_run(runner, case)
    from ..supervision import Abort, call_in_child

    start = time.perf_counter()
    outcome = call_in_child(lambda: _judged_run(runner, case), run_timeout)
    if not isinstance(outcome, Abort):
        return replace(outcome, restart_worker=False)  # the worker ran no FMU code itself
    if outcome.timed_out is not None:
        reached = f"t = {outcome.time:.6g} s" if outcome.time is not None else "none (not started)"
        reason = (f"run_timeout: still running after {outcome.timed_out:g} s (wall time), killed; "
                  f"simulated time reached: {reached}; {outcome.stuck()}")
    else:
        reason = outcome.cause()
    return RunResult(case.run_id, Status.FAILED, one_line(reason), time.perf_counter() - start,
                     _worker_address(), {})


class _RunWarnings(logging.Handler):
    """Collects the warnings of the package's loggers during one run in a worker, where
    they would otherwise reach the worker's stderr once per run (a sweep of 1000 runs
    printed the same unit warning 1000 times, ``--quiet`` or not). The run's result
    carries them back; the sweep shows each distinct one once (:class:`_WarningDigest`)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: dict[str, None] = {}
        self.dropped = 0

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = one_line(record.getMessage())
        except (TypeError, ValueError):  # a record whose arguments do not format
            text = one_line(str(record.msg))
        if text in self.messages:
            return
        if len(self.messages) < RUN_WARNINGS_KEPT:
            self.messages[text] = None
        else:
            self.dropped += 1

    def collected(self) -> tuple[str, ...]:
        more = (f"... and {self.dropped} more distinct warning(s) of this run",) if self.dropped else ()
        return (*self.messages, *more)


@contextlib.contextmanager
def _collecting_warnings() -> Iterator[_RunWarnings]:
    package = logging.getLogger("ehss_fmi")
    handler, propagate = _RunWarnings(), package.propagate
    package.addHandler(handler)
    package.propagate = False  # to the result, not to the worker's stderr
    try:
        yield handler
    finally:
        package.removeHandler(handler)
        package.propagate = propagate


def _judged_run(runner: Runner, case: Case) -> RunResult:
    with _collecting_warnings() as said:
        result = _judged_run_of(runner, case)
    return replace(result, warnings=said.collected())


def _judged_run_of(runner: Runner, case: Case) -> RunResult:
    start = time.perf_counter()
    worker = _worker_address()

    def failed(reason: str, restart: bool = False) -> RunResult:
        return RunResult(case.run_id, Status.FAILED, one_line(reason),
                         time.perf_counter() - start, worker, {}, restart)

    try:
        values = runner(case)
    # Any error of a run (FMU, master, scenario, physics, ...) is that run's result:
    # it is recorded and the sweep goes on. SystemExit too (sys.exit in a model).
    except (Exception, SystemExit) as exc:
        return failed(f"{type(exc).__name__}: {exc}", _taints_process(exc))
    wall = time.perf_counter() - start
    missing = [name for name in case.metrics if name not in values]
    if missing:
        return failed(f"runner returned no value for metric(s) {', '.join(missing)}")
    metrics: dict[str, float | int | None] = {}
    for name in case.metrics:
        try:
            metrics[name] = _plain(values[name])
        except TypeError as exc:
            return failed(f"metric {name}: {exc}")
    bad = [f"{k}={v!r}" for k, v in metrics.items()
           if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        return failed("diverged: non-finite metric(s) " + ", ".join(bad))
    end = values.get(END_TIME)
    return RunResult(case.run_id, Status.OK, None, wall, worker, metrics,
                     end_time_s=float(end) if isinstance(end, (int, float)) and math.isfinite(end) else None)


# --------------------------------------------------------------------------- the cluster


class SysPathPlugin(WorkerPlugin):
    """A worker plugin that puts directories on each worker's ``sys.path`` (so that a
    runner defined outside the installed package, e.g. in ``tests/``, is importable)."""

    name = "ehss-sweep-sys-path"

    def __init__(self, paths: Sequence[str]) -> None:
        self.paths = tuple(str(p) for p in paths)

    def setup(self, worker: object) -> None:
        for path in reversed(self.paths):
            if path not in sys.path:
                sys.path.insert(0, path)

    def teardown(self, worker: object) -> None:
        """Nothing to undo."""


@contextlib.contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None,
                worker_paths: Sequence[str] | None = None, quiet: bool = False,
                worker_env: Mapping[str, str] | None = None) -> Iterator[object]:
    """A ``distributed.Client``: to ``scheduler`` if given, else to an embedded
    ``LocalCluster`` of ``workers`` single-threaded worker processes (default: the
    number of CPUs). Python FMUs share their interpreter, so threads would not run
    cases in parallel; processes do. ``worker_env``: environment variables of the
    embedded cluster's worker processes (each nanny sets them, also in a worker it
    restarts), e.g. a ``TMPDIR`` of their own.
    """
    import dask
    from distributed import Client, LocalCluster

    paths = list(worker_paths or ())
    if scheduler is not None:
        with Client(scheduler) as client:
            if paths:
                client.register_plugin(SysPathPlugin(paths), name=SysPathPlugin.name)
            yield client
        return
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise SweepError(f"workers = {n}: need at least one worker")
    config = {"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
              "distributed.scheduler.worker-saturation": 1.0,
              "distributed.worker.daemon": False}
    with dask.config.set(config), warnings.catch_warnings():
        # Another cluster on the machine holds the dashboard port: not the user's concern.
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use", category=UserWarning)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None,
                               silence_logs=logging.CRITICAL if quiet else logging.ERROR,
                               **({"env": dict(worker_env)} if worker_env else {}))
        try:
            with Client(cluster) as client:
                if paths:
                    client.register_plugin(SysPathPlugin(paths),
                                           name=SysPathPlugin.name)
                yield client
        finally:
            cluster.close()


# --------------------------------------------------------------------------- the sweep


@dataclass(frozen=True)
class SweepOutcome:
    """Counts of one invocation of :func:`run_sweep`.

    Attributes:
        total: cases in the sweep.
        skipped: cases already in the store (resume).
        ok: runs stored ok by this invocation.
        failed: runs stored failed by this invocation.
        wall_time_s: wall time of the invocation, s.
    """

    total: int
    skipped: int
    ok: int
    failed: int
    wall_time_s: float

    @property
    def runs(self) -> int:
        return self.ok + self.failed


def _killed_result(case: Case, exc: BaseException, submissions: int) -> RunResult:
    return RunResult(case.run_id, Status.FAILED,
                     one_line(f"worker process died while running this case "
                              f"({type(exc).__name__}, {submissions} submission(s)): {exc}"),
                     None, None, {})


def run_sweep(cases: Sequence[Case], store: ResultStore, runner: Runner | None = None,
              *, client: object | None = None, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False,
              retry_failed: bool = False, max_in_flight: int | None = None,
              max_runs: int | None = None, progress: bool = True,
              on_result: Callback | None = None,
              worker_paths: Sequence[str] | None = None,
              run_timeout: float | None = None, isolate: bool = False) -> SweepOutcome:
    """Run ``cases`` on Dask and append each result to ``store`` as it arrives.

    Args:
        cases: the expanded sweep (:func:`~ehss_fmi.sweep.cases.expand`).
        store: where results go; it must be empty unless ``resume``.
        runner: the run function (default: :func:`ehss_fmi.sweep.runner.run_case`).
        client: an existing ``distributed.Client`` (then ``workers``, ``scheduler`` and
            ``worker_paths`` are ignored); default: one from :func:`open_client`.
        resume: skip the cases already stored (ok or failed).
        retry_failed: with ``resume``, run the failed cases again.
        max_in_flight: tasks submitted at a time (default: :data:`WINDOW_PER_THREAD`
            per worker thread of the cluster).
        max_runs: run at most this many of the remaining cases.
        progress: show a tqdm bar (completed, failed, remaining, ETA).
        on_result: called in the client after each stored result (may raise
            ``KeyboardInterrupt`` to stop: runs in flight are cancelled, not stored).
        run_timeout: wall-time limit of one run, s (None: none); a run that exceeds it
            is killed and stored failed. Runs of the default runner, and every run with
            a limit, go in a child process of their worker (:func:`execute_case`).
        isolate: run every component's FMU in a process of its own (``Case.isolate``;
            the run ids and the results are those of in-process runs).

    Raises:
        StoreError: a non-empty store without ``resume``, or one of another spec.
    """
    from .store import StoreError

    started = time.perf_counter()
    for option, value in (("max_runs", max_runs), ("max_in_flight", max_in_flight)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise SweepError(f"{option} = {value!r}: must be an integer >= 1")
    own_process = runner is None  # real FMUs: a crash or hang must not take the worker
    if runner is None:
        from .runner import run_case as runner
    done: set[str] = set()
    if store.exists() and store.rows():
        if not resume:
            raise StoreError(f"{store.path} already holds results: resume the sweep "
                             f"(--resume) or choose another output directory")
        done = store.completed_ids(include_failed=not retry_failed)
    pending = [replace(c, isolate=True) if isolate else c for c in cases if c.run_id not in done]
    skipped = len(cases) - len(pending)
    if max_runs is not None:
        pending = pending[:max_runs]
    counts = {Status.OK: 0, Status.FAILED: 0}
    store.open()
    try:
        if pending:
            if client is None:
                with open_client(workers, scheduler, worker_paths,
                                 quiet=not progress) as own:
                    _drive(own, pending, store, runner, counts, max_in_flight, progress,
                           on_result, (run_timeout, own_process))
            else:
                _drive(client, pending, store, runner, counts, max_in_flight, progress,
                       on_result, (run_timeout, own_process))
    finally:
        store.close()
    return SweepOutcome(len(cases), skipped, counts[Status.OK], counts[Status.FAILED],
                        time.perf_counter() - started)


def _restart(client: object, worker: str) -> None:
    """Restart a worker process through its nanny (a task it picked up meanwhile is
    rescheduled); a worker without a nanny is left alone, with a warning."""
    try:
        status = client.restart_workers([worker], timeout=60, raise_for_error=False)
    except (OSError, ValueError, TimeoutError) as exc:
        log.warning("could not restart worker %s after an FMU error: %s", worker, exc)
        return
    if status.get(worker) != "OK":
        log.warning("could not restart worker %s after an FMU error: %s", worker, status)


def _completed(futures: object, client: object) -> Iterator[object]:
    """The futures of ``futures`` (a ``distributed.as_completed``) as they complete.

    Raises:
        SweepError: runs are pending and the cluster has had no worker for
            :data:`WORKERLESS_TIMEOUT_S` (e.g. a worker restart that never came back),
            so the sweep stops (the store keeps every finished run) instead of hanging.
    """
    workerless_since: float | None = None
    next_check = time.monotonic() + WORKER_CHECK_INTERVAL_S
    while not futures.is_empty():
        if futures.has_ready():
            workerless_since = None
            yield next(futures)
            continue
        time.sleep(0.02)
        now = time.monotonic()
        if now < next_check:
            continue
        next_check = now + WORKER_CHECK_INTERVAL_S
        if client.nthreads():
            workerless_since = None
        elif workerless_since is None:
            workerless_since = now
        elif now - workerless_since >= WORKERLESS_TIMEOUT_S:
            raise SweepError(f"the Dask cluster has had no worker for {now - workerless_since:.0f} s "
                             f"with {futures.count()} runs submitted; the store keeps the finished runs "
                             "(continue with --resume once the cluster has workers)")


class _WarningDigest:
    """Shows the warnings that runs bring back (:class:`_RunWarnings`): each distinct one
    once, naming the first run that gave it, at most :data:`SWEEP_WARNINGS_SHOWN` in all;
    at the end one line counts them when any came twice or was left out."""

    def __init__(self) -> None:
        self.seen: dict[str, int] = {}
        self.runs = 0

    def add(self, result: RunResult) -> None:
        if not result.warnings:
            return
        self.runs += 1
        for text in result.warnings:
            if text not in self.seen:
                if len(self.seen) < SWEEP_WARNINGS_SHOWN:
                    log.warning("run %s: %s", result.run_id, text)
                self.seen[text] = 0
            self.seen[text] += 1

    def close(self) -> None:
        hidden = len(self.seen) - SWEEP_WARNINGS_SHOWN
        if hidden > 0 or any(n > 1 for n in self.seen.values()):
            log.warning("%d run(s) gave warnings, %d distinct: each shown once%s", self.runs,
                        len(self.seen), f", {hidden} not shown" if hidden > 0 else "")


def _drive(client: object, pending: Sequence[Case], store: ResultStore, runner: Runner,
           counts: dict[Status, int], max_in_flight: int | None, progress: bool,
           on_result: Callback | None, how: tuple[float | None, bool] = (None, False)) -> None:
    from concurrent.futures import CancelledError

    from distributed import as_completed
    from distributed.scheduler import KilledWorker
    from tqdm.auto import tqdm

    window = max_in_flight or WINDOW_PER_THREAD * max(1, sum(client.nthreads().values()))
    token = uuid.uuid4().hex[:8]
    queue = iter(pending)
    by_key: dict[str, tuple[Case, object]] = {}
    submissions: dict[str, int] = {}
    futures = as_completed()

    def submit(case: Case) -> None:
        n = submissions.get(case.run_id, 0) + 1
        submissions[case.run_id] = n
        future = client.submit(execute_case, runner, case, *how, pure=False,
                               key=f"ehss-run-{case.run_id}-{token}-{n}")
        by_key[future.key] = (case, future)
        futures.add(future)

    def submit_next() -> None:
        case = next(queue, None)
        if case is not None:
            submit(case)

    for _ in range(window):
        submit_next()
    # disable only when asked: left unset, tqdm honours $TQDM_DISABLE as the run's bars do
    bar = tqdm(total=len(pending), unit="run", dynamic_ncols=True, desc="sweep",
               **({} if progress else {"disable": True}))
    said = _WarningDigest()
    try:
        for future in _completed(futures, client):
            case, _ = by_key.pop(future.key)
            try:
                result = future.result()
            except KilledWorker as exc:
                if submissions[case.run_id] < KILLED_SUBMISSIONS:
                    log.warning("run %s: its worker died; submitting it again",
                                case.run_id)
                    future.release()
                    submit(case)
                    continue
                result = _killed_result(case, exc, submissions[case.run_id])
            except CancelledError:
                log.warning("run %s was cancelled by the cluster; not stored",
                            case.run_id)
                submit_next()
                continue
            # The result could not come back (e.g. it failed to unpickle): still a
            # result of this run, recorded, and the sweep goes on.
            except Exception as exc:  # noqa: BLE001
                result = RunResult(case.run_id, Status.FAILED,
                                   one_line(f"{type(exc).__name__}: {exc}"), None, None, {})
            future.release()
            store.append(case, result)
            said.add(result)
            if result.restart_worker and result.worker is not None:
                _restart(client, result.worker)
            counts[result.status] += 1
            # the counts first, then the step that redraws the bar: no lag of one run
            bar.set_postfix({"ok": counts[Status.OK], "failed": counts[Status.FAILED],
                             "left": len(pending) - bar.n - 1}, refresh=False)
            bar.update(1)
            if on_result is not None:
                on_result(case, result)
            submit_next()
    except BaseException:
        outstanding = [f for _, f in by_key.values()]
        futures.clear()
        if outstanding:
            client.cancel(outstanding)
        raise
    finally:
        bar.close()
        said.close()
