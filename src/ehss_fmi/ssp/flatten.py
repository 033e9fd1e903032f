"""The one place where the tree of an SSP archive (:mod:`.tree`) becomes the master's flat
system: components named by their path (``SuT.edrive_mass``), connections from an FMU
output to an FMU input resolved through any number of system connectors and signal
dictionary entries, parameters from every binding level, vendor settings.

The rules (SSP 1.0/2.0, section 5):

- **data flow**: a connector is a *source* or a *destination* by its owner and kind (an
  element's output/calculatedParameter/constant/local, a system's own input/parameter/
  structuralParameter are sources; the others destinations; ``inout`` of a signal
  dictionary reference takes the role the other end needs). Every connection becomes an
  edge source -> destination; a destination has at most one edge in.
- **chains**: an FMU input is fed by walking edges back through system connectors and
  dictionary entries to an FMU output. Along the chain each edge converts the value to its
  destination connector's unit (when both units are known and conversion is not
  suppressed), then applies its transformation; linear steps compose, value maps compose.
- **parameters**: bindings apply to their element, with ``prefix`` prepended and an
  ``ssd:ParameterMapping`` renaming (unmapped parameters are not applied); names are
  hierarchical (``sub.component.variable``); later bindings win on one level, higher levels
  win over lower ones. A bound system parameter connector feeds the FMU parameters its
  connections reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

from ..master import VariableRef
from ..master.system import component_name_problem
from ..master.units import conversion
from .annotations import AnnotationContext, AnnotationSettings, read_annotation
from .errors import SspFormatError
from .model import ScenarioSettings, SspComponent, SspConnection, SspConnector, SspSystem, SspUnit
from .tree import (Binding, Component, Connection, Connector, DictionaryReference, Document, Kind, Location,
                   Parameter, System, Transformation, TransformationKind, Value)

_ELEMENT_SOURCE = {Kind.OUTPUT, Kind.CALCULATED_PARAMETER, Kind.CONSTANT, Kind.LOCAL}
_ELEMENT_DESTINATION = {Kind.INPUT, Kind.PARAMETER, Kind.STRUCTURAL_PARAMETER}
_SYSTEM_SOURCE = {Kind.INPUT, Kind.PARAMETER, Kind.STRUCTURAL_PARAMETER}
_DISCRETE = {TransformationKind.BOOLEAN, TransformationKind.INTEGER, TransformationKind.ENUMERATION}
_INTEGER_TYPES = {"Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64", "Enumeration"}
_REAL_TYPES = {"Real", "Float64", "Float32"}

PortKey = tuple[str, ...]


@dataclass(frozen=True)
class _Port:
    """A connector in the flat graph: ``key`` ("c", component path, name), ("s", system
    path, name) or ("d", system path, dictionary, entry)."""

    key: PortKey
    type: str
    unit: Optional[str]
    label: str
    kind: Optional[Kind] = None


@dataclass(frozen=True)
class _Edge:
    source: _Port
    target: _Port
    connection: Connection
    where: str


@dataclass
class _Chain:
    """A value on its way: ``target = mapping(factor * converted(source) + offset)``."""

    unit: Optional[str]
    factor: float = 1.0
    offset: float = 0.0
    mapping: Optional[dict] = None
    names: bool = False


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _segment_problem(name: str) -> Optional[str]:
    """Why an element or system name cannot be one segment of a component path, or None:
    the master's rule (:func:`~ehss_fmi.master.system.component_name_problem`), and no
    dot, since dots join the path (``Drive Train.DC-Motor``)."""
    if "." in name:
        return "contains '.', which ehss-fmi uses to join the path of a nested component ('system.component.variable')"
    return component_name_problem(name)


class Flattener:
    """Flattens one :class:`~ehss_fmi.ssp.tree.Document` (see the module's rules)."""

    def __init__(self, archive: Path, document: Document, extracted: Optional[Path],
                 parameter_set: Optional[str] = None) -> None:
        self.archive = archive
        self.doc = document
        self.extracted = extracted
        self.parameter_set = parameter_set
        self.units: dict[str, SspUnit] = {}
        self.components: dict[str, tuple[Component, System]] = {}
        self.ports: dict[PortKey, _Port] = {}
        self.edges: list[_Edge] = []
        self.drivers: dict[PortKey, _Edge] = {}
        self.notes: list[str] = list(document.notes)
        self.settings = AnnotationSettings()
        self.set_names: list[str] = []

    def error(self, where: Union[Location, str], message: str) -> SspFormatError:
        return SspFormatError(self.archive, str(where), message)

    # -- walking the tree
    def flatten(self) -> SspSystem:
        self._walk(self.doc.system, "", ())
        if not self.components:
            raise self.error(self.doc.system.location, "the system has no components")
        for a in self.doc.annotations:
            self.notes += read_annotation(a, AnnotationContext("DefaultExperiment", "", self.error), self.settings)
        if self.parameter_set is not None and self.parameter_set not in self.set_names:
            raise self.error(self.doc.location, f"no parameter set named {self.parameter_set!r} (sets: "
                             f"{', '.join(sorted(set(self.set_names))) or 'none'})")
        connections, fed = self._connections()
        parameters = self._parameters(fed)
        scenario = self.settings.scenario or ScenarioSettings()
        multiples = dict(scenario.step_multiples)
        for name in multiples:  # every ehss:Component (its stepMultiple and isolate)
            if name not in self.components:
                raise self.error(self.doc.location, f"org.ehss-fmi.scenario annotation: ehss:Component {name!r} "
                                 "names no component")
        components = []
        for path, (node, _) in self.components.items():
            connectors = tuple(SspConnector(c.name, c.kind.value, c.type, c.unit, c.dimensions) for c in node.connectors)
            components.append(SspComponent(path, node.source, (self.extracted / node.source) if self.extracted else None,
                                           connectors, parameters.get(path, {}), multiples.get(path, 1),
                                           path in scenario.isolated, path in scenario.event_mode,
                                           path in scenario.early_return))
        root_outputs = {}
        for c in self.doc.system.connectors:
            if c.kind in (Kind.OUTPUT, Kind.CALCULATED_PARAMETER):
                found = self._resolve(self.ports[("s", "", c.name)], set())
                if found is not None and found[0].key[0] == "c":
                    root_outputs[c.name] = VariableRef(found[0].key[1], found[0].key[2])
        return SspSystem(self.archive, self.doc.name, tuple(components), tuple(connections), self.doc.start,
                         self.doc.stop, scenario, dict(self.units), self.settings.vendor_step, tuple(self.notes),
                         version=self.doc.version, vendor_algorithm=self.settings.vendor_algorithm,
                         vendor=self.settings.vendor, root_outputs=root_outputs,
                         step_hints={p: h for p, (h, _) in self.settings.step_hints.items()},
                         parameter_sets=tuple(dict.fromkeys(self.set_names)))

    def _walk(self, system: System, path: str, dictionaries: tuple[tuple[str, System], ...]) -> None:
        for name, unit in system.units:
            self.units.setdefault(name, unit)
        for b in system.bindings:
            self.set_names.append(b.set_name)
        here = dictionaries + ((path, system),)
        for c in system.connectors:
            self._port(("s", path, c.name), c, _join(path, c.name) if path else c.name)
        for a in system.annotations:
            self.notes += read_annotation(a, AnnotationContext("System", path, self.error), self.settings)
        for el in system.elements:
            child = _join(path, el.name)
            problem = _segment_problem(el.name)
            if problem is not None:
                kind = "system" if isinstance(el, System) else "component"
                raise self.error(el.location, f"{kind} name {el.name!r} (in {path or 'the root system'}): {problem}")
            if isinstance(el, Component):
                if child in self.components:
                    raise self.error(el.location, f"component {child!r} defined twice (hierarchical names collide)")
                self.components[child] = (el, system)
                for c in el.connectors:
                    self._port(("c", child, c.name), c, f"{child}.{c.name}")
                for b in el.bindings:
                    self.set_names.append(b.set_name)
                for a in el.annotations:
                    self.notes += read_annotation(a, AnnotationContext("Component", child, self.error), self.settings)
            elif isinstance(el, System):
                self._walk(el, child, here)
        for i, conn in enumerate(system.connections):
            self._edge(system, path, here, i, conn)

    def _port(self, key: PortKey, c: Connector, label: str) -> _Port:
        port = _Port(key, c.type, c.unit, label, c.kind)
        self.ports[key] = port
        return port

    def _end(self, system: System, path: str, dictionaries, where: str, side: str,
             element: Optional[str], name: str) -> tuple[_Port, Optional[str]]:
        """The port at one end of a connection and its role (source/destination/None: either)."""
        if element is None:
            con = next((c for c in system.connectors if c.name == name), None)
            if con is None:
                raise self.error(where, f"{side}Connector {name!r} without {side}Element: system "
                                 f"{system.name!r} has no such connector")
            role = "source" if con.kind in _SYSTEM_SOURCE else None if con.kind is Kind.INOUT else "destination"
            return self.ports[("s", path, name)], role
        el = next((e for e in system.elements if e.name == element), None)
        if el is None:
            raise self.error(where, f"{side}Element {element!r}: unknown component")
        con = next((c for c in el.connectors if c.name == name), None)
        if con is None:
            raise self.error(where, f"{side}Connector {name!r}: component {element!r} has no such connector")
        if isinstance(el, DictionaryReference):
            owner = next((p for p, s in reversed(dictionaries) for d in s.dictionaries if d.name == el.dictionary), None)
            if owner is None:
                raise self.error(el.location, f"signal dictionary reference {el.name!r}: no signal dictionary "
                                 f"{el.dictionary!r} in this system or an enclosing one")
            (dictionary,) = [d for p, s in dictionaries if p == owner for d in s.dictionaries if d.name == el.dictionary]
            entry = next((e for e in dictionary.entries if e.name == name), None)
            if entry is None:
                raise self.error(where, f"{side}Connector {name!r}: signal dictionary {el.dictionary!r} has no such entry")
            key = ("d", owner, el.dictionary, name)
            port = self.ports.get(key) or self.ports.setdefault(
                key, _Port(key, entry.type, entry.unit, f"{_join(owner, el.dictionary)}/{name}"))
            role = {Kind.INPUT: "destination", Kind.OUTPUT: "source"}.get(con.kind)
            return port, role
        role = "source" if con.kind in _ELEMENT_SOURCE else None if con.kind is Kind.INOUT else "destination"
        return self.ports[(("c" if isinstance(el, Component) else "s"), _join(path, element), name)], role

    def _edge(self, system: System, path: str, dictionaries, index: int, conn: Connection) -> None:
        where = f"{conn.location} (connection {index})"
        a, ra = self._end(system, path, dictionaries, where, "start", conn.start_element, conn.start_connector)
        b, rb = self._end(system, path, dictionaries, where, "end", conn.end_element, conn.end_connector)
        if "Clock" in (a.type, b.type):
            raise self.error(where, f"connects {a.label} to {b.label}: clock connections are not supported "
                             "(the master has no clocked partitions); clock connectors may be declared, not connected")
        if (ra, rb) in (("source", "destination"), ("source", None), (None, "destination"), (None, None)):
            src, dst = a, b
        elif (ra, rb) in (("destination", "source"), ("destination", None), (None, "source")):
            src, dst = b, a
        else:
            raise self.error(where, f"connects {a.label} ({a.kind.value if a.kind else 'entry'}) to {b.label} "
                             f"({b.kind.value if b.kind else 'entry'}); need a data flow from one to the other "
                             "(e.g. an output and an input)")
        if dst.key in self.drivers:
            raise self.error(where, f"{dst.label} is driven by two connections")
        edge = _Edge(src, dst, conn, where)
        self.drivers[dst.key] = edge
        self.edges.append(edge)

    # -- connections
    def _resolve(self, port: _Port, seen: set) -> Optional[tuple[_Port, list[_Edge]]]:
        """The port at the start of the chain that feeds ``port``, and the chain's edges
        (first to last); None if nothing feeds it."""
        chain: list[_Edge] = []
        while port.key in self.drivers:
            if port.key in seen:
                raise self.error(self.drivers[port.key].where, f"connections form a cycle through {port.label}")
            seen.add(port.key)
            edge = self.drivers[port.key]
            chain.insert(0, edge)
            port = edge.source
        return (port, chain) if chain else None

    def _connections(self) -> tuple[list[SspConnection], dict[PortKey, tuple[_Port, list[_Edge]]]]:
        """The FMU-to-FMU connections, and for every FMU input fed from a system connector
        nothing drives (a system parameter) the start of its chain."""
        connections: list[SspConnection] = []
        fed: dict[PortKey, tuple[_Port, list[_Edge]]] = {}
        for edge in self.edges:
            target = edge.target
            if target.key[0] != "c":
                continue
            start, chain = self._resolve(target, set())
            if start.key[0] != "c":
                fed[target.key] = (start, chain)
                continue
            value = self._compose(start.unit, chain)
            mapping = tuple(value.mapping.items()) if value.mapping else ()
            connections.append(SspConnection(VariableRef(start.key[1], start.key[2]),
                                             VariableRef(target.key[1], target.key[2]),
                                             value.factor, value.offset, mapping, value.names))
        return connections, fed

    def _compose(self, unit: Optional[str], chain: list[_Edge], value: Optional[_Chain] = None) -> _Chain:
        value = value or _Chain(unit)
        for edge in chain:
            conn = edge.connection
            self._convert(value, edge.target.unit, conn.suppress_unit_conversion, conn.transformation, edge.where)
            if conn.transformation is not None:
                self._check_types(conn.transformation, edge)
                self._transform(value, conn.transformation, edge.where)
        return value

    def _convert(self, value: _Chain, unit: Optional[str], suppress: bool, transformation: Optional[Transformation],
                 where: str) -> None:
        if unit and value.unit and unit != value.unit and not suppress:
            a, b = self.units.get(value.unit), self.units.get(unit)
            if a is None or b is None:
                if transformation is None:
                    raise self.error(where, f"units differ ({value.unit} -> {unit}) and are not both defined in "
                                     "ssd:Units: add an ssc:LinearTransformation or suppressUnitConversion")
                self.notes.append(f"{where}: units {value.unit} -> {unit} are not both defined in ssd:Units: "
                                  "the transformation alone converts")
            elif a.exponents != b.exponents:
                raise self.error(where, f"incompatible units {value.unit} -> {unit}")
            else:
                f, o = conversion(a, b)
                value.factor, value.offset = f * value.factor, f * value.offset + o
        if unit:
            value.unit = unit

    def _transform(self, value: _Chain, t: Transformation, where: str) -> None:
        if t.kind is TransformationKind.LINEAR:
            if value.mapping:
                raise self.error(where, "a LinearTransformation after a mapping transformation on one chain")
            value.factor, value.offset = t.factor * value.factor, t.factor * value.offset + t.offset
            return
        names = t.kind is TransformationKind.ENUMERATION
        if value.mapping is not None and value.names != names:
            raise self.error(where, "enumeration item maps and integer maps on one chain of connections are not "
                             "supported together")
        step = dict(t.entries)
        first = value.mapping or {}
        keys = list(first) + [k for k in step if k not in first]
        value.mapping = {k: step.get(first.get(k, k), first.get(k, k)) for k in keys}
        value.names = names

    def _check_types(self, t: Transformation, edge: _Edge) -> None:
        allowed = {TransformationKind.LINEAR: _REAL_TYPES, TransformationKind.BOOLEAN: {"Boolean"},
                   TransformationKind.INTEGER: _INTEGER_TYPES, TransformationKind.ENUMERATION: {"Enumeration"}}[t.kind]
        for port in (edge.source, edge.target):
            if port.type not in allowed:
                raise self.error(f"{t.location}", f"{t.kind.value} on {port.label} of type {port.type} "
                                 f"(valid for {', '.join(sorted(allowed))})")

    # -- parameters
    def _parameters(self, fed) -> dict[str, dict[str, Value]]:
        bound = self._bound(self.doc.system, "")
        values: dict[str, dict[str, Value]] = {}
        for key, (param, chain) in bound.items():
            if key[0] == "c":
                values.setdefault(key[1], {})[key[2]] = (param, chain)
        for target, (start, chain) in fed.items():
            if start.key in bound:
                param, pre = bound[start.key]
                values.setdefault(target[1], {})[target[2]] = (param, pre + chain)
            else:
                self.notes.append(f"{chain[0].where}: {self.ports[target].label} is fed by {start.label}, which "
                                  "nothing drives or binds: it keeps its start value")
        out: dict[str, dict[str, Value]] = {}
        for comp, params in values.items():
            out[comp] = {name: self._apply(p, comp, name, chain) for name, (p, chain) in params.items()}
        return out

    def _apply(self, param: Parameter, comp: str, name: str, chain: list) -> Value:
        """A parameter's value after unit conversion and transformations of its mapping
        entry and of the connections from a system parameter connector."""
        value = _Chain(param.unit)
        port = self.ports.get(("c", comp, name))
        for step in chain:
            if isinstance(step, _Edge):
                self._convert(value, step.source.unit, False, None, step.where)  # into the system connector's unit
                self._compose(None, [step], value)
            else:  # (suppress, transformation, where) of a mapping entry: to the target's unit, then transformed
                suppress, t, where = step
                self._convert(value, port.unit if port is not None else None, suppress, t, where)
                if t is not None:
                    self._transform(value, t, where)
        if port is not None and port.type in _REAL_TYPES and isinstance(param.value, float):
            self._convert(value, port.unit, False, None, str(param.location))
        v = param.value
        if isinstance(v, float):
            v = value.factor * v + value.offset
            if not math.isfinite(v):
                raise self.error(param.location, f"parameter {param.name!r}: the transformed value is not finite")
        elif value.mapping is not None and not isinstance(v, list):
            v = value.mapping.get(v, v)
        return v

    def _bound(self, system: System, path: str) -> dict[PortKey, tuple[Parameter, list]]:
        """Bound values by port key: elements' bindings first, then this system's (which win)."""
        result: dict[PortKey, tuple[Parameter, list]] = {}
        for el in system.elements:
            child = _join(path, el.name)
            if isinstance(el, Component):
                for b in el.bindings:
                    for name, param, steps in self._binding_values(b):
                        result[("c", child, name)] = (param, steps)
            elif isinstance(el, System):
                result.update(self._bound(el, child))
        for b in system.bindings:
            for name, param, steps in self._binding_values(b):
                keys = self._names(system, path, name)
                if not keys:
                    raise self.error(param.location, f"system parameter {name!r} names no component "
                                     f"(no connector or element of system {system.name!r})")
                for key in keys:
                    result[key] = (param, steps)
        return result

    def _binding_values(self, b: Binding):
        """(name, parameter, mapping steps) of one binding: prefix, then the mapping."""
        if self.parameter_set is not None and b.set_name != self.parameter_set:
            return
        for name, unit in b.units:
            self.units.setdefault(name, unit)
        by_name = {b.prefix + p.name: p for p in b.parameters}
        if not b.mapping:
            for name, p in by_name.items():
                yield name, p, []
            return
        unmatched = []
        for m in b.mapping:
            p = by_name.get(b.prefix + m.source)
            if p is None:  # e.g. OMSimulator's placeholder entries source=""
                unmatched.append(m)
                continue
            yield m.target, p, [(m.suppress_unit_conversion, m.transformation, str(m.location))]
        if unmatched:
            self.notes.append(f"{unmatched[0].location}: {len(unmatched)} mapping entr"
                              f"{'y' if len(unmatched) == 1 else 'ies'} whose source names no parameter of the "
                              f"set bound at {b.location} ignored (first: source {unmatched[0].source!r} -> "
                              f"{unmatched[0].target!r})")

    def _names(self, system: System, path: str, name: str) -> list[PortKey]:
        """The ports a hierarchical name means inside ``system`` (all of them, SSP's punning)."""
        keys: list[PortKey] = []
        if any(c.name == name for c in system.connectors):
            keys.append(("s", path, name))
        for el in system.elements:
            if not name.startswith(el.name + "."):
                continue
            rest = name[len(el.name) + 1:]
            if isinstance(el, Component):
                keys.append(("c", _join(path, el.name), rest))
            elif isinstance(el, System):
                keys += self._names(el, _join(path, el.name), rest)
        return keys


def flatten(archive: Path, document: Document, extracted: Optional[Path],
            parameter_set: Optional[str] = None) -> SspSystem:
    """The master's flat system of ``document`` (see the module's rules)."""
    return Flattener(archive, document, extracted, parameter_set).flatten()
