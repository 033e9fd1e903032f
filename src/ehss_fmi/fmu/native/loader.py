"""Compile the native loader (``loader.c`` + ``pyhost.c``) for the Python that builds the FMUs.

The loader is a small C library that lets a PythonFMU FMU run in a native FMI host
(one without a Python interpreter). It is compiled once per build with the
configuration of the *build* Python baked in (its ``libpython`` path, soname and
executable), see ``pyhost.c`` (the part shared by the front ends) and ``loader.c``
(the FMI 2.0 front end) for the run-time behaviour and ``docs/native-hosts.md`` for
the user-facing description.
"""
from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

LOADER_SOURCE = Path(__file__).with_name("loader.c")
#: The FMI 3.0 front end (pythonfmu3 FMUs).
LOADER3_SOURCE = Path(__file__).with_name("loader3.c")
#: The part of the loader shared by the FMI 2.0 and 3.0 front ends (and its header).
PYHOST_SOURCES = (Path(__file__).with_name("pyhost.c"), Path(__file__).with_name("pyhost.h"))
#: Bumped whenever the loader changes behaviour; recorded in each wrapped FMU.
LOADER_VERSION = 3
#: Suffix appended to the model identifier for the renamed PythonFMU library.
REAL_LIBRARY_SUFFIX = "_pythonfmu.so"
#: ... and for the renamed pythonfmu3 library (FMI 3.0).
REAL_LIBRARY_SUFFIX3 = "_pythonfmu3.so"
#: FMI major version -> (front-end source, suffix of the renamed real library).
FRONT_ENDS = {2: (LOADER_SOURCE, REAL_LIBRARY_SUFFIX), 3: (LOADER3_SOURCE, REAL_LIBRARY_SUFFIX3)}
#: Suffix of the variable table the loader reads next to itself (see wrap.variable_table).
TABLE_SUFFIX = "_variables.txt"
#: Environment variable a user may set on the target machine to force a libpython.
LIBPYTHON_ENV = "EHSS_FMI_LIBPYTHON"
#: Environment variable that makes the loader trace its search on stderr.
DEBUG_ENV = "EHSS_FMI_LOADER_DEBUG"
_COMPILE_TIMEOUT_S = 120


class NativeLoaderError(RuntimeError):
    """The native loader could not be built or installed."""


class CompilerNotFoundError(NativeLoaderError):
    """No C compiler is available on the build machine."""


class UnsupportedPlatformError(NativeLoaderError):
    """The build machine is not Linux x86_64 (the loader targets binaries/linux64)."""


@dataclass(frozen=True)
class PythonRuntime:
    """The CPython runtime an FMU is built for (recorded in the loader).

    ``libpython`` is the absolute path of the shared library (``None`` for a
    statically linked Python, which cannot be loaded into another process), ``soname``
    its ``INSTSONAME`` (``libpython3.11.so.1.0``) and ``executable`` the real (non
    venv) interpreter that belongs to it.
    """

    major: int
    minor: int
    full_version: str
    implementation: str
    shared: bool
    libpython: Optional[str]
    soname: Optional[str]
    executable: Optional[str]

    @property
    def version(self) -> str:
        return f"{self.major}.{self.minor}"

    @classmethod
    def current(cls) -> "PythonRuntime":
        """Describe the running interpreter (for a venv: its base installation)."""
        shared = bool(sysconfig.get_config_var("Py_ENABLE_SHARED"))
        soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
        libdir = sysconfig.get_config_var("LIBDIR")
        libpython: Optional[str] = None
        if shared and soname and libdir:
            candidate = Path(libdir) / str(soname)
            if candidate.exists():
                libpython = str(candidate.resolve())
        if not shared or not (soname and str(soname).endswith((".so", ".so.1.0", ".so.1"))):
            soname = None
        base = getattr(sys, "_base_executable", None) or sys.executable
        executable = os.path.realpath(base) if base else None
        return cls(
            major=sys.version_info.major,
            minor=sys.version_info.minor,
            full_version=platform.python_version(),
            implementation=sys.implementation.name,
            shared=shared,
            libpython=libpython,
            soname=str(soname) if soname else None,
            executable=executable,
        )

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["version"] = self.version
        return d


def find_c_compiler() -> Optional[list[str]]:
    """The C compiler command: ``$CC`` if set, else ``cc``, ``gcc`` or ``clang`` on PATH."""
    cc = os.environ.get("CC", "").strip()
    if cc:
        cmd = shlex.split(cc)
        if shutil.which(cmd[0]):
            return cmd
        return None
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


def _c_string(value: Optional[str]) -> str:
    text = value or ""
    if any(ch in text for ch in '"\\\n\r\0'):
        raise NativeLoaderError(f"path {text!r} cannot be embedded in the loader")
    return f'"{text}"'


