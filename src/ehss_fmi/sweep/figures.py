"""Figures of a sweep's results (matplotlib, Agg canvas: no display, no pyplot state).

* for each numeric grid axis and metric: the metric against the axis, one line per
  variant (e.g. SMC against PID over the mass); with several runs per point (other
  axes, Monte Carlo draws) the line is the median and the band the 5-95 % range;
* with Monte Carlo: a histogram of each metric, one per variant, overlaid.

Only runs stored ``ok`` with a defined value are drawn; failed runs are counted in the
titles, and a variant with nothing to draw is named in a note under the plot. Titles
and axes are in words with units: a metric in the display unit of its quantity with an
SI prefix that keeps the numbers readable (``mA``, ``kPa``, ``nm``), a parameter in its
FMU's unit (read from the base scenario's FMUs) with its description. Each figure's
file name comes from the metric and the axis; names that would collide get a suffix,
and :func:`figure_files` gives the mapping (``summary.json`` lists it).
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..figures import axis_label, display, new_figure, plain_text, save_figure
from ..master import units
from ..metrics import METRIC_UNITS
from .spec import SweepSpec

METRIC_NAMES: dict[str, str] = {
    "reaching_time": "reaching time of s", "settling_time": "settling time (1 %)",
    "overshoot_percent": "overshoot", "steady_state_error": "steady-state error",
    "max_abs_u": "largest |u|", "max_abs_P_L": "largest |P_L|", "max_abs_F_L": "largest |F_L|",
    "chattering_index": "chattering index of u", "u_sign_changes": "slope sign changes of u",
}
"""Metrics in words (titles and axis labels)."""

FALLBACK_UNITS: dict[str, str] = {
    "plant.m": "kg", "plant.b": "N.s/m", "plant.beta_e": "Pa", "plant.C_tm": "m5/(N.s)",
    "plant.P_s": "Pa", "plant.tau_v": "s", "plant.k": "N/m", "plant.V_t": "m3",
    "plant.Omega": "m2", "plant.K_v": "m/A",
}
"""Units of the project plant's parameters, for when the base scenario's FMUs cannot be
read (e.g. a spec checked without FMUs); otherwise the FMU's declared unit is used."""

_PREFIXES = ((1e9, "G"), (1e6, "M"), (1e3, "k"), (1.0, ""), (1e-3, "m"), (1e-6, "\u00b5"),
             (1e-9, "n"), (1e-12, "p"), (1e-15, "f"))
_PREFIXABLE = {"m", "A", "Pa", "N"}


@dataclass(frozen=True)
class Quantity:
    """How one axis quantity is labelled: words, unit as written (None: none known)."""

    words: str
    unit: str | None
    definition: units.UnitDefinition | None = None


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_") or "_"


