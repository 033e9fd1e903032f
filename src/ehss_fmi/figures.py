"""Figures of recorded results (matplotlib, Agg backend: no display needed).

``paper_figures`` draws the paper's set (s(t), x1(t), x(t), the (x1, x2) phase plot,
P_L(t), F_L(t), u(t)) from one result; ``overlay`` draws one variable of several runs
on one axis (200 kg against 75 kg, SMC against PID).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .atomic import atomic_path  # noqa: E402


@dataclass(frozen=True)
class Panel:
    """One paper figure: y against x, scaled for reading (e.g. m -> mm)."""

    file_stem: str
    title: str
    x: str
    y: str
    x_label: str
    y_label: str
    x_scale: float = 1.0
    y_scale: float = 1.0


PAPER_PANELS = (
    Panel("s", "Switching function s(t)", "time", "controller.s", "t [s]", "s [m/s$^2$]"),
    Panel("x1", "Position error x1(t)", "time", "controller.e", "t [s]", "x1 [mm]", y_scale=1e3),
    Panel("x", "Position x(t)", "time", "plant.x", "t [s]", "x [mm]", y_scale=1e3),
    Panel("phase", "Error phase plot (x1, x2)", "controller.e", "controller.e_dot", "x1 [mm]",
          "x2 [mm/s]", x_scale=1e3, y_scale=1e3),
    Panel("P_L", "Load pressure P_L(t)", "time", "plant.P_L", "t [s]", "P_L [kPa]", y_scale=1e-3),
    Panel("F_L", "Hydraulic force F_L(t) = P_L*Omega", "time", "plant.F_L", "t [s]", "F_L [N]"),
    Panel("u", "Control current u(t)", "time", "controller.u", "t [s]", "u [mA]", y_scale=1e3),
)


def save_figure(fig: plt.Figure, path: Path) -> Path:
    """Write a figure atomically (temporary name, then rename) and close it."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def paper_figures(result: np.ndarray, out_dir: Path, title: str) -> list[Path]:
    """The paper's figures for one run, one PNG per panel plus an overview; returns paths.

    Panels whose columns the result lacks (e.g. s for a PID run) are skipped.
    """
    names = set(result.dtype.names)
    panels = [p for p in PAPER_PANELS if p.x in names and p.y in names]
    written = []
    for panel in panels:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        _draw(ax, result, panel)
        if panel.y == "plant.x" and "reference.x_ref" in names:
            ax.plot(result["time"], np.asarray(result["reference.x_ref"]) * panel.y_scale, "--",
                    color="0.5", label="x_ref")
            ax.legend()
        ax.set_title(f"{panel.title} - {title}")
        fig.tight_layout()
        written.append(save_figure(fig, out_dir / f"{panel.file_stem}.png"))
    if panels:
        cols = 2
        rows = (len(panels) + 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(11, 2.8 * rows))
        for ax, panel in zip(np.ravel(axes), panels):
            _draw(ax, result, panel)
            ax.set_title(panel.title, fontsize=9)
        for ax in np.ravel(axes)[len(panels):]:
            ax.axis("off")
        fig.suptitle(title)
        fig.tight_layout()
        written.append(save_figure(fig, out_dir / "overview.png"))
    return written


def _draw(ax: plt.Axes, result: np.ndarray, panel: Panel) -> None:
    ax.plot(np.asarray(result[panel.x]) * panel.x_scale, np.asarray(result[panel.y]) * panel.y_scale)
    ax.set_xlabel(panel.x_label)
    ax.set_ylabel(panel.y_label)
    ax.grid(True, alpha=0.3)


def overlay(results: Mapping[str, np.ndarray], variable: str, path: Path, title: str,
            y_label: str, y_scale: float = 1.0) -> Path:
    """One variable of several runs against time, one line per label."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, result in results.items():
        ax.plot(result["time"], np.asarray(result[variable]) * y_scale, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(y_label)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)


def scenario_plot(result: np.ndarray, x: str, ys: Sequence[str], path: Path, title: str) -> Path:
    """A plot a scenario asks for in its ``[[plots]]`` table: several columns against one."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for y in ys:
        ax.plot(result[x], result[y], label=y)
    ax.set_xlabel(x)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)
