"""Fixtures for the run/reproduce/CLI tier: the project FMUs built once per session."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="session")
def project_fmus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the four FMI 2.0 FMUs and the FMI 3.0 ones in fmi3/."""
    from ehss_fmi.fmu.build import build_all
    from ehss_fmi.fmu.build3 import build_fmi3

    folder = tmp_path_factory.mktemp("fmus")
    build_all(folder)
    build_fmi3(folder / "fmi3")
    return folder


def scenario_copy(tmp_path: Path, name: str, fmus: Path, edit=None) -> Path:
    """A shipped scenario with its FMU paths pointing into ``fmus``, optionally edited."""
    text = (SCENARIOS / f"{name}.toml").read_text().replace('"../fmus/', f'"{fmus}/')
    if edit is not None:
        text = edit(text)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``ehss-fmi ARGS`` in a fresh interpreter (PythonFMU errors can corrupt a process)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "ehss_fmi.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=600)
