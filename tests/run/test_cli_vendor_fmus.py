"""Bad input through ``ehss-fmi run`` with vendor-like FMUs (the C kit): an experiment
that needs a capability an FMU lacks (issue 9 item 3) and unit dimensions that differ
(item 6) each give one located message, a non-zero exit and no results."""

from __future__ import annotations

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
