"""Isolated runs with real FMUs (issue 16 item 1): the paper scenario isolated gives the
in-process result bit for bit; an isolated FMU that crashes ends ``ehss-fmi run`` with one
line and exit 1, keeps the partial results (marked) and leaves ``--out`` alone."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from cfmus.kit import Fault, Phase
from ehss_fmi.master import FmuCrashed
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import load_scenario
from run_helpers import run_cli, scenario_copy


def test_paper_scenario_isolated_is_bit_identical_to_in_process(project_fmus, tmp_path):
    """plant, controller and reference (PythonFMU FMUs) each in a process of its own, 0.02 s
    (200 steps of 1e-4 s, Gauss-Seidel): every recorded column equal to the last bit."""
    path = scenario_copy(tmp_path, "paper_step_200kg", project_fmus, lambda t: t.replace("stop = 1.5", "stop = 0.02"))
    scenario = load_scenario(path)
    plain = run_scenario(scenario, None, build=False)
    isolated = run_scenario(scenario, None, build=False, isolate=True)
    assert plain.result.dtype == isolated.result.dtype and len(isolated.result) == 201
    for name in plain.result.dtype.names:
        np.testing.assert_array_equal(plain.result[name], isolated.result[name], err_msg=name)
    assert isolated.result["plant.x"][-1] > 0.0  # the piston moved: not two empty results
    assert plain.summary["metrics"] == isolated.summary["metrics"]


FAULTY = """
[scenario]
name = "faulty"
[components.source]
fmu = "{fast}"
parameters = {{ u1 = 1.0 }}
units = {{ y1 = "A" }}
[components.plant]
fmu = "{faulty}"
isolate = {isolate}
parameters = {{ fault = {fault}, fault_phase = {phase}, fault_time = 0.03, fault_exit_status = 3 }}
[[connections]]
source = "source.y1"
target = "plant.u"
[experiment]
stop = 0.1
communication_step = 0.01
[output]
variables = ["plant.x", "plant.v", "source.y1"]
"""


def _faulty(tmp_path, cfmu_kit, fault: Fault, isolate: str = "true", phase: Phase = Phase.DO_STEP,
            file: str = "faulty.toml"):
    text = FAULTY.format(fast=cfmu_kit.fast(2), faulty=cfmu_kit.faulty(2), isolate=isolate,
                         fault=int(fault), phase=int(phase))
    path = tmp_path / file
    path.write_text(text)
    return path


def test_crash_of_an_isolated_fmu_in_the_cli(cfmu_kit, tmp_path):
    """``run --isolate``; the faulty plant stores through NULL in its first doStep at
    t >= 0.03 s: one line, exit 1, nothing in --out, no stage or lock left, and
    out.partial/ with the rows of t = 0 .. 0.03 s marked partial."""
    path = _faulty(tmp_path, cfmu_kit, Fault.SEGV, isolate="false")
    out = tmp_path / "out"
    done = run_cli("run", str(path), "--out", str(out), "--quiet", "--isolate")
    assert done.returncode == 1
    partial = tmp_path / "out.partial"
    assert done.stderr.splitlines() == [
        f"ehss-fmi run: error: {path}: component plant crashed its isolated process in fmi2DoStep at "
        f"t = 0.03 s: SIGSEGV (segmentation fault); partial results up to t = 0.03 s in {partial}"]
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["faulty.toml", "out.partial"]
    assert sorted(p.name for p in partial.iterdir()) == ["manifest.json", "results.partial.csv", "summary.json"]
    summary = json.loads((partial / "summary.json").read_text())
    assert summary["partial"] is True and summary["outcome"]["completed"] is False
    assert summary["outcome"]["time"] == 0.03 and summary["outcome"]["steps"] == 3
    assert summary["failure"].startswith("component plant crashed its isolated process in fmi2DoStep at t = 0.03 s: "
                                         "SIGSEGV (segmentation fault)")
    assert summary["metrics_not_computed"] == "partial results of a failed run (up to t = 0.03 s)"
    with (partial / "results.partial.csv").open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["time", "plant.x", "plant.v", "source.y1"]
    assert [float(r[0]) for r in rows[1:]] == pytest.approx([0.0, 0.01, 0.02, 0.03], abs=1e-15)
    # the kit's plant: v += h (u - v) / tau with tau = h, so v(t_n+1) = u; Gauss-Seidel: u is
    # source.y1 after the source's step, and that lag (tau = h) gives y1 = 1 from t = 0.01 s
    assert [float(r[2]) for r in rows[1:]] == [0.0, 1.0, 1.0, 1.0]


def test_exit_of_an_isolated_fmu_through_the_python_api(cfmu_kit, tmp_path):
    """exit(3) in doStep, ``isolate = true`` in the scenario, through the Python API:
    FmuCrashed with the exit status, the partial results beside the output folder."""
    scenario = load_scenario(_faulty(tmp_path, cfmu_kit, Fault.EXIT))
    assert scenario.system().isolated() == {"plant"}
    with pytest.raises(FmuCrashed) as info:
        run_scenario(scenario, tmp_path / "out", build=False)
    crash = info.value
    assert (crash.component, crash.function, crash.time, crash.signal, crash.exit_code) == (
        "plant", "fmi2DoStep", 0.03, None, 3)
    assert str(crash) == ("component plant ended its isolated process in fmi2DoStep at t = 0.03 s: exit status 3 "
                          "(exit() called before the work was done); partial results up to t = 0.03 s in "
                          f"{tmp_path / 'out.partial'}")
    assert not (tmp_path / "out").exists()


LONG = """
[scenario]
name = "long"
[components.plant]
fmu = "{fmu}"
isolate = true
parameters = {{ u = 1.0 }}
[experiment]
stop = 1000.0
communication_step = 0.001
[output]
variables = ["plant.x"]
"""


def test_a_signal_to_the_whole_process_group_interrupts_an_isolated_run_as_in_process(cfmu_kit, tmp_path):
    """``kill -TERM -PGID`` (a CI runner, systemd) and ``kill -INT -PGID`` (a terminal's
    Ctrl-C) reach every process of the group: the isolated FMU's process is not in it and
    ignores both, so the master stops at its next communication point as in process:
    exit status 143 or 130, one line, nothing published (no partial results either), the
    FMU's process gone (no orphan) and nothing left in TMPDIR. Both runs side by side."""
    import os
    import re
    import signal
    import subprocess
    import sys
    import time

    from proc_helpers import descendants, gone, is_isolation_child
    from run_helpers import ROOT

    scenario = tmp_path / "long.toml"
    scenario.write_text(LONG.format(fmu=cfmu_kit.faulty(2)))
    runs = {}
    for signum in (signal.SIGTERM, signal.SIGINT):
        folder = tmp_path / signum.name
        (folder / "tmp").mkdir(parents=True)
        env = {**os.environ, "TMPDIR": str(folder / "tmp"),
               "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
        runs[signum] = subprocess.Popen([sys.executable, "-m", "ehss_fmi.cli", "run", str(scenario), "--out", "out",
                                         "--quiet"], cwd=folder, env=env, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, start_new_session=True)

    def isolated(pid: int) -> list[int]:
        return [child for child in descendants(pid) if is_isolation_child(child)]

    children, done = {}, {}
    try:
        for signum, proc in runs.items():
            end = time.monotonic() + 60
            while not isolated(proc.pid) and proc.poll() is None and time.monotonic() < end:
                time.sleep(0.02)
            (children[signum],) = isolated(proc.pid)
            assert os.getpgid(children[signum]) != proc.pid  # not in the group the signal goes to
        time.sleep(1.0)  # stepping by now (1e6 steps: not done for minutes)
        for signum, proc in runs.items():
            os.killpg(proc.pid, signum)  # the CLI and its supervised child
        for signum, proc in runs.items():
            done[signum] = proc.communicate(timeout=60)
    finally:
        for proc in runs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
    for signum, proc in runs.items():
        folder = tmp_path / signum.name
        assert proc.returncode == 128 + signum, done[signum][1]
        assert re.fullmatch(rf"ehss-fmi run: interrupted at t = [0-9.e+-]+ s \({signum.name}\)\n", done[signum][1]), \
            done[signum][1]
        assert gone(children[signum]), f"{signum.name}: the isolated FMU's process {children[signum]} is left"
        assert sorted(p.name for p in folder.iterdir()) == ["tmp"]  # no out, out.partial, stage or lock
        assert list((folder / "tmp").iterdir()) == []


def test_partial_results_of_an_earlier_run_are_named_never_taken_for_this_one(cfmu_kit, tmp_path):
    """out.partial of a crash in doStep stays as it was; a later crash that writes no
    partial results (in initialization) says that the folder is an earlier run's, and so does
    a later complete run, in a note."""
    out, partial = tmp_path / "out", tmp_path / "out.partial"
    first = _faulty(tmp_path, cfmu_kit, Fault.SEGV)
    assert run_cli("run", str(first), "--out", str(out), "--quiet").returncode == 1
    before = {p.name: p.read_bytes() for p in partial.iterdir()}
    finished = json.loads((partial / "manifest.json").read_text())["finished"]
    earlier = f"{partial} holds the partial results of an earlier failed run ({first}, finished {finished}), left as it was"
    early = _faulty(tmp_path, cfmu_kit, Fault.SEGV, phase=Phase.INITIALIZE, file="early.toml")
    done = run_cli("run", str(early), "--out", str(out), "--quiet")
    assert done.returncode == 1
    (line,) = done.stderr.splitlines()
    assert line.startswith(f"ehss-fmi run: error: {early}: component plant crashed its isolated process in "
                           "fmi2ExitInitializationMode") and line.endswith("; " + earlier), line
    assert ": SIGSEGV (segmentation fault); " in line, line
    ok = _faulty(tmp_path, cfmu_kit, Fault.NONE, file="ok.toml")
    done = run_cli("run", str(ok), "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert f"ehss-fmi: note: {earlier}" in done.stderr.splitlines()
    assert {p.name: p.read_bytes() for p in partial.iterdir()} == before
