"""Overhead of the co-simulation master against a bare hand-written FMPy loop.

Both runs use the same FMUs in the same process and make the same FMPy calls
per communication step (one fmi2SetReal/fmi2GetReal per FMU with inputs/outputs
and one fmi2DoStep per FMU), recording the same variables at every step.
It prints ``ratio=<master wall time / bare wall time>`` (target <= 1.15) for the
project FMUs, then the same comparison for a fast native FMU of our own (the C test
kit's ``KitFast2``, tests/cfmus: two instances in a feedback loop, four lags and four
direct-feedthrough gains each) as ``ratio_native=<x>`` (target <= 1.5; ``--no-native``
skips it; it needs gcc).

FMUs: ``--plant``, ``--controller``, ``--reference`` (the project FMUs, wired
as in docs/architecture.md); without them the project FMUs are built with
``ehss_fmi.fmu.build`` when that module exists, otherwise small PythonFMU mock
slaves from ``tests/master/mockbuild.py`` are used (reference: ramp source,
controller: gain with direct feedthrough, plant: integrator).

    PYTHONPATH=src python benchmarks/master_overhead.py --steps 20000
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from ctypes import c_double, c_uint
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ehss_fmi.master import Algorithm, Component, Connection, Execution, Experiment, Recorder, System, VariableRef, describe_fmu
from ehss_fmi.master.fmi import open_fmu

ROOT = Path(__file__).resolve().parents[1]

PROJECT_WIRING = (
    ("reference.x_ref", "controller.x_ref"),
    ("reference.v_ref", "controller.v_ref"),
    ("reference.a_ref", "controller.a_ref"),
    ("reference.j_ref", "controller.j_ref"),
    ("plant.x", "controller.x"),
    ("plant.v", "controller.v"),
    ("plant.P_L", "controller.P_L"),
    ("controller.u", "plant.u"),
)
MOCK_WIRING = (("reference.y", "controller.u", 1e-3), ("controller.y", "plant.u"))  # mm -> m


@dataclass(frozen=True)
class Setup:
    """FMU paths and their wiring."""

    fmus: dict[str, Path]
    wiring: tuple[tuple, ...]  # (source, target[, scale])
    parameters: dict[str, dict[str, float]]
    record: tuple[str, ...] = ("plant.x", "controller.u")
    order: tuple[str, ...] = ("reference", "controller", "plant")
    # the exchange of the bare loop at each communication point: ("read"|"write", component)
    exchange: tuple[tuple[str, str], ...] = (("read", "reference"), ("read", "plant"), ("write", "controller"),
                                             ("read", "controller"), ("write", "plant"))


def mock_setup(dest: Path) -> Setup:
    """Build the PythonFMU mock slaves."""
    spec = importlib.util.spec_from_file_location("ehss_master_mockbuild", ROOT / "tests" / "master" / "mockbuild.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    built = module.build_all(dest)
    fmus = {"reference": built["MockSource"], "controller": built["MockGain"], "plant": built["MockIntegrator"]}
    return Setup(fmus, MOCK_WIRING, {"controller": {"k": 2.0}}, ("plant.x", "controller.y"))


def default_setup(dest: Path) -> Setup:
    """Project FMUs via ehss_fmi.fmu.build if available, else mock slaves."""
    if importlib.util.find_spec("ehss_fmi.fmu") and importlib.util.find_spec("ehss_fmi.fmu.build"):
        build = importlib.import_module("ehss_fmi.fmu.build")
        builder = getattr(build, "build_all", None)
        if builder is not None:
            built = {Path(p).stem: Path(p) for p in _paths(builder(dest))}
            names = {"plant": "EhssPlant", "controller": "SmcController", "reference": "Reference"}
            if all(v in built for v in names.values()):
                return Setup({k: built[v] for k, v in names.items()}, PROJECT_WIRING, {})
    return mock_setup(dest)


def _paths(result: object) -> list[Path]:
    if isinstance(result, dict):
        return [Path(p) for p in result.values()]
    return [Path(p) for p in result]  # type: ignore[union-attr]


def build_system(setup: Setup) -> System:
    """The benchmark system (components in the order reference, controller, plant)."""
    comps = [Component(name, setup.fmus[name], setup.parameters.get(name)) for name in setup.order]
    return System(comps, [Connection(w[0], w[1], *w[2:]) for w in setup.wiring])


def run_master(setup: Setup, steps: int, h: float, record: list[str]) -> tuple[float, np.ndarray]:
    """Wall time of Execution.run() (initialization excluded) and the recorded data."""
    recorder = Recorder(record)
    exp = Experiment(stop=steps * h, step=h, algorithm=Algorithm.JACOBI)
    with Execution(build_system(setup), exp, [recorder]) as execution:
        began = time.perf_counter()
        execution.run()
        elapsed = time.perf_counter() - began
    return elapsed, recorder.result


def run_bare(setup: Setup, steps: int, h: float, record: list[str]) -> tuple[float, np.ndarray]:
    """The same FMPy calls written out by hand (Jacobi, feedthrough order)."""
    order = setup.order
    descs = {n: describe_fmu(setup.fmus[n]) for n in order}
    instances = {n: open_fmu(descs[n], n) for n in order}
    try:
        for n in order:
            for p, v in setup.parameters.get(n, {}).items():
                instances[n].set_value(p, v)
            instances[n].enter_initialization(0.0, steps * h, None)
        io = _bare_io(setup, descs, record)
        for n in order:
            instances[n].exit_initialization()
        fmus = {n: instances[n]._fmu for n in order}
        comps = {n: fmus[n].component for n in order}
        out = np.zeros((steps + 1, 1 + len(record)))
        elapsed = _bare_loop(order, fmus, comps, io, out, steps, h, record, setup.exchange)
        for n in order:
            instances[n].terminate()
    finally:
        for inst in instances.values():
            inst.close()
    return elapsed, out


def _bare_io(setup: Setup, descs: dict, record: list[str]) -> dict:
    io = {}
    for name, desc in descs.items():
        outs = [v for v in dict.fromkeys(
            [w[0].split(".", 1)[1] for w in setup.wiring if w[0].startswith(name + ".")]
            + [r.split(".", 1)[1] for r in record if r.startswith(name + ".")])]
        ins = [(w[1].split(".", 1)[1], w[0], w[2] if len(w) > 2 else 1.0) for w in setup.wiring if w[1].startswith(name + ".")]
        io[name] = {
            "out_names": outs,
            "out_vr": (c_uint * len(outs))(*[desc.variables[v].value_reference for v in outs]),
            "out": (c_double * len(outs))(),
            "in_src": [s for _, s, _ in ins],
            "in_scale": [k for _, _, k in ins],
            "in_vr": (c_uint * len(ins))(*[desc.variables[v].value_reference for v, _, _ in ins]),
            "in": (c_double * len(ins))(),
        }
    return io


def _bare_loop(order, fmus, comps, io, out, steps, h, record, exchange) -> float:
    where = {f"{n}.{v}": (n, i) for n in order for i, v in enumerate(io[n]["out_names"])}
    sources = {n: [(*where[s], k) for s, k in zip(io[n]["in_src"], io[n]["in_scale"])] for n in order}
    rec = [where[r] for r in record]
    bufs = {n: io[n]["out"] for n in order}
    began = time.perf_counter()

    def write(n: str) -> None:
        d = io[n]
        inp = d["in"]
        for j, (src, i, scale) in enumerate(sources[n]):
            inp[j] = scale * bufs[src][i]
        fmus[n].fmi2SetReal(comps[n], d["in_vr"], len(inp), inp)

    def read(n: str) -> None:
        d = io[n]
        fmus[n].fmi2GetReal(comps[n], d["out_vr"], len(d["out"]), d["out"])

    # Exchange at t_k (setup.exchange): read the components without direct feedthrough,
    # then write and read the ones with it, then write the rest: e.g. the controller acts
    # on the plant outputs at t_k.
    ops = [(read if kind == "read" else write, n) for kind, n in exchange if kind == "read" or io[n]["in_src"]]
    for k in range(steps + 1):
        t = k * h
        for op, n in ops:
            op(n)
        row = out[k]
        row[0] = t
        for j, (src, i) in enumerate(rec):
            row[j + 1] = bufs[src][i]
        if k < steps:
            for n in order:
                fmus[n].fmi2DoStep(comps[n], t, h, 1)
    return time.perf_counter() - began


NATIVE_WIRING = tuple((f"plant.y{i}", f"controller.u{i}") for i in range(1, 5)) + (
    ("controller.g4", "plant.u1"), ("controller.g1", "plant.u2"), ("controller.g2", "plant.u3"))


def native_setup(dest: Path) -> Setup:
    """Two instances of the C kit's KitFast2 (tests/cfmus): 'plant' (lags y_i, tau = 10 ms;
    u4 = 1 held) feeds 'controller' (gains g_i = k u_i, direct feedthrough, k = 0.5),
    whose gains feed the plant back."""
    spec = importlib.util.spec_from_file_location("ehss_cfmus_kit", ROOT / "tests" / "cfmus" / "kit.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    fmu = module.build_fmu(module.fast(2), dest)
    return Setup({"plant": fmu, "controller": fmu}, NATIVE_WIRING, {"plant": {"u4": 1.0}, "controller": {"k": 0.5}},
                 record=("plant.y1", "controller.g1"), order=("plant", "controller"),
                 exchange=(("read", "plant"), ("write", "controller"), ("read", "controller"), ("write", "plant")))


def compare(setup: Setup, steps: int, h: float, repeat: int) -> tuple[float, float, bool, list[str]]:
    """Best-of-``repeat`` wall times (bare, master), whether the records are identical."""
    record = [str(VariableRef.parse(r)) for r in setup.record]
    master, bare = [], []
    for _ in range(repeat):
        bare_time, bare_data = run_bare(setup, steps, h, record)
        master_time, master_data = run_master(setup, steps, h, record)
        bare.append(bare_time)
        master.append(master_time)
    same = np.array_equal(bare_data, master_data.view(np.float64).reshape(bare_data.shape))
    return min(bare), min(master), bool(same), record


def report(label: str, setup: Setup, steps: int, h: float, repeat: int) -> float:
    bare, master, same, record = compare(setup, steps, h, repeat)
    print(f"{label}: {', '.join(f'{k}={v.name}' for k, v in setup.fmus.items())}")
    print(f"steps={steps} h={h:g} s, recorded {record}, identical results: {same}")
    print(f"bare FMPy loop: {bare:.3f} s ({1e6 * bare / steps:.1f} us/step)")
    print(f"master:         {master:.3f} s ({1e6 * master / steps:.1f} us/step)")
    return master / bare


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])  # the first paragraph, whole
    parser.add_argument("--plant", type=Path)
    parser.add_argument("--controller", type=Path)
    parser.add_argument("--reference", type=Path)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--step", type=float, default=1e-4, help="communication step in s")
    parser.add_argument("--repeat", type=int, default=5, help="best of N runs each")
    parser.add_argument("--no-native", action="store_true", help="skip the native C FMU comparison")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ehss_bench_") as tmp:
        if args.plant and args.controller and args.reference:
            setup = Setup({"plant": args.plant, "controller": args.controller, "reference": args.reference}, PROJECT_WIRING, {})
        else:
            setup = default_setup(Path(tmp))
        print(f"ratio={report('FMUs', setup, args.steps, args.step, args.repeat):.3f}")
        if not args.no_native:
            native = native_setup(Path(tmp) / "native")
            print(f"ratio_native={report('native FMUs', native, args.steps, args.step, args.repeat):.3f}")


if __name__ == "__main__":
    main()
