"""Throughput of the sweep machinery (runs/s) with 1 and 2 local worker processes.

Usage::

    PYTHONPATH=src python benchmarks/sweep_throughput.py [--runs 24] [--stop 0.2]
        [--runner fmu|physics] [--fmu-dir DIR]

Each run is a closed loop of the real FMUs (EhssPlant, SmcController or
PidController, Reference) driven by the master for ``--stop`` seconds of simulated
time at the FMUs' default step of 1e-4 s, over a mass grid 20-250 kg, SMC and PID
alternating; its metrics are computed as in a real sweep and stored in a CSV. With
``--runner physics`` the run is the plant and PID integrated in-process (no FMUs).

The cluster is started and warmed up (every worker imports the modules and loads the
FMUs once) before the clock starts; the time is that of ``run_sweep``: submission,
execution, result transfer and the flushed CSV appends. Measurements are repeated,
interleaved, and the best of each is kept. Prints ``runs_per_s_1=...``,
``runs_per_s_2=...`` and, last, ``ratio=...`` (2 workers over 1).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
FMU_DIR = Path(tempfile.gettempdir()) / "ehss-sweep-benchmark-fmus"

STOP_TIME = 0.2
"""Simulated time of one run, s (the default; ``--stop``)."""


def _system(case):
    """The closed loop of the case's controller with its overrides (master API)."""
    from ehss_fmi.fmu.build import Model, fmu_path
    from ehss_fmi.master import Component, Connection, System

    params = case.overrides()
    directory = Path(case.base_dir)
    controller = Model.SMC if case.variant == "smc" else Model.PID
    measured = ("x", "v", "P_L") if controller is Model.SMC else ("x", "v")
    wanted = ("x_ref", "v_ref", "a_ref", "j_ref") if controller is Model.SMC else ("x_ref", "v_ref")
    components = [
        Component("plant", fmu_path(directory, Model.PLANT),
                  {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith("plant.")}),
        Component("controller", fmu_path(directory, controller)),
        Component("reference", fmu_path(directory, Model.REFERENCE)),
    ]
    connections = ([Connection(f"plant.{v}", f"controller.{v}") for v in measured]
                   + [Connection(f"reference.{v}", f"controller.{v}") for v in wanted]
                   + [Connection("controller.u", "plant.u")])
    return System(components, connections)


def fmu_runner(case):
    """One closed-loop FMU run; ``case.scenario`` carries the stop time (s) as text."""
    import logging

    import numpy as np

    from ehss_fmi.master import Experiment, Recorder, simulate
    from ehss_fmi.metrics import response_metrics

    logging.getLogger("ehss_fmi.master").setLevel(logging.ERROR)
    smc = case.variant == "smc"
    names = ["plant.x", "reference.x_ref", "controller.u", "plant.P_L", "plant.F_L"]
    names += ["controller.s"] if smc else []
    recorder = Recorder(names)
    outcome = simulate(_system(case), Experiment(stop=float(case.scenario), step=1e-4),
                       [recorder])
    if not outcome.completed:
        raise RuntimeError(outcome.message)
    r = recorder.result
    return response_metrics(np.asarray(r["time"]), r["plant.x"], r["reference.x_ref"],
                            r["controller.u"], r["plant.P_L"], r["plant.F_L"],
                            r["controller.s"] if smc else None).to_dict()


def _cases(runs: int, stop: float, fmu_dir: Path, offset: int = 0):
    import numpy as np

    from ehss_fmi.sweep.cases import Case, run_id
    from ehss_fmi.sweep.spec import METRIC_NAMES

    masses = np.linspace(20.0, 250.0, runs)
    out = []
    for i, m in enumerate(masses):
        variant = "smc" if i % 2 == 0 else "pid"
        params = (("plant.m", float(m) + offset * 1e-9),)
        out.append(Case(index=i, run_id=run_id(variant, params), variant=variant,
                        scenario=repr(stop), parameters=params, fixed=(), fmus=(), seed=i,
                        draw=None, metrics=METRIC_NAMES, base_dir=str(fmu_dir)))
    return out


def measure(workers: int, runs: int, stop: float, runner, fmu_dir: Path) -> float:
    """Runs per second of ``run_sweep`` on a warmed-up LocalCluster of ``workers``."""
    from ehss_fmi.sweep.execute import open_client, run_sweep
    from ehss_fmi.sweep.spec import METRIC_NAMES
    from ehss_fmi.sweep.store import ResultStore

    with tempfile.TemporaryDirectory() as tmp, \
            open_client(workers=workers, worker_paths=[str(HERE), str(ROOT / "src")],
                        quiet=True) as client:
        warm = ResultStore(Path(tmp) / "warm.csv", ("plant.m",), METRIC_NAMES)
        run_sweep(_cases(2 * workers, 0.01, fmu_dir, offset=1), warm, runner,
                  client=client, progress=False)
        store = ResultStore(Path(tmp) / "results.csv", ("plant.m",), METRIC_NAMES)
        start = time.perf_counter()
        outcome = run_sweep(_cases(runs, stop, fmu_dir), store, runner, client=client,
                            progress=False)
        elapsed = time.perf_counter() - start
        if outcome.failed:
            failed = [r["error"] for r in store.rows() if r["status"] == "failed"]
            raise SystemExit(f"{outcome.failed} runs failed: {failed[:3]}")
    return outcome.runs / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=24, help="runs per measurement")
    parser.add_argument("--stop", type=float, default=STOP_TIME,
                        help="simulated time of one run, s")
    parser.add_argument("--runner", choices=("fmu", "physics"), default="fmu")
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR)
    parser.add_argument("--repeat", type=int, default=2,
                        help="measurements per worker count, interleaved; the best is kept "
                             "(the machine may be shared: the best is the least disturbed)")
    args = parser.parse_args(argv)
    sys.path[:0] = [str(ROOT / "src"), str(HERE)]
    import sweep_throughput as me  # by module name, so workers import it (not __main__)

    if args.runner == "fmu":
        from ehss_fmi.fmu.build import ensure_built

        ensure_built(args.fmu_dir)
        runner = me.fmu_runner
    else:
        sys.path.insert(0, str(ROOT / "tests" / "sweep"))
        import runners

        runner = runners.physics
    import os

    print(f"# {args.runs} runs of {args.stop} s simulated, runner {args.runner}, "
          f"load average before {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs", flush=True)
    rates: dict[int, float] = {1: 0.0, 2: 0.0}
    for rep in range(args.repeat):
        for workers in (1, 2):
            rate = measure(workers, args.runs, args.stop, runner, args.fmu_dir)
            print(f"# repeat {rep + 1}: {workers} worker(s): {rate:.3f} runs/s", flush=True)
            rates[workers] = max(rates[workers], rate)
    for workers in (1, 2):
        print(f"runs_per_s_{workers}={rates[workers]:.3f}")
    print(f"ratio={rates[2] / rates[1]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
