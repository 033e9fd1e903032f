"""Layer 4: the master's optional C kernel (``kernel.c``), built at run time with gcc.

:func:`library` compiles ``kernel.c`` once per source version into the user's cache
(``$XDG_CACHE_HOME/ehss-fmi`` or ``~/.cache/ehss-fmi``, written to a temporary name and
renamed: a concurrent build or a killed one never leaves a half-written library) and
loads it with :class:`ctypes.PyDLL` (the GIL stays held). The header with the scaling
table of the float formatter is generated here from exact integer arithmetic, never
committed. Without a C compiler, on another platform, with ``EHSS_FMI_KERNEL=0`` in the
environment, or when building fails (logged once at debug level), :func:`library`
returns None and the callers keep their Python code, which is the reference: the
kernel's output is byte-identical to it (tests/master/test_kernel.py).

:func:`format_rows` is the CSV text of float64 columns exactly as ``repr`` writes each
value (``0.1``, ``1e-05``, ``-inf``), about ten times faster than ``repr``.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

_LOG = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("kernel.c")
REPR_MAX = 25
"""Most bytes of one formatted value and its separator (``-2.2250738585072014e-308,``)."""

_COMPILE_TIMEOUT_S = 120
_loaded: list[Any] = []  # [library or None] once tried


def scale_header() -> str:
    """``ehss_kernel_scale.h``: for each biased exponent E of a normal double (1..2046),
    ``k = floor(log10(2^(E - 1023))) - 16`` and ``M = floor(T 2^s)`` in [2^127, 2^128) with
    ``T = 2^(E - 1075) 10^-k 2^64``, so that ``m M / 2^s`` is ``m 2^(E - 1075) 10^-k`` with
    64 fraction bits (see kernel.c)."""
    lines = ["typedef struct { unsigned long long hi, lo; int k, s; } EhssScale;",
             "static const EhssScale EHSS_SCALE[2047] = {", "    {0, 0, 0, 0},"]
    for biased in range(1, 2047):
        e = biased - 1075
        top = Fraction(2) ** (e + 52)  # the smallest double of this exponent
        k10 = _floor_log10(top)
        k = k10 - 16
        t = Fraction(2) ** e / Fraction(10) ** k * 2 ** 64
        log2 = t.numerator.bit_length() - t.denominator.bit_length()
        if Fraction(2) ** log2 > t:
            log2 -= 1
        s = 127 - log2
        assert 0 < s < 64, (biased, s)
        m = (t.numerator << s) // t.denominator
        assert 2 ** 127 <= m < 2 ** 128, biased
        lines.append(f"    {{{m >> 64}ull, {m & (2 ** 64 - 1)}ull, {k}, {s}}},")
    lines.append("};")
    return "\n".join(lines) + "\n"


def _floor_log10(x: Fraction) -> int:
    """The largest k with 10^k <= x (x > 0), exactly."""
    k = len(str(x.numerator)) - len(str(x.denominator))
    while Fraction(10) ** k > x:
        k -= 1
    while Fraction(10) ** (k + 1) <= x:
        k += 1
    return k


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ehss-fmi"


def _digest() -> str:
    text = SOURCE.read_bytes() + Path(__file__).read_bytes() + sys.version.encode() + platform.machine().encode()
    return hashlib.sha256(text).hexdigest()[:16]


def build(dest: Path) -> Path:
    """Compile the kernel into the shared library ``dest`` (written to a temporary name in
    its folder, then renamed); raises :class:`OSError` or :class:`subprocess.SubprocessError`."""
    from ..fmu.native.loader import find_c_compiler

    cc = find_c_compiler()
    if not cc:
        raise FileNotFoundError("no C compiler (set CC or install gcc)")
    dest.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    with tempfile.TemporaryDirectory(prefix=".kernel-", dir=dest.parent) as work:
        header = Path(work) / "ehss_kernel_scale.h"
        header.write_text(scale_header())
        out = Path(work) / dest.name
        subprocess.run([*cc, "-shared", "-fPIC", "-O2", "-std=gnu11", "-Wall", "-ffp-contract=off",
                        f"-I{work}", "-o", str(out), str(SOURCE)],
                       check=True, capture_output=True, text=True, timeout=_COMPILE_TIMEOUT_S)
        os.replace(out, dest)
    return dest


def library() -> Any:
    """The loaded kernel, or None (Python fallback): see the module docstring."""
    if _loaded:
        return _loaded[0]
    lib = None
    if os.environ.get("EHSS_FMI_KERNEL", "1") != "0" and sys.platform == "linux":
        path = _cache_dir() / f"kernel-{_digest()}.so"
        try:
            if not path.is_file():
                build(path)
            lib = ctypes.PyDLL(str(path))
            lib.ehss_format_rows.restype = ctypes.c_long
            lib.ehss_format_rows.argtypes = (ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_void_p)
            lib.ehss_repr_fallbacks.restype = ctypes.c_long
        except (OSError, subprocess.SubprocessError, AttributeError) as exc:
            detail = getattr(exc, "stderr", "") or ""
            _LOG.debug("master kernel unavailable (Python fallback): %s %s", exc, detail.strip())
            lib = None
    _loaded.append(lib)
    return lib


class RowFormatter:
    """CSV rows of float64 columns through the kernel, into one buffer reused per chunk."""

    def __init__(self, lib: Any) -> None:
        self._lib = lib
        self._buffer = ctypes.create_string_buffer(0)
        self._pointers = (ctypes.c_void_p * 0)()

    def __call__(self, columns: Sequence[np.ndarray], rows: int) -> str:
        """The text of ``rows`` rows: values of each row separated by ``,``, rows by ``\\n``."""
        arrays = [np.ascontiguousarray(c[:rows], dtype=np.float64) for c in columns]
        need = rows * len(arrays) * REPR_MAX
        if ctypes.sizeof(self._buffer) < need:
            self._buffer = ctypes.create_string_buffer(need)
        if len(self._pointers) != len(arrays):
            self._pointers = (ctypes.c_void_p * len(arrays))()
        for i, a in enumerate(arrays):
            self._pointers[i] = a.ctypes.data
        n = self._lib.ehss_format_rows(self._pointers, len(arrays), rows, self._buffer)
        if n < 0:
            raise MemoryError("formatting a result chunk")
        return ctypes.string_at(self._buffer, n).decode("ascii")


def format_rows(columns: Sequence[np.ndarray], rows: int | None = None) -> str | None:
    """CSV text of float64 ``columns`` (the first ``rows`` values of each; default all), as
    ``repr`` writes each value; None without the kernel."""
    lib = library()
    if lib is None:
        return None
    return RowFormatter(lib)(columns, len(columns[0]) if rows is None else rows)
