"""Figures of recorded results (matplotlib's Agg canvas: no display, no pyplot state).

``paper_figures`` draws the paper's set (s(t), x1(t), x(t), the (x1, x2) phase plot,
P_L(t), F_L(t), u(t)) and an overview tiled from their pixels, from one run's role
signals (:class:`~ehss_fmi.roles.RoleSignals`, SI units, so a vendor FMU's mm or mA show
as the same panels); ``position_comparison`` shows several runs' positions with a zoom and
their differences in um (the 200 kg against 75 kg claim); ``overlay`` draws one role of
several runs on one axis, with marked levels; ``scenario_plot`` draws a scenario's
``[[plots]]`` entry in display units (mm, kPa, mA, ...) with the variables' descriptions.

Every text that comes from a name (an FMI variable, a scenario, a label) goes through
:func:`plain_text`, so that ``a$\\foo$`` shows as written instead of being parsed as
mathtext. matplotlib is imported only when a figure is drawn (``import ehss_fmi.run``
stays fast).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

import numpy as np

from .atomic import atomic_path
from .figure_workers import Drawn, run_in_order
from .master import units
from .metrics import SETTLING_BAND, last_change, reaching_time, tracking_metrics
from .roles import Role, RoleSignals

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.text import Text

TIME = None
"""A panel's x axis when it is time."""

TIME_LABEL = "time [s]"
"""The label of every time axis."""

ZOOM_UNTIL = 0.4
"""End of the zoomed time window of the position comparisons (s): the step's transient."""

MICRO = "\u00b5"


def plain_text(text: object) -> str:
    """``text`` shown literally by matplotlib: every ``$`` escaped (no mathtext), and a
    leading ``_`` kept visible in legends (matplotlib hides labels starting with it)."""
    shown = str(text).replace("$", r"\$")
    return " " + shown if shown.startswith("_") else shown


def new_figure(width: float = 6.4, height: float = 4.0, layout: str | None = "constrained",
               dpi: float | None = None) -> "Figure":
    """An empty figure (``width`` x ``height`` inches) on an Agg canvas (matplotlib imported
    here, not at module import); ``layout=None``: no layout engine (the caller places the
    axes, :class:`Margins`); ``dpi``: its resolution when drawn (matplotlib's default
    otherwise; :func:`save_figure` draws at its own)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), layout=layout, dpi=dpi)
    FigureCanvasAgg(figure)
    return figure


DPI = 110
"""Resolution of the run's figures (pixels per inch): a 6.4 x 4 in panel is 704 x 440 pixels."""

PNG_COMPRESSION = 1
"""zlib level of the PNGs (1: fastest; line plots compress about as well as at 6)."""


def save_figure(fig: "Figure", path: Path, dpi: int = DPI) -> Path:
    """Write a figure atomically (temporary name, then rename): a PNG from its pixels at
    ``dpi`` (:func:`rendered`, :func:`save_png`), another format (``path``'s suffix:
    ``.svg``, ``.pdf``) by matplotlib."""
    kind = path.suffix.lstrip(".") or "png"
    if kind == "png":
        return save_png(rendered(fig, dpi), path, dpi)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=kind)
    return path


def rendered(fig: "Figure", dpi: float = DPI) -> np.ndarray:
    """``fig``'s pixels at ``dpi``: its canvas's buffer (RGBA, rows from the top), drawn
    now unless the canvas holds them already (drawn at ``dpi``, nothing changed since:
    a panel is drawn once, its title band added, then saved)."""
    canvas = fig.canvas
    renderer = getattr(canvas, "renderer", None)
    width, height = (round(v) for v in fig.get_size_inches() * dpi)
    if fig.stale or renderer is None or (renderer.width, renderer.height, renderer.dpi) != (width, height, dpi):
        before = fig.dpi
        fig.dpi = dpi
        try:
            canvas.draw()
        finally:
            if before != dpi:  # as savefig leaves it (the buffer keeps the pixels)
                fig.dpi = before
    return np.asarray(canvas.buffer_rgba())


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def png_bytes(pixels: np.ndarray, dpi: float = DPI) -> bytes:
    """``pixels`` (uint8, rows from the top, RGB or RGBA) as a PNG file: RGB when every
    pixel is opaque; each row with PNG's *up* filter (the difference to the row above),
    compressed at zlib level :data:`PNG_COMPRESSION`, and the resolution ``dpi``. About
    2.5 times as fast as Pillow's (which tries every filter on every row) for a 5 % larger
    file: a panel in 4 ms instead of 9."""
    if pixels.ndim != 3 or pixels.shape[2] not in (3, 4) or pixels.dtype != np.uint8:
        raise ValueError(f"pixels of shape {pixels.shape} ({pixels.dtype}): want (rows, columns, 3 or 4) uint8")
    if pixels.shape[2] == 4 and pixels[..., 3].min() == 255:
        pixels = pixels[..., :3]  # opaque: the alpha channel says nothing
    rows, columns, channels = pixels.shape
    lines = np.ascontiguousarray(pixels).reshape(rows, columns * channels)  # a copy: 2x faster after
    filtered = np.empty((rows, 1 + columns * channels), np.uint8)
    filtered[:, 0] = 2  # filter type "up"
    filtered[0, 1:] = lines[0]
    np.subtract(lines[1:], lines[:-1], out=filtered[1:, 1:])  # modulo 256, as PNG's filters are
    per_metre = round(dpi / 0.0254)
    from matplotlib import __version__ as version

    return b"".join((
        _PNG_SIGNATURE,
        _png_chunk(b"IHDR", struct.pack(">IIBBBBB", columns, rows, 8, 2 if channels == 3 else 6, 0, 0, 0)),
        _png_chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)),
        _png_chunk(b"tEXt", b"Software\0ehss-fmi (matplotlib " + version.encode("ascii", "replace") + b")"),
        _png_chunk(b"IDAT", zlib.compress(filtered, PNG_COMPRESSION)),
        _png_chunk(b"IEND", b""),
    ))


