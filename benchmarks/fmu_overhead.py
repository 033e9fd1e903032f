"""The FMUs' own cost: the 200 kg paper scenario through the master against an in-process
loop over the same physics core.

Two child processes, each timed as a whole process by the parent (interpreter start,
imports, loading and instantiating the FMUs, the run, exit):

- ``master``: loads ``scenarios/paper_step_200kg.toml`` with its FMUs replaced by freshly
  built ones, and runs it through :class:`ehss_fmi.master.Execution` with the scenario's
  recorder (no files, no figures);
- ``loop``: the same closed loop written out in Python over ``ehss_fmi.physics``
  (reference sample, plant outputs, ``smc.control`` with the measured acceleration,
  ``PlantIntegrator.advance``; Jacobi: the controller acts on the outputs at t_n),
  recording the same twelve signals at every step.

- ``run``: the scenario as a user runs it, ``ehss-fmi run SCENARIO --quiet --out DIR`` on a
  copy of the scenario file pointing at the same FMUs (results.csv, summary.json, the
  figures, manifest.json);
- ``run --no-figures``: the same without the figures (a scripted run).

Both print the final plant position; the parent checks that they agree to 1e-14 m (the
same floating-point operations in the same order) and that results.csv of ``run`` ends on
the same position, and prints each process's wall and CPU time (``--repeat`` rounds of the
four, each round back to back), ``run_cpu_ratio=`` and ``run_ratio=<run wall / loop wall>``
(target <= 2.5), ``nofig_cpu_ratio=`` and ``nofig_ratio=<run --no-figures wall / loop
wall>``, ``cpu_ratio=`` and, as its last line, ``ratio=<master wall / loop wall>``, medians
over the repeats. The package's modules are compiled first, as an installed copy has them
(:mod:`bytecode`). ``ehss-fmi run`` draws its figures in two processes beside its own
(ehss_fmi.figure_workers), so its wall time counts on a second free core, its CPU time
(all its processes) does not. On a loaded machine the walls stretch unevenly; the CPU
ratios are the steadier numbers.

    python benchmarks/fmu_overhead.py [--repeat 3] [--fmus DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_step_200kg.toml"
COMPONENT_FMUS = {"plant": "EhssPlant.fmu", "controller": "SmcController.fmu",
                  "reference": "Reference.fmu"}


def child_master(fmu_dir: Path) -> dict:
    """Run the scenario through the master; the final plant position."""
    from ehss_fmi.scenario import load_scenario

    scenario = load_scenario(SCENARIO)
    for name, filename in COMPONENT_FMUS.items():
        scenario = scenario.with_component(name, fmu=fmu_dir / filename)
    recorder = scenario.recorder()
    with scenario.execution([recorder]) as execution:
        outcome = execution.run()
    if not outcome.completed:
        raise SystemExit(f"run stopped: {outcome.message}")
    result = recorder.result
    return {"x_end": float(result["plant.x"][-1]), "rows": len(result)}


def child_loop() -> dict:
    """The same closed loop over the physics core, recording the scenario's signals."""
    from ehss_fmi.physics import plant, reference, smc
    from ehss_fmi.physics.parameters import PlantParameters, SmcParameters, Smoothing

    p = PlantParameters(m=200.0).validate()
    c = SmcParameters(m_n=135.0, m_min=20.0, m_max=250.0, lambda_=20.0, lambda_0=30.0,
                      mu_0=20.0, smoothing=Smoothing.PRINTED_ATAN,
                      smoothing_gain=10.0).validate()
    ref = reference.Step(1e-3, 0.0, 0.0)
    integrator = plant.PlantIntegrator(p, 1e-10)
    state = plant.PlantState()
    t0, h, steps = 0.0, 1e-4, 15000
    rows = []
    o = plant.outputs(p, state, 0.0, 0.0)
    r = ref.sample(t0)
    ctl = smc.control(c, o.x, o.v, o.P_L, r, o.a)
    for n in range(steps + 1):
        o = plant.outputs(p, state, ctl.u, 0.0)
        rows.append((t0 + n * h, o.x, o.v, o.a, o.P_L, o.F_L, o.Q_L, ctl.u, ctl.u_o, ctl.s,
                     ctl.e, ctl.e_dot, r.x))
        if n == steps:
            break
        state = integrator.advance(state, ctl.u, 0.0, h)
        t = t0 + (n + 1) * h
        r = ref.sample(t)
        o = plant.outputs(p, state, ctl.u, 0.0)
        ctl = smc.control(c, o.x, o.v, o.P_L, r, o.a)
    return {"x_end": rows[-1][1], "rows": len(rows)}


