"""Capability flags honoured (issue 9 item 3), with the C test FMU kit (tests/cfmus).

Each refusal must name the component, the FMU file and the flag; positive cases are
compared with fmpy.simulate_fmu on the same FMU."""

from __future__ import annotations

import fmpy
import numpy as np
import pytest

from cfmus.kit import Capabilities
from ehss_fmi.master import (Algorithm, Component, Connection, Execution, Experiment, Recorder, System,
                             SystemConsistencyError, simulate)

FIXED = Capabilities(variable_step=False)
NO_STATE = Capabilities(get_set_state=False)


def _variable_step(stop=0.05, step=0.01):
    return Experiment(stop=stop, step=step, algorithm=Algorithm.VARIABLE_STEP)


def test_variable_step_needs_variable_step_size_and_rollback(cfmu_kit):
    fixed = cfmu_kit.feedthrough(2, capabilities=FIXED)
    no_state = cfmu_kit.feedthrough(3, capabilities=NO_STATE)
    system = System([Component("ctrl", fixed), Component("vendor", no_state)])
    with pytest.raises(SystemConsistencyError) as info:
        simulate(system, _variable_step())
    text = str(info.value)
    assert ("components.ctrl: the variable-step algorithm changes the step size, but KitFeedthrough.fmu declares "
            'canHandleVariableCommunicationStepSize="false"') in text
    assert ("components.vendor: the variable-step algorithm rolls steps back, but KitFeedthrough3.fmu does not "
            'declare canGetAndSetFMUState="true"') in text
    assert "ctrl: the variable-step algorithm rolls" not in text  # ctrl can roll back


def test_fixed_step_fmu_runs_with_a_fixed_step_like_fmpy(cfmu_kit):
    path = cfmu_kit.feedthrough(2, capabilities=Capabilities(variable_step=False, get_set_state=False))
    rec = Recorder(["ft.Real_integral", "ft.Real_output"])
    outcome = simulate(System([Component("ft", path, {"Real_input": 1.25})]),
                       Experiment(stop=0.1, step=0.01, algorithm=Algorithm.JACOBI), [rec])
    assert outcome.completed
    ref = fmpy.simulate_fmu(str(path), stop_time=0.1, step_size=0.01, output_interval=0.01,
                            start_values={"Real_input": 1.25}, output=["Real_integral", "Real_output"])
    # the same FMU; FMPy's step sizes may differ from 0.01 in the last bits (the FMU
    # accepts 1e-12 relative), so the sums agree to a few ulp
    np.testing.assert_allclose(rec.result["ft.Real_integral"], ref["Real_integral"], rtol=1e-13, atol=1e-16)
    assert rec.result["time"].tolist() == pytest.approx(ref["time"].tolist(), rel=1e-13)
    assert rec.result["ft.Real_output"][-1] == 1.25


def test_multi_rate_last_step_would_be_short_for_a_fixed_step_fmu(cfmu_kit):
    path = cfmu_kit.fast(2, capabilities=FIXED)
    system = System([Component("slow", path, step_multiple=3)])
    with pytest.raises(SystemConsistencyError, match=r"components\.slow\.step_multiple: 3 does not divide the 10 steps.*"
                       r"KitFast2\.fmu declares canHandleVariableCommunicationStepSize=\"false\""):
        simulate(system, Experiment(stop=0.1, step=0.01))
    # 9 steps: every step of slow is 3 h long
    rec = Recorder(["slow.y1"])
    assert simulate(System([Component("slow", path, {"u1": 1.0}, step_multiple=3)]),
                    Experiment(stop=0.09, step=0.01), [rec]).completed
    # y += 3h (u - y)/tau three times, tau = 0.01: y = 1 - (1 - 3)^3 = 9
    assert rec.result["slow.y1"][-1] == pytest.approx(9.0, rel=1e-12)


def test_once_per_process_fmu_twice_is_isolated_with_a_note(cfmu_kit):
    """Two components of a once-per-process FMU: the second runs in a process of its own
    (tests/master/test_isolation.py runs it); one instance stays in process."""
    path = cfmu_kit.fast(2, capabilities=Capabilities(once_per_process=True))
    system = System([Component("a", path), Component("b", path)], [Connection("a.y1", "b.u1")])
    report = system.validate()
    assert ("components.b", 'components a, b are instances of one FMU (KitFast2), which declares '
            'canBeInstantiatedOnlyOncePerProcess="true": b runs in a process of its own (isolated automatically)'
            ) in [(w.path, w.message) for w in report.warnings]
    assert system.isolated() == {"b"}
    assert System([Component("a", path)]).isolated() == frozenset()


def test_needs_execution_tool_is_a_warning_naming_fmu_and_flag(cfmu_kit, caplog):
    path = cfmu_kit.fast(3, capabilities=Capabilities(needs_execution_tool=True))
    report = System([Component("tool", path, {"u1": 0.0, "u2": 0.0, "u3": 0.0, "u4": 0.0})]).validate()
    assert [(w.path, w.message.split(":")[0]) for w in report.warnings] == [
        ("components.tool.fmu", 'KitFast3.fmu declares needsExecutionTool="true"')]
    assert "needsExecutionTool" in caplog.text


