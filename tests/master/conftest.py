"""Session fixtures: mock FMUs built once with PythonFMU."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("ehss_master_mockbuild", Path(__file__).with_name("mockbuild.py"))
mockbuild = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mockbuild)


@pytest.fixture(scope="session")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Paths of the mock FMUs keyed by model name."""
    return mockbuild.build_all(tmp_path_factory.mktemp("mock_fmus"))
