"""Isolated components (issue 16 item 1): an FMU in a process of its own, driven through
:class:`~ehss_fmi.master.isolation.IsolatedFmu`, must give what the same FMU gives in
process, bit for bit (the child makes the same FMPy calls), raise the same exceptions,
forward the FMU's log, and die with its master.

The references are the in-process runs of the same FMUs (tests/master/test_kit_types.py
checks those against fmpy.simulate_fmu) and, for the once-per-process FMU, the kit's
equations."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cfmus.kit import Capabilities, Fault, Phase
from ehss_fmi.notes import is_note
from ehss_fmi.master import (
    Algorithm,
    Component,
    Connection,
    Execution,
    Experiment,
    FmuCallError,
    FmuCrashed,
    FmuInstance,
    IsolatedFmu,
    Recorder,
    StepControl,
    System,
    describe_fmu,
    open_fmu,
    open_isolated_fmu,
    simulate,
)
from ehss_fmi.master.isolation import kill_children, live_children, waiting_calls
from ehss_fmi.master.observers import Observer
from proc_helpers import gone, running

H = 0.01
SRC = Path(__file__).resolve().parents[2] / "src"
TESTS = Path(__file__).resolve().parents[1]


def _both(build) -> tuple[np.ndarray, np.ndarray]:
    """``build(isolate) -> (system, experiment, variables)`` run in process and isolated."""
    results = []
    for isolate in (False, True):
        system, experiment, variables = build(isolate)
        rec = Recorder(variables)
        assert simulate(system, experiment, [rec]).completed
        results.append(rec.result)
    return results[0], results[1]


def _assert_identical(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype == b.dtype and len(a) == len(b)
    for name in a.dtype.names:
        if a.dtype[name] == object:
            assert a[name].tolist() == b[name].tolist(), name
        else:  # bit for bit (NaN-free): the same calls on the same FMU
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("version", [2, 3])
def test_every_type_and_array_isolated_is_bit_identical_to_in_process(cfmu_kit, version):
    """k1 (in process, parameters of every type) -> k2 (isolated) for every type and the
    FMI 3.0 arrays: every value written into the child and read back from it, strings
    and binaries included; k2's array parameters are set through the child."""
    fmu = cfmu_kit.feedthrough(version)
    if version == 2:
        types = ("Real", "Integer", "Boolean", "String", "Enumeration")
        given = {"Real_input": 0.03, "Integer_input": -2**31, "Boolean_input": True,
                 "String_input": 'h\u00e9llo, "world"', "Enumeration_input": "Option3"}
        params = {"Real_parameter": -1.5}
        extra = ["Real_integral", "Integer_counter", "Real_parameter_output"]
    else:
        types = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
                 "Boolean", "String", "Binary", "Enumeration")
        given = {"Float32_input": 0.1, "Float64_input": 0.03, "Int8_input": -128, "UInt64_input": 2**64 - 1,
                 "Int64_input": -2**63, "Boolean_input": True, "String_input": 'h\u00e9llo', "Binary_input": "00ff10",
                 "Enumeration_input": "Option2", "n": 4, "Float64_vector_parameter": [1.0, 2.0, 3.0, 4.0],
                 "Float64_matrix_input": [[0.5, 0.0, 0.0], [0.0, 0.0, -0.5]]}
        params = {"n": 4, "Float64_vector_parameter": [0.25, 0.5, 0.75, 1.0], "UInt8_parameter": 200}
        extra = ["Float64_integral", "Int32_counter", "Float64_matrix_output", "Float64_vector_output",
                 "UInt8_parameter_output"]
    arrays = ([Connection("k1.Float64_vector_output", "k2.Float64_vector_input"),
               Connection("k1.Float64_matrix_output", "k2.Float64_matrix_input")] if version == 3 else [])

    def build(isolate):
        system = System([Component("k1", fmu, given), Component("k2", fmu, params, isolate=isolate)],
                        [Connection(f"k1.{t}_output", f"k2.{t}_input") for t in types] + arrays)
        names = [f"k2.{t}_output" for t in types] + [f"k2.{n}" for n in extra]
        return system, Experiment(stop=4 * H, step=H, algorithm=Algorithm.JACOBI), names

    in_process, isolated = _both(build)
    _assert_identical(in_process, isolated)
    assert len(isolated) == 5
    # values from the FMU's equations, so that "identical" is not "both empty"
    real = "Real" if version == 2 else "Float64"
    assert isolated[f"k2.{real}_output"].tolist() == [0.03] * 5
    assert isolated[f"k2.{real}_integral"][-1] == pytest.approx(4 * H * 0.03, rel=1e-15)
    assert isolated["k2.String_output"][-1] == given["String_input"]
    if version == 3:
        assert isolated["k2.Binary_output"][-1] == b"\x00\xff\x10"
        assert isolated["k2.UInt64_output"][-1] == 2**64 - 1
        assert isolated["k2.UInt8_parameter_output"][-1] == 200
        assert isolated["k2.Float64_vector_output"][-1].tolist() == [1.25, 2.5, 3.75, 5.0]
        # k1: input + parameter 1..6; k2: that + its own parameter 1..6
        assert isolated["k2.Float64_matrix_output"][-1].tolist() == [[2.5, 4.0, 6.0], [8.0, 10.0, 11.5]]


