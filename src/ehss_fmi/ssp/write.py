"""SSP export: a scenario as an SSP 1.0 archive (``SystemStructure.ssd``, the FMUs,
one ``.ssv`` parameter set per component), written deterministically and atomically; as
SSP 2.0 when the scenario needs it (:func:`needs_ssp2`: FMI 3.0 arrays or types SSP 1.0
cannot name)."""

from __future__ import annotations

import logging
import re
import shutil
import stat
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Optional

import numpy as np
from lxml import etree

from ..master import Algorithm, SystemConsistencyError, VariableRef
from ..supervision import temporary_directory
from ..master.fmi import FmuDescription
from .errors import SspExportError, SspFormatError
from ..master.units import conversion, fmu_unit_definitions
from .model import SspUnit
from .schema import (ANNOTATION_TYPE, COMPONENT_FLAGS, FMU_MIME, NS_EHSS, NS_SSC, NS_SSV, OMS_ANNOTATION_TYPE, SSD_NAME,
                     SSV_MIME, _BASE_UNITS,
                     _NSMAP_SSD, _Q, PathLike, schema_errors)


_LOG = logging.getLogger(__name__)
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _fmt(value: float) -> str:
    """Shortest text that reads back as the same double."""
    return repr(float(value))


def _decimal(value: float) -> str:
    """:func:`_fmt` without an exponent (``1e-05`` -> ``0.00001``): the same double, as an
    ``xs:decimal``, the type OMSimulator's schema (oms.xsd) gives its step sizes."""
    from decimal import Decimal

    text = _fmt(value)
    return format(Decimal(text), "f") if "e" in text or "E" in text else text


def _sub(parent: etree._Element, prefix: str, tag: str, **attrs: Any) -> etree._Element:
    el = etree.SubElement(parent, _Q[prefix](tag))
    for key, value in attrs.items():
        if value is not None:
            el.set(key, value)
    return el


FMI3_ONLY_TYPES = frozenset({"Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Int64", "UInt64"})
"""FMI 3.0 types SSP 1.0 has no connector type for (it has Real and a 32-bit Integer)."""


def needs_ssp2(scenario: Any, descs: Mapping[str, FmuDescription]) -> bool:
    """Whether the scenario needs SSP 2.0: a connection or parameter of an FMI 3.0 array,
    or of an FMI 3.0 type SSP 1.0 cannot name (Float32, (U)Int8/16/64, UInt32)."""
    used = [(c.name, n) for c in scenario.components for n in (c.parameters or {})]
    used += [(e.component, e.name) for c in scenario.connections for e in (c.source, c.target)]
    for comp, name in used:
        var = descs[comp].variables.get(name)
        if var is not None and (var.is_array or var.type in FMI3_ONLY_TYPES):
            return True
    return False


def _type_of(var_type: str, version: str = "1.0") -> Optional[str]:
    """The SSP connector type (``ssc:Real`` ...) of an FMI 2.0/3.0 variable type.

    SSP 1.0: FMI 3.0's Float32/Float64 are ``Real``, its (U)Int8..64 ``Integer``; SSP 2.0
    names them as FMI 3.0 does. ``None`` for a Clock, which is not a value the master
    exchanges.
    """
    if version != "1.0" and (var_type in FMI3_ONLY_TYPES or var_type in ("Float64", "Int32")):
        return var_type
    if var_type in ("Real", "Float64", "Float32"):
        return "Real"
    if var_type.startswith(("Int", "UInt")):
        return "Integer"
    if var_type in ("Boolean", "String", "Enumeration", "Binary"):
        return var_type
    return None


def _arrays(desc: FmuDescription) -> set[str]:
    """Names of the FMU's array variables (FMI 3.0 ``Dimension``s)."""
    return {mv.name for mv in desc.model_description.modelVariables if getattr(mv, "dimensions", None)}


def _enumerations(desc: FmuDescription) -> dict[str, dict[str, tuple[tuple[str, int], ...]]]:
    """``{variable: {type name: ((item, value), ...)}}`` of the FMU's Enumeration variables."""
    found: dict[str, dict[str, tuple[tuple[str, int], ...]]] = {}
    for mv in desc.model_description.modelVariables:
        declared = getattr(mv, "declaredType", None)
        if mv.type == "Enumeration" and declared is not None and declared.items:
            found[mv.name] = {declared.name: tuple((i.name, int(i.value)) for i in declared.items)}
    return found


