"""Helpers of the run/reproduce/CLI tests (imported by name: conftest modules of other
test folders share the module name ``conftest``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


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
