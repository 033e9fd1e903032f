"""Command line: ``ehss-fmi <subcommand> ...``.

Each subcommand registers itself with an ``_add_<name>_parser(subparsers)`` function
that sets ``handler`` (``(args) -> int``) as a default; :func:`main` dispatches on it.

The error boundary: every error reaches the user as one line
``ehss-fmi <command>: error: <file>: <reason>`` (exit status 1); ``--debug`` also prints
the traceback. SIGINT and SIGTERM stop a simulation at its next communication point
(:mod:`ehss_fmi.interrupts`): ``ehss-fmi <command>: interrupted at t = ... s``, exit
status 130 or 143, nothing written. ``sweep`` keeps its own interrupt handling.

``run``, ``reproduce``, ``validate`` and ``export-ssp`` run in a supervised child process
(:mod:`ehss_fmi.supervision`): an FMU that kills the process (SIGSEGV, ``abort()``,
``exit()``) gives one error line naming the component and FMI call (exit status 1), and
one that does not return within 5 s of an interrupt is stopped (exit status 130 or 143).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import sys
from pathlib import Path
from typing import List, Optional

from . import __version__

DEFAULT_FMU_DIR = Path("fmus")


def _build(args: argparse.Namespace) -> int:
    from .fmu.build import BuildError, Model, build_all
    from .fmu.build3 import build_fmi3

    models = None if not args.model else [Model[name.upper()] for name in args.model]
    try:
        paths = list(build_all(args.out, needs_execution_tool=args.needs_execution_tool,
                               check=args.validate, models=models,
                               native_loader=args.native_loader).values())
        if args.fmi3 and models is None:
            paths += build_fmi3(args.out / "fmi3", check=args.validate,
                                native_loader=args.native_loader)
    except BuildError as error:
        print(f"ehss-fmi build: {error}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


def _add_build_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "build", help="build the FMUs (EhssPlant, SmcController, PidController, Reference)",
        description="Build the FMI 2.0 co-simulation FMUs, each with its own bundled core.")
    parser.add_argument("--out", type=Path, default=DEFAULT_FMU_DIR,
                        help=f"output directory (default: {DEFAULT_FMU_DIR}/)")
    parser.add_argument("--needs-execution-tool", action=argparse.BooleanOptionalAction,
                        default=False,
                        help="value of the CoSimulation needsExecutionTool flag (default: "
                             "false; the FMU needs a Python runtime, not a tool; see docs/fmus.md)")
    parser.add_argument("--validate", action=argparse.BooleanOptionalAction, default=True,
                        help="validate each FMU with FMPy after building (default: on)")
    parser.add_argument("--native-loader", action=argparse.BooleanOptionalAction, default=True,
                        help="put the native loader (argument checks and FMI statuses, native "
                             "C/C++ FMI hosts) into each FMU's binary, FMI 2.0 and 3.0 (needs a "
                             "C compiler; default: on; see docs/native-hosts.md, docs/fmus.md)")
    parser.add_argument("--fmi3", action=argparse.BooleanOptionalAction, default=True,
                        help="also build the FMI 3.0 FMUs (EhssPlant, EhssClosedLoop: model "
                             "exchange) into OUT/fmi3/ (default: on unless --model is given)")
    parser.add_argument("--model", action="append",
                        choices=["plant", "smc", "pid", "reference"],
                        help="build only this model (repeatable; default: all)")
    parser.set_defaults(handler=_build)


def add_force_option(parser: argparse.ArgumentParser) -> None:
    """``--force``: replace an output folder that holds files no ehss-fmi run wrote there."""
    parser.add_argument("--force", action="store_true",
                        help="replace (sweep: write into) the output folder even when it holds "
                             "files that no earlier ehss-fmi run wrote there (they are lost)")


_OPEN_BARS: list = []  # closed before an error or interrupt line is printed


class _ProgressBars:
    """tqdm bars on stderr, one per run, advanced in simulation time (s).

    A bar appears with the run's first progress report, so that the warnings and errors
    of loading and checking (an SSP archive's notes, a refused parameter) are printed on
    lines of their own, not after an empty bar; open bars are closed before an
    error or interrupt line.
    """

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, name: str):
        if not self.enabled:
            return None
        from tqdm import tqdm

        bars: list = []

        def update(t: float, fraction: float) -> None:
            if not bars:
                bars.append(tqdm(total=100, desc=f"{name:<24}", file=sys.stderr, leave=True,
                                 mininterval=0.5,
                                 bar_format="{desc} {percentage:3.0f}%|{bar:20}| [{elapsed}<{remaining}]"))
                _OPEN_BARS.append(bars[0])
                _progress_line(True)
            bar = bars[0]
            bar.update(round(fraction * 100) - bar.n)
            if fraction >= 1.0:
                bar.close()
                _OPEN_BARS.remove(bar)
                _progress_line(False)

        return update


def _close_bars() -> None:
    while _OPEN_BARS:
        _OPEN_BARS.pop().close()
    _progress_line(False)


def _progress_line(open_: bool) -> None:
    """Tell a supervisor that a progress bar's line is unfinished (it ends the line
    before its own message if the process dies)."""
    from .supervision import progress_line

    progress_line(open_)


def _user_errors() -> tuple:
    """The exceptions a bad scenario, FMU or parameter raises: reported in one line each."""
    from .master import MasterError
    from .names import UnsafeNameError
    from .reproduce import ScenarioDirectoryError
    from .run import RunFailed
    from .ssp import SspError

    return (MasterError, RunFailed, ScenarioDirectoryError, SspError, UnsafeNameError,
            OSError, UnicodeError, MemoryError, OverflowError)


_DEBUG = False  # --debug: tracebacks with the error lines


def _library(error: BaseException) -> Optional[str]:
    """The third-party package an exception comes from (raised in or defined by it)."""
    names = [type(error).__module__ or ""]
    tb = error.__traceback__
    while tb is not None:
        names.append(tb.tb_frame.f_globals.get("__name__", ""))
        tb = tb.tb_next
    for package in ("distributed", "dask", "numpy", "matplotlib", "fmpy", "lxml", "tornado"):
        if any(n == package or n.startswith(package + ".") for n in names):
            return package
    return None


def describe_error(error: BaseException, source: Optional[Path] = None) -> str:
    """``<file>: <reason>`` for any exception (the text after ``error:``)."""
    from .atomic import OutputError, public_paths

    where = str(source) if source is not None else None
    if isinstance(error, OutputError):
        return public_paths(str(error))
    if isinstance(error, OSError) and (error.filename is not None or error.strerror):
        reason = error.strerror or str(error)
        if error.filename2 is not None:
            reason = f"{reason} (-> {error.filename2})"
        where = str(error.filename) if error.filename is not None else where
        text = reason
    elif isinstance(error, UnicodeDecodeError):
        text = (f"not {error.encoding.upper()} text (byte {error.object[error.start]:#04x} at "
                f"offset {error.start}: {error.reason})")
    elif isinstance(error, MemoryError):
        text = f"out of memory{': ' + str(error) if str(error) else ''}"
    else:
        text = str(error) or type(error).__name__
        package = _library(error)
        if package in ("distributed", "dask", "tornado"):
            text = f"Dask: {type(error).__name__}: {text}"
            if type(error).__name__ in ("CommClosedError", "KilledWorker", "TimeoutError"):
                text += " (a worker or the scheduler went away; finished runs are stored, "
                text += "continue with --resume)"
        elif package is not None:
            text = f"{package}: {type(error).__name__}: {text}"
        elif not (isinstance(error, _user_errors()) or type(error).__module__.startswith("ehss_fmi")):
            text = f"internal error: {type(error).__name__}: {text} (--debug shows the traceback)"
    text = " ".join(text.split("\n")[:1]) if text.count("\n") > 50 else text
    text = public_paths(text)
    where = public_paths(where) if where is not None else None
    if where is not None and not (where in text or f"{Path(where).name}:" in text):
        text = f"{where}: {text}"
    return text


def _report_error(command: str, error: BaseException, source: Optional[Path] = None,
                  after: str = "") -> int:
    """One message on stderr (prefixed with the file it concerns, ending with ``after``);
    exit code 1.

    FMU call errors already carry the FMU's last log messages in their text.
    """
    _close_bars()
    if _DEBUG:
        import traceback

        traceback.print_exception(type(error), error, error.__traceback__, file=sys.stderr)
    try:
        text = describe_error(error, source)
    except Exception:  # noqa: BLE001 - the boundary must not fail itself
        text = f"{source + ': ' if source else ''}{type(error).__name__}: {error}"
    from .terminal import escape_controls

    print(f"ehss-fmi {command}: error: {escape_controls(text, keep=chr(10))}{after}", file=sys.stderr)
    return 1


def _report_interrupt(command: str, stop: BaseException, out: Optional[Path] = None) -> int:
    """``interrupted at t = ... s`` on stderr; exit status 128 + the signal number."""
    from .interrupts import Interrupted

    _close_bars()
    if _DEBUG:
        import traceback

        traceback.print_exception(type(stop), stop, stop.__traceback__, file=sys.stderr)
    if not isinstance(stop, Interrupted):
        import signal

        stop = Interrupted(signal.SIGINT)
    left = f"; {out} was left as it was" if out is not None else ""
    prefix = f"ehss-fmi {command}" if command else "ehss-fmi"
    print(f"{prefix}: {stop}{left}", file=sys.stderr)
    return stop.exit_code


def _earlier_partial(out: Optional[Path], error: Optional[BaseException] = None) -> str:
    """``; OUT.partial holds the partial results of an earlier failed run (...), left as it
    was`` when that folder is there and ``error`` (this run's failure) did not write it, so
    that nobody takes an earlier run's rows for this run's; else empty."""
    from .atomic import describe_run
    from .run import partial_dir

    if out is None:
        return ""
    partial = partial_dir(out)
    if getattr(error, "partial", None) == str(partial) or not partial.is_dir():
        return ""
    earlier = describe_run(partial) or "an earlier run"
    return f"; {partial} holds the partial results of an earlier failed run ({earlier}), left as it was"


def _earlier_run(out: Optional[Path]) -> str:
    """After a failed run: ``; OUT still holds an earlier run (...), left unchanged``, the end
    of the error line (empty when ``out`` holds no earlier run)."""
    from .atomic import describe_run

    earlier = describe_run(out) if out is not None else None
    return f"; {out} still holds an earlier run ({earlier}), left unchanged" if earlier else ""


class _OneLineRecords:
    """Logging filter: records of Dask, Tornado and asyncio (e.g. CommClosedError after a
    worker restart) are shown as one line, without their traceback (``--debug``: with)."""

    PREFIXES = ("distributed", "dask", "tornado", "asyncio")

    def filter(self, record) -> bool:
        if not _DEBUG and record.name.split(".")[0] in self.PREFIXES and record.exc_info:
            exc = record.exc_info[1]
            record.msg = f"{record.getMessage()} ({type(exc).__name__}: {exc})" if exc else record.getMessage()
            record.args = ()
            record.exc_info = None
            record.exc_text = None
            record.stack_info = None
        return True


class _FmuMessages:
    """Handler filter of the terminal: each distinct FMU message (records with
    ``ehss_fmi.master.fmi.FMU_RECORD``) is shown once, cut to :attr:`SHOWN_CHARS`, at most
    :attr:`SHOWN_DISTINCT` per component; the repeats are counted (:meth:`summary`)."""

    SHOWN_CHARS = 500
    SHOWN_DISTINCT = 10

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.counts: dict[tuple, int] = {}
        self.distinct: dict[str, int] = {}
        self.total = 0

    def filter(self, record) -> bool:
        from .master.fmi import FMU_RECORD
        from .terminal import shorten

        fields = getattr(record, FMU_RECORD, None)
        if fields is None:
            return True
        self.total += 1
        count = self.counts.get(fields, 0)
        self.counts[fields] = count + 1
        if count:
            return False
        component = fields[0]
        shown = self.distinct[component] = self.distinct.get(component, 0) + 1
        if shown > self.SHOWN_DISTINCT + 1:
            return False
        if shown == self.SHOWN_DISTINCT + 1:
            record.msg, record.args = (f"{component}: further distinct messages of this FMU are "
                                       "not shown here"), ()
            return True
        text = record.getMessage()
        if len(text) > self.SHOWN_CHARS:
            record.msg, record.args = shorten(text, self.SHOWN_CHARS), ()
        return True

    def summary(self) -> Optional[str]:
        """One line on what was not shown, or None when every message was."""
        if self.total == len(self.counts) and all(n <= self.SHOWN_DISTINCT for n in self.distinct.values()):
            return None
        hidden = sum(max(0, n - self.SHOWN_DISTINCT) for n in self.distinct.values())
        where = f"; all of them are in {_FMU_LOG[0]}" if _FMU_LOG and _FMU_LOG[0].is_file() else ""
        return (f"the FMUs sent {self.total} message(s), {len(self.counts)} distinct: each shown "
                f"once" + (f" ({hidden} not shown)" if hidden else "") + where)


_FMU_MESSAGES = _FmuMessages()
_FMU_LOG: list = []  # the fmu.log of the run (for the closing summary)


class _EscapingFormatter:
    """Wraps a formatter: control characters of the text escaped (newlines kept)."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def format(self, record) -> str:
        from .terminal import escape_controls

        return escape_controls(self.inner.format(record), keep="\n")


class _DropFmuErrors:
    """Logging filter: FMU error/fatal messages reach the user inside the raised error."""

    def filter(self, record) -> bool:
        import logging

        return record.levelno < logging.ERROR


def _run(args: argparse.Namespace) -> int:
    from . import figure_workers
    from .atomic import json_text

    from .run import FMU_LOG_NAME, run_scenario
    from .scenario import load_scenario

    _resume_collector()  # the run's modules are imported (the FMUs' set-up runs with it)
    if args.scenario.suffix.lower() == ".ssp" and args.realtime is not None:
        print(f"ehss-fmi run: error: {args.scenario}: --realtime applies to scenario files (.toml), "
              "not to SSP archives", file=sys.stderr)
        return 2
    if args.scenario.suffix.lower() != ".ssp" and args.parameter_set is not None:
        print(f"ehss-fmi run: error: {args.scenario}: --parameter-set applies to SSP archives (.ssp)", file=sys.stderr)
        return 2
    bars = _ProgressBars(not (args.quiet or args.json))
    out = args.out
    experiment = {k: v for k, v in (("start", args.start), ("stop", args.stop), ("step", args.step),
                                    ("algorithm", args.algorithm)) if v is not None}
    try:
        if args.scenario.suffix.lower() == ".ssp":
            from .ssp import run_ssp

            def announce(choice) -> None:
                if not (args.quiet or args.json):
                    print(f"{args.scenario.name}: {choice}")

            out = args.out if args.out is not None else Path("out") / args.scenario.stem
            outputs = run_ssp(args.scenario, out, bars(args.scenario.stem), parameter_set=args.parameter_set,
                              on_choice=announce, force=args.force, isolate=args.isolate, figures=args.figures,
                              figure_workers=figure_workers.default_count(), **experiment)
            scenario = outputs.scenario
        else:
            scenario = load_scenario(args.scenario)
            if experiment:
                scenario = scenario.with_experiment(**experiment)
            out = args.out if args.out is not None else Path("out") / scenario.name
            outputs = run_scenario(scenario, out, bars(scenario.name), figures=args.figures,
                                   realtime=args.realtime, force=args.force, isolate=args.isolate,
                                   figure_workers=figure_workers.default_count())
    except KeyboardInterrupt as stop:
        return _report_interrupt("run", stop, out if out is not None and out.exists() else None)
    except _user_errors() as error:
        return _report_error("run", error, args.scenario, _earlier_run(out) + _earlier_partial(out, error))
    _FMU_LOG[:] = [out / FMU_LOG_NAME]
    stale = _earlier_partial(out)
    if stale:  # this run is complete; the rows beside it are an earlier one's
        import logging

        from .notes import NOTE

        logging.getLogger("ehss_fmi.run").info("%s", stale[2:], extra=NOTE)
    if args.json:
        print(json_text({**outputs.summary, "files": [str(f) for f in outputs.files]}), end="")
    elif not args.quiet:
        steps = outputs.outcome.steps
        print(f"{scenario.name}: {steps} step{'' if steps == 1 else 's'} to t = {outputs.outcome.time:g} s "
              f"in {outputs.outcome.wall_time:.2f} s")
        pacing = outputs.outcome.pacing
        if pacing is not None:
            print(f"  real time x{pacing.factor:g}: achieved x{pacing.achieved_factor:.4g}, worst lag "
                  f"{pacing.worst_lag * 1e3:.3g} ms, {pacing.overruns} overrun(s) of {pacing.points} points"
                  + ("" if pacing.kept_up else " (could not keep up)"))
        print(_metrics_text(outputs.summary))
        print(f"files in {out}/: " + ", ".join(str(f.relative_to(out)) for f in outputs.files))
    return 0


def _metrics_text(summary: dict) -> str:
    """The metrics of a summary.json, one a line with units; those not computed name the
    roles they lack."""
    from .metrics import format_metric

    if summary.get("metrics_not_computed"):
        return f"  metrics not computed: {summary['metrics_not_computed']}"
    lines = []
    missing = summary.get("metrics_missing_roles", {})
    if summary["metrics"] and set(missing) == set(summary["metrics"]) and not summary.get("roles"):
        # a system of other FMUs, no [roles]: one line, not one per metric
        return ("  metrics not computed: the scenario maps no signal roles ([roles]: position, "
                "reference, current, ...; docs/master.md, \"Signal roles\")")
    invalid = summary.get("metrics_invalid", {})
    for key, value in summary["metrics"].items():
        if key in missing:
            text = f"not computed: no role {', '.join(missing[key])} in [roles]"
        elif key in invalid:
            text = f"not computed: {invalid[key]}"
        else:
            text = format_metric(key, value)
        lines.append(f"  {key:<20} {text}")
    return "\n".join(lines)


def _add_run_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="run one scenario (TOML) or SSP archive (.ssp)",
        description="Run one scenario: build missing or stale FMUs, co-simulate, write "
                    "results.csv, summary.json and figures.")
    parser.add_argument("scenario", type=Path,
                        help="scenario file (.toml) or SSP archive (.ssp, e.g. from export-ssp)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default: out/<scenario name>/, the TOML's "
                             "scenario.name; for an .ssp: out/<archive file name>/)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bar, notes or summary (errors and warnings stay)")
    parser.add_argument("--json", action="store_true", help="print summary.json to stdout")
    parser.add_argument("--no-figures", dest="figures", action="store_false",
                        help="draw no figures (results, summary.json and fmu.log only; also "
                             "[output] figures = false in the scenario)")
    parser.add_argument("--realtime", type=_realtime_factor, nargs="?", const=1.0, default=None, metavar="FACTOR",
                        help="pace communication points to the wall clock (FACTOR 1.0 = real time, "
                             "2 = twice as fast; default 1.0)")
    parser.add_argument("--isolate", action="store_true",
                        help="run every FMU in a process of its own: a crash of an FMU ends the run "
                             "with one error line and keeps the partial results in OUT.partial/ "
                             "(docs/master.md, \"Isolation\")")
    add_force_option(parser)
    from .master import Algorithm

    parser.add_argument("--start", type=_time_option("--start", positive=False), default=None, metavar="S",
                        help="start time (s; default: the scenario's, or the archive's DefaultExperiment)")
    parser.add_argument("--stop", type=_time_option("--stop", positive=False), default=None, metavar="S",
                        help="stop time (s; default: the scenario's, or the archive's DefaultExperiment)")
    parser.add_argument("--step", type=_time_option("--step", positive=True), default=None, metavar="S",
                        help="communication step (s; default for an archive: its annotations, else the FMUs' "
                             "DefaultExperiment step; the run prints which)")
    parser.add_argument("--algorithm", type=Algorithm, choices=list(Algorithm), default=None, metavar="NAME",
                        help="co-simulation algorithm: " + ", ".join(a.value for a in Algorithm)
                             + " (default for an archive: its annotations, else gauss-seidel)")
    parser.add_argument("--parameter-set", default=None, metavar="NAME",
                        help="SSP archives: apply only the parameter sets named NAME (default: every "
                             "parameter binding, later ones and higher levels taking priority, as SSP says)")
    parser.set_defaults(handler=_run)


