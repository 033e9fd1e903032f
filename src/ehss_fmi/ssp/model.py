"""An SSP system as read from an archive: components, connectors, connections, units,
the ehss-fmi scenario settings."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

from ..master import Algorithm, VariableRef
from ..master.units import UnitDefinition


@dataclass(frozen=True)
class SspConnector:
    """A component connector: ``kind`` input/output/parameter/..., ``type`` Real/Integer/..."""

    name: str
    kind: str
    type: str
    unit: Optional[str] = None
    dimensions: tuple[Optional[int], ...] = ()
    """SSP 2.0 array connectors: the size of each dimension (None: given by a structural parameter)."""


@dataclass(frozen=True)
class SspComponent:
    """An FMU component: ``name`` its path from the root system (``SuT.edrive_mass`` for a
    component of the nested system ``SuT``), ``source`` the entry name, ``fmu`` the
    extracted file."""

    name: str
    source: str
    fmu: Optional[Path]
    connectors: tuple[SspConnector, ...]
    parameters: Mapping[str, Union[float, int, str]] = field(default_factory=dict)
    """Values by variable name; a ``str`` is a String value or an Enumeration item name."""
    step_multiple: int = 1
    isolate: bool = False
    """Run the FMU in a process of its own (the ehss-fmi annotation's ``isolate``)."""
    event_mode: bool = False
    """FMI 3.0: use the FMU's event mode (the annotation's ``eventMode``)."""
    early_return: bool = False
    """FMI 3.0: allow early return from doStep (the annotation's ``earlyReturn``)."""

    def connector(self, name: str) -> Optional[SspConnector]:
        for c in self.connectors:
            if c.name == name:
                return c
        return None


@dataclass(frozen=True)
class SspConnection:
    """Data flows from ``source`` (an output) to ``target`` (an input): ``t = factor*s + offset``
    (Real), or ``t = mapping.get(s, s)`` (Boolean, Integer, Enumeration: a partial map of
    values; item names when ``item_names``), resolved through every system boundary."""

    source: VariableRef
    target: VariableRef
    factor: float = 1.0
    offset: float = 0.0
    mapping: tuple[tuple[Union[bool, int, str], Union[bool, int, str]], ...] = ()
    item_names: bool = False


SspUnit = UnitDefinition
"""An ``ssc:Unit`` (SI exponents in ``ssc:BaseUnit`` order, factor, offset): the master's
:class:`~ehss_fmi.master.units.UnitDefinition`, so the SSP reader and writer convert
with :func:`ehss_fmi.master.units.conversion` like the master does."""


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
    step_multiples: tuple[tuple[str, int], ...] = ()
    """``(component, multiple)`` for components stepped every ``multiple`` communication steps."""
    isolated: tuple[str, ...] = ()
    """Components whose FMU runs in a process of its own (``isolate = true``)."""
    event_mode: tuple[str, ...] = ()
    """Components run with FMI 3.0 event mode (``event_mode = true``)."""
    early_return: tuple[str, ...] = ()
    """Components allowed to return early from doStep (``early_return = true``)."""
    roles: tuple[tuple[str, str], ...] = ()
    """``[roles]`` as (role key, ``component.variable``) pairs."""
    actions: tuple[dict, ...] = ()
    """``[[actions]]`` as read (``at``, ``target`` text, ``set``/``add``/``ramp``, ``until``);
    the targets are resolved against the components by :func:`ehss_fmi.ssp.run.to_scenario`."""
    noise: tuple[dict, ...] = ()
    """``[[noise]]`` as read (``target`` text, ``std``, ``seed``, ``band``, ``sample_time``)."""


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
    vendor_step: Optional[float] = None
    """The communication step of another tool's annotation (OMSimulator's
    ``oms:FixedStepMaster stepSize``), used when the ehss-fmi annotation gives none."""
    notes: tuple[str, ...] = ()
    """What was read but ignored (annotations of other tools, parts of them), one line each."""
    version: str = "1.0"
    vendor_algorithm: Optional[Algorithm] = None
    """The algorithm another tool's annotation implies (OSP: delayed Jacobi)."""
    vendor: str = ""
    """Whose annotation gave ``vendor_step``/``vendor_algorithm`` (``OMSimulator``, ``OSP``)."""
    root_outputs: Mapping[str, VariableRef] = field(default_factory=dict)
    """The root system's output connectors and the FMU output each one is fed by."""
    step_hints: Mapping[str, float] = field(default_factory=dict)
    """Component path -> the step it asks for (s; OSP's ``StepSizeHint``)."""
    parameter_sets: tuple[str, ...] = ()
    """The names of the parameter sets bound anywhere in the archive, in document order."""

    def component(self, name: str) -> SspComponent:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)

    def default_outputs(self) -> tuple[VariableRef, ...]:
        """Every output connector (any type but Binary) plus every connected output, in SSD order."""
        refs: list[VariableRef] = []
        for comp in self.components:
            for con in comp.connectors:
                if con.kind == "output" and con.type != "Binary":
                    refs.append(VariableRef(comp.name, con.name))
        for ref in [c.source for c in self.connections] + list(self.root_outputs.values()):
            if ref not in refs:
                refs.append(ref)
        return tuple(refs)
