"""Signal roles: the [roles] table drives metrics, figures and the CLI's metric lines;
bad roles and plots are refused before the run with file, key and value."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ehss_fmi.metrics import response_metrics
from ehss_fmi.roles import Role
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import ScenarioFormatError, load_scenario

from run_helpers import run_cli, scenario_copy


def short(text: str) -> str:
    return text.replace("stop = 1.5", "stop = 0.05")


def test_roles_feed_the_metrics_with_the_numbers_of_the_columns(project_fmus, tmp_path):
    """Metrics by role are response_metrics of the recorded columns, bit for bit."""
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short))
    assert scenario.roles[Role.CURRENT].name == "u"
    out = run_scenario(scenario, None, build=False)
    r = out.result
    expected = response_metrics(r["time"], r["plant.x"], r["reference.x_ref"], r["controller.u"],
                                r["plant.P_L"], r["plant.F_L"], r["controller.s"]).to_dict()
    assert out.summary["metrics"] == expected
    assert out.summary["metrics_missing_roles"] == {} and out.summary["panels_missing_roles"] == {}
    assert out.summary["roles"]["current"] == {"variable": "controller.u", "unit": "A", "si_unit": "A"}
    assert out.signals[Role.POSITION] is not r["plant.x"] and np.array_equal(out.signals[Role.POSITION], r["plant.x"])


def test_unmapped_roles_are_named_in_summary_and_cli(project_fmus, tmp_path):
    """The PID maps no switching function: reaching_time and the s panel say so."""
    path = scenario_copy(tmp_path, "paper_step_200kg_pid", project_fmus, short)
    out = tmp_path / "out"
    done = run_cli("run", str(path), "--out", str(out))
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metrics"]["reaching_time"] is None
    assert summary["metrics_missing_roles"] == {"reaching_time": ["switching_function"]}
    assert summary["panels_missing_roles"] == {"s": ["switching_function"]}
    assert not (out / "figures" / "s.png").exists() and (out / "figures" / "x1.png").exists()
    lines = {line.split()[0]: line.split(None, 1)[1] for line in done.stdout.splitlines()
             if line.startswith("  ")}
    assert lines["reaching_time"] == "not computed: no role switching_function in [roles]"
    # units and 4 significant digits, from the summary's SI numbers
    assert lines["max_abs_u"] == f"{summary['metrics']['max_abs_u'] * 1e3:.4g} mA"
    assert lines["settling_time"].endswith(" s") or lines["settling_time"] == "undefined"
    assert lines["max_abs_P_L"] == f"{summary['metrics']['max_abs_P_L'] * 1e-3:.4g} kPa"


@pytest.mark.parametrize("edit, expected", [
    (lambda t: t.replace('position = "plant.x"', 'position = "plant.xx"'),
     "paper_step_200kg.toml: roles.position = \"plant.xx\": component 'plant' has no variable 'xx'"),
    (lambda t: t.replace('load_pressure = "plant.P_L"', 'load_pressure = "plant.x"'),
     "paper_step_200kg.toml: roles.load_pressure = \"plant.x\": plant.x is in m: dimensions differ: m is m, "
     "Pa is kg.m-1.s-2 (the role load_pressure is in Pa)"),
    (lambda t: t.replace('y = ["plant.x", "reference.x_ref"]', 'y = ["plant.x", "reference.x_rf"]'),
     "paper_step_200kg.toml: plots[0].y[1] = \"reference.x_rf\": component 'reference' has no variable 'x_rf'"),
    (lambda t: t.replace('x = "time"', 'x = "plant.nope"'),
     "paper_step_200kg.toml: plots[0].x = \"plant.nope\": component 'plant' has no variable 'nope'"),
])
def test_bad_roles_and_plots_are_refused_before_the_run(project_fmus, tmp_path, edit, expected):
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, edit))
    with pytest.raises(ScenarioFormatError) as error:
        run_scenario(scenario, tmp_path / "out", build=False)
    assert str(error.value) == expected
    assert not (tmp_path / "out" / "results.csv").exists()


def test_role_and_plot_variables_are_recorded(project_fmus, tmp_path):
    """A role or plot variable not in [output] is recorded anyway (after the listed ones)."""
    def edit(text: str) -> str:
        text = text.replace('variables = ["plant.x", "plant.v",', 'variables = ["plant.v",')
        return short(text).replace('y = ["plant.x", "reference.x_ref"]', 'y = ["plant.x", "controller.lambda"]')
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, edit))
    names = [str(v) for v in scenario.recorded_variables()]
    assert names[-2:] == ["plant.x", "controller.lambda"] and names.count("plant.x") == 1
    out = run_scenario(scenario, tmp_path / "out", build=False)
    assert "plant.x" in out.result.dtype.names and out.summary["metrics"]["steady_state_error"] > 0.0
    assert (tmp_path / "out" / "figures" / "position.png").stat().st_size > 1000


def test_a_result_only_on_disk_says_why_it_has_no_metrics(project_fmus, tmp_path, monkeypatch):
    """A result larger than the recorder's memory is streamed to results.csv only: the
    summary says why no metric was computed (never a silent null)."""
    import ehss_fmi.master.observers as observers

    monkeypatch.setattr(observers, "DEFAULT_MEMORY_LIMIT", 1000)  # bytes: 500 rows do not fit
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short))
    out = run_scenario(scenario, tmp_path / "out", build=False)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["metrics_not_computed"] == (
        "the result (501 rows) is larger than the recorder's memory limit: it is in results.csv only")
    assert set(summary["metrics"].values()) == {None} and out.summary == summary
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(rows) == 502  # header + t = 0, 1e-4, ..., 0.05 s
    from ehss_fmi.cli import _metrics_text
    assert _metrics_text(summary) == "  metrics not computed: " + summary["metrics_not_computed"]


def test_a_system_without_roles_gets_one_metrics_line_not_one_per_metric():
    """A scenario of other FMUs with no [roles] (docs/master.md, the units example): the
    CLI says once that no metric can be computed; with some roles mapped, each metric
    still names the roles it lacks."""
    from ehss_fmi.cli import _metrics_text

    missing = {"reaching_time": ["switching_function"], "settling_time": ["position", "reference"]}
    bare = {"metrics": dict.fromkeys(missing), "metrics_missing_roles": missing, "roles": {}}
    assert _metrics_text(bare).splitlines() == [
        '  metrics not computed: the scenario maps no signal roles ([roles]: position, reference, '
        'current, ...; docs/master.md, "Signal roles")']
    partly = {**bare, "roles": {"position": {"variable": "plant.x", "unit": "m", "si_unit": "m"}}}
    assert _metrics_text(partly).splitlines() == [
        "  reaching_time        not computed: no role switching_function in [roles]",
        "  settling_time        not computed: no role position, reference in [roles]"]
