"""Requirement 6: a long-lived host instantiates, simulates and frees every FMU 1000 times
without a crash and with bounded memory.

Measured with PythonFMU 0.7.0 (docs/fmus.md): about 1.1 kB per fmi2Instantiate stays
allocated inside PythonFMU's binary (it leaks the class-lookup strings), about 4-5 MB
over 4000 instantiations. The bound below allows 2.5 kB per instantiation after warm-up.
"""

from __future__ import annotations

import json

from ehss_fmi.fmu.build import Model
from fmu_harness import run_python

CYCLES = 1000
WARM_UP = 100
BYTES_PER_INSTANTIATION = 2500

LONG_LIVED_HOST = """
import gc, json, os, sys, time
from pathlib import Path
from fmu_harness import Extracted, Instance

exs = [Extracted.of(Path(p)) for p in sys.argv[3:]]
cycles, warm_up = int(sys.argv[1]), int(sys.argv[2])

def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

start = time.perf_counter()
marks = {}
for i in range(cycles):
    for ex in exs:
        inst = Instance(ex, f"cycle{i}")
        inst.initialize()
        inputs = ex.names("input")
        for k in range(3):
            inst.set(**{n: 1e-3 * (k + 1) for n in inputs})
            inst.step(1e-4)
            out = inst.outputs()
            assert all(v == v for v in out)
        inst.free()
    if i + 1 in (warm_up, cycles):
        gc.collect()
        marks[i + 1] = rss()
print(json.dumps({"seconds": time.perf_counter() - start, "rss": marks}))
"""


def test_thousand_cycles_of_every_fmu_in_one_process(fmus):
    paths = [str(fmus[m]) for m in Model]
    done = run_python(LONG_LIVED_HOST, str(CYCLES), str(WARM_UP), *paths, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    rss = {int(k): v for k, v in result["rss"].items()}
    growth = rss[CYCLES] - rss[WARM_UP]
    instantiations = (CYCLES - WARM_UP) * len(paths)
    print(f"{CYCLES} cycles x {len(paths)} FMUs in {result['seconds']:.1f} s; RSS "
          f"{rss[WARM_UP] / 2**20:.1f} MB after {WARM_UP} cycles, {rss[CYCLES] / 2**20:.1f} MB "
          f"after {CYCLES} ({growth / instantiations:.0f} B per instantiation)")
    assert growth < BYTES_PER_INSTANTIATION * instantiations
