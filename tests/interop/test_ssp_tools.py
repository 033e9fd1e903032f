"""Our SSP archives as other tools read them, and theirs as we read them.

- OMSimulator (cannot be installed here): the exported SSD against the rules of its C++
  import, written out in ``omsimulator_check.py`` from its source, and against the SSP
  1.0 schema; the checker reproduces the failure reported for the archives without the
  annotation.
- FMPy's ``fmpy.ssp.simulation.simulate_ssp``: it runs our archive, but does not apply
  the parameter bindings (measured), and its loop delays every connection by one step
  and starts from zero inputs (measured against our master).
- Archives written the way OMSimulator and FMPy's examples write them: imported, run,
  same numbers as the scenario they describe.
- ``export-ssp`` refuses a scenario whose parameters an FMU rejects; nothing is written.
"""
from __future__ import annotations

import re
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from ehss_fmi.cli import main
from ehss_fmi.master import Algorithm, ParameterRejectedError
from ehss_fmi.run import run_scenario
from ehss_fmi.ssp import NS_OMS, NS_SSC, NS_SSD, SSD_NAME, export_ssp, open_ssp, run_ssp, schema_errors
from omsimulator_check import check_archive

NS = {"ssd": NS_SSD, "ssc": NS_SSC, "oms": NS_OMS}


def _rewrite(src: Path, dest: Path, edit) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == SSD_NAME:
                data = edit(data.decode()).encode()
            zout.writestr(info, data)
    return dest


def _identical(a: np.ndarray, b: np.ndarray, names) -> None:
    for name in names:
        assert np.array_equal(a[name], b[name]), name


# ------------------------------------------------------------------ OMSimulator


def test_export_passes_omsimulator_import_rules(step_ssp, step_scenario):
    found = check_archive(step_ssp)
    assert found.problems == []
    assert (found.system_type, found.solver, found.step_size) == ("wc", "oms-ma", 1e-4)
    assert (found.start_time, found.stop_time) == (0.0, 0.05)
    # every scenario parameter reaches OMSimulator's parameter import, typed as it reads them
    expected = {}
    for comp in step_scenario.components:
        for name, value in comp.parameters.items():
            kind = "Real" if isinstance(value, float) else "Integer"
            expected[f"{comp.name}.{name}"] = (kind, repr(value) if kind == "Real" else str(value))
    assert found.parameters == expected