def test_variable_step_rolls_back_through_the_child(cfmu_kit):
    """The variable-step algorithm saves, restores and frees FMU states every attempt:
    isolated, the same accepted and rejected steps and the same values."""
    fmu = cfmu_kit.feedthrough(2)
    src = cfmu_kit.fast(2)
    control = StepControl(rel_tolerance=0.0, abs_tolerance=1e-4, outputs=("ft.Real_integral",))
    outcomes = []

    def build(isolate):
        system = System([Component("src", src, {"u1": 1.0}), Component("ft", fmu, isolate=isolate)],
                        [Connection("src.y1", "ft.Real_input")])
        return system, Experiment(stop=0.1, step=0.05, algorithm=Algorithm.VARIABLE_STEP,
                                  step_control=control), ["ft.Real_integral", "src.y1"]

    for isolate in (False, True):
        system, experiment, names = build(isolate)
        rec = Recorder(names)
        with Execution(system, experiment, [rec]) as run:
            outcomes.append((run.run(), rec.result, type(run.instances[1])))
    (plain, a, t_a), (isolated, b, t_b) = outcomes
    assert (t_a, t_b) == (FmuInstance, IsolatedFmu)
    assert isolated.rejected_steps == plain.rejected_steps > 0
    _assert_identical(a, b)


def test_fmu_state_get_set_and_serialize_through_the_child(fmus):
    """MockIntegrator (PythonFMU, canSerializeFMUstate): the serialized bytes are those
    of the in-process instance, and a state rebuilt from them restores the value."""
    desc = describe_fmu(fmus["MockIntegrator"])
    seen = []
    for opener in (open_fmu, open_isolated_fmu):
        with opener(desc, "integ") as fmu:
            fmu.enter_initialization(0.0, 1.0, None)
            fmu.set_value("u", 2.0)
            fmu.exit_initialization()
            step = fmu.stepper(0.1)
            for n in range(3):
                step(n * 0.1)
            state = fmu.get_state()
            data = fmu.serialize_state(state)
            at_snapshot = fmu.get_real("x")
            for n in range(3, 6):
                step(n * 0.1)
            later = fmu.get_real("x")
            rebuilt = fmu.deserialize_state(data)
            fmu.set_state(rebuilt)
            restored = fmu.get_real("x")
            fmu.set_state(state)
            fmu.free_state(state)
            fmu.free_state(rebuilt)
            seen.append((data, at_snapshot, later, restored))
    assert seen[0] == seen[1]
    data, at_snapshot, later, restored = seen[1]
    assert (at_snapshot, later, restored) == (pytest.approx(0.6, rel=1e-15), pytest.approx(1.2, rel=1e-15), at_snapshot)
    assert isinstance(data, bytes) and data


def test_failures_raise_what_they_raise_in_process(cfmu_kit):
    """fmi2Error from doStep (another step size, which this FMU refuses): the same
    exception class, fields and text (FMU log included) as in process."""
    desc = describe_fmu(cfmu_kit.feedthrough(2, capabilities=Capabilities(variable_step=False)))
    errors = []
    for opener in (open_fmu, open_isolated_fmu):
        with opener(desc, "vendor") as fmu:
            fmu.enter_initialization(0.0, 1.0, None)
            fmu.exit_initialization()
            fmu.do_step(0.0, 0.01)
            with pytest.raises(FmuCallError) as info:
                fmu.do_step(0.01, 0.02)
            err = info.value
            errors.append((type(err), err.component, err.function, err.status, err.time, err.log, str(err)))
    assert errors[0] == errors[1]
    assert errors[1][1:5] == ("vendor", "fmi2DoStep", 3, 0.01)
    assert "communication step size 0.02 differs from the first 0.01" in errors[1][5][-1]


