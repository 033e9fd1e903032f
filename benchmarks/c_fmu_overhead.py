"""The master's own cost where the FMU is cheap: ``ehss-fmi run`` against a minimal C master.

Both sides run the C test kit's Van der Pol FMU (``tests/cfmus``, ``KitVanDerPol2``: one
explicit Euler step per doStep) for ``--steps`` steps of 1 ms (default 2e6) and write
``time, x0, x1`` at every step to a CSV file, each as a whole process timed by the
parent (start, loading the FMU, the run, writing, exit):

- ``c``: ``benchmarks/c_fmu_loop.c``, compiled here with gcc: instantiate, initialize, then
  per step two ``fmi2GetReal``, one ``fprintf`` of a CSV row (``%.17g``) and one ``fmi2DoStep``;
- ``master``: ``ehss-fmi run SCENARIO --quiet --out DIR`` on a scenario file with that one
  component and ``[output] variables = ["vdp.x0", "vdp.x1"]`` (results.csv, summary.json).

The parent checks that both CSV files hold the same numbers in their last row (the same
floating-point operations), then prints the walls and CPU times (user + system) of
``--repeat`` pairs, each pair run back to back under the same load, ``cpu_ratio=`` and, as
the last line, ``ratio=<master wall / C wall>``, medians over the pairs (target <= 2.0).

    python benchmarks/c_fmu_overhead.py [--steps 2000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
C_LOOP = Path(__file__).resolve().parent / "c_fmu_loop.c"
STEP = 1e-3

SCENARIO = """[scenario]
name = "c_fmu_overhead"
description = "Van der Pol (C test kit), benchmarks/c_fmu_overhead.py"

[components.vdp]
fmu = "{fmu}"

[experiment]
start = 0.0
stop = {stop!r}
communication_step = {step!r}
algorithm = "jacobi"

[output]
variables = ["vdp.x0", "vdp.x1"]
"""


def _build(work: Path) -> tuple[Path, Path]:
    """The Van der Pol FMU (the C kit) and the compiled C loop."""
    sys.path.insert(0, str(ROOT / "tests"))
    from cfmus.kit import build_fmu, compiler, van_der_pol

    fmu = build_fmu(van_der_pol(2), work)
    cc = compiler()
    if cc is None:
        raise SystemExit("c_fmu_overhead: needs a C compiler (gcc)")
    exe = work / "c_fmu_loop"
    subprocess.run([cc, "-O2", "-std=gnu11", "-ffp-contract=off", "-o", str(exe), str(C_LOOP), "-ldl", "-lm"],
                   check=True)
    return fmu, exe


def _last_row(path: Path) -> list[float]:
    with path.open("rb") as handle:
        handle.seek(max(0, path.stat().st_size - 400))
        return [float(v) for v in handle.read().decode().strip().splitlines()[-1].split(",")]


class _Children:
    """Wall and CPU time (user + system, from the kernel's accounting) of child processes."""

    def __init__(self) -> None:
        self.cpu = self._cpu()

    @staticmethod
    def _cpu() -> float:
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    def run(self, command: list[str], env: dict) -> tuple[float, float]:
        began = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - began
        cpu, self.cpu = self._cpu() - self.cpu, self._cpu()
        if done.returncode != 0:
            raise SystemExit(f"{command[0]} failed ({done.returncode}):\n{done.stderr[-3000:]}")
        return wall, cpu


def master_command(scenario: Path, out: Path) -> list[str]:
    """``ehss-fmi run`` as a user types it (the console script next to this interpreter)."""
    script = Path(sys.executable).with_name("ehss-fmi")
    head = [str(script)] if script.exists() else [sys.executable, "-m", "ehss_fmi.cli"]
    return [*head, "run", str(scenario), "--quiet", "--out", str(out)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])  # the first paragraph, whole
    parser.add_argument("--steps", type=int, default=2_000_000)
    parser.add_argument("--repeat", type=int, default=3, help="pairs of processes")
    args = parser.parse_args(argv)
    from bytecode import compile_package

    print(compile_package(ROOT / "src" / "ehss_fmi"))  # as an installed copy has it
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"), env.get("PYTHONPATH")]))
    with tempfile.TemporaryDirectory(prefix="ehss_c_fmu_overhead_") as tmp:
        work = Path(tmp)
        fmu, exe = _build(work)
        unzipped = work / "unzipped"
        with zipfile.ZipFile(fmu) as archive:
            archive.extractall(unzipped)
        sys.path.insert(0, str(ROOT / "src"))
        from ehss_fmi.master import describe_fmu

        desc = describe_fmu(fmu)
        vrs = [f"{name}={desc.variables[name].value_reference}" for name in ("x0", "x1")]
        scenario = work / "vdp.toml"
        scenario.write_text(SCENARIO.format(fmu=fmu, stop=args.steps * STEP, step=STEP))
        c_csv, out = work / "c.csv", work / "out"
        c_command = [str(exe), str(unzipped), desc.model_identifier, desc.guid, str(args.steps), repr(STEP),
                     str(c_csv), *vrs]
        children = _Children()
        walls, cpus = [], []
        for _ in range(args.repeat):
            shutil.rmtree(out, ignore_errors=True)
            master = children.run(master_command(scenario, out), env)
            c = children.run(c_command, env)
            walls.append((master[0], c[0]))
            cpus.append((master[1], c[1]))
        ours, theirs = _last_row(out / "results.csv"), _last_row(c_csv)
        rows = sum(1 for _ in (out / "results.csv").open()) - 1
    if ours != theirs:
        raise SystemExit(f"the runs disagree: master {ours}, C loop {theirs}")
    print(f"last row (t, x0, x1): {ours} in both ({rows} rows)")
    print("master process walls: " + ", ".join(f"{m:.3f}" for m, _ in walls) + " s")
    print("C loop process walls: " + ", ".join(f"{c:.3f}" for _, c in walls) + " s")
    print("CPU (user + system) master / C: " + ", ".join(f"{m:.2f}/{c:.2f}" for m, c in cpus) + " s")
    print(f"cpu_ratio={statistics.median(m / c for m, c in cpus):.2f}")
    print(f"ratio={statistics.median(m / c for m, c in walls):.2f}")


if __name__ == "__main__":
    main()
