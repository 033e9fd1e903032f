"""Test FMUs in C, built at test time (see tests/cfmus/README.md).

A model is a list of :class:`Var` and a list of equations; :func:`build_fmu` writes its
``modelDescription.xml`` and a C header (``kit_model.h``) with the variable table, the
start values and the equations, compiles ``c/kit_fmi2.c`` or ``c/kit_fmi3.c`` (our own
table-driven FMU runtime, ``c/kit_core.h``) with gcc against FMPy's FMI headers and
zips the FMU.

Models: :func:`feedthrough` (every type, FMI 3.0 arrays, optional Clock),
:func:`fast` (the benchmark's native model), :func:`units_model` (Float inputs and
outputs in engineering units) and :func:`faulty_plant` (the plant's interface, crashes or
hangs in a chosen FMI call: :class:`Fault`, :class:`Phase`); options: :class:`Capabilities`, ``units``,
``unit_definitions``, ``rename``, ``platforms``.
"""

from __future__ import annotations

import enum
import hashlib
import math
import os
import shutil
import subprocess
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

HERE = Path(__file__).resolve().parent
C_DIR = HERE / "c"

FMI2_TYPES = {"Real": "K_F64", "Integer": "K_I32", "Boolean": "K_BOOL", "String": "K_STR", "Enumeration": "K_ENUM"}
FMI3_TYPES = {
    "Float64": "K_F64", "Float32": "K_F32", "Int8": "K_I8", "UInt8": "K_U8", "Int16": "K_I16", "UInt16": "K_U16",
    "Int32": "K_I32", "UInt32": "K_U32", "Int64": "K_I64", "UInt64": "K_U64", "Boolean": "K_BOOL",
    "String": "K_STR", "Binary": "K_BIN", "Enumeration": "K_ENUM", "Clock": "K_CLOCK",
}
FMI3_NUMERIC = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
INT_RANGES = {
    "Int8": (-2**7, 2**7 - 1), "UInt8": (0, 2**8 - 1), "Int16": (-2**15, 2**15 - 1), "UInt16": (0, 2**16 - 1),
    "Int32": (-2**31, 2**31 - 1), "UInt32": (0, 2**32 - 1), "Int64": (-2**63, 2**63 - 1), "UInt64": (0, 2**64 - 1),
    "Integer": (-2**31, 2**31 - 1),
}
ENUM_ITEMS = (("Option1", 1), ("Option2", 2), ("Option3", 3))

# name -> (BaseUnit exponents, factor, offset): value in SI = factor * value + offset
UNITS: dict[str, tuple[dict[str, int], float, float]] = {
    "m": ({"m": 1}, 1.0, 0.0),
    "mm": ({"m": 1}, 1e-3, 0.0),
    "A": ({"A": 1}, 1.0, 0.0),
    "mA": ({"A": 1}, 1e-3, 0.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0, 0.0),
    "kPa": ({"kg": 1, "m": -1, "s": -2}, 1e3, 0.0),
    "bar": ({"kg": 1, "m": -1, "s": -2}, 1e5, 0.0),
    "K": ({"K": 1}, 1.0, 0.0),
    "degC": ({"K": 1}, 1.0, 273.15),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0, 0.0),
    "kg": ({"kg": 1}, 1.0, 0.0),
    "s": ({"s": 1}, 1.0, 0.0),
    "rad/s": ({"rad": 1, "s": -1}, 1.0, 0.0),
    "rpm": ({"rad": 1, "s": -1}, 2 * math.pi / 60, 0.0),
    "m/s": ({"m": 1, "s": -1}, 1.0, 0.0),
    "m/s2": ({"m": 1, "s": -2}, 1.0, 0.0),
    "m3/s": ({"m": 3, "s": -1}, 1.0, 0.0),
    "1": ({}, 1.0, 0.0),
}

CONTINUOUS_OPS = ("copy", "add", "gain")
STEP_OPS = ("integrate", "lag", "count", "vdp")


@dataclass(frozen=True)
class Var:
    """One model variable. ``dims``: FMI 3.0 array dimensions, ints or the name of a
    structural parameter; ``start``: a scalar, or a flat list (row-major) for arrays."""

    name: str
    type: str
    causality: str
    variability: str | None = None
    start: Any = None
    dims: tuple[int | str, ...] = ()
    unit: str | None = None
    description: str | None = None
    max_size: int = 16