def test_discard_and_log_messages_are_forwarded(fmus, caplog):
    """MockDiscard logs a warning and discards at t = 0.5: the same outcome, the same
    records on the ehss_fmi.master.fmi logger, the same per-component log buffer."""
    seen = []
    for isolate in (False, True):
        system = System([Component("src", fmus["MockSource"], {"a": 1.0}),
                         Component("dut", fmus["MockDiscard"], {"discard_at": 0.5}, isolate=isolate)],
                        [Connection("src.y", "dut.u")])
        rec = Recorder(["dut.x"])
        caplog.clear()
        with caplog.at_level(logging.DEBUG, logger="ehss_fmi.master.fmi"):
            with Execution(system, Experiment(stop=1.0, step=0.1), [rec]) as run:
                outcome = run.run()
                log = run.instances[1].log.last(50)
        records = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "ehss_fmi.master.fmi"]
        seen.append((outcome.completed, outcome.steps, outcome.message, log, records, rec.result["dut.x"].tolist()))
    assert seen[0] == seen[1]
    completed, steps, message, log, records, _x = seen[1]
    assert (completed, steps) == (False, 5)
    assert "component 'dut' discarded fmi2DoStep at t=0.5" in message and "rejected" in message
    assert any(level == logging.WARNING and "dut: [warning]" in text and "rejected" in text for level, text in records)


def test_an_isolated_fmu_asking_to_terminate_ends_the_run_where_it_stopped(cfmu_kit):
    """FMI 2.0: the doStep from 0.3 s stops at 0.35 s and returns fmi2Discard with
    fmi2Terminated true. The child reports the discard; the parent's status policy
    (FmuInstance._fail) asks the FMU in the child for fmi2LastSuccessfulTime and makes
    it TerminationRequested, as in process: a completed run ending at 0.35 s."""
    path = cfmu_kit.feedthrough(2, capabilities=Capabilities(terminate_at=0.35))
    seen = []
    for isolate in (False, True):
        rec = Recorder(["ft.Real_integral", "ft.Integer_counter"])
        outcome = simulate(System([Component("ft", path, {"Real_input": 2.0}, isolate=isolate)]),
                           Experiment(stop=1.0, step=0.1), [rec])
        seen.append(((outcome.completed, outcome.terminated_by, outcome.time, outcome.steps, outcome.message),
                     rec.result))
    (plain, a), (isolated, b) = seen
    assert isolated == plain and isolated[:4] == (True, "ft", 0.35, 4)
    _assert_identical(a, b)
    # by hand: t = 0, .1, .2, .3, .35; integral = 2 t; the counter counts the partial step too
    np.testing.assert_allclose(b["ft.Real_integral"], 2.0 * np.array([0.0, 0.1, 0.2, 0.3, 0.35]), rtol=1e-14, atol=0)
    assert b["ft.Integer_counter"].tolist() == [0, 1, 2, 3, 4]


def test_event_mode_log_and_an_fmi3_failure_of_an_isolated_fmu(cfmu_kit):
    """FMI 3.0 event mode in the child: the FMU's own log (one message per
    fmi3UpdateDiscreteStates) reaches the parent's buffer in order, the event count too;
    then fmi3SerializedFMUStateSize fails (the kit cannot serialize) with the same text."""
    path = cfmu_kit.feedthrough(3, capabilities=Capabilities(event_mode=True, event_every=3))
    seen = []
    for isolate in (False, True):
        system = System([Component("ft", path, {"Float64_input": 2.0}, event_mode=True, isolate=isolate)])
        rec = Recorder(["ft.Float64_integral"])
        with Execution(system, Experiment(stop=0.1, step=0.01), [rec]) as run:
            assert run.run().completed
            fmu = run.instances[0]
            with pytest.raises(FmuCallError) as info:
                fmu.serialize_state(fmu.get_state())
            seen.append((fmu.log.last(200), fmu.events, rec.result["ft.Float64_integral"].tolist(), str(info.value)))
    assert seen[0] == seen[1]
    log, events, _x, error = seen[1]
    updates = [m.split("t=")[1] for m in log if "updateDiscreteStates" in m]
    assert [float(t) for t in updates] == pytest.approx([0.0, 0.03, 0.06, 0.09], abs=1e-15)
    assert error.startswith("component 'ft': fmi3SerializedFMUStateSize returned error at t=0.09 s")


