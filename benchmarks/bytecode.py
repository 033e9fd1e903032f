"""The package's bytecode, as an installed ehss-fmi has it, before whole processes are timed.

``pip install ehss-fmi`` (a wheel) compiles every module to ``__pycache__`` at install, so
a user's ``ehss-fmi run`` only reads bytecode. A source checkout run with
``PYTHONDONTWRITEBYTECODE`` set (as this project's development machine is) never writes
any: every process would then compile the package's ~75 modules again, about 0.1 s that
no installed copy spends. The process benchmarks call :func:`compile_package` first so
that they time what a user runs.
"""

from __future__ import annotations

import compileall
import importlib.util
from pathlib import Path


def _current(source: Path) -> bool:
    """Whether the pyc of ``source`` is the one the import system takes: this Python's
    magic number, and (timestamp-based pyc) the source's mtime and size in its header."""
    try:
        header = Path(importlib.util.cache_from_source(str(source))).read_bytes()[:16]
    except OSError:
        return False
    if len(header) < 16 or header[:4] != importlib.util.MAGIC_NUMBER:
        return False
    if int.from_bytes(header[4:8], "little") != 0:  # hash-based (pip writes timestamp ones): taken as current
        return True
    stat = source.stat()
    return header[8:16] == ((int(stat.st_mtime) & 0xFFFFFFFF).to_bytes(4, "little")
                            + (stat.st_size & 0xFFFFFFFF).to_bytes(4, "little"))


def _stale(package: Path) -> list[Path]:
    """The modules of ``package`` without current bytecode."""
    return [source for source in sorted(package.rglob("*.py")) if not _current(source)]


def compile_package(package: Path) -> str:
    """Compile the modules of ``package`` (a folder) that lack current bytecode; a line
    saying what was done, for the benchmark's output."""
    stale = _stale(package)
    if not stale:
        return f"bytecode: {package} is compiled"
    compileall.compile_dir(str(package), quiet=1)
    left = _stale(package)
    if left:
        return (f"bytecode: {len(left)} module(s) of {package} could not be compiled (e.g. "
                f"{left[0]}): the processes compile them each time, slower than an installed copy")
    return f"bytecode: compiled {len(stale)} module(s) of {package}, as pip install does"
