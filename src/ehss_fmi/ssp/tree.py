"""An SSP archive as read, before flattening: the nodes of the system structure, each with
the place it was read from (:class:`Location`: archive entry and line).

:mod:`.parse` builds this tree from the XML (every construct one node), :mod:`.flatten`
turns it into the master's components and connections in one place. Nothing here knows
XML or the master.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Optional, Union

from .model import SspUnit

Value = Union[float, int, bool, str, list]
"""A parameter value as read: Real float, Integer int, Boolean bool, String/Binary/Enumeration str, an SSP 2.0 array a flat list."""


@dataclass(frozen=True)
class Location:
    """Where a node was read: the archive entry and the line in it (None: the whole entry)."""

    entry: str
    line: Optional[int] = None

    def __str__(self) -> str:
        return self.entry if self.line is None else f"{self.entry} line {self.line}"


class Kind(enum.Enum):
    """``ssd:Connector/@kind`` (SSP 1.0 and 2.0)."""

    INPUT = "input"
    OUTPUT = "output"
    PARAMETER = "parameter"
    CALCULATED_PARAMETER = "calculatedParameter"
    STRUCTURAL_PARAMETER = "structuralParameter"
    CONSTANT = "constant"
    LOCAL = "local"
    INOUT = "inout"


@dataclass(frozen=True)
class Connector:
    """An ``ssd:Connector`` of a component or a system: ``type`` Real, Integer, Float64, ...,
    ``enumeration`` the ``ssc:Enumeration/@name``, ``dimensions`` the sizes of an SSP 2.0
    array connector (None: size given by a connector, ``sizeConnector``)."""

    name: str
    kind: Kind
    type: str
    location: Location
    unit: Optional[str] = None
    enumeration: Optional[str] = None
    dimensions: tuple[Optional[int], ...] = ()


class TransformationKind(enum.Enum):
    LINEAR = "LinearTransformation"
    BOOLEAN = "BooleanMappingTransformation"
    INTEGER = "IntegerMappingTransformation"
    ENUMERATION = "EnumerationMappingTransformation"


@dataclass(frozen=True)
class Transformation:
    """An ``ssc:*Transformation``: linear ``target = factor * source + offset`` (after unit
    conversion), or a partial map of values (``entries``: source -> target; values not
    listed pass unchanged). Enumeration maps hold item names."""

    kind: TransformationKind
    location: Location
    factor: float = 1.0
    offset: float = 0.0
    entries: tuple[tuple[Value, Value], ...] = ()


@dataclass(frozen=True)
class Connection:
    """An ``ssd:Connection``; an end without element is a connector of the enclosing system."""

    start_element: Optional[str]
    start_connector: str
    end_element: Optional[str]
    end_connector: str
    location: Location
    suppress_unit_conversion: bool = False
    transformation: Optional[Transformation] = None


@dataclass(frozen=True)
class Parameter:
    """One ``ssv:Parameter`` of a parameter set."""

    name: str
    type: str
    value: Value
    location: Location
    unit: Optional[str] = None


@dataclass(frozen=True)
class MappingEntry:
    """One ``ssm:MappingEntry``: the parameter ``source`` of the set is applied as ``target``,
    with an optional transformation (after unit conversion, unless suppressed)."""

    source: str
    target: str
    location: Location
    suppress_unit_conversion: bool = False
    transformation: Optional[Transformation] = None


@dataclass(frozen=True)
class Binding:
    """An ``ssd:ParameterBinding``: a parameter set (``set_name`` its ``ssv:ParameterSet/@name``),
    its ``prefix`` (prepended to every name), and the mapping of an ``ssd:ParameterMapping``."""

    parameters: tuple[Parameter, ...]
    location: Location
    set_name: str = ""
    prefix: str = ""
    mapping: tuple[MappingEntry, ...] = ()
    units: tuple[tuple[str, SspUnit], ...] = ()
    """The ``ssv:Units`` of the parameter set (file scope)."""


@dataclass(frozen=True)
class Annotation:
    """An ``ssc:Annotation``: its ``type``, the element it annotates (``owner``, local name),
    and its XML content (an lxml element, read by the handler registered for the type)."""

    type: str
    owner: str
    location: Location
    element: object = field(compare=False, repr=False)


@dataclass(frozen=True)
class Component:
    """An ``ssd:Component`` of FMU type (``source``: the archive entry of the FMU)."""

    name: str
    source: str
    location: Location
    connectors: tuple[Connector, ...] = ()
    bindings: tuple[Binding, ...] = ()
    annotations: tuple[Annotation, ...] = ()


@dataclass(frozen=True)
class DictionaryEntry:
    """An ``ssb:DictionaryEntry``: one signal of a signal dictionary."""

    name: str
    type: str
    location: Location
    unit: Optional[str] = None


@dataclass(frozen=True)
class SignalDictionary:
    """An ``ssd:SignalDictionary`` (inline or an ``.ssb`` entry)."""

    name: str
    entries: tuple[DictionaryEntry, ...]
    location: Location


@dataclass(frozen=True)
class DictionaryReference:
    """An ``ssd:SignalDictionaryReference`` element: its connectors are entries of ``dictionary``."""

    name: str
    dictionary: str
    location: Location
    connectors: tuple[Connector, ...] = ()


@dataclass(frozen=True)
class System:
    """An ``ssd:System`` (the root, a nested system, or the root of a nested ``.ssd``)."""

    name: str
    location: Location
    connectors: tuple[Connector, ...] = ()
    elements: tuple[Union[Component, System, DictionaryReference], ...] = ()
    connections: tuple[Connection, ...] = ()
    bindings: tuple[Binding, ...] = ()
    dictionaries: tuple[SignalDictionary, ...] = ()
    annotations: tuple[Annotation, ...] = ()
    units: tuple[tuple[str, SspUnit], ...] = ()
    """The ``ssd:Units`` of the file this system was read from."""


Element = Union[Component, System, DictionaryReference]


@dataclass(frozen=True)
class Document:
    """A ``SystemStructure.ssd``: version 1.0 or 2.0, the root system, the default experiment."""

    name: str
    version: str
    system: System
    location: Location
    start: Optional[float] = None
    stop: Optional[float] = None
    annotations: tuple[Annotation, ...] = ()
    """Annotations of the DefaultExperiment."""
    notes: tuple[str, ...] = ()
    """What the reader ignored (descriptive elements), one line each."""
