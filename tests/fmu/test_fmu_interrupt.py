"""Ctrl-C while an FMU call runs: the call finishes, returns its normal status, and the
host sees KeyboardInterrupt afterwards in its own code (fmu/runtime.py defers SIGINT during
every FMU call, the native loader re-delivers it with PyErr_SetInterrupt() once the call is
back in C). Before, the interrupt was raised inside the FMU and became fmi2Fatal.

The signal must arrive while the call runs, whatever the machine's speed: the child waits
inside the call (in its logger, which the FMU calls from within fmi2DoStep) until the
parent's SIGINT has been recorded."""
from __future__ import annotations

import signal
import subprocess
import sys

from ehss_fmi.fmu.build import Model
from fmu_harness import HERE

CHILD = r"""
import math, sys, time, traceback
from pathlib import Path
from fmu_harness import Extracted, Instance

import fmu_harness

# The FMU logs while fmi2DoStep runs (the loader calls the host's logger from inside the
# call): there the child tells the parent, which sends SIGINT, and waits until the FMU's
# handler has recorded it; only then does the call go on and finish.
class Waiting(list):
    def append(self, item):
        super().append(item)
        if "step rejected" in item[1]:
            print("inside", flush=True)
            deadline = time.monotonic() + 60
            while not shared.pending[0] and time.monotonic() < deadline:
                time.sleep(0.001)
            print("recorded", shared.pending[0], flush=True)

messages = Waiting()
inst = Instance(Extracted.of(Path(sys.argv[1])), messages=messages)
inst.initialize()
inst.step(1e-4)
shared = sys.modules["_ehss_fmi_runtime_sigint_v1"]  # the FMUs' SIGINT deferral

inst.set(u=math.nan)
try:
    inst.fmu.doStep(currentCommunicationPoint=inst.time, communicationStepSize=1e-4)
    print("no interrupt", flush=True)
except KeyboardInterrupt:
    frames = [f.filename.rsplit("/", 1)[-1] + ":" + f.name
              for f in traceback.extract_tb(sys.exc_info()[2])]
    print("interrupted in", " ".join(frames), flush=True)
except fmu_harness.FMICallException as e:
    print("status", e.status, flush=True)
# the call finished normally (fmi2Discard): the FMU is where it was and steps on
inst.set(u=0.01)
inst.step(1e-4)
print("x", repr(inst.get(["x"])[0]), flush=True)
print("statuses", sorted({s for s, m in messages}), flush=True)
inst.free()
"""


def _python(code: str, *args: str) -> subprocess.Popen:
    import os

    env = dict(os.environ, PYTHONPATH=str(HERE))
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=str(HERE))


def test_sigint_during_an_fmu_call_is_seen_by_the_host_after_the_call(fmus):
    child = _python(CHILD, str(fmus[Model.PLANT]))
    assert child.stdout.readline().strip() == "inside", child.stderr.read()[-3000:]
    child.send_signal(signal.SIGINT)  # Ctrl-C while fmi2DoStep is running
    out, err = child.communicate(timeout=120)
    assert child.returncode == 0, err[-3000:]
    lines = dict(line.split(" ", 1) for line in out.splitlines() if " " in line)
    assert lines.get("recorded") == "True", (out, err[-2000:])  # deferred, not raised
    assert "interrupted" in lines, (out, err[-2000:])
    frames = lines["interrupted"].split()
    # raised after fmi2DoStep returned, in FMPy's code (through the deferring handler),
    # not in the FMU's: the call itself finished with its own status (fmi2Discard here)
    assert frames[-1] == "runtime.py:handler" and "fmi1.py:_call" in frames, frames
    assert not any(f.startswith(("facades", "interface")) for f in frames), frames
    assert lines["statuses"] == "[0, 2]"  # the loader's note and the Discard: no fatal
    assert float(lines["x"]) > 0.0  # and the instance steps on
