"""Sweep specifications: TOML files parsed and validated once into frozen objects.

A spec names a base scenario, the parameters to vary (grids, combined as a Cartesian
product, and Monte Carlo draws), optional controller variants and the metrics to
collect. See ``docs/sweeps.md`` for the format. Every error is a
:class:`~ehss_fmi.sweep.errors.SweepSpecError` naming the file, the key path and the
value; unknown keys are rejected.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from enum import Enum
from pathlib import Path
from typing import Union

import numpy as np

from ..names import name_problem
from ..metrics import ResponseMetrics
from .errors import SweepSpecError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

ParamValue = Union[float, int, bool, str]
"""A parameter value as written in TOML (floats for physical quantities, SI units)."""

METRIC_NAMES: tuple[str, ...] = tuple(f.name for f in fields(ResponseMetrics))
"""Names a spec may list under ``sweep.metrics`` (the fields of ``ResponseMetrics``)."""

MAX_RUNS = 1_000_000
"""Upper bound on the number of runs of one spec (guards against typos like 1e9 draws)."""

_PARAMETER_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z_][A-Za-z0-9_]*$")
_ACTION_FIELD = re.compile(r"^(?:actions|noise)\[\d+\]\.[a-z_]+(?:\.[a-z_]+)?$")


def is_action_field(name: str) -> bool:
    """True for a field of the scenario's ``[[actions]]``/``[[noise]]``: ``"actions[0].set"``,
    ``"actions[1].ramp.to"``, ``"noise[0].std"`` (applied by ``Scenario.with_field``)."""
    return _ACTION_FIELD.match(name) is not None
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


# --------------------------------------------------------------------------- paths


def _key_path(parts: Sequence[str | int]) -> str:
    """Format key parts the way TOML writes them: ``grid."plant.m".values[2]``."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
            continue
        text = part if _BARE_KEY.match(part) else '"' + part.replace('"', '\\"') + '"'
        out += text if not out else "." + text
    return out or "<root>"


class _Ctx:
    """Where a value came from: the file and the key path, for error messages."""

    def __init__(self, file: str, parts: tuple[str | int, ...] = ()) -> None:
        self.file = file
        self.parts = parts

    def child(self, part: str | int) -> _Ctx:
        return _Ctx(self.file, self.parts + (part,))

    @property
    def key(self) -> str:
        return _key_path(self.parts)

    def error(self, value: object, reason: str) -> SweepSpecError:
        return SweepSpecError(self.file, self.key, value, reason)


def _table(ctx: _Ctx, value: object) -> Mapping[str, object]:
    if not isinstance(value, Mapping):
        raise ctx.error(value, "must be a table")
    return value


def _reject_unknown(ctx: _Ctx, table: Mapping[str, object], allowed: Sequence[str]) -> None:
    for key in table:
        if key not in allowed:
            raise ctx.child(key).error(
                table[key], f"unknown key (allowed: {', '.join(allowed)})")


def _require(ctx: _Ctx, table: Mapping[str, object], key: str) -> object:
    if key not in table:
        raise ctx.child(key).error(None, "required key is missing")
    return table[key]


