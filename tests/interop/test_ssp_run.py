"""ehss-fmi run SYSTEM.ssp: same results as the scenario the archive came from.

Why bit-identical is the right requirement: the archive carries the very FMU files
(our master runs the native loader's forwarding in a Python host, so the same Python
code executes), the parameter values are written with ``repr`` (the shortest decimal
string that reads back as the same IEEE double), the start/stop/step travel the same
way, and the master is deterministic. Any difference would be a bug, not round-off.
"""
from __future__ import annotations

import re
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from ehss_fmi.cli import main
from ehss_fmi.master import Algorithm, Connection
from ehss_fmi.run import run_scenario
from ehss_fmi.ssp import SSD_NAME, export_ssp, open_ssp, run_ssp


def _assert_identical(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype.names == b.dtype.names
    for name in a.dtype.names:
        assert np.array_equal(a[name], b[name]), name


def test_ssp_run_is_bit_identical_to_the_scenario(step_scenario, step_ssp, tmp_path):
    direct = run_scenario(step_scenario, None, figures=False, build=False)
    via_ssp = run_ssp(step_ssp, tmp_path / "out", figures=False)
    assert len(direct.result) == 501
    _assert_identical(direct.result, via_ssp.result)
    assert via_ssp.summary["source"] == str(step_ssp)
    assert via_ssp.summary["experiment"]["algorithm"] == "jacobi"
    # the [roles] travel in the ehss-fmi annotation: the same metrics, bit for bit
    assert via_ssp.scenario.roles == step_scenario.roles and len(step_scenario.roles) == 10
    assert via_ssp.summary["metrics"] == direct.summary["metrics"]
    assert via_ssp.summary["metrics_missing_roles"] == {}
    assert (tmp_path / "out" / "results.csv").is_file()
    # the run is not trivial: the load moved and the controller acted
    assert 3e-4 < float(np.max(direct.result["plant.x"])) < 1e-3
    assert float(np.max(direct.result["plant.P_L"])) > 3e4


def test_conversions_gauss_seidel_and_output_interval_round_trip(scenario_dir, tmp_path):
    from ehss_fmi.scenario import load_scenario

    scen = load_scenario(scenario_dir / "paper_step_200kg_pid.toml").with_experiment(
        stop=0.02, algorithm=Algorithm.GAUSS_SEIDEL, order=("reference", "controller", "plant"))
    conns = tuple(Connection(c.source, c.target, 2.0, 1e-5) if str(c.target) == "controller.x" else c
                  for c in scen.connections)
    scen = replace(scen, connections=conns, output=replace(scen.output, interval=5e-4))
    ssp = export_ssp(scen, tmp_path / "pid.ssp", build=False)
    direct = run_scenario(scen, None, figures=False, build=False)
    via_ssp = run_ssp(ssp, None, figures=False)
    assert len(direct.result) == 41
    _assert_identical(direct.result, via_ssp.result)
    # the conversion did act: the measured position is 2 x + 1e-5
    plain = run_scenario(replace(scen, connections=load_scenario(
        scenario_dir / "paper_step_200kg_pid.toml").connections), None, figures=False, build=False)
    assert not np.array_equal(plain.result["plant.x"], direct.result["plant.x"])


def _rewrite(src: Path, dest: Path, edit) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == SSD_NAME:
                data = edit(data.decode()).encode()
            zout.writestr(info, data)
    return dest


def test_foreign_style_archive_inline_and_system_bindings_default_outputs(step_ssp, step_scenario, tmp_path):
    """No ehss annotation, parameters inline and at system level: as another tool writes it.
    The controller's bare names are bound on the system with ``prefix="controller."``, which
    SSP prepends to every name (SSP 1.0, ParameterBinding/@prefix)."""
    with zipfile.ZipFile(step_ssp) as zf:
        ssv_plant = zf.read("resources/plant.ssv").decode().split("?>", 1)[1]
        ssv_ctrl = zf.read("resources/controller.ssv").decode().split("?>", 1)[1]
        ssv_ref = zf.read("resources/reference.ssv").decode().split("?>", 1)[1]

    def edit(ssd: str) -> str:
        ssd = re.sub(r"<ssd:Annotations>.*?</ssd:Annotations>", "", ssd, flags=re.S)
        ssd = ssd.replace('<ssd:ParameterBinding type="application/x-ssp-parameter-set" source="resources/plant.ssv"/>',
                          f"<ssd:ParameterBinding><ssd:ParameterValues>{ssv_plant}</ssd:ParameterValues></ssd:ParameterBinding>")
        ssd = re.sub(r'(<ssd:Component name="controller".*?)<ssd:ParameterBindings>.*?</ssd:ParameterBindings>', r"\1", ssd, flags=re.S)
        # the reference's parameters move to a system-level binding with qualified names
        ssd = re.sub(r'(<ssd:Component name="reference".*?)<ssd:ParameterBindings>.*?</ssd:ParameterBindings>', r"\1", ssd, flags=re.S)
        sys_ssv = ssv_ref.replace('<ssv:Parameter name="', '<ssv:Parameter name="reference.')
        ssd = ssd.replace("<ssd:Elements>", "<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>"
                          f"{sys_ssv}</ssd:ParameterValues></ssd:ParameterBinding>"
                          f'<ssd:ParameterBinding prefix="controller."><ssd:ParameterValues>{ssv_ctrl}'
                          "</ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"
                          "<ssd:Elements>", 1)
        return ssd

    foreign = _rewrite(step_ssp, tmp_path / "foreign.ssp", edit)
    with open_ssp(foreign) as system:
        assert system.settings.step is None
        assert dict(system.component("reference").parameters)["profile"] == 0
        assert dict(system.component("controller").parameters)["m_n"] == 135.0
        default = [str(r) for r in system.default_outputs()]
    assert default[:3] == ["plant.x", "plant.v", "plant.a"] and "controller.u" in default
    # no step in the archive: the FMUs' DefaultExperiment stepSize (1e-4 s) is used
    via = run_ssp(foreign, None, figures=False, algorithm=Algorithm.JACOBI)
    assert via.result.dtype.names[1:] == tuple(default)
    direct = run_scenario(step_scenario, None, figures=False, build=False)
    for name in ("plant.x", "plant.P_L", "controller.u"):
        assert np.array_equal(via.result[name], direct.result[name]), name


def test_recorded_outputs_can_be_overridden(step_ssp):
    out = run_ssp(step_ssp, None, figures=False, variables=["plant.P_L", "reference.x_ref"])
    # the variables asked for, then those the archive's [roles] and plots need
    names = out.result.dtype.names
    assert names[:3] == ("time", "plant.P_L", "reference.x_ref")
    assert set(names[3:]) == {str(v) for v in out.scenario.roles.values()} - {"plant.P_L", "reference.x_ref"}
    assert len(names) == len(set(names))
    assert float(out.result["reference.x_ref"][-1]) == 1e-3


def test_run_command_reports_errors(tmp_path, capsys):
    bad = tmp_path / "bad.ssp"
    bad.write_bytes(b"not a zip")
    assert main(["run", str(bad), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "not a zip" in err