def save_png(pixels: np.ndarray, path: Path, dpi: float = DPI) -> Path:
    """Write ``pixels`` as a PNG (:func:`png_bytes`) atomically (temporary name, then rename)."""
    data = png_bytes(pixels, dpi)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


@dataclass(frozen=True)
class Margins:
    """Fixed figure margins in inches, in place of matplotlib's constrained layout (which
    measures every text twice and costs more than drawing the figure: a run's nine
    figures took 3.1 s CPU with it, 1.4 s without). The defaults fit y tick labels of up
    to seven characters (ScalarFormatter's longest: ``-0.0025``, ``-250000``) beside
    the y label, x tick labels with the x label below, and a title of ``title_lines``
    lines of 10 pt above; ``right`` fits half of the last x tick label (or, with
    ``twin``, a second y axis with its labels)."""

    left: float = 0.8
    right: float = 0.15
    bottom: float = 0.5
    title_lines: int = 1
    twin: bool = False

    @property
    def top(self) -> float:
        """Above the axes (in): the title's lines (10 pt, line spacing 1.2) and its pad."""
        return 0.12 + 0.17 * self.title_lines

    def apply(self, fig: "Figure") -> None:
        """Place ``fig``'s subplot grid (one axes, or a twin pair) within the margins."""
        width, height = fig.get_size_inches()
        right = self.right + (0.65 if self.twin else 0.0)
        fig.subplots_adjust(left=self.left / width, right=1.0 - right / width,
                            bottom=self.bottom / height, top=1.0 - self.top / height)


# --------------------------------------------------------------------------- units


DISPLAY_UNITS: Mapping[str, str] = {
    "m": "mm", "m/s": "mm/s", "Pa": "kPa", "A": "mA", "m3/s": "L/min", "m3": "L",
}
"""Display unit per SI unit (a quantity): lengths in mm, pressures in kPa, currents in mA,
as in the paper's figures; other quantities are shown in their own unit."""

_BY_DIMENSION = {units.KNOWN_UNITS[si].dimension: units.KNOWN_UNITS[shown]
                 for si, shown in DISPLAY_UNITS.items()}


@dataclass(frozen=True)
class Shown:
    """How a variable is drawn: ``label``, the display ``unit`` ("" for none) and
    ``shown = value * factor + offset``."""

    label: str
    unit: str
    factor: float = 1.0
    offset: float = 0.0


def display(unit: units.UnitDefinition | None, name: str | None) -> tuple[str, float, float]:
    """(display unit, factor, offset) for a variable in ``unit`` (its definition; ``name``
    as written): the display unit of its quantity (:data:`DISPLAY_UNITS`), else its own."""
    if unit is None:
        return (name or "", 1.0, 0.0)
    target = _BY_DIMENSION.get(unit.dimension)
    if target is None or target.name == unit.name:
        return (name or unit.name, 1.0, 0.0)
    factor, offset = units.conversion(unit, target)
    return target.name, factor, offset


def unit_text(unit: str) -> str:
    """A unit for an axis label: ``um`` as ``µm``, ``m/s2`` as ``m/s²``, ... (plain text)."""
    shown = plain_text(unit).replace("um", MICRO + "m")
    for digit, sup in (("2", "\u00b2"), ("3", "\u00b3")):
        if shown.endswith(digit) and not shown[:-1].endswith(("/", ".")) and len(shown) > 1:
            shown = shown[:-1] + sup
    return shown


def axis_label(quantity: str, unit: str) -> str:
    """``quantity [unit]`` (``[-]`` without a unit)."""
    return f"{quantity} [{unit_text(unit) if unit else '-'}]"


# --------------------------------------------------------------------------- paper panels


@dataclass(frozen=True)
class Panel:
    """One paper figure: role y against role x (or time), scaled for reading (m -> mm)."""

    file_stem: str
    title: str
    x: Role | None
    y: Role
    x_label: str
    y_label: str
    x_scale: float = 1.0
    y_scale: float = 1.0

    @property
    def roles(self) -> tuple[Role, ...]:
        return (self.y,) if self.x is None else (self.x, self.y)


