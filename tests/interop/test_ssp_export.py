"""ehss-fmi export-ssp: the archive's content, schema validity, reproducibility."""
from __future__ import annotations

import zipfile
from pathlib import Path

import pytest
from lxml import etree

from ehss_fmi.cli import main
from ehss_fmi.ssp import (ANNOTATION_TYPE, NS_SSC, NS_SSD, NS_SSV, SSD_NAME, export_ssp,
                          schema_errors)

NS = {"ssd": NS_SSD, "ssc": NS_SSC, "ssv": NS_SSV}


def _ssd(path: Path) -> etree._Element:
    with zipfile.ZipFile(path) as zf:
        return etree.fromstring(zf.read(SSD_NAME))


def test_archive_layout_and_schema_validity(step_ssp):
    with zipfile.ZipFile(step_ssp) as zf:
        names = zf.namelist()
        assert names[0] == SSD_NAME
        assert sorted(names) == [SSD_NAME, "resources/EhssPlant.fmu", "resources/Reference.fmu",
                                 "resources/SmcController.fmu", "resources/controller.ssv",
                                 "resources/plant.ssv", "resources/reference.ssv"]
        assert schema_errors(zf.read(SSD_NAME), "ssd") == []
        for name in names:
            if name.endswith(".ssv"):
                assert schema_errors(zf.read(name), "ssv") == [], name


def test_schema_validation_catches_a_broken_document():
    bad = (f'<ssd:SystemStructureDescription xmlns:ssd="{NS_SSD}" version="1.0" name="x">'
           '<ssd:Bogus/></ssd:SystemStructureDescription>').encode()
    problems = schema_errors(bad, "ssd")
    assert problems and "Bogus" in problems[0]


def test_components_connectors_units_and_bindings(step_ssp, step_scenario):
    root = _ssd(step_ssp)
    comps = root.findall("ssd:System/ssd:Elements/ssd:Component", NS)
    assert [c.get("name") for c in comps] == ["plant", "controller", "reference"]
    plant = comps[0]
    kinds = {c.get("name"): (c.get("kind"), c.find("ssc:Real", NS).get("unit"))
             for c in plant.findall("ssd:Connectors/ssd:Connector", NS)}
    assert kinds["u"] == ("input", "A") and kinds["x"] == ("output", "m")
    assert kinds["P_L"] == ("output", "Pa") and kinds["m"] == ("parameter", "kg")
    # every unit a connector uses is defined, with SI exponents
    units = {u.get("name"): u.find("ssc:BaseUnit", NS) for u in root.findall("ssd:Units/ssc:Unit", NS)}
    used = {c.get("unit") for c in root.iter(f"{{{NS_SSC}}}Real") if c.get("unit")}
    assert used <= set(units)
    assert (units["Pa"].get("kg"), units["Pa"].get("m"), units["Pa"].get("s")) == ("1", "-1", "-2")
    # a unit FMI 2.0 cannot express as BaseUnit (half-integer exponents) is left off
    ctrl = {c.get("name"): c.find("ssc:Real", NS) for c in comps[1].findall("ssd:Connectors/ssd:Connector", NS)}
    assert ctrl["u_o"].get("unit") is None
    binding = plant.find("ssd:ParameterBindings/ssd:ParameterBinding", NS)
    assert binding.get("source") == "resources/plant.ssv"
    with zipfile.ZipFile(step_ssp) as zf:
        ssv = etree.fromstring(zf.read("resources/reference.ssv"))
    assert ssv.get("name") == step_scenario.name  # one set name: ecos --parameterSet NAME
    values = {p.get("name"): p[0] for p in ssv.findall("ssv:Parameters/ssv:Parameter", NS)}
    assert etree.QName(values["profile"]).localname == "Integer" and values["profile"].get("value") == "0"
    assert values["amplitude"].get("value") == "0.001" and values["amplitude"].get("unit") == "m"
    conns = root.findall("ssd:System/ssd:Connections/ssd:Connection", NS)
    assert len(conns) == len(step_scenario.connections) == 9
    assert (conns[-1].get("startElement"), conns[-1].get("startConnector"),
            conns[-1].get("endElement"), conns[-1].get("endConnector")) == ("controller", "u", "plant", "u")
    de = root.find("ssd:DefaultExperiment", NS)
    assert (float(de.get("startTime")), float(de.get("stopTime"))) == (0.0, 0.05)
    ann = de.find(f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION_TYPE}']", NS)
    assert ann[0].get("communicationStep") == "0.0001" and ann[0].get("algorithm") == "jacobi"


