"""SSP import beyond one flat system: nesting, system connectors, pass-throughs, signal
dictionaries, every transformation, parameters in every SSP form, vendor settings (OSP),
SSP 2.0. The archives are written here (ssp_builder) around the C kit's FMUs, whose
equations are copies (``T_output = T_input``, ``T_parameter_output = T_parameter``) and
``Real_integral += h * Real_input``, so every expected value is computed by hand; the
nested archive is also compared with the same system written flat (a TOML scenario).
"""
from __future__ import annotations

import numpy as np
import pytest

from ehss_fmi.cli import main
from ehss_fmi.master import Algorithm, VariableRef
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import load_scenario
from ehss_fmi.ssp import SspFormatError, open_ssp, run_ssp
from ssp_builder import (bindings, component, connection, connector, connectors, inline_binding, linear,
                         mapping_transformation, parameter_set, source_binding, ssd, system, write_archive)

FT = "resources/KitFeedthrough.fmu"


@pytest.fixture(scope="module")
def ft2(cfmu_kit):
    return cfmu_kit.feedthrough(2)


def _ft(name: str, conns: str, binds: str = "", extra: str = "") -> str:
    return component(name, FT, conns, binds, extra)


# -- nesting three deep, system connectors both ways, a pass-through, units and LT order

def _nested_ssd() -> str:
    core = system("Core", _ft("ft", connectors(connector("Real_input", "input", unit="mm"),
                                               connector("Real_output", "output", unit="mm"))),
                  connectors(connector("u", "input"), connector("y", "output"),
                             connector("pass_in", "input", "Integer"), connector("pass_out", "output", "Integer")),
                  connection(".u", "ft.Real_input") + connection("ft.Real_output", ".y")
                  + connection(".pass_in", ".pass_out"))  # connector to connector
    inner = system("Inner", core, connectors(connector("u", "input"), connector("y", "output"),
                                             connector("p", "input", "Integer"), connector("q", "output", "Integer")),
                   connection(".u", "Core.u") + connection("Core.y", ".y")
                   + connection(".p", "Core.pass_in") + connection("Core.pass_out", ".q"))
    sut = system("SuT", inner, connectors(connector("u_in", "input", unit="mm"), connector("y_out", "output", unit="m"),
                                          connector("p", "input", "Integer"), connector("q", "output", "Integer")),
                 connection(".u_in", "Inner.u") + connection("Inner.y", ".y_out", linear(0.5, -1.0))
                 + connection(".p", "Inner.p") + connection("Inner.q", ".q"))
    src = _ft("src", connectors(connector("Real_parameter", "parameter", unit="m"),
                                connector("Real_parameter_output", "output", unit="m"),
                                connector("Integer_counter", "output", "Integer")),
              bindings(source_binding("resources/src.ssv")))
    sink = _ft("sink", connectors(connector("Real_input", "input", unit="m"), connector("Real_output", "output", unit="m"),
                                  connector("Integer_input", "input", "Integer"),
                                  connector("Integer_output", "output", "Integer")))
    root = system("Root", src + sut + sink, connectors(connector("y", "output", unit="m")),
                  connection("src.Real_parameter_output", "SuT.u_in", linear(2.0, 1.0))
                  + connection("SuT.y_out", "sink.Real_input") + connection("src.Integer_counter", "SuT.p")
                  + connection("SuT.q", "sink.Integer_input") + connection("sink.Real_output", ".y"))
    return ssd("nested", root)


