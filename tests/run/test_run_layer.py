"""run_scenario: recorded values consistent at each communication point, files, logs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ehss_fmi.physics.parameters import PlantParameters
from ehss_fmi.physics.plant import valve_flow
from ehss_fmi.run import prepare_fmus, run_scenario
from ehss_fmi.scenario import load_scenario

from run_helpers import scenario_copy, run_cli


def short(text: str) -> str:
    return text.replace("stop = 1.5", "stop = 0.05")


def test_recorded_feedthrough_output_matches_the_current_of_the_same_point(project_fmus, tmp_path):
    """Q_L depends directly on u: recorded at t_n it must be eq. 3 with u(t_n), P_L(t_n)."""
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short))
    result = run_scenario(scenario, None, build=False).result
    p = PlantParameters(m=200.0)
    expected = [valve_flow(p, p.K_v * u, P_L) for u, P_L in zip(result["controller.u"], result["plant.P_L"])]
    # exact: the FMU evaluates the same function of the same two doubles
    assert np.array_equal(result["plant.Q_L"], np.array(expected))


def test_run_writes_results_summary_and_figures(project_fmus, tmp_path):
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short))
    out = tmp_path / "out"
    outputs = run_scenario(scenario, out, build=False)
    header = (out / "results.csv").read_text().splitlines()[0]
    assert header.split(",")[:3] == ['"time"', '"plant.x"', '"plant.v"']
    data = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
    assert np.array_equal(data["time"], outputs.result["time"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "paper_step_200kg"
    assert summary["outcome"]["completed"] is True and summary["outcome"]["steps"] == 500
    assert summary["metrics"]["max_abs_u"] == pytest.approx(float(np.max(np.abs(outputs.result["controller.u"]))))
    for stem in ("s", "x1", "x", "phase", "P_L", "F_L", "u", "overview", "position"):
        assert (out / "figures" / f"{stem}.png").stat().st_size > 1000
    assert not list(out.rglob(".*.tmp"))  # no temporary files left behind


def test_rejected_parameter_is_attributed_to_its_own_component(project_fmus, tmp_path):
    """FMPy's log proxy keeps one logger per process: messages must still reach the
    instance that sent them (the plant's rejection was once logged as the reference's)."""
    done = run_cli("run", str(scenario_copy(tmp_path, "paper_step_200kg", project_fmus,
                                            lambda t: t.replace("m = 200.0", "m = -1.0"))),
                   "--out", str(tmp_path / "out"))
    assert done.returncode == 1
    assert "component 'plant'" in done.stderr
    assert "EhssPlant: invalid parameter m = -1.0" in done.stderr
    assert "reference: [error]" not in done.stderr


def test_vendor_fmu_with_a_project_name_is_never_rebuilt(project_fmus, tmp_path):
    """prepare_fmus rebuilds only FMUs that are missing or carry our (stale) build record."""
    import shutil
    import zipfile

    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for name in ("SmcController.fmu", "Reference.fmu"):
        shutil.copy(project_fmus / name, fmus / name)
    with zipfile.ZipFile(project_fmus / "EhssPlant.fmu") as src, zipfile.ZipFile(fmus / "EhssPlant.fmu", "w") as dst:
        for item in src.infolist():
            if not item.filename.endswith("ehss_build.json"):
                dst.writestr(item, src.read(item.filename))
    vendor_bytes = (fmus / "EhssPlant.fmu").read_bytes()
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", fmus))
    assert prepare_fmus(scenario) == []
    assert (fmus / "EhssPlant.fmu").read_bytes() == vendor_bytes
    (fmus / "Reference.fmu").unlink()
    assert prepare_fmus(scenario) == [fmus / "Reference.fmu"]


def test_fmi3_plant_swapped_in_by_editing_the_scenario_only(project_fmus, tmp_path):
    """scenarios/paper_step_200kg_fmi3_plant.toml differs from the FMI 2.0 scenario only in
    the plant's fmu path; both plants integrate with the same PlantIntegrator, so the
    results agree to the integrator's round-off (measured: identical)."""
    fmi2 = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short))
    fmi3 = load_scenario(scenario_copy(tmp_path, "paper_step_200kg_fmi3_plant", project_fmus, short))
    assert str(fmi3.component("plant").fmu_path).endswith("fmi3/EhssPlant.fmu")
    a = run_scenario(fmi2, None, build=False).result
    b = run_scenario(fmi3, None, build=False).result
    assert np.array_equal(a["time"], b["time"])
    for name in ("plant.x", "plant.P_L", "controller.u"):
        scale = np.max(np.abs(a[name]))
        assert np.max(np.abs(a[name] - b[name])) <= 1e-12 * scale, name


