"""Sweep figures in words and units (no FMU: the stand-in scenarios give no
descriptions, so parameters are named): the numbers drawn in display units, no offset
label, integer histogram counts, a note for a missing variant, unique file names."""

from __future__ import annotations

import pytest

from ehss_fmi.sweep.figures import figure_files, plot_sweep
from ehss_fmi.sweep.spec import load_spec


def _texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()] if ax.get_legend() else []


def test_sweep_figures_words_units_and_notes(drawn, tmp_path, write_spec):
    spec = load_spec(write_spec('''
        [sweep]
        name = "words"
        seed = 1
        base = "base.toml"
        metrics = ["max_abs_u", "steady_state_error", "reaching_time"]
        [grid]
        "plant.m" = [20.0, 135.0, 250.0]
        [monte_carlo]
        draws = 2
        [monte_carlo.parameters]
        "plant.beta_e" = { distribution = "uniform", low = 600e6, high = 800e6 }
        [[variants]]
        name = "smc"
        [[variants]]
        name = "pid"
        scenario = "pid.toml"
        '''))
    rows = [{"variant": v, "plant.m": m, "status": "ok", "max_abs_u": 0.015 + 1e-5 * m + 1e-4 * d,
             "steady_state_error": 1e-9 * (1 + m / 250 + d), "reaching_time": 0.016 if v == "smc" else None}
            for m in (20.0, 135.0, 250.0) for d in (0, 1) for v in ("smc", "pid")]
    plot_sweep(spec, rows, tmp_path, {"pid": {"reaching_time": ["switching_function"]}})
    u = drawn["max_abs_u_vs_plant_m.png"].axes[0]
    assert u.get_xlabel() == "plant.m [kg]" and u.get_ylabel() == "largest |u| [mA]"
    assert u.get_title().startswith("Largest |u| against plant.m")
    smc = u.lines[0]
    assert smc.get_ydata()[0] == pytest.approx((0.015 + 2e-4 + 0.5e-4) * 1e3)  # median of 2 draws, mA
    error = drawn["steady_state_error_vs_plant_m.png"].axes[0]
    assert error.get_ylabel() == "steady-state error [nm]"
    error.figure.canvas.draw()  # the offset text is set when the ticks are drawn
    assert error.yaxis.get_offset_text().get_text() == ""  # no "1e-9" above the axis
    assert all(t.get_text() and "e-" not in t.get_text() for t in error.get_yticklabels())
    reaching = drawn["reaching_time_vs_plant_m.png"].axes[0]
    assert "not shown: pid (its scenario maps no switching_function)" in _texts(reaching)
    histogram = drawn["hist_max_abs_u.png"].axes[0]
    assert all(float(tick).is_integer() for tick in histogram.get_yticks())
    assert histogram.get_xlabel() == "largest |u| [mA]"
    # axes whose file names would collide get distinct files, and the mapping says which
    spec2 = load_spec(write_spec('''
        [sweep]
        name = "collide"
        seed = 1
        base = "base.toml"
        metrics = ["settling_time"]
        [grid]
        "plant.m_x" = [1.0, 2.0]
        "plant_m.x" = [1.0, 2.0]
        ''', name="collide.toml"))
    files = figure_files(spec2)
    assert files == {"settling_time_vs_plant_m_x.png": {"metric": "settling_time", "axis": "plant.m_x"},
                     "settling_time_vs_plant_m_x_2.png": {"metric": "settling_time", "axis": "plant_m.x"}}
