"""benchmarks/bytecode.py: the process benchmarks time what an installed copy runs, whose
modules pip compiled at install (this machine sets PYTHONDONTWRITEBYTECODE)."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

_BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bytecode.py"
_spec = importlib.util.spec_from_file_location("ehss_benchmark_bytecode", _BENCH)
bytecode = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bytecode)


def _package(root: Path) -> Path:
    package = root / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("VALUE = 1\n")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "model.py").write_text("def f():\n    return 2\n")
    return package


def test_stale_modules_are_compiled_once_and_a_changed_one_again(tmp_path):
    package = _package(tmp_path)
    assert bytecode.compile_package(package) == f"bytecode: compiled 3 module(s) of {package}, as pip install does"
    for source in package.rglob("*.py"):
        assert Path(importlib.util.cache_from_source(str(source))).is_file(), source
    assert bytecode.compile_package(package) == f"bytecode: {package} is compiled"
    model = package / "sub" / "model.py"
    cached = Path(importlib.util.cache_from_source(str(model)))
    later = cached.stat().st_mtime + 10
    model.write_text("def f():\n    return 3\n")
    os.utime(model, (later, later))  # newer than its pyc, as an edit is
    assert bytecode.compile_package(package) == f"bytecode: compiled 1 module(s) of {package}, as pip install does"


def test_a_module_that_cannot_be_compiled_is_named(tmp_path):
    package = _package(tmp_path)
    broken = package / "broken.py"
    broken.write_text("def (:\n")  # a syntax error: no pyc can be written for it
    message = bytecode.compile_package(package)
    assert message.startswith(f"bytecode: 1 module(s) of {package} could not be compiled (e.g. {broken})"), message
