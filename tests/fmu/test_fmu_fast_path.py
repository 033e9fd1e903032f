"""The loader's fast path (loader.c, "the fast path"): fmi2GetReal, fmi2SetReal and
fmi2DoStep call the slave's bound methods directly instead of going through PythonFMU's
binary. It must change nothing but the speed: the same values bit for bit, the same
statuses and status queries, and a slave made anew by fmi2Reset is bound again.
(``python benchmarks/fmu_overhead.py`` measures the speed.)"""

from __future__ import annotations

import ctypes
import json
import math

import pytest
from fmpy.fmi2 import fmi2Boolean, fmi2LastSuccessfulTime, fmi2Real, fmi2Terminated

from ehss_fmi.fmu.build import Model
from fmu_harness import STATUS, FMICallException, Instance, run_python

# A plant driven by an SMC through 300 communication steps, every output recorded at
# every step as repr (so "equal" means bit for bit), with the loader's trace on stderr.
_CLOSED_LOOP = r"""
import json, sys
from pathlib import Path
from fmu_harness import Extracted, Instance
plant = Instance(Extracted.of(Path(sys.argv[1])), "plant")
smc = Instance(Extracted.of(Path(sys.argv[2])), "smc")
plant.initialize(m=200.0)
smc.initialize(m_n=135.0, acceleration_source=0)
rows, h = [], 1e-4
for n in range(300):
    x, v, a, P_L = plant.get(["x", "v", "a", "P_L"])
    smc.set(x=x, v=v, a=a, P_L=P_L, x_ref=1e-3, v_ref=0.0, a_ref=0.0, j_ref=0.0)
    u = smc.get(["u"])[0]
    plant.set(u=u)
    rows.append([repr(y) for y in plant.outputs() + smc.outputs()])
    plant.fmu.doStep(currentCommunicationPoint=n * h, communicationStepSize=h)
    smc.fmu.doStep(currentCommunicationPoint=n * h, communicationStepSize=h)
print(json.dumps(rows))
plant.free(); smc.free()
"""


def _closed_loop(fmus, monkeypatch, fast: bool):
    monkeypatch.setenv("EHSS_FMI_LOADER_DEBUG", "1")
    if fast:
        monkeypatch.delenv("EHSS_FMI_LOADER_FAST", raising=False)
    else:
        monkeypatch.setenv("EHSS_FMI_LOADER_FAST", "0")
    done = run_python(_CLOSED_LOOP, str(fmus[Model.PLANT]), str(fmus[Model.SMC]), timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


def test_fast_path_gives_the_same_values_bit_for_bit(fmus, monkeypatch):
    fast_rows, fast_trace = _closed_loop(fmus, monkeypatch, fast=True)
    slow_rows, slow_trace = _closed_loop(fmus, monkeypatch, fast=False)
    # the fast path was taken by both instances in one run and by none in the other
    assert fast_trace.count("fast path bound for instance") == 2, fast_trace[-2000:]
    assert "fast path bound" not in slow_trace and "fast path off" in slow_trace
    assert len(fast_rows) == len(slow_rows) == 300
    assert fast_rows == slow_rows
    # and the loop did move: 300 steps of 0.1 ms towards a 1 mm step
    assert 0.0 < float(fast_rows[-1][0]) < 1e-3


def _real_status(inst: Instance) -> float:
    value = fmi2Real()
    assert inst.fmu.fmi2GetRealStatus(inst.fmu.component, fmi2LastSuccessfulTime,
                                      ctypes.byref(value)) == STATUS["ok"]
    return value.value


def _terminated(inst: Instance) -> bool:
    value = fmi2Boolean()
    assert inst.fmu.fmi2GetBooleanStatus(inst.fmu.component, fmi2Terminated,
                                         ctypes.byref(value)) == STATUS["ok"]
    return bool(value.value)


def test_status_queries_follow_the_steps(extracted):
    """PythonFMU's answers, kept by the loader now that steps may bypass PythonFMU: the
    end of the last successful step, its start after a refused step (which also asks the
    master to terminate)."""
    inst = Instance(extracted[Model.PLANT])
    inst.initialize()
    assert math.isnan(_real_status(inst))
    t, h = 0.0, 1e-4
    for n in range(3):
        t = n * h
        inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    assert _real_status(inst) == t + h
    assert not _terminated(inst)
    inst.set(u=math.nan)
    with pytest.raises(FMICallException) as info:
        inst.fmu.doStep(currentCommunicationPoint=t + h, communicationStepSize=h)
    assert info.value.status == STATUS["discard"]
    assert _real_status(inst) == t + h  # the refused step started (and ended) there
    assert _terminated(inst)
    inst.fmu.reset()
    assert math.isnan(_real_status(inst)) and not _terminated(inst)
    inst.fmu.freeInstance()


def test_reset_binds_the_new_slave(extracted):
    """fmi2Reset makes a new Python slave: after it the fast path must talk to the new one
    (a stale binding would still see the old slave's parameters and state)."""
    ex = extracted[Model.PLANT]
    inst = Instance(ex)
    inst.initialize(m=50.0)
    inst.set(u=0.01)
    for _ in range(5):
        inst.step(1e-4)
    inst.fmu.reset()
    inst.initialize(m=200.0)
    inst.set(u=0.01)
    for _ in range(5):
        inst.step(1e-4)
    fresh = Instance(ex, "fresh")
    fresh.initialize(m=200.0)
    fresh.set(u=0.01)
    for _ in range(5):
        fresh.step(1e-4)
    assert inst.outputs() == fresh.outputs()
    assert inst.get(["m"]) == [200.0]
    inst.free()
    fresh.free()
