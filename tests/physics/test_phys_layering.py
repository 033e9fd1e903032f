"""Layer 1 contract (docs/architecture.md): the physics core is pure standard library.

Every FMU bundles ``physics/`` under its own package name, so the core must import
nothing outside the standard library and only relative modules inside the package.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import ehss_fmi.physics

PHYSICS_DIR = Path(ehss_fmi.physics.__file__).parent
SOURCES = sorted(PHYSICS_DIR.glob("*.py"))
MODULES = [f"ehss_fmi.physics.{path.stem}" for path in SOURCES if path.stem != "__init__"]
FORBIDDEN = ("numpy", "scipy", "fmpy", "pythonfmu", "pythonfmu3")


def test_physics_sources_found():
    # Guards the parametrised tests below against passing vacuously on an empty glob.
    assert {"parameters", "plant", "smc", "pid", "reference"} <= {p.stem for p in SOURCES}


def test_importing_physics_loads_no_third_party_module():
    code = (
        "import importlib, json, sys\n"
        f"for name in {MODULES!r}: importlib.import_module(name)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})))\n"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PHYSICS_DIR.parent.parent) + os.pathsep + env.get("PYTHONPATH", "")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env=env, check=True, timeout=60)
    assert json.loads(result.stdout) == []


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_every_import_is_stdlib_or_relative(path):
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    offending = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            tops = [alias.name.split(".")[0] for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level > 0:  # relative: inside the physics package
                continue
            tops = [node.module.split(".")[0]]
        else:
            continue
        offending += [f"line {node.lineno}: {t}" for t in tops if t not in sys.stdlib_module_names]
    assert offending == []


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_no_absolute_import_of_the_project(path):
    # A bundled copy lives under another package name: "import ehss_fmi..." would
    # silently pick up the installed project instead of the FMU's own copy.
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0:
            assert node.module.split(".")[0] != "ehss_fmi", f"line {node.lineno}"
        if isinstance(node, ast.Import):
            assert all(a.name.split(".")[0] != "ehss_fmi" for a in node.names), f"line {node.lineno}"