def test_nested_three_deep_through_system_connectors_and_a_pass_through(ft2, tmp_path):
    path = write_archive(tmp_path / "nested.ssp", _nested_ssd(), {FT: ft2},
                         {"resources/src.ssv": parameter_set("src", {"Real_parameter": ("Real", (2.5, "m"))},
                                                             '<ssv:Units><ssc:Unit name="m"><ssc:BaseUnit m="1"/>'
                                                             "</ssc:Unit></ssv:Units>")})
    with open_ssp(path) as sys_:
        assert [c.name for c in sys_.components] == ["src", "SuT.Inner.Core.ft", "sink"]
        conns = {(str(c.source), str(c.target)): (c.factor, c.offset) for c in sys_.connections}
        # 2.5 m -> mm (x1000, SSP's unit conversion first), then LT x2 + 1 mm
        assert conns[("src.Real_parameter_output", "SuT.Inner.Core.ft.Real_input")] == (2000.0, 1.0)
        # mm -> m (x0.001) at SuT.y_out, then LT x0.5 - 1
        assert conns[("SuT.Inner.Core.ft.Real_output", "sink.Real_input")] == pytest.approx((0.5e-3, -1.0), rel=1e-15)
        # the pass-through: Core.pass_in -> Core.pass_out, no FMU in between
        assert conns[("src.Integer_counter", "sink.Integer_input")] == (1.0, 0.0)
        assert sys_.root_outputs == {"y": VariableRef("sink", "Real_output")}
    out = run_ssp(path, None, figures=False)
    r = out.result
    ft_in = 2.0 * 2500.0 + 1.0                   # mm
    assert np.all(r["SuT.Inner.Core.ft.Real_output"] == ft_in)
    assert np.all(r["sink.Real_output"] == pytest.approx(0.5 * ft_in * 1e-3 - 1.0, rel=1e-15))  # 1.5005 m, not 2.4995
    assert np.array_equal(r["sink.Integer_output"], r["src.Integer_counter"])  # Gauss-Seidel: the same step
    assert "sink.Real_output" in r.dtype.names   # the root output connector's driver is recorded

    flat = tmp_path / "flat.toml"
    flat.write_text(f'''
[scenario]
name = "flat"
[components.src]
fmu = "{ft2}"
parameters = {{ Real_parameter = 2.5 }}
[components.ft]
fmu = "{ft2}"
[components.sink]
fmu = "{ft2}"
[[connections]]
source = "src.Real_parameter_output"
target = "ft.Real_input"
scale = 2000.0
offset = 1.0
[[connections]]
source = "ft.Real_output"
target = "sink.Real_input"
scale = {0.5 * 1e-3!r}
offset = -1.0
[[connections]]
source = "src.Integer_counter"
target = "sink.Integer_input"
[experiment]
stop = 0.1
communication_step = 0.01
algorithm = "gauss-seidel"
[output]
variables = ["sink.Real_output", "sink.Integer_output", "ft.Real_output"]
''', encoding="utf-8")
    direct = run_scenario(load_scenario(flat), None, figures=False, build=False).result
    for name in ("sink.Real_output", "sink.Integer_output"):
        assert np.array_equal(r[name], direct[name]), name
    assert np.array_equal(r["SuT.Inner.Core.ft.Real_output"], direct["ft.Real_output"])


