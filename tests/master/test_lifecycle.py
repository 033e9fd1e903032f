"""Status policy, error reporting, freeing, discard handling and variable step."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi.master import (
    Algorithm,
    Component,
    Connection,
    Execution,
    Experiment,
    FmuLoadError,
    Recorder,
    StepControl,
    StepDiscarded,
    System,
    SystemConsistencyError,
    describe_fmu,
    open_fmu,
)
from ehss_fmi.master.fmi import Channel


SRC = Path(__file__).resolve().parents[2] / "src"


def driven(fmus, model: str, params: dict) -> System:
    return System(
        [Component("src", fmus["MockSource"], {"a": 1.0}), Component("dut", fmus[model], params)],
        [Connection("src.y", "dut.u")],
    )


# PythonFMU 0.7.0 corrupts the interpreter (segfaults in a later garbage
# collection) after a slave raised a Python exception, so the tests in which
# a mock slave raises run in a child process.
ISOLATED = r"""
import json, sys
from pathlib import Path
from ehss_fmi.master import *
fmus = {k: Path(v) for k, v in json.loads(sys.argv[1]).items()}
case = sys.argv[2]
report = {}
if case == "error":
    system = System([Component("src", fmus["MockSource"], {"a": 1.0}), Component("dut", fmus["MockFailing"], {"fail_at": 0.5})],
                    [Connection("src.y", "dut.u")])
    rec = Recorder(["dut.x"])
    execution = Execution(system, Experiment(stop=1.0, step=0.1), [rec])
    try:
        with execution:
            execution.run()
    except FmuCallError as err:
        report = {"type": type(err).__name__, "component": err.component, "function": err.function, "time": err.time,
                  "log": list(err.log), "text": str(err), "last_time": float(rec.result["time"][-1]),
                  "freed": [i.closed and not i.unzip_dir.exists() for i in execution.closed_instances]}
else:
    try:
        with Execution(System([Component("gain", fmus["MockGain"], {"k": 1e9})]), Experiment(stop=0.1, step=0.1)):
            pass
    except ParameterRejectedError as err:
        report = {"type": type(err).__name__, "text": str(err)}
