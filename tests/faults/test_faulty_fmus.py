"""FMUs that crash or hang (the kit's faulty plant, tests/cfmus) through ``ehss-fmi run``
and ``ehss-fmi sweep``: one line naming the component, the FMI call and the signal or
exit status, the exit status, ``--out`` unchanged and nothing left behind (no stage, no
lock, no extraction folder); a hung FMU is killed 5 s after an interrupt, or at once at
a second one (docs/faults.md, "Crashes" and "Interrupts")."""

from __future__ import annotations

import faulthandler
import hashlib
import json
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

import ehss_fmi.run  # noqa: F401  (imported here once, not again in each forked child of main())
from ehss_fmi.atomic import describe_run
from cfmus.kit import Fault, Phase
from faults_helpers import TRACEBACK, cli, error_lines, mini, published, start_cli, wait_for



def digest(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def left_behind(folder: Path) -> list[str]:
    """Stages, locks and temporary files beside ``out`` and anything in the private TMPDIR."""
    litter = [p.name for p in folder.glob(".out.*")]
    tmp = folder / ".tmp"
    return litter + ([p.name for p in tmp.iterdir()] if tmp.exists() else [])


@pytest.fixture(scope="module")
def earlier_run(cfmu_kit, tmp_path_factory) -> Path:
    """A published run of the faulty plant without fault (what --out holds before)."""
    folder = tmp_path_factory.mktemp("earlier")
    scenario = mini(folder, cfmu_kit.faulty(2))
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=folder)
    assert done.returncode == 0, done.stderr
    assert published(folder / "out")
    rows = (folder / "out" / "results.csv").read_text().splitlines()
    # x_{n+1} = x_n + h v_n, v_{n+1} = v_n + h (1 - v_n) / tau with h = tau / 10: v_1 = 0.1
    assert rows[0] == '"time","plant.x","plant.v","plant.u"'  # the roles' variables too
    assert rows[2] == "0.001,0.0,0.1,1.0" and len(rows) == 12
    return folder / "out"


# Every fault in every phase (and the busy hang in doStep), through `run`, `run --isolate`
# and `sweep`. doStep faults at t = 0.005 s; terminate and free come after the last step
# (t = 0.009 s); an instantiation fault is a build's start value (a build per fault).
MATRIX = [(f, p) for f in (Fault.SEGV, Fault.ABORT, Fault.EXIT, Fault.HANG) for p in Phase]
MATRIX += [(Fault.SPIN, Phase.DO_STEP)]
MATRIX_IDS = [f"{f.name}-{p.name}" for f, p in MATRIX]
HANGS = (Fault.HANG, Fault.SPIN)
CALLS = {Phase.INSTANTIATE: ("fmi2Instantiate", None), Phase.INITIALIZE: ("fmi2ExitInitializationMode", 0.0),
         Phase.DO_STEP: ("fmi2DoStep", 0.005), Phase.TERMINATE: ("fmi2Terminate", 0.009),
         Phase.FREE_INSTANCE: ("fmi2FreeInstance", 0.009)}
SIGNAL_NAMES = {Fault.SEGV: "SIGSEGV (segmentation fault)", Fault.ABORT: "SIGABRT (aborted)"}
GRACE = "0.3"  # $EHSS_FMI_ABORT_GRACE of these tests (s); the 5 s default: test_the_default_grace_is_5_s


def faulty_plant(cfmu_kit, fault: Fault, phase: Phase) -> tuple[Path, dict]:
    """The faulty plant's FMU and the parameters that make it fault so."""
    if phase is Phase.INSTANTIATE:  # nothing can be set before it: the build's start values
        return cfmu_kit.faulty(2, fault, phase), {}
    return cfmu_kit.faulty(2), {"fault": int(fault), "fault_phase": int(phase), "fault_time": 0.005}


