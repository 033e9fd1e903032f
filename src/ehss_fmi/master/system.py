"""Layer 4: system definition (components, connections) and its validation."""

from __future__ import annotations

import dataclasses
import logging
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from ..archive_limits import Limits
from ..notes import NOTE
from ..terminal import has_controls
from . import capabilities, units
from .errors import DefinitionError, FmuLoadError, Problem, SystemConsistencyError
from .fmi import FmiType, FmuDescription, Kind, VariableInfo, describe_fmu, lossless

_LOG = logging.getLogger(__name__)

UNCONNECTED = "unconnected input keeps the value"
"""How the note on an unconnected input (that the scenario does not set) begins."""
_NOTE_INPUTS = 8
"""Unconnected inputs the note names (the others are counted)."""

_SETTABLE_CAUSALITIES = frozenset({"parameter", "input", "structuralParameter"})
_SOURCE_CAUSALITIES = frozenset({"output"})


def component_name_problem(name: object) -> str | None:
    """Why ``name`` cannot name a component, or None when it can.

    A component name is a path of segments joined by dots (the components of nested SSP
    systems, ``SuT.edrive_mass``); a segment is any text other tools accept
    (``DC-Motor``, ``Motor 1``) that is not empty and has no dot, no control or
    bidirectional formatting character and no leading or trailing whitespace. Results
    are named ``component.variable``; :meth:`VariableRef.parse` with the system's
    component names splits such a text after the longest component name it starts with.
    A component name never becomes a path by itself (FMU extraction folders sanitise it).
    TOML scenarios keep the stricter rule of identifiers (``scenario.py``).
    """
    if not isinstance(name, str) or not name:
        return "must be a non-empty string"
    if has_controls(name):
        return "contains a control or formatting character"
    for segment in name.split("."):
        if not segment:
            return "has an empty segment ('.' separates the path of a nested component)"
        if segment != segment.strip():
            return f"segment {segment!r} begins or ends with whitespace"
    return None


def component_name_ok(name: object) -> bool:
    """True when ``name`` can name a component (:func:`component_name_problem`)."""
    return component_name_problem(name) is None


@dataclass(frozen=True, order=True)
class VariableRef:
    """A variable of a component, written ``"component.variable"``.

    Only the first dot separates the component; the variable name may itself
    contain dots (structured names such as ``"plant.valve.x"``). A component of a nested
    SSP system is named by its path (``"SuT.edrive_mass"``, see :func:`component_name_problem`);
    :meth:`parse` with ``components`` finds the longest component name a text starts with.
    """

    component: str
    name: str

    def __post_init__(self) -> None:
        problem = component_name_problem(self.component)
        if problem is not None:
            raise DefinitionError(f"invalid component name {self.component!r} in variable reference: {problem}")
        if not self.name:
            raise DefinitionError(f"empty variable name in reference to component {self.component!r}")

    @classmethod
    def parse(cls, text: str | VariableRef, components: Iterable[str] = ()) -> VariableRef:
        """Parse ``"plant.x"``; a :class:`VariableRef` is returned unchanged. With
        ``components`` (the system's component names), ``"SuT.mass.x"`` is split after the
        longest of them it starts with (``SuT.mass`` . ``x``)."""
        if isinstance(text, VariableRef):
            return text
        if not isinstance(text, str):
            raise DefinitionError(f"variable reference must be a string, got {text!r}")
        for name in sorted((c for c in components if "." in c), key=len, reverse=True):
            if text.startswith(name + ".") and len(text) > len(name) + 1:
                return cls(name, text[len(name) + 1:])
        component, dot, name = text.partition(".")
        if not dot or not component or not name:
            raise DefinitionError(f"variable reference {text!r} must look like 'component.variable'")
        return cls(component, name)

    def __str__(self) -> str:
        return f"{self.component}.{self.name}"