def _real(ctx: _Ctx, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ctx.error(value, "must be a real number")
    if not math.isfinite(value):
        raise ctx.error(value, "must be finite")
    return float(value)


def _positive(ctx: _Ctx, value: object) -> float:
    number = _real(ctx, value)
    if number <= 0.0:
        raise ctx.error(value, "must be > 0")
    return number


def _integer(ctx: _Ctx, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ctx.error(value, "must be an integer")
    if value < minimum:
        raise ctx.error(value, f"must be >= {minimum}")
    return value


def _string(ctx: _Ctx, value: object) -> str:
    if not isinstance(value, str) or not value:
        raise ctx.error(value, "must be a non-empty string")
    return value


def _scalar(ctx: _Ctx, value: object) -> ParamValue:
    if isinstance(value, bool) or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return _real(ctx, value)
    raise ctx.error(value, "must be a number, boolean or string")


def _parameter_name(ctx: _Ctx, name: str, value: object) -> str:
    if not _PARAMETER_NAME.match(name) and not is_action_field(name):
        raise ctx.error(value, f"{name!r} is not a parameter: a parameter is named 'component.parameter', "
                              "e.g. 'plant.m', or a field of an action or noise, e.g. 'actions[0].set'")
    return name


def _existing_file(ctx: _Ctx, value: object, directory: Path) -> Path:
    text = _string(ctx, value)
    try:
        path = (directory / text).resolve()
    except (OSError, RuntimeError) as exc:  # RuntimeError: symlink loop (Python < 3.13)
        raise ctx.error(value, f"cannot resolve the path: {getattr(exc, 'strerror', None) or exc}") from None
    if not path.is_file():
        raise ctx.error(value, f"no such file: {path}")
    return path


def _flatten_parameters(ctx: _Ctx, table: Mapping[str, object], leaf_keys: Sequence[str]
                        ) -> list[tuple[str, _Ctx, object]]:
    """``{"plant.m": X}`` and ``{plant = {m = X}}`` (TOML dotted keys) both give plant.m.

    A table containing any of ``leaf_keys`` (or a non-table) is a leaf.
    """
    out: list[tuple[str, _Ctx, object]] = []

    def walk(prefix: str, here: _Ctx, value: object) -> None:
        if isinstance(value, Mapping) and not any(k in value for k in leaf_keys) \
                and "." not in prefix:
            if not value:
                raise here.error(dict(value), "empty table")
            for key, item in value.items():
                walk(f"{prefix}.{key}" if prefix else key, here.child(key), item)
            return
        out.append((_parameter_name(here, prefix, value), here, value))

    for key, value in table.items():
        walk(key, ctx.child(key), value)
    return out


# --------------------------------------------------------------------------- grids


class AxisKind(str, Enum):
    """How a grid axis is written."""

    VALUES = "values"
    LINSPACE = "linspace"
    GEOMSPACE = "geomspace"


@dataclass(frozen=True)
class GridAxis:
    """One varied parameter of the grid and its values (in the parameter's SI unit)."""

    name: str
    kind: AxisKind
    values: tuple[ParamValue, ...]


def _parse_axis(ctx: _Ctx, name: str, value: object, room: int = MAX_RUNS) -> GridAxis:
    """One axis; ``room``: the most values it may have (the runs the axes before it leave),
    checked before numpy builds it."""
    if isinstance(value, list):  # "plant.m" = [20.0, 75.0]: shorthand for values
        value = {"values": value}
    table = _table(ctx, value)
    kinds = [k for k in table if k in AxisKind._value2member_map_]
    _reject_unknown(ctx, table, [k.value for k in AxisKind])
    if len(kinds) != 1:
        raise ctx.error(dict(table), "give exactly one of values, linspace, geomspace")
    kind = AxisKind(kinds[0])
    here = ctx.child(kind.value)
    raw = table[kind.value]
    if kind is AxisKind.VALUES:
        if not isinstance(raw, list) or not raw:
            raise here.error(raw, "must be a non-empty array")
        values = tuple(_scalar(here.child(i), v) for i, v in enumerate(raw))
        if len({(type(v), v) for v in values}) != len(values):
            raise here.error(raw, "values must be distinct")
        return GridAxis(name, kind, values)
    if not isinstance(raw, list) or len(raw) != 3:
        raise here.error(raw, f"must be [start, stop, count] as for numpy.{kind.value}")
    start = _real(here.child(0), raw[0])
    stop = _real(here.child(1), raw[1])
    count = _integer(here.child(2), raw[2], 1)
    if count > MAX_RUNS:  # before numpy allocates the axis
        raise here.child(2).error(raw[2], f"more than {MAX_RUNS} values (the limit of runs of one spec)")
    if count > room:
        raise here.child(2).error(raw[2], f"with the axes before it, the grid expands to more than "
                                          f"{MAX_RUNS} runs (the limit of one spec)")
    if count > 1 and start == stop:
        raise here.error(raw, "start == stop would repeat one value")
    if kind is AxisKind.GEOMSPACE:
        if start <= 0.0 or stop <= 0.0:
            raise here.error(raw, "geomspace needs start > 0 and stop > 0")
        grid = np.geomspace(start, stop, count)
    else:
        grid = np.linspace(start, stop, count)
    return GridAxis(name, kind, tuple(float(v) for v in grid))


# --------------------------------------------------------------------------- distributions


class DistributionKind(str, Enum):
    """Distributions of Monte Carlo parameters."""

    UNIFORM = "uniform"
    NORMAL = "normal"
    LOGNORMAL = "lognormal"
    TRUNCNORMAL = "truncnormal"


@dataclass(frozen=True)
class Distribution:
    """A distribution of one parameter; its numbers are in the parameter's SI unit.

    uniform: ``low``, ``high``; normal: ``mean``, ``std``; lognormal: ``median`` and
    ``sigma`` (the standard deviation of the natural log, dimensionless); truncnormal:
    ``mean``, ``std`` of the parent normal and the bounds ``low``, ``high``.
    Unused fields are ``None``.
    """

    kind: DistributionKind
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    median: float | None = None
    sigma: float | None = None

    def sample(self, rng: np.random.Generator, size: int | None = None) -> np.ndarray:
        """Draw ``size`` values (an array; ``size=None`` gives one value as a 0-d array)."""
        kind = self.kind
        if kind is DistributionKind.UNIFORM:
            return np.asarray(rng.uniform(self.low, self.high, size))
        if kind is DistributionKind.NORMAL:
            return np.asarray(rng.normal(self.mean, self.std, size))
        if kind is DistributionKind.LOGNORMAL:
            return np.asarray(rng.lognormal(math.log(self.median), self.sigma, size))
        # Truncated normal by inversion of the CDF: one uniform per draw, so the number
        # of random numbers used never depends on the values (unlike rejection).
        from scipy.special import ndtr, ndtri

        a = ndtr((self.low - self.mean) / self.std)
        b = ndtr((self.high - self.mean) / self.std)
        q = rng.uniform(a, b, size)
        return np.clip(self.mean + self.std * ndtri(q), self.low, self.high)

    def moments(self) -> tuple[float, float]:
        """Exact (mean, standard deviation) of the distribution."""
        kind = self.kind
        if kind is DistributionKind.UNIFORM:
            return (self.low + self.high) / 2.0, (self.high - self.low) / math.sqrt(12.0)
        if kind is DistributionKind.NORMAL:
            return self.mean, self.std
        if kind is DistributionKind.LOGNORMAL:
            s2 = self.sigma ** 2
            mean = self.median * math.exp(s2 / 2.0)
            return mean, mean * math.sqrt(math.expm1(s2))
        from scipy.special import ndtr

        alpha = (self.low - self.mean) / self.std
        beta = (self.high - self.mean) / self.std
        z = ndtr(beta) - ndtr(alpha)
        phi_a = math.exp(-alpha * alpha / 2.0) / math.sqrt(2.0 * math.pi)
        phi_b = math.exp(-beta * beta / 2.0) / math.sqrt(2.0 * math.pi)
        mean = self.mean + self.std * (phi_a - phi_b) / z
        a_term = alpha * phi_a if math.isfinite(alpha) else 0.0
        b_term = beta * phi_b if math.isfinite(beta) else 0.0
        var = self.std ** 2 * (1.0 + (a_term - b_term) / z - ((phi_a - phi_b) / z) ** 2)
        return mean, math.sqrt(var)


_DISTRIBUTION_KEYS: dict[DistributionKind, tuple[str, ...]] = {
    DistributionKind.UNIFORM: ("low", "high"),
    DistributionKind.NORMAL: ("mean", "std"),
    DistributionKind.LOGNORMAL: ("median", "sigma"),
    DistributionKind.TRUNCNORMAL: ("mean", "std", "low", "high"),
}


def _parse_distribution(ctx: _Ctx, value: object) -> Distribution:
    table = _table(ctx, value)
    raw_kind = _require(ctx, table, "distribution")
    try:
        kind = DistributionKind(raw_kind)
    except ValueError:
        raise ctx.child("distribution").error(
            raw_kind, "unknown distribution (known: "
            + ", ".join(k.value for k in DistributionKind) + ")") from None
    keys = _DISTRIBUTION_KEYS[kind]
    _reject_unknown(ctx, table, ("distribution",) + keys)
    numbers = {k: _real(ctx.child(k), _require(ctx, table, k)) for k in keys}
    for k in ("std", "sigma", "median"):
        if k in numbers and numbers[k] <= 0.0:
            raise ctx.child(k).error(table[k], "must be > 0")
    if "low" in numbers and numbers["low"] >= numbers["high"]:
        raise ctx.child("high").error(table["high"], f"must be > low = {table['low']!r}")
    if kind is DistributionKind.TRUNCNORMAL:
        from scipy.special import ndtr

        mass = ndtr((numbers["high"] - numbers["mean"]) / numbers["std"]) - ndtr(
            (numbers["low"] - numbers["mean"]) / numbers["std"])
        if mass < 1e-9:
            raise ctx.error(dict(table), "the bounds hold (almost) no probability of "
                                         "the parent normal")
    return Distribution(kind, **numbers)


@dataclass(frozen=True)
class RandomParameter:
    """A Monte Carlo parameter: its name (``component.parameter``) and distribution."""

    name: str
    distribution: Distribution


@dataclass(frozen=True)
class MonteCarlo:
    """``draws`` joint draws of independent parameters (common to all variants and grid
    points: draw j uses the same values everywhere, for paired comparisons)."""

    draws: int
    parameters: tuple[RandomParameter, ...]


def _parse_monte_carlo(ctx: _Ctx, value: object) -> MonteCarlo:
    table = _table(ctx, value)
    _reject_unknown(ctx, table, ("draws", "parameters"))
    draws = _integer(ctx.child("draws"), _require(ctx, table, "draws"), 1)
    if draws > MAX_RUNS:
        raise ctx.child("draws").error(draws, f"more than {MAX_RUNS} runs")
    pctx = ctx.child("parameters")
    params = _table(pctx, _require(ctx, table, "parameters"))
    if not params:
        raise pctx.error(dict(params), "name at least one parameter")
    out = tuple(RandomParameter(name, _parse_distribution(here, raw))
                for name, here, raw in _flatten_parameters(pctx, params, ("distribution",)))
    for name, here, raw in _flatten_parameters(pctx, params, ("distribution",)):
        if is_action_field(name) and name.endswith(".seed"):
            raise here.error(raw, "a noise seed is an integer: vary it in [grid] (values = [1, 2, 3])")
    return MonteCarlo(draws, out)


# --------------------------------------------------------------------------- variants


@dataclass(frozen=True)
class Variant:
    """An alternative of the system, e.g. another controller.

    Attributes:
        name: label used in the store and in figure legends.
        scenario: absolute path of the scenario this variant runs (default: the base).
        parameters: fixed ``(component.parameter, value)`` overrides of the variant.
        fmus: ``(component, fmu)`` replacements, e.g. ``("controller", "PidController.fmu")``;
            the FMU is given as written (a path relative to the spec, or a name the
            scenario layer resolves).
    """

    name: str
    scenario: Path
    parameters: tuple[tuple[str, ParamValue], ...] = ()
    fmus: tuple[tuple[str, str], ...] = ()


def _parse_variant(ctx: _Ctx, value: object, base: Path, directory: Path) -> Variant:
    table = _table(ctx, value)
    _reject_unknown(ctx, table, ("name", "scenario", "parameters", "fmus"))
    name = _string(ctx.child("name"), _require(ctx, table, "name"))
    if name_problem(name) is not None:
        raise ctx.child("name").error(name, name_problem(name))
    scenario = base
    if "scenario" in table:
        scenario = _existing_file(ctx.child("scenario"), table["scenario"], directory)
    params: list[tuple[str, ParamValue]] = []
    if "parameters" in table:
        pctx = ctx.child("parameters")
        for pname, here, raw in _flatten_parameters(pctx, _table(pctx, table["parameters"]),
                                                    ()):
            params.append((pname, _scalar(here, raw)))
    fmus: list[tuple[str, str]] = []
    if "fmus" in table:
        fctx = ctx.child("fmus")
        for component, raw in _table(fctx, table["fmus"]).items():
            if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", component):
                raise fctx.child(component).error(raw, "not a component name")
            fmus.append((component, _string(fctx.child(component), raw)))
    return Variant(name, scenario, tuple(params), tuple(fmus))


# --------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep specification.

    Attributes:
        file: the spec's path (absolute), or ``None`` for specs parsed from text.
        name: the sweep's name (default output directory name).
        base: absolute path of the base scenario.
        seed: the spec's seed (a non-negative integer).
        metrics: the ``ResponseMetrics`` fields to collect.
        grid: the grid axes (their Cartesian product; empty: a single point).
        monte_carlo: the Monte Carlo draws, or ``None``.
        variants: the variants (at least one; a spec without ``[[variants]]`` has one
            called ``base`` running the base scenario).
        description: free text, or ``None``.
        run_timeout: wall-time limit of one run, s (``sweep.run_timeout``), or ``None``.
    """

    file: Path | None
    name: str
    base: Path
    seed: int
    metrics: tuple[str, ...]
    grid: tuple[GridAxis, ...]
    monte_carlo: MonteCarlo | None
    variants: tuple[Variant, ...]
    description: str | None = None
    run_timeout: float | None = None

    @property
    def varied(self) -> tuple[str, ...]:
        """Names of the varied parameters: grid axes, then Monte Carlo parameters."""
        mc = self.monte_carlo.parameters if self.monte_carlo else ()
        return tuple(a.name for a in self.grid) + tuple(p.name for p in mc)

    @property
    def grid_points(self) -> int:
        return math.prod(len(a.values) for a in self.grid)

    @property
    def run_count(self) -> int:
        draws = self.monte_carlo.draws if self.monte_carlo else 1
        return len(self.variants) * self.grid_points * draws


_TOP_KEYS = ("sweep", "grid", "monte_carlo", "variants")
_SWEEP_KEYS = ("name", "base", "seed", "metrics", "description", "run_timeout")


def parse_spec(data: Mapping[str, object], file: str | Path = "<string>",
               directory: Path | None = None) -> SweepSpec:
    """Validate a parsed TOML document; relative paths are resolved against ``directory``
    (default: the directory of ``file``, or the current directory)."""
    source = str(file)
    if directory is None:
        directory = Path(file).resolve().parent if source != "<string>" else Path.cwd()
    root = _Ctx(source)
    _reject_unknown(root, data, _TOP_KEYS)
    sctx = root.child("sweep")
    sweep = _table(sctx, _require(root, data, "sweep"))
    _reject_unknown(sctx, sweep, _SWEEP_KEYS)
    name = _string(sctx.child("name"), _require(sctx, sweep, "name"))
    if name_problem(name) is not None:
        raise sctx.child("name").error(name, name_problem(name))
    base = _existing_file(sctx.child("base"), _require(sctx, sweep, "base"), directory)
    seed = _integer(sctx.child("seed"), _require(sctx, sweep, "seed"), 0)
    metrics: tuple[str, ...] = METRIC_NAMES
    if "metrics" in sweep:
        mctx = sctx.child("metrics")
        raw = sweep["metrics"]
        if not isinstance(raw, list) or not raw:
            raise mctx.error(raw, "must be a non-empty array of metric names")
        for i, metric in enumerate(raw):
            if metric not in METRIC_NAMES:
                raise mctx.child(i).error(
                    metric, "unknown metric (known: " + ", ".join(METRIC_NAMES) + ")")
        if len(set(raw)) != len(raw):
            raise mctx.error(raw, "metrics listed twice")
        metrics = tuple(raw)
    description = None
    if "description" in sweep:
        description = _string(sctx.child("description"), sweep["description"])
    run_timeout = None
    if "run_timeout" in sweep:
        run_timeout = _positive(sctx.child("run_timeout"), sweep["run_timeout"])

    grid: tuple[GridAxis, ...] = ()
    if "grid" in data:
        gctx = root.child("grid")
        gtable = _table(gctx, data["grid"])
        axes: list[GridAxis] = []
        points = 1
        for pname, here, raw in _flatten_parameters(gctx, gtable, tuple(k.value for k in AxisKind)):
            axes.append(_parse_axis(here, pname, raw, MAX_RUNS // points))
            points *= len(axes[-1].values)
            if points > MAX_RUNS:  # a values list: refused before the next axis is built
                raise here.error(len(axes[-1].values), f"with the axes before it, the grid expands to "
                                                       f"more than {MAX_RUNS} runs (the limit of one "
                                                       "spec)")
        grid = tuple(axes)
    monte_carlo = None
    if "monte_carlo" in data:
        monte_carlo = _parse_monte_carlo(root.child("monte_carlo"), data["monte_carlo"])
    if not grid and monte_carlo is None:
        raise root.error(None, "give a [grid], a [monte_carlo] or both")

    variants: tuple[Variant, ...] = (Variant("base", base),)
    if "variants" in data:
        vctx = root.child("variants")
        raw_variants = data["variants"]
        if not isinstance(raw_variants, list) or not raw_variants:
            raise vctx.error(raw_variants, "must be a non-empty array of tables "
                                           "([[variants]])")
        variants = tuple(_parse_variant(vctx.child(i), v, base, directory)
                         for i, v in enumerate(raw_variants))
        seen: set[str] = set()
        for i, variant in enumerate(variants):
            if variant.name in seen:
                raise vctx.child(i).child("name").error(variant.name, "variant named twice")
            seen.add(variant.name)

    spec = SweepSpec(Path(source).resolve() if source != "<string>" else None, name, base,
                     seed, metrics, grid, monte_carlo, variants, description, run_timeout)
    varied = spec.varied
    for pname in varied:
        if varied.count(pname) > 1:
            raise root.error(pname, "parameter varied twice (in the grid and/or the "
                                    "Monte Carlo)")
    for i, variant in enumerate(variants):
        for pname, value in variant.parameters:
            if pname in varied:
                raise root.child("variants").child(i).child("parameters").child(
                    pname).error(value, "this parameter is varied by the sweep")
    if spec.run_count > MAX_RUNS:
        raise root.error(spec.run_count, f"the spec expands to more than {MAX_RUNS} runs")
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file."""
    path = Path(path)
    try:
        with path.open("rb") as stream:
            data = tomllib.load(stream)
    except FileNotFoundError:
        raise SweepSpecError(path, "<root>", None, "no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError(path, "<root>", None, f"not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise SweepSpecError(path, "<root>", None, f"not UTF-8 text (byte "
                             f"{exc.object[exc.start]:#04x} at offset {exc.start})") from None
    except OSError as exc:
        raise SweepSpecError(path, "<root>", None, f"cannot read: {exc.strerror or exc}") from None
    return parse_spec(data, path)


def loads_spec(text: str, directory: Path | None = None) -> SweepSpec:
    """Validate a spec given as TOML text (paths relative to ``directory``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError("<string>", "<root>", None, f"not valid TOML: {exc}") from None
    return parse_spec(data, "<string>", directory)
