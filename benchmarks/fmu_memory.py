"""Memory per instantiate/free cycle of each FMI 2.0 and FMI 3.0 FMU, in FMPy.

    python benchmarks/fmu_memory.py [FMU_DIR] [--cycles 2000] [--warmup 200]

Per FMU (``FMU_DIR/*.fmu`` and ``FMU_DIR/fmi3/*.fmu``), in a process of its own: warm-up
cycles, then ``--cycles`` cycles of instantiate, (FMI 2.0: setupExperiment,) initialization,
one step (co-simulation; model exchange: none), terminate and free instance (the library
stays loaded, as in a long-lived host), and the growth per cycle of the RSS (/proc/self/statm), of the C heap
(glibc ``mallinfo2().uordblks``) and, in a second pass, of the Python heap (tracemalloc),
with the Python heap's growth split into what was allocated under a frame of the FMU's
bundled code (ours) and the rest (PythonFMU's binary; docs/fmus.md, "Long-lived hosts").
"""
from __future__ import annotations

import argparse
import ctypes
import gc
import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Model, FMU3Slave


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


_libc = ctypes.CDLL(None)
_libc.mallinfo2.restype = _MallInfo2


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def c_heap_bytes() -> int:
    return _libc.mallinfo2().uordblks


class Cycler:
    """Instantiate/free cycles of one FMU whose library stays loaded."""

    def __init__(self, fmu: Path) -> None:
        self.md = read_model_description(str(fmu))
        self.unzipdir = extract(str(fmu))
        self.fmi3 = self.md.fmiVersion.startswith("3")
        if not self.fmi3:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName="memory")
        else:
            interface = self.md.coSimulation or self.md.modelExchange
            kind = FMU3Slave if self.md.coSimulation is not None else FMU3Model
            self.fmu = kind(guid=self.md.instantiationToken, unzipDirectory=self.unzipdir,
                            modelIdentifier=interface.modelIdentifier, instanceName="memory")

    def run(self, n: int) -> None:
        fmu = self.fmu
        if self.fmi3:
            step = isinstance(fmu, FMU3Slave)
            for _ in range(n):
                fmu.instantiate()
                fmu.enterInitializationMode(startTime=0.0)
                fmu.exitInitializationMode()
                if step:
                    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
                fmu.terminate()
                fmu.fmi3FreeInstance(fmu.component)  # not freeInstance(): that unloads
            return
        for _ in range(n):
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
            fmu.terminate()
            fmu.fmi2FreeInstance(fmu.component)  # not freeInstance(): that unloads

    def close(self) -> None:
        self.fmu.freeLibrary()


def measure(fmu: Path, cycles: int, warmup: int) -> dict[str, float]:
    """Growth in bytes per cycle: rss, c_heap, python_heap, python_heap_ours."""
    c = Cycler(fmu)
    c.run(warmup)
    gc.collect()
    r0, h0 = rss_bytes(), c_heap_bytes()
    c.run(cycles)
    gc.collect()
    r1, h1 = rss_bytes(), c_heap_bytes()
    tracemalloc.start(10)
    s0 = tracemalloc.take_snapshot()
    c.run(cycles)
    gc.collect()
    s1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    bundle = os.path.join(c.unzipdir, "resources")
    ours = theirs = 0
    for stat in s1.compare_to(s0, "traceback"):
        if any(frame.filename.startswith(bundle) for frame in stat.traceback):
            ours += stat.size_diff
        else:
            theirs += stat.size_diff
    c.close()
    return {"rss": (r1 - r0) / cycles, "c_heap": (h1 - h0) / cycles,
            "python_heap": (ours + theirs) / cycles, "python_heap_ours": ours / cycles}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])  # the first paragraph, whole
    parser.add_argument("fmu_dir", nargs="?", default="fmus", type=Path)
    parser.add_argument("--cycles", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:  # one FMU, in a process of its own
        m = measure(args.fmu_dir, args.cycles, args.warmup)
        label = f"{args.fmu_dir.stem}{' (3.0)' if args.fmu_dir.parent.name == 'fmi3' else ''}"
        print(f"{label:<22} {m['rss']:>10.0f} {m['c_heap']:>10.0f} "
              f"{m['python_heap']:>10.0f} {m['python_heap_ours']:>10.0f}", flush=True)
        return
    print(f"{'FMU':<22} {'RSS':>10} {'C heap':>10} {'Py heap':>10} {'Py ours':>10}  (B/cycle, "
          f"{args.cycles} cycles)", flush=True)
    for fmu in sorted(args.fmu_dir.glob("*.fmu")) + sorted(args.fmu_dir.glob("fmi3/*.fmu")):
        subprocess.run([sys.executable, __file__, str(fmu), "--one", "--cycles",
                        str(args.cycles), "--warmup", str(args.warmup)], check=True)


if __name__ == "__main__":
    main()
