"""Scenario files: parsing, collected errors, building and running."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi.master import Algorithm, SystemConsistencyError, VariableRef, simulate
from ehss_fmi.scenario import ScenarioFormatError, load_scenario, parse_scenario

GOOD = """
[scenario]
name = "loop"
description = "integrator closed by a gain"

[components.integ]
fmu = "fmus/MockIntegrator.fmu"
parameters = { x0 = 1.0 }

[components.gain]
fmu = "fmus/MockGain.fmu"
parameters = { k = -3.0 }
step_multiple = 1

[[connections]]
source = "integ.x"
target = "gain.u"

[[connections]]
source = "gain.y"
target = "integ.u"
scale = 1.0

[experiment]
start = 0.0
stop = 1.0
communication_step = 0.01
algorithm = "jacobi"
order = ["integ", "gain"]

[output]
interval = 0.05
variables = ["integ.x", "gain.y"]

[[plots]]
name = "state"
x = "time"
y = ["integ.x"]
"""


@pytest.fixture()
def folder(fmus, tmp_path) -> Path:
    (tmp_path / "fmus").mkdir()
    for key in ("MockIntegrator", "MockGain", "MockSource"):
        shutil.copy(fmus[key], tmp_path / "fmus")
    return tmp_path


def write(folder: Path, text: str, name: str = "paper.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def test_good_scenario_parses_into_frozen_objects_and_runs(folder):
    sc = load_scenario(write(folder, GOOD))
    assert sc.name == "loop" and sc.experiment.algorithm is Algorithm.JACOBI
    assert sc.experiment.steps == 100 and sc.experiment.order == ("integ", "gain")
    assert sc.component("integ").fmu_path == (folder / "fmus" / "MockIntegrator.fmu").resolve()
    assert sc.output.variables == (VariableRef("integ", "x"), VariableRef("gain", "y"))
    assert sc.plots[0].y == ("integ.x",)
    rec = sc.recorder()
    assert simulate(sc.system(), sc.experiment, [rec]).completed
    n = np.arange(0, 101, 5)
    np.testing.assert_allclose(rec.result["integ.x"], (1 - 3.0 * 0.01) ** n, atol=1e-12)


def test_with_component_returns_a_new_scenario(folder):
    sc = load_scenario(write(folder, GOOD))
    other = sc.with_component("gain", parameters={"k": -1.0})
    assert sc.component("gain").parameters == {"k": -3.0}
    assert other.component("gain").parameters == {"k": -1.0}
    moved = sc.with_component("integ", fmu=folder / "fmus" / "MockSource.fmu")
    with pytest.raises(SystemConsistencyError, match=r"connections\[0\].source"):
        moved.system().validate()  # the source FMU has no 'x'


def test_every_mistake_is_reported_with_file_key_and_value(folder):
    bad = GOOD.replace("communication_step = 0.01", "communication_step = -1e-4")
    bad = bad.replace('algorithm = "jacobi"', 'algorithm = "runge-kutta"')
    bad = bad.replace("interval = 0.05", "interval = 0.05\ncolour = \"red\"")
    bad = bad.replace('target = "integ.u"', 'target = "integ.u"\nsource2 = "x"')
    bad = bad.replace('source = "integ.x"', 'source = "integx"')
    bad = bad.replace("step_multiple = 1", "step_multiple = 0")
    with pytest.raises(ScenarioFormatError) as info:
        load_scenario(write(folder, bad))
    lines = str(info.value).splitlines()
    assert "paper.toml: experiment.communication_step = -0.0001: must be > 0" in lines
    assert any(l.startswith('paper.toml: experiment.algorithm = "runge-kutta": unknown algorithm') for l in lines)
    assert any(l.startswith('paper.toml: output.colour = "red": unknown key') for l in lines)
    assert any(l.startswith('paper.toml: connections[1].source2 = "x": unknown key') for l in lines)
    assert any(l.startswith('paper.toml: connections[0].source = "integx": must be') for l in lines)
    assert "paper.toml: components.gain.step_multiple = 0: must be an integer >= 1" in lines
    assert len(info.value.problems) == 6


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("stop = 1.0", "stop = -1.0"), "paper.toml: experiment.stop = -1.0: must be > experiment.start = 0.0"),
        (("interval = 0.05", "interval = 0.025"), "paper.toml: output.interval = 0.025: must be an integer multiple"),
        (("communication_step = 0.01", "communication_step = 0.3"), "paper.toml: experiment.communication_step = 0.3: stop - start"),
        (('target = "gain.u"', 'target = "integ.u"'), 'paper.toml: connections[1].target = "integ.u": already driven by connections[0]'),
        (('variables = ["integ.x", "gain.y"]', 'variables = ["plant.x"]'), "paper.toml: output.variables[0] = \"plant.x\": unknown component 'plant'"),
        (('order = ["integ", "gain"]', 'order = ["integ"]'), "paper.toml: experiment.order = ['integ']: must list every component"),
    ],
)
def test_single_mistakes(folder, edit, expected):
    with pytest.raises(ScenarioFormatError) as info:
        load_scenario(write(folder, GOOD.replace(*edit)))
    assert any(line.startswith(expected) for line in str(info.value).splitlines()), str(info.value)


def test_toml_syntax_and_missing_sections(folder):
    with pytest.raises(ScenarioFormatError, match="paper.toml: not valid TOML"):
        parse_scenario("[scenario\n", folder / "paper.toml")
    with pytest.raises(ScenarioFormatError) as info:
        parse_scenario('[scenario]\nname = "x"\n', folder / "paper.toml")
    assert [p.key for p in info.value.problems] == ["components", "experiment"]


def test_unknown_fmu_variables_surface_from_system_validation(folder):
    sc = load_scenario(write(folder, GOOD.replace('source = "gain.y"', 'source = "gain.yy"')))
    with pytest.raises(SystemConsistencyError) as info:
        sc.system().validate()
    assert [p.path for p in info.value.problems] == ["connections[1].source"]


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ScenarioFormatError, match="nope.toml"):
        load_scenario(tmp_path / "nope.toml")


def test_with_experiment_takes_the_algorithm_enum_only(folder):
    from ehss_fmi.master import DefinitionError

    scenario = load_scenario(write(folder, GOOD))
    assert scenario.with_experiment(algorithm=Algorithm.JACOBI).experiment.algorithm is Algorithm.JACOBI
    with pytest.raises(DefinitionError, match=r"algorithm = 'jacobi': must be an ehss_fmi.master.Algorithm, "
                                              r"one of Algorithm.GAUSS_SEIDEL, .*\(Algorithm.JACOBI is 'jacobi'\)"):
        scenario.with_experiment(algorithm="jacobi")
