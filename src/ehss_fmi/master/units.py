"""Layer 4: units of connected variables, converted rather than only compared.

A unit is known by its FMI ``BaseUnit``: exponents of the SI base units (kg, m, s, A,
K, mol, cd, rad), ``factor`` and ``offset``, with ``SI value = factor * value + offset``.
Definitions come from the FMU's ``UnitDefinitions``; a unit the FMU names without a
``BaseUnit`` (or a unit a scenario declares for a variable, ``Component.units``) is
looked up by name in :data:`KNOWN_UNITS` when the FMU does not define it.

For a connection ``source -> target`` (:func:`connection_units`):

* explicit ``scale``/``offset`` (given in the scenario) are an override: used as given;
* the same unit name on both sides: no conversion;
* two units of the same dimension: ``target = scale * source + offset`` with
  ``scale = f_s / f_t`` and ``offset = (o_s - o_t) / f_t`` (mm -> m: 1e-3; degC -> K:
  offset 273.15; the offsets are dropped when either variable is a
  ``relativeQuantity``, e.g. a temperature difference);
* different dimensions: refused, naming both units; with an explicit ``scale``/``offset``
  accepted as given (a gain with a unit, e.g. a metre-valued signal source driving a
  newton input) with a warning naming both units;
* a unit without a definition, differing from the other side's: refused (give
  ``scale``/``offset``, or declare units in the scenario);
* a unit on one side only: a warning naming both variables (none with an override).

The master computes these once, at validation (:meth:`System.converted_connections`);
the hot loop applies the resulting scale/offset as before.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any
from xml.etree import ElementTree

BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class UnitDefinition:
    """One unit: ``SI value = factor * value + offset``; ``exponents`` in
    :data:`BASE_UNITS` order."""

    name: str
    exponents: tuple[int, ...]
    factor: float = 1.0
    offset: float = 0.0

    @property
    def dimension(self) -> str:
        """The SI dimension as text, e.g. ``kg.m-1.s-2`` (``1`` when dimensionless)."""
        parts = [b if e == 1 else f"{b}{e}" for b, e in zip(BASE_UNITS, self.exponents) if e]
        return ".".join(parts) or "1"

    def to_si(self, value: float) -> float:
        """``value`` in this unit expressed in the SI unit of its dimension."""
        return self.factor * value + self.offset


def _u(name: str, factor: float = 1.0, offset: float = 0.0, **exponents: int) -> UnitDefinition:
    return UnitDefinition(name, tuple(exponents.get(b, 0) for b in BASE_UNITS), factor, offset)


KNOWN_UNITS: Mapping[str, UnitDefinition] = MappingProxyType({u.name: u for u in (
    _u("1"),
    _u("m", m=1), _u("mm", 1e-3, m=1), _u("um", 1e-6, m=1), _u("cm", 1e-2, m=1), _u("km", 1e3, m=1),
    _u("m/s", m=1, s=-1), _u("mm/s", 1e-3, m=1, s=-1), _u("m/s2", m=1, s=-2), _u("m/s3", m=1, s=-3),
    _u("s", s=1), _u("ms", 1e-3, s=1), _u("min", 60.0, s=1), _u("h", 3600.0, s=1),
    _u("A", A=1), _u("mA", 1e-3, A=1),
    _u("V", kg=1, m=2, s=-3, A=-1), _u("mV", 1e-3, kg=1, m=2, s=-3, A=-1),
    _u("Pa", kg=1, m=-1, s=-2), _u("kPa", 1e3, kg=1, m=-1, s=-2), _u("MPa", 1e6, kg=1, m=-1, s=-2),
    _u("bar", 1e5, kg=1, m=-1, s=-2),
    _u("K", K=1), _u("degC", 1.0, 273.15, K=1),
    _u("N", kg=1, m=1, s=-2), _u("kN", 1e3, kg=1, m=1, s=-2), _u("N.m", kg=1, m=2, s=-2),
    _u("kg", kg=1), _u("g", 1e-3, kg=1),
    _u("rad", rad=1), _u("deg", math.pi / 180, rad=1),
    _u("rad/s", rad=1, s=-1), _u("rpm", 2 * math.pi / 60, rad=1, s=-1), _u("Hz", s=-1), _u("1/s", s=-1),
    _u("m3", m=3), _u("L", 1e-3, m=3), _u("m3/s", m=3, s=-1), _u("L/min", 1e-3 / 60, m=3, s=-1),
    _u("W", kg=1, m=2, s=-3), _u("kW", 1e3, kg=1, m=2, s=-3),
)})
"""Units a scenario may declare by name without the FMU defining them (and the
fallback for units an FMU names without a ``BaseUnit``)."""


class UnitError(ValueError):
    """A unit problem in a connection or a declaration (the message names the units)."""


def fmu_unit_definitions(model_description: Any) -> dict[str, UnitDefinition | None]:
    """The ``UnitDefinitions`` of an FMPy model description: name -> definition, or
    None for a unit declared without a ``BaseUnit``."""
    result: dict[str, UnitDefinition | None] = {}
    for unit in getattr(model_description, "unitDefinitions", None) or ():
        base = unit.baseUnit
        if base is None:
            result[unit.name] = None
            continue
        exps = tuple(int(getattr(base, b, 0) or 0) for b in BASE_UNITS)
        factor = float(base.factor) if base.factor is not None else 1.0
        offset = float(base.offset) if base.offset is not None else 0.0
        result[unit.name] = UnitDefinition(unit.name, exps, factor, offset)
    return result


def relative_quantities(fmu_path: str | Path) -> frozenset[str]:
    """Names of the variables an FMU declares ``relativeQuantity="true"`` (directly, or
    through their declared type). FMPy keeps the flag only for type definitions, so the
    model description is read here (FMI 2.0 and 3.0)."""
    try:
        with zipfile.ZipFile(fmu_path) as z:
            root = ElementTree.fromstring(z.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError):
        return frozenset()
    relative_types = {t.get("name") for t in root.iter() if t.get("name") is not None
                      and (t.get("relativeQuantity") in ("true", "1")
                           or any(c.get("relativeQuantity") in ("true", "1") for c in t))
                      and t.tag in ("SimpleType", "Float64Type", "Float32Type")}
    found = set()
    variables = root.find("ModelVariables")
    for var in variables if variables is not None else ():
        elems = [var, *var] if var.tag == "ScalarVariable" else [var]
        for e in elems:
            if e.get("relativeQuantity") in ("true", "1") or e.get("declaredType") in relative_types:
                found.add(var.get("name"))
    return frozenset(found)


def resolve(name: str, fmu_units: Mapping[str, UnitDefinition | None]) -> UnitDefinition | None:
    """The definition of unit ``name``: the FMU's own, else :data:`KNOWN_UNITS`, else None."""
    own = fmu_units.get(name)
    if own is not None:
        return own
    return KNOWN_UNITS.get(name)