def _number(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def describe_axes(spec: SweepSpec) -> dict[str, Quantity]:
    """Each grid axis and random parameter in words and with its unit, from the base
    scenario's FMUs (description and declared unit); a parameter whose FMU cannot be read
    falls back to :data:`FALLBACK_UNITS` and its name."""
    names = [a.name for a in spec.grid]
    if spec.monte_carlo is not None:
        names += [p.name for p in spec.monte_carlo.parameters]
    found: dict[str, Quantity] = {}
    system = None
    try:
        from ..scenario import load_scenario

        system = load_scenario(spec.base).system()
    except Exception:  # noqa: BLE001 - labels only: any unreadable base falls back
        system = None
    for name in names:
        quantity = None
        if system is not None:
            quantity = _from_system(system, name)
        if quantity is None:
            unit = FALLBACK_UNITS.get(name)
            quantity = Quantity(name, unit, units.KNOWN_UNITS.get(unit) if unit else None)
        found[name] = quantity
    return found


def _from_system(system: object, name: str) -> Quantity | None:
    from ..master import VariableRef

    try:
        ref = VariableRef.parse(name)
        unit = system.variable_unit(ref)
        text = system.variable_description(ref)
    except Exception:  # noqa: BLE001 - not a component.variable (e.g. an action field)
        return None
    words = f"{text.split(' (')[0]} ({name})" if text else name
    return Quantity(words, unit.name, unit.definition)


def _metric_quantity(metric: str) -> Quantity:
    unit = METRIC_UNITS.get(metric) or None
    return Quantity(METRIC_NAMES.get(metric, metric), unit, units.KNOWN_UNITS.get(unit) if unit else None)


def _scale(values: np.ndarray, quantity: Quantity) -> tuple[float, float, str]:
    """(factor, offset, unit) that show ``values`` (in the quantity's unit) readably:
    metres, amperes, pascals and newtons with the SI prefix that puts the largest |value|
    in [1, 1000) (``mA``, ``kPa``, ``nm``), other units as :func:`ehss_fmi.figures.display`
    shows them."""
    if quantity.unit is None:
        return 1.0, 0.0, ""
    base = quantity.definition
    si = None if base is None else next(
        (s for s in _PREFIXABLE if units.KNOWN_UNITS[s].dimension == base.dimension), None)
    if si is None:
        unit, factor, offset = display(base, quantity.unit)
        return factor, offset, unit
    finite = np.abs(values[np.isfinite(values)]) * base.factor
    peak = float(np.max(finite)) if finite.size else 0.0
    scale, prefix = next(((s, p) for s, p in _PREFIXES if peak >= s * 0.9995),
                         (1.0, "") if peak == 0.0 else _PREFIXES[-1])
    return base.factor / scale, 0.0, prefix + si


def _plain_ticks(ax: object, *, y_integer: bool = False) -> None:
    """Tick labels as plain numbers: no offset or ``1e-9`` multiplier above the axis."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    formatter = FuncFormatter(lambda v, _: f"{v:.4g}")
    ax.xaxis.set_major_formatter(formatter)
    ax.yaxis.set_major_formatter(formatter)
    if y_integer:
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))


def _note(ax: object, lines: Sequence[str]) -> None:
    """Variants missing from a plot, as legend entries without a line (drawn before the
    legend)."""
    for line in lines:
        ax.plot([], [], " ", label=plain_text(line))


def _absent(variant: str, metric: str, missing_roles: Mapping[str, Mapping[str, Sequence[str]]]) -> str:
    roles = (missing_roles.get(variant) or {}).get(metric)
    if roles:
        return f"not shown: {variant} (its scenario maps no {', '.join(roles)})"
    return f"not shown: {variant} (no ok run with a value)"


def plot_against(rows: Sequence[Mapping[str, object]], axis: str, metric: str,
                 variants: Sequence[str], path: Path, quantity: Quantity | None = None,
                 missing_roles: Mapping[str, Mapping[str, Sequence[str]]] | None = None) -> Path | None:
    """The metric against one parameter, a line per variant; ``None`` if nothing to draw."""
    quantity = quantity or Quantity(axis, FALLBACK_UNITS.get(axis),
                                    units.KNOWN_UNITS.get(FALLBACK_UNITS.get(axis, "")))
    measured = _metric_quantity(metric)
    series, failed, absent = [], 0, []
    for variant in variants:
        by_x: dict[float, list[float]] = defaultdict(list)
        for row in rows:
            if row["variant"] != variant:
                continue
            x = _number(row.get(axis))
            if x is None:
                continue
            if row["status"] != "ok":
                failed += 1
                continue
            y = _number(row.get(metric))
            if y is not None:
                by_x[x].append(y)
        if by_x:
            series.append((variant, by_x))
        else:
            absent.append(_absent(variant, metric, missing_roles or {}))
    if not series:
        return None
    every_x = np.array(sorted({x for _, by_x in series for x in by_x}))
    every_y = np.array([y for _, by_x in series for ys in by_x.values() for y in ys])
    fx, ox, x_unit = _scale(every_x, quantity)
    fy, oy, y_unit = _scale(every_y, measured)
    figure = new_figure(6.4, 4.4)
    ax = figure.add_subplot()
    banded = False
    for variant, by_x in series:
        xs = np.array(sorted(by_x))
        samples = [np.array(by_x[x]) for x in xs]
        median = np.array([np.median(s) for s in samples])
        (line,) = ax.plot(xs * fx + ox, median * fy + oy, marker="o", markersize=3,
                          label=plain_text(variant))
        if any(s.size > 1 for s in samples):
            low = np.array([np.percentile(s, 5) for s in samples])
            high = np.array([np.percentile(s, 95) for s in samples])
            ax.fill_between(xs * fx + ox, low * fy + oy, high * fy + oy, color=line.get_color(),
                            alpha=0.2, linewidth=0)
            banded = True
    ax.set_xlabel(axis_label(plain_text(quantity.words), x_unit))
    ax.set_ylabel(axis_label(measured.words, y_unit))
    _plain_ticks(ax)
    ax.grid(True, alpha=0.3)
    _note(ax, absent)
    ax.legend(fontsize="small")
    title = f"{measured.words.capitalize()} against {plain_text(quantity.words)}"
    if banded:
        title += "\n(median, 5-95 % band)"
    ax.set_title(title + (f" ({failed} failed runs not shown)" if failed else ""), fontsize="medium")
    return save_figure(figure, path, dpi=120)


def plot_histogram(rows: Sequence[Mapping[str, object]], metric: str,
                   variants: Sequence[str], path: Path, bins: int = 40,
                   missing_roles: Mapping[str, Mapping[str, Sequence[str]]] | None = None) -> Path | None:
    """Histograms of a metric over the ok runs, one per variant; ``None`` if empty."""
    values = {v: np.array([y for row in rows if row["variant"] == v and row["status"] == "ok"
                           for y in [_number(row.get(metric))] if y is not None])
              for v in variants}
    absent = [_absent(v, metric, missing_roles or {}) for v, a in values.items() if not a.size]
    values = {v: a for v, a in values.items() if a.size}
    if not values:
        return None
    measured = _metric_quantity(metric)
    everything = np.concatenate(list(values.values()))
    factor, offset, unit = _scale(everything, measured)
    figure = new_figure(6.4, 4.4)
    ax = figure.add_subplot()
    lo, hi = float(np.min(everything)) * factor + offset, float(np.max(everything)) * factor + offset
    edges = np.linspace(lo, hi, bins + 1) if hi > lo else np.array([lo - 0.5, lo + 0.5])
    for variant, data in values.items():
        data_shown = data * factor + offset
        ax.hist(data_shown, bins=edges, histtype="step", linewidth=1.5,
                label=f"{plain_text(variant)} (n={data.size}, median {np.median(data_shown):.4g} {unit})".rstrip())
    ax.set_xlabel(axis_label(measured.words, unit))
    ax.set_ylabel("runs")
    _plain_ticks(ax, y_integer=True)
    ax.grid(True, alpha=0.3)
    _note(ax, absent)
    ax.legend(fontsize="small")
    failed = sum(1 for row in rows if row["status"] != "ok")
    ax.set_title(f"{measured.words.capitalize()}: Monte Carlo distribution"
                 + (f" ({failed} failed runs)" if failed else ""), fontsize="medium")
    return save_figure(figure, path, dpi=120)


def figure_files(spec: SweepSpec) -> dict[str, dict[str, str]]:
    """The figure files :func:`plot_sweep` may write, each with what it shows
    (``{"metric": ..., "axis": ...}`` or ``{"metric": ..., "histogram": "monte_carlo"}``),
    in drawing order. Two figures whose names would be equal (axes ``plant.m_x`` and
    ``plant_m.x``, or names equal but for case) get ``_2``, ``_3``, ... appended."""
    planned: list[tuple[str, dict[str, str]]] = []
    for axis in spec.grid:
        if not all(_number(v) is not None for v in axis.values) or len(axis.values) < 2:
            continue
        for metric in spec.metrics:
            planned.append((f"{_slug(metric)}_vs_{_slug(axis.name)}", {"metric": metric, "axis": axis.name}))
    if spec.monte_carlo is not None:
        for metric in spec.metrics:
            planned.append((f"hist_{_slug(metric)}", {"metric": metric, "histogram": "monte_carlo"}))
    files: dict[str, dict[str, str]] = {}
    taken: set[str] = set()
    for stem, what in planned:
        name, n = stem, 1
        while name.casefold() in taken:
            n += 1
            name = f"{stem}_{n}"
        taken.add(name.casefold())
        files[f"{name}.png"] = what
    return files


def plot_sweep(spec: SweepSpec, rows: Sequence[Mapping[str, object]], directory: Path,
               missing_roles: Mapping[str, Mapping[str, Sequence[str]]] | None = None) -> list[Path]:
    """All figures of a sweep into ``directory`` (names: :func:`figure_files`); returns
    the files written. ``missing_roles``: variant -> metric -> the roles its scenario
    lacks (named in the note of a plot the variant is missing from)."""
    directory.mkdir(parents=True, exist_ok=True)
    variants = [v.name for v in spec.variants]
    quantities = describe_axes(spec)
    written: list[Path] = []
    for name, what in figure_files(spec).items():
        path = directory / name
        if "axis" in what:
            done = plot_against(rows, what["axis"], what["metric"], variants, path,
                                quantities.get(what["axis"]), missing_roles)
        else:
            done = plot_histogram(rows, what["metric"], variants, path, missing_roles=missing_roles)
        if done is not None:
            written.append(done)
    return written