def _time_option(flag: str, positive: bool):
    """``--start``/``--stop``/``--step S``: a finite number (> 0 for the step)."""
    import math

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: must be a number of seconds") from None
        if not math.isfinite(value) or (positive and value <= 0) or (not positive and value < 0):
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: must be a finite number "
                                             + ("> 0" if positive else ">= 0"))
        return value
    return parse


def _realtime_factor(text: str) -> float:
    """``--realtime FACTOR``: a finite number > 0."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--realtime {text!r}: must be a number > 0 (1.0 = wall clock)") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"--realtime {text!r}: must be a finite number > 0 (1.0 = wall clock)")
    return value


def _reproduce(args: argparse.Namespace) -> int:
    from .atomic import json_text

    from .reproduce import reproduce

    bars = _ProgressBars(not (args.quiet or args.json))
    try:
        result = reproduce(args.out, args.scenarios, bars, force=args.force)
    except KeyboardInterrupt as stop:
        return _report_interrupt("reproduce", stop, args.out if args.out.exists() else None)
    except _user_errors() as error:
        return _report_error("reproduce", error, after=_earlier_run(args.out))
    if args.json:
        print(json_text({"passed": result.passed, "report": str(result.report),
                         "claims": [c.__dict__ for c in result.claims],
                         "comparison": list(result.comparison),
                         "disturbance": ({"load": list(result.disturbance.load), "noise": list(result.disturbance.noise)}
                                         if result.disturbance is not None else None)}), end="")
    else:  # --quiet: no progress and no claim list, but the verdict
        width = max(len(c.key) for c in result.claims)
        for c in result.claims:
            if not args.quiet or not c.passed:
                print(f"{'PASS' if c.passed else 'FAIL'}  {c.key:<{width}}  {c.figure:<11} {c.measured}")
        passed = sum(c.passed for c in result.claims)
        print(f"{passed}/{len(result.claims)} claims pass; report: {result.report}")
    return 0 if result.passed else 1


def _add_reproduce_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproduce", help="reproduce the paper: every scenario, figures, report.md",
        description="Run every paper scenario (SMC at 200 and 75 kg, piecewise profile, "
                    "PID baselines), draw the paper's figures and judge every claim in "
                    "DIR/report.md. Exit status 1 if a claim fails.")
    parser.add_argument("--out", type=Path, default=Path("out") / "reproduce",
                        help="output directory (default: out/reproduce/)")
    parser.add_argument("--scenarios", type=Path, default=None,
                        help="directory of the paper scenarios (default: the shipped ones)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bars and notes; only failed claims and the verdict")
    parser.add_argument("--json", action="store_true", help="print the claims as JSON")
    add_force_option(parser)
    parser.set_defaults(handler=_reproduce)


def _export_ssp(args: argparse.Namespace) -> int:
    from .scenario import load_scenario
    from .ssp import export_ssp

    try:
        scenario = load_scenario(args.scenario)
        if args.stop is not None:
            scenario = scenario.with_experiment(stop=args.stop)
        path = export_ssp(scenario, args.output, build=args.build, native_loader=args.native_loader)
    except _user_errors() as error:
        return _report_error("export-ssp", error, args.scenario)
    print(path)
    return 0


def _add_export_ssp_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export-ssp", help="write a scenario as an SSP 1.0 archive (.ssp)",
        description="Export a scenario (TOML) as an SSP 1.0 archive: SystemStructure.ssd, the "
                    "FMUs under resources/, one parameter set (.ssv) per component.")
    parser.add_argument("scenario", type=Path, help="scenario file (.toml)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="archive to write (.ssp)")
    parser.add_argument("--stop", type=float, default=None, help="override the stop time (s)")
    parser.add_argument("--build", action=argparse.BooleanOptionalAction, default=True,
                        help="rebuild missing or stale project FMUs first (default: on)")
    parser.add_argument("--native-loader", action=argparse.BooleanOptionalAction, default=True,
                        help="put the native loader into the archive's copies of the project's "
                             "FMUs, for native hosts such as ecos (default: on)")
    parser.set_defaults(handler=_export_ssp)


def _validate(args: argparse.Namespace) -> int:
    from . import validation

    make = validation.quick_settings if args.quick else validation.full_settings
    changes = {"fmu_dir": args.fmus, "build": args.build}
    if args.plant is not None:
        changes["plant_fmu"] = args.plant
    settings = make(**changes)
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=validation.task_count(settings), file=sys.stderr, unit="run",
                   desc="validate", dynamic_ncols=True)
        _progress_line(True)

    def progress(text: str) -> None:
        if bar is not None:
            bar.set_postfix_str(text, refresh=False)
            bar.update(1)

    try:
        report = validation.run_validation(settings, args.out, progress, force=args.force)
    finally:
        if bar is not None:
            bar.close()
            _progress_line(False)
    if not args.quiet:
        for check in report.checks:
            print(f"{'pass' if check.passed else 'FAIL'}  {check.title}", file=sys.stderr)
            for failure in check.failures:
                print(f"      {failure}", file=sys.stderr)
    print(report.path)
    return 0 if report.passed else 1


def _add_validate_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "validate", help="validate the FMUs (FMPy), the plant and the closed loop against "
                         "CVode, convergence study",
        description="Run the validation checks and write DIR/validation.md with tables and "
                    "figures; exit status 1 if a check fails (docs/validation.md).")
    parser.add_argument("--out", type=Path, default=Path("out/validation"),
                        help="output directory (default: out/validation/)")
    parser.add_argument("--quick", action="store_true",
                        help="reduced form for CI: 20 and 250 kg, steps 5e-4, 2.5e-4, 1.25e-4 s, "
                             "0.3 s simulated")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.add_argument("--fmus", type=Path, default=Path("fmus"),
                        help="FMU directory (FMI 2.0 FMUs, FMI 3.0 ones under fmi3/; "
                             "default: fmus/)")
    parser.add_argument("--plant", type=Path, default=None,
                        help="an FMI 2.0 co-simulation plant FMU (e.g. a vendor's) to check "
                             "instead of FMUS/EhssPlant.fmu")
    parser.add_argument("--build", action=argparse.BooleanOptionalAction, default=True,
                        help="(re)build missing or stale project FMUs first (default: on)")
    add_force_option(parser)
    parser.set_defaults(handler=_validate)


def _info(args: argparse.Namespace) -> int:
    from .atomic import json_text

    from .info import FmuInfoError, fmu_info, format_info, format_ssp_info, ssp_info
    from .ssp import SspError

    archive = args.fmu.suffix.lower() == ".ssp"
    try:
        info = ssp_info(args.fmu) if archive else fmu_info(args.fmu)
    except (FmuInfoError, SspError) as error:
        return _report_error("info", error)
    if args.json:
        print(json_text(info, default=str), end="")
    else:
        from .terminal import escape_controls

        print(escape_controls(format_ssp_info(info) if archive else format_info(info), keep="\n"))
    return 0


def _add_info_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "info", help="show an FMU's interface, units, capabilities and requirements",
        description="Print the interface of any FMU (FMI 1/2/3): inputs, outputs, parameters "
                    "with units and start values, capabilities; for ehss-fmi FMUs also the "
                    "build record and what the target machine needs.")
    parser.add_argument("fmu", type=Path, help="the .fmu file, or an SSP archive (.ssp: its flat system, "
                                                 "components named by path)")
    parser.add_argument("--json", action="store_true", help="print JSON (for scripts)")
    parser.set_defaults(handler=_info)


_MAX_UNPACKED_HELP = ("largest uncompressed size of an FMU or SSP archive, and of each entry, "
                      "e.g. 2GiB (default: 512 MiB in total, 256 MiB per entry; see "
                      "$EHSS_FMI_MAX_UNPACKED)")


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ehss-fmi",
        description="Electro-hydraulic servo system with sliding-mode control as FMI units.")
    parser.add_argument("--version", action="version", version=f"ehss-fmi {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="print the traceback with an error message")
    parser.add_argument("--max-unpacked", metavar="SIZE", default=None, help=_MAX_UNPACKED_HELP)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_build_parser(subparsers)
    _add_run_parser(subparsers)
    _add_reproduce_parser(subparsers)
    from .sweep.cli import add_sweep_parser

    add_sweep_parser(subparsers)
    _add_export_ssp_parser(subparsers)
    _add_info_parser(subparsers)
    _add_validate_parser(subparsers)
    for sub in subparsers.choices.values():  # also accepted after the subcommand
        sub.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                         help="print the traceback with an error message")
        sub.add_argument("--max-unpacked", metavar="SIZE", default=argparse.SUPPRESS,
                         help=_MAX_UNPACKED_HELP)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of the ``ehss-fmi`` script; returns the exit code."""
    from .interrupts import Interrupted, handle_signals

    try:
        with handle_signals():  # also while the command line is parsed and modules import
            parser = make_parser()
            args = parser.parse_args(argv)
    except Interrupted as stop:
        words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
        return _report_interrupt(words[0] if words else "", stop)
    return _main(parser, args)


