"""FMI 3.0 statuses (the native loader, fmu/native/loader3.c, in front of pythonfmu3): every
misuse gives fmi3Error with a message naming the culprit, a rejected step fmi3Discard,
never fmi3Fatal or a crash; each fmi3Error leaves the instance in FMI's error state, which
fmi3Reset and fmi3SetFMUState of an earlier state leave; after the errors instances are
freed and new ones work. Through
FMPy (a Python host) and through our own C host (no Python in it, built against FMPy's
FMI 3.0 headers)."""

from __future__ import annotations

import ctypes
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Model, FMU3Slave

from ehss_fmi.fmu.native import find_c_compiler

OK, DISCARD, ERROR = 0, 2, 3
HERE = Path(__file__).parent


def _unpack(fmu: Path, dest: Path):
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    for so in (dest / "binaries" / "x86_64-linux").glob("*.so"):
        so.chmod(0o755)
    root = ET.parse(dest / "modelDescription.xml").getroot()
    vrs = {v.get("name"): int(v.get("valueReference")) for v in root.find("ModelVariables")}
    return dest, root.get("instantiationToken"), vrs


@pytest.fixture(scope="module")
def plant(plant_fmu, tmp_path_factory):
    return _unpack(plant_fmu, tmp_path_factory.mktemp("plant3"))


class Host:
    """FMPy instances of the unpacked plant, with their log."""

    def __init__(self, unpacked, token, vrs):
        self.dir, self.token, self.vr = unpacked, token, vrs
        self.log = []

    def logger(self, env, status, category, message):
        self.log.append((status, message.decode()))

    def instance(self, cs=False, mode="instantiated"):
        cls = FMU3Slave if cs else FMU3Model
        fmu = cls(guid=self.token, unzipDirectory=str(self.dir), modelIdentifier="EhssPlant",
                  instanceName="status")
        fmu.instantiate(logMessage=self.logger)
        if mode != "instantiated":
            fmu.enterInitializationMode()
        if mode in ("event", "continuous", "step"):
            fmu.exitInitializationMode()
        if mode == "continuous":
            fmu.updateDiscreteStates()
            fmu.enterContinuousTimeMode()
        return fmu


@pytest.fixture
def host(plant):
    return Host(*plant)


def _null_arrays(fmu, vr):
    fmu.fmi3GetFloat64(fmu.component, None, 1, None, 1)


def _foreign_state(fmu, vr):
    fmu.setFMUState(ctypes.c_void_p(id(fmu)))


def _freed_state(fmu, vr):
    state = fmu.getFMUState()
    stale = ctypes.c_void_p(state.value)
    fmu.freeFMUState(state)
    fmu.setFMUState(stale)


