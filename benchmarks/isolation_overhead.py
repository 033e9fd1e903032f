"""Cost of isolation (an FMU in a process of its own) against the same FMU in process.

Measured in one run, best of ``--repeat``, on the same FMUs:

* per FMI call: ``write_inputs`` (one fmi2SetReal of 4 values), ``read_outputs`` (one
  fmi2GetReal of 8 values) and ``doStep`` of the C kit's ``KitFast2`` (tests/cfmus), each
  ``--calls`` times, through ``FmuInstance`` and through ``IsolatedFmu``:
  ``ratio_set=``, ``ratio_get=``, ``ratio_step=`` (isolated / in process) and the
  microseconds per call of both;
* per communication step, through the master: two ``KitFast2`` in a feedback loop
  (``ratio_native=``) and the paper scenario with the project FMUs (PythonFMU; plant,
  controller, reference; ``ratio_project=``, ``--no-project`` skips it), in process and
  with every component isolated (``run --isolate``).

The start of a child (a Python process importing FMPy) is reported apart
(``start_s=``) and not counted in the per-step times.

    PYTHONPATH=src python benchmarks/isolation_overhead.py --calls 20000 --steps 5000
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ehss_fmi.master import Component, Connection, Execution, Experiment, System, describe_fmu
from ehss_fmi.master.fmi import Channel, open_fmu
from ehss_fmi.master.isolation import open_isolated_fmu

ROOT = Path(__file__).resolve().parents[1]
H = 1e-4


def _kit() -> object:
    spec = importlib.util.spec_from_file_location("ehss_cfmus_kit", ROOT / "tests" / "cfmus" / "kit.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def per_call(fmu_path: Path, calls: int, repeat: int) -> dict[str, tuple[float, float]]:
    """Microseconds per call ``{operation: (in process, isolated)}`` and the child's start (s)."""
    desc = describe_fmu(fmu_path)
    types = {v.name: v for v in desc.variables.values()}
    real = types["u1"].fmi_type
    inputs = np.zeros(4)
    outputs = np.zeros(8)
    in_refs = [types[f"u{i}"].value_reference for i in range(1, 5)]
    out_refs = [types[f"y{i}"].value_reference for i in range(1, 5)] + [types[f"g{i}"].value_reference for i in range(1, 5)]
    result: dict[str, list[float]] = {"set": [], "get": [], "step": []}
    starts = []
    for opener in (open_fmu, open_isolated_fmu):
        began = time.perf_counter()
        fmu = opener(desc, "kit")
        starts.append(time.perf_counter() - began)
        try:
            fmu.enter_initialization(0.0, 1e9, None)
            fmu.exit_initialization()
            fmu.configure_io([Channel(real, in_refs, inputs)], [Channel(real, out_refs, outputs)])
            step = fmu.stepper(H)
            best = {"set": np.inf, "get": np.inf, "step": np.inf}
            n = 0
            for _ in range(repeat):
                for key, call in (("set", fmu.write_inputs), ("get", fmu.read_outputs)):
                    began = time.perf_counter()
                    for _ in range(calls):
                        call(0.0)
                    best[key] = min(best[key], (time.perf_counter() - began) / calls * 1e6)
                began = time.perf_counter()
                for _ in range(calls):
                    step(n * H)
                    n += 1
                best["step"] = min(best["step"], (time.perf_counter() - began) / calls * 1e6)
            for key in result:
                result[key].append(best[key])
        finally:
            fmu.close()
    out = {key: (a, b) for key, (a, b) in result.items()}
    out["start"] = (starts[0], starts[1])
    return out


def per_step(system_of, steps: int, repeat: int) -> tuple[float, float]:
    """Microseconds per communication step ``(in process, every component isolated)``."""
    times = []
    for isolate in (False, True):
        best = np.inf
        for _ in range(repeat):
            experiment = Experiment(stop=steps * H, step=H)
            with Execution(system_of(isolate), experiment) as run:
                began = time.perf_counter()
                assert run.run().completed
                best = min(best, (time.perf_counter() - began) / steps * 1e6)
        times.append(best)
    return times[0], times[1]


def native_system(fmu: Path):
    wiring = [(f"plant.y{i}", f"controller.u{i}") for i in range(1, 5)]
    wiring += [("controller.g4", "plant.u1"), ("controller.g1", "plant.u2"), ("controller.g2", "plant.u3")]

    def build(isolate: bool) -> System:
        return System([Component("plant", fmu, {"u4": 1.0}, isolate=isolate),
                       Component("controller", fmu, {"k": 0.5}, isolate=isolate)],
                      [Connection(s, t) for s, t in wiring])

    return build


def project_system(folder: Path):
    from ehss_fmi.fmu.build import build_all
    from ehss_fmi.scenario import load_scenario

    build_all(folder)
    text = (ROOT / "scenarios" / "paper_step_200kg.toml").read_text().replace('"../fmus/', f'"{folder}/')
    path = folder / "paper.toml"
    path.write_text(text)
    scenario = load_scenario(path)

    def build(isolate: bool) -> System:
        return (scenario.isolated() if isolate else scenario).system()

    return build


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=20000, help="calls per operation (default 20000)")
    parser.add_argument("--steps", type=int, default=5000, help="communication steps per run (default 5000)")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many (default 3)")
    parser.add_argument("--no-project", action="store_true", help="skip the project FMUs (PythonFMU)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        kit = _kit()
        fast = kit.build_fmu(kit.fast(2), Path(tmp) / "kit")
        calls = per_call(fast, args.calls, args.repeat)
        print(f"per FMI call, KitFast2 (C), best of {args.repeat} x {args.calls} calls:")
        for key, label in (("set", "write_inputs (fmi2SetReal, 4 values)"), ("get", "read_outputs (fmi2GetReal, 8 values)"),
                           ("step", "fmi2DoStep")):
            a, b = calls[key]
            print(f"  {label:<38} in process {a:7.2f} us  isolated {b:7.2f} us  ratio_{key}={b / a:.1f}")
        print(f"start of an isolated FMU (child process, FMPy import, instantiate): start_s={calls['start'][1]:.2f}"
              f" (in process {calls['start'][0]:.3f} s)")
        a, b = per_step(native_system(fast), args.steps, args.repeat)
        print(f"per step, 2 x KitFast2 in a loop: in process {a:.1f} us, isolated {b:.1f} us, ratio_native={b / a:.2f}")
        if not args.no_project:
            a, b = per_step(project_system(Path(tmp) / "fmus"), args.steps, args.repeat)
            print(f"per step, paper scenario (3 PythonFMU FMUs): in process {a:.1f} us, isolated {b:.1f} us, "
                  f"ratio_project={b / a:.2f}")


if __name__ == "__main__":
    main()
