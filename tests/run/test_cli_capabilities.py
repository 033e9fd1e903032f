"""Bad input through ``ehss-fmi run``: an experiment that needs a capability an FMU lacks
(issue 9 item 3) gives one located message, a non-zero exit and no results."""

from __future__ import annotations

from cfmus.kit import Capabilities
from run_helpers import run_cli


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
    out = tmp_path / "out"
    done = run_cli("run", str(scenario), "--out", str(out), "--quiet")
    assert done.returncode == 1, done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("ehss-fmi run: error:")]
    assert len(errors) == 1, done.stderr
    assert "vendor_fixed.toml" in errors[0]
    assert ("components.vendor: the variable-step algorithm changes the step size, but KitFast2.fmu declares "
            'canHandleVariableCommunicationStepSize="false"') in done.stderr
    assert not (out / "results.csv").exists() and not (out / "summary.json").exists()
