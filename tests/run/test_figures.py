"""Every figure kind rendered from synthetic signals (no FMU): labels, units, titles,
markers, the plotted numbers against values computed here, names that are no mathtext,
and names that would collide.

The signals are closed-form (a first-order step response x = X (1 - exp(-t/tau))), so
each marked time and plotted difference has an independent expected value.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehss_fmi import figures
from ehss_fmi.master import VariableRef, units
from ehss_fmi.roles import Role, RoleBinding, RoleSignals

STEP = 1e-3
H = 1e-3


def _signals(tau: float, stop: float = 1.0, u_peak: float = 0.015) -> RoleSignals:
    """Roles of a first-order 1 mm step response with time constant ``tau`` (s)."""
    t = np.round(np.arange(0.0, stop + H / 2, H), 12)
    x = STEP * (1.0 - np.exp(-t / tau))
    columns = {
        "p.x": x, "r.x_ref": np.full_like(t, STEP), "c.e": x - STEP, "c.e_dot": STEP / tau * np.exp(-t / tau),
        "p.P_L": 3.5e4 * np.exp(-t / tau), "p.F_L": 194.0 * np.exp(-t / tau),
        "c.u": u_peak * np.exp(-t / tau), "c.s": -0.6 * np.exp(-t / (tau / 10.0)),
    }
    result = np.zeros(t.size, dtype=[("time", float)] + [(k, float) for k in columns])
    result["time"] = t
    for k, v in columns.items():
        result[k] = v
    roles = {Role.POSITION: "p.x", Role.REFERENCE: "r.x_ref", Role.ERROR: "c.e", Role.ERROR_RATE: "c.e_dot",
             Role.LOAD_PRESSURE: "p.P_L", Role.LOAD_FORCE: "p.F_L", Role.CURRENT: "c.u",
             Role.SWITCHING_FUNCTION: "c.s"}
    return RoleSignals(result, {r: RoleBinding(r, VariableRef.parse(v), r.unit) for r, v in roles.items()})


def _settling(tau: float) -> float:
    """First sample after which |x - X| <= 1 % of X: exp(-t/tau) <= 0.01, t >= tau ln 100."""
    return math.ceil(round(tau * math.log(100.0) / H, 9)) * H


def _texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()] if ax.get_legend() else []


def test_paper_panels_overview_and_markers(drawn, tmp_path):
    tau = 0.06
    figures.paper_figures(_signals(tau), tmp_path, "demo: 1 mm step")
    assert set(drawn) == {"s.png", "x1.png", "x.png", "phase.png", "P_L.png", "F_L.png", "u.png", "overview.png"}
    labels = {name: (fig.axes[0].get_xlabel(), fig.axes[0].get_ylabel()) for name, fig in drawn.items()}
    assert labels["x.png"] == ("time [s]", "x [mm]")
    assert labels["P_L.png"] == ("time [s]", "P_L [kPa]")
    assert labels["u.png"] == ("time [s]", "u [mA]")
    assert labels["s.png"] == ("time [s]", "s [m/s²]")
    assert labels["phase.png"] == ("x1 [mm]", "x2 [mm/s]")
    # values in display units: x in mm, u in mA (peak 15 mA), P_L in kPa (peak 35 kPa)
    assert drawn["u.png"].axes[0].lines[0].get_ydata()[0] == pytest.approx(15.0)
    assert drawn["P_L.png"].axes[0].lines[0].get_ydata()[0] == pytest.approx(35.0)
    # x: the reference overlaid, the settling time marked at tau ln 100
    x_axes = drawn["x.png"].axes[0]
    assert "x_ref" in _texts(x_axes)
    marker = next(line for line in x_axes.lines if line.get_label().startswith("settled"))
    assert marker.get_xdata()[0] == pytest.approx(_settling(tau), abs=1e-12)
    # s: an inset on a symmetric-log axis with the reaching time (s decays with tau/10)
    s_fig = drawn["s.png"]
    inset = s_fig.axes[0].child_axes
    assert len(inset) == 1 and inset[0].get_yscale() == "symlog"
    t_reach = math.ceil(round(tau / 10 * math.log(100.0) / H, 9)) * H  # |s| <= 1 % of |s(0)|
    assert f"t_reach = {t_reach:.4f} s" in inset[0].get_title()
    # overview: 7 panels, the last one spanning the row (no empty slot), a real title
    overview = drawn["overview.png"]
    panels = [ax for ax in overview.axes if ax.get_subplotspec() is not None]
    assert len(panels) == 7 and all(ax.has_data() for ax in panels)
    assert panels[-1].get_subplotspec().colspan == range(0, 2)
    assert overview._suptitle.get_text() == "demo: 1 mm step"
    assert panels[0].get_ylabel() == "s [m/s²]" and panels[0].get_yscale() == "symlog"  # reaching visible
    assert f"t_reach = {t_reach:.4f} s" in _texts(panels[0])
    assert "x_ref" in _texts(next(ax for ax in panels if ax.get_ylabel() == "x [mm]"))


def test_position_comparison_shows_the_difference_in_um(drawn, tmp_path):
    heavy, light = _signals(0.060), _signals(0.058)
    figures.position_comparison({"200 kg": heavy, "75 kg": light}, [("x_75 - x_200", "75 kg", "200 kg")],
                                tmp_path / "cmp.png", "robustness")
    fig = drawn["cmp.png"]
    full, zoom, diff = fig.axes[:3]
    assert zoom.get_xlim()[1] <= 0.4 * 1.06  # the zoom ends at 0.4 s (plus matplotlib's margin)
    assert diff.get_ylabel() == "difference [µm]"
    expected = (light[Role.POSITION] - heavy[Role.POSITION]) * 1e6
    line = diff.lines[0]
    assert np.array_equal(line.get_ydata(), expected[heavy.time <= 0.4])
    peak = float(np.max(np.abs(expected)))
    assert f"{peak:.3g} µm" in line.get_label()
    # both settling times marked (as points on the zoom), at tau ln 100 each
    points = {line.get_label().split(":")[0]: line.get_xdata()[0] for line in zoom.lines if line.get_marker() == "o"}
    assert points == pytest.approx({"200 kg": _settling(0.060), "75 kg": _settling(0.058)}, abs=1e-12)


def test_overlay_marks_levels(drawn, tmp_path):
    figures.overlay({"PID": _signals(0.05, u_peak=0.03)}, Role.CURRENT, tmp_path / "u.png", "current",
                    "u [mA]", 1e3, levels={"PID largest |u| = 30 mA": 0.03})
    ax = drawn["u.png"].axes[0]
    level = next(line for line in ax.lines if line.get_label().startswith("PID largest"))
    assert list(level.get_ydata()) == [pytest.approx(30.0)] * 2
    assert ax.get_xlabel() == "time [s]"


def test_scenario_plot_uses_display_units_descriptions_and_literal_names(drawn, tmp_path):
    t = np.linspace(0.0, 1.0, 11)
    result = np.zeros(t.size, dtype=[("time", float), ("p.x", float), ("r.x_ref", float), ("c.a$\\foo$", float)])
    result["time"], result["p.x"], result["r.x_ref"], result["c.a$\\foo$"] = t, 1e-3 * t, 1.0, 0.02 * t
    metre, ampere = units.KNOWN_UNITS["m"], units.KNOWN_UNITS["A"]
    curves = [figures.Curve("p.x", "load position x", metre, "m"),
              figures.Curve("r.x_ref", None, units.KNOWN_UNITS["mm"], "mm"),
              figures.Curve("c.a$\\foo$", "current $i$", ampere, "A")]
    figures.scenario_plot(result, None, curves, tmp_path / "mixed.png", "mixed $x^{{{")
    fig = drawn["mixed.png"]
    fig.canvas.draw()  # renders every text: a name parsed as mathtext would raise here
    left, right = fig.axes
    assert left.get_xlabel() == "time [s]"
    assert left.get_ylabel() == "x, x_ref [mm]" and right.get_ylabel() == r"a\$\foo\$ [mA]"
    assert left.lines[0].get_ydata()[-1] == pytest.approx(1.0)          # 1e-3 m -> 1 mm
    assert left.lines[1].get_ydata()[-1] == pytest.approx(1.0)          # already mm
    assert right.lines[0].get_ydata()[-1] == pytest.approx(20.0)        # 0.02 A -> 20 mA
    legend = _texts(left)
    assert legend[0] == "load position x (p.x)" and legend[1] == "r.x_ref"
    # names are text, never mathtext: what is drawn is the name as written
    assert legend[2] == r"current \$i\$ (c.a\$\foo\$)"
    assert fig.axes[0].title.get_text() == r"mixed \$x^{{{"
    rendered = fig.axes[0].title._preprocess_math(fig.axes[0].title.get_text())
    assert rendered == ("mixed $x^{{{", False)


@pytest.mark.parametrize(("name", "shown"), [("a$\\foo$", "a$\\foo$"), ("$x^{{{$", "$x^{{{$"),
                                             ("_hidden", " _hidden"), ("a\\$b$", "a\\$b$")])
def test_plain_text_shows_any_name_literally(name, shown):
    from matplotlib.text import Text

    text = Text(text=figures.plain_text(name))
    assert text._preprocess_math(text.get_text()) == (shown, False)


def test_plot_names_that_collide_are_refused(tmp_path):
    from ehss_fmi.run import check_output_names
    from ehss_fmi.scenario import ScenarioFormatError, parse_scenario

    base = '''
[scenario]
name = "n"
[components.p]
fmu = "p.fmu"
[experiment]
stop = 1.0
communication_step = 0.1
'''
    twice = base + '[[plots]]\nname = "pos"\ny = ["p.x"]\n[[plots]]\nname = "Pos"\ny = ["p.v"]\n'
    with pytest.raises(ScenarioFormatError, match=r'plots\[1\]\.name = "Pos": already the name of plots\[0\]'):
        parse_scenario(twice, tmp_path / "twice.toml")
    paper = parse_scenario(base + '[[plots]]\nname = "x"\ny = ["p.x"]\n', tmp_path / "paper.toml")
    with pytest.raises(ScenarioFormatError, match=r'paper\.toml: plots\[0\]\.name = "x": figures/x\.png is a paper figure'):
        check_output_names(paper)
