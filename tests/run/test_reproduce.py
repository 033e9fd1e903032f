"""``ehss-fmi reproduce`` end to end: every paper scenario, every claim, the report."""

from __future__ import annotations

import json
import shutil

from run_helpers import ROOT, run_cli

CLAIMS = {"200 kg.reaching", "200 kg.error", "200 kg.position", "200 kg.pressure",
          "200 kg.smooth_current", "75 kg.reaching", "75 kg.position", "robustness.mass",
          "piecewise.tracking", "piecewise.pressure"}


def test_reproduce_passes_every_claim_and_writes_the_report(project_fmus, tmp_path):
    # the shipped scenarios, pointed at this session's FMUs (as ../fmus/ from a copy)
    scenarios = tmp_path / "scenarios"
    shutil.copytree(ROOT / "scenarios", scenarios, ignore=shutil.ignore_patterns("sweeps"))
    shutil.copytree(project_fmus, tmp_path / "fmus")
    out = tmp_path / "out"
    done = run_cli("reproduce", "--out", str(out), "--scenarios", str(scenarios), "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["passed"] is True
    assert {c["key"] for c in report["claims"]} == CLAIMS
    assert all(c["passed"] for c in report["claims"])
    by_key = {c["key"]: c for c in report["claims"]}
    assert by_key["200 kg.reaching"]["figure"] == "Fig. 2"
    # SMC and PID at both masses, with the metrics of summary.json
    rows = {(r["controller"], r["mass"]): r for r in report["comparison"]}
    assert set(rows) == {("SMC", "200 kg"), ("SMC", "75 kg"), ("PID", "200 kg"), ("PID", "75 kg")}
    # The SMC's response depends less on the mass than the PID's (measured: 2.8 vs 30 um)
    assert rows["SMC", "200 kg"]["max_x_difference_75_200"] < rows["PID", "200 kg"]["max_x_difference_75_200"]
    text = (out / "report.md").read_text()
    assert "10 of 10 claims pass" in text and "| FAIL |" not in text
    for name in ("paper_step_200kg", "paper_step_75kg", "paper_piecewise_200kg",
                 "paper_step_200kg_pid", "paper_step_75kg_pid"):
        assert (out / name / "results.csv").exists() and (out / name / "summary.json").exists()
        assert (out / name / "figures" / "overview.png").exists()
    for stem in ("x_smc_200_75", "x_smc_pid", "u_smc_pid"):
        assert (out / "figures" / f"{stem}.png").exists()
    # The study beyond the paper (scenarios/disturbance/): measured 697/957 um peak and no
    # recovery for the SMC at 200/75 kg against 102/95 um and 0.11 s for the PID; under 5 um
    # position noise the RMS current grows x1.06 (SMC) and x2.8 (PID, K_p * 5 um = 0.15 mA).
    study = report["disturbance"]
    load = {(r["controller"], r["mass"]): r for r in study["load"]}
    assert set(load) == {(c, m) for c in ("SMC", "PID") for m in ("200 kg", "75 kg")}
    for mass in ("200 kg", "75 kg"):
        assert load["PID", mass]["recovery_time"] < 0.2 and load["SMC", mass]["recovery_time"] is None
        assert load["SMC", mass]["peak_deviation"] > 3 * load["PID", mass]["peak_deviation"]
        assert 3e-5 < load["PID", mass]["peak_deviation"] < 3e-4  # F / (hydraulic stiffness) scale
    noise = {r["controller"]: r for r in study["noise"]}
    assert noise["PID"]["rms_u_noisy"] > 2 * noise["PID"]["rms_u_clean"]
    assert noise["SMC"]["rms_u_noisy"] < 1.2 * noise["SMC"]["rms_u_clean"]
    assert "## Beyond the paper: disturbance rejection and measurement noise" in text
    assert "**What the paper claims.**" in text and "**What the runs show.**" in text
    for stem in ("disturbance_load_step", "disturbance_noise"):
        assert (out / "figures" / f"{stem}.png").exists()
    assert (out / "disturbance" / "load_step_200kg_smc" / "summary.json").exists()