def _definition(unit: UnitDefinition | str) -> UnitDefinition:
    if isinstance(unit, UnitDefinition):
        return unit
    found = KNOWN_UNITS.get(unit)
    if found is None:
        raise UnitError(f"unknown unit {unit!r} (known: {', '.join(KNOWN_UNITS)})")
    return found


def conversion(source: UnitDefinition | str, target: UnitDefinition | str, relative: bool = False) -> tuple[float, float]:
    """``(scale, offset)`` with ``value_in_target = scale * value_in_source + offset``;
    units as definitions or as names of :data:`KNOWN_UNITS`. :class:`UnitError` when the
    dimensions differ or a name is unknown. ``relative``: a difference quantity (offsets
    do not apply)."""
    source, target = _definition(source), _definition(target)
    if source.exponents != target.exponents:
        raise UnitError(f"dimensions differ: {source.name} is {source.dimension}, {target.name} is {target.dimension}")
    scale = source.factor / target.factor
    offset = 0.0 if relative else (source.offset - target.offset) / target.factor
    if scale == 1.0 or math.isclose(scale, 1.0, rel_tol=4 * 2.0**-52):
        scale = 1.0
    return scale, offset


@dataclass(frozen=True)
class VariableUnit:
    """The unit of one connected variable: ``name`` (None: no unit), its definition
    (None when unknown), whether a scenario declared it, and relativeQuantity."""

    ref: str
    name: str | None
    definition: UnitDefinition | None
    declared: bool = False
    relative: bool = False

    @property
    def text(self) -> str:
        return f"{self.ref} [{self.name}]" if self.name else f"{self.ref} (no unit)"


@dataclass(frozen=True)
class ConnectionUnits:
    """What :func:`connection_units` decided: the scale/offset to use, and problems."""

    scale: float
    offset: float
    error: str | None = None
    warning: str | None = None


def connection_units(source: VariableUnit, target: VariableUnit, explicit: bool,
                     scale: float = 1.0, offset: float = 0.0) -> ConnectionUnits:
    """Decide the conversion of one connection (see the module docstring). ``explicit``:
    the connection's ``scale``/``offset`` were given and override the units."""
    if source.name is None and target.name is None:
        return ConnectionUnits(scale, offset)
    if source.name is None or target.name is None:
        if explicit:
            return ConnectionUnits(scale, offset)
        return ConnectionUnits(scale, offset, warning=(
            f"{source.text} -> {target.text}: a unit on one side only; declare the missing unit "
            "(components.<name>.units) or give scale/offset"))
    if source.name == target.name:
        return ConnectionUnits(scale, offset)
    a, b = source.definition, target.definition
    if a is not None and b is not None and a.exponents != b.exponents:
        if explicit:  # a gain with a unit (a metre-valued signal source on a newton input)
            return ConnectionUnits(scale, offset, warning=(
                f"{source.text} -> {target.text}: units of different dimensions ({a.dimension}, {b.dimension}): "
                f"the explicit scale = {scale!r}, offset = {offset!r} is used as given "
                f"(a gain in {target.name}/{source.name})"))
        return ConnectionUnits(scale, offset, error=(
            f"unit dimensions differ: {source.text} is {a.dimension}, {target.text} is {b.dimension}; "
            "give scale/offset to connect them as a gain"))
    if explicit:
        return ConnectionUnits(scale, offset)
    if a is None or b is None:
        missing = " and ".join(f"'{u.name}'" for u in (source, target) if u.definition is None)
        return ConnectionUnits(scale, offset, error=(
            f"cannot convert {source.text} to {target.text}: no definition (BaseUnit) of {missing}; "
            "give scale/offset, or declare known units"))
    s, o = conversion(a, b, relative=source.relative or target.relative)
    return ConnectionUnits(s, o)
