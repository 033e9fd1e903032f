"""Built FMUs in native hosts: the loader on the builder's output, and ecos runs.

ecos prints "%f" (6 decimals), so a printed value is within 0.5e-6 of the double ecos
computed. For P_L (~3.5e4 Pa) that resolves 1e-11 relative; for x (~3e-4 m) only 2e-3,
so x is also checked through quantities it drives (P_L, v) and not just by itself.
"""
from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi.fmu.build import Model, is_stale, read_build_info
from ehss_fmi.fmu.native import MANIFEST_NAME, find_c_compiler, install_native_loader
from ehss_fmi.run import run_scenario
from ehss_fmi.ssp import export_ssp, run_ssp
from interop_helpers import ECOS_PRINT_TOL, ecos_like_loop, find_ecos, run_ecos

ECOS = find_ecos()
needs_ecos = pytest.mark.skipif(
    ECOS is None, reason="ecos not on PATH and EHSS_FMI_ECOS not set "
    "(bash tests/native/setup_ecos.sh VENV: apt-get install libtbb12, pip install ecospy==0.7.2)")
needs_cc = pytest.mark.skipif(find_c_compiler() is None, reason="no C compiler: the native loader cannot be built")


@pytest.fixture(scope="module")
def wrapped_dir(tmp_path_factory, fmu_dir) -> Path:
    """The builder's FMUs with the native loader installed (what build_fmu should produce)."""
    if find_c_compiler() is None:
        pytest.skip("no C compiler")
    from ehss_fmi.fmu.native import compile_loader_bytes

    out = tmp_path_factory.mktemp("wrapped")
    loader = compile_loader_bytes()
    for model in Model:
        dest = out / model.filename
        shutil.copy2(fmu_dir / model.filename, dest)
        install_native_loader(dest, loader=loader)
    return out


@needs_cc
def test_loader_keeps_model_description_build_record_and_freshness(wrapped_dir, fmu_dir):
    for model in Model:
        built, wrapped = fmu_dir / model.filename, wrapped_dir / model.filename
        with zipfile.ZipFile(built) as a, zipfile.ZipFile(wrapped) as b:
            assert a.read("modelDescription.xml") == b.read("modelDescription.xml")
            assert MANIFEST_NAME in b.namelist()
        assert read_build_info(wrapped) == read_build_info(built)
        assert not is_stale(wrapped)  # ensure_built / prepare_fmus will not rebuild it


@needs_cc
def test_loader_changes_nothing_in_a_python_host(wrapped_dir, step_scenario):
    stock = run_scenario(step_scenario.with_experiment(stop=0.01), None, figures=False, build=False)
    scen = step_scenario.with_experiment(stop=0.01)
    for comp in scen.components:
        scen = scen.with_component(comp.name, fmu=wrapped_dir / Path(comp.fmu_path).name)
    wrapped = run_scenario(scen, None, figures=False, build=False)
    for name in stock.result.dtype.names:
        assert np.array_equal(stock.result[name], wrapped.result[name]), name


def _wrapped(scenario, wrapped_dir: Path):
    for comp in scenario.components:
        scenario = scenario.with_component(comp.name, fmu=wrapped_dir / Path(comp.fmu_path).name)
    return scenario


@needs_ecos
@needs_cc
def test_reference_fmu_alone_in_ecos(wrapped_dir, tmp_path):
    """No SSP: ecos runs the FMU file with its default parameters (1 mm step at t = 0)."""
    cols = run_ecos(ECOS, wrapped_dir / "Reference.fmu", 1e-3, 0.02, tmp_path)
    assert len(cols["time"]) == 20
    assert np.all(cols["instance.x_ref"] == 0.001)
    for name in ("v_ref", "a_ref", "j_ref"):
        assert np.all(cols[f"instance.{name}"] == 0.0)