def _enumeration_value(pname: str, value: Any, items: tuple[tuple[str, int], ...]) -> int:
    """An Enumeration parameter's integer value (from its item name or its number)."""
    if isinstance(value, str):
        for name, number in items:
            if name == value:
                return number
        raise SspExportError(f"parameter {pname} = {value!r}: not an item of its enumeration "
                             f"({', '.join(n for n, _ in items)})")
    if isinstance(value, bool) or float(value) != int(value):
        raise SspExportError(f"parameter {pname} = {value!r}: an Enumeration needs an integer or an item name")
    return int(value)


_OMS_IDENT = re.compile(r"[a-zA-Z][a-zA-Z0-9_-]*")
"""The names OMSimulator accepts for models, systems and components (ComRef::isValidIdent)."""
OMS_FIXED_STEP = "oms-ma"
"""OMSimulator's fixed-step master for weakly coupled (co-simulation) systems."""
OMS_VARIABLE_STEP = "oms-mav"
"""OMSimulator's variable-step master for weakly coupled systems."""


def _oms_annotation(system_el: etree._Element, experiment: Any) -> None:
    """OMSimulator's system annotation: the system is weakly coupled (co-simulation) and
    stepped by its fixed-step (or, for a variable-step experiment, variable-step) master.

    OMSimulator takes a system's type from this annotation and refuses a system without
    it ("Unable to add System"); it looks the elements up by their prefixed names
    (``oms:FixedStepMaster``), so the prefix ``oms`` is declared on the root element.
    """
    annotation = _sub(_sub(system_el, "ssd", "Annotations"), "ssc", "Annotation", type=OMS_ANNOTATION_TYPE)
    info = _sub(_sub(annotation, "oms", "Annotations"), "oms", "SimulationInformation")
    sc = experiment.step_control
    tolerance = experiment.tolerance if experiment.tolerance is not None else sc.rel_tolerance
    if experiment.algorithm is Algorithm.VARIABLE_STEP:
        _sub(info, "oms", "VariableStepMaster", description=OMS_VARIABLE_STEP,
             initialStepSize=_decimal(experiment.step), minimumStepSize=_decimal(sc.min_step),
             maximumStepSize=_decimal(experiment.step), relativeTolerance=_decimal(tolerance))
    else:
        _sub(info, "oms", "FixedStepMaster", description=OMS_FIXED_STEP,
             stepSize=_decimal(experiment.step), relativeTolerance=_decimal(tolerance))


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
    for comp in scenario.components:
        # here, not on the ssd:Component: OMSimulator refuses annotations on components
        flags = {attribute: "true" for attribute, key in COMPONENT_FLAGS if getattr(comp, key)}
        if comp.step_multiple != 1 or flags:
            c = etree.SubElement(el, _Q["ehss"]("Component"))
            c.set("name", comp.name)
            c.set("stepMultiple", str(comp.step_multiple))  # always: readers before the flags need it
            for attribute, value in flags.items():  # isolate: a process of its own (docs/master.md)
                c.set(attribute, value)
    for role, ref in scenario.roles.items():  # [roles]: what metrics and figures read
        r = etree.SubElement(el, _Q["ehss"]("Role"))
        r.set("name", role.key)
        r.set("variable", str(ref))
    _actions_annotation(el, scenario)


def _actions_annotation(el: etree._Element, scenario: Any) -> None:
    """``[[actions]]`` and ``[[noise]]`` as ``ehss:Action`` / ``ehss:Noise`` (SSP has no
    element for timed events); read back by :mod:`ehss_fmi.ssp.annotations`."""
    for action in getattr(scenario, "actions", ()):
        a = etree.SubElement(el, _Q["ehss"]("Action"))
        a.set("at", _fmt(action.at))
        a.set("target", str(action.target))
        if action.ramp is not None:
            a.set("rampTo", _fmt(action.ramp.to))
            a.set("rampDuration", _fmt(action.ramp.duration))
            if action.ramp.start is not None:
                a.set("rampFrom", _fmt(action.ramp.start))
        else:
            a.set(action.kind.value, _fmt(getattr(action, action.kind.value)))
        if action.until is not None:
            a.set("until", _fmt(action.until))
    for noise in getattr(scenario, "noise", ()):
        z = etree.SubElement(el, _Q["ehss"]("Noise"))
        z.set("target", str(noise.target))
        z.set("std", _fmt(noise.std))
        z.set("seed", str(noise.seed))
        if noise.band is not None:
            z.set("band", _fmt(noise.band))
        if noise.sample_time is not None:
            z.set("sampleTime", _fmt(noise.sample_time))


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


