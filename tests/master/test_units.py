"""Units converted, not only compared (issue 9 item 6), and units declared in a scenario
for FMUs without them (issue 11 item 2). FMUs from the C kit (tests/cfmus); expected
values are computed by hand from the unit factors (1 mm = 1e-3 m, 1 mA = 1e-3 A,
1 bar = 1e5 Pa, T[K] = T[degC] + 273.15)."""

from __future__ import annotations

import math

import pytest

from ehss_fmi.master import Component, Connection, Experiment, Recorder, System, SystemConsistencyError, simulate
from ehss_fmi.master.units import KNOWN_UNITS, UnitError, conversion
from ehss_fmi.scenario import parse_scenario

ENGINEERING = {"a_out": "mm", "b_out": "mA", "c_out": "bar", "d_out": "degC"}
SI = {"a_in": "m", "b_in": "A", "c_in": "Pa", "d_in": "K"}
SOURCE_VALUES = {"a_in": 2.5, "b_in": 40.0, "c_in": 3.0, "d_in": 20.0}
EXPECTED_SI = {"a_out": 2.5e-3, "b_out": 40e-3, "c_out": 3.0e5, "d_out": 293.15}


@pytest.mark.parametrize(("source", "target", "scale", "offset"), [
    ("mm", "m", 1e-3, 0.0), ("m", "mm", 1e3, 0.0), ("mA", "A", 1e-3, 0.0), ("bar", "Pa", 1e5, 0.0),
    ("bar", "kPa", 100.0, 0.0), ("degC", "K", 1.0, 273.15), ("K", "degC", 1.0, -273.15),
    ("rpm", "rad/s", 2 * math.pi / 60, 0.0), ("L/min", "m3/s", 1e-3 / 60, 0.0), ("MPa", "bar", 10.0, 0.0),
])
def test_conversion_factors_by_hand(source, target, scale, offset):
    s, o = conversion(KNOWN_UNITS[source], KNOWN_UNITS[target])
    assert s == pytest.approx(scale, rel=1e-15) and o == pytest.approx(offset, rel=1e-15, abs=1e-12)


def test_conversion_by_unit_names():
    assert conversion("mm", "m") == (1e-3, 0.0) and conversion("degC", "K") == (1.0, 273.15)
    with pytest.raises(UnitError, match=r"unknown unit 'furlong'"):
        conversion("furlong", "m")


def test_conversion_refuses_other_dimensions():
    with pytest.raises(UnitError, match=r"dimensions differ: mm is m, mA is A"):
        conversion(KNOWN_UNITS["mm"], KNOWN_UNITS["mA"])
    with pytest.raises(UnitError, match=r"bar is kg\.m-1\.s-2, N is kg\.m\.s-2"):
        conversion(KNOWN_UNITS["bar"], KNOWN_UNITS["N"])


def _chain(cfmu_kit, src_fmi=2, dst_fmi=2, src_units=ENGINEERING, dst_units=SI, unit_definitions=True,
           connections=None, components=None):
    src = cfmu_kit.units(src_fmi, units=src_units, unit_definitions=unit_definitions)
    dst = cfmu_kit.units(dst_fmi, units=dst_units, unit_definitions=unit_definitions)
    conns = connections or [Connection(f"src.{n}_out", f"dst.{n}_in") for n in "abcd"]
    components = components or {}
    return System([Component("src", src, SOURCE_VALUES, **components.get("src", {})),
                   Component("dst", dst, **components.get("dst", {}))], conns)


def _run(system):
    rec = Recorder([f"dst.{n}_out" for n in "abcd"])
    assert simulate(system, Experiment(stop=0.02, step=0.01), [rec]).completed
    return {f"{n}_out": rec.result[f"dst.{n}_out"][-1] for n in "abcd"}