print(json.dumps(report))
"""


def run_isolated(fmus, case: str) -> dict:
    paths = json.dumps({k: str(v) for k, v in fmus.items()})
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", ISOLATED, paths, case], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_error_mid_run_names_component_function_time_and_log_and_frees(fmus):
    err = run_isolated(fmus, "error")
    assert err["type"] == "FmuCallError"
    assert (err["component"], err["function"], err["time"]) == ("dut", "fmi2DoStep", 0.5)
    assert any("pressure sensor saturated at t=0.500" in line for line in err["log"])
    assert "component 'dut': fmi2DoStep returned" in err["text"] and "t=0.5 s" in err["text"]
    assert err["freed"] == [True, True]
    assert err["last_time"] == pytest.approx(0.5)  # data up to the failure kept


def test_discard_in_fixed_step_stops_cleanly(fmus, caplog):
    rec = Recorder(["dut.x"])
    execution = Execution(driven(fmus, "MockDiscard", {"discard_at": 0.5}), Experiment(stop=1.0, step=0.1), [rec])
    with caplog.at_level(logging.WARNING), execution:
        outcome = execution.run()
    assert not outcome.completed and outcome.steps == 5 and outcome.time == pytest.approx(0.5)
    assert "component 'dut' discarded fmi2DoStep at t=0.5" in outcome.message
    assert "rejected" in outcome.message  # the FMU's own log message
    assert "stopped early" in caplog.text
    np.testing.assert_allclose(rec.result["time"], np.arange(6) * 0.1, atol=1e-15)


def test_variable_step_retries_discarded_steps(fmus):
    exp = Experiment(stop=1.0, step=0.1, algorithm=Algorithm.VARIABLE_STEP, step_control=StepControl(rel_tolerance=1.0, abs_tolerance=1.0))
    rec = Recorder(["dut.x"])
    with Execution(driven(fmus, "MockDiscard", {"discard_at": 1e9, "max_step": 0.03}), exp, [rec]) as execution:
        outcome = execution.run()
    assert outcome.completed and outcome.rejected_steps > 0
    np.testing.assert_allclose(rec.result["time"], np.arange(11) * 0.1, atol=1e-15)


def test_variable_step_error_control_and_rollback(fmus):
    """x' = t with ZOH: a step H loses H^2/2; step doubling keeps the two-half
    result (loses H^2/4 per step), so x(1) = 1/2 - sum(H_i^2)/4 < 1/2 exactly.
    Without rollback rejected attempts would be integrated too (x > 1/2)."""
    ctl = StepControl(rel_tolerance=0.0, abs_tolerance=1e-5, outputs=("integ.x",))
    exp = Experiment(stop=1.0, step=0.1, algorithm=Algorithm.VARIABLE_STEP, step_control=ctl)
    system = System([Component("src", fmus["MockSource"], {"a": 1.0}), Component("integ", fmus["MockIntegrator"])],
                    [Connection("src.y", "integ.u")])
    rec = Recorder(["integ.x"])
    with Execution(system, exp, [rec]) as execution:
        outcome = execution.run()
    assert outcome.completed and outcome.rejected_steps > 0
    loss = 0.5 - rec.result["integ.x"][-1]
    # accepted steps satisfy H^2/4 <= 1e-5 -> H <= 6.3e-3: loss <= 1 * 6.3e-3 / 4
    assert 0 < loss <= 6.4e-3 / 4
    assert loss < 0.05 / 10  # the fixed-step (h = 0.1) loss is h/2 = 0.05


def test_variable_step_refused_without_get_set_state(fmus):
    system = System([Component("src", fmus["MockSource"]), Component("integ", fmus["MockIntegratorNoState"])],
                    [Connection("src.y", "integ.u")])
    execution = Execution(system, Experiment(stop=1.0, step=0.1, algorithm=Algorithm.VARIABLE_STEP))
    with pytest.raises(SystemConsistencyError) as info:
        execution.__enter__()
    assert [p.path for p in info.value.problems] == ["components.integ"]
    assert "canGetAndSetFMUstate" in str(info.value)
    assert execution.instances == []


def test_parameter_rejected_at_initialization_is_named(fmus):
    err = run_isolated(fmus, "parameter")
    assert err["type"] == "ParameterRejectedError"
    assert "component 'gain'" in err["text"] and "k = 1000000000.0" in err["text"]
    assert "rejected: |k| must be <= 1e6" in err["text"]  # the FMU's log message


@pytest.mark.parametrize(
    ("key", "reason"),
    [("MeOnly", "no CoSimulation interface"), ("NotAZip", "not a zip"), (None, "no such FMU file")],
)
def test_bad_fmu_files_are_named(fmus, tmp_path, key, reason):
    path = fmus[key] if key else tmp_path / "missing.fmu"
    with pytest.raises(FmuLoadError) as info:
        describe_fmu(path)
    assert str(path) in str(info.value) and reason in str(info.value)


def test_log_buffer_is_bounded_and_discard_is_reported(fmus):
    desc = describe_fmu(fmus["MockDiscard"])
    with open_fmu(desc, "d", log_capacity=2) as inst:
        inst.set_value("discard_at", 0.0)
        inst.enter_initialization(0.0, 1.0, None)
        inst.exit_initialization()
        for t in (0.0, 0.1, 0.2):
            with pytest.raises(StepDiscarded, match="discarded fmi2DoStep at t="):
                inst.do_step(t, 0.1)
        assert len(inst.log) == 2
        assert "from t=0.200 rejected" in inst.log.last(1)[0]
    assert inst.closed and not inst.unzip_dir.exists()


def test_fmi3_fmu_behind_the_same_interface(fmus):
    desc = describe_fmu(fmus["MockGain3"])
    assert desc.fmi_version == 3
    with open_fmu(desc, "g3") as inst:
        inst.set_value("k", 4.0)
        inst.enter_initialization(0.0, 1.0, None)
        inst.exit_initialization()
        u, y = np.array([0.25]), np.zeros(1)
        real = desc.variables["u"].fmi_type
        inst.configure_io([Channel(real, [desc.variables["u"].value_reference], u)],
                          [Channel(real, [desc.variables["y"].value_reference], y)])
        inst.write_inputs(0.0)
        inst.read_outputs(0.0)
        assert y[0] == 1.0
        inst.do_step(0.0, 0.1)
        state = inst.get_state()
        inst.set_state(state)
        inst.free_state(state)
        inst.terminate()


def test_master_does_not_import_pythonfmu():
    # every submodule and public name (the package imports them when first used)
    code = ("import pkgutil, sys, ehss_fmi.master as m\n"
            "assert m._SUBMODULES == {i.name for i in pkgutil.iter_modules(m.__path__)}, m._SUBMODULES\n"
            "for name in sorted(m._SUBMODULES): getattr(m, name)\n"
            "from ehss_fmi.master import *\n"
            "print(len([n for n in sys.modules if n.startswith('ehss_fmi.master.')]), "
            "sorted(n for n in sys.modules if n.startswith('pythonfmu')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    count, _, imported = out.stdout.strip().partition(" ")
    assert int(count) == 16 and imported == "[]"


def test_master_names_come_from_the_submodules_the_package_lists():
    """ehss_fmi.master imports its public names when first used (_EXPORTS); each is found
    in the submodule listed, and the static-checker block imports the same names."""
    import ast
    import importlib

    import ehss_fmi.master as master

    for module, names in master._EXPORTS.items():
        sub = importlib.import_module(f"ehss_fmi.master.{module}")
        assert all(getattr(master, n) is getattr(sub, n) for n in names), module
    tree = ast.parse(Path(master.__file__).read_text())
    checked = {(node.module, a.name) for node in ast.walk(tree)
               if isinstance(node, ast.ImportFrom) and node.level == 1 for a in node.names}
    assert checked == {(m, n) for m, names in master._EXPORTS.items() for n in names}
    assert sorted(master.__all__) == sorted(n for names in master._EXPORTS.values() for n in names)
