"""Real FMU runs: the quick validation end to end through the command's handler, a
deliberately wrong plant reference that check 2 must reject, and non-zero exit status
when a check fails."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi import validation
from ehss_fmi.cli import main as cli_main
from ehss_fmi.validation import (
    PLANT_SCHEDULE,
    PlantStudy,
    closed_loop_start_values,
    evaluate_plant,
    input_signal,
    relative_error,
    run_me,
    run_plant_cs,
)

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
SECTIONS = ("## 1. FMPy validation", "## 2. Plant", "## 3. Closed loop",
            "## 4. Gauss-Seidel against Jacobi")


def test_quick_validation_end_to_end(fmu_dir, tmp_path, capsys):
    out = tmp_path / "report"
    status = cli_main(["validate", "--quick", "--quiet", "--out", str(out), "--fmus", str(fmu_dir)])
    text = (out / "validation.md").read_text(encoding="utf-8")
    assert status == 0, text
    assert capsys.readouterr().out.strip() == str(out / "validation.md")
    assert "**PASSED** (4/4 checks)" in text
    for section in SECTIONS:
        assert section in text
    assert "### SMC 20 kg" in text and "### SMC 250 kg" in text and "### PID 200 kg" in text
    assert (out / "figures" / "convergence.png").stat().st_size > 10_000
    assert (out / "figures" / "plant.png").stat().st_size > 10_000
    # no temporary files left behind by the atomic writes
    assert not [p.name for p in out.rglob(".*")]
    # every FMU of the directory was validated
    for fmu in ("EhssPlant.fmu", "SmcController.fmu", "PidController.fmu", "Reference.fmu",
                "fmi3/EhssPlant.fmu", "fmi3/EhssClosedLoop.fmu"):
        assert f"{fmu_dir / fmu}` | none |" in text


def _plant_errors(fmu_dir, me_start, signal, step=1e-3, stop=0.3, rtol=1e-10):
    ref = run_me(fmu_dir / "fmi3" / "EhssPlant.fmu", stop, step, rtol, me_start, signal,
                 ("x", "v", "P_L"))
    cs = run_plant_cs(fmu_dir / "EhssPlant.fmu", PLANT_SCHEDULE, step, stop, {"m": 200.0})
    assert np.allclose(ref["time"], cs[:, 0], rtol=0, atol=1e-12)
    errors = {n: relative_error(cs[:, j + 1], ref[n]) for j, n in enumerate(("x", "v", "P_L"))}
    return PlantStudy({step: errors}, float(np.max(np.abs(ref["P_L"]))) / 10e6)


def test_plant_check_passes_with_the_right_reference(fmu_dir):
    study = _plant_errors(fmu_dir, {"m": 200.0}, input_signal(PLANT_SCHEDULE, 0.3))
    assert evaluate_plant(study).passed
    assert study.errors[1e-3]["P_L"] < 1e-7  # measured 2.6e-9: ample margin to 1e-6
    assert study.max_pressure_ratio > 0.9


def test_plant_check_fails_with_a_wrong_reference_mass(fmu_dir):
    # 1 % heavier load in the reference: the hydraulic ringing shifts, errors ~1e-2.
    study = _plant_errors(fmu_dir, {"m": 202.0}, input_signal(PLANT_SCHEDULE, 0.3))
    check = evaluate_plant(study)
    assert not check.passed
    assert study.errors[1e-3]["P_L"] > 1e-4
    assert any("relative error in P_L" in f for f in check.failures)


def test_plant_check_fails_when_the_reference_interpolates_the_inputs(fmu_dir):
    # Without repeated time points FMPy ramps linearly between breakpoints: not the
    # zero-order hold the co-simulation applies, and the check must notice. (FMPy
    # applies the interpolated value at each output point and holds it, without an
    # event: CVode then meets a jump every 1 ms without re-initialization, which at
    # rtol 1e-10 ends in an error-test failure, so this run uses rtol 1e-6.)
    rows = [(s.time, s.u, s.F_ext) for s in PLANT_SCHEDULE] + [(0.3, 0.02, 0.0)]
    ramps = np.array(rows, dtype=[("time", float), ("u", float), ("F_ext", float)])
    study = _plant_errors(fmu_dir, {"m": 200.0}, ramps, rtol=1e-6)
    assert not evaluate_plant(study).passed
    assert study.errors[1e-3]["x"] > 1e-2


def test_closed_loop_parameters_mirror_the_scenario():
    from ehss_fmi.scenario import load_scenario

    sc = load_scenario(ROOT / "scenarios" / "paper_step_200kg.toml")
    values, notes = closed_loop_start_values(sc, 20.0)
    assert values["m"] == 20.0
    for name, value in {"m_n": 135.0, "lambda": 20.0, "lambda_0": 30.0, "mu_0": 20.0,
                        "smoothing": 0, "smoothing_gain": 10.0, "profile": 0,
                        "amplitude": 1e-3, "step_time": 0.0}.items():
        assert values[name] == value, name
    assert any("acceleration_source = 0" in n for n in notes)
    mismatched = sc.with_component("controller", parameters={"b": 1e4, "acceleration_source": 1})
    _, notes = closed_loop_start_values(mismatched, 20.0)
    assert notes == ["controller's nominal b = 10000.0 differs from the plant's 19840.0; "
                     "EhssClosedLoop uses the plant's for both"]


def _tiny(**changes):
    base = dict(masses=(250.0,), steps=(2e-4, 1e-4), stop=0.06, pid_steps=(2e-4, 1e-4),
                plant_steps=(1e-3,), shipped_config=False, quick=True)
    base.update(changes)
    return validation.Settings(**base)


def test_failing_check_gives_nonzero_exit(fmu_dir, tmp_path, monkeypatch, capsys):
    # A copy of the FMU directory with one corrupt FMU: check 1 must fail, and with it
    # the command, while the other checks still run and pass.
    fmus = tmp_path / "fmus"
    shutil.copytree(fmu_dir, fmus)
    (fmus / "Broken.fmu").write_bytes(b"not a zip file")
    monkeypatch.setattr(validation, "quick_settings", lambda **kw: _tiny(**kw))
    out = tmp_path / "report"
    status = cli_main(["validate", "--quick", "--out", str(out), "--fmus", str(fmus)])
    assert status == 1
    text = (out / "validation.md").read_text(encoding="utf-8")
    assert "**FAILED** (3/4 checks)" in text
    assert "Broken.fmu" in text
    err = capsys.readouterr().err
    assert "FAIL  FMPy validation of every FMU" in err
    assert "pass  Gauss-Seidel against Jacobi" in err


def test_failing_plant_run_is_a_failed_check_not_a_crash(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(validation, "quick_settings", lambda **kw: _tiny(**kw))
    missing = tmp_path / "NoSuchPlant.fmu"
    status = cli_main(["validate", "--quick", "--quiet", "--out", str(tmp_path), "--fmus", str(fmu_dir),
                   "--plant", str(missing)])
    assert status == 1
    text = (tmp_path / "validation.md").read_text(encoding="utf-8")
    assert "FAIL: run failed" in text


def test_fmus_without_our_build_record_are_never_rebuilt(fmu_dir, tmp_path):
    # A vendor's plant under our file name: validated (and here failing), not overwritten.
    fmus = tmp_path / "fmus"
    shutil.copytree(fmu_dir, fmus)
    vendor = fmus / "EhssPlant.fmu"
    vendor.write_bytes(b"vendor bytes")
    stale = fmus / "Reference.fmu"
    stale.unlink()  # missing: rebuilt
    paths = validation.prepare_fmus(validation.Settings(fmu_dir=fmus))
    assert vendor.read_bytes() == b"vendor bytes"
    assert stale.stat().st_size > 10_000
    assert vendor in paths and stale in paths
    problems = validation.validate_fmus([vendor])
    assert not validation.evaluate_fmu_problems(problems).passed
