"""Ctrl-C while the FMU's Python code runs: the call finishes, returns its normal status,
and the host sees KeyboardInterrupt afterwards in its own code (fmu/runtime.py defers SIGINT
during every FMU call, the native loader re-delivers it with PyErr_SetInterrupt() once the
call is back in C). Before, the interrupt was raised inside the FMU and became fmi2Fatal."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

from ehss_fmi.fmu.build import Model
from fmu_harness import HERE

H = 0.5  # s: one plant step of about 0.15 s CPU per 0.05 s at rtol 1e-12, so ~1.5 s

CHILD = r"""
import sys, traceback
from pathlib import Path
from fmu_harness import Extracted, Instance
ex = Extracted.of(Path(sys.argv[1]))
H = float(sys.argv[2])
inst = Instance(ex)
inst.initialize(rtol=1e-12)
inst.set(u=0.05)
print("go", flush=True)
try:
    inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
    print("no interrupt", flush=True)
except KeyboardInterrupt:
    frames = [f.filename.rsplit("/", 1)[-1] + ":" + f.name
              for f in traceback.extract_tb(sys.exc_info()[2])]
    print("interrupted in", " ".join(frames), flush=True)
# the interrupted step completed: the FMU is at t = H and steps on from there
inst.fmu.doStep(currentCommunicationPoint=H, communicationStepSize=1e-4)
print("x", repr(inst.get(["x"])[0]), flush=True)
print("statuses", sorted({s for s, m in inst.messages}), flush=True)
inst.free()
"""

REFERENCE = r"""
import sys
from pathlib import Path
from fmu_harness import Extracted, Instance
inst = Instance(Extracted.of(Path(sys.argv[1])))
H = float(sys.argv[2])
inst.initialize(rtol=1e-12)
inst.set(u=0.05)
inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
inst.fmu.doStep(currentCommunicationPoint=H, communicationStepSize=1e-4)
print("x", repr(inst.get(["x"])[0]), flush=True)
inst.free()
"""


def _python(code: str, *args: str) -> subprocess.Popen:
    import os

    env = dict(os.environ, PYTHONPATH=str(HERE))
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=str(HERE))


def test_sigint_during_do_step_is_seen_by_the_host_after_the_call(fmus):
    fmu = str(fmus[Model.PLANT])
    child = _python(CHILD, fmu, repr(H))
    assert child.stdout.readline().strip() == "go"
    time.sleep(0.3)  # inside the step (it takes > 1 s)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=300)
    assert child.returncode == 0, err[-3000:]
    lines = dict(line.split(" ", 1) for line in out.splitlines() if " " in line)
    frames = lines["interrupted"].split()
    # raised in FMPy's own code after fmi2DoStep returned, not in the FMU's
    assert frames[-1] == "runtime.py:handler" and "fmi1.py:_call" in frames, frames
    assert not any(f.startswith(("facades", "interface")) for f in frames), frames
    assert lines["statuses"] == "[0]"  # no error, no fatal: only the loader's info message
    # the step finished: the result equals an uninterrupted run's, bit for bit
    ref = _python(REFERENCE, fmu, repr(H))
    ref_out, ref_err = ref.communicate(timeout=300)
    assert ref.returncode == 0, ref_err[-2000:]
    assert lines["x"] == ref_out.split()[-1]
