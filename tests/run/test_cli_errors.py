"""Bad input through ``ehss-fmi run``: one clear message, non-zero exit, no result file.

Each case edits a copy of the shipped 200 kg scenario and runs the CLI in a fresh
process; the message must name the scenario file and the offending key, variable or
value, and the output folder must not hold a results.csv.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from run_helpers import ROOT, run_cli, scenario_copy

MOCKBUILD = ROOT / "tests" / "master" / "mockbuild.py"

CASES = {
    "missing FMU file": (lambda t: t.replace("EhssPlant.fmu", "Missing.fmu"),
                         [r"no such FMU file", r"Missing\.fmu"]),
    "FMU is not a zip": (lambda t: re.sub(r'fmu = "[^"]*EhssPlant\.fmu"', 'fmu = "NOTZIP"', t),
                         [r"not a zip", r"notzip\.fmu"]),
    "FMU of the wrong FMI type": (lambda t: re.sub(r'"([^"]*)/EhssPlant\.fmu"', r'"\1/fmi3/EhssClosedLoop.fmu"', t),
                                  [r"no CoSimulation interface", r"EhssClosedLoop\.fmu"]),
    "unknown key": (lambda t: t.replace('algorithm = "jacobi"', 'algorithm = "jacobi"\nbogus = 1'),
                    [r"experiment\.bogus = 1", r"unknown key"]),
    "unknown variable": (lambda t: t.replace('target = "controller.P_L"', 'target = "controller.P_X"'),
                         [r"connections\[2\]\.target", r"no variable 'P_X'"]),
    "negative step": (lambda t: t.replace("communication_step = 1e-4", "communication_step = -1e-4"),
                      [r"experiment\.communication_step = -0\.0001", r"must be > 0"]),
    "zero step": (lambda t: t.replace("communication_step = 1e-4", "communication_step = 0.0"),
                  [r"experiment\.communication_step = 0\.0", r"must be > 0"]),
    "stop before start": (lambda t: t.replace("stop = 1.5", "stop = -1.0"),
                          [r"experiment\.stop = -1\.0", r"experiment\.start = 0\.0"]),
    "parameter the FMU rejects": (lambda t: t.replace("m = 200.0", "m = -1.0"),
                                  [r"component 'plant'", r"invalid parameter m = -1\.0: must be > 0"]),
    "input the plant cannot integrate": (
        lambda t: t.replace("mu_0 = 20.0", "mu_0 = 1e15"),
        [r"component 'plant' discarded fmi2DoStep at t=0 s", r"more than \d+ substeps"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_gives_one_clear_error(case, project_fmus, tmp_path):
    edit, patterns = CASES[case]
    (tmp_path / "notzip.fmu").write_text("this is not a zip archive")
    scenario = scenario_copy(tmp_path, "paper_step_200kg", project_fmus,
                             lambda t: edit(t).replace('"NOTZIP"', f'"{tmp_path}/notzip.fmu"'))
    out = tmp_path / "out"
    done = run_cli("run", str(scenario), "--out", str(out), "--quiet")
    assert done.returncode == 1, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("ehss-fmi run: error:")]
    assert len(lines) == 1, done.stderr
    assert "paper_step_200kg.toml" in done.stderr
    for pattern in patterns:
        assert re.search(pattern, done.stderr), (pattern, done.stderr)
    assert not (out / "results.csv").exists()
    assert not (out / "summary.json").exists()


def test_fmu_error_mid_run_names_component_time_and_log(tmp_path):
    """An FMU that fails with an exception at t = 0.5 s (fmi2Fatal from PythonFMU)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("ehss_run_mockbuild", MOCKBUILD)
    mockbuild = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mockbuild)
    fmus = mockbuild.build_all(tmp_path / "mocks")
    scenario = tmp_path / "failing.toml"
    scenario.write_text(f'''
[scenario]
name = "failing"
[components.source]
fmu = "{fmus["MockSource"]}"
[components.sensor]
fmu = "{fmus["MockFailing"]}"
parameters = {{ fail_at = 0.5 }}
[[connections]]
source = "source.y"
target = "sensor.u"
[experiment]
stop = 1.0
communication_step = 0.01
[output]
variables = ["sensor.x"]
''')
    out = tmp_path / "out"
    done = run_cli("run", str(scenario), "--out", str(out), "--quiet")
    assert done.returncode == 1, done.stderr
    assert "failing.toml" in done.stderr
    assert "component 'sensor'" in done.stderr and "fmi2DoStep" in done.stderr
    assert re.search(r"t=0\.5 s", done.stderr), done.stderr
    assert "pressure sensor saturated at t=0.500" in done.stderr
    assert not (out / "results.csv").exists()