def _ssv_document(set_name: str, values: Mapping[str, Any], desc: FmuDescription, version: str = "1.0") -> bytes:
    """One component's parameter set. Enumeration values are written as ``ssv:Integer``
    (the FMI value): OMSimulator applies only Real, Integer and Boolean parameters, and
    FMPy's SSP runner sets an Enumeration from an integer, not from an item name. SSP 2.0:
    FMI 3.0 types by their names, arrays as space-separated values in row-major order
    with one ``ssc:Dimension`` per axis."""
    root = etree.Element(_Q["ssv"]("ParameterSet"), nsmap={"ssv": NS_SSV, "ssc": NS_SSC})
    root.set("version", version)
    root.set("name", set_name)
    params = _sub(root, "ssv", "Parameters")
    defined, used = fmu_unit_definitions(desc.model_description), {}
    enumerations = _enumerations(desc)
    for pname, value in values.items():
        var = desc.variables.get(pname)
        if var is None:  # system.validate() refuses these; a bug if reached
            raise SspExportError(f"parameter {pname}: the FMU has no such variable")
        kind = _type_of(var.type, version)
        if isinstance(value, (list, tuple)):
            if version == "1.0":
                raise SspExportError(f"parameter {pname}: an array value; SSP 1.0 parameters are scalars")
            array = np.asarray(value)
            p = _sub(params, "ssv", "Parameter", name=pname)
            text = " ".join(_fmt(float(v)) if array.dtype.kind == "f" else str(v) for v in array.ravel().tolist())
            _sub(p, "ssv", kind or var.type, value=text)
            for size in array.shape:
                _sub(p, "ssc", "Dimension", size=str(size))
            continue
        p = _sub(params, "ssv", "Parameter", name=pname)
        if kind in FMI3_ONLY_TYPES or kind in ("Float64", "Int32"):
            number = _fmt(value) if kind.startswith("Float") else str(int(value))
            _sub(p, "ssv", kind, value=number)
        elif kind == "Real":
            unit = var.unit if defined.get(var.unit or "") else None
            _sub(p, "ssv", "Real", value=_fmt(value), unit=unit)
            if unit:
                used[unit] = defined[unit]  # type: ignore[assignment]
        elif kind == "Integer":
            if isinstance(value, bool) or float(value) != int(value):
                raise SspExportError(f"parameter {pname} = {value!r}: the FMU variable is an Integer")
            _sub(p, "ssv", "Integer", value=str(int(value)))
        elif kind == "Enumeration":
            items = next(iter(enumerations.get(pname, {}).values()), ())
            _sub(p, "ssv", "Integer", value=str(_enumeration_value(pname, value, items)))
        elif kind == "Boolean":
            _sub(p, "ssv", "Boolean", value="true" if value else "false")
        elif kind == "String":
            _sub(p, "ssv", "String", value=str(value))
        elif kind == "Binary":
            text = value.hex() if isinstance(value, (bytes, bytearray)) else str(value)
            _sub(p, "ssv", "Binary", value=text)
        else:
            raise SspExportError(f"parameter {pname}: cannot export a {var.type} value")
    if used:
        _units_element(root, "ssv", used)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _is_ours(fmu: Path) -> bool:
    from ..fmu.build import recorded_source_hash

    return recorded_source_hash(fmu) is not None