PAPER_PANELS = (
    Panel("s", "Switching function s(t)", TIME, Role.SWITCHING_FUNCTION, TIME_LABEL, "s [m/s²]"),
    Panel("x1", "Position error x1(t)", TIME, Role.ERROR, TIME_LABEL, "x1 [mm]", y_scale=1e3),
    Panel("x", "Position x(t)", TIME, Role.POSITION, TIME_LABEL, "x [mm]", y_scale=1e3),
    Panel("phase", "Error phase plot (x1, x2)", Role.ERROR, Role.ERROR_RATE, "x1 [mm]",
          "x2 [mm/s]", x_scale=1e3, y_scale=1e3),
    Panel("P_L", "Load pressure P_L(t)", TIME, Role.LOAD_PRESSURE, TIME_LABEL, "P_L [kPa]", y_scale=1e-3),
    Panel("F_L", "Hydraulic force F_L(t) = P_L*Omega", TIME, Role.LOAD_FORCE, TIME_LABEL, "F_L [N]"),
    Panel("u", "Control current u(t)", TIME, Role.CURRENT, TIME_LABEL, "u [mA]", y_scale=1e3),
)

RESERVED_STEMS = frozenset({p.file_stem for p in PAPER_PANELS} | {"overview"})
"""File stems of a run's paper figures: a ``[[plots]]`` name may not take one."""


def missing_panels(signals: RoleSignals) -> dict[str, list[str]]:
    """Paper panels that cannot be drawn: file stem -> the keys of the roles they lack."""
    return {p.file_stem: [r.key for r in signals.missing(*p.roles)]
            for p in PAPER_PANELS if signals.missing(*p.roles)}


DRAWABLE = 1e300
"""Largest magnitude drawn: beyond it (and nan, +-inf, which an FMU may send) a value
is left out of its line, as matplotlib's axis ranges would overflow."""


def drawable(values: object) -> np.ndarray:
    """Numbers as floats, those that cannot be drawn (see :data:`DRAWABLE`) as nan (a gap);
    other values (strings) as they are."""
    array = np.asarray(values)
    if array.dtype.kind not in "biuf":
        return array
    array = array.astype(float)
    with np.errstate(invalid="ignore", over="ignore"):
        return np.where(np.abs(array) <= DRAWABLE, array, np.nan)


@dataclass(frozen=True)
class FigureJob:
    """One figure to draw: ``draw(*args)`` writes it and returns its path, or a
    :class:`~ehss_fmi.figure_workers.Drawn` (its path and data for other jobs) (a
    module-level function and picklable arguments, so that another process can draw it:
    :mod:`ehss_fmi.figure_workers`); ``weight``: its rough cost, a single panel = 1 (what
    the drawing processes share); ``uses``: the indexes of the jobs (of the same list,
    before it) whose data are passed to ``draw`` after ``args`` (it runs once they are
    done, in the figure process: its weight is not shared)."""

    draw: Callable[..., Path | Drawn]
    args: tuple
    weight: float = 1.0
    uses: tuple[int, ...] = ()

    def __call__(self, *used: object) -> Path | Drawn:
        with np.errstate(all="ignore"):  # values an FMU sent (nan, inf) are gaps in the lines
            return self.draw(*self.args, *used)


def paper_figure_jobs(signals: RoleSignals, out_dir: Path, title: str) -> list[FigureJob]:
    """The figures of :func:`paper_figures` as jobs, in the order it writes them: the
    panels (:func:`paper_panel_tile`), then the overview tiled from their pixels."""
    panels = tuple(p for p in PAPER_PANELS if not signals.missing(*p.roles))
    jobs = [FigureJob(paper_panel_tile, (signals, panel, out_dir, title), _WEIGHTS.get(panel.y, 1.0))
            for panel in panels]
    if panels:
        jobs.append(FigureJob(overview, (out_dir / "overview.png", title), uses=tuple(range(len(panels)))))
    return jobs


_WEIGHTS = {Role.SWITCHING_FUNCTION: 2.2, Role.POSITION: 1.25}
"""The panels that cost more than one (40 ms CPU with their shells made ahead): s with its
inset (86 ms), x with the reference and its legend (50 ms)."""


def paper_figures(signals: RoleSignals, out_dir: Path, title: str) -> list[Path]:
    """The paper's figures for one run, one PNG per panel plus an overview of them all;
    returns their paths.

    Panels whose roles the scenario does not map (e.g. s for a PID run) are skipped
    (:func:`missing_panels` names them). ``title``: the run's (e.g. the scenario's
    description), on every figure.
    """
    return run_in_order(paper_figure_jobs(signals, out_dir, title))


def paper_panel(signals: RoleSignals, panel: Panel, out_dir: Path, title: str) -> Path:
    """``<out_dir>/<panel.file_stem>.png``: one paper panel under the run's ``title``."""
    return paper_panel_tile(signals, panel, out_dir, title).path  # type: ignore[return-value]


def paper_panel_tile(signals: RoleSignals, panel: Panel, out_dir: Path, title: str) -> Drawn:
    """:func:`paper_panel`, and its pixels without the run's title (RGB, rows from the top:
    its tile in :func:`overview`). The panel is drawn once: the run's title, the same on
    every panel, is drawn ahead (:func:`title_band`) and laid on the top rows after, as
    its time axis's labels when they were drawn ahead (:func:`prepare_shells`)."""
    fig, ax = _panel_shell(panel, title)
    _draw(ax, signals, panel, detail=True)
    for inset in [child for child in ax.child_axes if not child.has_data()]:
        inset.remove()  # made ahead (the shell of s), not needed: no reaching phase to show
    _pin_title(ax, 10)
    pixels = _rendered_with_x_strip(fig, ax)
    band = _panel_band(title)
    # the panel's title below the band, unless an offset (1e-9, +1e3) lifted it
    title_top = pixels.shape[0] - math.ceil(ax.title.get_window_extent().y1) - 2
    tile = pixels[max(0, min(band.shape[0], title_top)):, :, :3].copy()
    top = pixels[:band.shape[0], :, :3]
    np.minimum(top, band, out=top)  # dark text on white: what drawing it there gives
    return Drawn(save_figure(fig, out_dir / f"{panel.file_stem}.png"), tile)  # the canvas holds pixels


