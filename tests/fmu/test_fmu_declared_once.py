"""Issue 10 item 5: every model is declared once (fmu/models.py); the FMI 2.0 and 3.0
bindings generate their descriptions from that declaration and declare nothing of their own."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest
from fmpy import read_model_description

from ehss_fmi.fmu import build3, facades, facades3, models, units
from ehss_fmi.fmu.build import Model

FMU_SOURCES = Path(models.__file__).resolve().parent
TYPES = {"Real": "Float64", "Integer": "Int32"}


@pytest.fixture(scope="module")
def plant3(tmp_path_factory):
    """The FMI 3.0 plant (validated by the FMI 3 tests; not again here)."""
    return build3.build_fmu3("EhssPlant", tmp_path_factory.mktemp("plant3"), check=False)


def _float(value):
    return None if value is None else float(value)


def test_fmi2_and_fmi3_plant_describe_every_shared_variable_identically(fmus, plant3):
    md2 = {v.name: v for v in read_model_description(str(fmus[Model.PLANT])).modelVariables}
    md3 = {v.name: v for v in read_model_description(str(plant3)).modelVariables}
    declared = {v.name: v for v in models.PLANT.variables}
    # FMI 2.0: the declaration without its model-exchange local; FMI 3.0: all of it,
    # plus time and the four state derivatives.
    assert set(md2) == {n for n, v in declared.items() if v.causality.name != "local"}
    assert set(md3) == set(declared) | {"time"} | {f"der({s.name})" for s in models.PLANT.states}
    for name, v2 in md2.items():
        v3, var = md3[name], declared[name]
        assert v2.causality == v3.causality == var.causality.value, name
        assert TYPES[v2.type] == v3.type == ("Int32" if var.integer else "Float64"), name
        assert v2.unit == v3.unit == var.unit, name
        assert _float(v2.min) == _float(v3.min) == var.min, name
        assert _float(v2.max) == _float(v3.max) == var.max, name
        assert _float(v2.start) == _float(v3.start) == (None if var.causality.name == "output"
                                                        else var.start), name
        assert v2.description == var.description, name
        assert v3.description in (var.description, var.description + " (continuous state)")


def test_the_bindings_use_the_declaration_itself():
    for cls in facades.SLAVES:
        spec = cls.SPEC
        assert cls.VARIABLES == tuple(v for v in spec.variables if v.causality.name != "local")
        assert all(a is b for a, b in zip(cls.VARIABLES, (v for v in spec.variables
                                                            if v.causality.name != "local")))
    for cls in facades3.MODELS:
        declared = [var for var, kind, _ in cls.VARIABLES if kind != "derivative"]
        assert all(a is b for a, b in zip(declared, cls.SPEC.variables))
        assert len(declared) == len(cls.SPEC.variables)
    assert facades.EhssPlant.SPEC is facades3.EhssPlant.SPEC is models.PLANT


def _string_constants(path: Path) -> set:
    return {node.value for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Constant) and isinstance(node.value, str)}


def test_no_binding_or_builder_names_a_model_variable():
    """Variable names, units and descriptions are written in models.py (and the shared
    parameter table interface.py) only: the bindings and builders hold none of them."""
    # (the unit "s" of FMI 3.0's time is also the name of the switching function)
    declared = {v.name for spec in models.MODELS for v in spec.variables} - set(units.UNITS)
    texts = {v.description for spec in models.MODELS for v in spec.variables}
    for name in ("facades.py", "facades3.py", "build.py", "build3.py", "bundle.py"):
        strings = _string_constants(FMU_SOURCES / name)
        assert not strings & declared, (name, sorted(strings & declared))
        assert not strings & texts, (name, sorted(strings & texts))


def test_a_variable_declared_twice_is_refused():
    var = models.PLANT.variables[0]
    with pytest.raises(ValueError, match=r"EhssPlant: variables declared twice: \['u'\]"):
        dataclasses.replace(models.PLANT, variables=models.PLANT.variables + (var,))
    with pytest.raises(ValueError, match=r"depends on unknown 'nope'"):
        dataclasses.replace(models.PLANT, variables=models.PLANT.variables + (
            dataclasses.replace(var, name="w", depends_on=("nope",)),))


def test_the_builders_do_not_import_each_other():
    for name, other in (("build.py", "build3"), ("build3.py", "build")):
        tree = ast.parse((FMU_SOURCES / name).read_text())
        imported = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                imported.add(node.module or "")
                imported.update(a.name for a in node.names)
            elif isinstance(node, ast.Import):
                imported.update(a.name for a in node.names)
        assert other not in imported and f"ehss_fmi.fmu.{other}" not in imported, name
