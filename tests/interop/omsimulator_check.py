"""What OMSimulator 3.0's C++ SSP import (``oms_importFile``) requires of an archive,
written out from reading its source (OpenModelica/OMSimulator, src/OMSimulatorLib:
Model.cpp ``importFromSnapshot``/``getSystemType``, System.cpp ``importFromSnapshot``,
SystemWC.cpp ``importFromSSD_SimulationInformation``/``setSolverMethod``,
ComponentFMUCS.cpp ``NewComponent``, Connector.cpp ``NewConnector``/``getTypeString``,
Values.cpp ``importStartValuesHelper``; see docs/interop.md). OMSimulator cannot be
installed here, so the tests check our archives against these rules instead.

OMSimulator parses with pugixml and compares *prefixed* element names
(``"oms:FixedStepMaster"``, ``"ssd:Component"``), not namespaces: the checks below do
the same, so an archive that used other prefixes for the right namespaces fails here as
it would there. Each problem is the message OMSimulator logs (or its gist).
"""
from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

OMS_SOLVERS = ("oms-ma", "oms-mav", "oms-mav2")  # SystemWC::setSolverMethod
OMS_IDENT = re.compile(r"[a-zA-Z][a-zA-Z0-9_-]*")  # ComRef::isValidIdent: model, system, component names


@dataclass
class OmsImport:
    problems: list = field(default_factory=list)
    system_type: str = "none"  # "wc" (weakly coupled, co-simulation), "sc", "none"
    solver: str = ""
    step_size: float = 0.0
    start_time: float = 0.0
    stop_time: float = 1.0
    parameters: dict = field(default_factory=dict)  # "component.name" -> (ssv type, value)


def _name(el: etree._Element) -> str:
    """The element's name as pugixml sees it: ``prefix:local``."""
    q = etree.QName(el)
    return f"{el.prefix}:{q.localname}" if el.prefix else q.localname


def _children(el: etree._Element) -> list:
    return [c for c in el if isinstance(c.tag, str)]


def _child(el: etree._Element, name: str):
    return next((c for c in _children(el) if _name(c) == name), None)


def _system_type(system: etree._Element, result: OmsImport) -> None:
    """Model::getSystemType and SystemWC::importFromSSD_SimulationInformation."""
    annotations = _child(system, "ssd:Annotations")
    annotation = _child(annotations, "ssc:Annotation") if annotations is not None else None  # the first
    if annotation is None or annotation.get("type") != "org.openmodelica":
        return
    oms = _child(annotation, "oms:Annotations")
    for info in (_children(oms) if oms is not None else []):
        if _name(info) != "oms:SimulationInformation":
            continue
        for kind, system_type in (("oms:VariableStepSolver", "sc"), ("oms:FixedStepSolver", "sc"),
                                  ("oms:VariableStepMaster", "wc"), ("oms:FixedStepMaster", "wc")):
            solver = _child(info, kind)
            if solver is not None and solver.get("description", ""):
                result.system_type, result.solver = system_type, solver.get("description")
                step = solver.get("stepSize") or solver.get("maximumStepSize") or "0"
                result.step_size = float(step)
                break


def check_archive(path: Path) -> OmsImport:
    """Apply OMSimulator's import rules to ``path``; ``.problems`` empty if it would load."""
    result = OmsImport()
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
        ssv = {n: etree.fromstring(zf.read(n)) for n in names if n.endswith(".ssv")}
    if _name(root) != "ssd:SystemStructureDescription":
        result.problems.append(f"root element {_name(root)}: wrong xml schema detected")
    if not OMS_IDENT.fullmatch(root.get("name", "")):
        result.problems.append(f"model name {root.get('name')!r}: not a valid ident")
    if root.get("version") not in ("1.0", "2.0"):
        result.problems.append(f"version {root.get('version')!r}: read as Draft20180219 (deprecated)")
    for el in _children(root):
        name = _name(el)
        if name == "ssd:System":
            _system_type(el, result)
            if result.system_type == "none":
                result.problems.append(f"[NewSystem] internal error / Unable to add System {el.get('name')!r}")
            elif result.solver not in OMS_SOLVERS:
                result.problems.append(f"unknown solver {result.solver!r}")
            elif result.step_size <= 0:
                result.problems.append(f"step size {result.step_size} of {result.solver}")
            _check_system(el, names, ssv, result)
        elif name == "ssd:DefaultExperiment":
            result.start_time = float(el.get("startTime", "0"))
            result.stop_time = float(el.get("stopTime", "1"))
        elif name not in ("ssd:Units", "ssd:Enumerations"):
            result.problems.append(f"{name}: wrong xml schema detected")
    return result