def overview(path: Path, title: str, *tiles: np.ndarray) -> Path:
    """``path`` (a PNG): the run's ``title`` above ``tiles`` (the panels' pixels without it:
    :func:`paper_panel_tile`), two a row, an odd last one centred; tiles of a row aligned
    at their bottoms (their axes)."""
    if not tiles:
        raise ValueError(f"{path}: an overview needs at least one panel")
    width = max(tile.shape[1] for tile in tiles)
    band = _overview_band(title, width)
    rows = [tiles[i:i + 2] for i in range(0, len(tiles), 2)]
    heights = [max(tile.shape[0] for tile in row) for row in rows]
    canvas = np.full((band.shape[0] + sum(heights), 2 * width, 3), 255, np.uint8)
    canvas[:band.shape[0]] = band[:, :canvas.shape[1]]
    top = band.shape[0]
    for row, height in zip(rows, heights):
        left = 0 if len(row) == 2 else width // 2  # an odd last panel centred
        for tile in row:
            rows_of, columns_of = tile.shape[:2]
            canvas[top + height - rows_of:top + height, left:left + columns_of] = tile[..., :3]
            left += width
        top += height
    return save_png(canvas, path, DPI)


_PANEL = Margins()
"""The margins of a paper panel (its title lines added: :func:`_panel_shell`)."""

_PANEL_SIZE = (6.4, 4.0)
"""A paper panel's size (in)."""


def _band_height(title: str, fontsize: float) -> float:
    """The height (in) of a band holding ``title`` at ``fontsize`` pt (its lines at
    matplotlib's line spacing, 1.2, and 0.06 in of room)."""
    return (plain_text(title).count("\n") + 1) * 1.2 * fontsize / 72.0 + 0.06


def _panel_band(title: str) -> np.ndarray:
    """The run's ``title`` as the top rows of a paper panel: centred over its axes."""
    width = _PANEL_SIZE[0]
    centre = (_PANEL.left + width - _PANEL.right) / 2 / width
    return title_band(plain_text(title), 10.0, width, centre, _band_height(title, 10.0))


def _overview_band(title: str, tile_width: int) -> np.ndarray:
    """The run's ``title`` (12 pt) as the top rows of an overview of tiles ``tile_width``
    pixels wide, two a row."""
    return title_band(plain_text(title), 12.0, 2 * tile_width / DPI, 0.5, _band_height(title, 12.0))


SMALLEST_TITLE_PT = 6.0
"""Smallest font size (pt) a run's title is shrunk to so that it fits its figure's width;
a line still too wide there is shortened with an ellipsis (the whole title is in
summary.json and the scenario)."""

TITLE_SIDE_ROOM = 0.05
"""Room (in) kept free of a title at each side of its figure."""


@lru_cache(maxsize=8)
def title_band(text: str, fontsize: float, width: float, centre: float, height: float) -> np.ndarray:
    """``text`` (shown as written: pass it through :func:`plain_text`) at ``fontsize``
    pt centred at ``centre`` (a fraction of the width) of a white band ``width`` x
    ``height`` in at :data:`DPI`: its pixels (RGB, read-only; drawn once per process).
    A text wider than the band is shown smaller (:data:`SMALLEST_TITLE_PT` at the least),
    then each line still too wide ends in an ellipsis: nothing is cut off at the edges."""
    fig = new_figure(width, height, layout=None, dpi=DPI)
    shown = fig.text(centre, 0.5, text, ha="center", va="center", fontsize=fontsize)
    _fit_width(shown, (width - 2 * TITLE_SIDE_ROOM) * DPI)
    # centred at ``centre`` when it fits there, else as near to it as the edges allow
    half = shown.get_window_extent(fig.canvas.get_renderer()).width / 2 / DPI / width
    side = TITLE_SIDE_ROOM / width
    shown.set_x(min(max(centre, side + half), 1.0 - side - half))
    band = rendered(fig, DPI)[..., :3].copy()
    band.flags.writeable = False
    return band


def _fit_width(text: "Text", room: float) -> None:
    """Make ``text`` (centred) at most ``room`` pixels wide: a smaller font, down to
    :data:`SMALLEST_TITLE_PT`, then its too-wide lines shortened with an ellipsis."""
    renderer = text.figure.canvas.get_renderer()

    def width() -> float:
        return text.get_window_extent(renderer).width

    for _ in range(4):  # glyph widths do not scale exactly with the size: measure again
        measured, size = width(), text.get_fontsize()
        if measured <= room or size <= SMALLEST_TITLE_PT:
            break
        text.set_fontsize(max(SMALLEST_TITLE_PT, math.floor(size * room / measured * 10) / 10))
    if width() <= room:
        return
    lines = text.get_text().split("\n")
    for i, line in enumerate(lines):
        text.set_text(line)
        if width() <= room:
            continue
        keep_low, keep_high = 0, len(line)  # the longest start that fits with the ellipsis
        while keep_low < keep_high:
            keep = (keep_low + keep_high + 1) // 2
            text.set_text(_shortened(line, keep))
            if width() <= room:
                keep_low = keep
            else:
                keep_high = keep - 1
        lines[i] = _shortened(line, keep_low)
    text.set_text("\n".join(lines))


