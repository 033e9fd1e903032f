"""Suite-wide pytest hooks and fixtures.

The session ends with the normal interpreter shutdown: an abort at exit (once caused by
PythonFMU's library, see docs/fmus.md, "Exit") fails the run. Tests that exercise crashes
run their subject in a subprocess and assert on its exit status.
"""

from __future__ import annotations

import pytest

from cfmus.fixtures import cfmu_kit  # noqa: F401  (the C test FMU kit, tests/cfmus/README.md)


@pytest.fixture
def drawn(monkeypatch):
    """The figures that ``ehss_fmi.figures`` and ``ehss_fmi.sweep.figures`` would write,
    kept by file name instead of saved (a test renders one with ``fig.canvas.draw()``)."""
    from ehss_fmi import figures
    from ehss_fmi.sweep import figures as sweep_figures

    kept: dict[str, object] = {}

    def keep(fig, path, dpi=110):
        kept[path.name] = fig
        return path

    monkeypatch.setattr(figures, "save_figure", keep)
    monkeypatch.setattr(sweep_figures, "save_figure", keep)
    return kept
