"""A vendor's servo amplifier FMU beside the SMC: build it, run both, compare by roles.

    python examples/vendor_controller/run_example.py [--stop 1.5] [--out out/vendor_controller]

1. Builds ``VendorServoAmp.fmu`` from ``VendorServoAmp.py`` with PythonFMU into
   ``examples/vendor_controller/build/`` (``--build-dir``): inputs pos_fb, pos_sp in mm,
   output i_cmd in mA, parameters Kp_gain (mA/mm) and i_limit (mA), no declared units.
2. Runs ``vendor_step_200kg.toml`` (the amplifier wired by its own names, its units
   declared in the scenario and converted on the connections, its signals mapped by
   ``[roles]``) and the shipped
   ``paper_step_200kg.toml`` (SMC), each with results.csv, summary.json and figures.
3. Plots both from their role signals, in SI units whatever the FMUs' own units are:
   ``vendor_vs_smc.png`` (position and current).

``--fmus DIR`` takes the plant and reference FMUs from DIR instead of ``fmus/``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ehss_fmi.metrics import format_metric  # noqa: E402
from ehss_fmi.roles import Role  # noqa: E402
from ehss_fmi.run import RunOutputs, run_scenario  # noqa: E402
from ehss_fmi.scenario import Scenario, load_scenario  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
VENDOR_SCRIPT = HERE / "VendorServoAmp.py"


def build_vendor_fmu(build_dir: Path) -> Path:
    """``VendorServoAmp.fmu`` built from its PythonFMU script into ``build_dir``."""
    from pythonfmu import FmuBuilder

    build_dir.mkdir(parents=True, exist_ok=True)
    try:
        # needsExecutionTool=false, as for the project's FMUs: a Python runtime, not a tool
        return Path(FmuBuilder.build_FMU(VENDOR_SCRIPT, dest=build_dir, needsExecutionTool=False))
    finally:
        sys.modules.pop(VENDOR_SCRIPT.stem, None)  # the builder imports the script


def _with_fmus(scenario: Scenario, fmus: Path | None, **replaced: Path) -> Scenario:
    for component in scenario.components:
        if component.name in replaced:
            scenario = scenario.with_component(component.name, fmu=replaced[component.name])
        elif fmus is not None:
            scenario = scenario.with_component(component.name, fmu=fmus / component.fmu_path.name)
    return scenario


def scenarios(vendor_fmu: Path, stop: float, fmus: Path | None = None) -> dict[str, Scenario]:
    """The vendor and SMC scenarios, stopped at ``stop`` s."""
    vendor = load_scenario(HERE / "vendor_step_200kg.toml").with_experiment(stop=stop)
    smc = load_scenario(ROOT / "scenarios" / "paper_step_200kg.toml").with_experiment(stop=stop)
    return {"vendor": _with_fmus(vendor, fmus, amplifier=vendor_fmu), "SMC": _with_fmus(smc, fmus)}


def plot(runs: dict[str, RunOutputs], path: Path) -> Path:
    """Position and current of each run, from their roles."""
    fig, (ax_x, ax_u) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
    for name, run in runs.items():
        s = run.signals
        settle = format_metric("settling_time", run.summary["metrics"]["settling_time"])
        ax_x.plot(s.time, s[Role.POSITION] * 1e3, label=f"{name}: settles in {settle}")
        ax_u.plot(s.time, s[Role.CURRENT] * 1e3, label=f"{name}: max |u| = "
                  f"{format_metric('max_abs_u', run.summary['metrics']['max_abs_u'])}")
    reference = next(iter(runs.values())).signals
    ax_x.plot(reference.time, reference[Role.REFERENCE] * 1e3, "--", color="0.5", label="x_ref")
    ax_x.set_ylabel("x [mm]")
    ax_u.set_ylabel("u [mA]")
    ax_u.set_xlabel("t [s]")
    ax_x.set_title("1 mm step, 200 kg: vendor servo amplifier against the SMC")
    for ax in (ax_x, ax_u):
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=1.5, help="stop time, s (default 1.5)")
    parser.add_argument("--out", type=Path, default=Path("out") / "vendor_controller")
    parser.add_argument("--build-dir", type=Path, default=HERE / "build",
                        help="where VendorServoAmp.fmu is built (default: build/ next to this file)")
    parser.add_argument("--fmus", type=Path, default=None,
                        help="folder with EhssPlant.fmu, SmcController.fmu, Reference.fmu")
    args = parser.parse_args(argv)

    vendor_fmu = build_vendor_fmu(args.build_dir)
    print(f"built {vendor_fmu}")
    runs = {}
    for name, scenario in scenarios(vendor_fmu, args.stop, args.fmus).items():
        runs[name] = run_scenario(scenario, args.out / name, build=args.fmus is None)
        metrics = runs[name].summary["metrics"]
        print(f"{name:<7} " + ", ".join(f"{key} = {format_metric(key, metrics[key])}" for key in
                                        ("settling_time", "overshoot_percent", "max_abs_u", "max_abs_P_L")))
        missing = runs[name].summary["metrics_missing_roles"]
        if missing:
            print("        not computed: " + ", ".join(f"{k} (no {', '.join(v)})" for k, v in missing.items()))
    path = plot(runs, args.out / "vendor_vs_smc.png")
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