@dataclass(frozen=True)
class Capabilities:
    """Capability flags written into the model description and enforced by the C code."""

    variable_step: bool = True          # canHandleVariableCommunicationStepSize (else doStep with another h fails)
    get_set_state: bool = True          # canGetAndSetFMUState (else get/set/free state fail)
    once_per_process: bool = False      # canBeInstantiatedOnlyOncePerProcess (a 2nd live instance fails)
    needs_execution_tool: bool = False  # needsExecutionTool (flag only)
    event_mode: bool = False            # FMI 3.0 hasEventMode (else eventModeUsed=true fails instantiation)
    early_return: bool = False          # FMI 3.0 mightReturnEarlyFromDoStep (else earlyReturnAllowed=true fails)
    event_every: int = 0                # FMI 3.0, with event mode used: eventHandlingNeeded after every n-th doStep
    early_return_every: int = 0         # FMI 3.0, with early return allowed: every n-th doStep stops half way
    terminate_at: float = 0.0           # > 0: the step reaching this time (s) asks to terminate (FMI 2.0: stops
                                        # there, discard + fmi2Terminated; FMI 3.0: completes, terminateSimulation)
    strict_stop_time: bool = False      # doStep with t + h > the stopTime set up is an error (as 20-sim's FMUs)
    foreign_log_env: str = ""           # "null" / "component": the logger gets NULL / the instance pointer as
                                        # componentEnvironment, and FMI 2.0 another instance name (as 20-sim's)
    warn_at: tuple[float, ...] = ()     # the doSteps whose [t, t + h) holds one of these times (s) complete and
                                        # return fmi2Warning/fmi3Warning, logging "warning <i> at t=<t>"
    discard_at: float = 0.0             # > 0: the doStep whose [t, t + h) holds this time (s) returns
                                        # fmi2Discard/fmi3Discard without stepping (the state stays at t)


@dataclass(frozen=True)
class Model:
    name: str
    fmi_version: int
    variables: tuple[Var, ...]
    equations: tuple[tuple[str, ...], ...]
    description: str = ""
    fault_watch: str | None = None  # the Float parameter compared with fault_value (faulty models)

    def var(self, name: str) -> Var:
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(name)


# ---------------------------------------------------------------- models
def _default_value(type_: str, index: int) -> Any:
    """Distinct, non-trivial start values per type."""
    if type_ in ("Real", "Float64"):
        return 1.5 + index
    if type_ == "Float32":
        return 0.25 + index
    if type_ == "Boolean":
        return True
    if type_ == "String":
        return f"kit-{index}"
    if type_ == "Binary":
        return bytes([0x0A, 0x0B + index])
    if type_ == "Enumeration":
        return 2
    lo, hi = INT_RANGES[type_]
    return min(hi, max(lo, 3 + index if lo >= 0 else -3 - index))


def _zero(type_: str) -> Any:
    return {"Boolean": False, "String": "", "Binary": b"", "Enumeration": 1}.get(
        type_, 0.0 if type_ in ("Real", "Float64", "Float32") else 0)


def feedthrough(fmi_version: int = 2, *, clock: bool = False) -> Model:
    """Every type: for each type T, ``T_input`` -> ``T_output`` (copy, direct feedthrough)
    and ``T_parameter`` (tunable) -> ``T_parameter_output``. Also ``<F>_integral``
    (x += h * <F>_input each step, a state for rollback tests), ``<I>_counter`` (+1 per
    step) and ``<F>_fixed_parameter`` (variability fixed). FMI 3.0 adds the arrays
    ``Float64_matrix_input`` [2,3] + ``Float64_matrix_parameter`` [2,3] ->
    ``Float64_matrix_output``, and, sized by the structural parameter ``n`` (start 3,
    at most 16), ``Float64_vector_input`` [n] + ``Float64_vector_parameter`` [n] ->
    ``Float64_vector_output``; ``clock=True`` adds an input Clock ``clock``."""
    if fmi_version == 2:
        types, real, integer = ("Real", "Integer", "Boolean", "String", "Enumeration"), "Real", "Integer"
    elif fmi_version == 3:
        types, real, integer = (*FMI3_NUMERIC, "Boolean", "String", "Binary", "Enumeration"), "Float64", "Int32"
    else:
        raise ValueError(f"fmi_version must be 2 or 3, not {fmi_version!r}")
    vs: list[Var] = []
    eqs: list[tuple[str, ...]] = []
    for i, t in enumerate(types):
        vs += [
            Var(f"{t}_input", t, "input", start=_zero(t)),
            Var(f"{t}_output", t, "output"),
            Var(f"{t}_parameter", t, "parameter", "tunable", start=_default_value(t, i)),
            Var(f"{t}_parameter_output", t, "output"),
        ]
        eqs += [("copy", f"{t}_output", f"{t}_input"), ("copy", f"{t}_parameter_output", f"{t}_parameter")]
    vs += [
        Var(f"{real}_fixed_parameter", real, "parameter", "fixed", start=0.5),
        Var(f"{real}_fixed_parameter_output", real, "output"),
        Var(f"{real}_integral", real, "output", start=0.0),
        Var(f"{integer}_counter", integer, "output", start=0),
    ]
    eqs += [("copy", f"{real}_fixed_parameter_output", f"{real}_fixed_parameter"),
            ("integrate", f"{real}_integral", f"{real}_input"), ("count", f"{integer}_counter")]
    if fmi_version == 3:
        vs += [
            Var("n", "UInt64", "structuralParameter", "fixed", start=3),
            Var("Float64_matrix_input", "Float64", "input", start=[0.0] * 6, dims=(2, 3)),
            Var("Float64_matrix_parameter", "Float64", "parameter", "tunable", start=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], dims=(2, 3)),
            Var("Float64_matrix_output", "Float64", "output", dims=(2, 3)),
            Var("Float64_vector_input", "Float64", "input", start=[0.0, 0.0, 0.0], dims=("n",)),
            Var("Float64_vector_parameter", "Float64", "parameter", "tunable", start=[10.0, 20.0, 30.0], dims=("n",)),
            Var("Float64_vector_output", "Float64", "output", dims=("n",)),
        ]
        eqs += [("add", "Float64_matrix_output", "Float64_matrix_input", "Float64_matrix_parameter"),
                ("add", "Float64_vector_output", "Float64_vector_input", "Float64_vector_parameter")]
        if clock:
            vs.append(Var("clock", "Clock", "input"))
    name = "KitFeedthrough" if fmi_version == 2 else "KitFeedthrough3"
    if clock:
        name += "Clock"
    return Model(name, fmi_version, tuple(vs), tuple(eqs), "every FMI type: outputs copy inputs and parameters")


