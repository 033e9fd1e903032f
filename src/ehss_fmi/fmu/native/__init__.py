"""Run ehss-fmi's PythonFMU FMUs in native (non-Python) FMI hosts on Linux.

See ``docs/native-hosts.md``. Main entry points:

- :func:`install_native_loader` -- put the loader into an FMU (in place, atomically);
- :func:`install_native_loader_if_possible` -- the same, but only warn without a C compiler;
- :func:`compile_loader` -- compile ``loader.c`` for the current (or a given) Python;
- :func:`describe_python_requirements` -- what an FMU needs on the target (``ehss-fmi info``);
- :func:`loader_is_stale` -- the FMU's loader was built from other loader sources.
"""
from .loader import (
    DEBUG_ENV,
    LIBPYTHON_ENV,
    LOADER_SOURCE,
    REAL_LIBRARY_SUFFIX,
    CompilerNotFoundError,
    NativeLoaderError,
    PythonRuntime,
    UnsupportedPlatformError,
    compile_loader,
    compile_loader_bytes,
    find_c_compiler,
)
from .wrap import (
    MANIFEST_NAME,
    NativeLoaderWarning,
    describe_python_requirements,
    format_python_requirements,
    install_native_loader,
    install_native_loader_if_possible,
    loader_is_stale,
)

__all__ = [
    "DEBUG_ENV",
    "LIBPYTHON_ENV",
    "LOADER_SOURCE",
    "MANIFEST_NAME",
    "REAL_LIBRARY_SUFFIX",
    "CompilerNotFoundError",
    "NativeLoaderError",
    "NativeLoaderWarning",
    "PythonRuntime",
    "UnsupportedPlatformError",
    "compile_loader",
    "compile_loader_bytes",
    "describe_python_requirements",
    "find_c_compiler",
    "format_python_requirements",
    "install_native_loader",
    "install_native_loader_if_possible",
    "loader_is_stale",
]