def test_scale_and_offset_become_a_linear_transformation(tmp_path, scenario_dir):
    from ehss_fmi.scenario import load_scenario

    scen = load_scenario(scenario_dir / "paper_step_200kg.toml")
    conns = list(scen.connections)
    conns[0] = type(conns[0])(conns[0].source, conns[0].target, 2.0, 1e-4)
    from dataclasses import replace

    out = export_ssp(replace(scen, connections=tuple(conns)), tmp_path / "lt.ssp", build=False)
    first = _ssd(out).find("ssd:System/ssd:Connections/ssd:Connection", NS)
    lt = first.find("ssc:LinearTransformation", NS)
    assert (lt.get("factor"), lt.get("offset")) == ("2.0", "0.0001")
    assert first.get("suppressUnitConversion") is None  # m -> m: nothing else to convert


def test_export_is_reproducible_and_leaves_the_fmus_alone(tmp_path, step_scenario, fmu_dir):
    before = {p.name: p.read_bytes() for p in fmu_dir.glob("*.fmu")}
    a = export_ssp(step_scenario, tmp_path / "a.ssp", build=False)
    b = export_ssp(step_scenario, tmp_path / "b.ssp", build=False)
    assert a.read_bytes() == b.read_bytes()
    assert {p.name: p.read_bytes() for p in fmu_dir.glob("*.fmu")} == before
    assert not list(tmp_path.glob(".*.tmp"))


def test_archive_fmus_carry_the_native_loader(step_ssp, fmu_dir):
    from ehss_fmi.fmu.native import MANIFEST_NAME, find_c_compiler

    if find_c_compiler() is None:
        pytest.skip("no C compiler: the export only warns and copies the FMUs unchanged")
    with zipfile.ZipFile(step_ssp) as zf:
        inner = zf.read("resources/EhssPlant.fmu")
    import io

    with zipfile.ZipFile(io.BytesIO(inner)) as fz, zipfile.ZipFile(fmu_dir / "EhssPlant.fmu") as orig:
        assert MANIFEST_NAME in fz.namelist()
        assert fz.read("modelDescription.xml") == orig.read("modelDescription.xml")


def test_fmpy_reads_the_exported_ssd(step_ssp, tmp_path):
    """A third-party SSP reader (FMPy's, which validates against the same schemas)."""
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(step_ssp))
    comps = {c.name: c for c in ssd.system.elements}
    assert set(comps) == {"plant", "controller", "reference"}
    assert len(ssd.system.connections) == 9
    (binding,) = comps["plant"].parameterBindings
    (pset,) = binding.parameterValues  # FMPy resolved and schema-validated the .ssv file
    # the scenario's plant values: the mass, and the external force held at 0 N
    assert [(p.name, p.type, p.value, p.unit) for p in pset.parameters] == [
        ("m", "Real", "200.0", "kg"), ("F_ext", "Real", "0.0", "N")]


def test_cli_export(tmp_path, scenario_dir, capsys):
    out = tmp_path / "cli.ssp"
    assert main(["export-ssp", str(scenario_dir / "paper_step_200kg.toml"), "-o", str(out),
                 "--no-build", "--stop", "0.01"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    de = _ssd(out).find("ssd:DefaultExperiment", NS)
    assert float(de.get("stopTime")) == 0.01
    assert main(["export-ssp", str(tmp_path / "missing.toml"), "-o", str(out), "--no-build"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("ehss-fmi export-ssp: error: ") and "missing.toml" in err