def crash_reason(fault: Fault, phase: Phase, process: str = "the process") -> str:
    """What the supervisor says of this crash (in `run`'s line and a sweep's store); with
    ``process="its isolated process"``, what an isolated run says of its FMU's process."""
    function, t = CALLS[phase]
    at = "" if t is None else f" at t = {t:g} s"
    if fault is Fault.EXIT:
        return (f"component plant ended {process} in {function}{at}: exit status 0 "
                "(exit() called before the work was done)")
    return f"component plant crashed {process} in {function}{at}: {SIGNAL_NAMES[fault]}"


def isolated_reason(fault: Fault, phase: Phase) -> str:
    """What an isolated run says of the crash of its FMU's process."""
    return crash_reason(fault, phase, "its isolated process")


def stuck_reason(phase: Phase) -> str:
    function, t = CALLS[phase]
    return f"component plant did not return from {function}" + ("" if t is None else f" at t = {t:g} s")


def _interrupt_when_hung(marker: Path, signum: int) -> threading.Thread:
    """Send ``signum`` to pytest's main thread (the supervisor, which waits with it blocked:
    a terminal's Ctrl-C or a `kill`) once the FMU has begun to hang."""
    def send() -> None:
        if wait_for(marker.exists, timeout=120):
            signal.pthread_kill(threading.main_thread().ident, signum)

    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    return thread


@pytest.fixture
def no_faulthandler():
    """pytest's faulthandler off while the supervised child (a fork of pytest) crashes on
    purpose: no traceback dump of the expected crashes on the terminal."""
    was = faulthandler.is_enabled()
    faulthandler.disable()
    yield
    if was:
        faulthandler.enable(file=sys.__stderr__)


@pytest.mark.usefixtures("no_faulthandler")
@pytest.mark.parametrize("isolate", [False, True], ids=["run", "isolated"])
@pytest.mark.parametrize(("fault", "phase"), MATRIX, ids=MATRIX_IDS)
def test_each_fault_in_each_phase_gives_one_line_and_leaves_nothing(cfmu_kit, earlier_run, tmp_path, monkeypatch,
                                                                    capfd, fault, phase, isolate):
    """``ehss-fmi run`` (in process: the supervisor forks pytest) and ``run --isolate`` with
    --out holding an earlier run: the exit status, the one line (component, FMI function,
    time, signal or exit status), --out unchanged, no stage, lock or extraction folder, and
    for an isolated crash after a step the partial results (marked) beside --out. A hang
    is ended by SIGINT or SIGTERM and killed 0.3 s later ($EHSS_FMI_ABORT_GRACE)."""
    from ehss_fmi.cli import main

    fmu, parameters = faulty_plant(cfmu_kit, fault, phase)
    scenario = mini(tmp_path, fmu, **parameters)
    shutil.copytree(earlier_run, tmp_path / "out")
    before, earlier = digest(tmp_path / "out"), describe_run(tmp_path / "out")
    tmp = tmp_path / ".tmp"
    tmp.mkdir()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TMPDIR", str(tmp))  # the isolated FMU's process
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # this process and its forked child
    monkeypatch.setenv("EHSS_FMI_ABORT_GRACE", GRACE)
    kept = f"; out still holds an earlier run ({earlier}), left unchanged"
    argv = ["run", str(scenario), "--out", "out", "--quiet", *(["--isolate"] if isolate else [])]
    if fault in HANGS:
        signum = signal.SIGTERM if int(phase) % 2 else signal.SIGINT
        monkeypatch.setenv("KIT_FAULT_MARKER", str(tmp_path / "hanging"))
        sender = _interrupt_when_hung(tmp_path / "hanging", signum)
        assert main(argv) == 128 + signum
        sender.join(timeout=10)
        name = signal.Signals(signum).name
        expected = [f"ehss-fmi run: interrupted ({name}): {stuck_reason(phase)}: killed {GRACE} s after the {name}{kept}"]
    else:
        assert main(argv) == 1
        if not isolate:
            expected = [f"ehss-fmi run: error: {scenario}: {crash_reason(fault, phase)}{kept}"]
        else:
            partial = "" if phase in (Phase.INSTANTIATE, Phase.INITIALIZE) else (
                f"; partial results up to t = {0.005 if phase is Phase.DO_STEP else 0.01:g} s in out.partial")
            expected = [f"ehss-fmi run: error: {scenario}: {isolated_reason(fault, phase)}{partial}{kept}"]
    assert capfd.readouterr().err.splitlines() == expected  # that line alone (--quiet)
    assert digest(tmp_path / "out") == before
    assert left_behind(tmp_path) == []
    assert not (tmp_path / "out.partial").exists() or (isolate and "partial results" in expected[0])
    if (tmp_path / "out.partial").exists():
        _check_partial(tmp_path / "out.partial", expected[0], steps=5 if phase is Phase.DO_STEP else 10)