# (case, interface, mode, call, status, message)
CASES = [
    ("unknown value reference", False, "event", lambda f, vr: f.getFloat64([99999]), ERROR,
     "fmi3GetFloat64: unknown value reference 99999 (valueReferences[0]): EhssPlant has no "
     "Float64 variable with it"),
    ("wrong type", False, "event", lambda f, vr: f.getInt32([vr["x"]]), ERROR,
     "is the Float64 variable x, not an Int32"),
    ("wrong nValues", False, "event", lambda f, vr: f.getFloat64([vr["x"]], nValues=3), ERROR,
     "fmi3GetFloat64: nValues = 3 but the 1 value reference needs 1 value"),
    ("NULL arrays", False, "event", _null_arrays, ERROR,
     "nValueReferences = 1 but the valueReferences array is NULL"),
    ("set an output", True, "step", lambda f, vr: f.setFloat64([vr["x"]], [1.0]), ERROR,
     "fmi3SetFloat64: x (vr 3) is an output variable; only inputs and parameters can be set"),
    ("fixed parameter after initialization", True, "step",
     lambda f, vr: f.setFloat64([vr["m"]], [100.0]), ERROR,
     "m (vr 15) is a fixed parameter: set it before fmi3ExitInitializationMode"),
    ("out of order", True, "instantiated", lambda f, vr: f.doStep(0.0, 1e-3), ERROR,
     "fmi3DoStep called in state Instantiated; allowed in: StepMode"),
    ("other interface's function", True, "step", lambda f, vr: f.fmi3SetTime(f.component, 0.0),
     ERROR, "fmi3SetTime is a model exchange function; this instance was instantiated for "
     "co-simulation"),
    ("type pythonfmu3 does not implement", False, "event",
     lambda f, vr: f.getFloat32([vr["x"]]), ERROR, "is the Float64 variable x, not a Float32"),
    ("freed FMU state", False, "continuous", _freed_state, ERROR,
     "is not a live FMU state of EhssPlant (freed already, or taken from another FMU)"),
    ("foreign FMU state", False, "continuous", _foreign_state, ERROR,
     "is not a live FMU state of EhssPlant"),
    ("garbage to deserialize", True, "step",
     lambda f, vr: f.deserializeFMUState(b"certainly not an FMU state"), ERROR,
     "the 26 bytes are not an FMU state serialized by EhssPlant"),
    ("bytes of no state behind a valid header", True, "step",
     lambda f, vr: f.deserializeFMUState(b"EHSSFMU\x03\x05\x01{}"), ERROR,
     "fmi3DeserializeFMUState: the 12 bytes are not a valid FMU state of EhssPlant"),
    ("step from the wrong time", True, "step", lambda f, vr: f.doStep(0.5, 1e-3), DISCARD,
     "EhssPlant: currentCommunicationPoint = 0.5 s but the FMU is at t = 0.0 s; step rejected"),
]


# mode -> a call that mode allows and FMI's error state refuses
PROBES = {
    "instantiated": ("fmi3EnterInitializationMode", lambda f: f.enterInitializationMode()),
    "event": ("fmi3EnterContinuousTimeMode", lambda f: f.enterContinuousTimeMode()),
    "continuous": ("fmi3SetTime", lambda f: f.setTime(0.0)),
    "step": ("fmi3DoStep", lambda f: f.doStep(0.0, 1e-3)),
}


@pytest.mark.parametrize("case, cs, mode, call, status, message", CASES,
                         ids=[c[0] for c in CASES])
def test_misuse_through_fmpy(host, case, cs, mode, call, status, message):
    """Each fmi3Error puts the instance into FMI's error state; fmi3SetFMUState of a state
    taken before brings it back to its mode. A rejected step (fmi3Discard) changes nothing."""
    fmu = host.instance(cs, mode)
    good = fmu.getFMUState()
    with pytest.raises(FMICallException) as info:
        call(fmu, host.vr)
    assert info.value.status == status
    assert any(s == status and message in m for s, m in host.log), host.log
    name, probe = PROBES[mode]
    if status == ERROR:
        with pytest.raises(FMICallException) as info:
            probe(fmu)
        assert info.value.status == ERROR
        assert host.log[-1][1].startswith(f"{name} called in state error; allowed in: "), host.log
        fmu.setFMUState(good)
    probe(fmu)  # accepted again: the instance is in the mode it was in before the error
    fmu.freeFMUState(good)
    fmu.freeInstance()