def _shortened(line: str, keep: int) -> str:
    """The first ``keep`` characters of ``line`` and an ellipsis, never ending in the
    backslash of an escaped ``$`` (:func:`plain_text`)."""
    return line[:keep].rstrip().rstrip("\\") + "\u2026"


_SHELLS: dict[tuple, tuple] = {}
"""Figures made ahead by :func:`prepare_shells` (their axes, titles and tick objects, all
that does not depend on the data), each taken by the call that draws that figure."""

_TICKS = 12
"""Tick objects made per axis in a shell (an axis shows up to about 11; more are made when
drawn, as matplotlib does anyway)."""


def prepare_shells(panels: Sequence[Panel], title: str, plot_titles: Sequence[str] = (),
                   time_range: tuple[float, float] | None = None,
                   stop: Callable[[], bool] | None = None) -> None:
    """Make the figures of :func:`paper_panel` for ``panels`` and of :func:`scenario_plot`
    for ``plot_titles`` ahead, up to their data, and the title bands of the panels and the
    overview (the figure process does this while the FMUs run: creating an axes and its
    ticks is a third of drawing a panel); with ``time_range`` (the run's start and stop
    time, s), also their time axis's tick labels and label (:func:`_draw_x_strip`: a
    fifth of a panel); then draws each figure once, empty, s first: the first draw of a
    figure costs more than the next (s: 165 ms CPU without, 100 ms with; the nine
    figures' jobs 0.6 s CPU instead of 0.73, median of 5, for 0.3 s more beforehand).
    ``stop``: asked between these steps; once it says True, the rest is left (the
    figures have been handed over: each job makes what is missing). A call that finds
    no shell or strip makes its own figure, the same way: the files are the same."""
    stop = stop or (lambda: False)
    panels = tuple(panels)
    shells = {("panel", panel, title): _panel_shell(panel, title) for panel in panels}
    shells.update({("plot", plot_title): _plot_shell(plot_title) for plot_title in plot_titles})
    _SHELLS.update(shells)
    if panels and not stop():
        _panel_band(title)
        _overview_band(title, round(_PANEL_SIZE[0] * DPI))
    if time_range is not None:
        if any(panel.x is TIME for panel in panels) and not stop():
            _draw_x_strip(*_panel_figure(title), time_range)
        for plot_title in plot_titles:  # as drawn with one unit (no second y axis)
            if stop():
                return
            fig = new_figure(layout=None, dpi=DPI)
            Margins(title_lines=plain_text(plot_title).count("\n") + 1).apply(fig)
            _draw_x_strip(fig, fig.add_subplot(), time_range)
    for fig, _ in shells.values():
        if stop():
            return
        fig.canvas.draw()


_X_STRIPS: dict[tuple, np.ndarray] = {}
"""Time axes' tick labels and label drawn ahead (:func:`_draw_x_strip`), by
:func:`_x_strip_key`."""


def _x_strip_key(fig: "Figure", ax: "Axes") -> tuple:
    """What a time axis's tick labels and label depend on: the figure's size and
    resolution, the axes' place, the x range and label (and its scale)."""
    return (tuple(fig.get_size_inches()), fig.dpi, ax.get_position().bounds, ax.get_xlim(),
            ax.get_xlabel(), ax.get_xscale())


def _draw_x_strip(fig: "Figure", ax: "Axes", time_range: tuple[float, float]) -> None:
    """Draw ``ax``'s x tick labels and label (:data:`TIME_LABEL`) for lines from
    ``time_range[0]`` to ``time_range[1]`` (matplotlib's margins added, as for the data),
    alone on white, and keep the rows below the axes (:data:`_X_STRIPS`): the same on
    every figure of that size and place, laid onto it by :func:`_rendered_with_x_strip`."""
    ax.plot(list(time_range), [0.0, 0.0])[0].set_visible(False)  # the x range, as data give it
    ax.set_xlabel(TIME_LABEL)
    for spine in ax.spines.values():
        spine.set_visible(False)
    ax.patch.set_visible(False)
    ax.yaxis.set_visible(False)
    ax.tick_params(axis="x", color="none")  # the tick marks: the figure's own
    key = _x_strip_key(fig, ax)
    pixels = rendered(fig, fig.dpi)
    below = math.floor(pixels.shape[0] * (1.0 - ax.get_position().y0))
    strip = pixels[below:, :, :3].copy()
    strip.flags.writeable = False
    _X_STRIPS[key] = strip