def test_result_works_with_fmpy_plot_result(project_fmus, tmp_path):
    """fmpy.util.plot_result draws with create_plotly_figure; our structured result
    (``time`` first, ``component.variable`` columns) goes in unchanged. (plot_result
    itself then shows the figure or writes an image, which needs a browser here.)"""
    pytest.importorskip("plotly", reason="plotly (test extra) draws fmpy's result plots")
    from fmpy.util import create_plotly_figure

    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short))
    result = run_scenario(scenario, None, build=False).result
    figure = create_plotly_figure(result, names=["plant.x", "controller.u"])
    assert [trace.name for trace in figure.data] == ["plant.x", "controller.u"]
    assert np.array_equal(np.asarray(figure.data[0].x), result["time"])
    assert np.array_equal(np.asarray(figure.data[0].y), result["plant.x"])


def test_variable_step_mode_with_the_project_fmus_approaches_the_continuous_loop(project_fmus, tmp_path):
    """VARIABLE_STEP (step doubling, rollback through FMU state) with the real FMUs: the
    controller is then updated inside each communication step, so the co-simulation comes
    closer to the continuous closed loop (EhssClosedLoop under CVode) than the fixed
    1e-4 s run (measured to 0.3 s: 1.1e-7 m against 8.6e-7 m)."""
    import fmpy

    from ehss_fmi.master import Algorithm, StepControl

    stop = 0.1
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus,
                                           lambda t: t.replace("stop = 1.5", f"stop = {stop}")))
    continuous = fmpy.simulate_fmu(str(project_fmus / "fmi3" / "EhssClosedLoop.fmu"),
                                   fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
                                   stop_time=stop, output_interval=1e-4,
                                   start_values={"m": 200.0, "acceleration_source": 0}, output=["x"])
    fixed = run_scenario(scenario, None, build=False)
    variable = run_scenario(scenario.with_experiment(
        algorithm=Algorithm.VARIABLE_STEP,
        step_control=StepControl(rel_tolerance=1e-3, abs_tolerance=1e-9)), None, build=False)
    assert np.array_equal(variable.result["time"], fixed.result["time"])  # same output grid
    n = len(fixed.result)
    error_fixed = np.max(np.abs(fixed.result["plant.x"] - continuous["x"][:n]))
    error_variable = np.max(np.abs(variable.result["plant.x"] - continuous["x"][:n]))
    assert error_variable < 0.5 * error_fixed, (error_variable, error_fixed)
    assert variable.outcome.rejected_steps > 0  # the error control did act


def test_an_output_variable_the_fmu_lacks_is_located_in_the_scenario(project_fmus, tmp_path):
    from ehss_fmi.scenario import ScenarioFormatError

    path = scenario_copy(tmp_path, "paper_step_200kg", project_fmus,
                         edit=lambda t: t.replace('"controller.u_o", ', '"controller.u_oo", '))
    with pytest.raises(ScenarioFormatError) as info:
        load_scenario(path).role_bindings()
    assert str(info.value) == ('paper_step_200kg.toml: output.variables[7] = "controller.u_oo": '
                               "component 'controller' has no variable 'u_oo'")
