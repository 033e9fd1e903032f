"""Signal roles: what a recorded variable *means* to the metrics, claims and figures.

A scenario's ``[roles]`` table maps roles to any component's variables::

    [roles]
    position = "plant.x"
    reference = "reference.x_ref"
    current = "vendor.i_cmd"          # a vendor controller's output, in mA

Each :class:`Role` has an SI unit. When the mapped variable has a unit (declared by its
FMU, or by the scenario's ``units`` for an FMU that declares none), :func:`resolve_roles`
finds the factor and offset to the role's unit (:mod:`ehss_fmi.master.units`); :meth:`RoleSignals.get` returns the recorded values
converted (``value * factor + offset``; no arithmetic at all when the unit already is the
role's, so shipped scenarios give bit-identical numbers). A variable without any unit is
taken as already in the role's unit, and the summary says so.

Layer: scenario (uses the master's model descriptions, nothing above).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping

import numpy as np

from .master import FmuLoadError, VariableRef, units
from .master.fmi import Kind
from .master.system import resolve

if TYPE_CHECKING:  # pragma: no cover
    from .master import System


class Role(enum.Enum):
    """A signal the analysis knows, with its SI unit and meaning."""

    POSITION = ("position", "m", "piston (load) position x")
    VELOCITY = ("velocity", "m/s", "piston velocity v")
    ACCELERATION = ("acceleration", "m/s2", "piston acceleration a")
    REFERENCE = ("reference", "m", "desired position x_ref")
    CURRENT = ("current", "A", "control current into the servo valve u")
    LOAD_PRESSURE = ("load_pressure", "Pa", "load pressure P_L")
    LOAD_FORCE = ("load_force", "N", "hydraulic force F_L = P_L*Omega")
    SWITCHING_FUNCTION = ("switching_function", "m/s2", "sliding-mode switching function s")
    ERROR = ("error", "m", "position error x1 = x - x_ref")
    ERROR_RATE = ("error_rate", "m/s", "velocity error x2 = v - dx_ref/dt")

    def __init__(self, key: str, unit: str, meaning: str) -> None:
        self.key = key
        self.unit = unit
        self.meaning = meaning

    @classmethod
    def from_key(cls, key: str) -> "Role":
        """The role spelled ``key`` in a ``[roles]`` table (KeyError if none)."""
        for role in cls:
            if role.key == key:
                return role
        raise KeyError(key)


ROLE_KEYS = tuple(r.key for r in Role)


class UnitConversionError(ValueError):
    """A variable's unit cannot be converted to a role's SI unit."""


def conversion_to(unit: "str | units.UnitDefinition", si_unit: str, relative: bool = False) -> tuple[float, float]:
    """(factor, offset) with ``value_in_si = value * factor + offset`` for ``unit`` (a name
    of :data:`ehss_fmi.master.units.KNOWN_UNITS` or an FMU's definition).

    Raises:
        UnitConversionError: ``unit`` is unknown or not of the dimension of ``si_unit``.
    """
    if unit == si_unit:
        return 1.0, 0.0
    try:
        return units.conversion(unit, si_unit, relative=relative)
    except units.UnitError as exc:
        raise UnitConversionError(str(exc)) from None


@dataclass(frozen=True)
class RoleBinding:
    """One role resolved against the FMUs: its variable, that variable's unit, the conversion."""

    role: Role
    variable: VariableRef
    unit: str | None
    factor: float = 1.0
    offset: float = 0.0
    declared: bool = False
    """True when the unit comes from the scenario (``components.<name>.units``), not the FMU."""

    @property
    def converts(self) -> bool:
        """True when the recorded values need arithmetic to be in the role's unit."""
        return self.factor != 1.0 or self.offset != 0.0

    def to_dict(self) -> dict:
        """For summary.json: variable, its unit (None: undeclared, taken as SI), conversion."""
        out: dict = {"variable": str(self.variable), "unit": self.unit, "si_unit": self.role.unit}
        if self.declared:
            out["unit_declared_by_scenario"] = True
        if self.converts:
            out["factor"] = self.factor
            out["offset"] = self.offset
        return out


@dataclass(frozen=True)
class RoleProblem:
    """A ``[roles]`` or ``[[plots]]`` entry that does not fit the FMUs (file, key, value, why)."""

    key: str
    value: str
    message: str


def variable_problem(system: "System", ref: VariableRef, *, plotted: bool = False) -> str | None:
    """Why ``ref`` cannot serve as a role's signal (or, with ``plotted``, as a curve of a
    ``[[plots]]`` entry) in ``system``; None when it can, or when its FMU cannot be read
    (the execution reports that under ``components.<name>.fmu``).

    A role needs a floating-point scalar (its unit converts to the role's SI unit); a
    plotted variable may be any numeric scalar (Real/FloatN, Integer/IntN, Enumeration,
    Boolean), but not a String, Binary or a whole array."""
    try:
        description = system.description(ref.component)
    except KeyError:
        return f"unknown component {ref.component!r}"
    except FmuLoadError:
        return None
    found = resolve(description, ref.name)
    if found is None:
        return f"component {ref.component!r} has no variable {ref.name!r}"
    if isinstance(found, str):
        return found
    if found.value_shape:
        return f"{ref} is an array of shape {found.shape}; name one element, e.g. {ref}[0]"
    kind = found.type.kind if found.type is not None else None
    if plotted:
        if kind not in (Kind.FLOAT, Kind.INTEGER, Kind.BOOLEAN):
            return f"{ref} is {found.variable.type}; only numeric variables can be plotted"
    elif kind is not Kind.FLOAT:
        return f"{ref} is {found.variable.type}; a role needs a Real/Float variable"
    return None


def resolve_roles(roles: Mapping[Role, VariableRef], system: "System",
                  ) -> tuple[dict[Role, RoleBinding], list[RoleProblem]]:
    """Each role with its variable's unit and the conversion to the role's unit, and
    every problem: a variable the FMU lacks (or that is not Real), or a unit that does
    not convert to the role's SI unit. The unit is the FMU's, else the one the scenario
    declares (:meth:`ehss_fmi.master.System.variable_unit`); a variable with neither is
    taken as in the role's unit.
    """
    bindings: dict[Role, RoleBinding] = {}
    problems: list[RoleProblem] = []
    for role, ref in roles.items():
        key = f"roles.{role.key}"
        why = variable_problem(system, ref)
        if why is not None:
            problems.append(RoleProblem(key, str(ref), why))
            continue
        try:
            system.description(ref.component)
        except FmuLoadError:
            continue
        unit = system.variable_unit(ref)
        factor, offset = 1.0, 0.0
        if unit.name is not None:
            try:
                factor, offset = conversion_to(unit.definition or unit.name, role.unit, unit.relative)
            except UnitConversionError as exc:
                problems.append(RoleProblem(key, str(ref), f"{ref} is in {unit.name}: {exc} "
                                                           f"(the role {role.key} is in {role.unit})"))
                continue
        bindings[role] = RoleBinding(role, ref, unit.name, factor, offset, unit.declared)
    return bindings, problems


class RoleSignals:
    """The recorded values of each role, in the role's SI unit.

    ``signals[Role.POSITION]`` or ``signals.get(Role.POSITION)`` (None when the scenario
    maps no variable to the role); ``time`` is the result's time column.
    """

    def __init__(self, result: np.ndarray, bindings: Mapping[Role, RoleBinding]) -> None:
        self.result = result
        self.bindings = dict(bindings)

    @property
    def time(self) -> np.ndarray:
        return np.asarray(self.result["time"], dtype=float)

    def __contains__(self, role: Role) -> bool:
        return role in self.bindings and str(self.bindings[role].variable) in self.result.dtype.names

    def get(self, role: Role) -> np.ndarray | None:
        if role not in self:
            return None
        binding = self.bindings[role]
        values = np.asarray(self.result[str(binding.variable)], dtype=float)
        if binding.converts:
            values = values * binding.factor + binding.offset
        return values

    def __getitem__(self, role: Role) -> np.ndarray:
        values = self.get(role)
        if values is None:
            raise KeyError(f"no signal for role {role.key!r} (the scenario's [roles] table "
                           f"maps: {', '.join(r.key for r in self.bindings) or 'nothing'})")
        return values

    def missing(self, *roles: Role) -> list[Role]:
        """Those of ``roles`` without a signal."""
        return [r for r in roles if r not in self]


__all__ = ["ROLE_KEYS", "Role", "RoleBinding", "RoleProblem", "RoleSignals", "UnitConversionError",
           "conversion_to", "resolve_roles", "variable_problem"]