def _front_end(fmi_version: int) -> tuple[Path, str]:
    try:
        return FRONT_ENDS[fmi_version]
    except KeyError:
        raise NativeLoaderError(f"no native loader for FMI {fmi_version!r} (one of "
                                f"{', '.join(map(str, FRONT_ENDS))})") from None


def loader_defines(runtime: PythonRuntime, fmi_version: int = 2) -> list[str]:
    """The ``-D`` options that bake ``runtime`` into the loader."""
    real_suffix = _front_end(fmi_version)[1]
    return [
        f"-DEHSS_PY_MAJOR={runtime.major}",
        f"-DEHSS_PY_MINOR={runtime.minor}",
        f"-DEHSS_LIBPYTHON_PATH={_c_string(runtime.libpython)}",
        f"-DEHSS_PYTHON_EXECUTABLE={_c_string(runtime.executable)}",
        f"-DEHSS_REAL_SUFFIX={_c_string(real_suffix)}",
        f"-DEHSS_TABLE_SUFFIX={_c_string(TABLE_SUFFIX)}",
    ]


def check_build_platform() -> None:
    """Raise :class:`UnsupportedPlatformError` unless this is a Linux x86_64 machine."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        raise UnsupportedPlatformError(
            "the native loader is built for binaries/linux64 and needs a Linux x86_64 build "
            f"machine (this is {sys.platform}/{platform.machine()})"
        )


def compile_loader(
    dest: Path,
    *,
    runtime: Optional[PythonRuntime] = None,
    compiler: Optional[Sequence[str]] = None,
    fmi_version: int = 2,
) -> Path:
    """Compile the front end for ``fmi_version`` (``loader.c`` for 2, ``loader3.c`` for 3)
    with ``pyhost.c`` into the shared library ``dest`` and return ``dest``.

    ``runtime`` defaults to :meth:`PythonRuntime.current`, ``compiler`` to
    :func:`find_c_compiler`. Raises :class:`CompilerNotFoundError` when there is no C
    compiler and :class:`NativeLoaderError` when compiling fails.
    """
    check_build_platform()
    runtime = runtime or PythonRuntime.current()
    if runtime.implementation != "cpython":
        raise NativeLoaderError(
            f"the native loader supports CPython only (this is {runtime.implementation})"
        )
    cmd = list(compiler) if compiler else find_c_compiler()
    if not cmd:
        raise CompilerNotFoundError(
            "no C compiler found (set CC or install gcc, e.g. 'apt-get install gcc'); "
            "the native loader for non-Python FMI hosts cannot be built"
        )
    source = _front_end(fmi_version)[0]
    for path in (source, *PYHOST_SOURCES):
        if not path.is_file():
            raise NativeLoaderError(
                f"loader source {path} is missing: the ehss-fmi installation is incomplete "
                "(package data 'ehss_fmi.fmu.native/*.c, *.h' was not installed)"
            )
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    argv = [
        *cmd,
        "-shared",
        "-fPIC",
        "-O2",
        "-std=gnu99",
        "-Wall",
        "-fvisibility=hidden",
        *loader_defines(runtime, fmi_version),
        f"-I{PYHOST_SOURCES[0].parent}",
        "-o",
        str(dest),
        str(source),
        str(PYHOST_SOURCES[0]),
        "-Wl,-Bsymbolic",
        "-Wl,--no-undefined",
        "-ldl",
        "-pthread",
    ]
    try:
        proc = subprocess.run(
            argv, capture_output=True, text=True, timeout=_COMPILE_TIMEOUT_S, check=False
        )
    except FileNotFoundError as exc:
        raise CompilerNotFoundError(f"C compiler {cmd[0]!r} cannot be run: {exc}") from exc
    except subprocess.TimeoutExpired as exc:
        raise NativeLoaderError(
            f"compiling the native loader timed out after {_COMPILE_TIMEOUT_S} s"
        ) from exc
    if proc.returncode != 0:
        raise NativeLoaderError(
            "compiling the native loader failed "
            f"(exit {proc.returncode}): {shlex.join(argv)}\n{proc.stderr.strip()}"
        )
    return dest


def source_digest(fmi_version: int = 2) -> str:
    """SHA-256 of the loader's sources (the front end for ``fmi_version`` and the shared
    part; recorded in each wrapped FMU)."""
    digest = hashlib.sha256()
    for path in (_front_end(fmi_version)[0], *PYHOST_SOURCES):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def compile_loader_bytes(
    *, runtime: Optional[PythonRuntime] = None, compiler: Optional[Sequence[str]] = None,
    fmi_version: int = 2,
) -> bytes:
    """Compile the loader (for ``fmi_version``) in a temporary folder and return the
    library's bytes."""
    with tempfile.TemporaryDirectory(prefix="ehss_loader_") as tmp:
        path = compile_loader(Path(tmp) / "loader.so", runtime=runtime, compiler=compiler,
                              fmi_version=fmi_version)
        return path.read_bytes()
