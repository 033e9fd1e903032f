"""Fixtures of the fault tests: the FMI 2.0 project FMUs, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from faults_helpers import build_fmus


@pytest.fixture(scope="session")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_fmus(tmp_path_factory.mktemp("fault_fmus"))
