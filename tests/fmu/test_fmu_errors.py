"""FMI 2.0 statuses in FMPy: bad parameters, misuse of the API (unknown value references,
NULL arrays and components, set on an output, calls out of order, freed and foreign FMU
states, garbage to deserialize) are fmi2Error with a log message naming the culprit;
non-finite inputs and communication-point drift are fmi2Discard; nothing is fmi2Fatal, and
after an error the instance is in FMI's error state (only get, reset, free and the FMU-state
functions; fmi2SetFMUstate of an earlier state goes back to it), it can be freed and a new
one works (docs/fmus.md, "Errors and statuses"). The native loader checks the arguments before any Python runs; errors only the
Python side can see reach it through fmu/runtime.py's side channel.
"""

from __future__ import annotations

import ctypes
import math

import pytest
from fmpy.fmi2 import fmi2FMUstate

from ehss_fmi.fmu.build import Model
from fmu_harness import STATUS, FMICallException, Instance, run_python


def _status(call, *args) -> int:
    try:
        call(*args)
    except FMICallException as error:
        return error.status
    return STATUS["ok"]


def _assert_error_state(inst: Instance, log: Instance | None = None) -> None:
    """fmi2Error put the instance into the error state: a step is refused as out of order.
    ``log``: the instance whose callback gets the messages (FMPy's logger proxy hands them
    to the last instance created)."""
    assert _status(inst.fmu.doStep, inst.time, 1e-4) == STATUS["error"]
    errors = (log or inst).errors()
    assert errors and "fmi2DoStep called in state error" in errors[-1], (log or inst).messages[-3:]

BAD_PARAMETERS = [
    (Model.PLANT, {"m": -1.0}, "m = -1.0"),
    (Model.PLANT, {"beta_e": math.nan}, "beta_e = nan"),
    (Model.PLANT, {"rtol": 2.0}, "rtol = 2.0"),
    (Model.SMC, {"m_min": 200.0}, "m_min = 200.0"),
    (Model.SMC, {"smoothing": 9}, "smoothing = 9"),
    (Model.SMC, {"acceleration_source": 5}, "acceleration_source = 5"),
    (Model.PID, {"K_p": -3.0}, "K_p = -3.0"),
    (Model.REFERENCE, {"profile": 1, "t_3": 0.1}, "t_3 = 0.1"),
    (Model.REFERENCE, {"profile": 2, "duration": 0.0}, "duration = 0.0"),
]


@pytest.mark.parametrize("model,parameters,text", BAD_PARAMETERS)
def test_invalid_parameter_is_rejected_at_initialization(extracted, model, parameters, text):
    inst = Instance(extracted[model])
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(**parameters)
    with pytest.raises(FMICallException) as info:
        inst.fmu.exitInitializationMode()
    assert info.value.status == STATUS["error"]
    errors = [m for s, m in inst.messages if s == STATUS["error"]]
    assert any(text in m and "invalid parameter" in m for m in errors), inst.messages
    # FMI 2.0 error state: no step, but the values can be read and the instance freed
    assert _status(inst.fmu.doStep, 0.0, 1e-3) == STATUS["error"]
    assert any("fmi2DoStep called in state error" in m for m in errors + inst.errors())
    inst.fmu.freeInstance()
    # a new instance in the same process works
    good = Instance(extracted[model])
    good.initialize()
    good.step(1e-4)
    assert all(math.isfinite(v) for v in good.outputs())
    good.free()


def test_reset_after_an_error_gives_a_working_instance(extracted):
    inst = Instance(extracted[Model.PLANT])
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(m=-1.0)
    assert _status(inst.fmu.exitInitializationMode) == STATUS["error"]
    inst.fmu.reset()
    inst.initialize(m=100.0)
    inst.set(u=0.01)
    inst.step(1e-3)
    x = inst.get(["x"])[0]
    assert x > 0.0 and inst.get(["m"]) == [100.0]
    inst.free()