@dataclass(frozen=True)
class Connection:
    """``target = scale * source + offset`` at every communication point.

    ``scale``/``offset`` given explicitly (e.g. ``scale=1e-3`` for mm -> m) override
    the declared units (:attr:`explicit`); left out (None), the master derives them
    from the units of both ends (:mod:`ehss_fmi.master.units`,
    :meth:`System.converted_connections`). After construction both are floats.

    Both ends have the same value type (FMI 2.0 Real = FMI 3.0 Float64, Integer = Int32),
    unless ``convert`` is True: then a lossless conversion is allowed (see
    :func:`ehss_fmi.master.fmi.lossless`: Int16 -> Int32, Int32 -> Float64, Boolean -> Int8,
    Float32 -> Float64, ...). Lossy conversions are always refused. Scale and offset apply
    to floating-point targets only. ``mapping`` (Boolean, Integer, Enumeration values:
    ``(source, target)`` pairs, an SSP mapping transformation) replaces each listed source
    value by its target; values not listed pass unchanged. ``enumeration_as_integer`` (SSP: "the
    underlying type of an Enumeration connector is the same as for Integer") lets an
    integer and an enumeration stored alike (FMI 2.0 Integer and Enumeration, FMI 3.0 Int64
    and Enumeration) connect either way; a value that is no item passes as it is, as in
    OMSimulator.
    """

    source: VariableRef
    target: VariableRef
    scale: float | None = None
    offset: float | None = None
    convert: bool = False
    mapping: tuple[tuple[int, int], ...] = ()
    enumeration_as_integer: bool = False

    explicit: bool = field(init=False, default=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "source", VariableRef.parse(self.source))
        object.__setattr__(self, "target", VariableRef.parse(self.target))
        object.__setattr__(self, "explicit", self.scale is not None or self.offset is not None)
        object.__setattr__(self, "scale", 1.0 if self.scale is None else self.scale)
        object.__setattr__(self, "offset", 0.0 if self.offset is None else self.offset)
        for label in ("scale", "offset"):
            value = getattr(self, label)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise DefinitionError(f"connection {self.source} -> {self.target}: {label} must be a finite number, got {value!r}")
            object.__setattr__(self, label, float(value))
        if not isinstance(self.convert, bool):
            raise DefinitionError(f"connection {self.source} -> {self.target}: convert must be true or false, got {self.convert!r}")
        pairs = tuple(dict(self.mapping or ()).items())
        for a, b in pairs:
            if not all(isinstance(v, int) for v in (a, b)):  # bool is an int
                raise DefinitionError(f"connection {self.source} -> {self.target}: mapping {a!r} -> {b!r} "
                                      "must map integers or booleans")
        if pairs and self.explicit and (self.scale != 1.0 or self.offset != 0.0):
            raise DefinitionError(f"connection {self.source} -> {self.target}: a value mapping and a scale/offset "
                                  "on one connection")
        object.__setattr__(self, "mapping", pairs)

    @property
    def converts(self) -> bool:
        """True when the connection applies a scale or an offset."""
        return self.scale != 1.0 or self.offset != 0.0


@dataclass(frozen=True)
class Component:
    """One FMU instance in the system.

    ``parameters`` are set (by variable name) before initialization: numbers, booleans,
    strings (String variables, enumeration item names, hex for Binary) or lists for
    FMI 3.0 arrays; each value is checked against its variable's type by
    :meth:`System.validate` (integers must be exact). ``step_multiple = k`` makes the
    component step every k macro steps with a step of k * h (multi-rate). ``units`` declares units for variables the FMU gives
    none (``{"i_cmd": "mA"}``; see :mod:`ehss_fmi.master.units`), ``descriptions``
    describes them. ``event_mode``/``early_return`` ask an FMI 3.0 FMU for event mode
    and early return from doStep (never asked otherwise). ``isolate`` runs the FMU in a
    process of its own (:mod:`ehss_fmi.master.isolation`): a crash there ends the run
    with :class:`~ehss_fmi.master.errors.FmuCrashed`, not the master.
    """

    name: str
    fmu_path: Path
    parameters: Mapping[str, Any] | None = None
    step_multiple: int = 1
    units: Mapping[str, str] | None = None
    descriptions: Mapping[str, str] | None = None
    event_mode: bool = False
    early_return: bool = False
    isolate: bool = False

    def __post_init__(self) -> None:
        problem = component_name_problem(self.name)
        if problem is not None:
            raise DefinitionError(f"component name {self.name!r}: {problem}")
        object.__setattr__(self, "fmu_path", Path(self.fmu_path))
        params = dict(self.parameters or {})
        for key, value in params.items():
            if not _plain_value(value):
                raise DefinitionError(f"component {self.name}: parameter {key} = {value!r} must be a number, "
                                      "boolean, string or list of them")
        object.__setattr__(self, "parameters", MappingProxyType(params))
        k = self.step_multiple
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise DefinitionError(f"component {self.name}: step_multiple = {k!r} must be an integer >= 1")
        for label in ("units", "descriptions"):
            table = dict(getattr(self, label) or {})
            for key, text in table.items():
                if not isinstance(key, str) or not isinstance(text, str):
                    raise DefinitionError(f"component {self.name}: {label}.{key} = {text!r} must be a string")
            object.__setattr__(self, label, MappingProxyType(table))
        for label in ("event_mode", "early_return", "isolate"):
            if not isinstance(getattr(self, label), bool):
                raise DefinitionError(f"component {self.name}: {label} = {getattr(self, label)!r} must be true or false")

    def replace(self, *, fmu_path: Path | str | None = None, parameters: Mapping[str, float] | None = None) -> Component:
        """A copy with another FMU and/or parameters (parameters are merged)."""
        merged = dict(self.parameters or {})
        merged.update(parameters or {})
        return dataclasses.replace(self, fmu_path=Path(fmu_path) if fmu_path is not None else self.fmu_path,
                                   parameters=merged)


