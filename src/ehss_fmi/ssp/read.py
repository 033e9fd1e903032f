"""SSP import: ``SystemStructure.ssd`` and its parameter sets checked and read into an
:class:`~ehss_fmi.ssp.model.SspSystem`; :func:`open_ssp` opens an untrusted archive."""

from __future__ import annotations

import contextlib
import logging
import math
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path, PurePosixPath
from typing import Optional, Union

from lxml import etree

from ..master import Algorithm, FmuLoadError, VariableRef, describe_fmu
from ..supervision import temporary_directory
from .archive import DEFAULT_MAX_BYTES, _extract, check_entries
from .errors import SspFormatError, UnsafeArchiveError
from ..master.units import conversion
from .model import ScenarioSettings, SspComponent, SspConnection, SspConnector, SspSystem, SspUnit
from .schema import (ANNOTATION_TYPE, FMU_MIME, NS_OMS, NS_SSC, OMS_ANNOTATION_TYPE, SSD_NAME, SSV_MIME,
                     _BASE_UNITS, _Q, _TYPE_TAGS, PathLike, _parser, schema_errors)

_LOG = logging.getLogger(__name__)


def _resolve_entry(archive: Path, referrer: str, uri: str, names: set[str]) -> str:
    """The archive entry a relative URI of the SSD points to (refuses absolute/escaping URIs)."""
    if not uri:
        raise SspFormatError(archive, referrer, "empty source URI")
    if ":" in uri.split("/")[0] or uri.startswith("/") or "\\" in uri:
        raise UnsafeArchiveError(archive, referrer, f"source {uri!r} is not a relative path inside the archive")
    if uri.startswith("./"):
        uri = uri[2:]
    parts = [p for p in PurePosixPath(uri).parts if p != "."]
    if ".." in parts:
        raise UnsafeArchiveError(archive, referrer, f"source {uri!r} escapes the archive ('..')")
    entry = "/".join(parts)
    if entry not in names:
        raise SspFormatError(archive, referrer, f"source {uri!r}: no entry {entry!r} in the archive")
    return entry


