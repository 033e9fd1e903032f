"""Figures of a sweep's results (matplotlib, Agg canvas: no display, no pyplot state).

* for each numeric grid axis and metric: the metric against the axis, one line per
  variant (e.g. SMC against PID over the mass); with several runs per point (other
  axes, Monte Carlo draws) the line is the median and the band the 5-95 % range;
* with Monte Carlo: a histogram of each metric, one per variant, overlaid.

Only runs stored ``ok`` with a defined value are drawn; failed runs are counted in the
titles.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .spec import SweepSpec

UNITS: dict[str, str] = {
    "plant.m": "kg", "plant.b": "N·s/m", "plant.beta_e": "Pa", "plant.C_tm": "m⁵/(N·s)",
    "plant.P_s": "Pa", "plant.tau_v": "s", "plant.k": "N/m", "plant.V_t": "m³",
    "plant.Omega": "m²", "plant.K_v": "m/A",
    "reaching_time": "s", "settling_time": "s", "overshoot_percent": "%",
    "steady_state_error": "m", "max_abs_u": "A", "max_abs_P_L": "Pa", "max_abs_F_L": "N",
    "chattering_index": "-", "u_sign_changes": "-",
}
"""Units for axis labels (names without an entry are labelled without a unit)."""


def _label(name: str) -> str:
    unit = UNITS.get(name)
    return f"{name} [{unit}]" if unit else name


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")


def _number(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def _new_figure() -> tuple[object, object]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.add_subplot()


def plot_against(rows: Sequence[Mapping[str, object]], axis: str, metric: str,
                 variants: Sequence[str], path: Path) -> Path | None:
    """The metric against one parameter, a line per variant; ``None`` if nothing to draw."""
    figure, ax = _new_figure()
    drawn = False
    banded = False
    failed = 0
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
        if not by_x:
            continue
        xs = np.array(sorted(by_x))
        samples = [np.array(by_x[x]) for x in xs]
        median = np.array([np.median(s) for s in samples])
        (line,) = ax.plot(xs, median, marker="o", markersize=3, label=variant)
        if any(s.size > 1 for s in samples):
            low = np.array([np.percentile(s, 5) for s in samples])
            high = np.array([np.percentile(s, 95) for s in samples])
            ax.fill_between(xs, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
            banded = True
        drawn = True
    if not drawn:
        return None
    ax.set_xlabel(_label(axis))
    ax.set_ylabel(_label(metric))
    ax.grid(True, alpha=0.3)
    ax.legend()
    title = f"{metric} against {axis}" + (": median, 5-95 % band" if banded else "")
    ax.set_title(title + (f" ({failed} failed runs not shown)" if failed else ""),
                 fontsize="medium")
    figure.savefig(path, dpi=120)
    return path


def plot_histogram(rows: Sequence[Mapping[str, object]], metric: str,
                   variants: Sequence[str], path: Path, bins: int = 40) -> Path | None:
    """Histograms of a metric over the ok runs, one per variant; ``None`` if empty."""
    values = {v: np.array([y for row in rows if row["variant"] == v and row["status"] == "ok"
                           for y in [_number(row.get(metric))] if y is not None])
              for v in variants}
    values = {v: a for v, a in values.items() if a.size}
    if not values:
        return None
    figure, ax = _new_figure()
    everything = np.concatenate(list(values.values()))
    lo, hi = float(np.min(everything)), float(np.max(everything))
    edges = np.linspace(lo, hi, bins + 1) if hi > lo else np.array([lo - 0.5, lo + 0.5])
    for variant, data in values.items():
        ax.hist(data, bins=edges, histtype="step", linewidth=1.5,
                label=f"{variant} (n={data.size}, median {np.median(data):.4g})")
    ax.set_xlabel(_label(metric))
    ax.set_ylabel("runs")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    failed = sum(1 for row in rows if row["status"] != "ok")
    ax.set_title(f"{metric}: Monte Carlo" + (f" ({failed} failed runs)" if failed else ""),
                 fontsize="medium")
    figure.savefig(path, dpi=120)
    return path


def plot_sweep(spec: SweepSpec, rows: Sequence[Mapping[str, object]], directory: Path
               ) -> list[Path]:
    """All figures of a sweep into ``directory``; returns the files written."""
    directory.mkdir(parents=True, exist_ok=True)
    variants = [v.name for v in spec.variants]
    written: list[Path] = []
    for axis in spec.grid:
        if not all(_number(v) is not None for v in axis.values) or len(axis.values) < 2:
            continue
        for metric in spec.metrics:
            path = directory / f"{_slug(metric)}_vs_{_slug(axis.name)}.png"
            if plot_against(rows, axis.name, metric, variants, path) is not None:
                written.append(path)
    if spec.monte_carlo is not None:
        for metric in spec.metrics:
            path = directory / f"hist_{_slug(metric)}.png"
            if plot_histogram(rows, metric, variants, path) is not None:
                written.append(path)
    return written
