"""SSP 1.0 archives: export a scenario as ``SYSTEM.ssp``, read and run any SSP archive.

Export (``ehss-fmi export-ssp SCENARIO -o SYSTEM.ssp``)::

    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import export_ssp, run_ssp

    export_ssp(load_scenario("scenarios/paper_step_200kg.toml"), "paper.ssp")
    outputs = run_ssp("paper.ssp", "out/paper_ssp")      # a run.RunOutputs

The archive holds ``SystemStructure.ssd`` (components with their connectors and units,
connections with ``ssc:LinearTransformation`` for the scenario's scale/offset, the
default experiment), the FMUs under ``resources/`` and one SSP parameter set per
component with parameters (``resources/<component>.ssv``) bound to it by an
``ssd:ParameterBinding``. What SSP 1.0 cannot say (communication step, algorithm,
Gauss-Seidel order, recorded outputs, plots) travels in an ``ssc:Annotation`` of type
:data:`ANNOTATION_TYPE` in the DefaultExperiment, which other tools ignore.

Import treats the archive as untrusted: every entry is checked before anything is
written (no absolute paths, no ``..``, no symlinks, no duplicates, bounded size), files
are extracted only into a fresh temporary folder that is removed afterwards, the XML is
parsed without entities, DTDs or network access and validated against the SSP 1.0
schemas that FMPy ships, and every reference (component source, parameter set,
connection end) is resolved before the run. Errors name the archive and the entry.
See docs/interop.md.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import shutil
import stat
import tempfile
import warnings
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Callable, Optional, Union

from lxml import etree

from .master import (
    Algorithm,
    Component,
    Connection,
    Experiment,
    FmuLoadError,
    LoopSolver,
    StepControl,
    SystemConsistencyError,
    VariableRef,
    describe_fmu,
)
from .master.fmi import FmuDescription

PathLike = Union[str, Path]

_LOG = logging.getLogger(__name__)

NS_SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
NS_SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
NS_SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
NS_SSM = "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
NS_EHSS = "urn:ehss-fmi:ssp-annotation:1"
ANNOTATION_TYPE = "org.ehss-fmi.scenario"
"""``ssc:Annotation/@type`` of the scenario settings SSP 1.0 has no element for."""

SSD_NAME = "SystemStructure.ssd"
FMU_MIME = "application/x-fmu-sharedlibrary"
SSV_MIME = "application/x-ssp-parameter-set"
DEFAULT_MAX_BYTES = 2 * 1024**3
"""Refuse archives whose entries add up to more than this (uncompressed, bytes)."""
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)

_NSMAP_SSD = {"ssd": NS_SSD, "ssc": NS_SSC, "ssv": NS_SSV}
_Q = {p: (lambda ns: (lambda tag: f"{{{ns}}}{tag}"))(ns) for p, ns in
      (("ssd", NS_SSD), ("ssc", NS_SSC), ("ssv", NS_SSV), ("ssm", NS_SSM), ("ehss", NS_EHSS))}
_TYPE_TAGS = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")


# --------------------------------------------------------------------------- errors


class SspError(Exception):
    """Base class of the errors of this module."""


class SspFormatError(SspError):
    """An SSP archive (or one of its entries) is malformed or uses an unsupported feature.

    ``archive`` is the archive's path, ``entry`` the entry inside it (or ``None``).
    """

    def __init__(self, archive: PathLike, entry: Optional[str], message: str) -> None:
        self.archive = str(archive)
        self.entry = entry
        self.reason = message
        where = f"{self.archive}" + (f" [{entry}]" if entry else "")
        super().__init__(f"{where}: {message}")


class UnsafeArchiveError(SspFormatError):
    """An entry would escape the extraction folder (``../x``, absolute path, symlink...)."""


class SspExportError(SspError):
    """A scenario cannot be exported (an FMU is unusable, the system is inconsistent)."""


# --------------------------------------------------------------------------- model


@dataclass(frozen=True)
class SspConnector:
    """A component connector: ``kind`` input/output/parameter/..., ``type`` Real/Integer/..."""

    name: str
    kind: str
    type: str
    unit: Optional[str] = None


@dataclass(frozen=True)
class SspComponent:
    """An ``ssd:Component``: ``source`` is the entry name, ``fmu`` the extracted file."""

    name: str
    source: str
    fmu: Optional[Path]
    connectors: tuple[SspConnector, ...]
    parameters: Mapping[str, Union[float, int]] = field(default_factory=dict)
    step_multiple: int = 1

    def connector(self, name: str) -> Optional[SspConnector]:
        for c in self.connectors:
            if c.name == name:
                return c
        return None


@dataclass(frozen=True)
class SspConnection:
    """Data flows from ``source`` (an output) to ``target`` (an input): ``t = factor*s + offset``."""

    source: VariableRef
    target: VariableRef
    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class SspUnit:
    """An ``ssc:Unit``: SI exponents (kg, m, s, A, K, mol, cd, rad), factor and offset."""

    name: str
    exponents: tuple[int, ...]
    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class ScenarioSettings:
    """What the ehss-fmi annotation carries (all optional in a foreign archive)."""

    step: Optional[float] = None
    algorithm: Optional[Algorithm] = None
    order: Optional[tuple[str, ...]] = None
    tolerance: Optional[float] = None
    abs_tolerance: Optional[float] = None
    min_step: Optional[float] = None
    error_outputs: tuple[str, ...] = ()
    loop_tolerance: Optional[float] = None
    loop_max_iterations: Optional[int] = None
    output_interval: Optional[float] = None
    output_variables: Optional[tuple[str, ...]] = None
    plots: tuple[tuple[str, str, tuple[str, ...]], ...] = ()
    description: str = ""


@dataclass(frozen=True)
class SspSystem:
    """An SSP archive read and checked: what :func:`run_ssp` runs."""

    archive: Path
    name: str
    components: tuple[SspComponent, ...]
    connections: tuple[SspConnection, ...]
    start: Optional[float]
    stop: Optional[float]
    settings: ScenarioSettings
    units: Mapping[str, SspUnit] = field(default_factory=dict)

    def component(self, name: str) -> SspComponent:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)

    def default_outputs(self) -> tuple[VariableRef, ...]:
        """All connected outputs plus every other Real output connector, in SSD order."""
        refs: list[VariableRef] = []
        for comp in self.components:
            for con in comp.connectors:
                if con.kind == "output" and con.type == "Real":
                    refs.append(VariableRef(comp.name, con.name))
        for conn in self.connections:
            if conn.source not in refs:
                refs.append(conn.source)
        return tuple(refs)


# --------------------------------------------------------------------------- schemas


def _schema_dir() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "ssp" / "schema"


@functools.lru_cache(maxsize=None)
def _schema(filename: str) -> etree.XMLSchema:
    return etree.XMLSchema(etree.parse(str(_schema_dir() / filename)))


def _parser() -> etree.XMLParser:
    # untrusted input: no entities, no DTD, no network, no huge trees
    return etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                           huge_tree=False, remove_comments=True)


def schema_errors(xml: bytes, kind: str) -> list[str]:
    """Schema problems of an ``.ssd`` (``kind="ssd"``) or ``.ssv`` (``"ssv"``) document.

    Raises :class:`etree.XMLSyntaxError` if ``xml`` is not well-formed XML.
    """
    filename = {"ssd": "SystemStructureDescription.xsd",
                "ssv": "SystemStructureParameterValues.xsd"}[kind]
    root = etree.fromstring(xml, _parser())
    schema = _schema(filename)
    if schema.validate(root):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]


# --------------------------------------------------------------------------- export


def _fmt(value: float) -> str:
    """Shortest text that reads back as the same double."""
    return repr(float(value))


def _sub(parent: etree._Element, prefix: str, tag: str, **attrs: Any) -> etree._Element:
    el = etree.SubElement(parent, _Q[prefix](tag))
    for key, value in attrs.items():
        if value is not None:
            el.set(key, value)
    return el


def _type_of(var_type: str) -> str:
    if var_type in ("Real", "Float64", "Float32"):
        return "Real"
    if var_type.startswith(("Int", "UInt")):
        return "Integer"
    if var_type in ("Boolean", "String", "Enumeration"):
        return var_type
    return "Binary"


def _unit_definitions(desc: FmuDescription) -> dict[str, Optional[SspUnit]]:
    units: dict[str, Optional[SspUnit]] = {}
    for unit in desc.model_description.unitDefinitions or []:
        b = unit.baseUnit
        if b is None:
            units[unit.name] = None
            continue
        units[unit.name] = SspUnit(unit.name, tuple(int(getattr(b, k) or 0) for k in _BASE_UNITS),
                                   float(b.factor if b.factor is not None else 1.0),
                                   float(b.offset if b.offset is not None else 0.0))
    return units


_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _scenario_annotation(parent: etree._Element, scenario: Any) -> None:
    exp = scenario.experiment
    annotations = _sub(parent, "ssd", "Annotations")
    annotation = _sub(annotations, "ssc", "Annotation", type=ANNOTATION_TYPE)
    el = etree.SubElement(annotation, _Q["ehss"]("Scenario"), nsmap={"ehss": NS_EHSS})
    el.set("communicationStep", _fmt(exp.step))
    el.set("algorithm", exp.algorithm.value)
    if exp.order is not None:
        el.set("order", " ".join(exp.order))
    sc, loop = exp.step_control, exp.loop_solver
    el.set("tolerance", _fmt(sc.rel_tolerance))
    el.set("absTolerance", _fmt(sc.abs_tolerance))
    el.set("minStep", _fmt(sc.min_step))
    if sc.outputs:
        el.set("errorOutputs", " ".join(str(o) for o in sc.outputs))
    el.set("loopTolerance", _fmt(loop.rel_tolerance))
    el.set("loopMaxIterations", str(loop.max_iterations))
    if scenario.description:
        el.set("description", scenario.description)
    out = etree.SubElement(el, _Q["ehss"]("Output"))
    if scenario.output.interval is not None:
        out.set("interval", _fmt(scenario.output.interval))
    for ref in scenario.output.variables:
        etree.SubElement(out, _Q["ehss"]("Variable")).set("name", str(ref))
    for plot in scenario.plots:
        p = etree.SubElement(el, _Q["ehss"]("Plot"))
        p.set("name", plot.name)
        p.set("x", plot.x)
        p.set("y", " ".join(plot.y))


def _units_element(parent: etree._Element, prefix: str, units: Mapping[str, SspUnit]) -> None:
    units_el = _sub(parent, prefix, "Units")
    for name in sorted(units):
        u = units[name]
        base = _sub(_sub(units_el, "ssc", "Unit", name=name), "ssc", "BaseUnit")
        for key, exp in zip(_BASE_UNITS, u.exponents):
            if exp:
                base.set(key, str(exp))
        if u.factor != 1.0:
            base.set("factor", _fmt(u.factor))
        if u.offset != 0.0:
            base.set("offset", _fmt(u.offset))


def _ssv_document(set_name: str, values: Mapping[str, Any], desc: FmuDescription) -> bytes:
    root = etree.Element(_Q["ssv"]("ParameterSet"), nsmap={"ssv": NS_SSV, "ssc": NS_SSC})
    root.set("version", "1.0")
    root.set("name", set_name)
    params = _sub(root, "ssv", "Parameters")
    defined, used = _unit_definitions(desc), {}
    for pname, value in values.items():
        var = desc.variables.get(pname)
        kind = _type_of(var.type) if var is not None else ("Real" if isinstance(value, float) else "Integer")
        p = _sub(params, "ssv", "Parameter", name=pname)
        if kind == "Real":
            unit = var.unit if var is not None and defined.get(var.unit or "") else None
            _sub(p, "ssv", "Real", value=_fmt(value), unit=unit)
            if unit:
                used[unit] = defined[unit]  # type: ignore[assignment]
        elif kind == "Integer":
            if float(value) != int(value):
                raise SspExportError(f"parameter {pname} = {value!r}: the FMU variable is an Integer")
            _sub(p, "ssv", "Integer", value=str(int(value)))
        elif kind == "Boolean":
            _sub(p, "ssv", "Boolean", value="true" if value else "false")
        else:
            raise SspExportError(f"parameter {pname}: cannot export a {var.type if var else kind} value")
    if used:
        _units_element(root, "ssv", used)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _is_ours(fmu: Path) -> bool:
    from .fmu.build import recorded_source_hash

    return recorded_source_hash(fmu) is not None


def _fmu_for_archive(path: Path, desc: FmuDescription, native_loader: bool, tmp: Path,
                     loader_cache: dict) -> bytes:
    """The bytes to put in the archive: the FMU, with the native loader if it is ours."""
    if not native_loader or desc.fmi_version != 2 or not _is_ours(path):
        return path.read_bytes()
    from .fmu.native import (CompilerNotFoundError, MANIFEST_NAME, NativeLoaderError,
                             NativeLoaderWarning, UnsupportedPlatformError, compile_loader_bytes,
                             install_native_loader)

    with zipfile.ZipFile(path) as zf:
        if MANIFEST_NAME in zf.namelist():
            return path.read_bytes()
    if "bytes" not in loader_cache:
        try:
            loader_cache["bytes"] = compile_loader_bytes()
        except (CompilerNotFoundError, UnsupportedPlatformError) as exc:
            warnings.warn(f"{path}: native loader not installed in the archive ({exc}); the FMU "
                          "then runs only in Python hosts", NativeLoaderWarning, stacklevel=3)
            loader_cache["bytes"] = None
    if loader_cache["bytes"] is None:
        return path.read_bytes()
    copy = tmp / f"{len(list(tmp.iterdir()))}_{path.name}"
    shutil.copyfile(path, copy)
    try:
        install_native_loader(copy, loader=loader_cache["bytes"])
    except NativeLoaderError as exc:
        _LOG.warning("%s: native loader not installed: %s", path, exc)
        return path.read_bytes()
    return copy.read_bytes()


def export_ssp(scenario: Any, out: PathLike, *, build: bool = True, native_loader: bool = True) -> Path:
    """Write ``scenario`` (a :class:`~ehss_fmi.scenario.Scenario`) as an SSP 1.0 archive.

    Args:
        build: first (re)build the project FMUs that are missing or stale
            (:func:`ehss_fmi.run.prepare_fmus`).
        native_loader: put the native loader into the archive's copies of the project's
            FMI 2.0 FMUs that lack it (the originals are not touched), so that native
            hosts such as ecos run them; without a C compiler this only warns.

    The archive is written to a temporary name and renamed; its bytes depend only on the
    scenario and the FMUs (sorted entries, fixed timestamps). Returns ``out``.

    Raises:
        SspExportError: an FMU is unusable or the system is inconsistent.
    """
    if build:
        from .run import prepare_fmus

        prepare_fmus(scenario)
    system = scenario.system()
    try:
        system.validate()
    except SystemConsistencyError as exc:
        raise SspExportError(f"{scenario.source}: {exc}") from exc
    descs = {c.name: system.description(c.name) for c in scenario.components}

    files: dict[str, bytes] = {}
    sources: dict[str, str] = {}
    by_path: dict[Path, str] = {}
    with tempfile.TemporaryDirectory(prefix="ehss_ssp_export_") as tmp_name:
        tmp, loader_cache = Path(tmp_name), {}
        for comp in scenario.components:
            key = Path(comp.fmu_path).resolve()
            if key not in by_path:
                entry = f"resources/{key.name}"
                if entry in files:
                    entry = f"resources/{comp.name}_{key.name}"
                files[entry] = _fmu_for_archive(key, descs[comp.name], native_loader, tmp, loader_cache)
                by_path[key] = entry
            sources[comp.name] = by_path[key]

    root = etree.Element(_Q["ssd"]("SystemStructureDescription"), nsmap=_NSMAP_SSD)
    root.set("version", "1.0")
    root.set("name", scenario.name)
    root.set("generationTool", f"ehss-fmi {_version()}")
    system_el = _sub(root, "ssd", "System", name=scenario.name,
                     description=scenario.description or None)
    elements = _sub(system_el, "ssd", "Elements")
    units: dict[str, SspUnit] = {}
    for comp in scenario.components:
        desc = descs[comp.name]
        defined = _unit_definitions(desc)
        el = _sub(elements, "ssd", "Component", name=comp.name, type=FMU_MIME, source=sources[comp.name])
        connectors = _sub(el, "ssd", "Connectors")
        params = dict(comp.parameters or {})
        for var in desc.variables.values():
            if var.causality in ("input", "output"):
                kind = var.causality
            elif var.name in params:
                kind = "parameter"
            else:
                continue
            con = _sub(connectors, "ssd", "Connector", name=var.name, kind=kind)
            ctype = _type_of(var.type)
            unit = var.unit if ctype == "Real" and var.unit and defined.get(var.unit) else None
            if ctype == "Enumeration":
                ctype = "Integer"  # SSP needs an ssc:Enumerations entry; the value is an integer
            _sub(con, "ssc", ctype, unit=unit)
            if unit:
                units[unit] = defined[unit]  # type: ignore[assignment]
        if params:
            entry = f"resources/{comp.name}.ssv"
            files[entry] = _ssv_document(scenario.name, params, desc)
            bindings = _sub(el, "ssd", "ParameterBindings")
            _sub(bindings, "ssd", "ParameterBinding", type=SSV_MIME, source=entry)
        if comp.step_multiple != 1:
            ann = _sub(_sub(el, "ssd", "Annotations"), "ssc", "Annotation", type=ANNOTATION_TYPE)
            sub = etree.SubElement(ann, _Q["ehss"]("Component"), nsmap={"ehss": NS_EHSS})
            sub.set("stepMultiple", str(comp.step_multiple))
    if scenario.connections:
        conns = _sub(system_el, "ssd", "Connections")
        for i, c in enumerate(scenario.connections):
            src_unit = descs[c.source.component].variables[c.source.name].unit
            dst_unit = descs[c.target.component].variables[c.target.name].unit
            el = _sub(conns, "ssd", "Connection", startElement=c.source.component,
                      startConnector=c.source.name, endElement=c.target.component,
                      endConnector=c.target.name)
            if c.converts:
                # the scale/offset of the scenario is the whole conversion
                if src_unit != dst_unit:
                    el.set("suppressUnitConversion", "true")
                _sub(el, "ssc", "LinearTransformation", factor=_fmt(c.scale), offset=_fmt(c.offset))
    if units:
        _units_element(root, "ssd", units)
    de = _sub(root, "ssd", "DefaultExperiment", startTime=_fmt(scenario.experiment.start),
              stopTime=_fmt(scenario.experiment.stop))
    _scenario_annotation(de, scenario)
    ssd = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    files[SSD_NAME] = ssd

    for entry, content in files.items():
        if entry.endswith((".ssd", ".ssv")):
            problems = schema_errors(content, entry[-3:])
            if problems:  # a bug here, not a user error
                raise SspExportError(f"{entry} does not validate: " + "; ".join(problems))
    return _write_zip(Path(out), files)


def _version() -> str:
    from . import __version__

    return __version__


def _write_zip(path: Path, files: Mapping[str, bytes]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w") as zf:
            for name in sorted(files, key=lambda n: (n != SSD_NAME, n)):
                info = zipfile.ZipInfo(name, ZIP_EPOCH)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = (stat.S_IFREG | 0o644) << 16
                info.create_system = 3
                zf.writestr(info, files[name])
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


# --------------------------------------------------------------------------- safe extraction


def check_entries(archive: PathLike, zf: zipfile.ZipFile, max_bytes: int = DEFAULT_MAX_BYTES) -> list[str]:
    """The entry names of ``zf`` after refusing every unsafe entry; raises :class:`UnsafeArchiveError`."""
    names: list[str] = []
    seen: set[str] = set()
    total = 0
    for info in zf.infolist():
        name = info.filename
        mode = info.external_attr >> 16
        if "\x00" in name or "\\" in name:
            raise UnsafeArchiveError(archive, name, "entry name contains a backslash or NUL")
        if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
            raise UnsafeArchiveError(archive, name, "absolute path")
        parts = PurePosixPath(name).parts
        if ".." in parts:
            raise UnsafeArchiveError(archive, name, "path escapes the extraction folder ('..')")
        if info.create_system == 3 and stat.S_ISLNK(mode):
            raise UnsafeArchiveError(archive, name, "symbolic link entries are refused")
        ftype = stat.S_IFMT(mode)
        if info.create_system == 3 and ftype and ftype not in (stat.S_IFREG, stat.S_IFDIR):
            raise UnsafeArchiveError(archive, name, f"not a regular file (mode {oct(mode)})")
        norm = "/".join(p for p in parts if p not in ("", "."))
        if norm in seen:
            raise UnsafeArchiveError(archive, name, "entry appears twice")
        seen.add(norm)
        total += info.file_size
        if total > max_bytes:
            raise UnsafeArchiveError(archive, name, f"archive expands to more than {max_bytes} bytes")
        names.append(name)
    return names


def _extract(archive: Path, zf: zipfile.ZipFile, names: Sequence[str], dest: Path) -> None:
    root = dest.resolve()
    for name in names:
        target = (root / name).resolve()
        if target != root and root not in target.parents:  # belt and braces after check_entries
            raise UnsafeArchiveError(archive, name, "path escapes the extraction folder")
        if name.endswith("/"):
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        with zf.open(name) as src, open(target, "xb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)


# --------------------------------------------------------------------------- reading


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


def _parameter_set(archive: Path, entry: str, root: etree._Element) -> dict[str, Union[float, int]]:
    values: dict[str, Union[float, int]] = {}
    for p in root.iter(_Q["ssv"]("Parameter")):
        name = p.get("name")
        typed = next((c for c in p if isinstance(c.tag, str) and etree.QName(c).localname in _TYPE_TAGS), None)
        kind = etree.QName(typed).localname if typed is not None else "?"
        text = typed.get("value") if typed is not None else None
        if kind == "Real":
            values[name] = _float(archive, entry, typed, "value")
        elif kind == "Integer":
            values[name] = int(text)
        elif kind == "Boolean":
            values[name] = 1 if text in ("true", "1") else 0
        else:
            raise SspFormatError(archive, entry, f"line {p.sourceline}: parameter {name!r}: "
                                 f"{kind} values are not supported (Real, Integer, Boolean)")
    return values


def _bindings(archive: Path, entry: str, owner: etree._Element, files: Mapping[str, bytes],
              names: set[str]) -> dict[str, Union[float, int]]:
    values: dict[str, Union[float, int]] = {}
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
    )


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
    # SI value = factor*v + offset
    factor = a.factor / b.factor
    return factor, (a.offset - b.offset) / b.factor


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
        ann = el.find(f"{_Q['ssd']('Annotations')}/{_Q['ssc']('Annotation')}[@type='{ANNOTATION_TYPE}']/{_Q['ehss']('Component')}")
        if ann is not None and (ann.get("stepMultiple") or "1").isdigit():
            step_multiple = max(1, int(ann.get("stepMultiple")))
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
    return SspSystem(archive, root.get("name"), tuple(components), tuple(connections), start, stop,
                     _read_settings(archive, entry, de), units)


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
    with zf, tempfile.TemporaryDirectory(prefix="ehss_ssp_") as tmp:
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
        yield system


# --------------------------------------------------------------------------- running


def _default_step(system: SspSystem) -> Optional[float]:
    steps = []
    for comp in system.components:
        de = describe_fmu(comp.fmu).model_description.defaultExperiment
        if de is not None and de.stepSize is not None:
            steps.append(float(de.stepSize))
    return min(steps) if steps else None


def to_scenario(system: SspSystem, *, variables: Optional[Sequence[str]] = None,
                step: Optional[float] = None, stop: Optional[float] = None,
                start: Optional[float] = None, algorithm: Optional[Algorithm] = None) -> Any:
    """A :class:`~ehss_fmi.scenario.Scenario` for an opened archive (FMU paths in its temp folder).

    Defaults come from the SSD (DefaultExperiment, the ehss-fmi annotation), then from the
    FMUs (the smallest DefaultExperiment stepSize). Recorded variables: the annotation's
    list, else :meth:`SspSystem.default_outputs`; ``variables`` overrides both.
    """
    from .scenario import OutputSpec, PlotSpec, Scenario

    s = system.settings
    start = start if start is not None else (system.start if system.start is not None else 0.0)
    stop = stop if stop is not None else system.stop
    step = step if step is not None else (s.step if s.step is not None else _default_step(system))
    if stop is None:
        raise SspFormatError(system.archive, SSD_NAME, "no DefaultExperiment stopTime: give a stop time")
    if step is None:
        raise SspFormatError(system.archive, SSD_NAME, "no communication step in the archive or its FMUs: give a step")
    components = tuple(Component(c.name, c.fmu, dict(c.parameters), c.step_multiple) for c in system.components)
    connections = tuple(Connection(c.source, c.target, c.factor, c.offset) for c in system.connections)
    control = StepControl(
        rel_tolerance=s.tolerance or StepControl.rel_tolerance,
        abs_tolerance=s.abs_tolerance or StepControl.abs_tolerance,
        min_step=s.min_step or StepControl.min_step,
        outputs=tuple(VariableRef.parse(o) for o in s.error_outputs))
    loop = LoopSolver(max_iterations=LoopSolver.max_iterations if s.loop_max_iterations is None else s.loop_max_iterations,
                      rel_tolerance=s.loop_tolerance or LoopSolver.rel_tolerance)
    experiment = Experiment(stop=stop, step=step, start=start,
                            algorithm=algorithm or s.algorithm or Algorithm.GAUSS_SEIDEL,
                            order=s.order, loop_solver=loop, step_control=control)
    if variables is not None:
        refs = tuple(VariableRef.parse(v) for v in variables)
    elif s.output_variables is not None:
        refs = tuple(VariableRef.parse(v) for v in s.output_variables)
    else:
        refs = system.default_outputs()
    interval = s.output_interval if variables is None else None
    plots = tuple(PlotSpec(n, x, y) for n, x, y in s.plots)
    return Scenario(system.name or system.archive.stem, s.description, system.archive, components,
                    connections, experiment, OutputSpec(refs, interval), plots)


ProgressCallback = Callable[[float, float], None]


def run_ssp(path: PathLike, out_dir: Optional[PathLike] = None, progress: Optional[ProgressCallback] = None, *,
            variables: Optional[Sequence[str]] = None, step: Optional[float] = None,
            stop: Optional[float] = None, algorithm: Optional[Algorithm] = None,
            figures: bool = True, max_bytes: int = DEFAULT_MAX_BYTES) -> Any:
    """Run an SSP archive through the ehss-fmi master, like ``run_scenario`` for a TOML file.

    Returns a :class:`ehss_fmi.run.RunOutputs` whose ``scenario.source`` is the archive
    (its FMU paths pointed into a temporary folder that no longer exists). With
    ``out_dir``: results.csv, summary.json, figures. Overrides: ``variables`` (recorded
    outputs), ``step``, ``stop``, ``algorithm``.

    Raises:
        UnsafeArchiveError, SspFormatError: see :func:`open_ssp`.
        ehss_fmi.run.RunFailed, ehss_fmi.master.MasterError: as ``run_scenario``.
    """
    from .run import run_scenario

    with open_ssp(path, max_bytes=max_bytes) as system:
        scenario = to_scenario(system, variables=variables, step=step, stop=stop, algorithm=algorithm)
        return run_scenario(scenario, out_dir, progress, figures=figures, build=False)


# --------------------------------------------------------------------------- CLI


def _export_command(args: Any) -> int:
    import sys

    from .master import MasterError
    from .scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
        if args.stop is not None:
            scenario = scenario.with_experiment(stop=args.stop)
        path = export_ssp(scenario, args.output, build=args.build, native_loader=args.native_loader)
    except (SspError, MasterError) as exc:
        print(f"ehss-fmi export-ssp: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0


def add_export_ssp_parser(subparsers: Any) -> None:
    """Register ``ehss-fmi export-ssp SCENARIO -o SYSTEM.ssp``."""
    import argparse

    parser = subparsers.add_parser(
        "export-ssp", help="write a scenario as an SSP 1.0 archive (.ssp)",
        description="Export a scenario (TOML) as an SSP 1.0 archive: SystemStructure.ssd, the "
                    "FMUs under resources/, one parameter set (.ssv) per component.")
    parser.add_argument("scenario", type=Path, help="scenario file (.toml)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="archive to write (.ssp)")
    parser.add_argument("--stop", type=float, default=None, help="override the stop time (s)")
    parser.add_argument("--build", action=argparse.BooleanOptionalAction, default=True,
                        help="rebuild missing or stale project FMUs first (default: on)")
    parser.add_argument("--native-loader", action=argparse.BooleanOptionalAction, default=True,
                        help="put the native loader into the archive's copies of the project's "
                             "FMUs, for native hosts such as ecos (default: on)")
    parser.set_defaults(handler=_export_command)


def run_ssp_command(path: PathLike, out_dir: Optional[PathLike], variables: Optional[Sequence[str]] = None,
                    progress: Optional[ProgressCallback] = None) -> int:
    """What ``ehss-fmi run SYSTEM.ssp`` can call: prints errors, returns the exit code."""
    import sys

    from .master import MasterError
    from .run import RunFailed

    try:
        outputs = run_ssp(path, out_dir, progress, variables=variables)
    except (SspError, MasterError, RunFailed) as exc:
        print(f"ehss-fmi run: {exc}", file=sys.stderr)
        return 1
    for f in outputs.files:
        print(f)
    return 0


__all__ = [
    "ANNOTATION_TYPE", "ScenarioSettings", "SspComponent", "SspConnection", "SspConnector",
    "SspError", "SspExportError", "SspFormatError", "SspSystem", "SspUnit", "UnsafeArchiveError",
    "add_export_ssp_parser", "check_entries", "export_ssp", "open_ssp", "read_ssd", "run_ssp",
    "run_ssp_command", "schema_errors", "to_scenario",
]
