"""Fixtures for the interoperability tests: the project's FMUs built once, scenarios."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from interop_helpers import scenario_copy  # noqa: E402

STOP = 0.05  # 500 communication steps of 1e-4 s


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """The four FMI 2.0 FMUs, built by the project's builder (no native loader)."""
    from ehss_fmi.fmu.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture(scope="session")
def scenario_dir(tmp_path_factory, fmu_dir) -> Path:
    out = tmp_path_factory.mktemp("scenarios")
    for name in ("paper_step_200kg", "paper_step_75kg", "paper_step_200kg_pid", "paper_piecewise_200kg"):
        scenario_copy(name, fmu_dir, out)
    return out


@pytest.fixture(scope="session")
def step_scenario(scenario_dir):
    """paper_step_200kg shortened to STOP s (SMC, Jacobi, 1e-4 s)."""
    from ehss_fmi.scenario import load_scenario

    return load_scenario(scenario_dir / "paper_step_200kg.toml").with_experiment(stop=STOP)


@pytest.fixture(scope="session")
def step_ssp(tmp_path_factory, step_scenario) -> Path:
    from ehss_fmi.ssp import export_ssp

    return export_ssp(step_scenario, tmp_path_factory.mktemp("ssp") / "paper_step_200kg.ssp", build=False)