def test_many_rejected_initializations_do_not_crash_the_host(fmus):
    """300 rejected initializations, each freed, then a good instance: the errors cost no
    Python exception in PythonFMU's binary (which releases the instance twice), so nothing
    is corrupted however often it happens."""
    code = """
import sys
from pathlib import Path
from fmu_harness import Extracted, FMICallException, Instance
ex = Extracted.of(Path(sys.argv[1]))
for i in range(300):
    inst = Instance(ex)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(m=-1.0)
    try:
        inst.fmu.exitInitializationMode()
    except FMICallException as e:
        assert e.status == 3, e.status
    inst.fmu.freeInstance()
    if i % 50 == 0:
        import gc; gc.collect()
good = Instance(ex)
good.initialize()
good.set(u=0.01)
good.step(1e-4)
print("alive", good.get(["x"])[0] > 0.0)
good.free()
"""
    done = run_python(code, str(fmus[Model.PLANT]), timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "alive True" in done.stdout


@pytest.mark.parametrize("model,name", [(Model.PLANT, "u"), (Model.PLANT, "F_ext"),
                                        (Model.SMC, "x"), (Model.SMC, "j_ref"), (Model.SMC, "a"),
                                        (Model.PID, "x_ref")])
def test_non_finite_input_is_discarded_at_the_next_step(extracted, model, name):
    inst = Instance(extracted[model])
    inst.initialize()
    inst.step(1e-4)
    before = inst.fmu.getFMUstate()
    inst.set(**{name: math.nan})
    with pytest.raises(FMICallException) as info:
        inst.step(1e-4)
    assert info.value.status == STATUS["discard"]
    assert any(f"{name} = nan" in m for m in inst.discards()), inst.messages
    # The FMU stayed at the last good point: with a finite input it steps on from there.
    inst.set(**{name: 0.0})
    inst.step(1e-4)
    inst.fmu.freeFMUstate(before)
    inst.free()


def test_infinite_input_is_discarded(extracted):
    inst = Instance(extracted[Model.PLANT])
    inst.initialize()
    inst.set(u=math.inf)
    with pytest.raises(FMICallException) as info:
        inst.step(1e-4)
    assert info.value.status == STATUS["discard"]
    assert any("u = inf" in m for m in inst.discards())
    inst.free()


@pytest.mark.parametrize("model", list(Model))
def test_communication_point_drift_is_rejected(extracted, model):
    inst = Instance(extracted[model])
    inst.initialize()
    inst.step(1e-3)
    with pytest.raises(FMICallException) as info:
        inst.fmu.doStep(currentCommunicationPoint=1.5e-3, communicationStepSize=1e-3)
    assert info.value.status == STATUS["discard"]
    assert any("currentCommunicationPoint = 0.0015" in m and "t = 0.001" in m
               for m in inst.discards()), inst.messages
    # Rounding-level differences (far below the relative epsilon) are accepted.
    inst.fmu.doStep(currentCommunicationPoint=1e-3 * (1.0 + 1e-13), communicationStepSize=1e-3)
    inst.free()


def test_step_before_the_start_time_and_bad_step_sizes_are_rejected(extracted):
    inst = Instance(extracted[Model.PLANT])
    inst.initialize(start_time=0.5)
    for t, h in ((0.0, 1e-3), (0.5, 0.0), (0.5, -1e-3), (0.5, math.nan)):
        with pytest.raises(FMICallException) as info:
            inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        assert info.value.status == STATUS["discard"]
    assert len(inst.discards()) == 4 and inst.errors() == []
    inst.fmu.doStep(currentCommunicationPoint=0.5, communicationStepSize=1e-3)
    inst.free()


def test_fixed_parameter_set_after_initialization_is_an_error(extracted):
    inst = Instance(extracted[Model.PLANT])
    inst.initialize(m=100.0)
    with pytest.raises(FMICallException) as info:
        inst.set(m=50.0)
    assert info.value.status == STATUS["error"]
    assert inst.get(["m"]) == [100.0]
    vr = extracted[Model.PLANT].vr("m")
    assert any(f"m (vr {vr}) is a fixed parameter" in m for m in inst.errors()), inst.messages
    _assert_error_state(inst)
    inst.fmu.reset()  # FMI's way out of the error state
    inst.initialize(m=50.0)
    inst.step(1e-4)
    assert inst.get(["m"]) == [50.0]
    inst.free()


@pytest.mark.parametrize("model", list(Model))
def test_misuse_of_the_api_is_an_error_and_changes_nothing(extracted, fmus, model):
    ex = extracted[model]
    inst = Instance(ex)
    inst.initialize()
    output = ex.names("output")[0]
    vr_out = ex.vr(output)
    fmu = inst.fmu
    cases = {
        "unknown value reference": lambda: fmu.getReal([99999]),
        "getInteger of a Real": lambda: fmu.getInteger([vr_out]),
        "setReal on an output": lambda: fmu.setReal([vr_out], [1.0]),
        "enterInitializationMode after it": fmu.enterInitializationMode,
        "exitInitializationMode twice": fmu.exitInitializationMode,
        "setupExperiment after initialization": lambda: fmu.setupExperiment(startTime=0.0),
        "NULL value array": lambda: fmu.fmi2GetReal(fmu.component, (ctypes.c_uint * 1)(vr_out),
                                                      1, None),
        "NULL component": lambda: fmu.fmi2GetReal(None, (ctypes.c_uint * 1)(vr_out), 1,
                                                   (ctypes.c_double * 1)()),
        "garbage to deserialize": lambda: fmu.deSerializeFMUstate(b"certainly not a state"),
    }
    inst.step(1e-4)
    good = fmu.getFMUstate()  # taken in stepComplete: the way back after each error
    expected = inst.outputs()
    for case, call in cases.items():
        assert _status(call) == STATUS["error"], case
        if case != "NULL component":  # no instance to put into the error state
            _assert_error_state(inst)
        fmu.setFMUstate(good)
    text = inst.errors()
    for needle in ("unknown value reference 99999", f"is the Real variable {output}, not an Integer",
                   f"fmi2SetReal: {output} (vr {vr_out}) is an output",
                   "fmi2EnterInitializationMode called in state stepComplete",
                   "nvr = 1 but the value array is NULL",
                   "not an FMU state serialized by"):
        assert any(needle in m for m in text), (needle, inst.messages)
    # nothing changed: back at the good state the instance reads and steps as before
    assert inst.outputs() == expected
    inst.step(1e-4)
    assert all(math.isfinite(v) for v in inst.outputs())
    fmu.freeFMUstate(good)
    inst.free()


def test_freed_foreign_and_other_model_states_are_errors(extracted):
    plant = Instance(extracted[Model.PLANT])
    plant.initialize()
    pid = Instance(extracted[Model.PID])
    pid.initialize()
    own = plant.fmu.getFMUstate()  # taken in stepComplete, before the errors
    state = plant.fmu.getFMUstate()
    stale = fmi2FMUstate(state.value)
    plant.fmu.freeFMUstate(state)
    assert _status(plant.fmu.setFMUstate, stale) == STATUS["error"]  # freed
    assert _status(plant.fmu.freeFMUstate, stale) == STATUS["error"]  # freed twice
    foreign = pid.fmu.getFMUstate()
    assert _status(plant.fmu.setFMUstate, foreign) == STATUS["error"]  # another FMU's
    # the bytes of another model's state (a valid header) are refused by the runtime
    blob = pid.fmu.serializeFMUstate(foreign)
    assert _status(plant.fmu.deSerializeFMUstate, blob) == STATUS["error"]
    # (FMPy's logger proxy hands every message to the last instance's callback)
    errors = plant.errors() + pid.errors()
    assert sum("is not a live FMU state of EhssPlant" in m for m in errors) == 3, errors
    assert any("are not a valid FMU state of EhssPlant" in m for m in errors), errors
    # the instance is in the error state now; a state of the right model taken before
    # (also serialized and deserialized) brings it back, and it steps on
    _assert_error_state(plant, pid)
    restored = plant.fmu.deSerializeFMUstate(plant.fmu.serializeFMUstate(own))
    plant.fmu.setFMUstate(restored)
    plant.step(1e-4)
    for s in (own, restored):
        plant.fmu.freeFMUstate(s)
    pid.fmu.freeFMUstate(foreign)
    plant.free()
    pid.free()


def test_log_messages_escape_percent_signs_for_the_printf_style_logger():
    """The binary hands messages to the FMI logger as printf formats."""
    from pythonfmu.enums import Fmi2Status

    from ehss_fmi.fmu.facades import EhssPlant

    probe = EhssPlant(instance_name="p")
    probe._log(Fmi2Status.warning, "50% done")
    assert probe.log_queue[-1].msg == "EhssPlant: 50%% done"


def test_without_the_native_loader_an_invalid_parameter_is_still_survivable(tmp_path):
    """An FMU built without the loader (no C compiler) has no way to return fmi2Error: the
    runtime falls back to raising (fmi2Fatal) with the references balanced, so freeing and
    a new instance still work (in a subprocess: PythonFMU's library alone is what the loader
    protects the process exit from)."""
    from ehss_fmi.fmu.build import build_fmu

    fmu = build_fmu(Model.PLANT, tmp_path, native_loader=False, check=False)
    code = """
import sys
from pathlib import Path
from fmu_harness import Extracted, FMICallException, Instance
ex = Extracted.of(Path(sys.argv[1]))
for i in range(20):
    inst = Instance(ex)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(m=-1.0)
    try:
        inst.fmu.exitInitializationMode()
    except FMICallException as e:
        print("status", e.status)
    print("logged", any("invalid parameter m = -1.0" in m for s, m in inst.messages))
    inst.fmu.freeInstance()
good = Instance(ex)
good.initialize()
good.set(u=0.01)
good.step(1e-3)
print("alive", good.get(["x"])[0] > 0.0)
good.free()
"""
    done = run_python(code, str(fmu), timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert lines.count("status 4") == 20 and lines.count("logged True") == 20
    assert lines[-1] == "alive True"
