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


def test_paper_panels_and_markers(drawn, tmp_path):
    tau = 0.06
    paths = figures.paper_figures(_signals(tau), tmp_path, "demo: 1 mm step")
    stems = ["s", "x1", "x", "phase", "P_L", "F_L", "u"]
    assert set(drawn) == {f"{stem}.png" for stem in stems}  # the panels, each saved once
    assert paths == [tmp_path / f"{stem}.png" for stem in stems] + [tmp_path / "overview.png"]
    titles = {name: fig.axes[0].get_title() for name, fig in drawn.items()}
    assert titles == {f"{p.file_stem}.png": p.title for p in figures.PAPER_PANELS}  # the run's title: a band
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
    # its ticks: 0 and the decades from the band (1 % of |s(0)| = 0.006: 1e-2) to |s(0)| = 0.6
    # (1e0), labelled in plain text (no mathtext to parse)
    assert list(inset[0].get_yticks()) == [-1.0, -0.1, -0.01, 0.0, 0.01, 0.1, 1.0]
    assert [t.get_text() for t in inset[0].get_yticklabels()] == [
        "\u221210\u2070", "\u221210\u207b\u00b9", "\u221210\u207b\u00b2", "0",
        "10\u207b\u00b2", "10\u207b\u00b9", "10\u2070"]


def test_an_inset_made_ahead_goes_when_s_shows_no_reaching_phase(drawn, tmp_path):
    """The shell of s has its inset made ahead; an s that is zero throughout has no reaching
    phase to show: the panel has no inset (and s drawn with a nan has none either)."""
    signals, s_panel = _signals(0.06), figures.PAPER_PANELS[0]
    assert s_panel.y is Role.SWITCHING_FUNCTION
    for values in (0.0, np.nan):
        result = signals.result.copy()
        result["c.s"] = values
        figures.prepare_shells([s_panel], "flat")
        assert figures.paper_panel(RoleSignals(result, signals.bindings), s_panel, tmp_path, "flat") == (
            tmp_path / "s.png")
        assert drawn["s.png"].axes[0].child_axes == []
    figures.paper_panel(signals, s_panel, tmp_path, "flat")  # no shell made ahead: made with the figure
    assert len(drawn["s.png"].axes[0].child_axes) == 1