@pytest.mark.parametrize(("src_fmi", "dst_fmi"), [(2, 2), (3, 3), (2, 3)])
def test_master_converts_between_declared_units(cfmu_kit, src_fmi, dst_fmi):
    system = _chain(cfmu_kit, src_fmi, dst_fmi)
    assert system.validate().warnings == ()
    got = _run(system)
    for name, value in EXPECTED_SI.items():
        # one multiplication (and one addition for degC): within 1 ulp of the hand value
        assert got[name] == pytest.approx(value, rel=2.3e-16), name
    scales = [(c.scale, c.offset) for c in system.converted_connections()]
    assert scales == [(1e-3, 0.0), (1e-3, 0.0), (1e5, 0.0), (1.0, 273.15)]


def test_units_known_by_name_only_are_converted_by_the_table(cfmu_kit):
    system = _chain(cfmu_kit, unit_definitions=False)   # <Unit name="mm"/>, no BaseUnit
    assert _run(system)["c_out"] == pytest.approx(3.0e5, rel=1e-16)


def test_explicit_scale_and_offset_override_the_units(cfmu_kit):
    conns = [Connection("src.a_out", "dst.a_in", scale=2.0), Connection("src.d_out", "dst.d_in", offset=1.0)]
    got = _run(_chain(cfmu_kit, connections=conns))
    assert got["a_out"] == 5.0 and got["d_out"] == 21.0


def test_different_dimensions_are_refused_naming_both_units(cfmu_kit):
    conns = [Connection("src.a_out", "dst.b_in"), Connection("src.c_out", "dst.a_in")]
    with pytest.raises(SystemConsistencyError) as info:
        _chain(cfmu_kit, connections=conns).validate()
    text = str(info.value)
    assert "connections[0]: unit dimensions differ: src.a_out [mm] is m, dst.b_in [A] is A" in text
    assert "connections[1]: unit dimensions differ: src.c_out [bar] is kg.m-1.s-2, dst.a_in [m] is m" in text


def test_explicit_scale_connects_different_dimensions_as_a_gain(cfmu_kit):
    """Issue 20: a metre-valued source on a newton input, with an explicit scale (N/m),
    is used as given, with a warning naming both units."""
    system = _chain(cfmu_kit, src_units={"a_out": "m"}, dst_units={"a_in": "N"},
                    connections=[Connection("src.a_out", "dst.a_in", scale=3e6)])
    warnings = [str(w) for w in system.validate().warnings if w.path.startswith("connections")]
    assert warnings == ["connections[0]: src.a_out [m] -> dst.a_in [N]: units of different dimensions (m, "
                        "kg.m.s-2): the explicit scale = 3000000.0, offset = 0.0 is used as given (a gain in N/m)"]
    assert system.converted_connections()[0].scale == 3e6
    assert _run(system)["a_out"] == 2.5 * 3e6  # the source holds 2.5 m: exactly 7.5e6 N


def test_unit_on_one_side_only_warns_naming_both_variables(cfmu_kit):
    system = _chain(cfmu_kit, dst_units={"a_in": "m"}, connections=[Connection("src.b_out", "dst.b_in"),
                                                                    Connection("src.a_out", "dst.a_in")])
    warnings = [str(w) for w in system.validate().warnings if w.path.startswith("connections")]
    assert warnings == ["connections[0]: src.b_out [mA] -> dst.b_in (no unit): a unit on one side only; declare "
                        "the missing unit (components.<name>.units) or give scale/offset"]


def test_declared_units_make_a_unitless_fmu_convert(cfmu_kit):
    # the vendor FMU declares no units; the scenario declares them (issue 11 item 2)
    system = _chain(cfmu_kit, src_units={}, components={"src": {"units": ENGINEERING}})
    assert [w for w in system.validate().warnings if w.path.startswith("connections")] == []
    got = _run(system)
    assert got["a_out"] == pytest.approx(2.5e-3, rel=2.3e-16) and got["d_out"] == pytest.approx(293.15, rel=2.3e-16)
    assert system.variable_unit(system.connections[0].source).declared