def _rendered_with_x_strip(fig: "Figure", ax: "Axes") -> np.ndarray:
    """``fig``'s pixels at :data:`DPI` (:func:`rendered`); when ``ax``'s x tick labels and
    label were drawn ahead for it (:func:`_draw_x_strip`), drawn without them and laid
    over the rows below the axes (dark text on white: the same pixels). Call it once the
    data are drawn (it fixes the axis limits)."""
    strip = _X_STRIPS.get(_x_strip_key(fig, ax)) if fig.dpi == DPI else None
    if strip is None:
        return rendered(fig, DPI)
    ax.xaxis.set_tick_params(labelbottom=False)
    ax.xaxis.label.set_visible(False)
    pixels = rendered(fig, DPI)
    below = pixels[pixels.shape[0] - strip.shape[0]:, :, :3]
    np.minimum(below, strip, out=below)
    return pixels


def _panel_shell(panel: Panel, title: str) -> tuple["Figure", "Axes"]:
    """A paper panel up to its data: the axes under its title, room above for the run's."""
    made = _SHELLS.pop(("panel", panel, title), None)
    if made is not None:
        return made
    fig, ax = _panel_figure(title)
    ax.set_title(panel.title, fontsize=10)
    _make_ticks(ax)
    if panel.y is Role.SWITCHING_FUNCTION:
        _make_inset(ax)  # for the reaching phase (removed if the data show none)
    return fig, ax


def _panel_figure(title: str) -> tuple["Figure", "Axes"]:
    """A paper panel's figure and axes, within its margins (room for two title lines)."""
    fig = new_figure(*_PANEL_SIZE, layout=None, dpi=DPI)
    Margins(title_lines=plain_text(title).count("\n") + 2).apply(fig)
    return fig, fig.add_subplot()


def _plot_shell(title: str) -> tuple["Figure", "Axes"]:
    """A :func:`scenario_plot` up to its data: a figure with one axes (its margins are set
    once its units say whether it has a second y axis)."""
    made = _SHELLS.pop(("plot", title), None)
    if made is not None:
        return made
    fig = new_figure(layout=None, dpi=DPI)
    ax = fig.add_subplot()
    _make_ticks(ax)
    return fig, ax


def _make_ticks(ax: "Axes") -> None:
    ax.xaxis.get_major_ticks(_TICKS)
    ax.yaxis.get_major_ticks(_TICKS)


def _pin_title(ax: "Axes", fontsize: float | str, *twins: "Axes") -> None:
    """The title at the top of the axes (y = 1), as matplotlib places it there, without its
    automatic placement, which measures the y tick labels again at each draw (a seventh
    of a panel's time); left automatic when the y axis (or that of a twin sharing its x
    axis) shows an offset or a scale (``1e-9``, ``+1e3``), above which matplotlib lifts the
    title. Call it once the data are drawn (it fixes the axis limits)."""
    for axes in (ax, *twins):
        formatter = axes.yaxis.get_major_formatter()
        if hasattr(formatter, "set_locs") and hasattr(formatter, "get_offset"):
            formatter.set_locs(axes.yaxis.get_majorticklocs())
            if formatter.get_offset():
                return
    ax.set_title(ax.get_title(), fontsize=fontsize, y=1.0)


def warm_up() -> None:
    """Draw a small figure with every kind of text the run's figures have (tick labels,
    titles, a legend, the symmetric-log axis's mathtext) into memory: matplotlib's fonts,
    glyph caches and mathtext parser are then ready (a figure process does this while the
    FMUs run)."""
    fig = new_figure(2.0, 1.5, layout=None)
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], [-1.0, 1.0], label="x")
    ax.set_title("warm-up [s]\n0123456789", fontsize=10)
    ax.legend(fontsize=8)
    inset = ax.inset_axes([0.5, 0.5, 0.4, 0.4])
    inset.plot([0.0, 1.0], [-0.1, 0.01])
    _symlog(inset, 1e-3, 0.1)
    inset.set_title("µ", fontsize=6)
    fig.suptitle("w")
    png_bytes(rendered(fig, DPI), DPI)


def _draw(ax: "Axes", signals: RoleSignals, panel: Panel, detail: bool = False) -> None:
    """One panel; ``detail``: the reference and settling time on x, the reaching phase of
    s in an inset."""
    x = signals.time if panel.x is None else signals[panel.x]
    y = signals[panel.y]
    ax.plot(drawable(x * panel.x_scale), drawable(y * panel.y_scale), label=panel.y_label.split(" [")[0])
    ax.set_xlabel(panel.x_label)
    ax.set_ylabel(panel.y_label)
    ax.grid(True, alpha=0.3)
    if not detail or not np.all(np.isfinite(y)):  # no settling or reaching marks from nan, inf
        return
    if panel.y is Role.POSITION and Role.REFERENCE in signals and np.all(np.isfinite(signals[Role.REFERENCE])):
        reference = signals[Role.REFERENCE]
        ax.plot(signals.time, drawable(reference * panel.y_scale), "--", color="0.4", lw=1, label="x_ref")
        settled = settled_at(signals.time, y, reference)
        if settled is not None:
            t_change, settle = settled
            after = f" after the last step at {t_change:g} s" if t_change > signals.time[0] else ""
            ax.axvline(t_change + settle, color="C3", ls=":", lw=1,
                       label=f"settled (1 %) {settle:.3f} s{after}")
        ax.legend(fontsize=8, loc="lower right")
    if panel.y is Role.SWITCHING_FUNCTION:
        end = signals.time.size
        if Role.REFERENCE in signals:  # the reaching phase of the first step only
            later = np.flatnonzero(np.diff(signals[Role.REFERENCE])[1:] != 0.0)
            end = int(later[0]) + 2 if later.size else end
        _reaching_inset(ax, signals.time[:end], y[:end])