def _png(path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


def _dark_columns(pixels: np.ndarray) -> np.ndarray:
    """The columns of ``pixels`` that hold text (any channel darker than mid-grey)."""
    return np.flatnonzero((pixels < 128).any(axis=2).any(axis=0))


def test_the_overview_tiles_the_panels_pixels_under_the_runs_title(tmp_path):
    """overview.png is the seven panels' own pixels below their run-title band, two a row,
    the last one centred, with the run's title once above: decoded with Pillow and compared
    pixel for pixel with the panels' files."""
    signals = _signals(0.06)
    figures.paper_figures(signals, tmp_path, "demo: 1 mm step")
    overview = _png(tmp_path / "overview.png")
    panels = [_png(tmp_path / f"{p.file_stem}.png") for p in figures.PAPER_PANELS]
    height, width = panels[0].shape[:2]
    assert (height, width) == (440, 704)  # 6.4 x 4 in at 110 dpi
    assert all(panel.shape == (height, width, 3) for panel in panels)
    band = figures._panel_band("demo: 1 mm step").shape[0]  # the run title's rows of a panel
    tile = height - band
    title = overview.shape[0] - 4 * tile  # the overview's title band: what is above four rows
    assert overview.shape[1] == 2 * width and 0 < title < 60
    for i, panel in enumerate(panels):
        top = title + (i // 2) * tile
        left = (i % 2) * width if i < 6 else width // 2  # the odd last one centred
        assert np.array_equal(overview[top:top + tile, left:left + width], panel[band:]), i
    assert (overview[title + 3 * tile:, :width // 2] == 255).all()  # white beside u
    assert (overview[title + 3 * tile:, width // 2 + width:] == 255).all()
    # the run's title, once, centred over the overview; on each panel centred over its axes
    columns = _dark_columns(overview[:title])
    assert columns.size > 50 and abs((columns[0] + columns[-1]) / 2 - width) <= 3
    axes_centre = (0.8 + 6.4 - 0.15) / 2 * 110  # Margins: 0.8 in left, 0.15 in right
    for panel in panels:
        columns = _dark_columns(panel[:band])
        assert columns.size > 50 and abs((columns[0] + columns[-1]) / 2 - axes_centre) <= 3
        assert (panel[band:band + 3] == 255).all()  # the band's text ends above the panel's title


def test_a_title_reaching_into_the_band_stays_in_its_tile(tmp_path, monkeypatch):
    """A panel whose title reaches into the rows of the run's title (here: a blank band of
    0.45 in, taller than the room above the titles) keeps its whole title in its tile: the
    tile starts above it, and every row of it is in the overview."""
    blank = np.full((round(0.45 * 110), 704, 3), 255, np.uint8)
    monkeypatch.setattr(figures, "_panel_band", lambda title: blank)
    figures.paper_figures(_signals(0.06), tmp_path, "run")
    overview = _png(tmp_path / "overview.png")
    title = figures._overview_band("run", 704).shape[0]
    tile = (overview.shape[0] - title) // 4  # all panels' titles are at the same height
    assert overview.shape[0] == title + 4 * tile and tile > 440 - blank.shape[0]
    for i, p in enumerate(figures.PAPER_PANELS):
        panel = _png(tmp_path / f"{p.file_stem}.png")
        top, left = title + (i // 2) * tile, (i % 2) * 704 if i < 6 else 352
        assert np.array_equal(overview[top:top + tile, left:left + 704], panel[440 - tile:]), p.file_stem
        assert (panel[:440 - tile] == 255).all() and (panel[440 - tile:blank.shape[0]] < 128).any()


def _ink_columns(band: np.ndarray) -> np.ndarray:
    """The columns of a band (RGB) where the text put ink."""
    return np.flatnonzero((band < 200).any(axis=(0, 2)))


@pytest.mark.parametrize("length", [110, 2000])
def test_a_title_wider_than_its_figure_is_shown_whole_or_shortened_never_cut(length):
    """A run's title is its scenario's name and description, which can be long: shown
    smaller to fit the figure's width (6.4 in at 110 dpi, 704 px, less 0.05 in a side),
    at SMALLEST_TITLE_PT and shortened with an ellipsis when even that is too wide."""
    words = ("load mass 200 kg, piecewise-constant desired position, SMC " * 40)[:length]
    band = figures.title_band(words, 10.0, 6.4, 0.55, 0.3)
    ink = _ink_columns(band)
    side = figures.TITLE_SIDE_ROOM * figures.DPI
    assert ink.size and ink[0] >= side - 1 and ink[-1] <= band.shape[1] - side, (ink[0], ink[-1])
    fig = figures.new_figure(6.4, 0.3, layout=None, dpi=figures.DPI)
    text = fig.text(0.5, 0.5, words, ha="center", fontsize=10.0)
    room = (6.4 - 2 * figures.TITLE_SIDE_ROOM) * figures.DPI
    figures._fit_width(text, room)
    assert text.get_window_extent(fig.canvas.get_renderer()).width <= room
    if length == 110:  # fits at a smaller size: the whole text, no smaller than needed
        assert text.get_text() == words and figures.SMALLEST_TITLE_PT < text.get_fontsize() < 10.0
        text.set_fontsize(text.get_fontsize() + 0.5)
        assert text.get_window_extent(fig.canvas.get_renderer()).width > room * 0.97
    else:  # too long at the smallest size: its start and an ellipsis
        shown = text.get_text()
        assert text.get_fontsize() == figures.SMALLEST_TITLE_PT
        assert shown.endswith("\u2026") and words.startswith(shown[:-1]) and len(shown) < length


def test_a_title_that_fits_keeps_its_size_and_place():
    band = figures.title_band("run: 1 mm step", 10.0, 6.4, 0.55, 0.3)
    fig = figures.new_figure(6.4, 0.3, layout=None, dpi=figures.DPI)
    fig.text(0.55, 0.5, "run: 1 mm step", ha="center", va="center", fontsize=10.0)
    assert np.array_equal(band, figures.rendered(fig, figures.DPI)[..., :3])


def test_an_ellipsis_never_follows_the_backslash_of_an_escaped_dollar():
    assert figures._shortened(figures.plain_text("cost $5 per run"), 6) == "cost \u2026"
    assert figures._shortened("a\\$b", 2) == "a\u2026"


def test_prepare_shells_stops_when_asked(monkeypatch):
    """The shells come first; the title bands, the time axes and the empty draws only while
    ``stop`` says False (asked before each)."""
    monkeypatch.setattr(figures, "_X_STRIPS", {})
    monkeypatch.setattr(figures, "_SHELLS", {})
    figures.title_band.cache_clear()
    asked = []
    figures.prepare_shells(figures.PAPER_PANELS, "stop", ["plot - stop"], (0.0, 1.0),
                           stop=lambda: asked.append(1) or True)
    assert len(figures._SHELLS) == 8 and figures._X_STRIPS == {} and asked
    assert figures.title_band.cache_info().currsize == 0
    shells = list(figures._SHELLS.values())
    assert all(fig.stale for fig, _ in shells)  # none drawn
    figures._SHELLS.clear()
    figures.prepare_shells(figures.PAPER_PANELS, "stop", ["plot - stop"], (0.0, 1.0), stop=lambda: False)
    assert len(figures._X_STRIPS) == 2 and figures.title_band.cache_info().currsize == 2
    assert not any(fig.stale for fig, _ in figures._SHELLS.values())  # each drawn once, empty
    figures._SHELLS.clear()


class _Hits(dict):
    """A dict that counts the lookups that found something."""

    hits = 0

    def get(self, key, default=None):
        found = super().get(key, default)
        self.hits += found is not None
        return found


def test_time_axes_drawn_ahead_give_the_same_files(tmp_path, monkeypatch):
    """The figure process draws the time axis's tick labels and label ahead (one strip per
    figure geometry, from the run's start and stop time); the panels and a [[plots]] figure
    drawn with them are byte for byte those drawn without."""
    signals = _signals(0.06)  # 0 to 1 s
    t = signals.time
    result = np.zeros(t.size, dtype=[("time", float), ("p.x", float)])
    result["time"], result["p.x"] = t, signals[Role.POSITION]
    curve = [figures.Curve("p.x", "load position x", units.KNOWN_UNITS["m"], "m")]

    def draw(folder: str) -> dict[str, bytes]:
        figures.paper_figures(signals, tmp_path / folder, "run")
        figures.scenario_plot(result, None, curve, tmp_path / folder / "plot.png", "plot - run")
        return {f.name: f.read_bytes() for f in (tmp_path / folder).iterdir()}

    monkeypatch.setattr(figures, "_X_STRIPS", _Hits())
    plain = draw("plain")
    assert figures._X_STRIPS.hits == 0
    figures.prepare_shells(figures.PAPER_PANELS, "run", ["plot - run"], time_range=(0.0, 1.0))
    assert len(figures._X_STRIPS) == 2  # the panels' geometry, the plot's
    ahead = draw("ahead")
    assert figures._X_STRIPS.hits == 7  # six panels against time (not the phase plot), the plot
    assert len(plain) == 9 and ahead == plain


def test_a_plot_saved_as_svg_keeps_its_time_axis_when_a_strip_was_drawn_ahead(tmp_path, monkeypatch):
    """The strips are laid on a PNG's pixels; a [[plots]] figure written in another format
    is drawn whole by matplotlib, its time axis's tick labels and label with it."""
    signals = _signals(0.06)
    result = np.zeros(signals.time.size, dtype=[("time", float), ("p.x", float)])
    result["time"], result["p.x"] = signals.time, signals[Role.POSITION]
    curve = [figures.Curve("p.x", "load position x", units.KNOWN_UNITS["m"], "m")]
    monkeypatch.setattr(figures, "_X_STRIPS", {})
    figures.prepare_shells((), "run", ["plot - run"], time_range=(0.0, 1.0))
    assert figures._X_STRIPS  # a strip for this plot's geometry
    svg = figures.scenario_plot(result, None, curve, tmp_path / "plot.svg", "plot - run").read_text()
    assert f"<!-- {figures.TIME_LABEL} -->" in svg and "<!-- 0.8 -->" in svg


def test_png_bytes_decode_to_the_pixels_given():
    """Our PNG writer against Pillow's decoder: RGB, opaque RGBA (written as RGB),
    translucent RGBA, a single row; the resolution in pHYs."""
    from PIL import Image
    import io

    rng = np.random.default_rng(7)
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)  # every byte difference occurs
    translucent = rng.integers(0, 256, (5, 4, 4), dtype=np.uint8)
    opaque = np.concatenate([rgb, np.full((37, 53, 1), 255, np.uint8)], axis=2)
    for pixels, mode, expected in ((rgb, "RGB", rgb), (opaque, "RGB", rgb), (translucent, "RGBA", translucent),
                                   (rgb[:1], "RGB", rgb[:1])):
        with Image.open(io.BytesIO(figures.png_bytes(pixels, 110))) as image:
            assert image.mode == mode
            assert np.array_equal(np.asarray(image), expected)
            assert image.info["dpi"] == pytest.approx((110, 110), abs=0.01)
    with pytest.raises(ValueError, match=r"^pixels of shape \(4, 4\) \(uint8\): want \(rows, columns, 3 or 4\) uint8$"):
        figures.png_bytes(np.zeros((4, 4), np.uint8))


def test_save_figure_writes_what_matplotlib_draws(tmp_path):
    """save_figure's PNG has the pixels of matplotlib's own savefig at the same dpi, also when
    the figure was drawn before at another dpi or changed after it was drawn."""
    fig = figures.new_figure(3.0, 2.0, layout=None)
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0, 2.0], [1.0, -1.0, 0.5])
    ax.set_title("before")
    fig.canvas.draw()  # at matplotlib's 100 dpi: not what is saved
    ax.set_title("after")
    figures.save_figure(fig, tmp_path / "ours.png")
    fig.savefig(tmp_path / "matplotlib.png", dpi=110)
    ours, theirs = _png(tmp_path / "ours.png"), _png(tmp_path / "matplotlib.png")
    assert ours.shape == (220, 330, 3) and np.array_equal(ours, theirs)
    assert fig.dpi == 100  # left as it was, as savefig does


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
