"""SSP connectors of every FMI type, taken from the FMUs' model descriptions.

The FMUs are the C test kit's ``KitFeedthrough`` (FMI 2.0: Real, Integer, Boolean,
String, Enumeration) and ``KitFeedthrough3`` (FMI 3.0: Float32/64, (U)Int8..64, Boolean,
String, Binary, Enumeration, arrays, and a Clock), see tests/cfmus/README.md. The
expected SSP type of each variable is derived here from FMPy's reading of the model
description, independently of the exporter.
"""
from __future__ import annotations

import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from lxml import etree

from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import load_scenario
from ehss_fmi.ssp import NS_SSC, NS_SSD, NS_SSV, SSD_NAME, export_ssp, open_ssp, run_ssp, schema_errors
from omsimulator_check import check_archive

NS = {"ssd": NS_SSD, "ssc": NS_SSC, "ssv": NS_SSV}
SSP_TYPE = {"Real": "Real", "Float32": "Real", "Float64": "Real", "Boolean": "Boolean",
            "String": "String", "Binary": "Binary", "Enumeration": "Enumeration",
            **{t: "Integer" for t in ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
                                      "Int64", "UInt64")}}


@pytest.fixture(scope="module")
def typed(cfmu_kit, tmp_path_factory):
    """Two FMI 2.0 kit FMUs and one FMI 3.0: a's parameters of every FMI 2.0 type feed b's
    inputs of the same type; an Enumeration parameter given by its item name."""
    f2, f3 = cfmu_kit.feedthrough(2), cfmu_kit.feedthrough(3, clock=True)
    (option,) = [t for t in read_model_description(str(f2)).typeDefinitions if t.type == "Enumeration"]
    item = option.items[-1]
    folder = tmp_path_factory.mktemp("typed")
    connections = "".join(f'''
[[connections]]
source = "a.{t}_parameter_output"
target = "b.{t}_input"''' for t in ("Real", "Integer", "Boolean", "String", "Enumeration"))
    toml = folder / "typed.toml"
    toml.write_text(f'''
[scenario]
name = "typed"
[components.a]
fmu = "{f2}"
parameters = {{ Integer_parameter = 7, Enumeration_parameter = "{item.name}", Real_parameter = 0.25, Boolean_parameter = true, String_parameter = "hello world" }}
[components.b]
fmu = "{f2}"
[components.c]
fmu = "{f3}"
{connections}
[experiment]
stop = 0.01
communication_step = 1e-3
[output]
variables = ["b.Real_output", "b.Integer_output", "b.Boolean_output", "b.String_output", "b.Enumeration_output", "b.Real_integral", "c.Float64_integral"]
''', encoding="utf-8")
    scenario = load_scenario(toml)
    return scenario, export_ssp(scenario, folder / "typed.ssp", build=False), {"a": f2, "b": f2, "c": f3}, item


def _ssd(path):
    with zipfile.ZipFile(path) as zf:
        return etree.fromstring(zf.read(SSD_NAME)), {n: zf.read(n) for n in zf.namelist() if n.endswith(".ssv")}


def test_every_scalar_input_and_output_is_a_typed_connector(typed):
    scenario, ssp, fmus, item = typed
    root, _ = _ssd(ssp)
    for comp in ("a", "b", "c"):
        md = read_model_description(str(fmus[comp]))
        expected = {v.name: SSP_TYPE[v.type] for v in md.modelVariables
                    if v.causality in ("input", "output") and v.type != "Clock" and not v.dimensions}
        (el,) = root.findall(f"ssd:System/ssd:Elements/ssd:Component[@name='{comp}']", NS)
        found = {}
        for con in el.findall("ssd:Connectors/ssd:Connector", NS):
            if con.get("kind") in ("input", "output"):
                (typed_el,) = [t for t in con if etree.QName(t).namespace == NS_SSC]
                found[con.get("name")] = etree.QName(typed_el).localname
        assert found == expected, comp
    # FMI 3.0 covers the types FMI 2.0 lacks; the Clock and the arrays have no connector
    c = {con.get("name") for con in root.findall("ssd:System/ssd:Elements/ssd:Component[@name='c']"
                                                 "/ssd:Connectors/ssd:Connector", NS)}
    assert {"Binary_input", "UInt64_output", "Float32_input"} <= c
    assert not c & {"clock", "Float64_matrix_input", "Float64_vector_output"}