def fast(fmi_version: int = 2, n: int = 4) -> Model:
    """``n`` first-order lags ``y_i += h (u_i - y_i) / tau`` (no direct feedthrough), and
    ``g_i = k * u_i`` (direct feedthrough); parameters ``tau`` = 0.01 s, ``k`` = 2."""
    real = "Real" if fmi_version == 2 else "Float64"
    vs = [Var("tau", real, "parameter", "fixed", start=0.01, unit=None), Var("k", real, "parameter", "tunable", start=2.0)]
    eqs: list[tuple[str, ...]] = []
    for i in range(1, n + 1):
        vs += [Var(f"u{i}", real, "input", start=0.0), Var(f"y{i}", real, "output", start=0.0), Var(f"g{i}", real, "output")]
        eqs += [("lag", f"y{i}", f"u{i}", "tau"), ("gain", f"g{i}", f"u{i}", "k")]
    return Model(f"KitFast{fmi_version}", fmi_version, tuple(vs), tuple(eqs), f"{n} first-order lags and gains")


def van_der_pol(fmi_version: int = 2) -> Model:
    """The Van der Pol oscillator ``x0' = x1``, ``x1' = mu (1 - x0^2) x1 - x0`` (outputs
    ``x0`` start 2, ``x1`` start 0; parameter ``mu`` = 1, fixed), one explicit Euler step per
    doStep: ``x0 += h x1``, ``x1 += h (mu (1 - x0^2) x1 - x0)`` from the old values. No
    inputs: the benchmarks' model of a cheap C FMU (benchmarks/c_fmu_overhead.py)."""
    real = "Real" if fmi_version == 2 else "Float64"
    vs = (Var("x0", real, "output", start=2.0), Var("x1", real, "output", start=0.0),
          Var("mu", real, "parameter", "fixed", start=1.0))
    return Model(f"KitVanDerPol{fmi_version}", fmi_version, vs, (("vdp", "x0", "x1", "mu"),),
                 "Van der Pol oscillator, explicit Euler")


def units_model(fmi_version: int = 2, names: Sequence[str] = ("a", "b", "c", "d")) -> Model:
    """Float inputs ``<name>_in`` copied to outputs ``<name>_out`` (direct feedthrough),
    for unit tests: give units with ``build_fmu(..., units={...})``."""
    real = "Real" if fmi_version == 2 else "Float64"
    vs: list[Var] = []
    eqs: list[tuple[str, ...]] = []
    for nm in names:
        vs += [Var(f"{nm}_in", real, "input", start=0.0), Var(f"{nm}_out", real, "output")]
        eqs.append(("copy", f"{nm}_out", f"{nm}_in"))
    return Model(f"KitUnits{fmi_version}", fmi_version, tuple(vs), tuple(eqs), "feedthrough of Float signals in units")


class Fault(enum.IntEnum):
    """What a faulty model does (parameter ``fault``): nothing, a store through a NULL
    pointer (SIGSEGV), ``abort()`` (SIGABRT), ``exit(fault_exit_status)``, sleep forever
    (``nanosleep`` in a loop: no CPU, signals do not end it) or spin forever (busy loop)."""

    NONE = 0
    SEGV = 1
    ABORT = 2
    EXIT = 3
    HANG = 4
    SPIN = 5


