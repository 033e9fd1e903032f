"""A study beyond the paper: disturbance rejection and measurement noise, SMC against PID.

The scenarios are in ``scenarios/disturbance/``: the paper's 1 mm step with a 3 kN
load-force step on ``plant.F_ext`` at 0.4 s (an ``[[actions]]`` entry) at 200 and 75 kg,
and the 200 kg step with 5 um of white noise on the position the controller measures
(``[[noise]]`` on ``controller.x``), each with the SMC and the PID. ``reproduce`` runs
them after the paper's scenarios and writes a section of ``report.md`` with their
metrics (peak deviation, recovery time, RMS current under noise), the figures of x and u
where the controllers differ, and what the paper claims against what the runs show.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .metrics import SETTLING_BAND, disturbance_response, rms
from .roles import Role, RoleSignals
from .run import RunOutputs, run_scenario
from .scenario import load_scenario

DIRECTORY = "disturbance"
"""Sub-directory of the scenario directory with the study's scenarios."""

LOAD_SCENARIOS = tuple(f"load_step_{m}kg_{c}" for m in (200, 75) for c in ("smc", "pid"))
NOISE_SCENARIOS = ("noise_200kg_smc", "noise_200kg_pid")

NOISE_WINDOW_START = 0.3
"""RMS current under noise is taken from 0.3 s on (after the step has settled, 1 % by 0.29 s)."""

PAPER_CLAIM = (
    "The paper gives robustness to disturbances as the reason for sliding-mode control: "
    "the switching term 'is used here to enforce the state to reach and slide along the "
    "switching manifold (s = 0) in presence of the disturbances and the uncertainty in system "
    "parameters', in sliding 'external excitations are no more allowed to destroy the desired "
    "performance', and the response is 'influenced by the parameters variation and disturbances "
    "only in the reaching phase'. It simulates no disturbance, and its gain mu (eq. 16) bounds "
    "only the load-mass uncertainty.")


@dataclass(frozen=True)
class Study:
    """The runs of the study and their metrics."""

    runs: Mapping[str, RunOutputs]
    load: tuple[dict, ...]
    noise: tuple[dict, ...]


def _signals(run: RunOutputs) -> RoleSignals:
    return run.signals if run.signals is not None else RoleSignals(run.result, run.scenario.role_bindings())


def _window(run: RunOutputs, start: float, stop: float = math.inf) -> RoleSignals:
    signals = _signals(run)
    time = signals.time
    return RoleSignals(signals.result[(time >= start) & (time <= stop)], signals.bindings)


def load_metrics(run: RunOutputs) -> dict:
    """Peak deviation, recovery time (within 1 % of the step), largest current after the
    load step, and the deviation at the end of the run."""
    signals = _signals(run)
    at = run.scenario.actions[0].at
    time, x, x_ref, u = signals.time, signals[Role.POSITION], signals[Role.REFERENCE], signals[Role.CURRENT]
    band = SETTLING_BAND * abs(float(x_ref[-1]))
    peak, recovery = disturbance_response(time, x, x_ref, at, band)
    after = time >= at
    return {"load_at": at, "load_force": run.scenario.actions[0].set, "peak_deviation": peak,
            "recovery_time": None if math.isnan(recovery) else recovery, "band": band,
            "final_deviation": float(x[-1] - x_ref[-1]), "max_abs_u_after": float(np.max(np.abs(u[after])))}


def noise_metrics(noisy: RunOutputs, clean: RunOutputs) -> dict:
    """RMS current and RMS position error from :data:`NOISE_WINDOW_START` to the end of the
    noisy run, with and without the noise (``clean``: the same scenario without it)."""
    stop = float(_signals(noisy).time[-1])
    out = {"noise_std": noisy.scenario.noise[0].std, "window": [NOISE_WINDOW_START, stop]}
    for label, run in (("noisy", noisy), ("clean", clean)):
        w = _window(run, NOISE_WINDOW_START, stop)
        out[f"rms_u_{label}"] = rms(w[Role.CURRENT])
        out[f"rms_x_error_{label}"] = rms(w[Role.POSITION] - w[Role.REFERENCE])
    return out


