"""Reproduce the paper end to end: every paper scenario, its figures, and a verdict per claim.

``ehss-fmi reproduce --out DIR`` runs the shipped scenarios through the FMUs and the
master, writes each scenario's files under ``DIR/<scenario name>/`` (results.csv,
summary.json, figures/), overlays under ``DIR/figures/``, and ``DIR/report.md``: each
claim of the paper with its figure, our criterion, the measured value and pass/fail,
plus the SMC against the PID baseline at 75 and 200 kg.
"""

from __future__ import annotations

import datetime
import os
import platform
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from . import __version__
from .atomic import OutputDirectory, write_text
from .claims import Claim, piecewise_claims, robustness_claim, step_claims
from .disturbance import Study, report_section, run_study
from .figures import overlay, position_comparison
from .roles import Role, RoleSignals
from .run import RunOutputs, prepare_fmus, run_scenario
from .scenario import load_scenario

SCENARIO_DIR_VARIABLE = "EHSS_FMI_SCENARIOS"

PAPER_SCENARIOS = (
    "paper_step_200kg",
    "paper_step_75kg",
    "paper_piecewise_200kg",
    "paper_step_200kg_pid",
    "paper_step_75kg_pid",
)

PIECEWISE_SETTLE_WITHIN = 0.5
"""Piecewise claim: each level is reached (1 % of the jump) within 0.5 s, half a level."""

ScenarioProgress = Callable[[str], Callable[[float, float], None] | None]
"""Given a scenario name, a progress callback for its run (or None)."""


class ScenarioDirectoryError(FileNotFoundError):
    """The shipped scenarios could not be found."""


def shipped_scenario_dir() -> Path:
    """Where the paper's scenarios are: ``$EHSS_FMI_SCENARIOS``, else the source tree's
    ``scenarios/`` (an editable install or a checkout), else ``./scenarios``."""
    candidates = []
    if os.environ.get(SCENARIO_DIR_VARIABLE):
        candidates.append(Path(os.environ[SCENARIO_DIR_VARIABLE]))
    candidates.append(Path(__file__).resolve().parents[2] / "scenarios")
    candidates.append(Path.cwd() / "scenarios")
    for candidate in candidates:
        if (candidate / f"{PAPER_SCENARIOS[0]}.toml").is_file():
            return candidate
    tried = ", ".join(str(c) for c in candidates)
    raise ScenarioDirectoryError(
        f"paper scenarios not found (tried {tried}); pass --scenarios DIR or set {SCENARIO_DIR_VARIABLE}")


@dataclass(frozen=True)
class Reproduction:
    """The outcome of ``reproduce``: every run, every claim, the comparison table."""

    runs: Mapping[str, RunOutputs]
    claims: tuple[Claim, ...]
    comparison: tuple[dict, ...]
    report: Path | None
    disturbance: Study | None = None
    """The study beyond the paper (scenarios/disturbance/; None when they are missing)."""

    @property
    def passed(self) -> bool:
        """True when every claim passed."""
        return all(c.passed for c in self.claims)


def _signals(run: RunOutputs) -> RoleSignals:
    if run.signals is not None:
        return run.signals
    return RoleSignals(run.result, run.scenario.role_bindings())


def evaluate(runs: Mapping[str, RunOutputs]) -> tuple[Claim, ...]:
    """Every claim of the paper, judged on the paper scenarios' role signals."""
    heavy = _signals(runs["paper_step_200kg"])
    light = _signals(runs["paper_step_75kg"])
    claims = step_claims("200 kg", heavy, {"s": "Fig. 2", "e": "Fig. 3", "x": "Fig. 4",
                                            "P_L": "Figs. 6-7", "u": "Fig. 8"})
    claims += step_claims("75 kg", light, {"s": "Fig. 9", "x": "Fig. 10"})
    claims.append(robustness_claim(heavy, light, "Figs. 4, 10"))
    claims += piecewise_claims(_signals(runs["paper_piecewise_200kg"]), PIECEWISE_SETTLE_WITHIN)
    return tuple(claims)


