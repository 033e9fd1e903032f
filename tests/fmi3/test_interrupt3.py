"""Ctrl-C during an FMI 3.0 call: deferred by the runtime and re-delivered by the FMI 3.0
loader after the call (PyErr_SetInterrupt), so the host sees KeyboardInterrupt in its own
code and the call returns its own status (as for FMI 2.0, tests/fmu/test_fmu_interrupt.py).
The child waits inside fmi3DoStep (in its logger) until the parent's SIGINT is recorded."""

from __future__ import annotations

import math
import signal
import subprocess
import sys

CHILD = r"""
import sys, time, traceback
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave

log = []

def logger(env, status, category, message):
    text = message.decode()
    log.append(status)
    if "step rejected" in text:
        print("inside", flush=True)
        shared = sys.modules["_ehss_fmi_runtime_sigint_v1"]
        deadline = time.monotonic() + 60
        while not shared.pending[0] and time.monotonic() < deadline:
            time.sleep(0.001)
        print("recorded", shared.pending[0], flush=True)

md = read_model_description(sys.argv[1])
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]), modelIdentifier="EhssPlant",
                instanceName="sigint")
fmu.instantiate(logMessage=logger)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.doStep(0.0, 1e-4)
fmu.setFloat64([vr["u"]], [float("nan")])
try:
    fmu.doStep(1e-4, 1e-4)
    print("no interrupt", flush=True)
except KeyboardInterrupt:
    frames = [f.filename.rsplit("/", 1)[-1] + ":" + f.name
              for f in traceback.extract_tb(sys.exc_info()[2])]
    print("interrupted in", " ".join(frames), flush=True)
except FMICallException as e:
    print("status", e.status, flush=True)
fmu.setFloat64([vr["u"]], [0.01])
fmu.doStep(1e-4, 1e-4)
print("x", repr(fmu.getFloat64([vr["x"]])[0]), flush=True)
print("statuses", sorted(set(log)), flush=True)
fmu.terminate()
fmu.freeInstance()
"""


def test_sigint_during_fmi3_do_step_is_seen_by_the_host_after_the_call(plant_fmu):
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(plant_fmu)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "inside", child.stderr.read()[-3000:]
    child.send_signal(signal.SIGINT)  # Ctrl-C while fmi3DoStep runs
    out, err = child.communicate(timeout=120)
    assert child.returncode == 0, err[-3000:]
    lines = dict(line.split(" ", 1) for line in out.splitlines() if " " in line)
    assert lines.get("recorded") == "True", (out, err[-2000:])
    frames = lines["interrupted"].split()
    # raised after fmi3DoStep returned, in FMPy's code (through the deferring handler),
    # not in the FMU's
    assert frames[-1] == "runtime.py:handler" and "fmi1.py:_call" in frames, frames
    assert not any(f.startswith(("facades", "interface")) for f in frames), frames
    assert lines["statuses"] == "[2]"  # the Discard only: no error, no fatal
    x = float(lines["x"])
    assert math.isfinite(x) and x > 0.0  # the instance steps on from where it was