@needs_ecos
@needs_cc
def test_plant_with_constant_current_in_ecos(wrapped_dir, tmp_path, scenario_dir):
    """The plant alone, u = 10 mA held (set through an SSP parameter set), 20 ms."""
    from ehss_fmi.scenario import parse_scenario

    toml = f"""
[scenario]
name = "plant_const_u"
[components.plant]
fmu = "{wrapped_dir / 'EhssPlant.fmu'}"
parameters = {{ u = 0.01, m = 75.0 }}
[experiment]
stop = 0.02
communication_step = 1e-4
algorithm = "jacobi"
[output]
variables = ["plant.x", "plant.v", "plant.P_L", "plant.Q_L"]
"""
    scen = parse_scenario(toml, tmp_path / "plant.toml")
    ssp = export_ssp(scen, tmp_path / "plant.ssp", build=False)
    ours = run_ssp(ssp, None, figures=False).result
    cols = run_ecos(ECOS, ssp, 1e-4, 0.02, tmp_path / "ecos", "--parameterSet", "plant_const_u")
    # ecos accumulates t += h and steps while t < stop: 200 additions of 1e-4 stay below
    # 0.02, so it takes one more step and logs t_0 .. t_200 here (t_0 .. t_499 at 0.05 s)
    n = min(len(cols["time"]), len(ours))
    assert len(cols["time"]) in (200, 201) and len(ours) == 201
    assert np.max(np.abs(cols["time"][:n] - ours["time"][:n])) < 1e-15
    assert np.all(cols["plant.u"] == 0.01) and np.all(cols["plant.m"] == 75.0)
    # the plant has no direct feedthrough and nothing is connected: ecos and our master
    # make the same calls, so they agree to ecos's printing precision
    for name in ("x", "v", "P_L", "Q_L"):
        assert np.max(np.abs(cols[f"plant.{name}"] - ours[f"plant.{name}"][:n])) <= ECOS_PRINT_TOL, name
    assert float(np.max(ours["plant.P_L"])) > 5e4  # a real response (peak 6.9e4 Pa), not zeros


@needs_ecos
@needs_cc
def test_whole_system_ssp_in_ecos(wrapped_dir, step_scenario, tmp_path):
    """paper_step_200kg, 0.05 s at 1e-4 s (500 steps), as an SSP archive in ecos.

    ecos 0.7.2 steps all FMUs, then reads every connected output and only then writes
    every input: the controller's u (direct feedthrough) reaches the plant one step
    late, unlike our master. So ecos is compared (1) with that algorithm written out
    with FMPy: agreement to the printed digits, and (2) with our master: the delay's
    effect, measured and bounded.
    """
    # ecos 0.7.2 registers no FMI 2.0 Enumeration variables: it ignores the bindings of
    # smoothing, acceleration_source and profile (with a warning, checked below), so they
    # are set to the FMUs' defaults here (the scenario's acceleration_source = 0 is not)
    enums = {"smoothing": 0, "acceleration_source": 1}
    scen = _wrapped(step_scenario, wrapped_dir).with_component("controller", parameters=enums)
    ssp = export_ssp(scen, tmp_path / "step.ssp", build=False)
    names = ["plant.x", "plant.v", "plant.P_L", "controller.u", "plant.u", "reference.x_ref"]
    cols = run_ecos(ECOS, ssp, 1e-4, 0.05, tmp_path / "ecos", "--parameterSet", scen.name)
    log = (tmp_path / "ecos" / "ecos-output.txt").read_text()
    for name, comp in (("profile", "reference"), ("smoothing", "controller"),
                       ("acceleration_source", "controller")):
        assert f"No variable named '{name}' of type int registered for instance '{comp}'" in log
    like = ecos_like_loop(scen, names)
    assert len(cols["time"]) == len(like) == 500  # t_0 .. t_499: ecos logs before each step
    assert np.max(np.abs(like[:, 0] - cols["time"])) < 1e-15
    for j, name in enumerate(names):
        assert np.max(np.abs(like[:, j + 1] - cols[name])) <= ECOS_PRINT_TOL, name
    # the parameter sets were applied (plant m = 200, controller m_n = 135 are defaults;
    # the reference's amplitude 1e-3 is too), and the delay is visible at t_1:
    assert cols["plant.u"][1] == cols["controller.u"][0] != cols["controller.u"][1]
    # (2) against our master (no delay): same response, shifted by the delay
    ours = run_ssp(ssp, None, figures=False, variables=names).result
    p_ours, p_ecos = ours["plant.P_L"][:500], cols["plant.P_L"]
    rel = np.max(np.abs(p_ours - p_ecos)) / np.max(np.abs(p_ours))
    assert 1e-3 < rel < 3e-2, rel  # measured 6.7e-3 at 0.05 s (acceleration_source = 1)
    assert np.max(np.abs(ours["plant.x"][:500] - cols["plant.x"])) < 5e-6  # measured 1.7e-6 m of 2.8e-4 m
    # (3) our master configured like ecos (Algorithm.JACOBI_DELAYED): the printed digits
    from ehss_fmi.master import Algorithm

    delayed = run_ssp(ssp, None, figures=False, variables=names, algorithm=Algorithm.JACOBI_DELAYED).result
    for name in names:
        assert np.max(np.abs(delayed[name][:500] - cols[name])) <= ECOS_PRINT_TOL, name