def compare_controllers(runs: Mapping[str, RunOutputs]) -> tuple[dict, ...]:
    """SMC against PID at 75 and 200 kg: metrics per run and the 75/200 kg difference."""
    rows = []
    for controller, suffix in (("SMC", ""), ("PID", "_pid")):
        heavy = runs[f"paper_step_200kg{suffix}"]
        light = runs[f"paper_step_75kg{suffix}"]
        difference = float(np.max(np.abs(_signals(heavy)[Role.POSITION] - _signals(light)[Role.POSITION])))
        for mass, run in (("200 kg", heavy), ("75 kg", light)):
            rows.append({"controller": controller, "mass": mass, **run.summary["metrics"],
                         "max_x_difference_75_200": difference})
    return tuple(rows)


def _fmt(value: object, scale: float = 1.0, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value * scale:.{digits}g}"
    return str(value)


def render_report(reproduction_claims: Sequence[Claim], comparison: Sequence[dict],
                  runs: Mapping[str, RunOutputs], out_dir: Path, study: Study | None = None) -> str:
    """The Markdown of report.md."""
    passed = sum(c.passed for c in reproduction_claims)
    lines = [
        "# Reproduction of the paper's claims",
        "",
        f"{passed} of {len(reproduction_claims)} claims pass. Generated by ehss-fmi {__version__} on "
        f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC (Python "
        f"{platform.python_version()}, {platform.machine()}).",
        "",
        "Every run is a co-simulation of the FMI 2.0 FMUs `EhssPlant`, `SmcController` (or",
        "`PidController`) and `Reference` through the ehss-fmi master, with the scenario files",
        "of `scenarios/`. Controller defaults: lambda = 20, lambda_0 = 30 1/s, m_n = 135 kg,",
        "m_min = 20 kg, m_max = 250 kg, mu_0 = 20 A*sqrt(Pa), the paper's printed smoothing",
        "mu/(2 pi) atan(10 s), and the measured acceleration in s (docs/model.md).",
        "",
        "## Claims",
        "",
        "| claim | paper | criterion | measured | verdict |",
        "|---|---|---|---|---|",
    ]
    for c in reproduction_claims:
        cells = (c.statement, c.figure, c.criterion, c.measured, "PASS" if c.passed else "FAIL")
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    lines += [
        "",
        "## SMC against PID",
        "",
        "Same plant, reference and communication step; the PID is tuned at m_n = 135 kg",
        "(K_p = 30 A/m, see docs/model.md).",
        "",
        "| controller | mass | settling time [s] | overshoot [%] | steady-state error [m] | "
        "max abs u [mA] | max abs P_L [kPa] | chattering index | max abs x_75 - x_200 [um] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in comparison:
        lines.append(
            f"| {row['controller']} | {row['mass']} | {_fmt(row['settling_time'])} | "
            f"{_fmt(row['overshoot_percent'], digits=3)} | {_fmt(row['steady_state_error'], digits=2)} | "
            f"{_fmt(row['max_abs_u'], 1e3)} | {_fmt(row['max_abs_P_L'], 1e-3)} | "
            f"{_fmt(row['chattering_index'], digits=3)} | {_fmt(row['max_x_difference_75_200'], 1e6)} |")
    lines += report_section(study)
    lines += ["", "## Figures", ""]
    for name in runs:
        lines.append(f"- `{name}`: [overview]({name}/figures/overview.png), files in `{name}/`")
    for stem in ("x_smc_200_75", "x_smc_pid", "u_smc_pid"):
        if (out_dir / "figures" / f"{stem}.png").exists():
            lines.append(f"- ![{stem}](figures/{stem}.png)")
    lines += ["", "## Runs", "", "| scenario | steps | wall time [s] |", "|---|---|---|"]
    for name, run in {**runs, **(study.runs if study is not None else {})}.items():
        lines.append(f"| {name} | {run.outcome.steps} | {run.outcome.wall_time:.2f} |")
    return "\n".join(lines) + "\n"


def reproduce(out_dir: str | Path | None, scenario_dir: str | Path | None = None,
              progress: ScenarioProgress | None = None, force: bool = False) -> Reproduction:
    """Run every paper scenario and judge every claim; with ``out_dir`` write all files.

    ``out_dir`` is published as a whole (:class:`ehss_fmi.atomic.OutputDirectory`): it
    holds a complete reproduction, or what it held before; a folder holding files that
    no earlier ehss-fmi run wrote is not replaced unless ``force``.
    """
    directory = Path(scenario_dir) if scenario_dir is not None else shipped_scenario_dir()
    if out_dir is None:
        return _reproduce(directory, None, progress)
    out = Path(out_dir)
    with OutputDirectory(out, info={"source": str(directory), "scenario": "reproduce"},
                         force=force) as output:
        with output.staging() as stage:
            done = _reproduce(directory, stage, progress)
    runs = {name: replace(run, files=tuple(out / f.relative_to(stage) for f in run.files))
            for name, run in done.runs.items()}
    return Reproduction(runs, done.claims, done.comparison, out / "report.md", done.disturbance)


def comparison_figures(runs: Mapping[str, RunOutputs], figures: Path) -> list[Path]:
    """x_smc_200_75.png and x_smc_pid.png (positions, a zoom on the step's first 0.4 s
    with settling times, and the 75 kg - 200 kg differences in um that the robustness
    claim is about), u_smc_pid.png (the currents, each controller's largest marked)."""
    signals = {f"{c} {m} kg": _signals(runs[f"paper_step_{m}kg{s}"])
               for c, s in (("SMC", ""), ("PID", "_pid")) for m in (200, 75)}
    smc = {k: v for k, v in signals.items() if k.startswith("SMC")}
    written = [
        position_comparison(smc, [("SMC: x_75 - x_200", "SMC 75 kg", "SMC 200 kg")],
                            figures / "x_smc_200_75.png", "SMC: position for 200 and 75 kg"),
        position_comparison(signals, [(f"{c}: x_75 - x_200", f"{c} 75 kg", f"{c} 200 kg")
                                      for c in ("SMC", "PID")],
                            figures / "x_smc_pid.png", "SMC against PID: position for 200 and 75 kg"),
    ]
    currents = {k: v for k, v in signals.items() if k.endswith("200 kg")}
    peaks = {f"{k.split()[0]} largest |u| = {np.max(np.abs(v[Role.CURRENT])) * 1e3:.3g} mA"
             + (" (K_p x 1 mm; no limit set)" if k.startswith("PID") else ""):
             float(np.max(np.abs(v[Role.CURRENT]))) for k, v in currents.items()}
    written.append(overlay(currents, Role.CURRENT, figures / "u_smc_pid.png",
                           "SMC against PID: current at 200 kg", "u [mA]", 1e3, levels=peaks))
    return written


def _reproduce(directory: Path, out: Path | None, progress: ScenarioProgress | None) -> Reproduction:
    runs: dict[str, RunOutputs] = {}
    scenarios = {name: load_scenario(directory / f"{name}.toml") for name in PAPER_SCENARIOS}
    prepare_fmus(*scenarios.values())  # missing FMUs: built first, named in one note
    for name in PAPER_SCENARIOS:
        scenario = scenarios[name]
        callback = progress(name) if progress is not None else None
        runs[name] = run_scenario(scenario, out / name if out is not None else None, callback)
    claims = evaluate(runs)
    comparison = compare_controllers(runs)
    study = run_study(directory, out, runs, progress)
    report = None
    if out is not None:
        comparison_figures(runs, out / "figures")
        report = write_text(out / "report.md", render_report(claims, comparison, runs, out, study))
    return Reproduction(runs, claims, comparison, report, study)