def test_omsimulator_annotation_structure_and_schema(step_ssp):
    with zipfile.ZipFile(step_ssp) as zf:
        data = zf.read(SSD_NAME)
    assert schema_errors(data, "ssd") == []
    root = etree.fromstring(data)
    assert root.nsmap["oms"] == NS_OMS  # the prefix OMSimulator's literal names need
    (system,) = root.findall("ssd:System", NS)
    annotations = system.findall("ssd:Annotations/ssc:Annotation", NS)
    assert [a.get("type") for a in annotations] == ["org.openmodelica"]
    (master,) = annotations[0].findall("oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert dict(master.attrib) == {"description": "oms-ma", "stepSize": "0.0001", "relativeTolerance": "0.0001"}
    # the system annotation comes last, as the schema's sequence requires
    assert etree.QName(system[-1]).localname == "Annotations"


def test_omsimulator_step_is_an_exact_decimal(step_scenario, tmp_path):
    """OMSimulator's schema (oms.xsd) types stepSize and relativeTolerance as xs:decimal,
    which has no exponent: 1e-05 is written 0.00001, and reads back as the same double."""
    ssp = export_ssp(step_scenario.with_experiment(step=1e-5, stop=1e-3), tmp_path / "fine.ssp", build=False)
    with zipfile.ZipFile(ssp) as zf:
        root = etree.fromstring(zf.read(SSD_NAME))
    (master,) = root.findall("ssd:System/ssd:Annotations/ssc:Annotation/oms:Annotations/"
                             "oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert master.get("stepSize") == "0.00001" and float(master.get("stepSize")) == 1e-5
    for attr in ("stepSize", "relativeTolerance"):
        assert re.fullmatch(r"[0-9]+\.[0-9]+", master.get(attr)), attr
    assert check_archive(ssp).step_size == 1e-5


def test_checker_reproduces_the_reported_omsimulator_failure(step_ssp, tmp_path):
    # the archive as export-ssp wrote it before: no OMSimulator annotation
    bare = _rewrite(step_ssp, tmp_path / "bare.ssp",
                    lambda s: re.sub(r"<ssd:Annotations>\s*<ssc:Annotation type=\"org.openmodelica\">.*?"
                                     r"</ssd:Annotations>", "", s, flags=re.S))
    assert check_archive(bare).problems == [
        "[NewSystem] internal error / Unable to add System 'paper_step_200kg'"]
    # an annotation on a component is a schema error to OMSimulator
    annotated = _rewrite(step_ssp, tmp_path / "annotated.ssp", lambda s: s.replace(
        '<ssd:Component name="plant" type="application/x-fmu-sharedlibrary" source="resources/EhssPlant.fmu">',
        '<ssd:Component name="plant" type="application/x-fmu-sharedlibrary" source="resources/EhssPlant.fmu">'
        '<ssd:Annotations><ssc:Annotation type="x"/></ssd:Annotations>'))
    assert check_archive(annotated).problems == ["component 'plant': ssd:Annotations: wrong schema"]


def test_step_multiple_travels_in_the_scenario_annotation(scenario_dir, tmp_path):
    """Multi-rate components: OMSimulator refuses component annotations, so the
    multiple is in ours (on the DefaultExperiment); the round trip stays bit-identical."""
    from ehss_fmi.scenario import load_scenario

    scen = load_scenario(scenario_dir / "paper_step_200kg_pid.toml").with_experiment(stop=0.02)
    comps = tuple(replace(c, step_multiple=2) if c.name == "controller" else c for c in scen.components)
    scen = replace(scen, components=comps)
    ssp = export_ssp(scen, tmp_path / "multirate.ssp", build=False)
    assert check_archive(ssp).problems == []
    with open_ssp(ssp) as system:
        assert system.component("controller").step_multiple == 2
        assert system.notes == ()
    direct = run_scenario(scen, None, figures=False, build=False)
    via = run_ssp(ssp, None, figures=False)
    _identical(direct.result, via.result, direct.result.dtype.names)
    single = run_scenario(load_scenario(scenario_dir / "paper_step_200kg_pid.toml").with_experiment(stop=0.02),
                          None, figures=False, build=False)
    assert not np.array_equal(single.result["controller.u"], direct.result["controller.u"])


ISOLATED = """
[scenario]
name = "isolated"
[components.a]
fmu = "{vdp}"
[components.b]
fmu = "{lag}"
isolate = true
[[connections]]
source = "a.x0"
target = "b.u1"
[experiment]
stop = 0.05
communication_step = 0.005
algorithm = "jacobi-delayed"
[output]
variables = ["a.x0", "b.y1"]
"""


def test_isolate_travels_in_the_scenario_annotation_and_other_tools_ignore_it(cfmu_kit, tmp_path):
    """``isolate = true`` on b (the kit's C lag FMU, fed by a, its Van der Pol FMU, which
    needs no parameter: ecos ignores the bindings of inputs): written as
    ``ehss:Component isolate="true"`` in our DefaultExperiment annotation (SSP 1.0 stays
    valid, OMSimulator's import rules pass), read back, and the archive's run isolates b
    as the scenario's does, bit for bit. ecos runs the archive as it is (the annotation
    is ours alone) and gives the same values."""
    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import NS_EHSS, SspFormatError
    from interop_helpers import ECOS_PRINT_TOL, find_ecos, run_ecos

    path = tmp_path / "isolated.toml"
    path.write_text(ISOLATED.format(vdp=cfmu_kit.van_der_pol(2), lag=cfmu_kit.fast(2)))
    scen = load_scenario(path)
    ssp = export_ssp(scen, tmp_path / "isolated.ssp", build=False)
    ssd = _ssd_text(ssp)
    assert schema_errors(ssd.encode(), "ssd") == []
    assert check_archive(ssp).problems == []
    marks = etree.fromstring(ssd.encode()).findall(f".//{{{NS_EHSS}}}Component")
    assert [dict(m.attrib) for m in marks] == [{"name": "b", "stepMultiple": "1", "isolate": "true"}]
    with open_ssp(ssp) as system:
        assert [(c.name, c.isolate) for c in system.components] == [("a", False), ("b", True)]
        assert system.notes == ()
    direct = run_scenario(scen, None, figures=False, build=False)
    via = run_ssp(ssp, None, figures=False)
    assert via.scenario.system().isolated() == scen.system().isolated() == {"b"}
    _identical(direct.result, via.result, direct.result.dtype.names)
    x0, x1, expected = 2.0, 0.0, [2.0]  # a by hand: explicit Euler from (2, 0), mu = 1
    for _ in range(10):
        x0, x1 = x0 + 0.005 * x1, x1 + 0.005 * ((1 - x0 * x0) * x1 - x0)
        expected.append(x0)
    np.testing.assert_allclose(via.result["a.x0"], expected, rtol=1e-15, atol=0)
    assert 0.5 < via.result["b.y1"][-1] < 2.0  # b lags behind a (tau = 2 h): it moved
    ecos = find_ecos()
    if ecos is not None:
        theirs = run_ecos(ecos, ssp, 0.005, 0.05, tmp_path / "ecos")
        for name in ("a.x0", "b.y1"):
            np.testing.assert_allclose(theirs[name], via.result[name], rtol=0, atol=ECOS_PRINT_TOL, err_msg=name)
    bad = _rewrite(ssp, tmp_path / "bad.ssp", lambda text: text.replace('isolate="true"', 'isolate="yes"'))
    line = next(i for i, t in enumerate(_ssd_text(bad).splitlines(), 1) if 'isolate="yes"' in t)
    with pytest.raises(SspFormatError) as info:
        with open_ssp(bad):
            pass
    assert str(info.value) == (f"{bad} [{SSD_NAME} line {line}]: component 'b': isolate = 'yes' is not a boolean "
                               "(true, false, 1 or 0)")


EVENTS = """
[scenario]
name = "events"
[components.ft]
fmu = "{fmu}"
event_mode = {flag}
early_return = {flag}
parameters = {{ Float64_input = 2.0 }}
[experiment]
stop = 0.1
communication_step = 0.01
[output]
variables = ["ft.Float64_integral", "ft.Int32_counter"]
"""


def test_event_mode_and_early_return_travel_in_the_scenario_annotation(cfmu_kit, tmp_path):
    """FMI 3.0 ``event_mode`` and ``early_return`` on a component (the kit's feedthrough:
    an event after every 3rd doStep, every 2nd doStep returns half way): written as
    ``ehss:Component eventMode="true" earlyReturn="true"``, read back, and the archive's
    run is the scenario's, bit for bit, and not the run without them (the counter counts
    every doStep, the master's resumption of a step returned early too)."""
    from cfmus.kit import Capabilities
    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import NS_EHSS

    fmu = cfmu_kit.feedthrough(3, capabilities=Capabilities(event_mode=True, early_return=True, event_every=3,
                                                            early_return_every=2))
    runs = {}
    for flag in ("true", "false"):
        path = tmp_path / f"events_{flag}.toml"
        path.write_text(EVENTS.format(fmu=fmu, flag=flag))
        runs[flag] = load_scenario(path)
    ssp = export_ssp(runs["true"], tmp_path / "events.ssp", build=False)
    ssd = _ssd_text(ssp)
    assert schema_errors(ssd.encode(), "ssd") == []
    marks = etree.fromstring(ssd.encode()).findall(f".//{{{NS_EHSS}}}Component")
    assert [dict(m.attrib) for m in marks] == [{"name": "ft", "stepMultiple": "1", "eventMode": "true",
                                                "earlyReturn": "true"}]
    with open_ssp(ssp) as system:
        (component,) = system.components
        assert (component.event_mode, component.early_return, component.isolate) == (True, True, False)
    direct = run_scenario(runs["true"], None, figures=False, build=False)
    via = run_ssp(ssp, None, figures=False)
    _identical(direct.result, via.result, direct.result.dtype.names)
    plain = run_scenario(runs["false"], None, figures=False, build=False)
    # 10 intervals, one doStep each without the flags; with them every even-numbered doStep
    # returns at its half and the master resumes with the next (odd) one: after the first
    # interval (call 1) each takes calls 2k and 2k + 1, so 1 + 9 * 2 = 19 doSteps
    assert plain.result["ft.Int32_counter"][-1] == 10 and via.result["ft.Int32_counter"][-1] == 19
    np.testing.assert_allclose(via.result["ft.Float64_integral"][-1], 2.0 * 0.1, rtol=1e-14)


def _ssd_text(ssp: Path) -> str:
    with zipfile.ZipFile(ssp) as zf:
        return zf.read(SSD_NAME).decode()


# ------------------------------------------------------------------ FMPy's SSP runner


def _fmpy_parameter_set(ssp: Path, tmp_path: Path):
    """The archive's parameter sets as one FMPy ParameterSet with names component.variable."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssv

    merged = ParameterSet(name="all")
    with zipfile.ZipFile(ssp) as zf:
        for entry in zf.namelist():
            if entry.endswith(".ssv"):
                path = tmp_path / Path(entry).name
                path.write_bytes(zf.read(entry))
                for p in read_ssv(str(path)).parameters:
                    merged.parameters.append(Parameter(name=f"{path.stem}.{p.name}", type=p.type, value=p.value))
    return merged


def test_fmpy_simulate_ssp_ignores_parameter_bindings(step_scenario, tmp_path):
    from fmpy.ssp.simulation import simulate_ssp

    scen = step_scenario.with_component("reference", parameters={"amplitude": 2e-3})
    ssp = export_ssp(scen, tmp_path / "two_mm.ssp", build=False)
    plain = simulate_ssp(str(ssp), stop_time=0.01, step_size=1e-4)
    # the binding says 2 mm; FMPy ran the Reference FMU with its start value, 1 mm
    assert set(plain["reference.x_ref"]) == {1e-3}
    given = simulate_ssp(str(ssp), stop_time=0.01, step_size=1e-4,
                         parameter_set=_fmpy_parameter_set(ssp, tmp_path))
    assert set(given["reference.x_ref"]) == {2e-3}


def test_fmpy_simulate_ssp_against_our_master(step_ssp, step_scenario, tmp_path):
    """FMPy's loop: inputs start at 0, every FMU steps, then every connection is copied,
    and the row of t_n holds the outputs after the step. So its plant sees the
    controller's u two steps late compared with ours: its rows equal our jacobi-delayed
    run two steps later (plant outputs one row later) to 1e-4 relative."""
    from fmpy.ssp.simulation import simulate_ssp

    fmpy_rows = simulate_ssp(str(step_ssp), stop_time=0.05, step_size=1e-4,
                             parameter_set=_fmpy_parameter_set(step_ssp, tmp_path))
    assert len(fmpy_rows) == 500
    ours = run_scenario(step_scenario, None, figures=False, build=False).result
    delayed = run_scenario(step_scenario.with_experiment(algorithm=Algorithm.JACOBI_DELAYED),
                           None, figures=False, build=False).result
    # the first two steps run with zero inputs: no current, no motion
    assert fmpy_rows["controller.u"][0] == 0.0 and fmpy_rows["plant.x"][1] == 0.0
    assert fmpy_rows["controller.u"][1] == ours["controller.u"][0]
    for name, shift, rel in (("plant.x", 1, 1e-5), ("plant.P_L", 1, 2e-4), ("controller.u", 2, 2e-5)):
        a, b = fmpy_rows[name][shift:], delayed[name][:500 - shift]
        scale = float(np.max(np.abs(b)))
        assert float(np.max(np.abs(a - b))) <= rel * scale, name
        # against our (undelayed) master the difference is the delay itself, much larger
        assert float(np.max(np.abs(fmpy_rows[name] - ours[name][:500]))) > 100 * rel * scale, name


# ------------------------------------------------------------------ archives of other tools

OMS_STYLE = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
  xmlns:ssb="http://ssp-standard.org/SSP1/SystemStructureSignalDictionary"
  xmlns:oms="https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
  name="pidloop" version="1.0">
  <ssd:System name="root">
    <ssd:ParameterBindings>
      <ssd:ParameterBinding source="resources/pidloop.ssv" />
    </ssd:ParameterBindings>
    <ssd:Elements>
{components}
    </ssd:Elements>
    <ssd:Connections>
{connections}
    </ssd:Connections>
    <ssd:Annotations>
      <ssc:Annotation type="org.openmodelica">
        <oms:Annotations>
          <oms:SimulationInformation>
            <oms:FixedStepMaster description="oms-ma" stepSize="0.000100" relativeTolerance="0.000100" />
          </oms:SimulationInformation>
        </oms:Annotations>
      </ssc:Annotation>
    </ssd:Annotations>
  </ssd:System>
  <ssd:Units>
{units}
  </ssd:Units>
  <ssd:DefaultExperiment startTime="0.000000" stopTime="0.020000">
    <ssd:Annotations>
      <ssc:Annotation type="org.openmodelica">
        <oms:Annotations>
          <oms:SimulationInformation resultFile="pidloop_res.mat" loggingInterval="0.000000" bufferSize="10" />
        </oms:Annotations>
      </ssc:Annotation>
    </ssd:Annotations>
  </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""


def _components_xml(scenario, style: str) -> str:
    """ssd:Component elements for the scenario's FMUs, with geometry as tools write it."""
    from ehss_fmi.master import describe_fmu

    out = []
    for i, comp in enumerate(scenario.components):
        desc = describe_fmu(comp.fmu_path)
        impl = ' implementation="CoSimulation"' if style == "fmpy" else ""
        out.append(f'      <ssd:Component name="{comp.name}" type="application/x-fmu-sharedlibrary" '
                   f'source="resources/{Path(comp.fmu_path).name}"{impl}>')
        out.append("        <ssd:Connectors>")
        for j, var in enumerate(v for v in desc.variables.values() if v.causality in ("input", "output")):
            unit = f' unit="{var.unit}"' if var.unit in ("m", "m/s", "A", "Pa", "N") else ""
            x = "0.0" if var.causality == "input" else "1.0"
            out.append(f'          <ssd:Connector name="{var.name}" kind="{var.causality}">'
                       f'<ssc:Real{unit} /><ssd:ConnectorGeometry x="{x}" y="{0.1 * (j + 1):.6f}" />'
                       "</ssd:Connector>")
        out.append("        </ssd:Connectors>")
        out.append(f'        <ssd:ElementGeometry x1="{100 * i}.0" y1="0.0" x2="{100 * i + 50}.0" y2="50.0" />')
        if style == "fmpy" and comp.parameters:
            params = "".join(
                f'<ssv:Parameter name="{k}"><ssv:{"Real" if isinstance(v, float) else "Integer"} value="{v!r}"/>'
                "</ssv:Parameter>" for k, v in comp.parameters.items())
            out.append('        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                       f'<ssv:ParameterSet version="1.0" name="{comp.name}"><ssv:Parameters>{params}'
                       "</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>"
                       "</ssd:ParameterBindings>")
        if style == "fmpy":
            out.append('        <ssd:Annotations><ssc:Annotation type="com.example.layout">'
                       '<ex:Layout xmlns:ex="urn:example:layout" color="blue"/></ssc:Annotation></ssd:Annotations>')
        out.append("      </ssd:Component>")
    return "\n".join(out)


def _connections_xml(scenario) -> str:
    return "\n".join(
        f'      <ssd:Connection startElement="{c.source.component}" startConnector="{c.source.name}" '
        f'endElement="{c.target.component}" endConnector="{c.target.name}">'
        '<ssd:ConnectionGeometry pointsX="1.0 2.0" pointsY="1.0 1.0" /></ssd:Connection>'
        for c in scenario.connections)


UNITS_XML = "\n".join(
    f'    <ssc:Unit name="{name}"><ssc:BaseUnit {exps} /></ssc:Unit>'
    for name, exps in (("m", 'm="1"'), ("m/s", 'm="1" s="-1"'), ("A", 'A="1"'), ("Pa", 'kg="1" m="-1" s="-2"'),
                       ("N", 'kg="1" m="1" s="-2"')))


def _archive(path: Path, ssd: str, scenario, extra: dict | None = None) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(SSD_NAME, ssd)
        for comp in scenario.components:
            zf.write(comp.fmu_path, f"resources/{Path(comp.fmu_path).name}")
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return path


@pytest.fixture(scope="module")
def pid_scenario(scenario_dir):
    from ehss_fmi.scenario import load_scenario

    scen = load_scenario(scenario_dir / "paper_step_200kg_pid.toml")
    return scen.with_experiment(stop=0.02, algorithm=Algorithm.GAUSS_SEIDEL, order=None)


def omsimulator_style_archive(scenario, path: Path) -> tuple[Path, str]:
    """``scenario`` written as OMSimulator exports it (also docs/examples/regenerate.py): a
    system-level .ssv with names component.variable, geometry everywhere, the step in
    oms:FixedStepMaster, OMSimulator's DefaultExperiment annotation; (the archive, its SSD)."""
    params = "".join(
        f'<ssv:Parameter name="{c.name}.{k}"><ssv:{"Real" if isinstance(v, float) else "Integer"} '
        f'value="{v!r}" /></ssv:Parameter>' for c in scenario.components for k, v in c.parameters.items())
    ssv = ('<?xml version="1.0" encoding="UTF-8"?><ssv:ParameterSet '
           'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
           'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" '
           f'name="parameters"><ssv:Parameters>{params}</ssv:Parameters></ssv:ParameterSet>')
    ssd = OMS_STYLE.format(components=_components_xml(scenario, "oms"),
                           connections=_connections_xml(scenario), units=UNITS_XML)
    return _archive(path, ssd, scenario, {"resources/pidloop.ssv": ssv}), ssd


def fmpy_style_archive(scenario, path: Path) -> Path:
    """``scenario`` written as FMPy's examples write archives (also docs/examples/regenerate.py):
    inline parameter values per component, implementation="CoSimulation", geometry, a layout
    annotation of another vendor on each component, no step."""
    ssd = (OMS_STYLE.replace('<ssd:ParameterBindings>\n      <ssd:ParameterBinding source="resources/pidloop.ssv" />\n'
                             "    </ssd:ParameterBindings>\n", "")
           .format(components=_components_xml(scenario, "fmpy"),
                   connections=_connections_xml(scenario), units=UNITS_XML))
    ssd = re.sub(r"<ssd:Annotations>\s*<ssc:Annotation type=\"org.openmodelica\">.*?</ssd:Annotations>", "",
                 ssd, flags=re.S)
    return _archive(path, ssd, scenario)


def test_omsimulator_style_archive_runs_like_the_scenario(pid_scenario, tmp_path, caplog):
    """System-level .ssv with names component.variable, geometry everywhere, the step in
    oms:FixedStepMaster, OMSimulator's DefaultExperiment annotation (ignored, noted)."""
    ssp, ssd = omsimulator_style_archive(pid_scenario, tmp_path / "pidloop.ssp")
    assert check_archive(ssp).problems == []  # also what OMSimulator would accept
    with caplog.at_level("WARNING", logger="ehss_fmi.ssp.read"):
        with open_ssp(ssp) as system:
            assert system.vendor_step == 1e-4 and system.settings.step is None
            lines = ssd.splitlines()
            line = next(i for i, text in enumerate(lines) if "resultFile" in text) - 1  # its ssc:Annotation
            assert system.notes == (f"{SSD_NAME} line {line}: annotation of type 'org.openmodelica' on "
                                    "DefaultExperiment ignored",)
    assert caplog.messages == [f"{ssp}: {system.notes[0]}"]
    via = run_ssp(ssp, None, figures=False)
    direct = run_scenario(pid_scenario, None, figures=False, build=False)
    assert len(via.result) == 201 and via.scenario.experiment.step == 1e-4
    assert via.scenario.experiment.algorithm.value == "jacobi"  # OMSimulator's fixed-step master
    _identical(direct.result, via.result, direct.result.dtype.names[1:])


def test_fmpy_style_archive_inline_parameters_and_foreign_annotation(pid_scenario, tmp_path):
    """Inline parameter values per component, implementation="CoSimulation", geometry, a
    layout annotation of another vendor (ignored, noted), no step: the FMUs' default."""
    from fmpy.ssp.ssd import read_ssd as fmpy_read_ssd

    ssp = fmpy_style_archive(pid_scenario, tmp_path / "fmpy_style.ssp")
    assert len(fmpy_read_ssd(str(ssp)).system.elements) == 3  # FMPy reads it too
    with open_ssp(ssp) as system:
        assert system.vendor_step is None
        assert [n.split(": ", 1)[1] for n in system.notes] == [
            "annotation of type 'com.example.layout' on Component ignored"] * 3
    via = run_ssp(ssp, None, figures=False)
    direct = run_scenario(pid_scenario, None, figures=False, build=False)
    _identical(direct.result, via.result, direct.result.dtype.names[1:])


# ------------------------------------------------------------------ export refusals


def test_export_refuses_parameters_an_fmu_rejects(step_scenario, tmp_path):
    out = tmp_path / "bad.ssp"
    bad = step_scenario.with_component("plant", parameters={"m": -1.0})
    with pytest.raises(ParameterRejectedError, match=r"component 'plant'.*m = -1\.0"):
        export_ssp(bad, out, build=False)
    assert list(tmp_path.iterdir()) == []  # no archive, no temporary file
    out.write_bytes(b"an earlier archive")
    with pytest.raises(ParameterRejectedError):
        export_ssp(bad, out, build=False)
    assert out.read_bytes() == b"an earlier archive" and list(tmp_path.iterdir()) == [out]


def test_cli_export_of_invalid_parameters_is_one_located_error(scenario_dir, tmp_path, capsys):
    text = (scenario_dir / "paper_step_200kg.toml").read_text(encoding="utf-8")
    toml = tmp_path / "negative_mass.toml"
    toml.write_text(text.replace("m = 200.0", "m = -1.0"), encoding="utf-8")
    out = tmp_path / "out" / "x.ssp"
    assert main(["export-ssp", str(toml), "-o", str(out), "--no-build"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"ehss-fmi export-ssp: error: {toml}: component 'plant': ")
    assert "m = -1.0" in err and "must be > 0" in err
    assert not out.exists()


def test_names_omsimulator_refuses_are_warned_about(step_scenario, tmp_path, caplog):
    odd = replace(step_scenario, name="_private")
    with caplog.at_level("WARNING", logger="ehss_fmi.ssp.write"):
        ssp = export_ssp(odd, tmp_path / "odd.ssp", build=False)
    assert caplog.messages == [f"{tmp_path / 'odd.ssp'}: OMSimulator accepts only names of letters, digits, "
                               "'_' and '-' starting with a letter; it will refuse '_private'"]
    assert check_archive(ssp).problems == ["model name '_private': not a valid ident",
                                           "system name '_private': not a valid ident"]
