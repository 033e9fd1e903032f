"""Session fixtures for scenario tests: the master's mock FMUs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "ehss_scenario_mockbuild", Path(__file__).resolve().parents[1] / "master" / "mockbuild.py"
)
mockbuild = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mockbuild)


@pytest.fixture(scope="session")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Paths of the mock FMUs keyed by model name."""
    return mockbuild.build_all(tmp_path_factory.mktemp("scenario_fmus"))
