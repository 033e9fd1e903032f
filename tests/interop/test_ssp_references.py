"""SSP 2.0 archives, and the safety of every reference an archive makes: each ``source``
(FMU, nested SSD, ``.ssv``, ``.ssm``) must name an entry inside the archive; absolute
paths, URLs, ``..``, symlinks, cycles of nested SSDs and DTDs are refused with a located
error before anything is extracted; size limits cover the nested files too."""
from __future__ import annotations

import os
import stat
import tempfile
import zipfile

import numpy as np
import pytest

from ehss_fmi.ssp import SspFormatError, UnsafeArchiveError, open_ssp, run_ssp
from ssp_builder import (bindings, component, connection, connector, connectors, inline_binding, mapping_transformation,
                         parameter_set, source_binding, ssd, system, write_archive)

FT = "resources/KitFeedthrough.fmu"
FT3 = "resources/KitFeedthrough3.fmu"
SSD_MIME = "application/x-ssp-definition"


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def _one(source: str, binds: str = "") -> str:
    return ssd("x", system("Root", component("a", source, connectors(connector("Real_output", "output")), binds)))


def _refused(path, exc_type, entry_words: str, words: str, private_tmp):
    with pytest.raises(exc_type) as caught:
        run_ssp(path, None, figures=False)
    assert entry_words in (caught.value.entry or ""), caught.value
    assert words in str(caught.value) and str(path) in str(caught.value)
    assert os.listdir(private_tmp) == []   # nothing extracted, the temporary folder removed
    return caught.value


@pytest.mark.parametrize("source, exc_type, words", [
    ("/etc/passwd", UnsafeArchiveError, "is not a relative path inside the archive"),
    ("http://example.com/a.fmu", UnsafeArchiveError, "is not a relative path inside the archive"),
    ("file:///etc/passwd", UnsafeArchiveError, "is not a relative path inside the archive"),
    ("resources/../../a.fmu", UnsafeArchiveError, "escapes the archive ('..')"),
    ("resources\\KitFeedthrough.fmu", UnsafeArchiveError, "is not a relative path inside the archive"),
    ("resources/missing.fmu", SspFormatError, "no entry 'resources/missing.fmu' in the archive"),
])
def test_hostile_component_sources(cfmu_kit, tmp_path, private_tmp, source, exc_type, words):
    path = write_archive(tmp_path / "h.ssp", _one(source), {FT: cfmu_kit.feedthrough(2)})
    err = _refused(path, exc_type, "(component 'a')", words, private_tmp)
    assert "SystemStructure.ssd line 2" in err.entry


def test_hostile_parameter_set_and_mapping_sources(cfmu_kit, tmp_path, private_tmp):
    ft = {FT: cfmu_kit.feedthrough(2)}
    path = write_archive(tmp_path / "v.ssp", _one(FT, bindings(source_binding("../outside.ssv"))), ft)
    _refused(path, UnsafeArchiveError, "SystemStructure.ssd line 2", "escapes the archive", private_tmp)
    mapping = '<ssd:ParameterMapping source="/tmp/evil.ssm"/>'
    pset = parameter_set("p", {"Real_parameter": ("Real", 1.0)})
    path = write_archive(tmp_path / "m.ssp", _one(FT, bindings(inline_binding(pset, mapping=mapping))), ft)
    _refused(path, UnsafeArchiveError, "SystemStructure.ssd line 2", "not a relative path", private_tmp)


def test_a_symlink_entry_is_refused_before_its_reference_is_followed(cfmu_kit, tmp_path, private_tmp):
    path = write_archive(tmp_path / "s.ssp", _one("resources/link.fmu"), {FT: cfmu_kit.feedthrough(2)})
    info = zipfile.ZipInfo("resources/link.fmu")
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr(info, "/etc/passwd")
    _refused(path, UnsafeArchiveError, "resources/link.fmu", "symbolic link", private_tmp)


def _nested(name: str, target: str) -> str:
    return ssd(name, system(name, component("inner", target, type_=SSD_MIME)))


def test_cycles_of_nested_ssds_are_refused(cfmu_kit, tmp_path, private_tmp):
    ft = {FT: cfmu_kit.feedthrough(2)}
    path = write_archive(tmp_path / "c.ssp", _nested("Root", "sub/a.ssd"), ft,
                         {"sub/a.ssd": _nested("A", "b.ssd"), "sub/b.ssd": _nested("B", "a.ssd")})
    err = _refused(path, SspFormatError, "sub/b.ssd line 2 (component 'inner')",
                   "nested SSD references form a cycle: SystemStructure.ssd -> sub/a.ssd -> sub/b.ssd -> sub/a.ssd",
                   private_tmp)
    assert not isinstance(err, UnsafeArchiveError)
    path = write_archive(tmp_path / "self.ssp", _nested("Root", "SystemStructure.ssd"), ft)
    _refused(path, SspFormatError, "SystemStructure.ssd line 2", "cycle: SystemStructure.ssd -> SystemStructure.ssd",
             private_tmp)