@dataclass(frozen=True)
class UnconnectedInput:
    """An input no connection drives; it keeps ``start`` (text: the scenario's value for it,
    else the start value from the XML; None if neither)."""

    variable: VariableRef
    start: str | None

    def __str__(self) -> str:
        return f"{self.variable} (keeps value {self.start})"


@dataclass(frozen=True)
class ValidationReport:
    """Result of a successful :meth:`System.validate`: only warnings remain."""

    warnings: tuple[Problem, ...] = field(default_factory=tuple)


_RELATIVE: dict[int, tuple[FmuDescription, frozenset[str]]] = {}
""":func:`units.relative_quantities` (which reads the model description's XML again) per
description: :func:`describe_fmu` gives one object per version of a file, so the systems
made of one scenario (its roles' and its run's) read each FMU once; the description is
kept with its result, so its id is not reused while the entry exists."""
_RELATIVE_KEPT = 64


class System:
    """Components and connections; validated before the first step.

    The constructor accepts the whole definition and defers all checks to
    :meth:`validate` (so that every problem is reported at once); the
    incremental :meth:`connect` checks immediately that the target is not
    already driven.
    """

    def __init__(self, components: Iterable[Component] = (), connections: Iterable[Connection] = ()) -> None:
        self._components: dict[str, Component] = {}
        self._duplicate_components: list[str] = []
        for comp in components:
            self._add(comp)
        self._connections: list[Connection] = list(connections)
        self._descriptions: dict[Path, FmuDescription | FmuLoadError] = {}
        self._resolved: dict[Path, Path] = {}

    def _add(self, comp: Component) -> None:
        if comp.name in self._components:
            self._duplicate_components.append(comp.name)
        self._components[comp.name] = comp

    # -- building
    def add_component(self, component: Component) -> None:
        """Add a component; its name must be new."""
        if component.name in self._components:
            raise SystemConsistencyError([Problem(f"components.{component.name}", "component defined twice")])
        self._components[component.name] = component

    def connect(self, connection: Connection) -> None:
        """Add a connection; raises if its target input is already driven."""
        for i, other in enumerate(self._connections):
            if other.target == connection.target:
                raise SystemConsistencyError(
                    [Problem(f"connections[{len(self._connections)}].target", f"{connection.target} is already driven by connections[{i}] ({other.source})")]
                )
        self._connections.append(connection)

    @property
    def components(self) -> tuple[Component, ...]:
        """Components in definition order."""
        return tuple(self._components.values())

    @property
    def connections(self) -> tuple[Connection, ...]:
        """Connections in definition order (indices match problem paths)."""
        return tuple(self._connections)

    def component(self, name: str) -> Component:
        """The component called ``name`` (KeyError if unknown)."""
        return self._components[name]

    # -- model descriptions
    def description(self, name: str) -> FmuDescription:
        """The parsed model description of component ``name`` (cached)."""
        found = self._describe(self._components[name])
        if isinstance(found, FmuLoadError):
            raise found
        return found

    def describe_or_error(self, comp: Component) -> FmuDescription | FmuLoadError:
        """The description of ``comp``'s FMU, or the load error (cached; never raises it)."""
        return self._describe(comp)

    def _describe(self, comp: Component) -> FmuDescription | FmuLoadError:
        key = self._resolved.get(comp.fmu_path)
        if key is None:  # resolved once per path: the checks ask for every variable
            key = self._resolved[comp.fmu_path] = comp.fmu_path.resolve()
        if key not in self._descriptions:
            try:
                self._descriptions[key] = describe_fmu(key)
            except FmuLoadError as exc:
                self._descriptions[key] = exc
        return self._descriptions[key]

    def isolated(self) -> frozenset[str]:
        """Names of the components whose FMU runs in a process of its own: those that set
        ``isolate``, and those isolated automatically (:func:`capabilities.auto_isolated`)."""
        auto = capabilities.auto_isolated(self._components.values(), self._describe)
        return frozenset(c.name for c in self._components.values() if c.isolate) | frozenset(auto)

    # -- checks
    def unconnected_inputs(self) -> list[UnconnectedInput]:
        """Inputs that no connection drives, with the value they keep: the component's
        parameter value when the scenario sets the input as a constant, else the FMU's start."""
        driven = {c.target for c in self._connections}
        result = []
        for comp in self._components.values():
            desc = self._describe(comp)
            if isinstance(desc, FmuLoadError):
                continue
            given = comp.parameters or {}
            for var in desc.inputs():
                ref = VariableRef(comp.name, var.name)
                if ref not in driven:
                    value = repr(given[var.name]) if var.name in given else var.start
                    result.append(UnconnectedInput(ref, value))
        return result

    def size_problems(self) -> list[Problem]:
        """What is too large to start with (:mod:`ehss_fmi.archive_limits`): more components
        or connections than a system may have (checked before any FMU is read), or FMU
        extractions (one per component) that add up to more than the total; the message
        gives the count or the estimate."""
        limits = Limits.from_env()
        components, connections = len(self._components), len(self._connections)
        if components > limits.components:
            return [Problem("components", f"{components} components, more than a system may have "
                                          f"({limits.count_hint()})")]
        if connections > limits.connections:
            return [Problem("connections", f"{connections} connections, more than a system may have "
                                           f"({limits.count_hint()})")]
        sizes = {}
        for comp in self._components.values():
            desc = self._describe(comp)
            if not isinstance(desc, FmuLoadError):
                sizes[comp.name] = (desc.unpacked_bytes, desc.path)
        total = sum(size for size, _ in sizes.values())
        if total <= limits.total:
            return []
        largest = max(sizes, key=lambda name: sizes[name][0])
        return [Problem("components", f"the {len(sizes)} components extract their FMUs to about "
                                      f"{total / 1e6:.0f} MB in all (each component its own copy; "
                                      f"the largest, {largest}, {sizes[largest][0] / 1e6:.1f} MB of "
                                      f"{sizes[largest][1].name}), more than the total an "
                                      f"extraction may write ({limits.hint()})")]

    def problems(self) -> tuple[list[Problem], list[Problem]]:
        """All ``(errors, warnings)`` of the definition, without raising."""
        too_large = self.size_problems()
        if too_large:  # nothing else is looked at: that would be the work the limit avoids
            return too_large, []
        errors: list[Problem] = [Problem(f"components.{n}", "component defined twice") for n in self._duplicate_components]
        for comp in self._components.values():
            errors.extend(self._component_problems(comp))
        seen: dict[VariableRef, int] = {}
        driven: dict[tuple[str, str], dict[int, int]] = {}  # (component, variable) -> {element: connection}
        unit_warnings: list[Problem] = []
        for i, conn in enumerate(self._connections):
            found = self._connection_problems(i, conn)
            errors.extend(found)
            if not found and self._resolvable(conn):
                decided = self._connection_units(conn)
                if decided.error:
                    errors.append(Problem(f"connections[{i}]", decided.error))
                if decided.warning:
                    unit_warnings.append(Problem(f"connections[{i}]", decided.warning))
            if conn.target in seen:
                errors.append(Problem(f"connections[{i}].target", f"{conn.target} is already driven by connections[{seen[conn.target]}]"))
            else:
                seen[conn.target] = i
                if not found:
                    errors.extend(self._overlap(i, conn, driven))
        # An input the scenario sets to a value is a deliberate constant: listed by
        # unconnected_inputs(), but no warning.
        warnings = [Problem(f"components.{u.variable.component}.inputs.{u.variable.name}",
                            f"{UNCONNECTED} {u.start if u.start != '' else repr('')}")  # an empty String
                    for u in self.unconnected_inputs()
                    if u.variable.name not in (self._components[u.variable.component].parameters or {})]
        more_errors, more_warnings = capabilities.system_problems(self._components.values(), self._describe)
        return errors + more_errors, warnings + unit_warnings + more_warnings

    def _overlap(self, i: int, conn: Connection, driven: dict[tuple[str, str], dict[int, int]]) -> list[Problem]:
        """An array input driven whole and by element (or one element spelled twice)."""
        try:
            found = self.resolve(conn.target)
        except (ValueError, KeyError, FmuLoadError):
            return []
        elements = range(found.size) if found.element is None else [found.element]
        taken = driven.setdefault((conn.target.component, found.variable.name), {})
        clash = next((taken[e] for e in elements if e in taken), None)
        if clash is not None:
            return [Problem(f"connections[{i}].target", f"{conn.target} overlaps the input driven by connections[{clash}]")]
        taken.update({e: i for e in elements})
        return []

    def validate(self) -> ValidationReport:
        """Check everything at once; raise :class:`SystemConsistencyError` listing all errors.

        Warnings are logged and returned; an unconnected input with its start value is
        expected (e.g. no external force) and logged as a note (:mod:`ehss_fmi.notes`;
        setting the input's value in the component's parameters silences it).
        """
        errors, warnings = self.problems()
        if errors:
            raise SystemConsistencyError(errors)
        self.log_warnings(warnings)
        return ValidationReport(tuple(warnings))

    @staticmethod
    def log_warnings(warnings: Iterable[Problem]) -> None:
        """Log warnings as :meth:`validate` does; the unconnected inputs as one note (an
        expected situation: a system of vendor FMUs may leave dozens at their start values)
        and the components isolated automatically as notes."""
        unconnected = []
        for w in warnings:
            if w.message.startswith(UNCONNECTED):
                unconnected.append(w)
            elif w.message.endswith(capabilities.AUTO_ISOLATED):  # done for the user: a note
                _LOG.info("%s", w, extra=NOTE)
            else:
                _LOG.warning("%s", w)
        if len(unconnected) == 1:
            _LOG.info("%s (set it in the component's parameters to silence this note)", unconnected[0],
                      extra=NOTE)
        elif unconnected:
            shown = [f"{w.path.removeprefix('components.').replace('.inputs.', '.')} = "
                     f"{w.message[len(UNCONNECTED) + 1:]}" for w in unconnected[:_NOTE_INPUTS]]
            more = len(unconnected) - len(shown)
            _LOG.info("%d unconnected inputs keep their start values (set them in the components' "
                      "parameters to silence this note): %s%s", len(unconnected), ", ".join(shown),
                      f" and {more} more" if more else "", extra=NOTE)

    def _component_problems(self, comp: Component) -> list[Problem]:
        desc = self._describe(comp)
        if isinstance(desc, FmuLoadError):
            return [Problem(f"components.{comp.name}.fmu", desc.reason + f" ({desc.path})")]
        problems = self._declaration_problems(comp, desc)
        given = comp.parameters or {}
        for pname, value in given.items():
            path = f"components.{comp.name}.parameters.{pname}"
            var = desc.variables.get(pname)
            if var is None:
                problems.append(Problem(path, f"{desc.model_name} has no variable {pname!r}"))
            elif var.causality not in _SETTABLE_CAUSALITIES or var.variability == "constant":
                problems.append(Problem(path, f"{pname!r} is a {var.variability} {var.causality}, not a settable parameter"))
            else:
                _, error = coerce_value(var, value, desc.shape(pname, given) if var.is_array else ())
                if error:
                    problems.append(Problem(path, f"{value!r}: {error}"))
        return problems

    def parameter_values(self, name: str) -> tuple[dict[str, Any], dict[str, Any]]:
        """The parameters of component ``name`` converted to their FMI types, split into
        ``(structural, other)``: structural parameters (FMI 3.0) are set in configuration
        mode, before the others. Call after :meth:`validate`."""
        comp = self._components[name]
        desc = self.description(name)
        given = comp.parameters or {}
        structural, other = {}, {}
        for pname, value in given.items():
            var = desc.variables[pname]
            converted, error = coerce_value(var, value, desc.shape(pname, given) if var.is_array else ())
            if error:
                raise SystemConsistencyError([Problem(f"components.{name}.parameters.{pname}", f"{value!r}: {error}")])
            (structural if var.causality == "structuralParameter" else other)[pname] = converted
        return structural, other

    def resolve(self, ref: VariableRef) -> Resolved:
        """The variable (or element) ``ref`` names, with its shape under the component's
        parameters. Call after :meth:`validate` (KeyError/ValueError otherwise)."""
        comp = self._components[ref.component]
        found = resolve(self.description(ref.component), ref.name, comp.parameters)
        if not isinstance(found, Resolved):
            raise ValueError(f"{ref}: {found or 'no such variable'}")
        return found

    # -- units (ehss_fmi.master.units)
    def variable_unit(self, ref: VariableRef) -> units.VariableUnit:
        """The unit of ``ref``: the FMU's, else the one the component declares
        (``Component.units``), with its definition (None when unknown)."""
        comp = self._components[ref.component]
        desc = self._describe(comp)
        if isinstance(desc, FmuLoadError):
            return units.VariableUnit(str(ref), None, None)
        info = _variable_of(desc, ref.name)
        declared = (comp.units or {}).get(ref.name) if info is None else (comp.units or {}).get(info.name)
        name = info.unit if info is not None and info.unit else declared
        defs = self._unit_definitions(desc)
        relative = info is not None and info.name in self._relative_quantities(desc)
        return units.VariableUnit(str(ref), name or None, units.resolve(name, defs) if name else None,
                                  declared=bool(declared) and not (info is not None and info.unit), relative=relative)

    def variable_description(self, ref: VariableRef) -> str | None:
        """What ``ref`` is: the component's ``descriptions`` entry, else the FMU's
        description of the variable (of the array, for an element); None when neither."""
        comp = self._components[ref.component]
        info = None
        desc = self._describe(comp)
        if not isinstance(desc, FmuLoadError):
            info = _variable_of(desc, ref.name)
        name = info.name if info is not None else ref.name
        declared = (comp.descriptions or {}).get(name) or (comp.descriptions or {}).get(ref.name)
        if declared or info is None or isinstance(desc, FmuLoadError):
            return declared or None
        cache = self.__dict__.setdefault("_variable_texts", {})
        if desc.path not in cache:
            cache[desc.path] = {v.name: v.description for v in desc.model_description.modelVariables}
        return cache[desc.path].get(name) or None

    def _unit_definitions(self, desc: FmuDescription) -> dict[str, units.UnitDefinition | None]:
        key = desc.path
        cache = self.__dict__.setdefault("_unit_defs", {})
        if key not in cache:
            cache[key] = units.fmu_unit_definitions(desc.model_description)
        return cache[key]

    def _relative_quantities(self, desc: FmuDescription) -> frozenset[str]:
        found = _RELATIVE.get(id(desc))
        if found is None or found[0] is not desc:
            if len(_RELATIVE) >= _RELATIVE_KEPT:
                _RELATIVE.pop(next(iter(_RELATIVE)))
            found = _RELATIVE[id(desc)] = (desc, units.relative_quantities(desc.path))
        return found[1]

    def _declaration_problems(self, comp: Component, desc: FmuDescription) -> list[Problem]:
        problems = []
        defs = self._unit_definitions(desc)
        for vname, unit in (comp.units or {}).items():
            path = f"components.{comp.name}.units.{vname}"
            info = desc.variables.get(vname)
            if info is None:
                problems.append(Problem(path, f"{desc.model_name} has no variable {vname!r}"))
            elif info.type not in ("Real", "Float64", "Float32"):
                problems.append(Problem(path, f"{vname!r} is {info.type}; units apply to Real/Float variables"))
            elif info.unit and info.unit != unit:
                problems.append(Problem(path, f"{unit!r} conflicts with the unit {info.unit!r} that {desc.path.name} declares for {vname!r}"))
            elif units.resolve(unit, defs) is None:
                problems.append(Problem(path, f"unknown unit {unit!r}: use one the FMU defines or one of "
                                        f"{', '.join(units.KNOWN_UNITS)}"))
        for vname in comp.descriptions or {}:
            if vname not in desc.variables:
                problems.append(Problem(f"components.{comp.name}.descriptions.{vname}", f"{desc.model_name} has no variable {vname!r}"))
        return problems

    def _connection_units(self, conn: Connection) -> units.ConnectionUnits:
        return units.connection_units(self.variable_unit(conn.source), self.variable_unit(conn.target),
                                      conn.explicit, conn.scale, conn.offset)

    def _resolvable(self, conn: Connection) -> bool:
        for ref in (conn.source, conn.target):
            comp = self._components.get(ref.component)
            if comp is None:
                return False
            desc = self._describe(comp)
            if isinstance(desc, FmuLoadError) or _variable_of(desc, ref.name) is None:
                return False
        return True

    def converted_connections(self) -> tuple[Connection, ...]:
        """The connections with the scale/offset the units ask for (explicit ones as
        given); in definition order. Call after :meth:`validate`."""
        result = []
        for i, conn in enumerate(self._connections):
            if conn.explicit or not self._resolvable(conn):
                result.append(conn)
                continue
            decided = self._connection_units(conn)
            if decided.error:
                raise SystemConsistencyError([Problem(f"connections[{i}]", decided.error)])
            if (decided.scale, decided.offset) == (1.0, 0.0):
                result.append(conn)
            else:
                converted = dataclasses.replace(conn, scale=decided.scale, offset=decided.offset)
                object.__setattr__(converted, "explicit", False)
                result.append(converted)
        return tuple(result)

    def _lookup(self, ref: VariableRef, path: str) -> tuple[Resolved | None, list[Problem]]:
        comp = self._components.get(ref.component)
        if comp is None:
            return None, [Problem(path, f"unknown component {ref.component!r} in {ref}")]
        desc = self._describe(comp)
        if isinstance(desc, FmuLoadError):
            return None, []  # already reported under components.<name>.fmu
        found = resolve(desc, ref.name, comp.parameters)
        if found is None:
            return None, [Problem(path, f"component {ref.component!r} ({desc.model_name}) has no variable {ref.name!r}")]
        if isinstance(found, str):
            return None, [Problem(path, f"{ref}: {found}")]
        if found.type is None:
            return None, [Problem(path, f"{ref} is a {found.variable.type} variable; the master does not support "
                                        f"{found.variable.type} variables")]
        return found, []

    def _connection_problems(self, i: int, conn: Connection) -> list[Problem]:
        src, problems = self._lookup(conn.source, f"connections[{i}].source")
        dst, more = self._lookup(conn.target, f"connections[{i}].target")
        problems += more
        if src is not None and src.variable.causality not in _SOURCE_CAUSALITIES:
            problems.append(Problem(f"connections[{i}].source", f"{conn.source} has causality {src.variable.causality}, expected output"))
        if dst is not None and dst.variable.causality != "input":
            problems.append(Problem(f"connections[{i}].target", f"{conn.target} has causality {dst.variable.causality}, expected input"))
        if src is None or dst is None:
            return problems
        a, b = src.type, dst.type
        assert a is not None and b is not None
        path = f"connections[{i}]"
        same_integers = (conn.enumeration_as_integer and "Enumeration" in (a.value_type, b.value_type)
                         and a.kind is b.kind and a.store == b.store)
        if a.value_type != b.value_type and not same_integers:
            if not conn.convert:
                problems.append(Problem(path, f"type mismatch: {conn.source} is {src.variable.type}, {conn.target} is "
                                              f"{dst.variable.type}" + ("; set convert = true to convert (lossless)"
                                                                        if lossless(a, b) else "")))
            elif not lossless(a, b):
                problems.append(Problem(path, f"cannot convert {conn.source} ({src.variable.type}) to {conn.target} "
                                              f"({dst.variable.type}) without loss"))
        if src.value_shape != dst.value_shape:
            problems.append(Problem(path, f"shape mismatch: {conn.source} has shape {src.value_shape}, {conn.target} "
                                          f"has shape {dst.value_shape} (connect whole arrays of equal shape or single elements)"))
        if conn.converts and b.kind is not Kind.FLOAT:
            problems.append(Problem(path, f"scale/offset need a floating-point target; {conn.target} is {dst.variable.type}"))
        elif conn.converts and a.kind not in (Kind.FLOAT, Kind.INTEGER, Kind.BOOLEAN):
            problems.append(Problem(path, f"scale/offset need a numeric source; {conn.source} is {src.variable.type}"))
        return problems  # units: converted_connections() / ehss_fmi.master.units