def _timed(args: list[str], env: dict, command: list[str] | None = None) -> tuple[float, float, dict]:
    """(wall, CPU = user + system, result) of one child process: this script with ``args``,
    or ``command`` (its result: ``{}``)."""
    began = time.perf_counter()
    child = subprocess.Popen(command or [sys.executable, __file__, *args], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
    out, err = child.communicate()
    wall = time.perf_counter() - began
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = usage.ru_utime + usage.ru_stime - _timed.cpu_before  # type: ignore[attr-defined]
    _timed.cpu_before += cpu  # type: ignore[attr-defined]
    if child.returncode != 0:
        raise SystemExit(f"child {(command or args)[1]} failed ({child.returncode}):\n{err[-3000:]}")
    return wall, cpu, json.loads(out.strip().splitlines()[-1]) if command is None else {}


def run_command(fmu_dir: Path, work: Path) -> list[str]:
    """``ehss-fmi run --quiet`` on a copy of the scenario whose FMUs are those of ``fmu_dir``."""
    text = SCENARIO.read_text(encoding="utf-8")
    for filename in COMPONENT_FMUS.values():
        text = text.replace(f'"../fmus/{filename}"', json.dumps(str(fmu_dir / filename)))
    scenario = work / SCENARIO.name
    scenario.write_text(text, encoding="utf-8")
    script = Path(sys.executable).with_name("ehss-fmi")
    head = [str(script)] if script.exists() else [sys.executable, "-m", "ehss_fmi.cli"]
    return [*head, "run", str(scenario), "--quiet", "--out", str(work / "out")]


def _last_position(results: Path) -> float:
    with results.open(encoding="utf-8") as handle:
        names = next(handle).strip().replace('"', "").split(",")
        *_, last = handle
    return float(last.split(",")[names.index("plant.x")])


_timed.cpu_before = 0.0  # type: ignore[attr-defined]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])  # the first paragraph, whole
    parser.add_argument("--child", choices=("master", "loop"), help=argparse.SUPPRESS)
    parser.add_argument("--fmus", type=Path, help="use the plant, SMC and reference FMUs of "
                        "this directory (default: build them from the sources)")
    parser.add_argument("--repeat", type=int, default=3, help="N processes each (medians)")
    args = parser.parse_args(argv)
    if args.child == "master":
        print(json.dumps(child_master(args.fmus)))
        return
    if args.child == "loop":
        print(json.dumps(child_loop()))
        return

    from bytecode import compile_package
    from ehss_fmi.fmu.build import Model, build_all

    print(compile_package(ROOT / "src" / "ehss_fmi"))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"), env.get("PYTHONPATH")]))
    with tempfile.TemporaryDirectory(prefix="ehss_fmu_overhead_") as tmp:
        if args.fmus is None:
            build_all(tmp, models=(Model.PLANT, Model.SMC, Model.REFERENCE), check=False)
        fmus = str(args.fmus.resolve()) if args.fmus is not None else tmp
        # children's CPU so far (the builder's compiler runs) is not the first child's
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        _timed.cpu_before = usage.ru_utime + usage.ru_stime  # type: ignore[attr-defined]
        work = Path(tmp) / "run"
        work.mkdir()
        command = run_command(Path(fmus), work)
        no_figures = [*command[:-1], str(work / "nofig"), "--no-figures"]
        walls, cpus = [], []
        for _ in range(args.repeat):  # each round back to back, under the same load
            shutil.rmtree(work / "out", ignore_errors=True)
            shutil.rmtree(work / "nofig", ignore_errors=True)
            master_wall, master_cpu, master = _timed(["--child", "master", "--fmus", fmus], env)
            loop_wall, loop_cpu, loop = _timed(["--child", "loop"], env)
            run_wall, run_cpu, _ = _timed([], env, command)
            nofig_wall, nofig_cpu, _ = _timed([], env, no_figures)
            walls.append((master_wall, loop_wall, run_wall, nofig_wall))
            cpus.append((master_cpu, loop_cpu, run_cpu, nofig_cpu))
        run_x = _last_position(work / "out" / "results.csv")
        if (work / "out" / "results.csv").read_bytes() != (work / "nofig" / "results.csv").read_bytes():
            raise SystemExit("results.csv of run and run --no-figures differ")
        if len(list((work / "out" / "figures").glob("*.png"))) != 9 or (work / "nofig" / "figures").exists():
            raise SystemExit("run did not draw the nine figures, or run --no-figures drew some")
    if master["rows"] != loop["rows"] or abs(master["x_end"] - loop["x_end"]) > 1e-14 or run_x != master["x_end"]:
        raise SystemExit(f"the runs disagree: master {master}, loop {loop}, ehss-fmi run x_end {run_x!r}")
    print(f"x(1.5 s): master {master['x_end']!r} m, loop {loop['x_end']!r} m "
          f"({master['rows']} rows each), ehss-fmi run {run_x!r} m")
    print("master process walls:        " + ", ".join(f"{w[0]:.3f}" for w in walls) + " s")
    print("loop process walls:          " + ", ".join(f"{w[1]:.3f}" for w in walls) + " s")
    print("ehss-fmi run --quiet walls:  " + ", ".join(f"{w[2]:.3f}" for w in walls) + " s")
    print("  ... --no-figures walls:    " + ", ".join(f"{w[3]:.3f}" for w in walls) + " s")
    print("CPU (user + system) master / loop / run / run --no-figures: "
          + ", ".join(f"{c[0]:.2f}/{c[1]:.2f}/{c[2]:.2f}/{c[3]:.2f}" for c in cpus) + " s")
    print(f"run_cpu_ratio={statistics.median(c[2] / c[1] for c in cpus):.2f}")
    print(f"run_ratio={statistics.median(w[2] / w[1] for w in walls):.2f}")
    print(f"nofig_cpu_ratio={statistics.median(c[3] / c[1] for c in cpus):.2f}")
    print(f"nofig_ratio={statistics.median(w[3] / w[1] for w in walls):.2f}")
    print(f"cpu_ratio={statistics.median(c[0] / c[1] for c in cpus):.2f}")
    print(f"ratio={statistics.median(w[0] / w[1] for w in walls):.2f}")


if __name__ == "__main__":
    main()