def test_bad_declarations_are_located(cfmu_kit):
    system = _chain(cfmu_kit, src_units={"a_out": "mm"},
                    components={"src": {"units": {"a_out": "m", "b_out": "furlong", "nope": "mm"},
                                        "descriptions": {"ghost": "x"}}})
    with pytest.raises(SystemConsistencyError) as info:
        system.validate()
    text = str(info.value)
    assert "components.src.units.a_out: 'm' conflicts with the unit 'mm' that KitUnits2.fmu declares for 'a_out'" in text
    assert "components.src.units.b_out: unknown unit 'furlong': use one the FMU defines or one of 1, m, mm" in text
    assert "components.src.units.nope: KitUnits2 has no variable 'nope'" in text
    assert "components.src.descriptions.ghost: KitUnits2 has no variable 'ghost'" in text


def test_scenario_units_key(cfmu_kit, tmp_path):
    src = cfmu_kit.units(2)
    dst = cfmu_kit.units(2, units=SI)
    text = f'''
[scenario]
name = "vendor_units"
[components.vendor]
fmu = "{src}"
parameters = {{ a_in = 2.5 }}
units = {{ a_out = "mm", b_out = "mA" }}
descriptions = {{ a_out = "spool position" }}
[components.dst]
fmu = "{dst}"
[[connections]]
source = "vendor.a_out"
target = "dst.a_in"
[experiment]
stop = 0.02
communication_step = 0.01
[output]
variables = ["dst.a_out"]
'''
    scenario = parse_scenario(text, tmp_path / "vendor_units.toml")
    comp = scenario.component("vendor")
    assert dict(comp.units) == {"a_out": "mm", "b_out": "mA"} and dict(comp.descriptions) == {"a_out": "spool position"}
    assert scenario.connections[0].explicit is False
    rec = scenario.recorder()
    with scenario.execution([rec]) as run:
        run.run()
    assert rec.result["dst.a_out"][-1] == pytest.approx(2.5e-3, rel=2.3e-16)


def test_odd_names_connect_and_convert(cfmu_kit):
    # vendor names with dots, brackets and spaces (FMI 2.0 flat names, scalars)
    src = cfmu_kit.units(2, units={"a_out": "mm", "b_out": "bar"},
                         rename={"a_out": "valve.spool[1] pos", "b_out": "p[2]", "a_in": "cmd in"})
    dst = cfmu_kit.units(2, units=SI)
    system = System([Component("vendor", src, {"cmd in": 4.0, "b_in": 0.5}), Component("dst", dst)],
                    [Connection("vendor.valve.spool[1] pos", "dst.a_in"), Connection("vendor.p[2]", "dst.c_in")])
    assert [c.scale for c in system.converted_connections()] == [1e-3, 1e5]
    rec = Recorder(["dst.a_out", "dst.c_out", "vendor.valve.spool[1] pos"])
    assert simulate(system, Experiment(stop=0.01, step=0.01), [rec]).completed
    assert rec.result["dst.a_out"][-1] == pytest.approx(4e-3, rel=2.3e-16)
    assert rec.result["dst.c_out"][-1] == 5e4
    assert rec.result["vendor.valve.spool[1] pos"][-1] == 4.0


def test_relative_quantities_take_no_offset(cfmu_kit):
    # a temperature difference in degC is the same difference in K
    src = cfmu_kit.units(2, units={"d_out": "degC"}, relative=("d_out",))
    dst = cfmu_kit.units(2, units={"d_in": "K"})
    system = System([Component("src", src, {"d_in": 20.0}), Component("dst", dst)], [Connection("src.d_out", "dst.d_in")])
    assert [(c.scale, c.offset) for c in system.converted_connections()] == [(1.0, 0.0)]
    rec = Recorder(["dst.d_out"])
    assert simulate(system, Experiment(stop=0.01, step=0.01), [rec]).completed
    assert rec.result["dst.d_out"][-1] == 20.0