def _fmu_for_archive(path: Path, desc: FmuDescription, native_loader: bool, tmp: Path,
                     loader_cache: dict) -> bytes:
    """The bytes to put in the archive: the FMU, with the native loader if it is ours."""
    if not native_loader or desc.fmi_version != 2 or not _is_ours(path):
        return path.read_bytes()
    from ..fmu.native import (CompilerNotFoundError, MANIFEST_NAME, NativeLoaderError,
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


def export_ssp(scenario: Any, out: PathLike, *, build: bool = True, native_loader: bool = True,
               check: bool = True) -> Path:
    """Write ``scenario`` (a :class:`~ehss_fmi.scenario.Scenario`) as an SSP 1.0 archive.

    Args:
        build: first (re)build the project FMUs that are missing or stale
            (:func:`ehss_fmi.run.prepare_fmus`).
        native_loader: put the native loader into the archive's copies of the project's
            FMI 2.0 FMUs that lack it (the originals are not touched), so that native
            hosts such as ecos run them; without a C compiler this only warns.
        check: first instantiate and initialize the system with its parameters, as a run
            does; an FMU that rejects a value raises before anything is written.

    The archive is written to a temporary name and renamed; its bytes depend only on the
    scenario and the FMUs (sorted entries, fixed timestamps). Returns ``out``.

    Raises:
        SspExportError: an FMU is unusable or the system is inconsistent.
        ehss_fmi.master.MasterError: (``check``) an FMU rejected a parameter or failed to
            initialize; the message names the component, the parameters and the FMU's log.
    """
    from ..atomic import check_not_an_input

    check_not_an_input(out, {"the scenario": scenario.source, **{
        f"components.{c.name}.fmu": c.fmu_path for c in scenario.components}})
    if build:
        from ..run import prepare_fmus

        prepare_fmus(scenario)
    system = scenario.system()
    try:
        system.validate()
    except SystemConsistencyError as exc:
        raise SspExportError(f"{scenario.source}: {exc}") from exc
    if check:
        # Instantiate and initialize every FMU with its parameters, as a run does, so that
        # values an FMU rejects (a negative mass) are refused here with the run's message
        # instead of travelling in an archive; the FMUs are freed on leaving the block.
        with scenario.execution():
            pass
    descs = {c.name: system.description(c.name) for c in scenario.components}

    files: dict[str, bytes] = {}
    sources: dict[str, str] = {}
    by_path: dict[Path, str] = {}
    with temporary_directory(prefix="ehss_ssp_export_") as tmp_name:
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

    odd = [n for n in (scenario.name, *(c.name for c in scenario.components)) if not _OMS_IDENT.fullmatch(n)]
    if odd:
        _LOG.warning("%s: OMSimulator accepts only names of letters, digits, '_' and '-' starting "
                     "with a letter; it will refuse %s", out, ", ".join(repr(n) for n in odd))
    version = "2.0" if needs_ssp2(scenario, descs) else "1.0"
    root = etree.Element(_Q["ssd"]("SystemStructureDescription"), nsmap=_NSMAP_SSD)
    root.set("version", version)
    root.set("name", scenario.name)
    root.set("generationTool", f"ehss-fmi {_version()}")
    system_el = _sub(root, "ssd", "System", name=scenario.name,
                     description=scenario.description or None)
    elements = _sub(system_el, "ssd", "Elements")
    units: dict[str, SspUnit] = {}
    enumerations: dict[str, tuple[tuple[str, int], ...]] = {}
    connector_units: dict[VariableRef, Optional[str]] = {}
    for comp in scenario.components:
        desc = descs[comp.name]
        declared = _enumerations(desc)
        arrays = _arrays(desc)
        el = _sub(elements, "ssd", "Component", name=comp.name, type=FMU_MIME, source=sources[comp.name])
        connectors = _sub(el, "ssd", "Connectors")
        params = dict(comp.parameters or {})
        for var in desc.variables.values():
            if var.causality in ("input", "output"):
                kind = var.causality
            elif var.name in params:
                kind = "structuralParameter" if var.causality == "structuralParameter" and version != "1.0" else "parameter"
            else:
                continue
            ctype = _type_of(var.type, version)
            if ctype is None or (var.name in arrays and version == "1.0"):
                continue  # a Clock; an array (SSP 1.0 connectors are scalars)
            con = _sub(connectors, "ssd", "Connector", name=var.name, kind=kind)
            if ctype in FMI3_ONLY_TYPES or ctype in ("Float64", "Int32"):
                _sub(con, "ssc", ctype)
            elif ctype == "Real":
                # the FMU's unit, else the one the scenario declares (Component.units); written
                # only with a definition (SI exponents), which ssc:Unit requires
                unit, definition = _connector_unit(system, VariableRef(comp.name, var.name))
                _sub(con, "ssc", "Real", unit=unit)
                connector_units[VariableRef(comp.name, var.name)] = unit
                if unit:
                    units[unit] = definition
            elif ctype == "Enumeration" and var.name in declared:
                (type_name, items), = declared[var.name].items()
                if enumerations.get(type_name, items) != items:  # same name, other items
                    type_name = f"{comp.name}.{type_name}"
                enumerations[type_name] = items
                _sub(con, "ssc", "Enumeration", name=type_name)
            elif ctype == "Enumeration":  # no type definition to name: its integer value
                _sub(con, "ssc", "Integer")
            else:
                _sub(con, "ssc", ctype)
            for size in var.dimensions:  # SSP 2.0 array connectors
                _sub(con, "ssc", "Dimension", **({"size": str(size)} if isinstance(size, int) else {"sizeConnector": size}))
        if params:
            entry = f"resources/{comp.name}.ssv"
            files[entry] = _ssv_document(scenario.name, params, desc, version)
            bindings = _sub(el, "ssd", "ParameterBindings")
            _sub(bindings, "ssd", "ParameterBinding", type=SSV_MIME, source=entry)
    for i, c in enumerate(scenario.connections if version == "1.0" else ()):
        for end in (c.source, c.target):
            if end.name in _arrays(descs[end.component]):
                raise SspExportError(f"{scenario.source}: connections[{i}]: {end} is an array; SSP 1.0 "
                                     "connectors are scalars, so the connection cannot be exported")
    if scenario.connections:
        conns = _sub(system_el, "ssd", "Connections")
        # the scale/offset the master applies: explicit ones as given, else the units' own
        for c, used in zip(scenario.connections, system.converted_connections()):
            el = _sub(conns, "ssd", "Connection", startElement=c.source.component,
                      startConnector=c.source.name, endElement=c.target.component,
                      endConnector=c.target.name)
            src_unit, dst_unit = connector_units.get(c.source), connector_units.get(c.target)
            ssp_converts = bool(src_unit and dst_unit and src_unit != dst_unit)
            if ssp_converts and _is_unit_conversion(used, src_unit, dst_unit, units):
                continue  # exactly SSP's own unit conversion, which OMSimulator also applies
            if ssp_converts:
                el.set("suppressUnitConversion", "true")  # the transformation is the whole conversion
            if used.converts:
                _sub(el, "ssc", "LinearTransformation", factor=_fmt(used.scale), offset=_fmt(used.offset))
    _oms_annotation(system_el, scenario.experiment)
    if enumerations:
        enum_el = _sub(root, "ssd", "Enumerations")
        for type_name in sorted(enumerations):
            e = _sub(enum_el, "ssc", "Enumeration", name=type_name)
            for item, number in enumerations[type_name]:
                _sub(e, "ssc", "Item", name=item, value=str(number))
    if units:
        _units_element(root, "ssd", units)
    de = _sub(root, "ssd", "DefaultExperiment", startTime=_fmt(scenario.experiment.start),
              stopTime=_fmt(scenario.experiment.stop))
    _scenario_annotation(de, scenario)
    ssd = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    files[SSD_NAME] = ssd

    if version == "1.0":
        for entry, content in files.items():
            if entry.endswith((".ssd", ".ssv")):
                problems = schema_errors(content, entry[-3:])
                if problems:  # a bug here, not a user error
                    raise SspExportError(f"{entry} does not validate: " + "; ".join(problems))
    else:  # no schema ships for SSP 2.0: our reader's structure checks instead
        from .parse import Reader

        try:
            Reader(Path(out), files, files.keys()).document(SSD_NAME)
        except SspFormatError as exc:  # a bug here, not a user error
            raise SspExportError(f"the SSP 2.0 archive does not read back: {exc}") from exc
    return _write_zip(Path(out), files)


def _connector_unit(system: Any, ref: VariableRef) -> tuple[Optional[str], Optional[SspUnit]]:
    """The unit of a Real connector and its definition (the FMU's unit, else the one the
    scenario declares, with the FMU's or the master's known definition), or ``(None,
    None)`` when it has none or its definition is unknown (``ssc:Unit`` needs one)."""
    found = system.variable_unit(ref)
    d = found.definition
    if not found.name or d is None or any(float(e) != int(e) for e in d.exponents):
        return None, None  # ssc:BaseUnit has integer exponents only
    return found.name, SspUnit(found.name, tuple(int(e) for e in d.exponents), float(d.factor), float(d.offset))


def _is_unit_conversion(connection: Any, src_unit: Optional[str], dst_unit: Optional[str],
                        units: Mapping[str, SspUnit]) -> bool:
    """Whether ``connection``'s scale and offset are exactly (bit for bit) the conversion
    SSP prescribes between two different units of the same dimensions."""
    a, b = units.get(src_unit or ""), units.get(dst_unit or "")
    if a is None or b is None or src_unit == dst_unit or a.exponents != b.exponents:
        return False
    return (connection.scale, connection.offset) == conversion(a, b)


def _version() -> str:
    from .. import __version__

    return __version__


def _write_zip(path: Path, files: Mapping[str, bytes]) -> Path:
    from ..atomic import atomic_path

    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w") as zf:  # mode: the umask's
        for name in sorted(files, key=lambda n: (n != SSD_NAME, n)):
            info = zipfile.ZipInfo(name, ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (stat.S_IFREG | 0o644) << 16
            info.create_system = 3
            zf.writestr(info, files[name])
    return path