def test_the_default_grace_is_5_s_and_a_bad_one_is_refused(monkeypatch, tmp_path, capfd):
    """The one test of the real default: without $EHSS_FMI_ABORT_GRACE the supervisor
    waits 5 s (read from the Abort it returns; a second interrupt ends the wait at once);
    a value that is not a number of seconds > 0 is one line and exit status 1."""
    from ehss_fmi import supervision
    from ehss_fmi.cli import main

    monkeypatch.delenv("EHSS_FMI_ABORT_GRACE", raising=False)
    assert supervision.grace_period() == supervision.GRACE == 5.0
    marker = tmp_path / "stuck"

    def stuck() -> int:  # in the child: deaf to interrupts, as a hung FMU call
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        marker.touch()
        time.sleep(120)
        return 0

    def interrupt_twice() -> None:
        if wait_for(marker.exists, timeout=120):
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
            signal.pthread_kill(threading.main_thread().ident, signal.SIGTERM)  # SIGINT (2) is taken first

    sender = threading.Thread(target=interrupt_twice, daemon=True)
    sender.start()
    abort = supervision.supervise(stuck)
    sender.join(timeout=10)
    assert isinstance(abort, supervision.Abort)
    assert (abort.grace, abort.signum, abort.forced, abort.second) == (5.0, signal.SIGINT, True, signal.SIGTERM)
    assert abort.exit_code == 130

    for bad in ("0", "-1", "abc", "inf", "nan"):
        monkeypatch.setenv("EHSS_FMI_ABORT_GRACE", bad)
        assert main(["run", str(tmp_path / "none.toml"), "--quiet"]) == 1
        assert capfd.readouterr().err.splitlines() == [
            f"ehss-fmi run: error: $EHSS_FMI_ABORT_GRACE = {bad!r}: not a number of seconds > 0 (the wait after an "
            "interrupt before a child that did not stop is killed; default 5)"]
    monkeypatch.setenv("EHSS_FMI_ABORT_GRACE", " 0.25 ")
    assert supervision.grace_period() == 0.25


def _check_partial(partial: Path, line: str, steps: int) -> None:
    """Partial results of an isolated crash: marked in summary.json and the file name, the
    rows up to the last completed communication point, as the kit's plant computes them
    (u = 1 A, h = 1 ms = tau / 10: v_n = 1 - 0.9**n m/s, x_{n+1} = x_n + h v_n)."""
    assert sorted(p.name for p in partial.iterdir()) == ["manifest.json", "results.partial.csv", "summary.json"]
    summary = json.loads((partial / "summary.json").read_text())
    assert summary["partial"] is True and summary["outcome"]["completed"] is False
    assert summary["outcome"]["steps"] == steps and f": {summary['failure']}; partial results" in line
    rows = (partial / "results.partial.csv").read_text().splitlines()
    assert rows[0] == '"time","plant.x","plant.v","plant.u"' and len(rows) == steps + 2
    x = 0.0
    for n, row in enumerate(rows[1:]):
        t, xn, vn, un = map(float, row.split(","))
        assert t == pytest.approx(n * 1e-3, abs=1e-15) and un == 1.0
        assert vn == pytest.approx(1.0 - 0.9 ** n, rel=1e-13, abs=1e-15)  # rounding of n additions
        assert xn == pytest.approx(x, rel=1e-13, abs=1e-15)
        x += 1e-3 * (1.0 - 0.9 ** n)