def test_two_instances_of_a_once_per_process_fmu_run_isolated_automatically(cfmu_kit, caplog):
    """KitFast2 declaring canBeInstantiatedOnlyOncePerProcess (its library refuses a
    second live instance): a runs in process, b in a child, with a note. b's lag follows
    y_b += h (y_a - y_b) / tau with y_a += h (1 - y_a) / tau (tau = 0.01 = h)."""
    path = cfmu_kit.fast(2, capabilities=Capabilities(once_per_process=True))
    system = System([Component("a", path, {"u1": 1.0}), Component("b", path)], [Connection("a.y1", "b.u1")])
    with caplog.at_level(logging.INFO):
        report = system.validate()
    note = ('components a, b are instances of one FMU (KitFast2), which declares '
            'canBeInstantiatedOnlyOncePerProcess="true": b runs in a process of its own (isolated automatically)')
    assert [(w.path, w.message) for w in report.warnings if "OncePerProcess" in w.message] == [("components.b", note)]
    # a note (done for the user, nothing may be wrong), not a warning
    (record,) = [r for r in caplog.records if note in r.getMessage()]
    assert record.levelno == logging.INFO and is_note(record)
    rec = Recorder(["a.y1", "b.y1"])
    with Execution(system, Experiment(stop=5 * H, step=H, algorithm=Algorithm.JACOBI), [rec]) as run:
        assert run.run().completed
        kinds = [type(i) for i in run.instances]
    assert kinds == [FmuInstance, IsolatedFmu]
    ya, yb, expected_a, expected_b = 0.0, 0.0, [0.0], [0.0]
    for _ in range(5):  # Jacobi: both step with the values of t_n
        ya, yb = ya + H * (1.0 - ya) / 0.01, yb + H * (ya - yb) / 0.01
        expected_a.append(ya)
        expected_b.append(yb)
    np.testing.assert_allclose(rec.result["a.y1"], expected_a, rtol=1e-15)
    np.testing.assert_allclose(rec.result["b.y1"], expected_b, rtol=1e-15)
    # both isolated by the scenario: no note, both in children
    explicit = System([Component("a", path, isolate=True), Component("b", path, isolate=True)])
    assert not [w for w in explicit.validate().warnings if "OncePerProcess" in w.message]
    assert explicit.isolated() == {"a", "b"}


class _KillChild(Observer):
    """Kills the child of ``component`` with ``signum`` once communication point ``at`` is observed."""

    def __init__(self, execution: Execution, component: str, at: int, signum: int) -> None:
        self.execution, self.component, self.at, self.signum = execution, component, at, signum

    def variables(self):
        return ()

    def start(self, binding) -> None:
        pass

    def observe(self, n: int, t: float) -> None:
        if n == self.at:
            instance = next(i for i in self.execution.instances if i.name == self.component)
            os.kill(instance.pid, self.signum)
            os.waitid(os.P_PID, instance.pid, os.WEXITED | os.WNOWAIT)  # dead before the next call

    def finish(self, n: int, t: float) -> None:
        pass


def test_crash_of_an_isolated_fmu_is_one_line_naming_component_function_time_and_signal(cfmu_kit):
    """The child of b dies by SIGSEGV after t = 0.03 s: its next call (Gauss-Seidel: b's
    inputs from a, which stepped first) raises FmuCrashed; the recorder holds the points
    up to 0.03 s; every instance is freed and its folder removed; no child is left."""
    fmu = cfmu_kit.fast(2)
    system = System([Component("a", fmu, {"u1": 1.0}), Component("b", fmu, isolate=True)], [Connection("a.y1", "b.u1")])
    rec = Recorder(["b.y1"])
    execution = Execution(system, Experiment(stop=0.1, step=H), [rec])
    execution.observers += (_KillChild(execution, "b", 3, signal.SIGSEGV),)
    with pytest.raises(FmuCrashed) as info:
        with execution:
            execution.run()
    crash = info.value
    assert str(crash) == ("component b crashed its isolated process in fmi2SetReal at t = 0.03 s: "
                          "SIGSEGV (segmentation fault)")
    assert (crash.component, crash.function, crash.time, crash.signal, crash.exit_code) == (
        "b", "fmi2SetReal", 0.03, signal.SIGSEGV, None)
    assert (crash.reached, crash.steps) == (0.03, 3)
    assert rec.result["time"].tolist() == pytest.approx([0.0, 0.01, 0.02, 0.03], abs=1e-15)
    assert all(i.closed and not i.unzip_dir.exists() for i in execution.closed_instances)
    assert live_children() == ()