def test_enumerations_and_typed_parameters(typed):
    scenario, ssp, fmus, item = typed
    root, ssv = _ssd(ssp)
    assert schema_errors(etree.tostring(root), "ssd") == []
    md = read_model_description(str(fmus["a"]))
    (option,) = [t for t in md.typeDefinitions if t.type == "Enumeration"]
    (enum,) = root.findall("ssd:Enumerations/ssc:Enumeration", NS)
    assert enum.get("name") == option.name
    assert [(i.get("name"), int(i.get("value"))) for i in enum.findall("ssc:Item", NS)] == \
        [(i.name, int(i.value)) for i in option.items]
    con = root.find("ssd:System/ssd:Elements/ssd:Component[@name='a']/ssd:Connectors/"
                    "ssd:Connector[@name='Enumeration_parameter']", NS)
    assert con.get("kind") == "parameter" and con.find("ssc:Enumeration", NS).get("name") == option.name
    pset = etree.fromstring(ssv["resources/a.ssv"])
    assert schema_errors(ssv["resources/a.ssv"], "ssv") == []
    values = {p.get("name"): (etree.QName(p[0]).localname, p[0].get("value"))
              for p in pset.findall("ssv:Parameters/ssv:Parameter", NS)}
    # an Enumeration as its integer value: what OMSimulator and FMPy's SSP runner apply
    assert values == {"Integer_parameter": ("Integer", "7"), "Enumeration_parameter": ("Integer", str(item.value)),
                      "Real_parameter": ("Real", "0.25"), "Boolean_parameter": ("Boolean", "true"),
                      "String_parameter": ("String", "hello world")}


def test_omsimulator_accepts_all_but_string_and_binary_connectors(typed):
    _, ssp, _, _ = typed
    problems = check_archive(ssp).problems
    connectors = [p for p in problems if p.startswith("Failed to import connector ")]
    assert sorted({p.split(" with type ")[1] for p in connectors}) == ["'Binary'", "'String'"]
    # String in/out/parameter-out in a, b, c, a's String parameter; Binary in/out/parameter-out in c
    assert len(connectors) == 3 * 3 + 1 + 3
    # OMSimulator applies Real, Integer and Boolean parameters only
    assert [p for p in problems if p not in connectors] == [
        "a: parameter 'String_parameter': Unknown ParameterBinding-type"]


def test_typed_round_trip_is_bit_identical(typed):
    scenario, ssp, _, item = typed
    with open_ssp(ssp) as system:
        assert dict(system.component("a").parameters) == {
            "Integer_parameter": 7, "Enumeration_parameter": int(item.value), "Real_parameter": 0.25,
            "Boolean_parameter": True, "String_parameter": "hello world"}
    direct = run_scenario(scenario, None, figures=False, build=False)
    via = run_ssp(ssp, None, figures=False)
    assert direct.result.dtype.names == via.result.dtype.names
    for name in direct.result.dtype.names:
        assert np.array_equal(direct.result[name], via.result[name]), name
    last = via.result[-1]
    assert (last["b.Real_output"], last["b.Integer_output"], last["b.Boolean_output"],
            last["b.String_output"], last["b.Enumeration_output"]) == (0.25, 7, True, "hello world", int(item.value))
    assert via.result["b.Real_integral"][-1] == pytest.approx(0.25 * 0.01, rel=1e-12)


def test_declared_units_travel_and_convert_the_same(cfmu_kit, scenario_dir, fmu_dir, tmp_path):
    """A unit-less vendor FMU whose scenario declares mm: the connector carries the
    declared unit, SSP's unit conversion (m -> mm) replaces the master's, bit for bit,
    and the imported component declares the unit again."""
    plain = cfmu_kit.units(2, units={})  # a_in..d_in -> a_out..d_out, no units at all
    toml = tmp_path / "declared.toml"
    toml.write_text(f'''
[scenario]
name = "declared"
[components.reference]
fmu = "{fmu_dir / 'Reference.fmu'}"
parameters = {{ amplitude = 1.5e-3 }}
[components.vendor]
fmu = "{plain}"
units = {{ a_in = "mm", a_out = "mm" }}
[[connections]]
source = "reference.x_ref"
target = "vendor.a_in"
[experiment]
stop = 0.002
communication_step = 1e-3
[output]
variables = ["reference.x_ref", "vendor.a_out"]
''', encoding="utf-8")
    scenario = load_scenario(toml)
    ssp = export_ssp(scenario, tmp_path / "declared.ssp", build=False)
    root, _ = _ssd(ssp)
    units = {u.get("name"): dict(u.find("ssc:BaseUnit", NS).attrib) for u in root.findall("ssd:Units/ssc:Unit", NS)}
    assert units["mm"] == {"m": "1", "factor": "0.001"} and units["m"] == {"m": "1"}
    (conn,) = root.findall("ssd:System/ssd:Connections/ssd:Connection", NS)
    assert list(conn) == [] and conn.get("suppressUnitConversion") is None  # SSP converts
    with open_ssp(ssp) as system:
        (c,) = system.connections
        assert (c.factor, c.offset) == (1.0 / 0.001, 0.0)
    direct = run_scenario(scenario, None, figures=False, build=False)
    via = run_ssp(ssp, None, figures=False)
    for name in direct.result.dtype.names:
        assert np.array_equal(direct.result[name], via.result[name]), name
    assert via.result["vendor.a_out"][-1] == 1.5e-3 * (1.0 / 0.001)  # 1.5 mm
    assert dict(via.scenario.component("vendor").units) == {"a_in": "mm", "a_out": "mm"}
