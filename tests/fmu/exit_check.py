"""Abnormal exits of FMPy processes that load every FMU and hit the rejected-parameter path.

    python tests/fmu/exit_check.py [--processes 200] [--jobs N] FMU_DIR

FMU_DIR holds the FMI 2.0 FMUs (and optionally fmi3/ with the FMI 3.0 ones). Every child
process runs ``fmpy.simulate_fmu`` with an invalid parameter that exitInitializationMode
refuses on each FMI 2.0 FMU twice and each FMI 3.0 FMU once (FMPy then leaves the instance
and its library loaded, as ``fmpy simulate ... --start-values profile 7`` does), and leaves
through a normal interpreter exit (no ``os._exit``). The parent prints ``abnormal=<n> of <N>``
and exits 1 if n > 0.

Before the loader's exit handler (docs/fmus.md, "Exit"), about 1 in 15-30 such processes
aborted at exit with glibc's "corrupted double-linked list" (exit status 134).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

# parameter -> invalid value, per model (each is rejected at exitInitializationMode)
BAD = {"EhssPlant": ("m", -1.0), "SmcController": ("m_min", 500.0),
       "PidController": ("K_p", -1.0), "Reference": ("profile", 7),
       "EhssClosedLoop": ("m", -1.0)}

CHILD = r"""
import sys
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException

BAD = {bad!r}
for fmu in sys.argv[1:]:
    md = read_model_description(fmu)
    name, value = BAD[md.modelName]
    try:  # FMPy leaves the instance and its library loaded when a call fails
        simulate_fmu(fmu, stop_time=0.01, output_interval=1e-3, start_values={{name: value}})
    except FMICallException as e:
        assert e.status >= 3, (md.modelName, e.status)
    else:
        raise AssertionError(f"{{md.modelName}}: {{name}} = {{value}} accepted")
print("ok")
"""


def fmu_files(fmu_dir: Path) -> list[str]:
    """The FMI 2.0 FMUs in ``fmu_dir`` twice (each ``simulate_fmu`` loads another copy of
    the library, as a script that simulates twice does) and the FMI 3.0 ones in
    ``fmu_dir/fmi3``."""
    fmi2 = sorted(fmu_dir.glob("*.fmu"))
    if not fmi2:
        raise SystemExit(f"{fmu_dir}: no FMUs")
    return [str(f) for f in fmi2 * 2 + sorted((fmu_dir / "fmi3").glob("*.fmu"))]


def run(fmu_dir: Path, processes: int, jobs: int) -> tuple[int, list[str]]:
    """(abnormal exits, their descriptions) of ``processes`` children, ``jobs`` at a time."""
    code = CHILD.format(bad=BAD)
    args = fmu_files(Path(fmu_dir))
    with tempfile.TemporaryDirectory(prefix="ehss_exit_check_") as tmp:
        # FMPy does not remove its extraction folder after a failed call: keep them here
        env = dict(os.environ, TMPDIR=tmp)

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
