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
