"""Fixtures for the validation tests: every project FMU built once into a temporary
directory laid out as ``ehss-fmi validate`` expects (FMI 2.0 at the top, FMI 3.0 under
``fmi3/``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ehss_fmi.fmu.build import build_all
from ehss_fmi.fmu.build3 import build_fmi3


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("validation_fmus")
    build_all(out)
    build_fmi3(out / "fmi3")
    return out
