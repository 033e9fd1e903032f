"""The faulty plant of the C test FMU kit, driven by FMPy alone in a forked child: each
fault in each phase really happens there (a signal, an exit status, a hang), and with
``fault = NONE`` the model follows its equations (tests/cfmus/README.md)."""

from __future__ import annotations

import faulthandler
import os
import signal
import time

import fmpy
import pytest
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.model_description import read_model_description

from .kit import Capabilities, Fault, Phase
from .test_kit import _plain_exception

H = 0.01
STEPS = 5


def _drive(path, unzip, parameters: dict, steps: int = STEPS) -> list[tuple[float, float]]:
    """Instantiate, set the parameters, initialize, step ``steps`` times with u = 1,
    terminate and free; return (x, v) after each step."""
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    v3 = md.fmiVersion.startswith("3")
    cls = FMU3Slave if v3 else FMU2Slave
    fmu = cls(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    fmu.instantiate()
    reals = {k: float(val) for k, val in parameters.items() if isinstance(val, float)}
    ints = {k: int(val) for k, val in parameters.items() if not isinstance(val, float)}
    set_real = fmu.setFloat64 if v3 else fmu.setReal
    set_int = fmu.setInt32 if v3 else fmu.setInteger
    get_real = fmu.getFloat64 if v3 else fmu.getReal
    if reals:
        set_real([vr[k] for k in reals], list(reals.values()))
    if ints:
        set_int([vr[k] for k in ints], list(ints.values()))
    if v3:
        fmu.enterInitializationMode(startTime=0.0)
    else:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    set_real([vr["u"]], [1.0])
    out = []
    for n in range(steps):
        fmu.doStep(currentCommunicationPoint=n * H, communicationStepSize=H)
        out.append(tuple(get_real([vr["x"], vr["v"]])))
    fmu.terminate()
    fmu.freeInstance()
    return out


def _in_child(path, unzip, parameters: dict) -> tuple[int, float]:
    """Run :func:`_drive` in a forked child; return (its wait status, seconds waited).
    A child still running 0.3 s after it was forked is killed (status: SIGKILL)."""
    pid = os.fork()
    if pid == 0:  # the child: never return into pytest
        faulthandler.disable()  # pytest's: no traceback dump of the expected crashes
        code = 0
        try:
            _drive(path, unzip, parameters)
        except BaseException:  # noqa: BLE001 - any Python error: report it as status 99
            code = 99
        os._exit(code)
    start = time.monotonic()
    while time.monotonic() - start < 0.3:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status, time.monotonic() - start
        time.sleep(0.01)
    os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    return status, time.monotonic() - start


@pytest.mark.parametrize("version", [2, 3])
def test_faulty_plant_without_fault_follows_its_equations(cfmu_kit, tmp_path, version):
    path = cfmu_kit.faulty(version)
    out = _drive(path, fmpy.extract(str(path), unzipdir=str(tmp_path / "u")), {"m": 300.0})
    # reference: x_{n+1} = x_n + h v_n, v_{n+1} = v_n + h (1 - v_n) / tau, tau = 0.01 = h
    x = v = 0.0
    for n in range(STEPS):
        x, v = x + H * v, v + H * (1.0 - v) / 0.01
        assert out[n] == pytest.approx((x, v), rel=1e-15, abs=1e-300)


# SIGSEGV/SIGABRT: the signal; EXIT: the exit status asked for (7); a hang: still
# running after 0.3 s (a hang never returns, so this cannot pass for a returning call).
EXPECTED = {Fault.SEGV: ("signal", signal.SIGSEGV), Fault.ABORT: ("signal", signal.SIGABRT),
            Fault.EXIT: ("exit", 7), Fault.HANG: ("signal", signal.SIGKILL)}


# every fault in every phase but instantiation (its fault is a build's start value: two
# builds, the same kit_fault() as the other phases)
CASES = [(f, p) for p in Phase if p is not Phase.INSTANTIATE for f in EXPECTED]
CASES += [(Fault.SEGV, Phase.INSTANTIATE), (Fault.EXIT, Phase.INSTANTIATE)]


@pytest.mark.parametrize(("fault", "phase"), CASES, ids=[f"{f.name}-{p.name}" for f, p in CASES])
def test_each_fault_happens_in_its_phase(cfmu_kit, tmp_path, fault, phase):
    if phase is Phase.INSTANTIATE:  # seen only through the start values: a build of its own
        path = cfmu_kit.faulty(2, fault, phase, exit_status=7)
        parameters: dict = {}
    else:  # one build for the other phases, the fault chosen by parameters
        path = cfmu_kit.faulty(2)
        parameters = {"fault": int(fault), "fault_phase": int(phase), "fault_exit_status": 7}
    unzip = fmpy.extract(str(path), unzipdir=str(tmp_path / "u"))
    status, _ = _in_child(path, unzip, parameters)
    kind, value = EXPECTED[fault]
    if kind == "signal":
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == value, status
    else:
        assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == value, status


def test_do_step_fault_at_a_time_and_a_mass_only(cfmu_kit, tmp_path):
    path = cfmu_kit.faulty(3, Fault.ABORT, Phase.DO_STEP, at_time=0.02, when_m=300.0)
    unzip = fmpy.extract(str(path), unzipdir=str(tmp_path / "u"))
    # m = 200: never faults (exit 0 after all 5 steps); m = 300: aborts at t = 0.02 s
    status, _ = _in_child(path, unzip, {"m": 200.0})
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
    status, _ = _in_child(path, unzip, {"m": 300.0})
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGABRT
    # fault_time beyond the last step's start (0.04 s): no fault
    status, _ = _in_child(path, unzip, {"m": 300.0, "fault_time": 0.05})
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0


def test_once_per_process_faulty_plant_refuses_a_second_instance(cfmu_kit, tmp_path):
    path = cfmu_kit.faulty(2, capabilities=Capabilities(once_per_process=True))
    md = read_model_description(str(path))
    assert md.coSimulation.canBeInstantiatedOnlyOncePerProcess
    unzip = fmpy.extract(str(path), unzipdir=str(tmp_path / "u"))
    first = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="a")
    first.instantiate()
    try:
        second = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                           instanceName="b")
        assert "Failed to instantiate" in _plain_exception(second.instantiate)
    finally:
        first.freeInstance()
