"""The FMI 3.0 FMUs: validation, model description, reproducibility, self-containment."""

from __future__ import annotations

import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from ehss_fmi.fmu import build3

MODELS = ("EhssPlant", "EhssClosedLoop")


@pytest.mark.parametrize("model", MODELS)
def test_validates_without_problems(fmi3_fmus, model):
    assert validate_fmu(str(fmi3_fmus[model])) == []


@pytest.mark.parametrize("model", MODELS)
def test_model_description_is_complete(fmi3_fmus, model):
    md = read_model_description(str(fmi3_fmus[model]))
    assert md.fmiVersion == "3.0"
    assert md.modelExchange is not None
    assert (md.coSimulation is not None) == (model == "EhssPlant")
    assert md.defaultExperiment is not None and md.defaultExperiment.stopTime
    units = {u.name for u in md.unitDefinitions}
    assert {"m", "m/s", "Pa", "N", "A", "kg", "s"} <= units
    for v in md.modelVariables:
        assert v.description, f"{v.name} has no description"
        if v.type == "Float64" and v.name not in ("profile",):
            assert v.unit is not None or v.name in ("rtol",), f"{v.name} has no unit"
    # four continuous states, in the documented order
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == ["x", "v", "P_L", "x_v_state"]
    assert md.numberOfContinuousStates == 4
    names = {v.name for v in md.modelVariables}
    plant = {"u", "F_ext", "x", "v", "a", "P_L", "F_L", "Q_L", "x_v", "m", "b", "Omega", "V_t",
             "C_tm", "k", "beta_e", "Cd_w_sqrt_rho", "P_s", "K_v", "tau_v", "x0", "v0",
             "P_L0", "x_v0"}
    closed = {"F_ext", "x", "v", "P_L", "F_L", "u", "s", "e", "e_dot", "x_ref", "m", "b",
              "lambda", "lambda_0", "m_n", "m_min", "m_max", "mu_0", "smoothing",
              "smoothing_gain", "u_max", "profile", "amplitude", "step_time", "duration",
              "transition", "n_breakpoints"} | {f"t_{i}" for i in range(1, 9)} \
        | {f"x_{i}" for i in range(1, 9)}
    assert (plant if model == "EhssPlant" else closed) <= names
    start = {v.name: v.start for v in md.modelVariables}
    assert float(start["m"]) == 200.0 and float(start["beta_e"]) == 700e6


def test_rebuild_gives_same_description_and_token(fmi3_fmus, tmp_path):
    again = build3.build_fmi3(tmp_path, check=False)
    for path in again:
        with zipfile.ZipFile(path) as a, zipfile.ZipFile(fmi3_fmus[path.stem]) as b:
            assert a.read("modelDescription.xml") == b.read("modelDescription.xml")
        assert path.read_bytes() == fmi3_fmus[path.stem].read_bytes()
    tokens = {read_model_description(str(p)).guid for p in again}
    assert len(tokens) == 2  # one per model


def test_bundle_has_hashed_core_and_no_installed_package(fmi3_fmus):
    pkg = build3.package_name(build3.source_hash())
    for path in fmi3_fmus.values():
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
        assert f"resources/{pkg}/fmu/facades3.py" in names
        assert f"resources/{pkg}/physics/plant.py" in names
        assert not any("ehss_fmi" in n for n in names)


def test_bundled_sources_import_only_stdlib_relative_and_pythonfmu3(fmi3_fmus):
    pkg = build3.package_name(build3.source_hash())
    allowed = set(sys.stdlib_module_names) | {"pythonfmu3", "__future__"}
    for path in fmi3_fmus.values():
        imports = build3.bundle_imports(path)
        assert any(name.endswith("facades3.py") for name in imports)
        for name, modules in imports.items():
            extra = set(modules) - allowed
            if name.endswith(".py") and "/" not in name[len("resources/"):]:
                extra -= {pkg}  # the entry script imports the bundled core by name
            assert not extra, f"{name} imports {sorted(extra)}"


def test_source_facades_import_only_stdlib_relative_and_pythonfmu3():
    import ast

    root = build3.default_source_root()
    allowed = set(sys.stdlib_module_names) | {"pythonfmu3", "__future__"}
    for name, path in build3.bundled_sources():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                mods = {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                mods = {node.module.split(".")[0]}
            else:
                continue
            assert mods <= allowed, f"{name} imports {mods - allowed}"
    assert (root / "fmu" / "facades3.py").is_file()