def settled_at(time: np.ndarray, x: np.ndarray, reference: np.ndarray) -> tuple[float, float] | None:
    """(time of the reference's last change, settling time after it) in s
    (:func:`~ehss_fmi.metrics.tracking_metrics`); None when x never settles."""
    t_change = last_change(time, reference)[0]
    settle = tracking_metrics(time, x, reference)["settling_time"]
    return (t_change, settle) if math.isfinite(settle) else None


def _symlog(ax: "Axes", band: float, largest: float) -> None:
    """A symmetric-log y axis, linear within ``band``, ticks at 0 and the decades beyond it
    (labelled ``10⁻²``, ``−10⁻¹``: plain text, as matplotlib's mathtext shows them)."""
    ax.set_yscale("symlog", linthresh=band)
    exponents = range(math.ceil(math.log10(band)), math.ceil(math.log10(largest)) + 1)
    ticks = [(-(10.0 ** k), f"\u221210{_superscript(k)}") for k in reversed(exponents)] + [(0.0, "0")] + [
        (10.0 ** k, f"10{_superscript(k)}") for k in exponents]
    ax.set_yticks([tick for tick, _ in ticks], [label for _, label in ticks])


_SUPERSCRIPTS = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079")


def _superscript(exponent: int) -> str:
    """``exponent`` in superscript digits (``-2`` -> ``⁻²``)."""
    return str(exponent).translate(_SUPERSCRIPTS)


def _make_inset(ax: "Axes") -> "Axes":
    """The inset of :func:`_reaching_inset` in ``ax``, with its tick objects."""
    inset = ax.inset_axes([0.42, 0.12, 0.55, 0.6])
    _make_ticks(inset)
    return inset


def _reaching_inset(ax: "Axes", time: np.ndarray, s: np.ndarray) -> None:
    """The reaching phase of s (hidden by the t = 0 spike at full scale) in an inset on a
    symmetric-log axis, with the band of :func:`~ehss_fmi.metrics.reaching_time` shaded and
    the reaching time marked."""
    t_reach = reaching_time(time, s)
    if not math.isfinite(t_reach) or time.size < 3 or not np.any(s):
        return
    band = SETTLING_BAND * (abs(float(s[0])) or float(np.max(np.abs(s))))
    until = min(float(time[-1]), max(4 * t_reach, 20 * float(time[1] - time[0])))
    inside = time <= until
    inset = ax.child_axes[0] if ax.child_axes else _make_inset(ax)  # made ahead: its shell
    inset.plot(time[inside], s[inside])
    _symlog(inset, band, float(np.max(np.abs(s[inside]))))  # linear inside the band
    inset.axhspan(-band, band, color="C2", alpha=0.15, lw=0)
    inset.axvline(t_reach, color="C3", ls=":", lw=1)
    inset.set_title(f"first {until:.3g} s, symmetric log: |s| within {SETTLING_BAND:.0%} of |s(0)| "
                    f"from t_reach = {t_reach:.4f} s", fontsize=6)
    inset.tick_params(labelsize=6)
    inset.grid(True, alpha=0.3)
    _pin_title(inset, 6)
    ax.axvline(t_reach, color="C3", ls=":", lw=1)


_STYLES = ("-", "--", "-.", ":")


def position_comparison(runs: Mapping[str, RoleSignals], differences: Sequence[tuple[str, str, str]],
                        path: Path, title: str, zoom_until: float = ZOOM_UNTIL) -> Path:
    """Positions of several runs (mm) over the whole run and zoomed on ``[0, zoom_until]``
    s with each run's settling time marked, and below them ``differences`` in um: each
    ``(label, run_a, run_b)`` draws x_a - x_b (runs on the same time grid)."""
    fig = new_figure(11, 7.2)
    grid = fig.add_gridspec(2, 2, height_ratios=(3, 2))
    full, zoom, diff = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, :])
    first = next(iter(runs.values()))
    if Role.REFERENCE in first:
        window = first.time <= zoom_until
        full.plot(first.time, first[Role.REFERENCE] * 1e3, color="0.6", lw=1, label="x_ref")
        zoom.plot(first.time[window], first[Role.REFERENCE][window] * 1e3, color="0.6", lw=1)
    for i, (label, signals) in enumerate(runs.items()):
        x = signals[Role.POSITION] * 1e3
        style = dict(ls=_STYLES[i % len(_STYLES)], lw=2.2 - 0.4 * (i % 4), color=f"C{i}")
        full.plot(signals.time, x, label=plain_text(label), **style)
        window = signals.time <= zoom_until
        zoom.plot(signals.time[window], x[window], **style)
        settled = settled_at(signals.time, signals[Role.POSITION], signals[Role.REFERENCE]) \
            if Role.REFERENCE in signals else None
        if settled is not None and sum(settled) <= zoom_until:
            settle = sum(settled)
            at = int(np.searchsorted(signals.time, settle))
            zoom.plot([settle], [x[min(at, x.size - 1)]], "o", color=f"C{i}", ms=6,
                      label=f"{plain_text(label)}: settled at {settle:.3f} s")
    full.set_title("position x(t)", fontsize=10)
    zoom.set_title(f"first {zoom_until:g} s, o: settled within 1 % of the step", fontsize=10)
    zoom.legend(fontsize=7, loc="lower right")
    full.legend(fontsize=8, loc="lower right")
    for ax in (full, zoom):
        ax.set_xlabel(TIME_LABEL)
        ax.set_ylabel("x [mm]")
        ax.grid(True, alpha=0.3)
    for i, (label, a, b) in enumerate(differences):
        delta = (runs[a][Role.POSITION] - runs[b][Role.POSITION]) * 1e6
        peak = float(np.max(np.abs(delta)))
        window = runs[a].time <= zoom_until
        diff.plot(runs[a].time[window], delta[window], color=f"C{i + len(runs)}", lw=1.5,
                  label=f"{plain_text(label)} (largest |difference| = {peak:.3g} {MICRO}m)")
    diff.axhline(0.0, color="0.5", lw=0.6)
    diff.set_xlabel(TIME_LABEL)
    diff.set_ylabel(f"difference [{MICRO}m]")
    diff.set_title(f"difference between the positions, first {zoom_until:g} s "
                   "(the largest over the whole run in the legend)", fontsize=10)
    diff.grid(True, alpha=0.3)
    diff.legend(fontsize=8)
    fig.suptitle(plain_text(title))
    return save_figure(fig, path)