def _hung_run(cfmu_kit, tmp_path: Path, phase: Phase, grace: str = GRACE, **parameters):
    """Start ``run`` of the plant that hangs in ``phase`` (with a grace of ``grace`` s);
    return it once it hangs."""
    scenario = mini(tmp_path, cfmu_kit.faulty(2), fault=int(Fault.HANG), fault_phase=int(phase), **parameters)
    marker = tmp_path / "hanging"
    proc = start_cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path, tmpdir=tmp_path / ".tmp",
                     env={"KIT_FAULT_MARKER": str(marker), "EHSS_FMI_ABORT_GRACE": grace})
    assert wait_for(lambda: marker.exists() or proc.poll() is not None, timeout=120), "never hung"
    assert proc.poll() is None, proc.communicate()
    return proc, scenario


def test_an_fmu_that_does_not_return_is_killed_after_the_grace(cfmu_kit, tmp_path):
    """The CLI from outside (a fresh interpreter, SIGINT sent to it): killed 0.3 s
    ($EHSS_FMI_ABORT_GRACE) after the SIGINT, whose exit status it keeps."""
    proc, _ = _hung_run(cfmu_kit, tmp_path, Phase.DO_STEP, fault_time=0.005)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    waited = time.monotonic() - sent
    assert proc.returncode == 130
    assert waited >= float(GRACE)  # the grace period (a lower bound: never flaky)
    lines = [line for line in err.splitlines() if line.startswith("ehss-fmi run:")]
    assert lines == ["ehss-fmi run: interrupted (SIGINT): component plant did not return from fmi2DoStep "
                     f"at t = 0.005 s: killed {GRACE} s after the SIGINT; out was not created"]
    assert not (tmp_path / "out").exists() and left_behind(tmp_path) == []


def test_a_second_interrupt_kills_a_hung_fmu_at_once(cfmu_kit, tmp_path):
    proc, _ = _hung_run(cfmu_kit, tmp_path, Phase.TERMINATE, grace="120")  # the second signal decides
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.3)  # the supervisor takes the first one first
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143  # the first signal's status
    lines = [line for line in err.splitlines() if line.startswith("ehss-fmi run:")]
    assert lines == ["ehss-fmi run: interrupted (SIGTERM, then SIGINT): component plant did not return "
                     "from fmi2Terminate at t = 0.009 s: killed at once; out was not created"]
    assert not (tmp_path / "out").exists() and left_behind(tmp_path) == []


@pytest.fixture(scope="module")
def workers(tmp_path_factory):
    """A Dask cluster of 2 workers for ``sweep --scheduler`` (no cluster start per sweep),
    with their TMPDIR private: (scheduler address, that TMPDIR)."""
    from cluster_helpers import cluster_with_tmpdir

    tmp = tmp_path_factory.mktemp("worker_tmp")
    with cluster_with_tmpdir(tmp) as client:
        yield client.scheduler.address, tmp


SWEEP = """
[sweep]
name = "faulty"
base = "mini.toml"
seed = 3
run_timeout = 1.5
metrics = ["max_abs_u"]
[grid]
"plant.m" = {{ values = [200.0, 300.0] }}
[[variants]]
name = "segv"
parameters = {{ "plant.fault" = 1, "plant.fault_phase" = 3, "plant.fault_value" = 300.0{extra} }}
[[variants]]
name = "hang"
parameters = {{ "plant.fault" = 4, "plant.fault_phase" = 3, "plant.fault_value" = 300.0 }}
"""


