"""Fixtures for the FMI 3.0 tests: both FMUs built (and validated) once per session."""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import pytest

from ehss_fmi.fmu.build3 import build_fmi3


@pytest.fixture(scope="session")
def fmi3_fmus(tmp_path_factory) -> Dict[str, Path]:
    """modelIdentifier -> FMU file (validated by the builder)."""
    paths = build_fmi3(tmp_path_factory.mktemp("fmi3"))
    return {p.stem: p for p in paths}


@pytest.fixture(scope="session")
def plant_fmu(fmi3_fmus) -> Path:
    return fmi3_fmus["EhssPlant"]


@pytest.fixture(scope="session")
def closed_loop_fmu(fmi3_fmus) -> Path:
    return fmi3_fmus["EhssClosedLoop"]