def run_study(directory: Path, out: Path | None, clean: Mapping[str, RunOutputs],
              progress: Callable[[str], Callable[[float, float], None] | None] | None = None) -> Study | None:
    """Run the study's scenarios from ``directory/disturbance`` (None when it is missing);
    ``clean``: the paper's 200 kg SMC and PID runs (``paper_step_200kg``,
    ``paper_step_200kg_pid``), the noise-free baselines."""
    folder = directory / DIRECTORY
    if not all((folder / f"{name}.toml").is_file() for name in LOAD_SCENARIOS + NOISE_SCENARIOS):
        return None
    runs = {}
    for name in LOAD_SCENARIOS + NOISE_SCENARIOS:
        callback = progress(name) if progress is not None else None
        runs[name] = run_scenario(load_scenario(folder / f"{name}.toml"),
                                  out / DIRECTORY / name if out is not None else None, callback)
    load = tuple({"controller": name.rsplit("_", 1)[1].upper(), "mass": name.split("_")[2].replace("kg", " kg"),
                  **load_metrics(runs[name])} for name in LOAD_SCENARIOS)
    noise = tuple({"controller": c.upper(), "mass": "200 kg",
                   **noise_metrics(runs[f"noise_200kg_{c}"], clean[f"paper_step_200kg{s}"])}
                  for c, s in (("smc", ""), ("pid", "_pid")))
    if out is not None:
        draw(runs, clean, out / "figures")
    return Study(runs, load, noise)


def draw(runs: Mapping[str, RunOutputs], clean: Mapping[str, RunOutputs], folder: Path) -> list[Path]:
    """x and u around the load step (SMC and PID at both masses) and under noise."""
    at = runs[LOAD_SCENARIOS[0]].scenario.actions[0].at
    load = {f"{name.rsplit('_', 1)[1].upper()} {name.split('_')[2]}": _window(runs[name], at - 0.05)
            for name in LOAD_SCENARIOS}
    noisy = {f"{c.upper()}, 5 um noise": _window(runs[f"noise_200kg_{c}"], 0.2) for c in ("smc", "pid")}
    noisy.update({f"{c.upper()}, no noise": _window(clean[f"paper_step_200kg{s}"], 0.2, 0.5)
                  for c, s in (("smc", ""), ("pid", "_pid"))})
    return [x_and_u(load, folder / "disturbance_load_step.png", f"3 kN load step at t = {at:g} s"),
            x_and_u(noisy, folder / "disturbance_noise.png", "200 kg, position-measurement noise")]


def x_and_u(runs: Mapping[str, RoleSignals], path: Path, title: str) -> Path:
    """Two panels against time: position x [mm] and current u [mA], one line per run."""
    from .figures import TIME_LABEL, new_figure, plain_text, save_figure

    fig = new_figure(6.4, 6.0)
    top, bottom = fig.subplots(2, 1, sharex=True)
    for label, signals in runs.items():
        top.plot(signals.time, signals[Role.POSITION] * 1e3, label=plain_text(label), linewidth=1.0)
        bottom.plot(signals.time, signals[Role.CURRENT] * 1e3, label=plain_text(label), linewidth=0.8)
    top.set_ylabel("x [mm]")
    bottom.set_ylabel("u [mA]")
    bottom.set_xlabel(TIME_LABEL)
    top.set_title(plain_text(title))
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    top.legend(fontsize="small")
    return save_figure(fig, path)


def _fmt(value: float | None, scale: float = 1.0, digits: int = 3) -> str:
    return "not within the run" if value is None else f"{value * scale:.{digits}g}"


