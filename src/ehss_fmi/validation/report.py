"""``validation.md``: tables, figures (written atomically) and the report text."""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Mapping, Optional, Sequence

import numpy as np

from ..atomic import json_text
from .closed_loop import ClosedLoopStudy
from .plant import schedule_value
from .settings import P_S_DEFAULT, Segment
from .verdicts import AlgorithmPair, PlantStudy, Report, Series


def _g(value: float, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}g}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> List[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def plant_table(study: PlantStudy) -> List[str]:
    rows = [[f"{h:g}", _g(e["x"]), _g(e["v"]), _g(e["P_L"]), _g(study.wall.get(h, math.nan), 2)]
            for h, e in sorted(study.errors.items())]
    return _table(["step (s)", "rel. error x", "rel. error v", "rel. error P_L", "CS wall (s)"],
                  rows)


def series_table(s: Series, with_chatter: bool = True) -> List[str]:
    ox, ou = [math.nan] + s.order_x, [math.nan] + s.order_u
    header = ["step (s)", "max \\|Δx\\| (m)", "order x", "max \\|Δu\\| (A)", "order u"]
    if with_chatter and s.chatter:
        header.append("max \\|s\\|/\\|s(0)\\| after 0.02 s")
    header.append("wall (s)")
    rows = []
    for i, h in enumerate(s.steps):
        row = [f"{h:g}", _g(s.error_x[i]), _g(ox[i]), _g(s.error_u[i]), _g(ou[i])]
        if with_chatter and s.chatter:
            row.append(_g(s.chatter[i]))
        row.append(_g(s.wall[i], 2) if s.wall else "-")
        rows.append(row)
    return _table(header, rows)


def pair_table(pair: AlgorithmPair) -> List[str]:
    j, g = pair.jacobi, pair.gauss_seidel
    rows = []
    for i, h in enumerate(j.steps):
        rows.append([f"{h:g}", _g(j.error_x[i], 4), _g(g.error_x[i], 4),
                     _g(g.error_x[i] / j.error_x[i] if j.error_x[i] else math.nan, 4),
                     _g(j.error_u[i], 4), _g(g.error_u[i], 4),
                     _g(g.error_u[i] / j.error_u[i] if j.error_u[i] else math.nan, 4)])
    return _table(["step (s)", "Jacobi \\|Δx\\| (m)", "GS \\|Δx\\| (m)", "GS/J x",
                   "Jacobi \\|Δu\\| (A)", "GS \\|Δu\\| (A)", "GS/J u"], rows)


def convergence_figure(series: Sequence[Series], pairs: Sequence[AlgorithmPair], path: Path
                       ) -> Path:
    """Log-log plot of max |Δx| and max |Δu| against the communication step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    extra = [p for p in pairs if not p.stateless]
    for ax, attr, unit in ((axes[0], "error_x", "m"), (axes[1], "error_u", "A")):
        for s in series:
            ax.loglog(s.steps, getattr(s, attr), "o-", label=s.label)
        for p in extra:
            ax.loglog(p.jacobi.steps, getattr(p.jacobi, attr), "s--", label=p.jacobi.label)
            ax.loglog(p.gauss_seidel.steps, getattr(p.gauss_seidel, attr), "x:",
                      label=p.gauss_seidel.label)
        if series:
            s = series[0]
            h = np.array(s.steps)
            e = np.array(getattr(s, attr))
            anchor = e[-1] / h[-1]
            ax.loglog(h, anchor * h, "k--", lw=0.8, label="slope 1")
        ax.set_xlabel("communication step h (s)")
        ax.set_ylabel(f"max |{attr[-1]}_cosim - {attr[-1]}_CVode| ({unit})")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_title("position x")
    axes[1].set_title("valve current u")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plant_figure(study: PlantStudy, schedule: Sequence[Segment], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = study.curves
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    t = c["time"]
    axes[0].plot(t, c["x"] * 1e3)
    axes[0].set_ylabel("x (mm)")
    axes[1].plot(t, c["P_L"] / P_S_DEFAULT)
    axes[1].axhline(0.9, color="k", lw=0.6, ls="--")
    axes[1].set_ylabel("P_L / P_s")
    u = [schedule_value(schedule, ti).u for ti in t]
    f = [schedule_value(schedule, ti).F_ext / 1e3 for ti in t]
    axes[2].step(t, u, where="post", label="u (A)")
    ax2 = axes[2].twinx()
    ax2.step(t, f, where="post", color="C1", label="F_ext (kN)")
    axes[2].set_ylabel("u (A)")
    ax2.set_ylabel("F_ext (kN)")
    axes[2].set_xlabel("time (s)")
    axes[0].set_title("plant check: CVode reference (FMI 3.0 ME, rtol 1e-10)")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from ..atomic import atomic_path

    try:
        with atomic_path(path) as tmp:  # mode: the umask's
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path


def write_text_atomic(path: Path, text: str) -> Path:
    from ..atomic import write_text

    return write_text(path, text)  # mode: the umask's


def render_report(report: Report, fmu_problems: Mapping[str, Sequence[str]],
                  plant: Optional[PlantStudy], loop: Optional[ClosedLoopStudy],
                  figures: Mapping[str, str]) -> str:
    s = report.settings
    lines = ["# Validation report", "",
             f"`ehss-fmi validate{' --quick' if s.quick else ''}`: "
             f"**{'PASSED' if report.passed else 'FAILED'}** "
             f"({sum(c.passed for c in report.checks)}/{len(report.checks)} checks), "
             f"{report.wall_time:.0f} s wall.", ""]
    lines += _table(["check", "result"], [[c.title, "pass" if c.passed else "**FAIL**"]
                                           for c in report.checks])
    checks = {c.key: c for c in report.checks}

    def verdict(key: str) -> List[str]:
        c = checks.get(key)
        if c is None:
            return []
        out = [""] + [f"- FAIL: {f}" for f in c.failures] + [f"- {n}" for n in c.notes]
        return out

    lines += ["", "## 1. FMPy validation", ""]
    lines += _table(["FMU", "problems"], [[f"`{name}`", "; ".join(p) if p else "none"]
                                          for name, p in fmu_problems.items()])
    lines += verdict("fmus")
    lines += ["", "## 2. Plant: FMI 2.0 co-simulation against FMI 3.0 model exchange", "",
              f"Piecewise-constant u and F_ext (held over each communication step), "
              f"m = {s.plant_mass:g} kg, 0-{s.plant_stop:g} s; reference: FMPy CVode, "
              f"rtol {s.rtol:g}, inputs given with repeated time points (true steps). "
              f"Relative error = max \\|Δ\\| / max \\|reference\\| over the communication "
              f"points; required <= {s.plant_tolerance:g} for x and P_L.", ""]
    lines += _table(["from t (s)", "u (A)", "F_ext (N)"],
                    [[f"{g.time:g}", f"{g.u:g}", f"{g.F_ext:g}"] for g in s.plant_schedule])
    if plant is not None:
        lines += ["", f"max \\|P_L\\| / P_s = {plant.max_pressure_ratio:.3f}", ""]
        lines += plant_table(plant)
        if "plant" in figures:
            lines += ["", f"![plant check]({figures['plant']})"]
    lines += verdict("plant")
    lines += ["", "## 3. Closed loop: co-simulation against the continuous closed loop", ""]
    if loop is not None:
        lines += [f"Scenario `{s.scenario}` with the plant mass changed, 0-{s.stop:g} s, "
                  f"Jacobi; reference: `EhssClosedLoop` (FMI 3.0 ME) under CVode, rtol "
                  f"{s.rtol:g}, same controller and reference parameters. Orders from "
                  f"successive halvings; checked over h <= {s.asymptotic_max_step:g} s: errors "
                  f"decrease and the finest order lies in [{s.order_band[0]:g}, "
                  f"{s.order_band[1]:g}].", ""]
        lines += [f"- {n}" for n in loop.notes]
        for series in loop.series:
            mass = float(series.label.split()[1])
            lines += ["", f"### {series.label}", "",
                      f"CVode: max \\|s\\|/\\|s(0)\\| after {s.chatter_after:g} s = "
                      f"{_g(loop.reference_chatter.get(mass, math.nan))}, "
                      f"{loop.reference_wall.get(mass, math.nan):.1f} s wall.", ""]
            lines += series_table(series)
        if loop.shipped:
            lines += ["", "### The scenario as shipped (measured acceleration in s)", "",
                      "The scenario's own acceleration_source (0: s uses the plant's measured "
                      "acceleration) against EhssClosedLoop with the same acceleration_source, "
                      "at the finest step:", ""]
            lines += _table(["m (kg)", "step (s)", "max \\|Δx\\| (m)", "max \\|Δu\\| (A)"],
                            [[f"{m:g}", f"{v[0]:g}", _g(v[1]), _g(v[2])]
                             for m, v in loop.shipped.items()])
        if "convergence" in figures:
            lines += ["", f"![convergence]({figures['convergence']})"]
    lines += verdict("closed_loop")
    lines += ["", "## 4. Gauss-Seidel against Jacobi", ""]
    if loop is not None:
        for pair in loop.pairs:
            lines += ["", f"### {pair.label}", "",
                      f"max \\|x_GS - x_J\\| + max \\|u_GS - u_J\\| over all steps: "
                      f"{pair.max_difference:.3g}"
                      + (" (stateless controller: must be 0)" if pair.stateless else ""), ""]
            lines += pair_table(pair)
    lines += verdict("algorithms")
    lines += ["", "## Settings", "", "```json",
              json_text({k: (str(v) if isinstance(v, Path) else v) for k, v in
                         s.__dict__.items() if k != "plant_schedule"}, indent=1, default=str).rstrip(),
              "```", ""]
    return "\n".join(lines)