def test_after_errors_the_instance_resets_frees_and_new_ones_compute_the_same(host, plant_fmu):
    """An invalid parameter (Python-side error), then fmi3Reset and a step, then free, then a
    fresh simulation in the same process: identical to a simulation in a clean state of the
    process."""
    before = simulate_fmu(str(plant_fmu), fmi_type="CoSimulation", stop_time=0.01,
                          output_interval=1e-3, start_values={"u": 0.01}, output=["x"])
    fmu = host.instance(True, "instantiated")
    fmu.setFloat64([host.vr["m"]], [-1.0])
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        fmu.exitInitializationMode()
    assert info.value.status == ERROR
    with pytest.raises(FMICallException) as info:
        fmu.doStep(0.0, 1e-3)  # the instance is in FMI 3.0's error state
    assert info.value.status == ERROR
    assert fmu.getFloat64([host.vr["m"]]) == [-1.0]  # getters still work after an error
    fmu.reset()  # FMI's way out of the error state: back to Instantiated, start values
    fmu.setFloat64([host.vr["u"]], [0.01])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
    assert fmu.getFloat64([host.vr["x"]]) == [before["x"][1]]  # the step to t = 1 ms
    fmu.freeInstance()
    after = simulate_fmu(str(plant_fmu), fmi_type="CoSimulation", stop_time=0.01,
                         output_interval=1e-3, start_values={"u": 0.01}, output=["x"])
    assert np.array_equal(before["x"], after["x"]) and after["x"][-1] > 0.0
    assert [m for s, m in host.log if s == ERROR] == [
        "EhssPlant: invalid parameter m = -1.0: must be > 0; initialization rejected",
        "fmi3DoStep called in state error; allowed in: StepMode (FMI 3.0 state machine, "
        "co-simulation)"]


def test_model_exchange_only_fmu_refuses_co_simulation(closed_loop_fmu, tmp_path):
    unpacked, token, _ = _unpack(closed_loop_fmu, tmp_path / "cl")
    log = []
    fmu = FMU3Slave(guid=token, unzipDirectory=str(unpacked), modelIdentifier="EhssClosedLoop",
                    instanceName="cs")
    with pytest.raises(Exception, match="Failed to instantiate FMU"):
        fmu.instantiate(logMessage=lambda env, s, c, m: log.append((s, m.decode())))
    assert log == [(ERROR, "fmi3InstantiateCoSimulation: EhssClosedLoop has no CoSimulation "
                           "interface (modelDescription.xml)")]


# ---- the C host ------------------------------------------------------------------