def _check_system(system: etree._Element, names: set, ssv: dict, result: OmsImport) -> None:
    """System::importFromSnapshot."""
    if not OMS_IDENT.fullmatch(system.get("name", "")):
        result.problems.append(f"system name {system.get('name')!r}: not a valid ident")
    allowed = ("ssd:Connectors", "ssd:ElementGeometry", "ssd:ParameterBindings", "ssd:Connections",
               "ssd:Elements", "ssd:Annotations")
    for el in _children(system):
        name = _name(el)
        if name not in allowed:
            result.problems.append(f"system {system.get('name')!r}: {name}: wrong schema")
        elif name == "ssd:Elements":
            for element in _children(el):
                if _name(element) == "ssd:Component":
                    _check_component(element, names, ssv, result)
                elif _name(element) == "ssd:System":
                    _check_system(element, names, ssv, result)
                else:
                    result.problems.append(f"{_name(element)}: wrong xml schema detected")
        elif name == "ssd:Connections":
            for c in _children(el):
                if not (c.get("startConnector") and c.get("endConnector")):
                    result.problems.append(f"connection line {c.sourceline}: no connector names")
        elif name == "ssd:ParameterBindings":
            _check_bindings(el, system.get("name"), names, ssv, result, prefix="")


def _check_component(comp: etree._Element, names: set, ssv: dict, result: OmsImport) -> None:
    """ComponentFMUCS::NewComponent, Connector::NewConnector."""
    cname = comp.get("name")
    if not OMS_IDENT.fullmatch(cname or ""):
        result.problems.append(f"component name {cname!r}: not a valid ident")
    if comp.get("type", "") not in ("", "application/x-fmu-sharedlibrary"):
        result.problems.append(f"component {cname!r}: unexpected component type {comp.get('type')!r}")
    if comp.get("source") not in names:
        result.problems.append(f"component {cname!r}: source {comp.get('source')!r} not in the archive")
    for el in _children(comp):
        name = _name(el)
        if name == "ssd:Connectors":
            for con in _children(el):
                kind = con.get("kind")
                if kind not in ("input", "output", "parameter", "calculatedParameter"):
                    result.problems.append(f"Failed to import connector {cname}.{con.get('name')} "
                                           f"with causality {kind!r}")
                types = [_name(t) for t in _children(con) if _name(t).startswith("ssc:")]
                ctype = types[0][4:] if types else ""
                if ctype not in ("Real", "Integer", "Boolean", "Enumeration"):
                    result.problems.append(f"Failed to import connector {cname}.{con.get('name')} "
                                           f"with type {ctype!r}")
        elif name == "ssd:ParameterBindings":
            _check_bindings(el, cname, names, ssv, result, prefix=f"{cname}.")
        elif name != "ssd:ElementGeometry":
            result.problems.append(f"component {cname!r}: {name}: wrong schema")


def _check_bindings(bindings: etree._Element, owner: str, names: set, ssv: dict, result: OmsImport,
                    prefix: str) -> None:
    """Values::importFromSnapshot and importStartValuesHelper (Real, Integer, Boolean only)."""
    for b in _children(bindings):
        source = b.get("source")
        if source:
            if source not in ssv:
                result.problems.append(f"loading <oms:file> {source!r} failed")
                continue
            pset = ssv[source]
        else:
            values = _child(b, "ssd:ParameterValues")
            pset = _child(values, "ssv:ParameterSet") if values is not None else None
            if pset is None:
                continue
        params = _child(pset, "ssv:Parameters")
        for p in (_children(params) if params is not None else []):
            typed = [t for t in _children(p) if _name(t) in ("ssv:Real", "ssv:Integer", "ssv:Boolean")]
            if not typed:
                result.problems.append(f"{owner}: parameter {p.get('name')!r}: Unknown ParameterBinding-type")
                continue
            result.parameters[prefix + p.get("name")] = (_name(typed[0])[4:], typed[0].get("value"))