# --------------------------------------------------------------------------- typed values

_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<index>\s*\d+\s*(?:,\s*\d+\s*)*)\]$")
_FLOAT32_MAX = float(np.finfo(np.float32).max)

MAX_ARRAY_ELEMENTS = 10**6
"""Largest FMI 3.0 array (number of values) the master exchanges or records."""


def _plain_value(value: Any) -> bool:
    """A value a parameter may have: number, boolean, string, bytes, or a list of them."""
    if isinstance(value, list):
        return all(_plain_value(v) for v in value)
    return isinstance(value, (bool, int, float, str, bytes))


@dataclass(frozen=True)
class Resolved:
    """A variable reference resolved against a model description.

    ``element`` is the flat (row-major) index of an array element written
    ``name[i]`` / ``name[i,j]`` (indices from 0, as FMPy and numpy count), or None
    for the whole variable. A variable whose name literally is ``x[1]`` (a scalarized
    Modelica array) is that scalar variable, not an element.
    """

    variable: VariableInfo
    shape: tuple[int, ...]
    element: int | None = None

    @property
    def type(self) -> FmiType | None:
        """The FMI type of the variable (None for refused types such as Clock)."""
        return self.variable.fmi_type

    @property
    def value_shape(self) -> tuple[int, ...]:
        """Shape of the referenced values: ``()`` for scalars and single elements."""
        return () if self.element is not None else self.shape

    @property
    def size(self) -> int:
        """Number of values referenced."""
        return math.prod(self.value_shape)


