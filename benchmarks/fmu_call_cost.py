"""The simulation alone: ``Execution.run`` of the 200 kg paper scenario (15000 steps,
three Python FMUs) against the in-process loop over the same physics core, both in this
process, so that imports, FMU extraction and instantiation are left out and what remains
is the per-step cost of going through the FMUs (fmu/runtime.py, fmu/facades.py, the
loader's fast path, the master's kernel).

Each of ``--repeat`` rounds runs the scenario once (fresh instances of the same FMUs) and
the loop once; it prints the medians of the CPU times (``time.process_time``: this
process, all threads) and of the walls, and ``sim_cpu_ratio=<run CPU / loop CPU>``. The
FMUs are built from the sources into a temporary folder unless ``--fmus DIR`` names
freshly built ones (``ehss-fmi build --out DIR --model plant``, ``smc``, ``reference``),
for example FMUs built from an older commit, to compare their cost on the same master.

    python benchmarks/fmu_call_cost.py [--repeat 5] [--fmus DIR]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fmu_overhead import COMPONENT_FMUS, SCENARIO, child_loop  # noqa: E402


def run_once(scenario) -> tuple[float, float, float]:
    """(CPU, wall, final plant position) of one ``Execution.run``."""
    recorder = scenario.recorder()
    with scenario.execution([recorder]) as execution:
        wall, cpu = time.perf_counter(), time.process_time()
        outcome = execution.run()
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    if not outcome.completed:
        raise SystemExit(f"run stopped: {outcome.message}")
    return cpu, wall, float(recorder.result["plant.x"][-1])


def loop_once() -> tuple[float, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    x_end = child_loop()["x_end"]
    return time.process_time() - cpu, time.perf_counter() - wall, x_end


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, help="the plant, SMC and reference FMUs of this "
                        "directory (default: build them from the sources)")
    parser.add_argument("--repeat", type=int, default=5, help="rounds (medians)")
    args = parser.parse_args(argv)

    from ehss_fmi.scenario import load_scenario

    with tempfile.TemporaryDirectory(prefix="ehss_fmu_call_cost_") as tmp:
        fmus = args.fmus
        if fmus is None:
            from ehss_fmi.fmu.build import Model, build_all

            build_all(tmp, models=(Model.PLANT, Model.SMC, Model.REFERENCE), check=False)
            fmus = Path(tmp)
        scenario = load_scenario(SCENARIO)
        for name, filename in COMPONENT_FMUS.items():
            scenario = scenario.with_component(name, fmu=fmus / filename)
        runs, loops = [], []
        for _ in range(args.repeat):  # alternately, under the same load
            runs.append(run_once(scenario))
            loops.append(loop_once())
    if any(abs(r[2] - l[2]) > 1e-14 for r, l in zip(runs, loops)):
        raise SystemExit(f"the runs disagree: x(1.5 s) {runs[0][2]!r} and {loops[0][2]!r}")
    print(f"x(1.5 s): run {runs[0][2]!r} m, loop {loops[0][2]!r} m")
    print("Execution.run CPU: " + ", ".join(f"{r[0]:.3f}" for r in runs) + " s")
    print("loop CPU:          " + ", ".join(f"{l[0]:.3f}" for l in loops) + " s")
    print(f"run_cpu={statistics.median(r[0] for r in runs):.3f} s "
          f"run_wall={statistics.median(r[1] for r in runs):.3f} s "
          f"loop_cpu={statistics.median(l[0] for l in loops):.3f} s "
          f"loop_wall={statistics.median(l[1] for l in loops):.3f} s")
    print(f"sim_cpu_ratio={statistics.median(r[0] / l[0] for r, l in zip(runs, loops)):.2f}")


if __name__ == "__main__":
    main()
