"""The XML of an SSP archive read into the tree of :mod:`.tree`: one function per construct
(document, system, component, connector, connection, transformation, parameter binding,
parameter set, parameter mapping, signal dictionary, annotation).

SSP 1.0 documents are validated against the SSP 1.0 schemas that FMPy ships; SSP 2.0
documents (same namespaces; FMI 3.0 types, arrays, structural parameters, clocks) are
checked here, construct by construct, with located errors. Every ``source`` (FMU, nested
``.ssd``, ``.ssv``, ``.ssm``, ``.ssb``) must be a relative path to an entry of the archive
(:func:`resolve_source`); a nested ``.ssd`` that refers back to one being read is refused.
Purely descriptive elements (geometry, graphics, meta data, signatures) are read over,
with one note per document.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path, PurePosixPath
from typing import Optional

from lxml import etree

from .errors import SspFormatError, UnsafeArchiveError
from .schema import (FMU_MIME, NS_SSB, NS_SSC, NS_SSD, NS_SSM, NS_SSV, SSD_MIME, SSD_NAME, SSV_MIME, SSM_MIME,
                     _BASE_UNITS, TYPE_TAGS, finite_attribute, parse_untrusted, schema_errors)
from .tree import (Annotation, Binding, Component, Connection, Connector, DictionaryEntry, DictionaryReference,
                   Document, Kind, Location, MappingEntry, Parameter, SignalDictionary, System, Transformation,
                   TransformationKind, Value)
from .model import SspUnit

VERSIONS = ("1.0", "2.0")
DESCRIPTIVE = frozenset({"ElementGeometry", "ConnectorGeometry", "ConnectionGeometry", "SystemGeometry",
                         "GraphicalElements", "MetaData", "Signature"})
"""Elements that only describe (layout, graphics, traceability): read over (geometry
silently, the others with one note per document)."""


def resolve_source(archive: Path, where: Location, uri: Optional[str], names: Iterable[str], base: str = "") -> str:
    """The archive entry a ``source`` URI names, relative to the entry ``base`` refers from
    (its folder). Absolute paths, URLs (any scheme), ``..``, backslashes and missing entries
    are refused (:class:`UnsafeArchiveError` / :class:`SspFormatError` at ``where``)."""
    if not uri:
        raise SspFormatError(archive, str(where), "empty source URI")
    if ":" in uri.split("/")[0] or uri.startswith("/") or "\\" in uri or "\0" in uri:
        raise UnsafeArchiveError(archive, str(where), f"source {uri!r} is not a relative path inside the archive")
    parts = [p for p in PurePosixPath(uri).parts if p != "."]
    if ".." in parts:
        raise UnsafeArchiveError(archive, str(where), f"source {uri!r} escapes the archive ('..')")
    folder = list(PurePosixPath(base).parent.parts) if base else []
    entry = "/".join(folder + parts)
    if entry not in set(names):
        raise SspFormatError(archive, str(where), f"source {uri!r}: no entry {entry!r} in the archive")
    return entry


def _local(el: etree._Element) -> str:
    return etree.QName(el).localname


def _children(el: etree._Element) -> list[etree._Element]:
    return [c for c in el if isinstance(c.tag, str)]


class Reader:
    """Reads one archive's documents into nodes (``files``: entry -> bytes of every XML entry,
    ``names``: all entry names). ``notes`` collects what was read over."""

    def __init__(self, archive: Path, files: Mapping[str, bytes], names: Iterable[str]) -> None:
        self.archive = archive
        self.files = files
        self.names = set(names)
        self.notes: list[str] = []
        self._reading: list[str] = []  # the .ssd entries being read (nested references)
        self._descriptive_noted: set[str] = set()

    # -- errors and small values
    def error(self, where: Location, message: str) -> SspFormatError:
        return SspFormatError(self.archive, str(where), message)

    def at(self, entry: str, el: etree._Element) -> Location:
        return Location(entry, el.sourceline)

    def number(self, entry: str, el: etree._Element, attr: str, default: Optional[float] = None) -> Optional[float]:
        try:
            value = finite_attribute(el, attr)
        except ValueError as exc:
            raise self.error(self.at(entry, el), str(exc)) from None
        return default if value is None else value

    def required(self, entry: str, el: etree._Element, attr: str) -> str:
        value = el.get(attr)
        if not value:
            raise self.error(self.at(entry, el), f"{_local(el)} without {attr}")
        return value

    def flag(self, entry: str, el: etree._Element, attr: str) -> bool:
        text = el.get(attr, "false")
        if text not in ("true", "false", "1", "0"):
            raise self.error(self.at(entry, el), f"{attr} = {text!r} is not a boolean")
        return text in ("true", "1")

    def descriptive(self, entry: str, el: etree._Element) -> bool:
        """True (and one note per entry) for an element that only describes."""
        if _local(el) not in DESCRIPTIVE:
            return False
        if not _local(el).endswith("Geometry") and entry not in self._descriptive_noted:
            self._descriptive_noted.add(entry)
            self.notes.append(f"{self.at(entry, el)}: descriptive elements (graphics, meta data, signatures) "
                              "ignored")
        return True

    # -- XML
    def xml(self, entry: str, kind: str) -> tuple[etree._Element, str]:
        """The root element of ``entry`` and its SSP version, checked (schema for 1.0)."""
        try:
            root = parse_untrusted(self.files[entry])
        except ValueError as exc:
            raise self.error(Location(entry), str(exc)) from exc
        version = root.get("version", "")
        if version not in VERSIONS:
            raise self.error(self.at(entry, root), f"version = {version!r}: SSP {', '.join(VERSIONS)} are supported")
        if version == "1.0":
            problems = schema_errors(self.files[entry], kind)
            if problems:
                raise self.error(Location(entry), "does not validate against the SSP 1.0 schema: "
                                 + "; ".join(problems[:5]))
        return root, version

    # -- documents
    def document(self, entry: str = SSD_NAME) -> Document:
        if entry not in self.files:
            raise self.error(Location(entry), "missing: an SSP archive must hold SystemStructure.ssd")
        root, version = self.xml(entry, "ssd")
        if _local(root) != "SystemStructureDescription" or etree.QName(root).namespace != NS_SSD:
            raise self.error(self.at(entry, root), "the root element is not ssd:SystemStructureDescription")
        system_el = root.find(f"{{{NS_SSD}}}System")
        if system_el is None:
            raise self.error(self.at(entry, root), "no ssd:System")
        self._reading.append(entry)
        system = self.system(entry, system_el, self.units(entry, root))
        self._reading.pop()
        de = root.find(f"{{{NS_SSD}}}DefaultExperiment")
        start = stop = None
        annotations: tuple[Annotation, ...] = ()
        if de is not None:
            start, stop = self.number(entry, de, "startTime"), self.number(entry, de, "stopTime")
            annotations = self.annotations(entry, de)
        return Document(root.get("name", ""), version, system, self.at(entry, root), start, stop,
                        annotations, tuple(self.notes))

    def units(self, entry: str, root: etree._Element) -> tuple[tuple[str, SspUnit], ...]:
        units = []
        for block_tag in (f"{{{NS_SSD}}}Units", f"{{{NS_SSV}}}Units", f"{{{NS_SSB}}}Units"):
            block = root.find(block_tag)
            for u in (block.findall(f"{{{NS_SSC}}}Unit") if block is not None else []):
                b = u.find(f"{{{NS_SSC}}}BaseUnit")
                name = self.required(entry, u, "name")
                if b is None:
                    raise self.error(self.at(entry, u), f"unit {name!r} without ssc:BaseUnit")
                try:
                    exponents = tuple(int(b.get(k, "0")) for k in _BASE_UNITS)
                except ValueError:
                    raise self.error(self.at(entry, b), f"unit {name!r}: an exponent is not an integer") from None
                units.append((name, SspUnit(name, exponents, self.number(entry, b, "factor", 1.0),
                                            self.number(entry, b, "offset", 0.0))))
        return tuple(units)

    # -- systems and elements
    def system(self, entry: str, el: etree._Element, units) -> System:
        name = self.required(entry, el, "name")
        elements = []
        seen: set[str] = set()
        block = el.find(f"{{{NS_SSD}}}Elements")
        for child in (_children(block) if block is not None else []):
            node = self.element(entry, child, units)
            if node is None:
                continue
            if node.name in seen:
                raise self.error(self.at(entry, child), f"element {node.name!r} defined twice in system {name!r}")
            seen.add(node.name)
            elements.append(node)
        connections = []
        block = el.find(f"{{{NS_SSD}}}Connections")
        for child in (_children(block) if block is not None else []):
            if _local(child) == "Connection":
                connections.append(self.connection(entry, child))
            elif not self.descriptive(entry, child):
                raise self.error(self.at(entry, child), f"unknown element {_local(child)} in ssd:Connections")
        dictionaries = []
        block = el.find(f"{{{NS_SSD}}}SignalDictionaries")
        for child in (_children(block) if block is not None else []):
            dictionaries.append(self.dictionary(entry, child))
        for child in _children(el):
            if _local(child) not in ("Connectors", "Elements", "Connections", "ParameterBindings",
                                     "SignalDictionaries", "Annotations", "Clocks"):
                if not self.descriptive(entry, child):
                    raise self.error(self.at(entry, child), f"unknown element {_local(child)} in system {name!r}")
        return System(name, self.at(entry, el), self.connectors(entry, el), tuple(elements), tuple(connections),
                      self.bindings(entry, el), tuple(dictionaries), self.annotations(entry, el), units)

    def element(self, entry: str, el: etree._Element, units):
        kind = _local(el)
        if kind == "System":
            return self.system(entry, el, units)
        if kind == "SignalDictionaryReference":
            return DictionaryReference(self.required(entry, el, "name"), self.required(entry, el, "dictionary"),
                                       self.at(entry, el), self.connectors(entry, el))
        if kind == "Component":
            return self.component(entry, el)
        if self.descriptive(entry, el):
            return None
        raise self.error(self.at(entry, el), f"{kind} elements are not supported (Component, System, "
                         "SignalDictionaryReference)")

    def component(self, entry: str, el: etree._Element):
        name = self.required(entry, el, "name")
        where = self.at(entry, el)
        mime = el.get("type", FMU_MIME)
        label = f"{where} (component {name!r})"
        if mime == SSD_MIME:
            return self.nested(entry, el, name, label)
        if mime != FMU_MIME:
            raise self.error(where, f"component {name!r} has type {mime!r}; FMUs ({FMU_MIME}) and SSDs "
                             f"({SSD_MIME}) are supported")
        if el.get("implementation", "any") == "ModelExchange":
            # the master integrates no model-exchange FMU of an archive: its co-simulation
            # interface is used (an FMU without one is refused when it is opened)
            self.notes.append(f"{where}: component {name!r}: implementation='ModelExchange' asked; run through "
                              "the FMU's co-simulation interface")
        source = resolve_source(self.archive, Location(label), el.get("source"), self.names, entry)
        for child in _children(el):
            if _local(child) not in ("Connectors", "ParameterBindings", "Annotations") and not self.descriptive(entry, child):
                raise self.error(self.at(entry, child), f"unknown element {_local(child)} in component {name!r}")
        return Component(name, source, where, self.connectors(entry, el), self.bindings(entry, el),
                         self.annotations(entry, el))

    def nested(self, entry: str, el: etree._Element, name: str, label: str) -> System:
        """A component whose source is another ``.ssd`` of the archive: its root system,
        renamed, with the component's bindings after the system's own (SSP 1.0, 5.3.2.1)."""
        source = resolve_source(self.archive, Location(label), el.get("source"), self.names, entry)
        if source in self._reading:
            chain = " -> ".join(self._reading + [source])
            raise self.error(Location(label), f"nested SSD references form a cycle: {chain}")
        root, _ = self.xml(source, "ssd")
        system_el = root.find(f"{{{NS_SSD}}}System")
        if system_el is None:
            raise self.error(self.at(source, root), "no ssd:System")
        self._reading.append(source)
        inner = self.system(source, system_el, self.units(source, root))
        self._reading.pop()
        return System(name, inner.location, inner.connectors, inner.elements, inner.connections,
                      inner.bindings + self.bindings(entry, el), inner.dictionaries, inner.annotations, inner.units)

    # -- connectors
    def connectors(self, entry: str, owner: etree._Element) -> tuple[Connector, ...]:
        block = owner.find(f"{{{NS_SSD}}}Connectors")
        found = []
        names: set[str] = set()
        for con in (_children(block) if block is not None else []):
            if _local(con) != "Connector":
                continue
            c = self.connector(entry, con)
            if c.name in names:
                raise self.error(c.location, f"connector {c.name!r} defined twice")
            names.add(c.name)
            found.append(c)
        return tuple(found)

    def connector(self, entry: str, con: etree._Element) -> Connector:
        where = self.at(entry, con)
        name = self.required(entry, con, "name")
        kind_text = con.get("kind", "")
        try:
            kind = Kind(kind_text)
        except ValueError:
            raise self.error(where, f"connector {name!r}: kind = {kind_text!r} is not one of "
                             + ", ".join(k.value for k in Kind)) from None
        typed = [c for c in _children(con) if etree.QName(c).namespace == NS_SSC and _local(c) in TYPE_TAGS]
        if len(typed) > 1:
            raise self.error(where, f"connector {name!r} has {len(typed)} types")
        ctype = _local(typed[0]) if typed else "Real"
        unit = typed[0].get("unit") if typed else None
        enumeration = typed[0].get("name") if typed and ctype == "Enumeration" else None
        dims = []
        for d in con.iter(f"{{{NS_SSC}}}Dimension"):
            size = d.get("size")
            if size is not None and d.get("sizeConnector") is not None:
                raise self.error(self.at(entry, d), f"connector {name!r}: Dimension with both size and sizeConnector")
            if size is not None and not size.isdigit():
                raise self.error(self.at(entry, d), f"connector {name!r}: Dimension size = {size!r} is not a "
                                 "non-negative integer")
            dims.append(int(size) if size is not None else None)
        return Connector(name, kind, ctype, where, unit, enumeration, tuple(dims))

    # -- connections and transformations
    def connection(self, entry: str, c: etree._Element) -> Connection:
        where = self.at(entry, c)
        transformations = [t for t in _children(c) if _local(t) in {k.value for k in TransformationKind}]
        if len(transformations) > 1:
            raise self.error(where, "a connection with more than one transformation")
        for child in _children(c):
            if child not in transformations and _local(child) != "Annotations" and not self.descriptive(entry, child):
                raise self.error(self.at(entry, child), f"unknown element {_local(child)} in ssd:Connection")
        return Connection(c.get("startElement") or None, self.required(entry, c, "startConnector"),
                          c.get("endElement") or None, self.required(entry, c, "endConnector"), where,
                          self.flag(entry, c, "suppressUnitConversion"),
                          self.transformation(entry, transformations[0]) if transformations else None)

    def transformation(self, entry: str, t: etree._Element) -> Transformation:
        kind = TransformationKind(_local(t))
        where = self.at(entry, t)
        if kind is TransformationKind.LINEAR:
            return Transformation(kind, where, self.number(entry, t, "factor", 1.0), self.number(entry, t, "offset", 0.0))
        convert: Callable[[str], Value] = {
            TransformationKind.BOOLEAN: self._boolean_text, TransformationKind.INTEGER: int,
            TransformationKind.ENUMERATION: str}[kind]
        entries = []
        for m in _children(t):
            if _local(m) != "MapEntry":
                continue
            try:
                pair = (convert(self.required(entry, m, "source")), convert(self.required(entry, m, "target")))
            except ValueError:
                raise self.error(self.at(entry, m), f"{kind.value}: MapEntry source = {m.get('source')!r}, "
                                 f"target = {m.get('target')!r}: not {kind.name.lower()} values") from None
            if any(pair[0] == e[0] for e in entries):
                raise self.error(self.at(entry, m), f"{kind.value}: source {pair[0]!r} mapped twice")
            entries.append(pair)
        if not entries:
            raise self.error(where, f"{kind.value} without MapEntry")
        return Transformation(kind, where, entries=tuple(entries))

    @staticmethod
    def _boolean_text(text: str) -> bool:
        if text not in ("true", "false", "1", "0"):
            raise ValueError(text)
        return text in ("true", "1")

    # -- parameters
    def bindings(self, entry: str, owner: etree._Element) -> tuple[Binding, ...]:
        block = owner.find(f"{{{NS_SSD}}}ParameterBindings")
        return tuple(self.binding(entry, b) for b in (_children(block) if block is not None else [])
                     if _local(b) == "ParameterBinding")

    def referenced(self, entry: str, el: etree._Element, what: str, mime: Optional[str], kind: str,
                   inline: str) -> tuple[etree._Element, str]:
        """The document an element refers to, and the entry it is in: its ``source`` (an
        entry of the archive, checked; validated for SSP 1.0), else its inline content at
        the path ``inline``. ``what`` names the element in errors."""
        where = self.at(entry, el)
        if mime is not None and el.get("type", mime) != mime:
            raise self.error(where, f"{what} of type {el.get('type')!r} is not supported ({mime} only)")
        if el.get("sourceBase", "SSD") != "SSD":
            raise self.error(where, f"sourceBase='component' is not supported ({what}s inside an FMU)")
        source = el.get("source")
        if source:
            target = resolve_source(self.archive, where, source, self.names, entry)
            return self.xml(target, kind)[0], target
        found = el.find(inline)
        if found is None:
            local = inline.rsplit("}", 1)[-1]
            raise self.error(where, f"{what} without source and without inline {kind}:{local}")
        return found, entry

    def binding(self, entry: str, b: etree._Element) -> Binding:
        where = self.at(entry, b)
        set_el, set_entry = self.referenced(entry, b, "parameter binding", SSV_MIME, "ssv",
                                            f"{{{NS_SSD}}}ParameterValues/{{{NS_SSV}}}ParameterSet")
        mapping: tuple[MappingEntry, ...] = ()
        m = b.find(f"{{{NS_SSD}}}ParameterMapping")
        if m is not None:
            mapping = self.mapping(entry, m)
        return Binding(self.parameter_set(set_entry, set_el), where, set_el.get("name", ""), b.get("prefix", ""),
                       mapping, self.units(set_entry, set_el))

    def parameter_set(self, entry: str, root: etree._Element) -> tuple[Parameter, ...]:
        """Real as float, Integer (and FMI 3.0 integer types) as int, Boolean as bool, String,
        Binary (hex) and Enumeration (an item name, resolved against the FMU) as str."""
        params = []
        for p in root.iter(f"{{{NS_SSV}}}Parameter"):
            name = self.required(entry, p, "name")
            typed = next((c for c in _children(p) if _local(c) in TYPE_TAGS), None)
            kind = _local(typed) if typed is not None else "?"
            if typed is None or typed.get("value") is None:
                raise self.error(self.at(entry, p), f"parameter {name!r}: no typed value (ssv:Real value=...)")
            text = typed.get("value")
            where = self.at(entry, typed)
            value: Value
            dims = p.findall(f"{{{NS_SSC}}}Dimension")
            if dims:
                params.append(Parameter(name, kind, self.array_value(entry, p, name, kind, dims), where, typed.get("unit")))
                continue
            if kind in ("Real", "Float64", "Float32"):
                value = self.number(entry, typed, "value")
            elif kind == "Boolean":
                try:
                    value = self._boolean_text(text)
                except ValueError:
                    raise self.error(where, f"parameter {name!r}: value = {text!r} is not a boolean") from None
            elif kind in ("String", "Enumeration", "Binary"):
                value = text
            elif kind in TYPE_TAGS and kind != "Clock":
                try:
                    value = int(text)
                except ValueError:
                    raise self.error(where, f"parameter {name!r}: value = {text!r} is not an integer") from None
            else:
                raise self.error(where, f"parameter {name!r}: {kind} values are not supported")
            params.append(Parameter(name, kind, value, where, typed.get("unit")))
        return tuple(params)

    def array_value(self, entry: str, p: etree._Element, name: str, kind: str, dims: list) -> list:
        """An SSP 2.0 array parameter: space-separated values in row-major order, as many as
        the product of its ``ssc:Dimension`` sizes (returned flat)."""
        typed = next(c for c in _children(p) if _local(c) in TYPE_TAGS)
        where = self.at(entry, typed)
        sizes = []
        for d in dims:
            size = d.get("size", "")
            if not size.isdigit():
                raise self.error(self.at(entry, d), f"parameter {name!r}: Dimension size = {size!r} is not a "
                                 "non-negative integer (array parameters have fixed sizes)")
            sizes.append(int(size))
        words = (typed.get("value") or "").split()
        if len(words) != math.prod(sizes):
            raise self.error(where, f"parameter {name!r}: {len(words)} values for dimensions {sizes}")
        convert = float if kind in ("Real", "Float64", "Float32") else self._boolean_text if kind == "Boolean" else int
        try:
            return [convert(w) for w in words]
        except ValueError:
            raise self.error(where, f"parameter {name!r}: a value of {typed.get('value')!r} is not {kind}") from None

    def mapping(self, entry: str, m: etree._Element) -> tuple[MappingEntry, ...]:
        map_el, map_entry = self.referenced(entry, m, "parameter mapping", SSM_MIME, "ssm",
                                            f"{{{NS_SSM}}}ParameterMapping")
        entries = []
        for e in map_el.iter(f"{{{NS_SSM}}}MappingEntry"):
            transformations = [t for t in _children(e) if _local(t) in {k.value for k in TransformationKind}]
            target = self.required(map_entry, e, "target")
            if any(x.target == target for x in entries):
                raise self.error(self.at(map_entry, e), f"two mapping entries map to {target!r}")
            if e.get("source") is None:
                raise self.error(self.at(map_entry, e), "MappingEntry without source")
            entries.append(MappingEntry(e.get("source"), target, self.at(map_entry, e),
                                        self.flag(map_entry, e, "suppressUnitConversion"),
                                        self.transformation(map_entry, transformations[0]) if transformations else None))
        return tuple(entries)

    # -- signal dictionaries
    def dictionary(self, entry: str, d: etree._Element) -> SignalDictionary:
        where = self.at(entry, d)
        name = self.required(entry, d, "name")
        dict_el, dict_entry = self.referenced(entry, d, f"signal dictionary {name!r}", None, "ssb",
                                              f"{{{NS_SSB}}}SignalDictionary")
        entries = []
        for e in dict_el.iter(f"{{{NS_SSB}}}DictionaryEntry"):
            typed = next((c for c in _children(e) if _local(c) in TYPE_TAGS), None)
            entries.append(DictionaryEntry(self.required(dict_entry, e, "name"),
                                           _local(typed) if typed is not None else "Real",
                                           self.at(dict_entry, e), typed.get("unit") if typed is not None else None))
        return SignalDictionary(name, tuple(entries), where)

    # -- annotations
    def annotations(self, entry: str, owner: etree._Element) -> tuple[Annotation, ...]:
        block = owner.find(f"{{{NS_SSD}}}Annotations")
        if block is None:
            block = owner.find(f"{{{NS_SSC}}}Annotations")
        return tuple(Annotation(a.get("type", ""), _local(owner), self.at(entry, a), a)
                     for a in (block.findall(f"{{{NS_SSC}}}Annotation") if block is not None else []))