class Phase(enum.IntEnum):
    """The FMI call in which a faulty model faults (parameter ``fault_phase``)."""

    INSTANTIATE = 1     # fmi2Instantiate / fmi3InstantiateCoSimulation (start values only)
    INITIALIZE = 2      # fmi2ExitInitializationMode / fmi3ExitInitializationMode
    DO_STEP = 3         # fmi2DoStep / fmi3DoStep, the first with t >= fault_time
    TERMINATE = 4       # fmi2Terminate / fmi3Terminate
    FREE_INSTANCE = 5   # fmi2FreeInstance / fmi3FreeInstance


def faulty_plant(fmi_version: int = 2, fault: Fault = Fault.NONE, phase: Phase = Phase.DO_STEP,
                 at_time: float = 0.0, when_m: float = 0.0, exit_status: int = 0) -> Model:
    """The plant's interface (``u``, ``F_ext`` -> ``x``, ``v``, ``a``, ``P_L``, ``F_L``,
    ``Q_L``, ``x_v``; parameter ``m`` = 200 kg) with simple dynamics, ``v += h (u - v) /
    tau`` (``tau`` = 0.01 s) and ``x += h v`` (no direct feedthrough; the other outputs stay
    0), that faults as the fixed parameters say: ``fault`` (:class:`Fault`), ``fault_phase``
    (:class:`Phase`), ``fault_time`` (s; doStep only), ``fault_value`` (kg: only when ``m``
    equals it; 0 = any ``m``) and ``fault_exit_status``. The arguments are their start
    values; a scenario may set them as parameters, except for ``Phase.INSTANTIATE``, which
    only sees the start values."""
    real, integer = ("Real", "Integer") if fmi_version == 2 else ("Float64", "Int32")
    vs = [Var("u", real, "input", start=0.0, unit="A"), Var("F_ext", real, "input", start=0.0, unit="N"),
          Var("m", real, "parameter", "fixed", start=200.0, unit="kg"),
          Var("tau", real, "parameter", "fixed", start=0.01, unit="s"),
          Var("x", real, "output", start=0.0, unit="m"), Var("v", real, "output", start=0.0, unit="m/s")]
    vs += [Var(name, real, "output", start=0.0, unit=unit)
           for name, unit in (("a", "m/s2"), ("P_L", "Pa"), ("F_L", "N"), ("Q_L", "m3/s"), ("x_v", "m"))]
    vs += [Var("fault", integer, "parameter", "fixed", start=int(Fault(fault))),
           Var("fault_phase", integer, "parameter", "fixed", start=int(Phase(phase))),
           Var("fault_time", real, "parameter", "fixed", start=float(at_time)),
           Var("fault_value", real, "parameter", "fixed", start=float(when_m)),
           Var("fault_exit_status", integer, "parameter", "fixed", start=int(exit_status))]
    eqs = (("integrate", "x", "v"), ("lag", "v", "u", "tau"))
    name = "KitFaultyPlant" if fmi_version == 2 else "KitFaultyPlant3"
    return Model(name, fmi_version, tuple(vs), eqs, "plant-like FMU that crashes or hangs on demand",
                 fault_watch="m")


# ---------------------------------------------------------------- layout
@dataclass
class _Layout:
    model: Model
    names: dict[str, str]          # model name -> name in the XML
    vr: dict[str, int] = field(default_factory=dict)
    offset: dict[str, int] = field(default_factory=dict)
    nslots: int = 0

    @classmethod
    def of(cls, model: Model, rename: Mapping[str, str] | None) -> _Layout:
        rename = dict(rename or {})
        unknown = set(rename) - {v.name for v in model.variables}
        if unknown:
            raise KeyError(f"rename: {model.name} has no variable(s) {sorted(unknown)}")
        if model.fmi_version == 3 and not any(v.causality == "independent" for v in model.variables):
            model = replace(model, variables=(Var("time", "Float64", "independent"), *model.variables))
        lay = cls(model, {v.name: rename.get(v.name, v.name) for v in model.variables})
        for i, v in enumerate(model.variables):
            lay.vr[v.name] = i
            lay.offset[v.name] = lay.nslots
            lay.nslots += lay.max_size(v)
        return lay

    def fixed_size(self, v: Var) -> int:
        n = 1
        for d in v.dims:
            n *= d if isinstance(d, int) else 1
        return n

    def start_size(self, v: Var) -> int:
        n = 1
        for d in v.dims:
            n *= d if isinstance(d, int) else int(self.model.var(d).start)
        return n

    def max_size(self, v: Var) -> int:
        if v.type == "Clock":
            return 1
        return v.max_size if any(isinstance(d, str) for d in v.dims) else self.fixed_size(v)

    def size_vr(self, v: Var) -> int:
        named = [d for d in v.dims if isinstance(d, str)]
        if len(named) > 1 or (named and len(v.dims) > 1):
            raise ValueError(f"{v.name}: the kit supports one structural dimension, alone")
        return self.vr[named[0]] if named else -1


