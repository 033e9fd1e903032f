"""Requirement 8: bad parameters, non-finite inputs and communication-point drift are
rejected with an FMI status and a log message naming the culprit; the host survives.

PythonFMU 0.7.0 can return only fmi2Fatal from exitInitializationMode (any Python
exception) and only fmi2Discard from doStep (do_step returning False), see docs/fmus.md.
"""

from __future__ import annotations

import math

import pytest

from ehss_fmi.fmu.build import Model
from fmu_harness import STATUS, FMICallException, Instance, run_python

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
    assert info.value.status == STATUS["fatal"]  # the only error status PythonFMU allows here
    errors = [m for s, m in inst.messages if s == STATUS["error"]]
    assert any(text in m and "invalid parameter" in m for m in errors), inst.messages
    inst.fmu.freeInstance()  # not allowed by FMI after fmi2Fatal, but it must not crash


def test_many_rejected_initializations_do_not_crash_the_host(fmus):
    """PythonFMU releases the instance twice after a Python exception; the facade balances
    that, so that freeing after fmi2Fatal is safe however often it happens."""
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
        assert e.status == 4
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
    assert any(f"{name} = nan" in m for m in inst.errors()), inst.messages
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
    assert any("u = inf" in m for m in inst.errors())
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
               for m in inst.errors()), inst.messages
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
    assert len(inst.errors()) == 4
    inst.fmu.doStep(currentCommunicationPoint=0.5, communicationStepSize=1e-3)
    inst.free()


def test_fixed_parameter_set_after_initialization_is_refused(extracted):
    inst = Instance(extracted[Model.PLANT])
    inst.initialize(m=100.0)
    inst.set(m=50.0)
    assert inst.get(["m"]) == [100.0]
    assert any("m is a fixed parameter" in m for m in inst.errors())
    inst.free()


def test_log_messages_escape_percent_signs_for_the_printf_style_logger():
    """The binary hands messages to the FMI logger as printf formats."""
    from pythonfmu.enums import Fmi2Status

    from ehss_fmi.fmu.facades import EhssPlant

    probe = EhssPlant(instance_name="p")
    probe._log(Fmi2Status.warning, "50% done")
    assert probe.log_queue[-1].msg == "EhssPlant: 50%% done"
