"""Fixtures for the run/reproduce/CLI tier: the project FMUs built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def project_fmus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the four FMI 2.0 FMUs and the FMI 3.0 ones in fmi3/."""
    from ehss_fmi.fmu.build import build_all
    from ehss_fmi.fmu.build3 import build_fmi3

    folder = tmp_path_factory.mktemp("fmus")
    build_all(folder)
    build_fmi3(folder / "fmi3")
    return folder