def test_info_shows_the_flat_system_by_path(ft2, tmp_path, capsys):
    path = write_archive(tmp_path / "nested.ssp", _nested_ssd(), {FT: ft2},
                         {"resources/src.ssv": parameter_set("src", {"Real_parameter": ("Real", 2.5)})})
    assert main(["info", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "system: nested (SSP 1.0)" in lines
    assert "  SuT.Inner.Core.ft  resources/KitFeedthrough.fmu" in lines
    assert "  src.Real_parameter_output -> SuT.Inner.Core.ft.Real_input  x2000 +1" in lines
    assert "root system outputs: y = sink.Real_output" in lines


BUS = ('<ssb:SignalDictionary version="1.0" {ns}><ssb:DictionaryEntry name="speed">'
       '<ssc:Real unit="m"/></ssb:DictionaryEntry></ssb:SignalDictionary>')


@pytest.mark.parametrize("by_source", [False, True])
def test_signal_dictionary_carries_a_signal_between_references(ft2, tmp_path, by_source):
    from ssp_builder import NS

    if by_source:  # an .ssb entry of the archive
        dictionary = ('<ssd:SignalDictionaries><ssd:SignalDictionary name="bus" source="resources/bus.ssb"/>'
                      "</ssd:SignalDictionaries>")
        extra = {"resources/bus.ssb": '<?xml version="1.0" encoding="UTF-8"?>' + BUS.format(ns=NS)}
    else:
        dictionary = ('<ssd:SignalDictionaries><ssd:SignalDictionary name="bus">' + BUS.format(ns="")
                      + "</ssd:SignalDictionary></ssd:SignalDictionaries>")
        extra = {}
    refs = ('<ssd:SignalDictionaryReference name="w" dictionary="bus">'
            + connectors(connector("speed", "input", unit="m")) + "</ssd:SignalDictionaryReference>"
            '<ssd:SignalDictionaryReference name="r" dictionary="bus">'
            + connectors(connector("speed", "output", unit="m")) + "</ssd:SignalDictionaryReference>")
    a = _ft("a", connectors(connector("Real_parameter_output", "output", unit="m")),
            bindings(inline_binding(parameter_set("a", {"Real_parameter": ("Real", 0.75)}))))
    b = _ft("b", connectors(connector("Real_input", "input", unit="mm"), connector("Real_output", "output")))
    text = ssd("dict", system("Root", a + b + refs, "", connection("a.Real_parameter_output", "w.speed")
                              + connection("r.speed", "b.Real_input"), extra=dictionary))
    out = run_ssp(write_archive(tmp_path / "dict.ssp", text, {FT: ft2}, extra), None, figures=False)
    assert np.all(out.result["b.Real_output"] == 750.0)  # 0.75 m through the bus, converted to mm


# -- every transformation, and mappings composed through a system boundary

def test_every_connection_transformation(ft2, tmp_path):
    a = _ft("a", connectors(*(connector(f"{t}_parameter_output", "output", t) for t in ("Real", "Integer", "Boolean",
                                                                                     "Enumeration"))),
            bindings(inline_binding(parameter_set("a", {"Integer_parameter": ("Integer", 7),
                                                        "Boolean_parameter": ("Boolean", True),
                                                        "Enumeration_parameter": ("Enumeration", "Option1")}))))
    b = _ft("b", connectors(*(connector(f"{t}_{io}", k, t) for t in ("Real", "Integer", "Boolean", "Enumeration")
                              for io, k in (("input", "input"), ("output", "output")))))
    box = system("Box", "", connectors(connector("i", "input", "Integer"), connector("o", "output", "Integer")),
                 connection(".i", ".o", mapping_transformation("Integer", [(42, 5)])))
    c = _ft("c", connectors(connector("Integer_input", "input", "Integer"), connector("Integer_output", "output", "Integer")))
    text = ssd("transforms", system("Root", a + b + box + c, "", (
        connection("a.Real_parameter_output", "b.Real_input", linear(-2.0, 0.5))
        + connection("a.Integer_parameter_output", "b.Integer_input", mapping_transformation("Integer", [(7, 42), (1, 2)]))
        + connection("a.Boolean_parameter_output", "b.Boolean_input", mapping_transformation("Boolean", [(True, False)]))
        + connection("a.Enumeration_parameter_output", "b.Enumeration_input",
                     mapping_transformation("Enumeration", [("Option1", "Option3")]))
        + connection("a.Integer_parameter_output", "Box.i", mapping_transformation("Integer", [(7, 42)]))
        + connection("Box.o", "c.Integer_input"))))
    out = run_ssp(write_archive(tmp_path / "t.ssp", text, {FT: ft2}), None, figures=False).result
    assert np.all(out["b.Real_output"] == -2.0 * 1.5 + 0.5)   # Real_parameter keeps its start, 1.5
    assert np.all(out["b.Integer_output"] == 42)
    assert np.all(out["b.Boolean_output"] == 0)
    assert np.all(out["b.Enumeration_output"] == 3)
    assert np.all(out["c.Integer_output"] == 5)               # 7 -> 42 outside the box, 42 -> 5 inside


def test_a_transformation_on_the_wrong_type_is_a_located_error(ft2, tmp_path):
    a = _ft("a", connectors(connector("Integer_parameter_output", "output", "Integer")))
    b = _ft("b", connectors(connector("Integer_input", "input", "Integer")))
    text = ssd("bad", system("Root", a + b, "", connection("a.Integer_parameter_output", "b.Integer_input",
                                                           linear(2.0))))
    with pytest.raises(SspFormatError, match=r"\[SystemStructure\.ssd line \d+\]: LinearTransformation on a\.Integer_parameter_output of "
                                             r"type Integer"):
        run_ssp(write_archive(tmp_path / "bad.ssp", text, {FT: ft2}), None, figures=False)


# -- parameters: .ssm, system bindings with prefix, levels, system parameter connectors, named sets

SSM = ('<ssm:ParameterMapping version="1.0" xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping" '
       'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon">'
       '<ssm:MappingEntry source="gain" target="Real_parameter"><ssc:LinearTransformation factor="10"/></ssm:MappingEntry>'
       '<ssm:MappingEntry source="count" target="Integer_parameter"><ssc:IntegerMappingTransformation>'
       '<ssc:MapEntry source="7" target="42"/></ssc:IntegerMappingTransformation></ssm:MappingEntry>'
       '<ssm:MappingEntry source="flag" target="Boolean_parameter"><ssc:BooleanMappingTransformation>'
       '<ssc:MapEntry source="true" target="false"/></ssc:BooleanMappingTransformation></ssm:MappingEntry>'
       '<ssm:MappingEntry source="mode" target="Enumeration_parameter"><ssc:EnumerationMappingTransformation>'
       '<ssc:MapEntry source="Option1" target="Option3"/></ssc:EnumerationMappingTransformation></ssm:MappingEntry>'
       "</ssm:ParameterMapping>")

OUTPUTS = connectors(*(connector(f"{t}_parameter_output", "output", t) for t in ("Real", "Integer", "Boolean",
                                                                               "String", "Enumeration")))


def test_parameter_mapping_levels_prefix_and_system_parameter_connectors(ft2, tmp_path):
    mapped = _ft("mapped", OUTPUTS, bindings(source_binding(
        "resources/m.ssv", mapping='<ssd:ParameterMapping source="resources/m.ssm"/>')))
    # a component binding says 1.0; its system's binding (higher level, bare names + prefix) says 3.0
    low = _ft("low", connectors(connector("Real_parameter_output", "output")),
              bindings(inline_binding(parameter_set("low", {"Real_parameter": ("Real", 1.0)}))))
    fed = _ft("fed", connectors(connector("Real_parameter", "parameter", unit="mm"),
                                connector("Real_parameter_output", "output")))
    sub = system("Sub", low + fed, connectors(connector("k", "parameter", unit="m")),
                 connection(".k", "fed.Real_parameter", linear(3.0)),
                 bindings(inline_binding(parameter_set("sub", {"Real_parameter": ("Real", 3.0)}), prefix="low."),
                          inline_binding(parameter_set("k", {"k": ("Real", 0.004)}))))
    text = ssd("params", system("Root", mapped + sub, ""))
    files = {"resources/m.ssv": parameter_set("m", {"gain": ("Real", 0.25), "count": ("Integer", 7),
                                                    "flag": ("Boolean", True), "mode": ("Enumeration", "Option1"),
                                                    "String_parameter": ("String", "not mapped")}),
             "resources/m.ssm": SSM}
    out = run_ssp(write_archive(tmp_path / "p.ssp", text, {FT: ft2}, files), None, figures=False,
                  variables=["mapped.Real_parameter_output", "mapped.Integer_parameter_output",
                             "mapped.Boolean_parameter_output", "mapped.String_parameter_output",
                             "mapped.Enumeration_parameter_output", "Sub.low.Real_parameter_output",
                             "Sub.fed.Real_parameter_output"]).result
    assert out["mapped.Real_parameter_output"][0] == 2.5          # 0.25 renamed, x10
    assert out["mapped.Integer_parameter_output"][0] == 42
    assert out["mapped.Boolean_parameter_output"][0] == 0
    assert out["mapped.Enumeration_parameter_output"][0] == 3
    assert out["mapped.String_parameter_output"][0] == "kit-3"    # not in the mapping: not applied (start value)
    assert out["Sub.low.Real_parameter_output"][0] == 3.0         # the system level wins
    assert out["Sub.fed.Real_parameter_output"][0] == pytest.approx(12.0, rel=1e-15)  # 0.004 m -> 4 mm, x3


def test_named_parameter_sets_and_the_default(ft2, tmp_path):
    comp = _ft("a", connectors(connector("Real_parameter_output", "output")), bindings(
        inline_binding(parameter_set("light", {"Real_parameter": ("Real", 1.0)})),
        inline_binding(parameter_set("heavy", {"Real_parameter": ("Real", 9.0)}))))
    path = write_archive(tmp_path / "sets.ssp", ssd("sets", system("Root", comp, "")), {FT: ft2})
    with open_ssp(path) as sys_:
        assert sys_.parameter_sets == ("light", "heavy")
        assert sys_.component("a").parameters == {"Real_parameter": 9.0}  # default: every binding, later wins
    with open_ssp(path, parameter_set="light") as sys_:
        assert sys_.component("a").parameters == {"Real_parameter": 1.0}
    with pytest.raises(SspFormatError, match=r"no parameter set named 'medium' \(sets: heavy, light\)"):
        with open_ssp(path, parameter_set="medium"):
            pass


# -- vendor settings: an OSP archive; the command line

OSP_EXPERIMENT = ('<ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm '
                  'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">'
                  '<osp:FixedStepAlgorithm baseStepSize="0.02"/></osp:Algorithm></ssc:Annotation>')
OSP_HINT = ('<ssd:Annotations><ssc:Annotation type="com.opensimulationplatform"><osp:StepSizeHint '
            'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations" value="0.04"/></ssc:Annotation>'
            "</ssd:Annotations>")


def _osp_archive(ft2, tmp_path):
    a = _ft("a", connectors(connector("Integer_counter", "output", "Integer")))
    slow = _ft("slow", connectors(connector("Integer_counter", "output", "Integer")), extra=OSP_HINT)
    b, c = (_ft(n, connectors(connector("Integer_input", "input", "Integer"), connector("Integer_output", "output", "Integer")))
            for n in "bc")
    text = ssd("osp", system("Root", a + slow + b + c, "", connection("a.Integer_counter", "b.Integer_input")
                             + connection("b.Integer_output", "c.Integer_input")),
               stop=0.2, experiment_annotation=OSP_EXPERIMENT)
    return write_archive(tmp_path / "osp.ssp", text, {FT: ft2})


def test_osp_archive_runs_with_its_step_multiples_and_delayed_jacobi(ft2, tmp_path):
    path = _osp_archive(ft2, tmp_path)
    chosen = []
    out = run_ssp(path, None, figures=False, on_choice=chosen.append)
    assert str(chosen[0]) == ("communication step 0.02 s (OSP annotation), algorithm jacobi-delayed (OSP annotation)")
    r = out.result
    assert r["time"][-1] == pytest.approx(0.2) and len(r) == 11             # 10 steps of 0.02 s
    assert list(r["a.Integer_counter"]) == list(range(11))                  # +1 per doStep
    assert list(r["slow.Integer_counter"]) == [n // 2 for n in range(11)]  # 0.04 s hint: every 2nd step
    # delayed Jacobi: b's output is read before its new input is written, so c (fed through
    # b's feedthrough) is one step late; Gauss-Seidel gives the counter in the same step
    assert list(r["b.Integer_output"]) == list(range(11))
    assert list(r["c.Integer_output"]) == [0] + list(range(10))
    gs = run_ssp(path, None, figures=False, algorithm=Algorithm.GAUSS_SEIDEL).result
    assert np.array_equal(gs["c.Integer_output"], gs["a.Integer_counter"])


def test_run_command_takes_experiment_options_and_prints_its_choice(ft2, tmp_path, capsys):
    path = _osp_archive(ft2, tmp_path)
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--stop", "0.1", "--step", "0.01",
                 "--algorithm", "gauss-seidel", "--start", "0.0"]) == 0
    text = capsys.readouterr().out
    assert "osp.ssp: communication step 0.01 s (given), algorithm gauss-seidel (given)" in text
    assert "10 steps to t = 0.1 s" in text
    assert main(["run", str(path), "--out", str(tmp_path / "o2"), "--parameter-set", "nope"]) == 1
    assert "no parameter set named 'nope' (sets: none)" in capsys.readouterr().err


def test_osp_archive_agrees_with_ecos(ft2, tmp_path):
    """ecos (an OSP host) runs the same archive: delayed Jacobi gives the same values for a,
    b and c. The step-hinted component differs by one base step, as documented: ecos shows
    a slow FMU's output after its doStep from t_n to t_n + 2h already at t_n + h; we show it
    at t_n + 2h, the time it belongs to."""
    from interop_helpers import ecos_integer_columns, find_ecos

    ecos = find_ecos()
    if ecos is None:
        pytest.skip("ecos not on PATH and EHSS_FMI_ECOS not set (tests/native/setup_ecos.sh)")
    path = _osp_archive(ft2, tmp_path)
    names = ("a.Integer_counter", "b.Integer_output", "c.Integer_output")
    theirs = ecos_integer_columns(ecos, path, tmp_path / "ecos", 0.02, 0.2, (*names, "slow.Integer_counter"))
    ours = run_ssp(path, None, figures=False).result
    for name in names:
        assert theirs[name] == list(ours[name]), name
    assert theirs["slow.Integer_counter"][:-1] == list(ours["slow.Integer_counter"][1:])


def test_sweep_overrides_name_nested_components_by_path(ft2, tmp_path):
    """A sweep's ``component.parameter`` names a nested component by its path
    (``SuT.Inner.Core.ft.Real_parameter``), split after the longest component name."""
    from ehss_fmi.ssp import to_scenario
    from ehss_fmi.sweep.cases import Case
    from ehss_fmi.sweep.runner import apply_case

    path = write_archive(tmp_path / "nested.ssp", _nested_ssd(), {FT: ft2},
                         {"resources/src.ssv": parameter_set("src", {"Real_parameter": ("Real", 2.5)})})
    with open_ssp(path) as sys_:
        scenario = to_scenario(sys_)
    case = Case(0, "0" * 16, "base", str(path), (("SuT.Inner.Core.ft.Real_parameter", 9.0),), (), (), 1, None, ())
    swept = apply_case(scenario, case)
    (ft,) = [c for c in swept.components if c.name == "SuT.Inner.Core.ft"]
    assert dict(ft.parameters) == {"Real_parameter": 9.0}