def _variability(v: Var, fmi_version: int) -> str:
    if v.variability:
        return v.variability
    if v.causality in ("parameter", "structuralParameter"):
        return "fixed"
    return "continuous" if v.type in ("Real", "Float64", "Float32") else "discrete"


def _settable(v: Var, fmi_version: int) -> str:
    if v.causality == "input":
        return "S_ALWAYS"
    if v.causality == "structuralParameter":
        return "S_STRUCTURAL"
    if v.causality == "parameter":
        return "S_ALWAYS" if _variability(v, fmi_version) == "tunable" else "S_BEFORE_INIT_END"
    return "S_NEVER"


def _dependencies(model: Model) -> dict[str, list[str]]:
    """Direct-feedthrough dependencies of each output on inputs."""
    by_dst = {eq[1]: eq for eq in model.equations}
    causality = {v.name: v.causality for v in model.variables}

    def deps(name: str, seen: frozenset[str]) -> set[str]:
        eq = by_dst.get(name)
        if eq is None or eq[0] not in CONTINUOUS_OPS:
            return set()
        out: set[str] = set()
        for arg in eq[2:]:
            if causality[arg] == "input":
                out.add(arg)
            elif causality[arg] in ("output", "local") and arg not in seen:
                out |= deps(arg, seen | {arg})
        return out

    order = [v.name for v in model.variables]
    return {v.name: sorted(deps(v.name, frozenset({v.name})), key=order.index)
            for v in model.variables if v.causality == "output"}


# ---------------------------------------------------------------- XML
def _fmt(value: Any, type_: str) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ in ("Real", "Float64", "Float32"):
        return repr(float(value))
    if type_ == "Binary":
        return bytes(value).hex()
    return str(value)


def _unit_defs_xml(units: set[str], indent: str, base_units: bool = True) -> list[str]:
    lines = [f"{indent}<UnitDefinitions>"]
    for name in sorted(units):
        if not base_units:
            lines.append(f"{indent}  <Unit name={quoteattr(name)}/>")
            continue
        exps, factor, offset = UNITS[name]
        attrs = "".join(f' {k}="{e}"' for k, e in exps.items())
        if factor != 1.0:
            attrs += f' factor="{factor!r}"'
        if offset != 0.0:
            attrs += f' offset="{offset!r}"'
        lines.append(f"{indent}  <Unit name={quoteattr(name)}><BaseUnit{attrs}/></Unit>")
    lines.append(f"{indent}</UnitDefinitions>")
    return lines