def test_a_nested_ssd_runs_as_its_system_and_its_sources_are_relative_to_it(cfmu_kit, tmp_path):
    inner = ssd("Inner", system("Inner", component("ft", "resources/KitFeedthrough.fmu", connectors(
        connector("Real_parameter_output", "output")), bindings(source_binding("ft.ssv")))))
    outer = ssd("Root", system("Root", component("box", "sub/inner.ssd", type_=SSD_MIME, binds=bindings(
        inline_binding(parameter_set("override", {"Real_parameter": ("Real", 4.0)}), prefix="ft.")))))
    # the component's bindings apply after the nested system's own (SSP 1.0 5.3.2.1): 4.0 wins over 2.0
    path = write_archive(tmp_path / "n.ssp", outer, {"sub/" + FT: cfmu_kit.feedthrough(2)},
                         {"sub/inner.ssd": inner, "sub/ft.ssv": parameter_set("ft", {"Real_parameter": ("Real", 2.0)})})
    r = run_ssp(path, None, figures=False, variables=["box.ft.Real_parameter_output"]).result
    assert np.all(r["box.ft.Real_parameter_output"] == 4.0)


def test_dtds_are_refused_in_every_xml_entry(cfmu_kit, tmp_path, private_tmp):
    ft = {FT: cfmu_kit.feedthrough(2)}
    text = _one(FT).replace('<?xml version="1.0" encoding="UTF-8"?>',
                            '<?xml version="1.0"?><!DOCTYPE x [<!ENTITY e "EXPANDED">]>')
    text = text.replace('name="x"', 'name="&e;"', 1)
    path = write_archive(tmp_path / "d.ssp", text, ft)
    err = _refused(path, SspFormatError, "SystemStructure.ssd", "has a DTD", private_tmp)
    assert "EXPANDED" not in str(err)
    pset = parameter_set("p", {"Real_parameter": ("Real", 1.0)})
    path = write_archive(tmp_path / "dv.ssp", _one(FT, bindings(source_binding("p.ssv"))), ft,
                         {"p.ssv": '<?xml version="1.0"?><!DOCTYPE ssv:ParameterSet>' + pset})
    _refused(path, SspFormatError, "p.ssv", "has a DTD", private_tmp)


def test_size_limits_cover_nested_files(cfmu_kit, tmp_path, private_tmp):
    big = _nested("A", "none.ssd").replace("<ssd:Elements>", "<ssd:Elements>" + "<!--" + "x" * 300_000 + "-->")
    path = write_archive(tmp_path / "big.ssp", _nested("Root", "a.ssd"), {FT: cfmu_kit.feedthrough(2)}, {"a.ssd": big})
    with pytest.raises(UnsafeArchiveError) as caught:
        with open_ssp(path, max_bytes=200_000):
            pass
    assert caught.value.entry.startswith("a.ssd") or "a.ssd" in str(caught.value)


# -- SSP 2.0

def _ssp2(f3, n=None) -> str:
    """Two KitFeedthrough3; with ``n``, the structural parameter sizing the vectors is bound to n on both."""
    size = '<ssc:Dimension size="3"/>' if n is None else '<ssc:Dimension sizeConnector="n"/>'
    extra_a = {} if n is None else {"n": ("UInt64", n)}
    outs = connectors(connector("Float64_parameter_output", "output", "Float64"),
                      connector("Int8_parameter_output", "output", "Int8"),
                      connector("n", "structuralParameter", "UInt64"),
                      connector("Float64_vector_output", "output", "Float64",
                                extra='<ssc:Dimension sizeConnector="n"/>'))
    ins = connectors(connector("Float64_input", "input", "Float64"), connector("Float64_output", "output", "Float64"),
                     connector("Int8_input", "input", "Int8"), connector("Int8_output", "output", "Int8"),
                     connector("Float64_vector_input", "input", "Float64", extra=size),
                     connector("Float64_vector_output", "output", "Float64", extra=size),
                     connector("clock", "input", "Clock"), connector("n", "structuralParameter", "UInt64"))
    a = component("a", FT3, outs, bindings(inline_binding(parameter_set("a", {"Float64_parameter": ("Float64", 0.125),
                                                                                "Int8_parameter": ("Int8", -3),
                                                                                **extra_a}))))
    b = component("b", FT3, ins, bindings(inline_binding(parameter_set("b", extra_a))) if n is not None else "")
    return ssd("v2", system("Root", a + b, "", connection("a.Float64_parameter_output", "b.Float64_input")
                            + connection("a.Int8_parameter_output", "b.Int8_input",
                                         mapping_transformation("Integer", [(-3, 100)]))
                            + connection("a.Float64_vector_output", "b.Float64_vector_input")), version="2.0")


