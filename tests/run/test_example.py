"""The documented example runs: swap the SMC for the PID, run both, plot."""

from __future__ import annotations

import importlib.util

from run_helpers import ROOT


def test_swap_controller_example(tmp_path):
    spec = importlib.util.spec_from_file_location("ehss_example", ROOT / "examples" / "swap_controller.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    figure = module.main(["--stop", "0.3", "--out", str(tmp_path)])
    assert figure.stat().st_size > 10_000
    import json

    smc = json.loads((tmp_path / "SMC" / "summary.json").read_text())
    pid = json.loads((tmp_path / "PID" / "summary.json").read_text())
    assert smc["parameters"]["controller"]["m_n"] == 135.0
    assert pid["parameters"]["controller"] == {"K_p": 30.0, "K_i": 0.0, "K_d": 0.0}
    # different controllers, same plant: the PID's peak current is K_p * 1 mm = 30 mA
    assert abs(pid["metrics"]["max_abs_u"] - 0.03) < 1e-9
    assert smc["metrics"]["max_abs_u"] < 0.02