def _xml(lay: _Layout, guid: str, caps: Capabilities, units: Mapping[str, str], unit_definitions: bool,
         relative: Sequence[str] = ()) -> str:
    m = lay.model
    v3 = m.fmi_version == 3
    deps = _dependencies(m)
    names = lay.names
    used_units = {u for u in units.values()} | {v.unit for v in m.variables if v.unit}
    head = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="{"3.0" if v3 else "2.0"}" modelName="{m.name}" '
        + (f'instantiationToken="{guid}"' if v3 else f'guid="{guid}"')
        + f' description={quoteattr(m.description)} generationTool="ehss-fmi test kit (tests/cfmus)"'
        + ("" if v3 else ' numberOfEventIndicators="0"') + ' variableNamingConvention="flat">',
    ]
    cs_attrs = {
        "modelIdentifier": m.name,
        "needsExecutionTool": caps.needs_execution_tool,
        "canHandleVariableCommunicationStepSize": caps.variable_step,
        "canBeInstantiatedOnlyOncePerProcess": caps.once_per_process,
        ("canGetAndSetFMUState" if v3 else "canGetAndSetFMUstate"): caps.get_set_state,
        ("canSerializeFMUState" if v3 else "canSerializeFMUstate"): False,
    }
    if v3:
        cs_attrs.update(hasEventMode=caps.event_mode, mightReturnEarlyFromDoStep=caps.early_return,
                        providesIntermediateUpdate=False, canReturnEarlyAfterIntermediateUpdate=False)
    attrs = " ".join(f'{k}="{str(val).lower() if isinstance(val, bool) else val}"' for k, val in cs_attrs.items())
    body = [f"  <CoSimulation {attrs}/>"]
    if used_units:
        body += _unit_defs_xml(used_units, "  ", unit_definitions)
    has_enum = any(v.type == "Enumeration" for v in m.variables)
    if has_enum:
        if v3:
            body += ["  <TypeDefinitions>", '    <EnumerationType name="Option">']
            body += [f'      <Item name="{n}" value="{val}"/>' for n, val in ENUM_ITEMS]
            body += ["    </EnumerationType>", "  </TypeDefinitions>"]
        else:
            body += ["  <TypeDefinitions>", '    <SimpleType name="Option">', "      <Enumeration>"]
            body += [f'        <Item name="{n}" value="{val}"/>' for n, val in ENUM_ITEMS]
            body += ["      </Enumeration>", "    </SimpleType>", "  </TypeDefinitions>"]
    body.append('  <DefaultExperiment startTime="0.0" stopTime="1.0" stepSize="0.01"/>')
    body.append("  <ModelVariables>")
    index: dict[str, int] = {}
    for i, v in enumerate(m.variables):
        index[v.name] = i + 1
        a = [f"name={quoteattr(names[v.name])}", f'valueReference="{lay.vr[v.name]}"']
        if v.description:
            a.append(f"description={quoteattr(v.description)}")
        a.append(f'causality="{v.causality}"')
        if v.type != "Clock":
            a.append(f'variability="{_variability(v, m.fmi_version)}"')
        has_start = v.start is not None and v.type != "Clock"
        if v.causality == "output":
            a.append(f'initial="{"exact" if has_start else "calculated"}"')
        unit = units.get(v.name) or units.get(names[v.name]) or v.unit
        t_attrs = []
        if v.type == "Enumeration":
            t_attrs.append('declaredType="Option"')
        if unit and v.type in ("Real", "Float64", "Float32"):
            t_attrs.append(f"unit={quoteattr(unit)}")
        if v.name in relative or names[v.name] in relative:
            t_attrs.append('relativeQuantity="true"')
        starts = (v.start if isinstance(v.start, list) else [v.start]) if has_start else []
        if has_start and v.dims and len(starts) != lay.start_size(v):
            raise ValueError(f"{v.name}: {len(starts)} start values for size {lay.start_size(v)}")
        children: list[str] = []
        if has_start:
            if v.type in ("String", "Binary") and v3:
                children += [f"<Start value={quoteattr(_fmt(s, v.type))}/>" for s in starts]
            else:
                t_attrs.append(f"start={quoteattr(' '.join(_fmt(s, v.type) for s in starts))}")
        if v3:
            for d in v.dims:
                children.append(f'<Dimension start="{d}"/>' if isinstance(d, int) else f'<Dimension valueReference="{lay.vr[d]}"/>')
            if v.type == "Clock":
                a.append('intervalVariability="triggered"')
            tag = v.type
            inner = "".join(children)
            body.append(f"    <{tag} {' '.join(a + t_attrs)}" + (f">{inner}</{tag}>" if inner else "/>"))
        else:
            body.append(f"    <ScalarVariable {' '.join(a)}><{v.type} {' '.join(t_attrs)}/></ScalarVariable>")
    body.append("  </ModelVariables>")
    body.append("  <ModelStructure>")
    outputs = [v for v in m.variables if v.causality == "output"]
    initial_unknowns = [v for v in outputs if v.start is None]
    if v3:
        for v in outputs:
            body.append(f'    <Output valueReference="{lay.vr[v.name]}" dependencies="{" ".join(str(lay.vr[d]) for d in deps[v.name])}"/>')
        for v in initial_unknowns:
            body.append(f'    <InitialUnknown valueReference="{lay.vr[v.name]}"/>')
    else:
        if outputs:
            body.append("    <Outputs>")
            body += [f'      <Unknown index="{index[v.name]}" dependencies="{" ".join(str(index[d]) for d in deps[v.name])}"/>' for v in outputs]
            body.append("    </Outputs>")
        if initial_unknowns:
            body.append("    <InitialUnknowns>")
            body += [f'      <Unknown index="{index[v.name]}"/>' for v in initial_unknowns]
            body.append("    </InitialUnknowns>")
    body.append("  </ModelStructure>")
    return "\n".join(head + body + ["</fmiModelDescription>", ""])


# ---------------------------------------------------------------- C header
def _c_string(data: bytes) -> str:
    return '"' + "".join(chr(b) if 32 <= b < 127 and chr(b) not in '"\\?' else f"\\{b:03o}" for b in data) + '"'


def _c_value(slot: str, value: Any, type_: str) -> str:
    if type_ in ("Real", "Float64", "Float32"):
        x = float(value)
        return f"{slot}.v.d = {x!r};" if math.isfinite(x) else f"{slot}.v.d = {'NAN' if x != x else ('INFINITY' if x > 0 else '-INFINITY')};"
    if type_ == "Boolean":
        return f"{slot}.v.i = {1 if value else 0};"
    if type_ == "String":
        data = str(value).encode("utf-8")
        return f"{slot}.p = kit_memdup({_c_string(data)}, {len(data)});"
    if type_ == "Binary":
        data = bytes(value)
        return f"{slot}.p = kit_memdup({_c_string(data)}, {len(data)}); {slot}.n = {len(data)};"
    lo, hi = INT_RANGES.get(type_, (-2**63, 2**63 - 1))
    if not lo <= int(value) <= hi:
        raise ValueError(f"start {value} out of range for {type_}")
    if type_.startswith("UInt"):
        return f"{slot}.v.u = UINT64_C({int(value)});"
    return f"{slot}.v.i = INT64_C({int(value)});" if int(value) != -2**63 else f"{slot}.v.i = INT64_MIN;"