def test_a_sweep_stores_crashed_and_timed_out_runs_and_exits_1(cfmu_kit, workers, tmp_path, capsys):
    from ehss_fmi.sweep.cases import expand
    from ehss_fmi.sweep.cli import EXIT_ERROR, main
    from ehss_fmi.sweep.spec import load_spec
    from ehss_fmi.sweep.store import ResultStore

    scheduler, worker_tmp = workers
    mini(tmp_path, cfmu_kit.faulty(2))
    spec_path = tmp_path / "sweep.toml"
    spec_path.write_text(SWEEP.format(extra=""))
    argv = ["sweep", str(spec_path), "--scheduler", scheduler, "--out", str(tmp_path / "sw"), "--quiet",
            "--no-figures"]
    assert main(argv) == EXIT_ERROR
    spec = load_spec(spec_path)
    store = ResultStore(tmp_path / "sw" / "results.csv", spec.varied, spec.metrics)
    rows = {(r["variant"], r["plant.m"]): r for r in store.latest().values()}
    assert {k: r["status"] for k, r in rows.items()} == {
        ("segv", 200.0): "ok", ("hang", 200.0): "ok", ("segv", 300.0): "failed", ("hang", 300.0): "failed"}
    segv = "component plant crashed the process in fmi2DoStep at t = 0 s: SIGSEGV (segmentation fault)"
    assert rows["segv", 300.0]["error"] == segv
    assert rows["hang", 300.0]["error"] == (
        "run_timeout: still running after 1.5 s (wall time), killed; simulated time reached: t = 0 s; "
        "component plant did not return from fmi2DoStep at t = 0 s")
    assert rows["hang", 300.0]["wall_time_s"] >= 1.5
    # u is held at 1 A: max |u| = 1 in the runs that finished
    assert rows["segv", 200.0]["max_abs_u"] == 1.0 and rows["hang", 200.0]["max_abs_u"] == 1.0
    first = next(c for c in expand(spec) if c.variant == "segv" and dict(c.parameters)["plant.m"] == 300.0)
    err = capsys.readouterr().err  # the sweep's summary line, and the failure line
    assert [line for line in err.splitlines() if line.startswith("ehss-fmi sweep:")] == [
        f"ehss-fmi sweep: 2 of 4 runs failed (stored in {tmp_path / 'sw' / 'results.csv'}; --resume "
        f"--retry-failed runs them again); the first, run {first.run_id} (segv, plant.m = 300): {segv}"]
    assert not list(worker_tmp.glob("ehss_*"))  # the killed runs' extraction folders
    assert not list(tmp_path.glob(".sw.*"))

    # --resume --retry-failed runs the two failed cases again (--run-timeout overrides the spec)
    assert main(argv + ["--resume", "--retry-failed", "--run-timeout", "1"]) == EXIT_ERROR
    summary = json.loads((tmp_path / "sw" / "summary.json").read_text())
    assert summary["this_invocation"] == {**summary["this_invocation"], "skipped": 2, "ok": 0, "failed": 2}
    again = {(r["variant"], r["plant.m"]): r for r in store.latest().values()}
    assert again["hang", 300.0]["error"].startswith("run_timeout: still running after 1 s (wall time)")
    assert len(store.rows()) == 6
    assert "2 of 4 runs failed" in capsys.readouterr().err