def resolve(desc: FmuDescription, name: str, parameters: Mapping[str, Any] | None = None) -> Resolved | str | None:
    """Resolve variable ``name`` (or element ``name[i]``) of ``desc``: a :class:`Resolved`,
    an error message (bad element index), or None (no such variable)."""
    var = desc.variables.get(name)
    if var is not None:
        shape = desc.shape(name, parameters)
        if math.prod(shape) > MAX_ARRAY_ELEMENTS or any(n < 0 for n in shape):
            return (f"{name!r} would have shape {shape} ({math.prod(shape)} values): arrays the master exchanges "
                    f"have at most {MAX_ARRAY_ELEMENTS} values (check its structural parameters)")
        return Resolved(var, shape)
    match = _ELEMENT.match(name)
    if match is None or match["base"] not in desc.variables:
        return None
    base = desc.variables[match["base"]]
    index = tuple(int(i) for i in match["index"].split(","))
    if not base.is_array:
        return f"{base.name!r} is a scalar {base.type}; it has no element [{match['index']}]"
    shape = desc.shape(base.name, parameters)
    if math.prod(shape) > MAX_ARRAY_ELEMENTS:
        return (f"{base.name!r} would have shape {shape} ({math.prod(shape)} values): arrays the master exchanges "
                f"have at most {MAX_ARRAY_ELEMENTS} values (check its structural parameters)")
    if len(index) != len(shape):
        return f"{base.name!r} has shape {shape}: index [{match['index']}] needs {len(shape)} indices"
    if any(not 0 <= i < n for i, n in zip(index, shape)):
        return (f"element index [{match['index']}] is out of range for {base.name!r} of shape {shape} "
                f"(indices start at 0)")
    return Resolved(base, shape, int(np.ravel_multi_index(index, shape)))


