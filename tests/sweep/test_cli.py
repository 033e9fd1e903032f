"""The ``sweep`` subcommand end to end with a test runner (1 worker), and figures."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


from ehss_fmi.sweep.cli import EXIT_ERROR, EXIT_OK, add_sweep_parser, main
from ehss_fmi.sweep.figures import plot_sweep
from ehss_fmi.sweep.spec import load_spec
from ehss_fmi.sweep.store import ResultStore

HERE = Path(__file__).resolve().parent

SPEC = """
[sweep]
name = "cli"
base = "base.toml"
seed = 5
metrics = ["reaching_time", "settling_time", "overshoot_percent"]
[grid]
"plant.m" = { linspace = [20.0, 250.0, 4] }
[monte_carlo]
draws = 3
[monte_carlo.parameters]
"plant.beta_e" = { distribution = "uniform", low = 600e6, high = 800e6 }
[[variants]]
name = "smc"
[[variants]]
name = "pid"
scenario = "pid.toml"
"""


def test_parser_wiring():
    parser = argparse.ArgumentParser(prog="ehss-fmi")
    add_sweep_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sweep", "s.toml", "--workers", "3", "--scheduler",
                              "tcp://h:8786", "--resume", "--out", "o"])
    assert (args.spec, args.workers, args.scheduler, args.resume, args.out) == (
        Path("s.toml"), 3, "tcp://h:8786", True, Path("o"))
    assert args.handler.__name__ == "run_sweep_command"


def test_sweep_command_stores_summarises_and_draws(write_spec, tmp_path, capsys):
    spec_path = write_spec(SPEC)
    out = tmp_path / "out"
    argv = ["sweep", str(spec_path), "--workers", "1", "--out", str(out), "--quiet",
            "--runner", "runners:analytic", "--worker-path", str(HERE), "--max-runs", "10"]
    assert main(argv) == EXIT_OK
    spec = load_spec(spec_path)
    store = ResultStore(out / "results.csv", spec.varied, spec.metrics)
    assert len(store.rows()) == 10
    assert main(argv) == EXIT_ERROR  # the store holds results: needs --resume
    assert "--resume" in capsys.readouterr().err
    assert main(argv[:-2] + ["--resume"]) == EXIT_OK
    rows = store.latest()
    assert len(rows) == 24 and all(r["status"] == "ok" for r in rows.values())
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["runs"], summary["ok"], summary["failed"]) == (24, 24, 0)
    assert summary["this_invocation"]["skipped"] == 10
    # the spec as it was, saying where it came from (its relative base path is relative to there)
    assert (out / "spec.toml").read_text() == (
        f"# copy of {spec_path.resolve()}, written by ehss-fmi sweep; its relative paths are relative "
        f"to {spec_path.resolve().parent}\n" + spec_path.read_text())
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == sorted(
        [f"{m}_vs_plant_m.png" for m in ("settling_time", "overshoot_percent", "reaching_time")]
        + [f"hist_{m}" + ".png" for m in ("settling_time", "overshoot_percent",
                                          "reaching_time")])
    assert all((out / "figures" / f).stat().st_size > 5000 for f in figures)


def test_dry_run_and_spec_errors(write_spec, capsys):
    spec_path = write_spec(SPEC)
    assert main(["sweep", str(spec_path), "--dry-run"]) == EXIT_OK
    assert capsys.readouterr().out.strip() == (
        "cli: 24 runs (2 variant(s) x 4 grid point(s) x 3 draw(s))")
    bad = write_spec(SPEC.replace("seed = 5", "seed = 'five'"), "bad.toml")
    assert main(["sweep", str(bad), "--quiet"]) == EXIT_ERROR
    assert f"{bad}: sweep.seed = 'five': must be an integer" in capsys.readouterr().err
    assert main(["sweep", str(spec_path), "--runner", "nomodule:fn", "--quiet"]) == EXIT_ERROR
    assert "--runner 'nomodule:fn'" in capsys.readouterr().err


def test_figures_skip_failed_and_undefined_values(write_spec, tmp_path):
    spec = load_spec(write_spec(SPEC))
    rows = []
    for i, m in enumerate([20.0, 96.7, 173.3, 250.0] * 3):
        for variant in ("smc", "pid"):
            rows.append({"variant": variant, "plant.m": m, "status": "ok" if i else "failed",
                         "settling_time": 0.01 * m, "reaching_time": None if variant == "pid"
                         else 0.002, "overshoot_percent": float("nan")})
    written = plot_sweep(spec, rows, tmp_path / "fig")
    names = sorted(p.name for p in written)
    # overshoot is nan everywhere: no figure; reaching time: only the SMC line
    assert names == ["hist_reaching_time.png", "hist_settling_time.png",
                     "reaching_time_vs_plant_m.png", "settling_time_vs_plant_m.png"]


def test_an_interrupt_after_the_runs_waits_for_the_figures_and_summary():
    import os
    import signal

    from ehss_fmi.sweep.cli import _DeferredInterrupt

    before = signal.getsignal(signal.SIGINT)
    with _DeferredInterrupt() as interrupt:
        os.kill(os.getpid(), signal.SIGINT)  # delivered to the main thread at once
        finished = True                      # the block goes on: figures, summary.json
    assert finished and interrupt.requested
    assert signal.getsignal(signal.SIGINT) is before  # restored


def test_an_interrupt_once_every_run_is_stored_still_writes_figures_and_summary(
        write_spec, tmp_path, monkeypatch, capsys):
    """Ctrl-C while the cluster shuts down after the last run (a stand-in run_sweep stores
    every run, then is interrupted): the figures and summary.json are still written."""
    from ehss_fmi.sweep import execute
    from ehss_fmi.sweep.store import RunResult, Status

    def stored_then_interrupted(cases, store, runner, **options):
        store.open()
        for i, case in enumerate(cases):
            store.append(case, RunResult(case.run_id, Status.OK, None, 0.1, None,
                                         {"reaching_time": 0.01, "settling_time": 0.2 + 1e-3 * i,
                                          "overshoot_percent": 0.0}))
        store.close()
        raise KeyboardInterrupt

    monkeypatch.setattr(execute, "run_sweep", stored_then_interrupted)
    out = tmp_path / "out"
    code = main(["sweep", str(write_spec(SPEC)), "--out", str(out), "--quiet",
                 "--runner", "runners:analytic", "--worker-path", str(HERE)])
    assert code == 130
    assert "interrupted after the runs finished" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["runs"], summary["ok"], summary["this_invocation"]["ok"]) == (24, 24, 24)
    assert sorted(summary["figures"]) == sorted(p.name for p in (out / "figures").iterdir())
    assert len(summary["figures"]) == 6
