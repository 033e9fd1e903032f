"""FMUs that crash or hang (the kit's faulty plant, tests/cfmus) through ``ehss-fmi run``
and ``ehss-fmi sweep``: one line naming the component, the FMI call and the signal or
exit status, the exit status, ``--out`` unchanged and nothing left behind (no stage, no
lock, no extraction folder); a hung FMU is killed 5 s after an interrupt, or at once at
a second one (docs/faults.md, "Crashes" and "Interrupts")."""

from __future__ import annotations

import hashlib
import json
import shutil
import signal
import time
from pathlib import Path

import pytest

from ehss_fmi.atomic import describe_run
from cfmus.kit import Fault, Phase
from faults_helpers import TRACEBACK, cli, error_lines, published, start_cli, wait_for

STOP, STEP = 0.01, 1e-3  # 10 steps: doStep at t = 0, 0.001, ..., 0.009 s


def mini(folder: Path, fmu: Path, name: str = "mini.toml", **parameters) -> Path:
    """A scenario of the faulty plant alone (u held at 1 A), with these parameters."""
    values = {"m": 200.0, "u": 1.0, **parameters}
    text = "\n".join([
        '[scenario]', 'name = "mini"',
        '[components.plant]', f'fmu = "{fmu}"',
        "parameters = { " + ", ".join(f"{k} = {v!r}" for k, v in values.items()) + " }",
        '[experiment]', 'start = 0.0', f'stop = {STOP!r}', f'communication_step = {STEP!r}',
        '[roles]', 'position = "plant.x"', 'velocity = "plant.v"', 'current = "plant.u"',
        '[output]', 'variables = ["plant.x", "plant.v"]', ''])
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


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


CRASHES = [  # (fault, phase, parameters, the reason in the error line)
    (Fault.SEGV, Phase.DO_STEP, {"fault_time": 0.005},
     "component plant crashed the process in fmi2DoStep at t = 0.005 s: SIGSEGV (segmentation fault)"),
    (Fault.ABORT, Phase.INITIALIZE, {},
     "component plant crashed the process in fmi2ExitInitializationMode at t = 0 s: SIGABRT (aborted)"),
    (Fault.EXIT, Phase.TERMINATE, {},  # exit(0): a status that looks like success
     "component plant ended the process in fmi2Terminate at t = 0.009 s: exit status 0 "
     "(exit() called before the work was done)"),
    (Fault.SEGV, Phase.FREE_INSTANCE, {},
     "component plant crashed the process in fmi2FreeInstance at t = 0.009 s: SIGSEGV (segmentation fault)"),
    (Fault.ABORT, Phase.INSTANTIATE, {},  # a build's start value: nothing is set before it
     "component plant crashed the process in fmi2Instantiate: SIGABRT (aborted)"),
]


@pytest.mark.parametrize(("fault", "phase", "parameters", "reason"), CRASHES,
                         ids=[f"{c[0].name}-{c[1].name}" for c in CRASHES])
def test_a_crash_in_any_phase_gives_one_line_and_leaves_nothing(cfmu_kit, earlier_run, tmp_path,
                                                                fault, phase, parameters, reason):
    if phase is Phase.INSTANTIATE:
        fmu = cfmu_kit.faulty(2, fault, phase)
    else:
        fmu = cfmu_kit.faulty(2)
        parameters = {"fault": int(fault), "fault_phase": int(phase), **parameters}
    scenario = mini(tmp_path, fmu, **parameters)
    shutil.copytree(earlier_run, tmp_path / "out")
    before = digest(tmp_path / "out")
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path)
    assert done.returncode == 1
    assert TRACEBACK not in done.stderr
    earlier = describe_run(tmp_path / "out")
    assert error_lines(done.stderr, "run") == [
        f"ehss-fmi run: error: {scenario}: {reason}; out still holds an earlier run ({earlier}), left unchanged"]
    assert digest(tmp_path / "out") == before
    assert left_behind(tmp_path) == []


def _hung_run(cfmu_kit, tmp_path: Path, phase: Phase, **parameters):
    """Start ``run`` of the plant that hangs in ``phase``; return it once it hangs."""
    scenario = mini(tmp_path, cfmu_kit.faulty(2), fault=int(Fault.HANG), fault_phase=int(phase), **parameters)
    marker = tmp_path / "hanging"
    proc = start_cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path, tmpdir=tmp_path / ".tmp",
                     env={"KIT_FAULT_MARKER": str(marker)})
    assert wait_for(lambda: marker.exists() or proc.poll() is not None, timeout=120), "never hung"
    assert proc.poll() is None, proc.communicate()
    return proc, scenario


def test_an_fmu_that_does_not_return_is_killed_5_s_after_sigint(cfmu_kit, tmp_path):
    proc, _ = _hung_run(cfmu_kit, tmp_path, Phase.DO_STEP, fault_time=0.005)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    waited = time.monotonic() - sent
    assert proc.returncode == 130
    assert waited >= 5.0  # the grace period (a lower bound: never flaky)
    lines = [line for line in err.splitlines() if line.startswith("ehss-fmi run:")]
    assert lines == ["ehss-fmi run: interrupted (SIGINT): component plant did not return from fmi2DoStep "
                     "at t = 0.005 s: killed 5 s after the SIGINT; out was left as it was"]
    assert not (tmp_path / "out").exists() and left_behind(tmp_path) == []


def test_a_second_interrupt_kills_a_hung_fmu_at_once(cfmu_kit, tmp_path):
    proc, _ = _hung_run(cfmu_kit, tmp_path, Phase.TERMINATE)
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.3)  # the supervisor takes the first one first
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143  # the first signal's status
    lines = [line for line in err.splitlines() if line.startswith("ehss-fmi run:")]
    assert lines == ["ehss-fmi run: interrupted (SIGTERM, then SIGINT): component plant did not return "
                     "from fmi2Terminate at t = 0.009 s: killed at once; out was left as it was"]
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
run_timeout = 3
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
        "run_timeout: still running after 3 s (wall time), killed; simulated time reached: t = 0 s; "
        "component plant did not return from fmi2DoStep at t = 0 s")
    assert rows["hang", 300.0]["wall_time_s"] >= 3.0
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
        f"ehss-fmi sweep: error: {spec_path}: grid.\"plant.mm\" = 'plant.mm': component plant "
        "(KitFaultyPlant.fmu, variant segv) has no variable 'mm' (did you mean m?)"]
    spec_path.write_text(SWEEP.format(extra=', "plant.fault_time" = 0.0').replace(
        "values = [200.0, 300.0]", "values = [300.0]").split("[[variants]]\nname = \"hang\"")[0])
    assert main(["sweep", str(spec_path), "--scheduler", workers[0], "--out", str(tmp_path / "sw"), "--quiet",
                 "--no-figures"]) == EXIT_ERROR
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("ehss-fmi sweep:")]
    assert len(err) == 1 and err[0].startswith("ehss-fmi sweep: the only run failed")
    assert err[0].endswith("fmi2DoStep at t = 0 s: SIGSEGV (segmentation fault)")