def _fault_defines(lay: _Layout) -> list[str]:
    """The value references kit_fault() reads (-1: the model has no faults)."""
    names = {"FAULT": "fault", "FAULT_PHASE": "fault_phase", "FAULT_TIME": "fault_time",
             "FAULT_VALUE": "fault_value", "FAULT_EXIT": "fault_exit_status",
             "FAULT_WATCH": lay.model.fault_watch}
    faulty = "fault" in lay.vr
    return [f"#define KIT_{macro}_VR {lay.vr[name] if faulty else -1}" for macro, name in names.items()]


def _header(lay: _Layout, guid: str, caps: Capabilities) -> str:
    m = lay.model
    kinds = FMI3_TYPES if m.fmi_version == 3 else FMI2_TYPES
    time_vr = [lay.vr[v.name] for v in m.variables if v.causality == "independent"]
    lines = [
        "/* generated by tests/cfmus/kit.py */",
        f"#define KIT_TIME_VR {time_vr[0] if time_vr else -1}",
        f'#define KIT_GUID "{guid}"',
        f"#define KIT_NVARS {len(m.variables)}",
        f"#define KIT_NSLOTS {max(lay.nslots, 1)}",
        f"#define KIT_NOPS {len(m.equations)}",
        f"#define KIT_VARIABLE_STEP {int(caps.variable_step)}",
        f"#define KIT_GET_SET_STATE {int(caps.get_set_state)}",
        f"#define KIT_ONCE_PER_PROCESS {int(caps.once_per_process)}",
        f"#define KIT_HAS_EVENT_MODE {int(caps.event_mode)}",
        f"#define KIT_EARLY_RETURN {int(caps.early_return)}",
        f"#define KIT_EVENT_EVERY {int(caps.event_every)}",
        f"#define KIT_EARLY_EVERY {int(caps.early_return_every)}",
        f"#define KIT_TERMINATE_AT {float(caps.terminate_at)!r}",
        f"#define KIT_STRICT_STOP {int(caps.strict_stop_time)}",
        f"#define KIT_FOREIGN_LOG_ENV {({'': 0, 'null': 1, 'component': 2})[caps.foreign_log_env]}",
        f"#define KIT_NWARN {len(caps.warn_at)}",
        "static const double KIT_WARN_AT[KIT_NWARN > 0 ? KIT_NWARN : 1] = {"
        + (", ".join(repr(float(w)) for w in caps.warn_at) or "0.0") + "};",
        f"#define KIT_DISCARD_AT {float(caps.discard_at)!r}",
        *_fault_defines(lay),
        "static const KitVar KIT_VARS[KIT_NVARS] = {",
    ]
    for v in m.variables:
        if v.type not in kinds:
            raise ValueError(f"{v.name}: type {v.type} is not an FMI {m.fmi_version} type")
        lines.append(f"    {{{kinds[v.type]}, {lay.offset[v.name]}, {lay.fixed_size(v)}, {lay.size_vr(v)}, "
                     f"{lay.max_size(v)}, {_settable(v, m.fmi_version)}, {_c_string(lay.names[v.name].encode())}}},")
    lines.append("};")
    ops = {"copy": "KIT_COPY", "add": "KIT_ADD", "gain": "KIT_GAIN", "integrate": "KIT_INTEGRATE", "lag": "KIT_LAG", "count": "KIT_COUNT",
           "vdp": "KIT_VDP"}
    lines.append("static const KitOp KIT_OPS[KIT_NOPS > 0 ? KIT_NOPS : 1] = {")
    for eq in m.equations:
        op, dst, *args = eq
        a = lay.vr[args[0]] if args else lay.vr[dst]
        b = lay.vr[args[1]] if len(args) > 1 else -1
        lines.append(f"    {{{ops[op]}, {lay.vr[dst]}, {a}, {b}}},")
    lines.append("};")
    lines.append("static void kit_starts(KitSlot *s) {")
    for v in m.variables:
        if v.start is None or v.type == "Clock":
            continue
        values = v.start if isinstance(v.start, list) else [v.start]
        for j, val in enumerate(values):
            lines.append("    " + _c_value(f"s[{lay.offset[v.name] + j}]", val, v.type))
    lines.append("    (void)s;")
    lines.append("}")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- build
def fmi_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def _platform_dir(fmi_version: int, platform: str) -> tuple[str, str]:
    """(directory under binaries/, library suffix) for a platform named like 'linux64'."""
    fmi3 = {"linux64": "x86_64-linux", "win64": "x86_64-windows", "darwin64": "x86_64-darwin", "win32": "x86-windows"}
    suffix = ".dll" if "win" in platform else ".dylib" if "darwin" in platform else ".so"
    if fmi_version == 3:
        return fmi3.get(platform, platform), suffix
    return platform, suffix


