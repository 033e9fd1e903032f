"""examples/vendor_controller end to end: a vendor-style FMU (own names, mm/mA, no
declared units) built with PythonFMU, wired by roles, run beside the SMC, plotted.

Independent reference: the project's PID with K_p = 30 A/m and no I/D term is the same
proportional law as the amplifier's Kp_gain = 30 mA/mm, in other units. The two closed
loops may differ only by the rounding of the mm and mA scalings (about 1e-16 relative per
step; the loop is stable and does not amplify it), so positions agree to 1e-15 m (1e-12 of
the 1 mm step, measured 8e-19 m) and every metric computed by role agrees.
"""

from __future__ import annotations

import importlib.util
import json

import fmpy
import numpy as np
import pytest

from ehss_fmi.roles import Role
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import load_scenario

from run_helpers import ROOT, scenario_copy

STOP = 0.3


def _example():
    spec = importlib.util.spec_from_file_location(
        "ehss_vendor_example", ROOT / "examples" / "vendor_controller" / "run_example.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_vendor_controller_example(project_fmus, tmp_path):
    example = _example()
    out = tmp_path / "out"
    figure = example.main(["--stop", str(STOP), "--out", str(out), "--build-dir", str(tmp_path / "build"),
                           "--fmus", str(project_fmus)])
    assert figure == out / "vendor_vs_smc.png" and figure.stat().st_size > 20_000
    vendor_fmu = tmp_path / "build" / "VendorServoAmp.fmu"
    md = fmpy.read_model_description(str(vendor_fmu))
    assert {v.name for v in md.modelVariables} >= {"pos_fb", "pos_sp", "i_cmd", "Kp_gain", "i_limit"}
    assert all(v.unit is None and v.declaredType is None for v in md.modelVariables)  # no units at all

    vendor = json.loads((out / "vendor" / "summary.json").read_text())
    smc = json.loads((out / "SMC" / "summary.json").read_text())
    # i_cmd is in mA by the scenario's declaration: the role converts it to A
    assert vendor["roles"]["current"] == {"variable": "amplifier.i_cmd", "unit": "mA", "si_unit": "A",
                                          "unit_declared_by_scenario": True, "factor": 1e-3, "offset": 0.0}
    assert vendor["metrics"]["max_abs_u"] == pytest.approx(0.03, rel=1e-12)  # Kp_gain * 1 mm = 30 mA
    assert vendor["metrics_missing_roles"] == {"reaching_time": ["switching_function"]}
    assert smc["metrics_missing_roles"] == {}
    for stem in ("x", "u", "P_L", "F_L", "overview"):  # the panels the vendor's roles allow
        assert (out / "vendor" / "figures" / f"{stem}.png").is_file(), stem
    assert vendor["panels_missing_roles"] == {"s": ["switching_function"], "x1": ["error"],
                                              "phase": ["error", "error_rate"]}

    # the reference: the project's PID, same gain in A/m, same plant and step
    pid = run_scenario(load_scenario(scenario_copy(tmp_path, "paper_step_200kg_pid", project_fmus))
                       .with_experiment(stop=STOP), None, figures=False, build=False)
    again = run_scenario(example.scenarios(vendor_fmu, STOP, project_fmus)["vendor"], None,
                         figures=False, build=False)
    x_vendor, x_pid = again.signals[Role.POSITION], pid.signals[Role.POSITION]
    assert np.max(np.abs(x_vendor - x_pid)) <= 1e-15  # measured: 8e-19 m
    assert 0.99e-3 < x_vendor[-1] < 1.0e-3  # it moved: 1 mm step, about settled
    np.testing.assert_allclose(again.signals[Role.CURRENT], pid.result["controller.u"],
                               rtol=0, atol=1e-15)  # measured: 2e-17 A
    np.testing.assert_array_equal(again.signals[Role.CURRENT], again.result["amplifier.i_cmd"] * 1e-3)
    for key in ("settling_time", "overshoot_percent", "max_abs_P_L", "max_abs_F_L", "max_abs_u",
                "chattering_index"):
        assert vendor["metrics"][key] == pytest.approx(pid.summary["metrics"][key], rel=1e-9, abs=1e-12), key
    assert vendor["metrics"] == again.summary["metrics"]


def test_vendor_example_without_the_mA_declaration_is_warned(project_fmus, tmp_path, caplog):
    """Drop i_cmd's declared unit: the connection to plant.u [A] and the current role are
    both warned about, each naming the variables (the run would put 30 A into the valve)."""
    import logging

    from ehss_fmi.run import warn_unitless_roles

    example = _example()
    fmu = example.build_vendor_fmu(tmp_path / "build")
    text = (ROOT / "examples" / "vendor_controller" / "vendor_step_200kg.toml").read_text()
    assert 'i_cmd = "mA"' in text
    path = tmp_path / "vendor_step_200kg.toml"
    path.write_text(text.replace(', i_cmd = "mA"', "").replace('"build/VendorServoAmp.fmu"', f'"{fmu}"')
                    .replace('"../../fmus/', f'"{project_fmus}/'))
    scenario = load_scenario(path)
    with caplog.at_level(logging.WARNING):
        report = scenario.system().validate()
    texts = [str(w) for w in report.warnings]
    assert any("amplifier.i_cmd (no unit) -> plant.u [A]" in t and "a unit on one side only" in t
               for t in texts), texts
    assert warn_unitless_roles(scenario, scenario.role_bindings()) == [
        'vendor_step_200kg.toml: roles.current = "amplifier.i_cmd" has no unit (its FMU declares none '
        'and the scenario gives none): taken as A']