def overlay(runs: Mapping[str, RoleSignals], role: Role, path: Path, title: str,
            y_label: str, y_scale: float = 1.0, *, levels: Mapping[str, float] | None = None) -> Path:
    """One role of several runs against time (in the role's SI unit times ``y_scale``),
    one line per label; ``levels``: horizontal lines (label -> value in the role's SI
    unit), e.g. a controller's largest current."""
    fig = new_figure()
    ax = fig.add_subplot()
    for i, (label, signals) in enumerate(runs.items()):
        ax.plot(signals.time, drawable(signals[role] * y_scale), ls=_STYLES[i % len(_STYLES)],
                label=plain_text(label))
    for j, (label, value) in enumerate((levels or {}).items()):
        ax.axhline(value * y_scale, color="0.3", ls=(0, (1, 2 + j)), lw=1, label=plain_text(label))
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel(y_label)
    ax.set_title(plain_text(title))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


# --------------------------------------------------------------------------- [[plots]]


@dataclass(frozen=True)
class Curve:
    """One variable of a ``[[plots]]`` entry: its result column, description and unit."""

    column: str
    description: str | None = None
    unit: units.UnitDefinition | None = None
    unit_name: str | None = None

    def shown(self) -> Shown:
        """Its legend label (description and name) and display unit."""
        unit, factor, offset = display(self.unit, self.unit_name)
        label = f"{self.description} ({self.column})" if self.description else self.column
        return Shown(plain_text(label), unit, factor, offset)


def scenario_plot(result: np.ndarray, x: Curve | None, ys: Sequence[Curve], path: Path,
                  title: str) -> Path:
    """A plot a scenario asks for in its ``[[plots]]`` table: several variables against
    time (``x`` None) or one variable, each in the display unit of its quantity
    (:data:`DISPLAY_UNITS`); a second unit gets the right-hand axis, more are named in
    the axis labels."""
    fig, ax = _plot_shell(title)
    if x is None:
        xs, x_label = result["time"], TIME_LABEL
    else:
        sx = x.shown()
        xs = np.asarray(result[x.column], dtype=float) * sx.factor + sx.offset
        x_label = axis_label(sx.label, sx.unit)
    groups: dict[str, list[tuple[Curve, Shown]]] = {}
    for curve in ys:
        shown = curve.shown()
        groups.setdefault(shown.unit, []).append((curve, shown))
    axes = [ax] if len(groups) < 2 else [ax, ax.twinx()]
    Margins(title_lines=plain_text(title).count("\n") + 1, twin=len(axes) == 2).apply(fig)
    lines = []
    for i, (unit, members) in enumerate(groups.items()):
        target = axes[min(i, len(axes) - 1)]
        for curve, shown in members:
            values = np.asarray(result[curve.column], dtype=float) * shown.factor + shown.offset
            (line,) = target.plot(drawable(xs), drawable(values), color=f"C{len(lines)}", label=shown.label,
                                  ls=_STYLES[len(lines) % len(_STYLES)])
            lines.append(line)
    names = [", ".join(plain_text(c.column.split(".")[-1]) for c, _ in members) + f" [{unit_text(unit) or '-'}]"
             for unit, members in groups.items()]
    if len(axes) == 1:
        ax.set_ylabel("; ".join(names))
    else:
        ax.set_ylabel(names[0])
        axes[1].set_ylabel("; ".join(names[1:]))
    ax.set_xlabel(x_label)
    ax.set_title(plain_text(title))
    ax.grid(True, alpha=0.3)
    ax.legend(lines, [line.get_label() for line in lines], fontsize=8)
    _pin_title(ax, "large", *axes[1:])  # matplotlib's default title size
    if path.suffix.lower() == ".png":  # the canvas's pixels are saved: the strip laid on them
        _rendered_with_x_strip(fig, ax)
    return save_figure(fig, path)  # another format is drawn whole, its time axis with it