def build_fmu(
    model: Model,
    out_dir: Path,
    *,
    capabilities: Capabilities | None = None,
    units: Mapping[str, str] | None = None,
    unit_definitions: bool = True,
    rename: Mapping[str, str] | None = None,
    platforms: Sequence[str] | None = None,
    fmu_name: str | None = None,
    relative: Sequence[str] = (),
) -> Path:
    """Write, compile and zip ``model``; return the ``.fmu`` path in ``out_dir``.

    ``units``: variable name (the model's or the renamed one) -> unit name; the
    ``UnitDefinitions`` of every used unit come from :data:`UNITS`; with
    ``unit_definitions=False`` they are declared by name only (``<Unit name="mm"/>``,
    no ``BaseUnit``). ``rename``: model name ->
    name in the model description (dots, brackets, spaces allowed). ``platforms``: put
    the binary under these platform directories instead of linux64 (``("win64",
    "darwin64")`` makes an FMU that cannot run here). ``relative``: Float variables
    declared ``relativeQuantity="true"`` (differences: unit offsets do not apply).
    """
    caps = capabilities or Capabilities()
    units = dict(units or {})
    for name, unit in units.items():
        if unit_definitions and unit not in UNITS:
            raise KeyError(f"unit {unit!r} (for {name}) is not in the kit's table {sorted(UNITS)}")
    lay = _Layout.of(model, rename)
    known = set(lay.names) | set(lay.names.values())
    if set(units) - known:
        raise KeyError(f"units: {model.name} has no variable(s) {sorted(set(units) - known)}")
    probe = _xml(lay, "0", caps, units, unit_definitions, relative)
    sources = "".join((C_DIR / f).read_text() for f in ("kit_core.h", f"kit_fmi{model.fmi_version}.c"))
    digest = hashlib.sha256((probe + sources + repr(platforms)).encode()).hexdigest()
    guid = "{" + f"{digest[:8]}-{digest[8:12]}-{digest[12:16]}-{digest[16:20]}-{digest[20:32]}" + "}"
    xml = _xml(lay, guid, caps, units, unit_definitions, relative)
    work = Path(out_dir) / f"{fmu_name or model.name}.build"
    work.mkdir(parents=True, exist_ok=True)
    (work / "kit_model.h").write_text(_header(lay, guid, caps))
    lib = work / f"{model.name}.so"
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (gcc) found: the test FMU kit needs one")
    cmd = [cc, "-shared", "-fPIC", "-O2", "-std=gnu11", "-Wall", "-Wno-unused-function",
           f"-I{work}", f"-I{C_DIR}", f"-I{fmi_headers()}", "-o", str(lib), str(C_DIR / f"kit_fmi{model.fmi_version}.c"), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"compiling {model.name} failed:\n{done.stderr}")
    fmu = Path(out_dir) / f"{fmu_name or model.name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", xml)
        for plat in platforms or ("linux64",):
            directory, suffix = _platform_dir(model.fmi_version, plat)
            z.write(lib, f"binaries/{directory}/{model.name}{suffix}")
    return fmu


class Kit:
    """Builds kit FMUs into one directory, each distinct build once (cached by its arguments)."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self._cache: dict[str, Path] = {}

    def build(self, model: Model, **options: Any) -> Path:
        key = repr((model, sorted((k, repr(v)) for k, v in options.items())))
        if key not in self._cache:
            sub = self.directory / hashlib.sha256(key.encode()).hexdigest()[:12]
            sub.mkdir(parents=True, exist_ok=True)
            self._cache[key] = build_fmu(model, sub, **options)
        return self._cache[key]

    # shorthands
    def feedthrough(self, fmi_version: int = 2, *, clock: bool = False, **options: Any) -> Path:
        return self.build(feedthrough(fmi_version, clock=clock), **options)

    def fast(self, fmi_version: int = 2, n: int = 4, **options: Any) -> Path:
        return self.build(fast(fmi_version, n), **options)

    def van_der_pol(self, fmi_version: int = 2, **options: Any) -> Path:
        return self.build(van_der_pol(fmi_version), **options)

    def units(self, fmi_version: int = 2, units: Mapping[str, str] | None = None, **options: Any) -> Path:
        return self.build(units_model(fmi_version), units=units, **options)

    def faulty(self, fmi_version: int = 2, fault: Fault = Fault.NONE, phase: Phase = Phase.DO_STEP, *,
               at_time: float = 0.0, when_m: float = 0.0, exit_status: int = 0, **options: Any) -> Path:
        """:func:`faulty_plant` with these start values (``KitFaultyPlant.fmu``)."""
        return self.build(faulty_plant(fmi_version, fault, phase, at_time, when_m, exit_status), **options)