def _main(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    with _command_logging(getattr(args, "quiet", False) or getattr(args, "json", False)):
        return _configured_main(parser, args)


@contextlib.contextmanager
def _command_logging(quiet: bool):
    """The command's logging: levels, the note, one-line, FMU-message filters and the
    escaping formatter on the root handlers, all taken off again when the command returns
    (``main()`` called in process, e.g. from a script or a test, leaves no filter behind
    on handlers that outlive it)."""
    import logging

    # --quiet and --json drop progress and notes, never warnings: they say what may be wrong
    logging.basicConfig(level=logging.WARNING,
                        format="ehss-fmi: %(levelname)s: %(message)s", stream=sys.stderr)
    fmi_log, package_log = logging.getLogger("ehss_fmi.master.fmi"), logging.getLogger("ehss_fmi")
    levels = [(fmi_log, fmi_log.level), (package_log, package_log.level)]
    drop = _DropFmuErrors()
    fmi_log.addFilter(drop)
    handlers = list(logging.getLogger().handlers)
    added: list = [(fmi_log, drop)]
    formatters = [(handler, handler.formatter) for handler in handlers]
    if not quiet:  # notes (ehss_fmi.notes): INFO records marked as notes, each once
        from .notes import NoteFilter

        package_log.setLevel(logging.INFO)
        fmi_log.setLevel(logging.WARNING)  # FMU log texts
        added += [(handler, NoteFilter()) for handler in handlers]
    _FMU_MESSAGES.reset()
    _FMU_LOG.clear()
    for handler in handlers:
        added += [(handler, _OneLineRecords()), (handler, _FMU_MESSAGES)]
        if not isinstance(handler.formatter, _EscapingFormatter):
            handler.setFormatter(_EscapingFormatter(handler.formatter or logging.Formatter()))
    for owner, record_filter in added[1:]:
        owner.addFilter(record_filter)
    try:
        yield
    finally:
        for owner, record_filter in added:
            owner.removeFilter(record_filter)
        for handler, formatter in formatters:
            handler.setFormatter(formatter)
        for logger, level in levels:
            logger.setLevel(level)


def _configured_main(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    # Dask's cluster chatter: distributed sets its loggers' levels from its config when it
    # is imported (here and in worker processes, which inherit the environment).
    import os

    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    global _DEBUG
    _DEBUG = bool(getattr(args, "debug", False) or os.environ.get("EHSS_FMI_DEBUG"))
    if getattr(args, "max_unpacked", None) is not None:
        from .archive_limits import ENTRY_ENV, TOTAL_ENV, parse_size

        try:
            size = parse_size(args.max_unpacked)
        except ValueError as exc:
            parser.error(f"--max-unpacked: {exc}")
        os.environ[TOTAL_ENV] = os.environ[ENTRY_ENV] = str(size)  # Dask workers inherit it
    from .archive_limits import ArchiveLimitError, Limits

    try:
        Limits.from_env()
    except ArchiveLimitError as error:  # a bad $EHSS_FMI_MAX_UNPACKED*: once, up front
        print(f"ehss-fmi {args.command}: error: {error.reason}", file=sys.stderr)
        return 1
    if args.command in _SUPERVISED:
        from .supervision import GraceSettingError, grace_period

        try:
            grace_period()
        except GraceSettingError as error:  # a bad $EHSS_FMI_ABORT_GRACE: once, up front
            print(f"ehss-fmi {args.command}: error: {error}", file=sys.stderr)
            return 1
    return _call(handler, args)


def _source(args: argparse.Namespace) -> Optional[Path]:
    """The input file a command is about (named in its error lines)."""
    for name in ("scenario", "spec", "fmu", "path"):
        value = getattr(args, name, None)
        if isinstance(value, (str, Path)):
            return Path(value)
    return None


_SUPERVISED = ("run", "reproduce", "validate", "export-ssp")
"""Commands run in a supervised child process (:mod:`ehss_fmi.supervision`)."""


def _call(handler, args: argparse.Namespace) -> int:
    """Run a subcommand: supervised (:data:`_SUPERVISED`) or in this process."""
    if args.command not in _SUPERVISED:
        return _call_here(handler, args)
    from .supervision import Abort, enabled, supervise

    _ONLY_WAITED[0] = enabled()  # the command runs in a forked child; here we only wait
    outcome = supervise(lambda: _call_here(handler, args))
    if isinstance(outcome, Abort):
        source = _source(args)
        if outcome.component == "plant" and getattr(args, "plant", None) is not None:
            source = args.plant  # validate --plant: the FMU under test crashed the process
        return _report_abort(args.command, outcome, source)
    return outcome


def _untouched(out: Path) -> str:
    """``; OUT was left as it was`` (it is there), or ``; OUT was not created`` (it was
    not there before the command, and nothing was published)."""
    return f"; {out} was left as it was" if os.path.lexists(out) else f"; {out} was not created"


def _report_abort(command: str, abort, source: Optional[Path]) -> int:
    """The one line for a supervised child that did not finish (:class:`~ehss_fmi.
    supervision.Abort`); exit status 1, or 128 + the signal after an interrupt."""
    from .interrupts import Interrupted

    if abort.progress_open:
        print(file=sys.stderr)  # end the dead child's unfinished progress bar line
    left = "".join(_earlier_run(o) or _untouched(o) for o in abort.outputs)
    if abort.signum:
        name = Interrupted(abort.signum).signal_name
        if abort.forced:
            again = Interrupted(abort.second or abort.signum).signal_name
            name, how = f"{name}, then {again}" if again != name else f"{name} twice", "killed at once"
        else:
            how = f"killed {abort.grace:g} s after the {name}"
        print(f"ehss-fmi {command}: interrupted ({name}): {abort.stuck()}: {how}{left}", file=sys.stderr)
        return abort.exit_code
    prefix = f"{source}: " if source is not None else ""
    print(f"ehss-fmi {command}: error: {prefix}{abort.cause()}{left}", file=sys.stderr)
    return abort.exit_code


def _call_here(handler, args: argparse.Namespace) -> int:
    """Run a subcommand inside the error boundary (and, but for sweeps, the signal handlers)."""
    from contextlib import nullcontext

    from .interrupts import handle_signals

    command = args.command
    if handler is not _run:  # the run resumes it once its modules are imported
        _resume_collector()
    signals = nullcontext() if command == "sweep" else handle_signals()
    try:
        with signals:
            try:
                return handler(args)
            finally:  # what of the FMUs' messages was not shown (in the process that ran them)
                summary = _FMU_MESSAGES.summary()
                if summary is not None and not (getattr(args, "quiet", False) or getattr(args, "json", False)):
                    print(f"ehss-fmi {command}: note: {summary}", file=sys.stderr)
    except KeyboardInterrupt as stop:
        return _report_interrupt(command, stop)
    except BrokenPipeError as error:  # e.g. `ehss-fmi info X | head`: the reader left
        if error.filename is not None:
            return _report_error(command, error, _source(args))
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell tool killed by it
    except Exception as error:  # the boundary: one line, never a traceback (but --debug)
        return _report_error(command, error, _source(args))


_ONLY_WAITED = [False]
"""Whether this process only supervised the command (:func:`ehss_fmi.supervision.supervise`
forked; the child loaded the FMUs and has exited)."""


_COLLECTOR_PAUSED: list[bool] = []


def _pause_collector() -> None:
    """Pause the cyclic garbage collector while the command starts (:func:`entry` only).

    Importing the modules a command needs creates some 50 000 objects the collector
    tracks, which live as long as the process, and almost no garbage cycles; it ran 94
    times over them before the first step of ``ehss-fmi run`` (16 to 33 ms).
    :func:`_resume_collector` ends the pause when the command's handler starts (``run``:
    once its modules are imported), and, in a process that forks the supervised child
    and then only waits for it, at the fork. A collector that was off already (a
    ``gc.disable()`` in a startup script) stays off."""
    if not gc.isenabled():
        return
    gc.disable()
    _COLLECTOR_PAUSED.append(True)
    if hasattr(os, "register_at_fork"):  # POSIX
        os.register_at_fork(after_in_parent=_resume_collector)


def _resume_collector() -> None:
    """End :func:`_pause_collector`'s pause (else nothing): what start-up created is
    frozen (``gc.freeze``: moved to the permanent generation, which the collector never
    walks; a garbage cycle among it would stay, once, as the imports made it), and the
    collector runs again, for the run and everything after it."""
    if _COLLECTOR_PAUSED:
        _COLLECTOR_PAUSED.clear()
        gc.freeze()
        gc.enable()


def entry() -> None:
    """The ``ehss-fmi`` console script: :func:`main`, and its status as the exit status:
    a normal interpreter exit where this process ran the command (docs/fmus.md, "Exit");
    where it only supervised it (no FMU was ever loaded here), its output and logs
    flushed, then ``os._exit``: the interpreter's shutdown of the modules it imported is
    skipped (30 to 100 ms of each ``ehss-fmi run``). The garbage collector is paused while
    the command starts (:func:`_pause_collector`)."""
    _pause_collector()
    try:
        code = main()
    except KeyboardInterrupt:  # before the handlers were installed (interpreter start-up)
        print("ehss-fmi: interrupted", file=sys.stderr)
        code = 130
    if _ONLY_WAITED[0]:
        import logging

        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
