"""The C test FMU kit itself, checked with FMPy alone (no ehss_fmi master involved):
each model against values computed by hand from its equations (tests/cfmus/README.md)."""

from __future__ import annotations

import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.model_description import read_model_description

from .kit import FMI3_NUMERIC, Capabilities, fast, feedthrough


def _open(path, tmp_path, name="inst"):
    md = read_model_description(str(path))
    unzip = fmpy.extract(str(path), unzipdir=str(tmp_path / name))
    cls = FMU3Slave if md.fmiVersion.startswith("3") else FMU2Slave
    fmu = cls(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    return md, fmu


def _plain_exception(call, *args, **kwargs) -> str:
    """FMPy reports a failed instantiation (and an unsupported platform) with a plain
    ``Exception``; return its message (fails if nothing or something else is raised)."""
    try:
        call(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - FMPy raises exactly Exception here
        assert type(exc) is Exception, f"unexpected {type(exc).__name__}: {exc}"
        return str(exc)
    raise AssertionError(f"{call} did not fail")


def test_fmi2_feedthrough_every_type_by_simulate_fmu(cfmu_kit):
    path = cfmu_kit.feedthrough(2)
    md = read_model_description(str(path), validate=True)
    assert {v.type for v in md.modelVariables} == {"Real", "Integer", "Boolean", "String", "Enumeration"}
    h, n = 0.01, 7
    starts = {"Real_input": 2.5, "Integer_input": -12, "Boolean_input": True, "Enumeration_input": 3,
              "Real_parameter": -1.25, "Integer_parameter": 41, "Real_fixed_parameter": 8.0}
    r = fmpy.simulate_fmu(str(path), stop_time=n * h, step_size=h, output_interval=h, start_values=starts)
    last = r[-1]
    assert last["Real_output"] == 2.5 and last["Integer_output"] == -12 and last["Enumeration_output"] == 3
    assert bool(last["Boolean_output"]) is True
    assert last["Real_parameter_output"] == -1.25 and last["Integer_parameter_output"] == 41
    assert last["Real_fixed_parameter_output"] == 8.0
    # x += h * u each step: n steps of 0.01 * 2.5, summed in floating point
    assert last["Real_integral"] == pytest.approx(n * h * 2.5, rel=1e-14)
    assert last["Integer_counter"] == n
    assert np.array_equal(r["Integer_counter"], np.arange(n + 1))


def test_fmi3_feedthrough_every_type_and_arrays(cfmu_kit, tmp_path):
    path = cfmu_kit.feedthrough(3)
    md = read_model_description(str(path), validate=True)
    types = {v.type for v in md.modelVariables}
    assert types == {*FMI3_NUMERIC, "Boolean", "String", "Binary", "Enumeration"}
    md, fmu = _open(path, tmp_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu.instantiate()
    fmu.setUInt64([vr["n"]], [5])          # structural parameter, before initialization
    fmu.enterInitializationMode(startTime=0.0)
    fmu.setInt8([vr["Int8_input"]], [-128])
    fmu.setUInt64([vr["UInt64_input"]], [2**64 - 1])
    fmu.setInt64([vr["Int64_input"]], [-2**63])
    fmu.setFloat32([vr["Float32_input"]], [0.1])
    fmu.setString([vr["String_input"]], ["grüße"])
    fmu.setBinary([vr["Binary_input"]], [b"\x00\x01\xff"])
    fmu.setFloat64([vr["Float64_matrix_input"]], [0.5] * 6)
    fmu.setFloat64([vr["Float64_vector_parameter"]], [1.0, 2.0, 3.0, 4.0, 5.0])
    fmu.setFloat64([vr["Float64_vector_input"]], [0.25] * 5)
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 0.1)
    assert fmu.getInt8([vr["Int8_output"]]) == [-128]
    assert fmu.getUInt64([vr["UInt64_output"]]) == [2**64 - 1]
    assert fmu.getInt64([vr["Int64_output"]]) == [-2**63]
    assert fmu.getFloat32([vr["Float32_output"]])[0] == np.float32(0.1)
    assert fmu.getString([vr["String_output"]]) == ["grüße"]
    assert fmu.getBinary([vr["Binary_output"]]) == [b"\x00\x01\xff"]
    assert fmu.getBinary([vr["Binary_parameter_output"]]) == [bytes([0x0A, 0x0B + 12])]
    assert fmu.getFloat64([vr["Float64_matrix_output"]], nValues=6) == [1.5, 2.5, 3.5, 4.5, 5.5, 6.5]
    assert fmu.getFloat64([vr["Float64_vector_output"]], nValues=5) == [1.25, 2.25, 3.25, 4.25, 5.25]
    with pytest.raises(fmpy.fmi1.FMICallException):   # the array has 5 elements now, not 1
        fmu.getFloat64([vr["Float64_vector_output"]])
    assert fmu.getFloat64([vr["time"]]) == [0.1]
    fmu.terminate()
    fmu.freeInstance()


def test_fmi3_clock_variant_is_a_valid_fmu(cfmu_kit):
    path = cfmu_kit.feedthrough(3, clock=True)
    md = read_model_description(str(path), validate=True)
    assert [(v.name, v.causality) for v in md.modelVariables if v.type == "Clock"] == [("clock", "input")]
    r = fmpy.simulate_fmu(str(path), stop_time=0.02, step_size=0.01, start_values={"Int16_input": -7})
    assert r["Int16_output"][-1] == -7


def test_fast_lag_matches_closed_form(cfmu_kit):
    h, n, tau, u = 1e-3, 50, 0.01, 3.0
    r = fmpy.simulate_fmu(str(cfmu_kit.fast(2)), stop_time=n * h, step_size=h, output_interval=h,
                          start_values={"u1": u, "k": 4.0})
    # y_{k+1} = y_k + h (u - y_k) / tau  =>  y_n = u (1 - (1 - h/tau)^n)
    assert r["y1"][-1] == pytest.approx(u * (1 - (1 - h / tau) ** n), rel=1e-12)
    assert r["g1"][-1] == 12.0 and r["y2"][-1] == 0.0


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_van_der_pol_is_explicit_euler(cfmu_kit, tmp_path, fmi_version):
    md, slave = _open(cfmu_kit.van_der_pol(fmi_version), tmp_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    get = slave.getReal if fmi_version == 2 else slave.getFloat64
    slave.instantiate()
    if fmi_version == 2:
        slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    h, x0, x1, mu = 1e-3, 2.0, 0.0, 1.0  # the model's start values
    try:
        for n in range(200):
            # the same IEEE double operations in the same order (no fused multiply-add on x86-64 at -O2)
            assert get([vr["x0"], vr["x1"]]) == [x0, x1], n
            slave.doStep(n * h, h)
            x0, x1 = x0 + h * x1, x1 + h * (mu * (1.0 - x0 * x0) * x1 - x0)
    finally:
        slave.terminate()
        slave.freeInstance()
    assert 1.9 < x0 < 2.0 and -0.4 < x1 < -0.2  # moving back from x0 = 2 as the oscillator does


def test_capability_flags_are_declared_and_enforced(cfmu_kit, tmp_path):
    caps = Capabilities(variable_step=False, get_set_state=False, once_per_process=True, needs_execution_tool=True)
    path = cfmu_kit.feedthrough(2, capabilities=caps)
    md, fmu = _open(path, tmp_path, "a")
    cs = md.coSimulation
    assert (cs.canHandleVariableCommunicationStepSize, cs.canGetAndSetFMUstate,
            cs.canBeInstantiatedOnlyOncePerProcess, cs.needsExecutionTool) == (False, False, True, True)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 0.01)
    with pytest.raises(fmpy.fmi1.FMICallException):
        fmu.doStep(0.01, 0.02)          # another step size
    with pytest.raises(fmpy.fmi1.FMICallException):
        fmu.getFMUstate()
    # a second instance from the same shared library is refused
    again = FMU2Slave(guid=md.guid, unzipDirectory=fmu.unzipDirectory, modelIdentifier=cs.modelIdentifier, instanceName="c")
    assert "Failed to instantiate" in _plain_exception(again.instantiate)
    fmu.terminate()
    fmu.freeInstance()


def test_state_get_set_rolls_back(cfmu_kit, tmp_path):
    md, fmu = _open(cfmu_kit.feedthrough(3), tmp_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu.instantiate()
    fmu.enterInitializationMode(startTime=0.0)
    fmu.setFloat64([vr["Float64_input"]], [2.0])
    fmu.setString([vr["String_input"]], ["before"])
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 0.5)
    state = fmu.getFMUState()
    fmu.setString([vr["String_input"]], ["after"])
    fmu.doStep(0.5, 0.5)
    assert fmu.getFloat64([vr["Float64_integral"]]) == [2.0]
    fmu.setFMUState(state)
    assert fmu.getFloat64([vr["Float64_integral"]]) == [1.0]
    assert fmu.getString([vr["String_output"]]) == ["before"]
    assert fmu.getInt32([vr["Int32_counter"]]) == [1]
    fmu.doStep(0.5, 0.25)
    assert fmu.getFloat64([vr["Float64_integral"]]) == [1.5]
    fmu.freeFMUState(state)
    fmu.terminate()
    fmu.freeInstance()


def test_fmi3_event_mode_and_early_return_only_when_declared(cfmu_kit, tmp_path):
    md, fmu = _open(cfmu_kit.feedthrough(3), tmp_path, "plain")
    assert (md.coSimulation.hasEventMode, md.coSimulation.mightReturnEarlyFromDoStep) == (False, False)
    assert "Failed to instantiate" in _plain_exception(fmu.instantiate, eventModeUsed=True)
    path = cfmu_kit.feedthrough(3, capabilities=Capabilities(event_mode=True, early_return=True))
    md, fmu = _open(path, tmp_path, "events")
    assert (md.coSimulation.hasEventMode, md.coSimulation.mightReturnEarlyFromDoStep) == (True, True)
    seen = []
    fmu.instantiate(eventModeUsed=True, earlyReturnAllowed=True,
                    logMessage=fmpy.fmi3.fmi3LogMessageCallback(lambda env, status, cat, msg: seen.append(msg.decode())))
    assert seen == ["instantiated with eventModeUsed=1 earlyReturnAllowed=1"]
    fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    fmu.enterStepMode()                 # exit initialization leads to event mode
    fmu.doStep(0.0, 0.1)
    fmu.terminate()
    fmu.freeInstance()


def test_units_names_and_platforms(cfmu_kit):
    path = cfmu_kit.units(2, units={"a_in": "mm", "a_out": "mm", "b_in": "bar", "c_in": "degC", "d_in": "mA"},
                          rename={"a_out": "valve.spool[1] pos", "b_in": "p.in"})
    md = read_model_description(str(path), validate=True)
    by = {v.name: v for v in md.modelVariables}
    assert set(by) == {"a_in", "valve.spool[1] pos", "p.in", "b_out", "c_in", "c_out", "d_in", "d_out"}
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert (units["mm"].m, units["mm"].factor) == (1, 1e-3)
    assert (units["bar"].kg, units["bar"].m, units["bar"].s, units["bar"].factor) == (1, -1, -2, 1e5)
    assert (units["degC"].K, units["degC"].offset) == (1, 273.15)
    assert (units["mA"].A, units["mA"].factor) == (1, 1e-3)
    assert by["valve.spool[1] pos"].unit == "mm" and by["b_out"].unit is None
    r = fmpy.simulate_fmu(str(path), stop_time=0.02, step_size=0.01, start_values={"p.in": 4.0})
    assert r["b_out"][-1] == 4.0
    names_only = cfmu_kit.units(2, units={"a_in": "mm"}, unit_definitions=False)
    md = read_model_description(str(names_only))
    assert [(u.name, u.baseUnit) for u in md.unitDefinitions] == [("mm", None)]
    assert {v.name: v.unit for v in md.modelVariables}["a_in"] == "mm"
    foreign = cfmu_kit.feedthrough(3, platforms=("win64", "darwin64"))
    with zipfile.ZipFile(foreign) as z:
        dirs = sorted({n.split("/")[1] for n in z.namelist() if n.startswith("binaries/")})
    assert dirs == ["x86_64-darwin", "x86_64-windows"]
    assert "cannot be simulated on the current platform" in _plain_exception(fmpy.simulate_fmu, str(foreign), stop_time=0.01)