def report_section(study: Study | None) -> list[str]:
    """The report.md section of the study (Markdown lines)."""
    lines = ["", "## Beyond the paper: disturbance rejection and measurement noise", ""]
    if study is None:
        return lines + [f"Not run: the scenario directory has no `{DIRECTORY}/` with "
                        f"{', '.join(LOAD_SCENARIOS + NOISE_SCENARIOS)}.", ""]
    rows = {(r["controller"], r["mass"]): r for r in study.load}
    noise = {r["controller"]: r for r in study.noise}
    first = study.load[0]
    lines += [
        f"Scenarios `scenarios/{DIRECTORY}/`: the 1 mm step, then a {first['load_force'] / 1e3:g} kN "
        f"load-force step on `plant.F_ext` at t = {first['load_at']:g} s (`[[actions]]`), with the "
        "SMC and the PID of the comparison above; and the 200 kg step with white noise of "
        f"{study.noise[0]['noise_std'] * 1e6:g} um standard deviation on the position the controller "
        "measures (`[[noise]]` on `controller.x`).",
        "",
        "**What the paper claims.** " + PAPER_CLAIM,
        "",
        "| controller | mass | peak deviation [um] | recovery time (within "
        f"{first['band'] * 1e6:g} um) [s] | deviation at the end [um] | max abs u after the step [mA] |",
        "|---|---|---|---|---|---|",
    ]
    for r in study.load:
        lines.append(f"| {r['controller']} | {r['mass']} | {_fmt(r['peak_deviation'], 1e6)} | "
                     f"{_fmt(r['recovery_time'])} | {_fmt(r['final_deviation'], 1e6)} | "
                     f"{_fmt(r['max_abs_u_after'], 1e3)} |")
    window = study.noise[0]["window"]
    lines += [
        "",
        f"| controller | RMS current, no noise [mA] | RMS current, noise [mA] | RMS x error, no noise [um] | "
        f"RMS x error, noise [um] |",
        "|---|---|---|---|---|",
    ]
    for c, r in noise.items():
        lines.append(f"| {c} | {_fmt(r['rms_u_clean'], 1e3)} | {_fmt(r['rms_u_noisy'], 1e3)} | "
                     f"{_fmt(r['rms_x_error_clean'], 1e6)} | {_fmt(r['rms_x_error_noisy'], 1e6)} |")
    lines += ["", f"(RMS values over t = {window[0]:g} to {window[1]:g} s, after the step has settled.)", ""]
    lines += ["**What the runs show.** " + _findings(rows, noise), "",
              "- ![load step](figures/disturbance_load_step.png)",
              "- ![noise](figures/disturbance_noise.png)", ""]
    return lines


def _findings(rows: Mapping[tuple[str, str], dict], noise: Mapping[str, dict]) -> str:
    smc, pid, smc_light = rows["SMC", "200 kg"], rows["PID", "200 kg"], rows["SMC", "75 kg"]
    smc_back = [r["recovery_time"] for r in (smc, smc_light)]
    text = (f"Under the load step the SMC deviates by {smc['peak_deviation'] * 1e6:.3g} um at 200 kg and "
            f"{smc_light['peak_deviation'] * 1e6:.3g} um at 75 kg, the PID by {pid['peak_deviation'] * 1e6:.3g} "
            f"and {rows['PID', '75 kg']['peak_deviation'] * 1e6:.3g} um. ")
    if all(t is None for t in smc_back):
        text += ("The SMC does not return within 1 % of the step before the end of the run (deviation at "
                 f"the end {smc['final_deviation'] * 1e6:.3g} um at 200 kg, {smc_light['final_deviation'] * 1e6:.3g} "
                 "um at 75 kg, where the current also chatters): a constant load force leaves a load pressure "
                 "in steady state, which the equivalent control Gamma_n (a model without F_ext) turns into an "
                 "offset of s, and the force's share of Gamma (about (lambda + lambda_o - b/m) F/m over G) "
                 "exceeds the switching term, which the printed smoothing bounds by mu/4 and eq. 16 sizes for "
                 "the mass only. So the claim does not hold for a load force with the paper's design: sliding "
                 "is lost, and a gain mu covering the force (or an integral action) would be needed. ")
    else:
        text += (f"The SMC recovers within 1 % of the step in {_fmt(smc_back[0])} s (200 kg) and "
                 f"{_fmt(smc_back[1])} s (75 kg), as the paper's claim expects. ")
    if pid["recovery_time"] is not None:
        text += (f"The PID (K_p = 30 A/m) recovers in {pid['recovery_time']:.3g} s at 200 kg: the valve "
                 "integrates its flow, so a proportional loop has no steady-state error for a constant load. ")
    ratio = {c: noise[c]["rms_u_noisy"] / noise[c]["rms_u_clean"] for c in noise}
    text += (f"Under position noise the RMS current of the SMC goes from {noise['SMC']['rms_u_clean'] * 1e3:.3g} "
             f"to {noise['SMC']['rms_u_noisy'] * 1e3:.3g} mA (x{ratio['SMC']:.3g}), the PID's from "
             f"{noise['PID']['rms_u_clean'] * 1e3:.3g} to {noise['PID']['rms_u_noisy'] * 1e3:.3g} mA "
             f"(x{ratio['PID']:.3g}; K_p times the noise is {30.0 * noise['PID']['noise_std'] * 1e3:.3g} mA): "
             "the SMC weighs the position error by lambda*lambda_o in s, a small share of u next to its "
             "velocity and acceleration terms, which are measured without noise here.")
    return text


__all__ = ["LOAD_SCENARIOS", "NOISE_SCENARIOS", "Study", "draw", "load_metrics", "noise_metrics",
           "report_section", "run_study", "x_and_u"]