def _items(var: VariableInfo) -> str:
    return ", ".join(f"{k} = {v}" for k, v in var.items.items())


def coerce_value(var: VariableInfo, value: Any, shape: tuple[int, ...] = ()) -> tuple[Any, str | None]:
    """Convert a scenario value for ``var`` exactly: ``(value, None)`` or ``(None, reason)``.

    Floats accept any finite number (Float32 within its range); integers and enumerations
    only exact integers within the type's range (``2.5`` and ``0.9999`` are errors, ``2.0``
    is 2); enumerations also their item names; booleans ``true``/``false`` (or exactly 0/1);
    strings text; Binary ``bytes`` or a hex string. Arrays take a list with one value per
    element (flat, row-major, or nested in the variable's shape); the result is flat.
    """
    t = var.fmi_type
    if t is None:
        return None, f"{var.name!r} is a {var.type} variable, which the master does not support"
    if shape:
        if not isinstance(value, list):
            return None, f"{var.name!r} is a {var.type} array of shape {shape}: give a list of {math.prod(shape)} values"
        flat = _flatten(value, shape)
        if flat is None:
            return None, f"{var.name!r} has shape {shape}: the list must have {math.prod(shape)} values (flat or nested)"
        result = []
        for k, item in enumerate(flat):
            converted, error = _coerce_scalar(var, t, item)
            if error:
                return None, f"element [{k}]: {error}"
            result.append(converted)
        return result, None
    if isinstance(value, list):
        return None, f"{var.name!r} is a scalar {var.type}: got a list"
    return _coerce_scalar(var, t, value)


