"""Helpers for the interoperability tests (SSP, ecos, info)."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Optional

import numpy as np

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"
#: ecos prints values with "%f": 6 decimals, so a value it prints is within 0.5e-6 of
#: the double it computed (plus one ulp of the decimal conversion)
ECOS_PRINT_TOL = 0.5e-6 + 1e-12


def find_ecos() -> Optional[str]:
    """``ecos`` on PATH, else ``$EHSS_FMI_ECOS``."""
    found = shutil.which("ecos")
    if found:
        return found
    env = os.environ.get("EHSS_FMI_ECOS")
    if env and os.access(env, os.X_OK):
        return env
    return None


def ecos_environment(folder: Path) -> dict:
    """The environment for an ecos run in ``folder``: ecos extracts an SSP archive into
    ``$TMPDIR/ecos_ssp_<uuid>`` and leaves it there, so its TMPDIR is a folder of the test."""
    tmp = Path(folder) / "ecos-tmp"
    tmp.mkdir(exist_ok=True)
    return dict(os.environ, TMPDIR=str(tmp))


def ecos_integer_columns(ecos: str, archive: Path, folder: Path, step: float, stop: float,
                         names) -> dict:
    """Run ``ecos simulate`` on an SSP archive in ``folder`` (created) and return the
    named columns of its CSV (header ``component::variable [unit]`` read as
    ``component.variable``) as lists of ints."""
    folder.mkdir()
    proc = subprocess.run([ecos, "simulate", "--path", str(archive), "--stepSize", str(step),
                           "--stopTime", str(stop)], cwd=folder, capture_output=True, text=True,
                          timeout=120, env=ecos_environment(folder))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (csv,) = folder.glob("*.csv")
    lines = [ln.split(",") for ln in csv.read_text().splitlines() if ln.strip()]
    header = [h.strip().split("[")[0].strip().replace("::", ".") for h in lines[0]]
    return {h: [int(float(row[i])) for row in lines[1:]] for i, h in enumerate(header) if h in names}


def scenario_copy(name: str, fmu_dir: Path, dest: Path) -> Path:
    """``scenarios/<name>.toml`` rewritten to use the FMUs in ``fmu_dir``."""
    text = (SCENARIOS / f"{name}.toml").read_text(encoding="utf-8")
    out = dest / f"{name}.toml"
    out.write_text(text.replace('"../fmus/', f'"{fmu_dir}/'), encoding="utf-8")
    return out


def run_ecos(ecos: str, path: Path, step: float, stop: float, cwd: Path, *extra: str) -> dict[str, np.ndarray]:
    """Run ecos in ``cwd`` and read its CSV as columns ``time`` and ``<instance>.<var>``
    (its console output is kept in ``cwd/ecos-output.txt``)."""
    cwd.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([ecos, "simulate", "--path", str(path), "--stepSize", repr(step),
                           "--stopTime", repr(stop), *extra], cwd=cwd, capture_output=True,
                          text=True, timeout=120, env=ecos_environment(cwd))
    assert proc.returncode == 0, f"ecos exit {proc.returncode}: {proc.stdout}\n{proc.stderr}"
    (cwd / "ecos-output.txt").write_text(proc.stdout + proc.stderr)  # its warnings
    (csv,) = cwd.glob("*.csv")
    lines = [ln for ln in csv.read_text().splitlines() if ln.strip()]
    header = [h.strip() for h in lines[0].split(",")]
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    cols = {}
    for i, h in enumerate(header):
        key = h.replace("::", ".", 1).split("[")[0]
        cols[key] = data[:, i]
    return cols


def ecos_like_loop(scenario, variables: list[str]) -> np.ndarray:
    """ecos 0.7.2's fixed-step algorithm, written out with FMPy (measured, see docs/interop.md).

    Initialization: connections transferred twice (so feedthrough outputs are consistent
    at t0). Each step: record at t_n, every FMU steps t_n -> t_n+1, then every connected
    output is read and only then every input written. A direct-feedthrough output (the
    controller's u) therefore reaches its target one step late. Rows t_0 .. t_{N-1}.
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from ehss_fmi.master import VariableRef

    exp = scenario.experiment
    slaves, dirs = {}, []
    try:
        for comp in scenario.components:
            md = read_model_description(str(comp.fmu_path))
            d = extract(str(comp.fmu_path))
            dirs.append(d)
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, instanceName=comp.name,
                            modelIdentifier=md.coSimulation.modelIdentifier)
            fmu.instantiate()
            vrs = {v.name: v.valueReference for v in md.modelVariables}
            types = {v.name: v.type for v in md.modelVariables}
            for key, value in (comp.parameters or {}).items():
                if types[key] in ("Integer", "Enumeration"):
                    fmu.setInteger([vrs[key]], [int(value)])
                else:
                    fmu.setReal([vrs[key]], [float(value)])
            fmu.setupExperiment(startTime=exp.start)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            slaves[comp.name] = (fmu, vrs)

        def get(ref):
            fmu, vrs = slaves[ref.component]
            return fmu.getReal([vrs[ref.name]])[0]

        def transfer():
            values = [get(c.source) for c in scenario.connections]
            for c, value in zip(scenario.connections, values):
                fmu, vrs = slaves[c.target.component]
                fmu.setReal([vrs[c.target.name]], [c.scale * value + c.offset])

        refs = [VariableRef.parse(v) for v in variables]
        rows = []
        transfer()
        transfer()
        for n in range(exp.steps):
            t = exp.time(n)
            rows.append([t] + [get(r) for r in refs])
            for fmu, _ in slaves.values():
                fmu.doStep(currentCommunicationPoint=t, communicationStepSize=exp.step)
            transfer()
        for fmu, _ in slaves.values():
            fmu.terminate()
            fmu.freeInstance()
        return np.array(rows)
    finally:
        for d in dirs:
            shutil.rmtree(d, ignore_errors=True)
