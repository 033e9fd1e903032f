"""Figures of recorded results (matplotlib, Agg backend: no display needed).

``paper_figures`` draws the paper's set (s(t), x1(t), x(t), the (x1, x2) phase plot,
P_L(t), F_L(t), u(t)) from one run's role signals (:class:`~ehss_fmi.roles.RoleSignals`,
SI units, so a vendor FMU's mm or mA show as the same panels); ``overlay`` draws one role
of several runs on one axis (200 kg against 75 kg, SMC against PID).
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
from .roles import Role, RoleSignals  # noqa: E402


TIME = None
"""A panel's x axis when it is time."""


@dataclass(frozen=True)
class Panel:
    """One paper figure: role y against role x (or time), scaled for reading (m -> mm)."""

    file_stem: str
    title: str
    x: Role | None
    y: Role
    x_label: str
    y_label: str
    x_scale: float = 1.0
    y_scale: float = 1.0

    @property
    def roles(self) -> tuple[Role, ...]:
        return (self.y,) if self.x is None else (self.x, self.y)


PAPER_PANELS = (
    Panel("s", "Switching function s(t)", TIME, Role.SWITCHING_FUNCTION, "t [s]", "s [m/s$^2$]"),
    Panel("x1", "Position error x1(t)", TIME, Role.ERROR, "t [s]", "x1 [mm]", y_scale=1e3),
    Panel("x", "Position x(t)", TIME, Role.POSITION, "t [s]", "x [mm]", y_scale=1e3),
    Panel("phase", "Error phase plot (x1, x2)", Role.ERROR, Role.ERROR_RATE, "x1 [mm]",
          "x2 [mm/s]", x_scale=1e3, y_scale=1e3),
    Panel("P_L", "Load pressure P_L(t)", TIME, Role.LOAD_PRESSURE, "t [s]", "P_L [kPa]", y_scale=1e-3),
    Panel("F_L", "Hydraulic force F_L(t) = P_L*Omega", TIME, Role.LOAD_FORCE, "t [s]", "F_L [N]"),
    Panel("u", "Control current u(t)", TIME, Role.CURRENT, "t [s]", "u [mA]", y_scale=1e3),
)


def missing_panels(signals: RoleSignals) -> dict[str, list[str]]:
    """Paper panels that cannot be drawn: file stem -> the keys of the roles they lack."""
    return {p.file_stem: [r.key for r in signals.missing(*p.roles)]
            for p in PAPER_PANELS if signals.missing(*p.roles)}


DRAWABLE = 1e300
"""Largest magnitude drawn: beyond it (and nan, +-inf, which an FMU may send) a value
is left out of its line, as matplotlib's axis ranges would overflow."""


def drawable(values: object) -> np.ndarray:
    """Numbers as floats, those that cannot be drawn (see :data:`DRAWABLE`) as nan (a gap);
    other values (strings) as they are."""
    array = np.asarray(values)
    if array.dtype.kind not in "biuf":
        return array
    array = array.astype(float)
    with np.errstate(invalid="ignore"):
        return np.where(np.abs(array) <= DRAWABLE, array, np.nan)


def save_figure(fig: plt.Figure, path: Path) -> Path:
    """Write a figure atomically (temporary name, then rename) and close it."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def paper_figures(signals: RoleSignals, out_dir: Path, title: str) -> list[Path]:
    """The paper's figures for one run, one PNG per panel plus an overview; returns paths.

    Panels whose roles the scenario does not map (e.g. s for a PID run) are skipped
    (:func:`missing_panels` names them).
    """
    panels = [p for p in PAPER_PANELS if not signals.missing(*p.roles)]
    written = []
    for panel in panels:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        _draw(ax, signals, panel)
        if panel.y is Role.POSITION and Role.REFERENCE in signals:
            ax.plot(signals.time, drawable(signals[Role.REFERENCE] * panel.y_scale), "--",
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
            _draw(ax, signals, panel)
            ax.set_title(panel.title, fontsize=9)
        for ax in np.ravel(axes)[len(panels):]:
            ax.axis("off")
        fig.suptitle(title)
        fig.tight_layout()
        written.append(save_figure(fig, out_dir / "overview.png"))
    return written


def _draw(ax: plt.Axes, signals: RoleSignals, panel: Panel) -> None:
    x = signals.time if panel.x is None else signals[panel.x]
    ax.plot(drawable(x * panel.x_scale), drawable(signals[panel.y] * panel.y_scale))
    ax.set_xlabel(panel.x_label)
    ax.set_ylabel(panel.y_label)
    ax.grid(True, alpha=0.3)


def overlay(runs: Mapping[str, RoleSignals], role: Role, path: Path, title: str,
            y_label: str, y_scale: float = 1.0) -> Path:
    """One role of several runs against time (in the role's SI unit times ``y_scale``),
    one line per label."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, signals in runs.items():
        ax.plot(signals.time, drawable(signals[role] * y_scale), label=label)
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
        ax.plot(drawable(result[x]), drawable(result[y]), label=y)
    ax.set_xlabel(x)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)