def test_ssp_2_archive_with_fmi3_types_arrays_and_a_structural_parameter(cfmu_kit, tmp_path):
    f3 = cfmu_kit.feedthrough(3, clock=True)
    path = write_archive(tmp_path / "v2.ssp", _ssp2(f3), {FT3: f3})
    with open_ssp(path) as sys_:
        assert sys_.version == "2.0"
        b = sys_.component("b")
        assert b.connector("Float64_vector_input").dimensions == (3,) and b.connector("clock").type == "Clock"
        assert sys_.component("a").connector("n").kind == "structuralParameter"
    r = run_ssp(path, None, figures=False, variables=["b.Float64_output", "b.Int8_output", "b.Float64_vector_output"]).result
    assert np.all(r["b.Float64_output"] == 0.125) and np.all(r["b.Int8_output"] == 100)
    # a's vector output = its input (0) + its parameter (10, 20, 30); b adds its own parameter
    assert r["b.Float64_vector_output"].shape == (len(r), 3)
    assert np.all(r["b.Float64_vector_output"] == [20.0, 40.0, 60.0])
    # the structural parameter n = 2, bound in SSP on both, set in configuration mode: 2 elements
    path = write_archive(tmp_path / "v2n.ssp", _ssp2(f3, n=2), {FT3: f3})
    r = run_ssp(path, None, figures=False, variables=["b.Float64_vector_output"]).result
    assert np.all(r["b.Float64_vector_output"] == [20.0, 40.0])


@pytest.mark.parametrize("edit, words", [
    (lambda s: s.replace('kind="input"><ssc:Float64/>', 'kind="sideways"><ssc:Float64/>', 1),
     "connector 'Float64_input': kind = 'sideways' is not one of input, output"),
    (lambda s: s.replace("<ssd:Elements>", "<ssd:Elements><ssd:Blob/>", 1), "Blob elements are not supported"),
    (lambda s: s.replace('<ssd:Connection startElement="a" startConnector="Float64_parameter_output"',
                         '<ssd:Connection startElement="a"', 1), "Connection without startConnector"),
    (lambda s: s.replace('version="2.0"', 'version="3.0"', 1), "version = '3.0': SSP 1.0, 2.0 are supported"),
    (lambda s: s.replace('<ssd:Connection startElement="a" startConnector="Float64_parameter_output"',
                         '<ssd:Connection startElement="b" startConnector="clock"', 1),
     "clock connections are not supported"),
])
def test_ssp_2_structure_is_checked_with_located_errors(cfmu_kit, tmp_path, edit, words):
    f3 = cfmu_kit.feedthrough(3, clock=True)
    path = write_archive(tmp_path / "bad2.ssp", edit(_ssp2(f3)), {FT3: f3})
    with pytest.raises(SspFormatError) as caught:
        run_ssp(path, None, figures=False)
    assert words in str(caught.value)
    assert caught.value.entry.startswith("SystemStructure.ssd line ")


