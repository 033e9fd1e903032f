"""Abnormal exits of FMPy processes that load every FMU and hit the rejected-parameter path.

    python tests/fmu/exit_check.py [--processes 200] [--jobs N] FMU_DIR

FMU_DIR holds the FMI 2.0 FMUs (and optionally fmi3/ with the FMI 3.0 ones). Every child
process loads each FMI 2.0 FMU from two unpack folders (two library copies each, as
``fmpy.simulate_fmu`` called twice does), runs a good initialization and step, sets an
invalid parameter and expects it refused by fmi2ExitInitializationMode, frees, then does
the same with the FMI 3.0 FMUs, and leaves through a normal interpreter exit (no
``os._exit``). The parent prints ``abnormal=<n> of <processes>`` and exits 1 if n > 0.

Before the loader's exit handler (docs/fmus.md, "Exit"), about 1 in 15-30 such processes
aborted at exit with glibc's "corrupted double-linked list" (exit status 134).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

# parameter -> invalid value, per model (each is rejected at exitInitializationMode)
BAD = {"EhssPlant": ("m", -1.0), "SmcController": ("m_min", 500.0),
       "PidController": ("K_p", -1.0), "Reference": ("profile", 7),
       "EhssClosedLoop": ("m", -1.0)}

CHILD = r"""
import sys
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Model

BAD = {bad!r}

def vr(md, name):
    return next(v for v in md.modelVariables if v.name == name)

def fmi2(unzipdir):
    md = read_model_description(unzipdir)
    name, value = BAD[md.modelName]
    var = vr(md, name)
    for good in (True, False):
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        if not good:
            (fmu.setInteger if var.type == "Integer" else fmu.setReal)([var.valueReference], [value])
        try:
            fmu.exitInitializationMode()
            assert good, "invalid parameter accepted"
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
            fmu.terminate()
        except FMICallException as e:
            assert not good and e.status >= 3, (md.modelName, e.status)
        fmu.freeInstance()

def fmi3(unzipdir):
    md = read_model_description(unzipdir)
    name, value = BAD[md.modelName]
    var = vr(md, name)
    for good in (True, False):
        fmu = FMU3Model(guid=md.instantiationToken, unzipDirectory=unzipdir,
                        modelIdentifier=md.modelExchange.modelIdentifier, instanceName="x")
        fmu.instantiate()
        fmu.enterInitializationMode()
        if not good:
            fmu.setFloat64([var.valueReference], [value])
        try:
            fmu.exitInitializationMode()
            assert good, "invalid parameter accepted"
            fmu.terminate()
        except FMICallException as e:
            assert not good and e.status >= 3, (md.modelName, e.status)
        fmu.freeInstance()

for d in sys.argv[1:]:
    (fmi3 if d.endswith("#3") else fmi2)(d[:-2] if d.endswith("#3") else d)
print("ok")
"""


def unpack(fmu_dir: Path, dest: Path) -> list[str]:
    """Unpack each FMI 2.0 FMU twice and each FMI 3.0 FMU once; the child's arguments."""
    args = []
    fmi2 = sorted(fmu_dir.glob("*.fmu"))
    fmi3 = sorted((fmu_dir / "fmi3").glob("*.fmu"))
    if not fmi2:
        raise SystemExit(f"{fmu_dir}: no FMUs")
    for copy in (1, 2):
        for fmu in fmi2:
            target = dest / f"{fmu.stem}.{copy}"
            with zipfile.ZipFile(fmu) as zf:
                zf.extractall(target)
            args.append(str(target))
    for fmu in fmi3:
        target = dest / f"{fmu.stem}.fmi3"
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(target)
        args.append(str(target) + "#3")
    for so in dest.rglob("*.so"):
        so.chmod(0o755)
    return args


def run(fmu_dir: Path, processes: int, jobs: int) -> tuple[int, list[str]]:
    """(abnormal exits, their descriptions) of ``processes`` children, ``jobs`` at a time."""
    code = CHILD.replace("{bad!r}", repr(BAD))
    env = dict(os.environ)
    env.pop("EHSS_FMI_FULL_FINALIZATION", None)
    with tempfile.TemporaryDirectory(prefix="ehss_exit_check_") as tmp:
        args = unpack(Path(fmu_dir), Path(tmp))

        def child(_: int) -> str | None:
            done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True,
                                  text=True, timeout=300, env=env)
            if done.returncode == 0 and done.stdout.strip().endswith("ok"):
                return None
            return f"exit status {done.returncode}: {done.stderr.strip()[-300:]}"

        with ThreadPoolExecutor(max_workers=jobs) as pool:
            failures = [r for r in pool.map(child, range(processes)) if r is not None]
    return len(failures), failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fmu_dir", type=Path)
    parser.add_argument("--processes", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    args = parser.parse_args(argv)
    n, failures = run(args.fmu_dir, args.processes, args.jobs)
    for f in failures[:10]:
        print(f)
    print(f"abnormal={n} of {args.processes}")
    return 1 if n else 0


if __name__ == "__main__":
    sys.exit(main())
