"""Bad input through ``ehss-fmi run`` with vendor-like FMUs (the C kit): an experiment
that needs a capability an FMU lacks (issue 9 item 3) and unit dimensions that differ
(item 6) each give one located message, a non-zero exit and no results."""

from __future__ import annotations

import pytest

from cfmus.kit import Capabilities
from run_helpers import run_cli


def _run_and_check(scenario, out, expected):
    done = run_cli("run", str(scenario), "--out", str(out), "--quiet")
    assert done.returncode == 1, done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("ehss-fmi run: error:")]
    assert len(errors) == 1, done.stderr
    assert scenario.name in errors[0]
    assert expected in done.stderr, done.stderr
    assert not (out / "results.csv").exists() and not (out / "summary.json").exists()


def test_unit_dimensions_that_differ_are_refused(cfmu_kit, tmp_path):
    src = cfmu_kit.units(2)
    dst = cfmu_kit.units(2, units={"a_in": "m"})
    scenario = tmp_path / "vendor_units.toml"
    scenario.write_text(f'''
[scenario]
name = "vendor_units"
[components.vendor]
fmu = "{src}"
units = {{ a_out = "mA" }}
[components.dst]
fmu = "{dst}"
[[connections]]
source = "vendor.a_out"
target = "dst.a_in"
[experiment]
stop = 0.02
communication_step = 0.01
[output]
variables = ["dst.a_out"]
''')
    _run_and_check(scenario, tmp_path / "out",
                   "connections[0]: unit dimensions differ: vendor.a_out [mA] is A, dst.a_in [m] is m")


def test_variable_step_with_a_fixed_step_fmu_is_refused_up_front(cfmu_kit, tmp_path):
    fmu = cfmu_kit.fast(2, capabilities=Capabilities(variable_step=False))
    scenario = tmp_path / "vendor_fixed.toml"
    scenario.write_text(f'''
[scenario]
name = "vendor_fixed"

[components.vendor]
fmu = "{fmu}"
parameters = {{ u1 = 1.0, u2 = 0.0, u3 = 0.0, u4 = 0.0 }}

[experiment]
stop = 0.1
communication_step = 0.01
algorithm = "variable-step"

[output]
variables = ["vendor.y1"]
''')
    _run_and_check(scenario, tmp_path / "out",
                   "components.vendor: the variable-step algorithm changes the step size, but KitFast2.fmu declares "
                   'canHandleVariableCommunicationStepSize="false"')


def test_fmu_asking_to_terminate_ends_the_run_normally(cfmu_kit, tmp_path):
    """``ehss-fmi run`` with an FMU that asks to terminate at 0.35 s (issue 19 item 7): exit
    0, one line naming the component and the time, results up to and including that point
    (the kit integrates Real_input = 2: Real_integral = 2 t)."""
    import csv
    import json

    fmu = cfmu_kit.feedthrough(2, capabilities=Capabilities(terminate_at=0.35))
    scenario = tmp_path / "vendor_stops.toml"
    scenario.write_text(f'''
[scenario]
name = "vendor_stops"
[components.vendor]
fmu = "{fmu}"
parameters = {{ Real_input = 2.0 }}
[experiment]
stop = 1.0
communication_step = 0.1
[output]
variables = ["vendor.Real_integral"]
''')
    out = tmp_path / "out"
    done = run_cli("run", str(scenario), "--out", str(out))  # not --quiet: it hides warnings
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if "asked to terminate" in line]
    assert len(lines) == 1 and lines[0].endswith(
        "ehss-fmi: WARNING: run ended at t = 0.35 s: component 'vendor' asked to terminate the simulation"), done.stderr
    assert "vendor_stops: 4 steps to t = 0.35 s" in done.stdout
    with open(out / "results.csv") as f:
        rows = list(csv.reader(f))[1:]
    assert [float(r[0]) for r in rows] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.35], rel=1e-15)
    assert float(rows[-1][1]) == pytest.approx(0.7, rel=1e-14)
    outcome = json.loads((out / "summary.json").read_text())["outcome"]
    assert outcome["completed"] is True and outcome["time"] == 0.35
    assert outcome["message"] == "component 'vendor' requested termination at t=0.35 s"