ORPHAN = textwrap.dedent(r"""
    import os, sys, threading
    from ehss_fmi.master import describe_fmu, open_isolated_fmu
    how = sys.argv[2]
    opened = []
    def open_it():
        opened.append(open_isolated_fmu(describe_fmu(sys.argv[1]), "vendor"))
    if how == "thread":                # as in a Dask worker: no PDEATHSIG, the child watches its parent
        worker = threading.Thread(target=open_it)
        worker.start()
        worker.join()
    else:
        open_it()
    print(opened[0].pid, flush=True)
    if how == "raise":
        raise RuntimeError("the master fails")   # atexit kills the child
    sys.stdin.read()                   # "kill", "thread": wait for SIGKILL
""")


def test_no_orphan_process_when_the_master_ends_any_way(cfmu_kit):
    """The master is SIGKILLed (the FMU opened in its main thread: PDEATHSIG; or in
    another thread: the child's watch on its parent) or dies of an exception (atexit):
    its isolated FMU's process ends too. The three masters run side by side."""
    path = cfmu_kit.fast(2)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    masters = {how: subprocess.Popen([sys.executable, "-c", ORPHAN, str(path), how], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
               for how in ("kill", "thread", "raise")}
    children = {}
    try:
        for how, master in masters.items():
            children[how] = int(master.stdout.readline())
            assert running(children[how]) or how == "raise"  # that master's atexit may have ended it
        masters["kill"].kill()
        masters["thread"].kill()
        codes = {how: master.wait(timeout=60) for how, master in masters.items()}
    finally:
        for master in masters.values():
            master.kill()
            master.communicate()
    assert codes == {"kill": -signal.SIGKILL, "thread": -signal.SIGKILL, "raise": 1}
    for how, child in children.items():
        assert gone(child), f"{how}: isolated FMU process {child} outlived its master"


def test_a_hanging_isolated_fmu_is_named_and_killed_by_an_abort(cfmu_kit):
    """The faulty plant sleeps forever in its doStep at t = 0.03 s: waiting_calls() names
    that call (what an abort reports), kill_children() ends the child, and the master,
    blocked on the reply, gets FmuCrashed (SIGKILL) and frees everything."""
    path = cfmu_kit.faulty(2)
    system = System([Component("plant", path, {"fault": int(Fault.HANG), "fault_phase": int(Phase.DO_STEP),
                                               "fault_time": 0.03}, isolate=True)])
    rec = Recorder(["plant.x"])
    execution = Execution(system, Experiment(stop=0.1, step=H), [rec])
    raised: list[BaseException] = []

    def run() -> None:
        try:
            with execution:
                execution.run()
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            raised.append(exc)

    master = threading.Thread(target=run, daemon=True)
    master.start()
    try:
        _wait_for_the_hang_then_abort(master)
    finally:
        kill_children()  # never leave the thread blocked (and the test session with it)
        master.join(60)
    assert not master.is_alive()
    assert len(raised) == 1 and isinstance(raised[0], FmuCrashed), raised
    assert str(raised[0]) == "component plant crashed its isolated process in fmi2DoStep at t = 0.03 s: SIGKILL (killed)"
    assert rec.result["time"][-1] == pytest.approx(0.03)
    assert all(i.closed and not i.unzip_dir.exists() for i in execution.closed_instances)


def _wait_for_the_hang_then_abort(master: threading.Thread) -> None:
    def hung() -> bool:  # the steps before 0.03 s return: wait for the one that does not
        return [(c, f, t if t is None else round(t, 12)) for c, f, t, _pid in waiting_calls()] == [
            ("plant", "fmi2DoStep", 0.03)]

    end = time.monotonic() + 60
    while not hung() and master.is_alive() and time.monotonic() < end:
        time.sleep(0.02)
    assert hung(), waiting_calls()
    assert kill_children() == 1


def test_isolate_flag_is_checked_with_its_key():
    """``isolate`` must be a boolean: located in the scenario file, and in the API."""
    from ehss_fmi.master import DefinitionError
    from ehss_fmi.scenario import ScenarioFormatError, parse_scenario

    text = ('[scenario]\nname = "s"\n[components.plant]\nfmu = "p.fmu"\nisolate = "yes"\n'
            '[experiment]\nstop = 1.0\ncommunication_step = 0.1\n')
    with pytest.raises(ScenarioFormatError) as info:
        parse_scenario(text, Path("s.toml"))
    assert str(info.value) == 's.toml: components.plant.isolate = "yes": must be true or false'
    with pytest.raises(DefinitionError, match=r"component plant: isolate = 1 must be true or false"):
        Component("plant", "p.fmu", isolate=1)