def test_an_all_failed_sweep_says_so_and_a_misspelt_parameter_is_refused(cfmu_kit, workers, tmp_path, capsys):
    from ehss_fmi.sweep.cli import EXIT_ERROR, main

    mini(tmp_path, cfmu_kit.faulty(2))
    spec_path = tmp_path / "sweep.toml"
    spec_path.write_text(SWEEP.replace("plant.m", "plant.mm").format(extra=""))
    assert main(["sweep", str(spec_path), "--dry-run"]) == EXIT_ERROR
    assert capsys.readouterr().err.splitlines() == [
        f"ehss-fmi sweep: error: {spec_path}: grid.\"plant.mm\": component plant "
        "(KitFaultyPlant.fmu, variant segv) has no variable 'mm' (did you mean 'm'?)"]
    spec_path.write_text(SWEEP.format(extra=', "plant.fault_time" = 0.0').replace(
        "values = [200.0, 300.0]", "values = [300.0]").split("[[variants]]\nname = \"hang\"")[0])
    assert main(["sweep", str(spec_path), "--scheduler", workers[0], "--out", str(tmp_path / "sw"), "--quiet",
                 "--no-figures"]) == EXIT_ERROR
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("ehss-fmi sweep:")]
    assert len(err) == 1 and err[0].startswith("ehss-fmi sweep: the only run failed")
    assert err[0].endswith("fmi2DoStep at t = 0 s: SIGSEGV (segmentation fault)")


def test_a_sweep_stores_each_fault_in_each_phase_and_ends(cfmu_kit, workers, tmp_path, capsys):
    """One sweep whose variants span the matrix (every fault in every phase, the busy hang
    in doStep): each run stored failed with its own reason (a crash: the supervisor's
    line; a hang: killed by run_timeout, the call that did not return), the sweep ends,
    exit status 1 and the all-failed line; no extraction folder, stage or lock left. The
    limit, 1.5 s, is 5 times what a crashing run takes on 2 busy cores (0.1-0.3 s)."""
    from ehss_fmi.sweep.cli import EXIT_ERROR, main
    from ehss_fmi.sweep.spec import load_spec
    from ehss_fmi.sweep.store import ResultStore

    scheduler, worker_tmp = workers
    mini(tmp_path, cfmu_kit.faulty(2))
    lines = ['[sweep]', 'name = "matrix"', 'base = "mini.toml"', 'seed = 1', 'run_timeout = 1.5',
             'metrics = ["max_abs_u"]', '[grid]', '"plant.m" = { values = [200.0] }']
    for fault, phase in MATRIX:
        fmu, parameters = faulty_plant(cfmu_kit, fault, phase)
        lines += ['[[variants]]', f'name = "{fault.name}-{phase.name}"']
        if parameters:
            lines.append("parameters = { " + ", ".join(f'"plant.{k}" = {v!r}' for k, v in parameters.items()) + " }")
        else:
            lines.append(f'fmus = {{ plant = "{fmu}" }}')
    spec_path = tmp_path / "sweep.toml"
    spec_path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "sw"
    assert main(["sweep", str(spec_path), "--scheduler", scheduler, "--out", str(out), "--quiet",
                 "--no-figures"]) == EXIT_ERROR
    spec = load_spec(spec_path)
    rows = {r["variant"]: r for r in ResultStore(out / "results.csv", spec.varied, spec.metrics).latest().values()}
    expected = {}
    for fault, phase in MATRIX:
        if fault in HANGS:
            function, t = CALLS[phase]
            reached = "none (not started)" if t is None else f"t = {t:g} s"
            expected[f"{fault.name}-{phase.name}"] = (
                f"run_timeout: still running after 1.5 s (wall time), killed; simulated time reached: {reached}; "
                f"{stuck_reason(phase)}")
        else:
            expected[f"{fault.name}-{phase.name}"] = crash_reason(fault, phase)
    assert {v: (r["status"], r["error"]) for v, r in rows.items()} == {v: ("failed", e) for v, e in expected.items()}
    assert all(rows[f"{f.name}-{p.name}"]["wall_time_s"] >= 1.5 for f, p in MATRIX if f in HANGS)
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("ehss-fmi sweep:")]
    assert len(err) == 1 and err[0].startswith(f"ehss-fmi sweep: all {len(MATRIX)} runs failed (stored in ")
    assert not list(worker_tmp.glob("ehss_*")) and not list(tmp_path.glob(".sw.*"))


VALIDATE_CRASHES = [(Fault.SEGV, Phase.DO_STEP), (Fault.EXIT, Phase.INITIALIZE)]