def test_export_writes_ssp_2_only_when_the_scenario_needs_it(cfmu_kit, tmp_path):
    """FMI 3.0 arrays and a Float32 connection need SSP 2.0; the archive reads back and runs
    bit-identically to the scenario (same FMU, same doubles: exact equality is right)."""
    from lxml import etree

    from ehss_fmi.run import run_scenario
    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import export_ssp

    f3 = cfmu_kit.feedthrough(3)
    toml = tmp_path / "v2.toml"
    toml.write_text(f'''
[scenario]
name = "v2"
[components.a]
fmu = "{f3}"
parameters = {{ Float32_parameter = 0.75, Float64_vector_parameter = [1.0, 2.0, 3.0] }}
[components.b]
fmu = "{f3}"
[[connections]]
source = "a.Float32_parameter_output"
target = "b.Float32_input"
[[connections]]
source = "a.Float64_vector_output"
target = "b.Float64_vector_input"
[experiment]
stop = 0.05
communication_step = 0.01
[output]
variables = ["b.Float32_output", "b.Float64_vector_output"]
''', encoding="utf-8")
    scenario = load_scenario(toml)
    path = export_ssp(scenario, tmp_path / "v2.ssp", build=False, native_loader=False)
    with zipfile.ZipFile(path) as zf:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
        ssv = etree.fromstring(zf.read("resources/a.ssv"))
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    assert root.get("version") == "2.0" and ssv.get("version") == "2.0"
    (vec,) = root.findall(".//ssd:Component[@name='b']/ssd:Connectors/ssd:Connector[@name='Float64_vector_input']", ns)
    assert vec.find("ssc:Float64", ns) is not None and vec.find("ssc:Dimension", ns).get("sizeConnector") == "n"
    assert root.find(".//ssd:Connector[@name='Float32_input']/ssc:Float32", ns) is not None
    (param,) = ssv.findall(".//ssv:Parameter[@name='Float64_vector_parameter']", ns)
    assert param.find("ssv:Float64", ns).get("value") == "1.0 2.0 3.0"
    assert param.find("ssc:Dimension", ns).get("size") == "3"
    via = run_ssp(path, None, figures=False).result
    direct = run_scenario(scenario, None, figures=False, build=False).result
    assert np.array_equal(via["b.Float32_output"], direct["b.Float32_output"]) and via["b.Float32_output"][0] == 0.75
    assert np.array_equal(via["b.Float64_vector_output"], direct["b.Float64_vector_output"])
    assert np.all(via["b.Float64_vector_output"] == [11.0, 22.0, 33.0])  # (1, 2, 3) + b's (10, 20, 30)


def _two(connections_: str, extra_elements: str = "") -> str:
    a = component("a", FT, connectors(connector("Real_output", "output"), connector("Real_input", "input")))
    b = component("b", FT, connectors(connector("Real_output", "output"), connector("Real_input", "input")))
    return ssd("x", system("Root", a + b + extra_elements, "", connections_))


@pytest.mark.parametrize("text, words", [
    (_two(connection("a.Real_output", "b.Real_output")),
     "connects a.Real_output (output) to b.Real_output (output); need a data flow"),
    (_two(connection("a.Real_output", "b.Real_input") + connection("b.Real_output", "b.Real_input")),
     "b.Real_input is driven by two connections"),
    (_two(connection(".nope", "b.Real_input")),
     "startConnector 'nope' without startElement: system 'Root' has no such connector"),
    # two systems whose connectors feed each other, no FMU in the loop
    (_two(connection("P.o", "Q.i") + connection("Q.o", "P.i") + connection("P.o", "b.Real_input"),
          system("P", "", connectors(connector("i", "input"), connector("o", "output")), connection(".i", ".o"))
          + system("Q", "", connectors(connector("i", "input"), connector("o", "output")), connection(".i", ".o"))),
     "connections form a cycle through"),
])
def test_data_flow_errors_are_located(cfmu_kit, tmp_path, text, words):
    path = write_archive(tmp_path / "flow.ssp", text, {FT: cfmu_kit.feedthrough(2)})
    with pytest.raises(SspFormatError) as caught:
        run_ssp(path, None, figures=False)
    assert words in str(caught.value)
    assert caught.value.entry.startswith("SystemStructure.ssd line ") and "(connection " in caught.value.entry


def test_integer_and_enumeration_connect_as_ssp_says_and_model_exchange_runs_as_co_simulation(cfmu_kit, tmp_path):
    """SSP: an Enumeration connector's underlying type is Integer (OMSimulator's archives
    connect them, e.g. an Aircraft_State Integer to an Enumeration input); a component asking
    for its FMU's model-exchange interface runs through the co-simulation one, with a note."""
    a = component("a", FT, connectors(connector("Integer_parameter_output", "output", "Integer"),
                                      connector("Enumeration_parameter_output", "output", "Enumeration")),
                  bindings(inline_binding(parameter_set("a", {"Integer_parameter": ("Integer", 3)}))))
    b = component("b", FT, connectors(connector("Enumeration_input", "input", "Enumeration"),
                                      connector("Integer_input", "input", "Integer")))
    b = b.replace('<ssd:Component name="b"', '<ssd:Component name="b" implementation="ModelExchange"')
    text = ssd("ie", system("Root", a + b, "", connection("a.Integer_parameter_output", "b.Enumeration_input")
                            + connection("a.Enumeration_parameter_output", "b.Integer_input")))
    path = write_archive(tmp_path / "ie.ssp", text, {FT: cfmu_kit.feedthrough(2)})
    with open_ssp(path) as sys_:
        assert any("implementation='ModelExchange' asked; run through the FMU's co-simulation interface" in n
                   for n in sys_.notes)
    r = run_ssp(path, None, figures=False, variables=["b.Enumeration_output", "b.Integer_output"]).result
    assert np.all(r["b.Enumeration_output"] == 3) and np.all(r["b.Integer_output"] == 2)  # Option2 is 2
