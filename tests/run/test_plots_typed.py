"""``[[plots]]`` with a vendor FMU's typed variables (the C kit, FMI 3.0): any numeric
scalar or array element can be plotted, and the figure shows the recorded values;
strings, binaries, whole arrays and roles on non-float variables are located errors."""

from __future__ import annotations

import numpy as np
import pytest

from ehss_fmi.scenario import ScenarioFormatError, load_scenario

_SCENARIO = '''
[scenario]
name = "typed_plots"
[components.ft]
fmu = "{fmu}"
[experiment]
stop = 0.05
communication_step = 0.01
[output]
variables = ["ft.Int32_counter"]
[[plots]]
name = "typed"
x = "time"
y = [{ys}]
'''


def _scenario(tmp_path, fmu, ys, roles=""):
    path = tmp_path / "typed_plots.toml"
    path.write_text(_SCENARIO.format(fmu=fmu, ys=", ".join(f'"{y}"' for y in ys)) + roles)
    return load_scenario(path)


def test_numeric_scalars_and_elements_can_be_plotted(cfmu_kit, tmp_path):
    from ehss_fmi.run import run_scenario

    scenario = _scenario(tmp_path, cfmu_kit.feedthrough(3),
                         ["ft.Int32_counter", "ft.Boolean_output", "ft.Float32_output",
                          "ft.Float64_vector_output[1]"])
    outputs = run_scenario(scenario, tmp_path / "out")
    assert (tmp_path / "out" / "figures" / "typed.png").stat().st_size > 0
    # the counter adds 1 per communication step: 0.05 s / 0.01 s = 5 steps
    counter = np.asarray(outputs.result["ft.Int32_counter"])
    assert counter[-1] - counter[0] == 5
    # vector output = input (unconnected: 0) + parameter (kit start 10, 20, 30), exactly
    assert np.all(np.asarray(outputs.result["ft.Float64_vector_output[1]"]) == 20.0)


@pytest.mark.parametrize(("name", "why"), [
    ("ft.String_output", "is String; only numeric variables can be plotted"),
    ("ft.Binary_output", "is Binary; only numeric variables can be plotted"),
    ("ft.Float64_vector_output", "is an array of shape (3,); name one element"),
    ("ft.Float64_vector_output[7]", "out of range"),
])
def test_unplottable_variables_are_located_errors(cfmu_kit, tmp_path, name, why):
    scenario = _scenario(tmp_path, cfmu_kit.feedthrough(3), [name])
    with pytest.raises(ScenarioFormatError, match=r"typed_plots\.toml: plots\[0\]\.y\[0\]") as info:
        scenario.role_bindings()
    assert why in str(info.value)


def test_a_role_on_an_integer_is_a_located_error(cfmu_kit, tmp_path):
    scenario = _scenario(tmp_path, cfmu_kit.feedthrough(3), ["ft.Int32_counter"],
                         roles='\n[roles]\nposition = "ft.Int32_counter"\n')
    with pytest.raises(ScenarioFormatError, match=r"roles\.position") as info:
        scenario.role_bindings()
    assert "is Int32; a role needs a Real/Float variable" in str(info.value)