EXPECTED = {
    "instantiate_wrong_token": ERROR, "instantiate_scheduled_execution": ERROR,
    "get_state_instantiated": OK,
    # each fmi3Error puts the instance into FMI's error state: the probe after it, allowed in
    # the mode before, is refused; fmi3Reset or fmi3SetFMUState of an earlier state leaves it
    "get_float64_unknown_vr": ERROR, "get_float64_unknown_vr_in_error_state": ERROR,
    "get_float64_unknown_vr_reset": OK,
    "get_int32_of_float64": ERROR, "get_int32_of_float64_in_error_state": ERROR,
    "get_int32_of_float64_restored": OK,
    "get_float64_wrong_nvalues": ERROR, "get_float64_wrong_nvalues_in_error_state": ERROR,
    "get_float64_wrong_nvalues_reset": OK,
    "get_float64_null_values": ERROR, "get_float64_null_values_in_error_state": ERROR,
    "get_float64_null_values_restored": OK,
    "get_float64_null_vrs": ERROR, "get_float64_null_vrs_in_error_state": ERROR,
    "get_float64_null_vrs_reset": OK,
    # no instance: nothing to put into the error state, the instance goes on
    "get_float64_null_instance": ERROR, "get_float64_foreign_instance": ERROR,
    "set_input_after_foreign_instance": OK,
    "get_float32_not_implemented": ERROR, "get_float32_not_implemented_in_error_state": ERROR,
    "get_float32_not_implemented_restored": OK,
    "set_float64_output": ERROR, "set_float64_output_in_error_state": ERROR,
    "set_float64_output_reset": OK,
    "do_step_on_model_exchange": ERROR, "do_step_on_model_exchange_in_error_state": ERROR,
    "do_step_on_model_exchange_restored": OK,
    "enter_continuous_before_init": ERROR,
    "enter_continuous_before_init_in_error_state": ERROR,
    "enter_continuous_before_init_reset": OK, "free_instantiated_state": OK,
    "set_bad_parameter": OK, "enter_init": OK, "exit_init_bad_parameter": ERROR,
    "update_discrete_after_error": ERROR, "get_float64_after_error": OK,
    "reset_after_error": OK, "enter_init_after_reset": OK, "set_input": OK,
    "exit_init_after_reset": OK, "update_discrete_states": OK, "enter_continuous": OK,
    "set_time": OK, "get_good_state": OK,
    "get_derivatives_wrong_n": ERROR, "get_derivatives_wrong_n_in_error_state": ERROR,
    "get_derivatives_wrong_n_restored": OK, "get_derivatives": OK,
    "set_fixed_parameter_after_init": ERROR,
    "set_fixed_parameter_after_init_in_error_state": ERROR,
    "set_fixed_parameter_after_init_restored": OK,
    "get_state": OK, "serialized_size": OK,
    "serialize_too_small": ERROR, "serialize_too_small_in_error_state": ERROR,
    "serialize_too_small_restored": OK,
    "serialize": OK, "deserialize": OK, "set_deserialized_state": OK, "free_state": OK,
    "set_freed_state": ERROR, "set_freed_state_in_error_state": ERROR,
    "set_freed_state_restored": OK,
    "free_freed_state": ERROR, "free_freed_state_in_error_state": ERROR,
    "free_freed_state_restored": OK,
    "set_foreign_state": ERROR, "set_foreign_state_in_error_state": ERROR,
    "set_foreign_state_restored": OK,
    "set_null_state": ERROR, "set_null_state_in_error_state": ERROR,
    "set_null_state_restored": OK,
    "deserialize_garbage": ERROR, "deserialize_garbage_in_error_state": ERROR,
    "deserialize_garbage_restored": OK,
    "get_derivatives_still_works": OK, "free_good_state": OK, "terminate": OK,
    "set_time_after_terminate": ERROR, "cs_instantiate": OK, "cs_event_mode_used": ERROR,
    "cs_set_state_of_freed_instance": ERROR,
    "cs_set_state_of_freed_instance_in_error_state": ERROR,
    "cs_set_state_of_freed_instance_reset": OK, "cs_enter_init": OK, "cs_exit_init": OK,
    "cs_get_state_at_0": OK, "cs_set_time": ERROR, "cs_set_time_in_error_state": ERROR,
    "cs_set_time_restored": OK, "cs_do_step": OK, "cs_do_step_wrong_time": DISCARD,
    "cs_do_step_negative_h": DISCARD, "cs_get_state_at_1ms": OK,
    "cs_do_step_null_pointer": ERROR, "cs_do_step_null_pointer_in_error_state": ERROR,
    "cs_do_step_null_pointer_restored": OK,
    "cs_do_step_after_discard": OK, "cs2_exit_init_bad_parameter": ERROR,
    "cs3_exit_init": OK, "cs3_do_step": OK, "cs3_get_float64": OK,
}


@pytest.fixture(scope="module")
def chost3(tmp_path_factory):
    cc = find_c_compiler()
    if cc is None:
        pytest.skip("no C compiler (install gcc): the C host cannot be built")
    exe = tmp_path_factory.mktemp("chost3") / "chost3"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([*cc, "-O1", "-Wall", "-I", str(headers), "-o", str(exe),
                    str(HERE / "chost3.c"), "-ldl"], check=True, capture_output=True, timeout=120)
    assert b"libpython" not in subprocess.run(["ldd", str(exe)], capture_output=True,
                                              check=True).stdout
    return exe


