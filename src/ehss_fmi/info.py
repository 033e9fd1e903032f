"""``ehss-fmi info FMU``: the interface and capabilities of any FMU (FMI 1, 2 or 3).

For every FMU: FMI version, model name, generation tool, guid/instantiationToken, the
interfaces (co-simulation, model exchange) with their capability flags, the default
experiment, and the inputs, outputs and parameters with type, unit and start value.
For an ehss-fmi FMU also what the target machine needs to run it (Python, how libpython
is found: :func:`ehss_fmi.fmu.native.describe_python_requirements`) and the build
record (source hash: :func:`ehss_fmi.fmu.build.read_build_info`).

    from ehss_fmi.info import fmu_info, format_info
    info = fmu_info("fmus/EhssPlant.fmu")      # a dict, JSON-serializable
    print(format_info(info))
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Optional, Union

from .archive_limits import ArchiveLimitError, check_zip, count_variables

PathLike = Union[str, Path]

CAPABILITIES = (
    "needsExecutionTool",
    "canHandleVariableCommunicationStepSize",
    "canGetAndSetFMUstate",
    "canSerializeFMUstate",
    "canBeInstantiatedOnlyOncePerProcess",
    "canInterpolateInputs",
    "providesDirectionalDerivative",
    "maxOutputDerivativeOrder",
    "canRunAsynchronuously",
    "completedIntegratorStepNotNeeded",
    "canNotUseMemoryManagementFunctions",
    "hasEventMode",
    "fixedInternalStepSize",
)
FMI3_ONLY = frozenset({"hasEventMode", "fixedInternalStepSize"})
"""Capability flags FMI 3.0 defines (FMPy's interface objects carry them for every version)."""
FMI2_ONLY = frozenset({"canRunAsynchronuously", "canNotUseMemoryManagementFunctions",
                       "completedIntegratorStepNotNeeded"})
"""Capability flags of FMI 1.0/2.0 that FMI 3.0 dropped."""
BUILD_RECORD = "resources/ehss_build.json"


class FmuInfoError(Exception):
    """The file is missing, not a zip archive, or not an FMU (no readable modelDescription.xml)."""

    def __init__(self, path: PathLike, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


def _capabilities(interface: Any, fmi_version: str) -> dict[str, Any]:
    out: dict[str, Any] = {"modelIdentifier": interface.modelIdentifier}
    other = FMI2_ONLY if fmi_version.startswith("3") else FMI3_ONLY
    for name in CAPABILITIES:
        if name not in other and hasattr(interface, name):
            value = getattr(interface, name)
            if value is not None:
                out[name] = value
    return out


def _variable(v: Any) -> dict[str, Any]:
    unit = v.unit
    if unit is None and v.declaredType is not None:
        unit = getattr(v.declaredType, "unit", None)
    return {
        "name": v.name,
        "type": v.type,
        "causality": v.causality,
        "variability": v.variability,
        "unit": unit,
        "start": v.start,
        "min": getattr(v, "min", None),
        "max": getattr(v, "max", None),
        "description": v.description,
        "items": _items(v),
    }


def _items(v: Any) -> Optional[dict[str, int]]:
    """An Enumeration's items (name -> value) from its declared type; None otherwise."""
    declared = v.declaredType
    if v.type != "Enumeration" or declared is None or not getattr(declared, "items", None):
        return None
    return {item.name: int(item.value) for item in declared.items}


def _build_record(path: Path, zf: zipfile.ZipFile) -> Optional[dict[str, Any]]:
    if BUILD_RECORD not in zf.namelist():
        return None
    from .fmu.build import read_build_info

    info = read_build_info(path)
    if info is not None:
        return dict(info.__dict__)
    try:  # FMI 3 builds write another set of keys
        data = json.loads(zf.read(BUILD_RECORD).decode("utf-8"))
    except (ValueError, UnicodeDecodeError):
        return {"error": f"{BUILD_RECORD} is not valid JSON"}
    return data if isinstance(data, dict) else {"error": f"{BUILD_RECORD} is not a JSON object"}


def _python_requirements(path: Path, md: Any, tool: str) -> Optional[dict[str, Any]]:
    major = md.fmiVersion.split(".")[0]
    if not ((major == "2" and md.coSimulation is not None and tool.startswith("PythonFMU"))
            or (major == "3" and "pythonfmu3" in tool)):
        return None
    from .fmu.native import NativeLoaderError, describe_python_requirements

    try:
        return describe_python_requirements(path)
    except NativeLoaderError as exc:
        return {"error": str(exc)}


def fmu_info(path: PathLike) -> dict[str, Any]:
    """Everything ``ehss-fmi info`` prints, as a JSON-serializable dict.

    Raises:
        FmuInfoError: no such file, not a zip archive, or no readable model description.
    """
    import fmpy

    fmu = Path(path)
    if not fmu.exists():
        raise FmuInfoError(fmu, "no such file")
    if not fmu.is_file():
        raise FmuInfoError(fmu, "not a file (an FMU is a zip archive)")
    if not zipfile.is_zipfile(fmu):
        raise FmuInfoError(fmu, "not an FMU (not a zip archive)")
    with zipfile.ZipFile(fmu) as zf:
        try:
            check_zip(fmu, zf)  # names and uncompressed sizes, before anything is read
            count_variables(fmu, zf)  # and how many variables the XML declares
        except ArchiveLimitError as exc:
            raise FmuInfoError(fmu, f"{exc.entry}: {exc.reason}" if exc.entry else exc.reason) from exc
        if "modelDescription.xml" not in zf.namelist():
            raise FmuInfoError(fmu, "not an FMU (the archive has no modelDescription.xml)")
        record = _build_record(fmu, zf)
        platforms = sorted({n.split("/")[1] for n in zf.namelist()
                            if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[2]})
    try:
        md = fmpy.read_model_description(str(fmu), validate=False)
    except Exception as exc:  # noqa: BLE001 - FMPy/lxml raise plain Exception and XML errors
        raise FmuInfoError(fmu, f"unreadable modelDescription.xml: {exc}") from exc
    tool = md.generationTool or ""
    interfaces = {}
    if md.coSimulation is not None:
        interfaces["CoSimulation"] = _capabilities(md.coSimulation, md.fmiVersion)
    if md.modelExchange is not None:
        interfaces["ModelExchange"] = _capabilities(md.modelExchange, md.fmiVersion)
    if getattr(md, "scheduledExecution", None) is not None:
        interfaces["ScheduledExecution"] = _capabilities(md.scheduledExecution, md.fmiVersion)
    variables = [_variable(v) for v in md.modelVariables]
    de = md.defaultExperiment
    info: dict[str, Any] = {
        "file": str(fmu),
        "fmiVersion": md.fmiVersion,
        "modelName": md.modelName,
        "description": md.description,
        "generationTool": md.generationTool,
        "generationDateAndTime": md.generationDateAndTime,
        "version": getattr(md, "version", None),
        "guid": md.guid,
        "interfaces": interfaces,
        "platforms": platforms,
        "defaultExperiment": None if de is None else {
            "startTime": de.startTime, "stopTime": de.stopTime,
            "tolerance": de.tolerance, "stepSize": de.stepSize},
        "inputs": [v for v in variables if v["causality"] == "input"],
        "outputs": [v for v in variables if v["causality"] == "output"],
        "parameters": [v for v in variables if v["causality"] in ("parameter", "structuralParameter")],
        "ehss_fmi": None,
    }
    if record is not None:
        info["ehss_fmi"] = {"build": record, "python": _python_requirements(fmu, md, tool)}
    return info


def _table(rows: list[dict[str, Any]], with_start: bool) -> list[str]:
    """One line per variable, in aligned columns: name, type, [unit], start=, description."""
    if not rows:
        return ["  (none)"]
    cells = []
    for r in rows:
        kind = "Enumeration" if r.get("items") else str(r["type"])
        unit = f"[{r['unit']}]" if r["unit"] else "[-]"
        start = f"start={r['start']}" if with_start and r["start"] is not None else ""
        cells.append((r["name"], kind, unit, start, r["description"] or ""))
    widths = [max(len(c[i]) for c in cells) for i in range(4)]
    lines = []
    for r, c in zip(rows, cells):
        columns = [c[i].ljust(widths[i]) for i in range(4) if widths[i]] + [c[4]]
        lines.append(("  " + "  ".join(columns)).rstrip())
        if r.get("items"):
            lines.append(f"  {'':<{widths[0]}}  items: "
                         + ", ".join(f"{k} = {v}" for k, v in r["items"].items()))
    return lines


def format_info(info: dict[str, Any]) -> str:
    """:func:`fmu_info` as text."""
    lines = [
        f"FMU: {info['file']}",
        f"model: {info['modelName']} (FMI {info['fmiVersion']}, generated by {info['generationTool'] or 'unknown'})",
    ]
    if info["description"]:
        lines.append(f"description: {info['description']}")
    lines.append(f"guid: {info['guid']}")
    lines.append(f"binaries: {', '.join(info['platforms']) or '(none)'}")
    for name, caps in info["interfaces"].items():
        flags = ", ".join(f"{k}={str(v).lower() if isinstance(v, bool) else v}"
                          for k, v in caps.items() if k != "modelIdentifier")
        lines.append(f"{name} (modelIdentifier {caps['modelIdentifier']}): {flags}")
    if not info["interfaces"]:
        lines.append("interfaces: none declared")
    de = info["defaultExperiment"]
    if de:
        lines.append("default experiment: " + ", ".join(f"{k}={v}" for k, v in de.items() if v is not None))
    lines.append(f"inputs ({len(info['inputs'])}):")
    lines += _table(info["inputs"], True)
    lines.append(f"outputs ({len(info['outputs'])}):")
    lines += _table(info["outputs"], False)
    lines.append(f"parameters ({len(info['parameters'])}):")
    lines += _table(info["parameters"], True)
    ours = info.get("ehss_fmi")
    if ours:
        b = ours["build"]
        lines.append("ehss-fmi build record:")
        lines += [f"  {k}: {v}" for k, v in sorted(b.items())]
        py = ours.get("python")
        if py and "error" not in py:
            from .fmu.native import format_python_requirements

            lines.append("target machine:")
            lines += ["  " + ln for ln in format_python_requirements(py).splitlines()]
        elif py:
            lines.append(f"target machine: {py['error']}")
        else:
            lines.append("target machine: see docs/fmi3.md (FMI 3.0 build)")
    return "\n".join(lines)


__all__ = ["FmuInfoError", "fmu_info", "format_info"]


def ssp_info(path: PathLike) -> dict[str, Any]:
    """``ehss-fmi info SYSTEM.ssp``: the flat system an SSP archive describes, components
    and variables named by their path (``SuT.edrive_mass.wB``), the step and algorithm a
    run would use and where they come from, the parameter sets, the root system's outputs.

    Raises:
        ehss_fmi.ssp.SspError: the archive is unsafe or malformed (see ``open_ssp``).
    """
    from .ssp import open_ssp
    from .ssp.run import choose_experiment

    with open_ssp(path) as system:
        choice = choose_experiment(system)
        return {
            "file": str(path), "name": system.name, "sspVersion": system.version,
            "start": system.start, "stop": system.stop,
            "step": choice.step, "stepFrom": choice.step_from,
            "algorithm": choice.algorithm.value, "algorithmFrom": choice.algorithm_from,
            "parameterSets": list(system.parameter_sets),
            "components": [{"name": c.name, "source": c.source, "stepMultiple": c.step_multiple,
                            "stepHint": system.step_hints.get(c.name), "parameters": dict(c.parameters)}
                           for c in system.components],
            "connections": [{"source": str(c.source), "target": str(c.target), "factor": c.factor,
                             "offset": c.offset, "mapping": [list(p) for p in c.mapping] or None}
                            for c in system.connections],
            "rootOutputs": {k: str(v) for k, v in system.root_outputs.items()},
            "notes": list(system.notes),
        }


def format_ssp_info(info: dict[str, Any]) -> str:
    """:func:`ssp_info` as text."""
    lines = [f"SSP: {info['file']}", f"system: {info['name']} (SSP {info['sspVersion']})",
             f"experiment: start={info['start']}, stop={info['stop']}, step={info['step']:g} s ({info['stepFrom']}), "
             f"algorithm {info['algorithm']} ({info['algorithmFrom']})"]
    if any(info["parameterSets"]):
        lines.append("parameter sets: " + ", ".join(n for n in info["parameterSets"] if n))
    lines.append(f"components ({len(info['components'])}):")
    for c in info["components"]:
        extra = f", every {c['stepMultiple']} steps" if c["stepMultiple"] != 1 else ""
        extra += f", step hint {c['stepHint']:g} s" if c["stepHint"] else ""
        params = ", ".join(f"{k} = {v!r}" for k, v in c["parameters"].items())
        lines.append(f"  {c['name']}  {c['source']}{extra}" + (f"  ({params})" if params else ""))
    lines.append(f"connections ({len(info['connections'])}):")
    for c in info["connections"]:
        how = f"  map {c['mapping']}" if c["mapping"] else (
            f"  x{c['factor']:g} {c['offset']:+g}" if (c["factor"], c["offset"]) != (1.0, 0.0) else "")
        lines.append(f"  {c['source']} -> {c['target']}{how}")
    if info["rootOutputs"]:
        lines.append("root system outputs: " + ", ".join(f"{k} = {v}" for k, v in info["rootOutputs"].items()))
    return "\n".join(lines)
