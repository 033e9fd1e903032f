"""Load a paper scenario, swap the SMC for the PID controller, run both, plot x(t).

    python examples/swap_controller.py [--stop 1.5] [--out out/example]

The same as editing the scenario's [components.controller] fmu path and its
connections: here done in Python with Scenario.with_component / with_connections.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ehss_fmi.roles import Role  # noqa: E402
from ehss_fmi.run import run_scenario  # noqa: E402
from ehss_fmi.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=1.5, help="stop time, s")
    parser.add_argument("--out", type=Path, default=Path("out") / "example")
    args = parser.parse_args(argv)

    smc = load_scenario(ROOT / "scenarios" / "paper_step_75kg.toml").with_experiment(stop=args.stop)
    # Swap the controller: the PID FMU has inputs x, x_ref, v, v_ref and output u, so
    # the SMC-only connections (P_L, a, a_ref, j_ref) are dropped and the gains set.
    pid = smc.with_component("controller", fmu=ROOT / "fmus" / "PidController.fmu",
                             parameters={"K_p": 30.0, "K_i": 0.0, "K_d": 0.0}, replace_parameters=True)
    pid = pid.with_connections([c for c in smc.connections
                                if c.target.component != "controller" or c.target.name in ("x", "x_ref", "v", "v_ref")])
    pid = pid.with_outputs([v for v in smc.output.variables if v.component != "controller" or v.name == "u"])
    # The PID has no switching function s (nor e, e_dot outputs here): drop those roles;
    # the summary then names reaching_time as not computed (no role switching_function).
    pid = pid.with_roles({r: v for r, v in smc.roles.items()
                          if v.component != "controller" or r is Role.CURRENT})

    runs = {name: run_scenario(s, args.out / name) for name, s in (("SMC", smc), ("PID", pid))}
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, run in runs.items():
        ax.plot(run.signals.time, run.signals[Role.POSITION] * 1e3, label=f"{name}: settles in "
                f"{run.summary['metrics']['settling_time']:.3f} s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x [mm]")
    ax.set_title("1 mm step, 75 kg: SMC against PID")
    ax.legend()
    path = args.out / "smc_vs_pid.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