@pytest.mark.usefixtures("no_faulthandler")
@pytest.mark.parametrize(("fault", "phase"), VALIDATE_CRASHES, ids=[f"{f.name}-{p.name}" for f, p in VALIDATE_CRASHES])
def test_a_crash_in_validate_gives_one_line_and_leaves_nothing(cfmu_kit, tmp_path, monkeypatch, capfd, fault, phase):
    """``validate --plant`` with the faulty plant (the FMU under test, stepped by the plant
    check before its CVode reference, so the fault comes within a second; an empty --fmus:
    check 1 validates the plant alone): one line naming the plant's file, the component and
    the FMI call, exit status 1, --out unchanged (absent: "not created"; an empty folder:
    "left as it was"), no stage, lock or extraction
    folder (FMPy's included: the FMUs of validate are extracted into folders of ours)."""
    from ehss_fmi.cli import main

    plant = cfmu_kit.faulty(2, fault, phase, at_time=0.005)  # doStep: the first at t >= 5 ms
    (tmp_path / "fmus").mkdir()
    tmp = tmp_path / ".tmp"
    tmp.mkdir()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    out_there = fault is Fault.EXIT  # an empty --out folder of the user's, or none
    if out_there:
        (tmp_path / "out").mkdir()
    argv = ["validate", "--quick", "--quiet", "--no-build", "--fmus", "fmus", "--plant", str(plant), "--out", "out"]
    assert main(argv) == 1
    err = capfd.readouterr().err
    left = "out was left as it was" if out_there else "out was not created"
    assert err.splitlines() == [f"ehss-fmi validate: error: {plant}: {crash_reason(fault, phase)}; {left}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".tmp", "fmus", *(["out"] if out_there else [])]
    assert not list(tmp.iterdir()) and (not out_there or not list((tmp_path / "out").iterdir()))


@pytest.mark.usefixtures("no_faulthandler")
def test_a_crash_inside_fmpys_simulate_fmu_is_named_and_leaves_nothing(cfmu_kit, tmp_path, monkeypatch):
    """validate's CVode references go through FMPy's simulate_fmu, which makes the FMI
    calls itself: the breadcrumb names the FMU and FMPy's function with the last output
    time reached, and the extraction folder (ours, handed to FMPy) is removed by the
    supervisor. The crash is a real SIGSEGV, made by a stand-in for simulate_fmu after the
    output point t = 0.02 s (the kit has no model-exchange FMU that crashes)."""
    import ctypes

    import fmpy

    from ehss_fmi import supervision
    from ehss_fmi.validation import run_me

    fmu = tmp_path / "EhssPlant.fmu"
    shutil.copy(cfmu_kit.faulty(2), fmu)  # any FMU archive: the stand-in only checks its folder
    tmp = tmp_path / ".tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    given = tmp_path / "given"

    def crashing_simulate_fmu(filename, step_finished=None, **options):  # in the supervised child
        given.write_text(filename)
        assert (Path(filename) / "modelDescription.xml").is_file() and options["fmi_type"] == "ModelExchange"
        assert step_finished(0.01, None) and step_finished(0.02, None)
        ctypes.string_at(0)  # SIGSEGV

    monkeypatch.setattr(fmpy, "simulate_fmu", crashing_simulate_fmu)
    abort = supervision.supervise(lambda: run_me(fmu, 0.05, 0.01, 1e-8) is None)
    assert isinstance(abort, supervision.Abort)
    assert abort.cause() == ("component EhssPlant (model exchange) crashed the process in FMPy's simulate_fmu "
                             "at t = 0.02 s: SIGSEGV (segmentation fault)")
    folder = Path(given.read_text())
    assert folder.parent == tmp and folder.name.startswith("ehss_p") and "_validate_EhssPlant_" in folder.name
    assert not list(tmp.iterdir())  # removed by the supervisor
