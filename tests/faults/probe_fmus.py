"""The fault probes' own FMU (``probe_fmu.c``: what an untrusted FMU may send back: nan,
inf, overflowing values, a warning on every step, escape sequences in its log), built at
test time against FMPy's FMI 2.0 headers, and a scenario around it.

    build_probe_fmu(folder) -> folder / "Probe.fmu"
    probe_scenario(folder, fmu, bad_kind=1, bad_from=0.005, warn_every=1, ...) -> the .toml
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy

HERE = Path(__file__).resolve().parent
GUID = "{6a1f3e9c-ehss-fault-probe}"
OUTPUTS = ("x", "x_ref", "u", "P_L", "F_L", "s")
INTEGERS = {"bad_kind": (6, 0), "warn_every": (8, 0), "warn_bytes": (9, 40), "warn_distinct": (10, 0),
            "escapes": (11, 0), "bad_outputs": (12, 63), "fail_step": (13, 0)}
UNITS = {"x": "m", "x_ref": "m", "u": "A", "P_L": "Pa", "F_L": "N", "s": "m/s2"}


def _model_description(description: str = "fault probe") -> str:
    units = "".join(f'<Unit name="{u}"/>' for u in sorted(set(UNITS.values()) | {"s"}))
    variables = [f'<ScalarVariable name="{name}" valueReference="{vr}" causality="output" variability="continuous">'
                 f'<Real unit="{UNITS[name]}"/></ScalarVariable>' for vr, name in enumerate(OUTPUTS)]
    variables.append('<ScalarVariable name="bad_from" valueReference="7" causality="parameter" variability="fixed" '
                     'initial="exact"><Real start="0.0" unit="s"/></ScalarVariable>')
    for name, (vr, start) in INTEGERS.items():
        variables.append(f'<ScalarVariable name="{name}" valueReference="{vr}" causality="parameter" '
                         f'variability="fixed" initial="exact"><Integer start="{start}"/></ScalarVariable>')
    outputs = "".join(f'<Unknown index="{i + 1}"/>' for i in range(len(OUTPUTS)))
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" modelName="Probe" '
            f'guid="{GUID}" description="{description}" generationTool="ehss-fmi tests" numberOfEventIndicators="0">'
            f'<CoSimulation modelIdentifier="Probe" canHandleVariableCommunicationStepSize="true"/>'
            f'<UnitDefinitions>{units}</UnitDefinitions>'
            f'<DefaultExperiment startTime="0" stopTime="0.02" stepSize="1e-4"/>'
            f'<ModelVariables>{"".join(variables)}</ModelVariables>'
            f'<ModelStructure><Outputs>{outputs}</Outputs></ModelStructure></fmiModelDescription>\n')


def build_probe_fmu(folder: Path) -> Path:
    """Compile ``probe_fmu.c`` and zip ``folder/Probe.fmu``."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler: the probe FMU cannot be built")
    folder.mkdir(parents=True, exist_ok=True)
    library = folder / "Probe.so"
    headers = Path(fmpy.__file__).resolve().parent / "c-code"
    subprocess.run([cc, "-shared", "-fPIC", "-O1", "-std=gnu11", "-Wall", f"-I{headers}", "-o", str(library),
                    str(HERE / "probe_fmu.c"), "-lm"], check=True, capture_output=True, timeout=120)
    fmu = folder / "Probe.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("modelDescription.xml", _model_description())
        archive.write(library, "binaries/linux64/Probe.so")
    return fmu


def probe_scenario(folder: Path, fmu: Path, stop: float = 0.02, file: str = "probe.toml",
                   bad_from: float = 0.0, figures: bool = True, **integers: int) -> Path:
    """A scenario running ``fmu`` alone with the roles of the paper's metrics mapped to its
    outputs and one ``[[plots]]`` (``figures=False``: neither, so no figure is drawn);
    ``integers``: ``bad_kind``, ``warn_every``, ``warn_bytes``, ``warn_distinct``,
    ``escapes``, ``bad_outputs``, ``fail_step``."""
    params = ", ".join([f"bad_from = {bad_from!r}"] + [f"{k} = {int(v)}" for k, v in integers.items()])
    roles = {"position": "x", "reference": "x_ref", "current": "u", "load_pressure": "P_L",
             "load_force": "F_L", "switching_function": "s"}
    text = (f'[scenario]\nname = "probe"\n\n[components.plant]\nfmu = "{fmu}"\nparameters = {{ {params} }}\n\n'
            f'[experiment]\nstart = 0.0\nstop = {stop!r}\ncommunication_step = 1e-4\nalgorithm = "jacobi"\n\n'
            + ("[roles]\n" + "".join(f'{role} = "plant.{name}"\n' for role, name in roles.items()) if figures else "")
            + '\n[output]\nvariables = [' + ", ".join(f'"plant.{n}"' for n in OUTPUTS) + "]\n\n"
            + ('[[plots]]\nname = "position"\nx = "time"\ny = ["plant.x", "plant.x_ref"]\n' if figures else ""))
    path = folder / file
    path.write_text(text)
    return path