def _flatten(value: list, shape: tuple[int, ...]) -> list | None:
    if len(value) == math.prod(shape) and not any(isinstance(v, list) for v in value):
        return value
    if len(value) != shape[0] or len(shape) == 1:
        return None
    flat: list = []
    for row in value:
        part = _flatten(row, shape[1:]) if isinstance(row, list) else None
        if part is None or len(part) != math.prod(shape[1:]):
            return None
        flat.extend(part)
    return flat


def _coerce_scalar(var: VariableInfo, t: FmiType, value: Any) -> tuple[Any, str | None]:
    kind = t.kind
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is Kind.FLOAT:
        if not number or not math.isfinite(value):
            return None, f"must be a finite number ({var.type})"
        if t.bits == 32 and abs(value) > _FLOAT32_MAX:
            return None, f"is outside the Float32 range (|x| <= {_FLOAT32_MAX:.7g})"
        return float(value), None
    if kind is Kind.INTEGER:
        enum = var.type == "Enumeration"
        if enum and isinstance(value, str):
            if value in var.items:
                return var.items[value], None
            return None, f"is not an item of {var.declared_type or 'the enumeration'} (items: {_items(var)})"
        if not number:
            return None, (f"must be an item name or value of {var.declared_type or 'the enumeration'} ({_items(var)})"
                          if enum else f"must be an integer ({var.type})")
        if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
            return None, f"must be an exact integer ({var.type}), not a fraction"
        integer = int(value)
        lo, hi = t.range  # type: ignore[misc]
        if not lo <= integer <= hi:
            return None, f"is outside the {t.name if not enum else t.get[-5:]} range [{lo}, {hi}]"
        if enum and var.items and integer not in var.items.values():
            return None, f"is not a value of {var.declared_type or 'the enumeration'} (items: {_items(var)})"
        return integer, None
    if kind is Kind.BOOLEAN:
        if isinstance(value, bool):
            return value, None
        if number and value in (0, 1):
            return bool(value), None
        return None, "must be true or false"
    if kind is Kind.STRING:
        if not isinstance(value, str):
            return None, "must be a string"
        return value, None
    if isinstance(value, bytes):
        return value, None
    if isinstance(value, str):
        try:
            return bytes.fromhex(value), None
        except ValueError:
            return None, "must be bytes or a string of hexadecimal digits (Binary)"
    return None, "must be bytes or a string of hexadecimal digits (Binary)"


def _variable_of(desc: FmuDescription, name: str) -> VariableInfo | None:
    """The variable ``name`` names, or the array an element reference (``A[2,3]``) names."""
    info = desc.variables.get(name)
    if info is None and name.endswith("]") and "[" in name:
        info = desc.variables.get(name[: name.index("[")])
    return info
