"""The [roles] table: parsing errors with file, key and value; units resolved from the
FMUs and converted to the role's SI unit (mock FMUs: MockSource's y is in mm)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi.master import simulate
from ehss_fmi.metrics import role_metrics
from ehss_fmi.roles import Role, RoleSignals, conversion_to, UnitConversionError
from ehss_fmi.scenario import ScenarioFormatError, load_scenario

SCENARIO = """
[scenario]
name = "ramp"
[components.source]
fmu = "fmus/MockSource.fmu"
parameters = { a = 2.0, c = 0.5 }
[components.integ]
fmu = "fmus/MockIntegrator.fmu"
[[connections]]
source = "source.y"
target = "integ.u"
[experiment]
stop = 1.0
communication_step = 0.125
[output]
variables = ["source.y"]
[roles]
position = "source.y"
reference = "integ.x"
"""


@pytest.fixture()
def folder(fmus, tmp_path) -> Path:
    (tmp_path / "fmus").mkdir()
    for key in ("MockIntegrator", "MockSource"):
        shutil.copy(fmus[key], tmp_path / "fmus")
    return tmp_path


def load(folder: Path, text: str):
    path = folder / "ramp.toml"
    path.write_text(text)
    return load_scenario(path)


@pytest.mark.parametrize(("edit", "expected"), [
    (('position = "source.y"', 'positon = "source.y"'),
     'ramp.toml: roles.positon = "source.y": unknown role (roles: position, velocity, acceleration, '
     'reference, current, load_pressure, load_force, switching_function, error, error_rate)'),
    (('position = "source.y"', 'position = "plant.x"'),
     "ramp.toml: roles.position = \"plant.x\": unknown component 'plant'"),
    (('position = "source.y"', "position = 3"),
     "ramp.toml: roles.position = 3: must be a string 'component.variable'"),
    (("\n[scenario]", "\nroles = 1\n[scenario]"), "ramp.toml: roles = 1: must be a table"),
])
def test_bad_roles_table(folder, edit, expected):
    text = SCENARIO.replace(*edit)
    if text.startswith("\nroles = 1"):
        text = text.split("[roles]")[0]
    with pytest.raises(ScenarioFormatError) as info:
        load(folder, text)
    assert any(line.startswith(expected) for line in str(info.value).splitlines()), str(info.value)


def test_units_convert_to_the_role_unit_and_unitless_is_taken_as_si(folder):
    scenario = load(folder, SCENARIO)
    bindings = scenario.role_bindings()
    assert (bindings[Role.POSITION].unit, bindings[Role.POSITION].factor) == ("mm", 1e-3)
    assert bindings[Role.REFERENCE].unit is None and not bindings[Role.REFERENCE].converts
    from ehss_fmi.run import warn_unitless_roles
    assert warn_unitless_roles(scenario, bindings) == [
        'ramp.toml: roles.reference = "integ.x" has no unit (its FMU declares none and the scenario '
        'gives none): taken as m']
    recorder = scenario.recorder()  # [output] has source.y; the role adds integ.x
    assert [str(v) for v in recorder.variables()] == ["source.y", "integ.x"]
    assert simulate(scenario.system(), scenario.experiment, [recorder]).completed
    signals = RoleSignals(recorder.result, bindings)
    t = recorder.result["time"]
    # y = 2 t + 0.5 mm; the role gives metres
    np.testing.assert_allclose(signals[Role.POSITION], (2.0 * t + 0.5) * 1e-3, rtol=1e-15)
    assert np.array_equal(signals[Role.REFERENCE], recorder.result["integ.x"])
    metrics = role_metrics(signals)
    assert metrics.values["steady_state_error"] == pytest.approx(abs(2.5e-3 - recorder.result["integ.x"][-1]))
    assert set(metrics.missing) == {"reaching_time", "max_abs_u", "max_abs_P_L", "max_abs_F_L",
                                    "chattering_index", "u_sign_changes"}


def test_a_role_on_an_integer_variable_is_refused(folder):
    scenario = load(folder, SCENARIO.replace('reference = "integ.x"', 'reference = "source.count"'))
    with pytest.raises(ScenarioFormatError, match=r'ramp.toml: roles.reference = "source.count": '
                                                  r"source.count is Integer; a role needs a Real/Float variable"):
        scenario.role_bindings()


def test_conversion_table():
    assert conversion_to("bar", "Pa") == (1e5, 0.0)
    assert conversion_to("mA", "A") == (1e-3, 0.0)
    with pytest.raises(UnitConversionError, match="dimensions differ: mA is A, Pa is kg.m-1.s-2"):
        conversion_to("mA", "Pa")
    with pytest.raises(UnitConversionError, match="unknown unit 'furlong'"):
        conversion_to("furlong", "m")