def _float(archive: Path, entry: str, el: etree._Element, attr: str) -> Optional[float]:
    text = el.get(attr)
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise SspFormatError(archive, entry, f"line {el.sourceline}: {attr} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise SspFormatError(archive, entry, f"line {el.sourceline}: {attr} = {text!r} is not finite")
    return value


def _parse_xml(archive: Path, entry: str, data: bytes, kind: str) -> etree._Element:
    try:
        problems = schema_errors(data, kind)
    except etree.XMLSyntaxError as exc:
        raise SspFormatError(archive, entry, f"not well-formed XML: {exc}") from exc
    if problems:
        raise SspFormatError(archive, entry, "does not validate against the SSP 1.0 schema: "
                             + "; ".join(problems[:5]))
    return etree.fromstring(data, _parser())


def _parameter_set(archive: Path, entry: str, root: etree._Element) -> dict[str, Union[float, int, str]]:
    """Parameter values by name: Real as float, Integer as int, Boolean as bool, String,
    Binary (hex) and Enumeration (an item name, resolved against the FMU when the archive
    is run) as str."""
    values: dict[str, Union[float, int, str]] = {}
    for p in root.iter(_Q["ssv"]("Parameter")):
        name = p.get("name")
        typed = next((c for c in p if isinstance(c.tag, str) and etree.QName(c).localname in _TYPE_TAGS), None)
        kind = etree.QName(typed).localname if typed is not None else "?"
        text = typed.get("value") if typed is not None else None
        if kind == "Real":
            values[name] = _float(archive, entry, typed, "value")
        elif kind == "Integer":
            try:
                values[name] = int(text)
            except (TypeError, ValueError):
                raise SspFormatError(archive, entry, f"line {typed.sourceline}: parameter {name!r}: "
                                     f"value = {text!r} is not an integer") from None
        elif kind == "Boolean":
            if text not in ("true", "false", "1", "0"):
                raise SspFormatError(archive, entry, f"line {typed.sourceline}: parameter {name!r}: "
                                     f"value = {text!r} is not a boolean")
            values[name] = text in ("true", "1")
        elif kind in ("String", "Enumeration", "Binary") and text is not None:
            values[name] = text
        else:
            raise SspFormatError(archive, entry, f"line {p.sourceline}: parameter {name!r}: "
                                 f"{kind} values are not supported (Real, Integer, Boolean, String, "
                                 "Enumeration, Binary)")
    return values


def _bindings(archive: Path, entry: str, owner: etree._Element, files: Mapping[str, bytes],
              names: set[str]) -> dict[str, Union[float, int, str]]:
    values: dict[str, Union[float, int, str]] = {}
    block = owner.find(_Q["ssd"]("ParameterBindings"))
    if block is None:
        return values
    for b in block.findall(_Q["ssd"]("ParameterBinding")):
        where = f"{entry} line {b.sourceline}"
        if b.get("type", SSV_MIME) != SSV_MIME:
            raise SspFormatError(archive, entry, f"line {b.sourceline}: parameter binding of type "
                                 f"{b.get('type')!r} is not supported ({SSV_MIME} only)")
        if b.find(_Q["ssd"]("ParameterMapping")) is not None:
            raise SspFormatError(archive, entry, f"line {b.sourceline}: ParameterMapping is not supported")
        if b.get("sourceBase", "SSD") != "SSD":
            raise SspFormatError(archive, entry, f"line {b.sourceline}: sourceBase='component' is not supported")
        prefix = b.get("prefix", "")
        source = b.get("source")
        if source:
            ssv_entry = _resolve_entry(archive, where, source, names)
            pset = _parameter_set(archive, ssv_entry, _parse_xml(archive, ssv_entry, files[ssv_entry], "ssv"))
        else:
            inline = b.find(f"{_Q['ssd']('ParameterValues')}/{_Q['ssv']('ParameterSet')}")
            if inline is None:
                raise SspFormatError(archive, entry, f"line {b.sourceline}: parameter binding without "
                                     "source and without inline ssv:ParameterSet")
            pset = _parameter_set(archive, entry, inline)
        for name, value in pset.items():  # later bindings take priority
            if prefix and name.startswith(prefix):
                name = name[len(prefix):]
            values[name] = value
    return values


def _read_settings(archive: Path, entry: str, de: Optional[etree._Element]) -> ScenarioSettings:
    if de is None:
        return ScenarioSettings()
    el = de.find(f"{_Q['ssd']('Annotations')}/{_Q['ssc']('Annotation')}[@type='{ANNOTATION_TYPE}']/{_Q['ehss']('Scenario')}")
    if el is None:
        return ScenarioSettings()

    def num(attr: str) -> Optional[float]:
        return _float(archive, entry, el, attr)

    algorithm = None
    if el.get("algorithm") is not None:
        try:
            algorithm = Algorithm(el.get("algorithm"))
        except ValueError:
            raise SspFormatError(archive, entry, f"line {el.sourceline}: unknown algorithm {el.get('algorithm')!r}") from None
    out = el.find(_Q["ehss"]("Output"))
    variables = None if out is None else tuple(v.get("name", "") for v in out.findall(_Q["ehss"]("Variable")))
    iters = el.get("loopMaxIterations")
    multiples = []
    for c in el.findall(_Q["ehss"]("Component")):
        text = c.get("stepMultiple") or ""
        if not text.isdigit() or int(text) < 1:
            raise SspFormatError(archive, entry, f"line {c.sourceline}: component {c.get('name')!r}: "
                                 f"stepMultiple = {text!r} is not a positive integer")
        multiples.append((c.get("name", ""), int(text)))
    return ScenarioSettings(
        step=num("communicationStep"), algorithm=algorithm,
        order=tuple(el.get("order").split()) if el.get("order") else None,
        tolerance=num("tolerance"), abs_tolerance=num("absTolerance"), min_step=num("minStep"),
        error_outputs=tuple((el.get("errorOutputs") or "").split()),
        loop_tolerance=num("loopTolerance"),
        loop_max_iterations=int(iters) if iters is not None and iters.isdigit() else None,
        output_interval=None if out is None else _float(archive, entry, out, "interval"),
        output_variables=variables,
        plots=tuple((p.get("name", ""), p.get("x", "time"), tuple((p.get("y") or "").split()))
                    for p in el.findall(_Q["ehss"]("Plot"))),
        description=el.get("description", ""),
        step_multiples=tuple(multiples),
        roles=tuple((r.get("name", ""), r.get("variable", "")) for r in el.findall(_Q["ehss"]("Role"))),
    )


_OMS = f"{{{NS_OMS}}}"


def _where(el: etree._Element) -> str:
    return f"{SSD_NAME} line {el.sourceline}"


def _vendor_annotations(system: etree._Element, root: etree._Element) -> tuple[Optional[float], list[str]]:
    """The communication step of OMSimulator's system annotation (``oms:FixedStepMaster
    stepSize``), and a note for every annotation, or part of one, that is ignored."""
    step: Optional[float] = None
    notes: list[str] = []
    for ann in root.iter(_Q["ssc"]("Annotation")):
        kind = ann.get("type")
        owner_el = ann.getparent().getparent()  # ssc:Annotation in ssd:Annotations in its owner
        if kind == ANNOTATION_TYPE and etree.QName(owner_el).localname == "DefaultExperiment":
            continue
        if kind != OMS_ANNOTATION_TYPE or owner_el is not system:
            owner = etree.QName(owner_el).localname
            notes.append(f"{_where(ann)}: annotation of type {kind!r} on {owner} ignored")
            continue
        for child in ann.iter():
            if not isinstance(child.tag, str) or not child.tag.startswith(_OMS):
                continue
            local = child.tag[len(_OMS):]
            if local in ("Annotations", "SimulationInformation"):
                continue
            if local == "FixedStepMaster" and child.get("stepSize") is not None:
                try:
                    value = float(child.get("stepSize"))
                except ValueError:
                    value = math.nan
                if math.isfinite(value) and value > 0:
                    step = value
                    continue
            notes.append(f"{_where(child)}: OMSimulator annotation oms:{local} ignored")
    return step, notes


def _read_units(root: etree._Element) -> dict[str, SspUnit]:
    units: dict[str, SspUnit] = {}
    block = root.find(_Q["ssd"]("Units"))
    if block is None:
        return units
    for u in block.findall(_Q["ssc"]("Unit")):
        b = u.find(_Q["ssc"]("BaseUnit"))
        units[u.get("name")] = SspUnit(
            u.get("name"), tuple(int(b.get(k, "0")) for k in _BASE_UNITS),
            float(b.get("factor", "1")), float(b.get("offset", "0")))
    return units


def _conversion(archive: Path, where: str, src: SspConnector, dst: SspConnector,
                units: Mapping[str, SspUnit]) -> tuple[float, float]:
    """factor, offset converting a value in ``src.unit`` to ``dst.unit`` (SSP unit conversion)."""
    a, b = units.get(src.unit or ""), units.get(dst.unit or "")
    if a is None or b is None:
        raise SspFormatError(archive, where, f"units differ ({src.unit} -> {dst.unit}) and are not both "
                             "defined in ssd:Units: add an ssc:LinearTransformation or suppressUnitConversion")
    if a.exponents != b.exponents:
        raise SspFormatError(archive, where, f"incompatible units {src.unit} -> {dst.unit}")
    return conversion(a, b)


def read_ssd(archive: Path, files: Mapping[str, bytes], extracted: Optional[Path]) -> SspSystem:
    """Check and interpret ``SystemStructure.ssd`` (``files``: entry -> bytes)."""
    names = set(files)
    if SSD_NAME not in files:
        raise SspFormatError(archive, SSD_NAME, "missing: an SSP archive must hold SystemStructure.ssd")
    root = _parse_xml(archive, SSD_NAME, files[SSD_NAME], "ssd")
    system = root.find(_Q["ssd"]("System"))
    entry = SSD_NAME
    units = _read_units(root)
    components: list[SspComponent] = []
    elements = system.find(_Q["ssd"]("Elements"))
    for el in (elements if elements is not None else []):
        if not isinstance(el.tag, str):
            continue
        kind = etree.QName(el).localname
        if kind != "Component":
            raise SspFormatError(archive, entry, f"line {el.sourceline}: {kind} elements (nested systems, "
                                 "signal dictionaries) are not supported")
        name = el.get("name")
        if el.get("type", FMU_MIME) != FMU_MIME:
            raise SspFormatError(archive, entry, f"line {el.sourceline}: component {name!r} has type "
                                 f"{el.get('type')!r}; only FMUs ({FMU_MIME}) are supported")
        if el.get("implementation", "any") == "ModelExchange":
            raise SspFormatError(archive, entry, f"line {el.sourceline}: component {name!r}: "
                                 "implementation='ModelExchange' is not supported (co-simulation only)")
        if not name.isidentifier():
            raise SspFormatError(archive, entry, f"line {el.sourceline}: component name {name!r} "
                                 "must be an identifier (letters, digits, _) for ehss-fmi")
        if any(c.name == name for c in components):
            raise SspFormatError(archive, entry, f"line {el.sourceline}: component {name!r} defined twice")
        source = _resolve_entry(archive, f"{entry} line {el.sourceline} (component {name!r})", el.get("source", ""), names)
        connectors = []
        block = el.find(_Q["ssd"]("Connectors"))
        for con in (block.findall(_Q["ssd"]("Connector")) if block is not None else []):
            typed = next((c for c in con if isinstance(c.tag, str) and etree.QName(c).namespace == NS_SSC
                          and etree.QName(c).localname in _TYPE_TAGS), None)
            ctype = etree.QName(typed).localname if typed is not None else "Real"
            unit = typed.get("unit") if typed is not None else None
            connectors.append(SspConnector(con.get("name"), con.get("kind"), ctype, unit))
        step_multiple = 1
        params = _bindings(archive, entry, el, files, names)
        components.append(SspComponent(name, source, (extracted / source) if extracted else None,
                                       tuple(connectors), params, step_multiple))
    if not components:
        raise SspFormatError(archive, entry, "the system has no components")
    by_name = {c.name: c for c in components}
    sys_params = _bindings(archive, entry, system, files, names)
    for qualified, value in sys_params.items():
        comp_name, dot, var = qualified.partition(".")
        if not dot or comp_name not in by_name:
            raise SspFormatError(archive, entry, f"system parameter {qualified!r} names no component")
        comp = by_name[comp_name]
        merged = dict(comp.parameters)
        merged[var] = value
        by_name[comp_name] = SspComponent(comp.name, comp.source, comp.fmu, comp.connectors, merged, comp.step_multiple)
    settings = _read_settings(archive, entry, root.find(_Q["ssd"]("DefaultExperiment")))
    for comp_name, multiple in settings.step_multiples:
        comp = by_name.get(comp_name)
        if comp is None:
            raise SspFormatError(archive, entry, f"{ANNOTATION_TYPE} annotation: stepMultiple of "
                                 f"{comp_name!r}, which is no component")
        by_name[comp_name] = SspComponent(comp.name, comp.source, comp.fmu, comp.connectors,
                                          comp.parameters, multiple)
    components = [by_name[c.name] for c in components]

    connections: list[SspConnection] = []
    block = system.find(_Q["ssd"]("Connections"))
    for i, c in enumerate(block.findall(_Q["ssd"]("Connection")) if block is not None else []):
        where = f"{entry} line {c.sourceline} (connection {i})"
        ends = []
        for side in ("start", "end"):
            elem, conn_name = c.get(f"{side}Element"), c.get(f"{side}Connector")
            if elem is None:
                raise SspFormatError(archive, where, f"connections to system connectors "
                                     f"({side}Connector={conn_name!r} without {side}Element) are not supported")
            comp = by_name.get(elem)
            if comp is None:
                raise SspFormatError(archive, where, f"{side}Element {elem!r}: unknown component")
            con = comp.connector(conn_name)
            if con is None:
                raise SspFormatError(archive, where, f"{side}Connector {conn_name!r}: component {elem!r} "
                                     "has no such connector")
            ends.append((VariableRef(elem, conn_name), con))
        (a, ca), (b, cb) = ends
        if ca.kind == "input" and cb.kind == "output":
            (a, ca), (b, cb) = (b, cb), (a, ca)
        if ca.kind != "output" or cb.kind != "input":
            raise SspFormatError(archive, where, f"connects {a} ({ca.kind}) to {b} ({cb.kind}); "
                                 "need an output and an input")
        factor, offset = 1.0, 0.0
        lt = c.find(_Q["ssc"]("LinearTransformation"))
        other = [t for t in c if isinstance(t.tag, str) and etree.QName(t).localname.endswith("MappingTransformation")]
        if other:
            raise SspFormatError(archive, where, f"{etree.QName(other[0]).localname} is not supported")
        if lt is not None:
            factor = _float(archive, entry, lt, "factor")
            offset = _float(archive, entry, lt, "offset")
            factor = 1.0 if factor is None else factor
            offset = 0.0 if offset is None else offset
        elif (ca.unit and cb.unit and ca.unit != cb.unit
              and c.get("suppressUnitConversion", "false") not in ("true", "1")):
            factor, offset = _conversion(archive, where, ca, cb, units)
        if any(x.target == b for x in connections):
            raise SspFormatError(archive, where, f"{b} is driven by two connections")
        connections.append(SspConnection(a, b, factor, offset))

    de = root.find(_Q["ssd"]("DefaultExperiment"))
    start = _float(archive, entry, de, "startTime") if de is not None else None
    stop = _float(archive, entry, de, "stopTime") if de is not None else None
    vendor_step, notes = _vendor_annotations(system, root)
    return SspSystem(archive, root.get("name"), tuple(components), tuple(connections), start, stop,
                     settings, units, vendor_step, tuple(notes))


@contextlib.contextmanager
def open_ssp(path: PathLike, *, max_bytes: int = DEFAULT_MAX_BYTES) -> Iterator[SspSystem]:
    """Check, extract (into a temporary folder, removed on exit) and read an SSP archive.

    Raises :class:`UnsafeArchiveError` or :class:`SspFormatError` (naming the archive and
    the entry) before anything is written when the archive is unsafe or malformed.
    """
    archive = Path(path)
    if not archive.is_file():
        raise SspFormatError(archive, None, "no such file")
    try:
        zf = zipfile.ZipFile(archive)
    except zipfile.BadZipFile as exc:
        raise SspFormatError(archive, None, f"not an SSP archive (not a zip file: {exc})") from exc
    with zf, temporary_directory(prefix="ehss_ssp_") as tmp:
        names = check_entries(archive, zf, max_bytes)
        small = {n: zf.read(n) for n in names if n.endswith((".ssd", ".ssv"))}
        files = {n: small.get(n, b"") for n in names if not n.endswith("/")}
        read_ssd(archive, files, None)  # everything checked before anything is written
        _extract(archive, zf, names, Path(tmp))
        system = read_ssd(archive, files, Path(tmp).resolve())
        for comp in system.components:
            try:
                describe_fmu(comp.fmu)
            except FmuLoadError as exc:
                raise SspFormatError(archive, comp.source, f"component {comp.name!r}: {exc.reason}") from exc
        for note in system.notes:
            _LOG.warning("%s: %s", archive, note)
        yield system
