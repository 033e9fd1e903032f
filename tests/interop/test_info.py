"""ehss-fmi info: any FMU's interface, capabilities and (for ours) requirements."""
from __future__ import annotations

import json
import re
import sys
import zipfile
from pathlib import Path

import pytest

from ehss_fmi.cli import main
from ehss_fmi.info import FmuInfoError, fmu_info, format_info

NATIVE_MODELS = Path(__file__).resolve().parents[1] / "native" / "models"


def _cli(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_our_fmi2_plant(fmu_dir, capsys):
    fmu = fmu_dir / "EhssPlant.fmu"
    info = fmu_info(fmu)
    assert info["fmiVersion"] == "2.0" and info["modelName"] == "EhssPlant"
    cs = info["interfaces"]["CoSimulation"]
    assert cs["needsExecutionTool"] is False and cs["canGetAndSetFMUstate"] is True
    assert cs["canSerializeFMUstate"] is True and cs["canHandleVariableCommunicationStepSize"] is True
    assert "ModelExchange" not in info["interfaces"]
    inputs = {v["name"]: v for v in info["inputs"]}
    assert (inputs["u"]["unit"], inputs["u"]["start"]) == ("A", "0.0")
    assert {v["name"]: v["unit"] for v in info["outputs"]}["P_L"] == "Pa"
    params = {v["name"]: v for v in info["parameters"]}
    assert (params["m"]["unit"], params["m"]["start"]) == ("kg", "200.0")
    from ehss_fmi.fmu.build import source_hash

    assert info["ehss_fmi"]["build"]["source_hash"] == source_hash()
    from ehss_fmi.fmu.native import find_c_compiler

    py = info["ehss_fmi"]["python"]
    # the builder installs the native-host loader wherever a C compiler is available
    assert py["native_loader"] is (find_c_compiler() is not None)
    code, out, _ = _cli(["info", str(fmu)], capsys)
    assert code == 0
    assert "CoSimulation (modelIdentifier EhssPlant): needsExecutionTool=false" in out
    assert re.search(r"^  m +Real +\[kg\] +start=200.0 +load mass m", out, re.M)
    # aligned columns, also past a long unit (m2.sqrt(m/kg)); no FMI 3.0 flag for FMI 2.0
    parameters = out.split("parameters (")[1].split("ehss-fmi build record")[0].splitlines()[1:]
    assert len({line.index("start=") for line in parameters}) == 1
    assert len({line.index("[") for line in parameters}) == 1
    assert "hasEventMode" not in out and "fixedInternalStepSize" not in out
    assert f"source_hash: {source_hash()}" in out
    assert ("native loader: NOT installed" in out) is (find_c_compiler() is None)
    code, out, _ = _cli(["info", "--json", str(fmu)], capsys)
    assert code == 0 and json.loads(out)["modelName"] == "EhssPlant"


def test_our_fmu_with_loader_states_python_requirements(fmu_dir, tmp_path, capsys):
    from ehss_fmi.fmu.native import find_c_compiler, install_native_loader

    if find_c_compiler() is None:
        pytest.skip("no C compiler")
    fmu = tmp_path / "SmcController.fmu"
    fmu.write_bytes((fmu_dir / "SmcController.fmu").read_bytes())
    install_native_loader(fmu)
    code, out, _ = _cli(["info", str(fmu)], capsys)
    v = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert code == 0 and "native loader: installed" in out
    assert f"CPython {v} as a shared library (libpython{v}.so.1.0)" in out


def test_our_fmi3_fmu(tmp_path, capsys):
    from ehss_fmi.fmu.build3 import build_fmi3

    plant = [p for p in build_fmi3(tmp_path) if p.stem == "EhssPlant"][0]
    info = fmu_info(plant)
    assert info["fmiVersion"].startswith("3.")
    assert info["ehss_fmi"]["build"] and info["ehss_fmi"]["python"]["native_loader"]
    text = format_info(info)
    assert "FMI 3" in text and "[m]" in text and "native loader: installed" in text


def test_foreign_fmu(tmp_path, capsys):
    """A PythonFMU FMU that is not ours: interface and capabilities, no build record."""
    from pythonfmu import FmuBuilder

    script = NATIVE_MODELS / "EhssNativeGain.py"
    try:
        fmu = Path(FmuBuilder.build_FMU(script, dest=tmp_path, needsExecutionTool=True))
    finally:
        sys.modules.pop(script.stem, None)
    info = fmu_info(fmu)
    assert info["ehss_fmi"] is None
    assert info["interfaces"]["CoSimulation"]["needsExecutionTool"] is True
    code, out, _ = _cli(["info", str(fmu)], capsys)
    assert code == 0 and "build record" not in out and "needsExecutionTool=true" in out


def test_errors(tmp_path, capsys):
    missing = tmp_path / "none.fmu"
    with pytest.raises(FmuInfoError, match="no such file"):
        fmu_info(missing)
    text = tmp_path / "text.fmu"
    text.write_text("hello")
    with pytest.raises(FmuInfoError, match=r"not an FMU \(not a zip archive\)"):
        fmu_info(text)
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("readme.txt", "x")
    with pytest.raises(FmuInfoError, match="no modelDescription.xml"):
        fmu_info(empty)
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(broken, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription")
    with pytest.raises(FmuInfoError, match="unreadable modelDescription.xml"):
        fmu_info(broken)
    code, _, err = _cli(["info", str(missing)], capsys)
    assert code == 1 and err.strip() == f"ehss-fmi info: error: {missing}: no such file"
