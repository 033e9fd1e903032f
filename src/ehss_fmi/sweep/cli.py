"""The ``ehss-fmi sweep`` subcommand (wired into ``ehss_fmi.cli`` by the lead).

Usage::

    ehss-fmi sweep SPEC [--workers N] [--scheduler ADDRESS] [--resume] [--out DIR]
                        [--retry-failed] [--max-runs K] [--max-in-flight M]
                        [--quiet] [--no-figures] [--dry-run] [--runner MODULE:FUNC]
                        [--run-timeout SECONDS] [--isolate]

Exit status: 0 when every run of the spec stored so far is ok; 1 when a run failed
(stderr gets one line: how many failed, and the first failure's reason; the store keeps
them, ``--resume --retry-failed`` runs them again), and for an unusable spec, store or
runner; 130 when interrupted (the store keeps every finished run; ``--resume``
continues).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from .errors import SweepError

DEFAULT_OUT = Path("out") / "sweeps"
"""Default parent of a sweep's output directory (``out/sweeps/<sweep name>``)."""

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_INTERRUPTED = 130


def add_sweep_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``sweep`` on the CLI's subparsers (sets ``handler=run_sweep_command``)."""
    parser = subparsers.add_parser(
        "sweep", help="parameter sweeps and Monte Carlo studies on Dask",
        description="Run a sweep spec (grids, Monte Carlo draws, controller variants) on "
                    "a Dask cluster, appending each run's metrics to OUT/results.csv "
                    "as it arrives, then draw the figures into OUT/figures/.")
    parser.add_argument("spec", type=Path, metavar="SPEC", help="sweep spec (TOML)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes of the embedded LocalCluster "
                             "(default: number of CPUs)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="use an existing Dask cluster (e.g. tcp://host:8786); its "
                             "workers need ehss-fmi installed and the scenario files")
    parser.add_argument("--resume", action="store_true",
                        help="skip the runs already stored in OUT/results.csv")
    parser.add_argument("--retry-failed", action="store_true",
                        help="with --resume, run the stored failed runs again")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help=f"output directory (default: {DEFAULT_OUT}/<sweep name>)")
    parser.add_argument("--max-runs", type=_at_least_one("--max-runs"), default=None, metavar="K",
                        help="run at most K of the remaining runs (e.g. a CI subset)")
    parser.add_argument("--max-in-flight", type=_at_least_one("--max-in-flight"), default=None,
                        metavar="M",
                        help="tasks submitted at a time (default: 4 per thread of the cluster)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bar or start line; the final counts stay")
    parser.add_argument("--no-figures", action="store_true", help="do not draw figures")
    parser.add_argument("--dry-run", action="store_true",
                        help="validate the spec, print the run count and exit")
    parser.add_argument("--run-timeout", type=float, default=None, metavar="SECONDS",
                        help="wall-time limit of one run (default: the spec's sweep.run_timeout, "
                             "else none); a run that exceeds it is killed and stored failed")
    parser.add_argument("--isolate", action="store_true",
                        help="run every component's FMU in a process of its own, as run --isolate "
                             "(a --runner of one's own gets it as case.isolate)")
    parser.add_argument("--runner", default=None, metavar="MODULE:FUNC",
                        help="run function (default: ehss_fmi.sweep.runner:run_case)")
    parser.add_argument("--worker-path", action="append", default=None, metavar="DIR",
                        help="directory to put on sys.path of the workers (and of this process, "
                             "to import --runner); repeatable")
    parser.add_argument("--force", action="store_true",
                        help="write into OUT even when it holds files that no sweep wrote there")
    parser.set_defaults(handler=run_sweep_command)
    return parser


def _load_runner(text: str | None) -> object:
    if text is None:
        return None
    module, _, name = text.partition(":")
    if not module or not name:
        raise SweepError(f"--runner {text!r}: expected MODULE:FUNCTION")
    try:
        function = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise SweepError(f"--runner {text!r}: {exc}") from None
    if not callable(function):
        raise SweepError(f"--runner {text!r}: not callable")
    return function