def test_every_misuse_is_an_error_in_the_c_host(chost3, plant, plant_fmu):
    unpacked, token, vrs = plant
    done = subprocess.run([str(chost3), str(unpacked), "EhssPlant", token, str(vrs["u"]),
                           str(vrs["x"]), str(vrs["m"]), "-1"],
                          env={}, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    got = dict(line.split() for line in done.stdout.splitlines())
    values = {k: float(got.pop(k)) for k in ("cs_last_successful_time", "cs3_output",
                                              "repeat_bad_parameter_errors")}
    assert values.pop("repeat_bad_parameter_errors") == 100
    assert {k: int(v) for k, v in got.items()} == EXPECTED, done.stderr[-3000:]
    # the step after the two rejected ones went from 1 ms to 2 ms
    assert values["cs_last_successful_time"] == 2e-3
    # after all that a new instance computes what FMPy computes, bit for bit
    ref = simulate_fmu(str(plant_fmu), fmi_type="CoSimulation", stop_time=1e-3,
                       output_interval=1e-3, start_values={"u": 0.01}, output=["x"])
    assert values["cs3_output"] == ref["x"][-1] and ref["x"][-1] > 0.0
    log = done.stderr
    for text in ("invalid parameter m = -1.0: must be > 0",
                 f"fmi3SetFloat64: x (vr {vrs['x']}) is an output variable",
                 "unknown value reference 99999",
                 "is the Float64 variable x, not an Int32",
                 "is the Float64 variable x, not a Float32",
                 "fmi3GetFloat64: nValues = 2 but the 1 value reference needs 1 value",
                 "nValues = 1 but the values array is NULL",
                 f"m (vr {vrs['m']}) is a fixed parameter",
                 "nContinuousStates = 3 but EhssPlant has 4",
                 "is not a live FMU state of EhssPlant",
                 "not an FMU state serialized by EhssPlant",
                 "fmi3UpdateDiscreteStates called in state error",
                 "fmi3SetTime called in state Terminated",
                 "fmi3SetTime is a model exchange function",
                 "fmi3DoStep is a co-simulation function",
                 "currentCommunicationPoint = 0.5 s but the FMU is at t = 0.001 s",
                 "eventModeUsed = true but EhssPlant has no event mode",
                 "instantiationToken {wrong} does not match",
                 "fmi3InstantiateScheduledExecution: EhssPlant has no ScheduledExecution "
                 "interface"):
        assert text in log, (text, log[-3000:])
    assert "status=4" not in log
    # each probe was refused because the instance was in the error state, not for another
    # reason; the probe after the freed and the foreign instance went through
    probes = sum(k.endswith("_in_error_state") for k in EXPECTED)
    refused = [line for line in log.splitlines() if " called in state error; allowed in: " in line]
    assert len(refused) == probes + 1, refused  # + update_discrete_after_error
    assert sum("fmi3SetFloat64 called in state error" in line for line in refused) == 10
    assert sum("fmi3SetTime called in state error" in line for line in refused) == 8
    assert sum("fmi3DoStep called in state error" in line for line in refused) == 2


def test_without_the_loader_an_invalid_parameter_is_fatal_but_freeing_is_safe(tmp_path):
    """An FMU built without the loader (no C compiler): pythonfmu3's binary can only return
    fmi3Fatal for the invalid parameter; the runtime balances the references its exception
    path releases, so freeing and a new instance in the same process work."""
    from ehss_fmi.fmu.build3 import build_fmu3

    path = build_fmu3("EhssPlant", tmp_path, check=False, native_loader=False)
    unpacked, token, vrs = _unpack(path, tmp_path / "plain")
    assert not (unpacked / "binaries" / "x86_64-linux" / "EhssPlant_pythonfmu3.so").exists()
    host = Host(unpacked, token, vrs)
    fmu = host.instance(True, "instantiated")
    fmu.setFloat64([vrs["m"]], [-1.0])
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        fmu.exitInitializationMode()
    assert info.value.status == 4
    assert any(s == ERROR and "invalid parameter m = -1.0: must be > 0" in m
               for s, m in host.log), host.log
    fmu.freeInstance()
    fmu = host.instance(True, "step")
    fmu.setFloat64([vrs["u"]], [0.01])
    fmu.doStep(0.0, 1e-3)
    assert fmu.getFloat64([vrs["x"]])[0] > 0.0
    fmu.terminate()
    fmu.freeInstance()