def test_fmu_without_a_binary_for_this_platform_is_refused_naming_its_platforms(cfmu_kit):
    win_mac = cfmu_kit.feedthrough(3, platforms=("win64", "darwin64"))
    win = cfmu_kit.fast(2, platforms=("win64",))
    with pytest.raises(SystemConsistencyError) as info:
        System([Component("vendor", win_mac), Component("ctrl", win)]).validate()
    text = str(info.value)
    assert ("components.vendor.fmu: KitFeedthrough3.fmu has no binary for this platform (x86_64-linux: "
            "binaries/x86_64-linux/KitFeedthrough3.so); its binaries are for: x86_64-darwin, x86_64-windows") in text
    assert "components.ctrl.fmu: KitFast2.fmu has no binary for this platform (linux64" in text
    assert "its binaries are for: win64" in text


def test_event_mode_and_early_return_are_not_requested_unless_asked(cfmu_kit):
    path = cfmu_kit.feedthrough(3, capabilities=Capabilities(event_mode=True, early_return=True))
    system = System([Component("ft", path, {"Float64_input": 2.0})])
    rec = Recorder(["ft.Float64_integral"])
    with Execution(system, Experiment(stop=0.05, step=0.01), [rec]) as run:
        assert run.run().completed
        log = run.instances[0].log.last(50)
    # the kit logs what the importer asked for (the master instantiates with logging on);
    # had it asked for event mode, doStep would fail (the FMU would be in event mode)
    assert "[ok] logEvents: instantiated with eventModeUsed=0 earlyReturnAllowed=0" in log
    assert rec.result["ft.Float64_integral"][-1] == pytest.approx(0.1, rel=1e-14)


def test_event_mode_requested_of_an_fmu_without_it_is_refused(cfmu_kit):
    plain3 = cfmu_kit.feedthrough(3)
    fmi2 = cfmu_kit.fast(2)
    system = System([Component("v3", plain3, event_mode=True, early_return=True), Component("v2", fmi2, event_mode=True)])
    with pytest.raises(SystemConsistencyError) as info:
        system.validate()
    text = str(info.value)
    assert 'components.v3.event_mode: event mode requested, but KitFeedthrough3.fmu does not declare hasEventMode="true"' in text
    assert ('components.v3.early_return: early return requested, but KitFeedthrough3.fmu does not declare '
            'mightReturnEarlyFromDoStep="true"') in text
    assert "components.v2.event_mode: event mode is an FMI 3.0 feature; KitFast2.fmu is FMI 2" in text


def test_event_mode_when_asked_goes_through_event_mode_and_handles_events(cfmu_kit):
    caps = Capabilities(event_mode=True, event_every=3)
    path = cfmu_kit.feedthrough(3, capabilities=caps)
    system = System([Component("ft", path, {"Float64_input": 2.0}, event_mode=True)])
    rec = Recorder(["ft.Float64_integral"])
    with Execution(system, Experiment(stop=0.1, step=0.01), [rec]) as run:
        assert run.run().completed
        instance = run.instances[0]
        log = instance.log.last(200)
        events = instance.events
    assert "[ok] logEvents: instantiated with eventModeUsed=1 earlyReturnAllowed=0" in log
    # after initialization, then after the 3rd, 6th and 9th doStep
    updates = [m.split("t=")[1] for m in log if "updateDiscreteStates" in m]
    assert [float(t) for t in updates] == pytest.approx([0.0, 0.03, 0.06, 0.09], abs=1e-15)
    assert events == 4
    # x += h u every step: 10 steps of 0.01 * 2
    assert rec.result["ft.Float64_integral"][-1] == pytest.approx(0.2, rel=1e-14)


def test_early_return_when_asked_finishes_the_interval(cfmu_kit):
    caps = Capabilities(early_return=True, early_return_every=4)
    path = cfmu_kit.feedthrough(3, capabilities=caps)
    system = System([Component("ft", path, {"Float64_input": 2.0}, early_return=True)])
    rec = Recorder(["ft.Float64_integral", "ft.Int32_counter"])
    with Execution(system, Experiment(stop=0.1, step=0.01), [rec]) as run:
        outcome = run.run()
        log = run.instances[0].log.last(200)
    assert outcome.completed and outcome.steps == 10
    early = [m for m in log if "returned early" in m]
    assert len(early) == 3            # doStep calls 4, 8 and 12 stop half way
    # 10 intervals took 13 doStep calls: the master finished each shortened one
    assert rec.result["ft.Int32_counter"][-1] == 13
    assert rec.result["time"][-1] == pytest.approx(0.1, rel=1e-15)
    assert rec.result["ft.Float64_integral"][-1] == pytest.approx(0.2, rel=1e-14)
