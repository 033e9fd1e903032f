"""Fixtures for the FMU tests: the four FMUs built once per session from the sources."""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import pytest

from ehss_fmi.fmu.build import Model, build_all
from fmu_harness import Extracted


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fmus")


@pytest.fixture(scope="session")
def fmus(fmu_dir) -> Dict[Model, Path]:
    """Model -> FMU file (built with the default options, validated)."""
    return build_all(fmu_dir)


@pytest.fixture(scope="session")
def extracted(fmus) -> Dict[Model, Extracted]:
    """Model -> extracted FMU with its model description."""
    return {m: Extracted.of(p) for m, p in fmus.items()}