def _at_least_one(option: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{value}: must be at least 1")
        return value
    parse.__name__ = option
    return parse


OWN_FILES = ("results.csv", "spec.toml", "summary.json", "store.json")
"""What a sweep writes into its ``--out`` (and ``figures/*.png``)."""


def spec_copy(spec: Path) -> str:
    """The text of ``OUT/spec.toml``: the spec as it was, under a comment that says where it
    came from, since its relative paths (``base``, ``variants``) are relative to that folder
    and not to OUT."""
    source = spec.resolve()
    return (f"# copy of {source}, written by ehss-fmi sweep; its relative paths are relative "
            f"to {source.parent}\n" + spec.read_text(encoding="utf-8"))


def _foreign_entry(out: Path) -> str | None:
    """The first file in ``out`` that a sweep did not write, as a phrase, or None."""
    from ..atomic import MANIFEST_NAME

    if (out / MANIFEST_NAME).exists():
        return (f"holds {MANIFEST_NAME}: it is the output folder of an ehss-fmi run, not of a "
                "sweep (use another --out)")
    for entry in sorted(out.iterdir()):
        name = entry.name
        if entry.is_symlink():
            return f"holds {name!r} (a symbolic link), which no sweep wrote there"
        if name in OWN_FILES and entry.is_file():
            continue
        if name.startswith(tuple(f".{own}." for own in OWN_FILES)) and name.endswith(".tmp"):
            continue  # a write that a killed sweep left
        if name == "figures" and entry.is_dir():
            for figure in sorted(entry.iterdir()):
                if figure.is_symlink() or not figure.is_file() or not (
                        figure.suffix == ".png" or figure.name.endswith(".png.tmp")):
                    return f"holds 'figures/{figure.name}', which no sweep wrote there"
            continue
        return f"holds {name!r}, which no sweep wrote there"
    return None


def _check_out(out: Path, force: bool) -> None:
    """Refuse an ``--out`` that is not a folder of this sweep's own (before any write)."""
    if out.is_symlink():
        raise SweepError(f"{out}: is a symbolic link: give the folder it points to")
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: exists and is not a directory")
    if not out.is_dir() or force:
        return
    problem = _foreign_entry(out)
    if problem is not None:
        raise SweepError(f"{out}: {problem}" + ("" if "ehss-fmi run" in problem else
                         "; not written into (choose another --out, or --force)"))


def _check_store(store, cases, definition: str, resume: bool) -> None:
    """Everything about an existing store, before anything is written: its record (the
    spec it belongs to), its columns, every row, and --resume."""
    from .errors import StoreError
    from .store import IDENTITY_NAME, read_identity

    identity = read_identity(store.path.parent)
    if identity is not None and identity["definition"] != definition:
        raise StoreError(f"{store.path.parent / IDENTITY_NAME}: the store was written by another spec "
                         f"(sweep {identity.get('sweep')!r}, definition {identity['definition']}; this "
                         f"spec's is {definition}); use another --out")
    if not store.exists():
        return
    rows = store.rows()  # columns and every field
    if rows and not resume:
        raise StoreError(f"{store.path} already holds results: resume the sweep "
                         f"(--resume) or choose another output directory")
    store.check_against(cases)


def _prepare_project_fmus(spec) -> None:
    """Build the project FMUs that the variants' scenarios name and that are missing or
    stale, once, before any check or run (as ``run`` and ``reproduce`` do, with one note:
    :func:`ehss_fmi.run.prepare_fmus`). A scenario that does not load is left to
    :func:`_check_scenarios`, which reports it located."""
    from ..run import prepare_fmus
    from .cases import sample_cases
    from .runner import load_scenario

    scenarios = []
    for case in sample_cases(spec):
        try:
            scenarios.append(load_scenario(case.scenario))
        except (SweepError, ValueError, OSError):
            continue
    if not scenarios:
        return
    try:
        prepare_fmus(*scenarios)
    except (ValueError, OSError) as exc:
        raise SweepError(f"{spec.file or '<string>'}: {exc}") from exc


def _check_scenarios(spec, say) -> dict:
    """Load each variant's scenario once, with the sweep's changes of its first run, and
    build its system (FMUs, connections, parameters): a bad base is refused before any
    run. Returns :func:`~ehss_fmi.sweep.runner.metrics_missing_roles` of the variants."""
    from ..master import MasterError, SystemConsistencyError
    from .cases import sample_cases
    from .runner import apply_case, load_scenario, metrics_missing_roles

    samples = sample_cases(spec)
    for case in samples:
        try:
            errors, _ = apply_case(load_scenario(case.scenario), case).system().problems()
            if errors:  # warnings (unconnected inputs) are the runs' to give
                raise SystemConsistencyError(errors)
        except (SweepError, MasterError, ValueError, OSError) as exc:
            raise SweepError(f"{spec.file or '<string>'}: variant {case.variant!r} "
                             f"({case.scenario}): {exc}") from exc
    missing_roles = metrics_missing_roles(samples)
    for variant, metrics in missing_roles.items():
        say(f"{spec.name}: variant {variant}: not computed (empty): " + ", ".join(
            f"{m} (no role {', '.join(r)})" for m, r in metrics.items()))
    return missing_roles


def run_sweep_command(args: argparse.Namespace) -> int:
    """Run the sweep described by parsed arguments; returns the exit status.

    Everything is checked before anything in ``--out`` is written: the spec, the
    options, the base scenario (default runner), the folder (only a sweep's own files,
    unless ``--force``) and the store (its spec, columns, every row, ``--resume``).
    """
    from .cases import definition_hash, expand
    from .execute import run_sweep
    from .spec import load_spec
    from .store import IDENTITY_NAME, ResultStore, identity_record

    def say(text: str) -> None:
        if not args.quiet:
            print(text, file=sys.stderr)

    from ..atomic import OutputDirectory, write_text

    lock = None
    try:
        spec = load_spec(args.spec)
        run_timeout = spec.run_timeout if args.run_timeout is None else args.run_timeout
        if run_timeout is not None and not (run_timeout > 0 and run_timeout < float("inf")):
            raise SweepError(f"--run-timeout {args.run_timeout}: must be a number of seconds > 0")
        if args.runner is None:  # the real runner: every varied name must exist in the FMUs
            from .runner import check_parameter_names

            _prepare_project_fmus(spec)
            check_parameter_names(spec, args.spec)
        if args.dry_run:  # counted from the spec: no run is expanded
            print(f"{spec.name}: {spec.run_count} runs ({len(spec.variants)} variant(s) x "
                  f"{spec.grid_points} grid point(s) x "
                  f"{spec.monte_carlo.draws if spec.monte_carlo else 1} draw(s))")
            return EXIT_OK
        for path in reversed(args.worker_path or ()):
            if str(Path(path).resolve()) not in sys.path:
                sys.path.insert(0, str(Path(path).resolve()))
        runner = _load_runner(args.runner)
        out = args.out if args.out is not None else DEFAULT_OUT / spec.name
        if args.workers is not None and args.workers < 1:
            raise SweepError(f"--workers {args.workers}: need at least one worker")
        # the default runner computes metrics from the scenarios' [roles]
        missing_roles = _check_scenarios(spec, say) if runner is None else {}
        # One writer at a time (a second sweep into OUT is refused, naming the first);
        # the store grows run by run (--resume), summary.json is written last.
        lock = OutputDirectory(out, replace=False)
        lock.acquire()
        _check_out(out, getattr(args, "force", False))
        cases = expand(spec)
        definition = definition_hash(spec)
        store = ResultStore(out / "results.csv", spec.varied, spec.metrics)
        _check_store(store, cases, definition, args.resume)
        # checked: now write
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").unlink(missing_ok=True)
        write_text(out / "spec.toml", spec_copy(Path(args.spec)))
        write_text(out / IDENTITY_NAME, identity_record(spec.name, definition, store.columns))
        say(f"{spec.name}: {len(cases)} runs -> {store.path}")
        started = time.perf_counter()
        stored_before = set(store.latest()) if store.exists() else set()
        try:
            outcome = run_sweep(cases, store, runner, workers=args.workers,
                                scheduler=args.scheduler, resume=args.resume,
                                retry_failed=args.retry_failed, max_runs=args.max_runs,
                                max_in_flight=args.max_in_flight, progress=not args.quiet,
                                worker_paths=[str(Path(p).resolve()) for p in args.worker_path or ()],
                                run_timeout=run_timeout, isolate=args.isolate)
            interrupted = False
        except KeyboardInterrupt:  # e.g. while the cluster shuts down after the last run
            outcome = _outcome_if_complete(cases, store, stored_before, started, args)
            if outcome is None:
                raise
            interrupted = True
        with _DeferredInterrupt() as interrupt:  # the runs are done: write the rest first
            code = _finish(args, spec, cases, store, outcome, out, say, missing_roles)
        if interrupted or interrupt.requested:
            print("ehss-fmi sweep: interrupted after the runs finished; figures and "
                  "summary.json were written first", file=sys.stderr)
            return EXIT_INTERRUPTED
        return code
    except KeyboardInterrupt:
        print("ehss-fmi sweep: interrupted; finished runs are stored, continue with "
              "--resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    except SweepError as exc:
        print(f"ehss-fmi sweep: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        if lock is not None:
            lock.release()


def _outcome_if_complete(cases, store, stored_before: set, started: float, args: argparse.Namespace):
    """After an interrupt: the invocation's outcome when every run it was to make is
    stored (so only figures and summary.json are missing), else None."""
    from .execute import SweepOutcome

    if args.max_runs is not None or args.retry_failed:
        return None  # which runs were asked for is not known from the store alone
    latest = store.latest()
    if not all(case.run_id in latest for case in cases):
        return None
    new = [latest[c.run_id] for c in cases if c.run_id not in stored_before]
    ok = sum(1 for row in new if row["status"] == "ok")
    return SweepOutcome(len(cases), len(cases) - len(new), ok, len(new) - ok,
                        time.perf_counter() - started)


class _DeferredInterrupt:
    """``with``: a first Ctrl-C (SIGINT) is recorded (``requested``) and acted on after the
    block; a second one interrupts at once. Outside the main thread: no change."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> "_DeferredInterrupt":
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def _finish(args: argparse.Namespace, spec, cases, store, outcome, out: Path, say,
            missing_roles: dict) -> int:
    """summary.json (written last: its presence marks a complete invocation) and figures."""
    from ..atomic import write_json
    from .store import summarise

    rows = list(store.latest().values())
    counts = summarise(rows)
    summary = {
        "name": spec.name, "runs": len(cases), "stored": len(rows), **counts,
        "metrics_missing_roles": missing_roles,
        "this_invocation": {"skipped": outcome.skipped, "ok": outcome.ok,
                            "failed": outcome.failed,
                            "wall_time_s": round(outcome.wall_time_s, 3)},
    }
    figures: list[Path] = []
    if not args.no_figures:
        from .figures import figure_files, plot_sweep

        figures = plot_sweep(spec, rows, out / "figures", missing_roles)
        drawn = {p.name for p in figures}  # file -> what it shows (names made unique)
        summary["figures"] = {name: what for name, what in figure_files(spec).items() if name in drawn}
    write_json(out / "summary.json", summary)  # last: complete (standard JSON)
    print(f"{spec.name}: {counts['ok']} ok, {counts['failed']} failed of {len(cases)} runs "
          f"({outcome.skipped} skipped, {outcome.runs} run in {outcome.wall_time_s:.1f} s); "
          + ("no figures (--no-figures)" if args.no_figures else f"{len(figures)} figure(s) in {out / 'figures'}"),
          file=sys.stderr)  # also --quiet
    return _failure_line(spec, cases, store.latest(), out)


def _failure_line(spec, cases, latest: dict, out: Path) -> int:
    """Exit status of a finished sweep: 0 when every stored run is ok; else 1 and one line
    on stderr with the count of failed runs and the first one's reason (in run order)."""
    failed = [c for c in cases if c.run_id in latest and latest[c.run_id]["status"] != "ok"]
    if not failed:
        return EXIT_OK
    first = failed[0]
    where = ", ".join(f"{name} = {value:g}" if isinstance(value, float) else f"{name} = {value!r}"
                      for name, value in first.parameters)
    label = f"run {first.run_id} ({first.variant}{', ' + where if where else ''})"
    stored = sum(1 for c in cases if c.run_id in latest)
    if len(failed) < stored:
        count = f"{len(failed)} of {stored} runs failed"
    else:
        count = f"all {stored} runs failed" if stored > 1 else "the only run failed"
    print(f"ehss-fmi sweep: {count} (stored in {out / 'results.csv'}; --resume --retry-failed "
          f"runs them again); the first, {label}: {latest[first.run_id]['error']}", file=sys.stderr)
    return EXIT_ERROR


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m ehss_fmi.sweep``) until the lead wires it."""
    parser = argparse.ArgumentParser(prog="ehss-fmi")
    add_sweep_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.handler(args)
