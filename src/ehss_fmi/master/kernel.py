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
import math
import os
import platform
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import supervision
from .errors import TerminationRequested

if TYPE_CHECKING:
    from fractions import Fraction

_LOG = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("kernel.c")
REPR_MAX = 25
"""Most bytes of one formatted value and its separator (``-2.2250738585072014e-308,``)."""

_COMPILE_TIMEOUT_S = 120
_loaded: list[Any] = []  # [library or None] once tried
_loop: list[tuple[Any, Any]] = []  # [(library, its ehss_run without the GIL)]


def scale_header() -> str:
    """``ehss_kernel_scale.h``: for each biased exponent E of a normal double (1..2046),
    ``k = floor(log10(2^(E - 1023))) - 16`` and ``M = floor(T 2^s)`` in [2^127, 2^128) with
    ``T = 2^(E - 1075) 10^-k 2^64``, so that ``m M / 2^s`` is ``m 2^(E - 1075) 10^-k`` with
    64 fraction bits (see kernel.c)."""
    from fractions import Fraction  # here: only a build writes the header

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
    from fractions import Fraction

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


def untrusted_reason(path: Path) -> str | None:
    """Why the cached library ``path`` must not be loaded, or None: loading a shared
    library runs its code, and its name is predictable from the published source, so the
    file and its folder must be this user's and writable by nobody else, and the file a
    regular file (not a symbolic link someone could point elsewhere)."""
    import stat

    uid = os.geteuid()
    for item, what in ((path.parent, "folder"), (path, "file")):
        try:
            info = os.lstat(item)
        except FileNotFoundError:
            return None if item == path else f"its {what} {item} does not exist"
        if item == path and not stat.S_ISREG(info.st_mode):
            return f"{item} is not a regular file"
        if info.st_uid != uid:
            return f"its {what} {item} belongs to uid {info.st_uid}, not to this user ({uid})"
        if info.st_mode & 0o022:
            return f"its {what} {item} is writable by others (mode {stat.S_IMODE(info.st_mode):o})"
    return None


def library() -> Any:
    """The loaded kernel, or None (Python fallback): see the module docstring. A cached
    library that someone else could have written (:func:`untrusted_reason`) is not loaded:
    one warning, and the Python loop, whose results are the same."""
    if _loaded:
        return _loaded[0]
    lib = None
    if os.environ.get("EHSS_FMI_KERNEL", "1") != "0" and sys.platform == "linux":
        path = _cache_dir() / f"kernel-{_digest()}.so"
        try:
            if not path.is_file() and not path.is_symlink():
                build(path)
            reason = untrusted_reason(path)
            if reason is not None:
                _LOG.warning("master kernel %s not loaded (the Python loop runs instead, with the "
                             "same results): %s; remove it or set EHSS_FMI_KERNEL=0", path, reason)
                _loaded.append(None)
                return None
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


# --------------------------------------------------------------------------- the fixed-step loop

SEGMENT_STEPS = 1024
"""Most steps the kernel runs before Python looks at interrupts, warnings and observers."""

_KINDS = {"copy": 3, "affine": 4}  # EHSS_COPY, EHSS_AFFINE (the FMI calls: NativeKind)
TERMINATE = 100
"""``EHSS_TERMINATE``: the kernel stopped because fmi3DoStep set terminateSimulation."""


class _Op(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int), ("size", ctypes.c_int), ("function", ctypes.c_void_p),
                ("component", ctypes.c_void_p), ("refs", ctypes.c_void_p), ("n_refs", ctypes.c_size_t),
                ("values", ctypes.c_void_p), ("n_values", ctypes.c_size_t), ("step", ctypes.c_double),
                ("last_from", ctypes.c_double), ("stop", ctypes.c_double), ("origin", ctypes.c_double), ("scale", ctypes.c_double), ("offset", ctypes.c_double), ("target", ctypes.c_void_p),
                ("source", ctypes.c_void_p), ("site", ctypes.c_int), ("flags", ctypes.c_void_p * 4)]


class _Record(ctypes.Structure):
    _fields_ = [("time", ctypes.c_void_p), ("row", ctypes.c_long), ("chunk", ctypes.c_long),
                ("every", ctypes.c_long), ("last", ctypes.c_long), ("n", ctypes.c_long),
                ("column", ctypes.c_void_p), ("source", ctypes.c_void_p), ("size", ctypes.c_void_p)]


class _Result(ctypes.Structure):
    _fields_ = [("steps", ctypes.c_long), ("status", ctypes.c_int), ("op", ctypes.c_int),
                ("time", ctypes.c_double), ("n_warnings", ctypes.c_long), ("capacity", ctypes.c_long),
                ("warning_op", ctypes.c_void_p), ("warning_time", ctypes.c_void_p)]


def _loop_function() -> Any:
    """``ehss_run`` of the kernel, called without the GIL (FMUs written in Python take it)."""
    lib = library()
    if lib is None:
        return None
    if not _loop or _loop[0][0] is not lib:
        run = ctypes.CDLL(lib._name).ehss_run
        run.restype = None
        _loop[:] = [(lib, run)]
    return _loop[0][1]


class NativeLoop:
    """The fixed-step loop of :meth:`Execution._run_fixed` in C, for plans whose every
    operation is described as data (``op.native``: :class:`~ehss_fmi.master.fmi.NativeCall`
    and :class:`~ehss_fmi.master.schedule.ElementCopy`; FMI calls through FMPy's raw
    functions, FMI 3.0 steps without event mode or early return, numeric feeds without
    type conversion), at most one recorder whose values copy byte for byte and other
    observers that act only at known points (``next_call``).
    The same calls in the same order on the same buffers as the Python loop: the results
    are bit-identical (tests/run/test_speed_paths.py). Statuses go through each instance's
    policy: warnings are logged after the segment, a failure raises the instance's
    exception for the failing call. Interrupts are honoured between segments of at most
    :data:`SEGMENT_STEPS` steps."""

    def __init__(self, run: Any, calls: list[Any], offsets: tuple[list[int], list[int], int, int],
                 recorder: Any, record: tuple | None, sparse: list[Any], experiment: Any, phases: int) -> None:
        self._run, self._calls, self._recorder, self._sparse = run, calls, recorder, sparse
        self._experiment, self._phases = experiment, phases
        self._ops = (_Op * max(1, len(calls)))()
        for i, call in enumerate(calls):
            op = self._ops[i]
            if hasattr(call, "instance"):  # an FMI call
                op.kind, op.function, op.component = int(call.kind), call.function, call.component or None
                op.refs, op.n_refs, op.values, op.n_values = call.refs or None, call.n_refs, call.values or None, call.n_values
                op.step, op.last_from, op.stop, op.origin = call.step, call.last_from, call.stop, call.origin
                for k, address in enumerate(call.flags):
                    op.flags[k] = address
                op.site = supervision.label(call.instance.name, call.name)
            else:
                op.kind, op.size = _KINDS["affine" if call.affine else "copy"], call.size
                op.target, op.source, op.scale, op.offset = call.target, call.source, call.scale, call.offset
        steps, exchanges, self._final_lo, self._final_hi = offsets
        self._step_offsets = (ctypes.c_int * len(steps))(*steps)
        self._exchange_offsets = (ctypes.c_int * len(exchanges))(*exchanges)
        self._record = None
        if record is not None:
            time_column, copies, row, chunk, every, last = record
            n = len(copies)
            self._columns = (ctypes.c_void_p * max(1, n))(*[c[0] for c in copies])
            self._sources = (ctypes.c_void_p * max(1, n))(*[c[1] for c in copies])
            self._sizes = (ctypes.c_long * max(1, n))(*[c[2] for c in copies])
            self._record = _Record(time_column, row, chunk, every, last, n, ctypes.addressof(self._columns),
                                   ctypes.addressof(self._sources), ctypes.addressof(self._sizes))
        capacity = len(calls) + 64  # at least the calls of any one step
        self._warning_op = (ctypes.c_int * capacity)()
        self._warning_time = (ctypes.c_double * capacity)()
        self._result = _Result(0, 0, 0, 0.0, 0, capacity, ctypes.addressof(self._warning_op),
                               ctypes.addressof(self._warning_time))
        self._stepping = {c.instance for c in calls if getattr(c, "name", "").endswith("DoStep")}
        self.steps = 0
        """Steps completed (the step that failed, after a failure)."""

    @classmethod
    def of(cls, plans: Any, observers: Sequence[Any], experiment: Any) -> NativeLoop | None:
        """The kernel's loop for these plans and observers, or None (the Python loop)."""
        run = _loop_function()
        if run is None:
            return None
        calls: list[Any] = []

        def add(ops: Sequence[Any]) -> int | None:
            for op in ops:
                native = getattr(op, "native", None)
                if native is None:
                    return None
                calls.extend(native)
            return len(calls)

        steps = [0]
        for ops in plans.steps:
            end = add(ops)
            if end is None:
                return None
            steps.append(end)
        exchanges = [len(calls)]
        for ops in plans.exchanges:
            end = add(ops)
            if end is None:
                return None
            exchanges.append(end)
        final_lo = len(calls)
        final_hi = add(plans.final_exchange or plans.full_exchange)
        if final_hi is None or len(calls) > 1_000_000:
            return None
        recorder, record, sparse = None, None, []
        for obs in observers:
            native_record = getattr(obs, "native_record", None)
            if native_record is not None and recorder is None:
                record = native_record()
                if record is None:
                    return None
                recorder = obs
            elif callable(getattr(obs, "next_call", None)):
                sparse.append(obs)
            else:
                return None
        return cls(run, calls, (steps, exchanges, final_lo, final_hi), recorder, record, sparse, experiment,
                   plans.phases)

    def run(self, interrupts: Any) -> None:
        """Run every step (``interrupts``: :mod:`ehss_fmi.interrupts`); :attr:`steps` says how
        far it got when an exception (the failing call's, or an interrupt) leaves."""
        exp = self._experiment
        t0, h, total = exp.start, exp.step, exp.steps
        res, rec = self._result, self._record
        rec_ref = ctypes.byref(rec) if rec is not None else None
        crumb = library().ehss_breadcrumb  # where the supervisor reads the call under way
        crumb.restype, crumb.argtypes = None, (ctypes.c_void_p, ctypes.c_void_p)
        crumb(*supervision.addresses())
        n = 0
        while n < total:
            end = min(total, n + SEGMENT_STEPS, *(obs.next_call(n) for obs in self._sparse))
            self._run(self._ops, self._step_offsets, self._exchange_offsets, self._phases, self._final_lo,
                      self._final_hi, ctypes.c_long(total), ctypes.c_double(t0), ctypes.c_double(h),
                      ctypes.c_double(exp.stop), ctypes.c_long(n), ctypes.c_long(end), rec_ref, ctypes.byref(res))
            n = self.steps = res.steps
            for k in range(res.n_warnings):
                call = self._calls[self._warning_op[k]]
                call.instance._warned(call.name, self._warning_time[k])
            if rec is not None:
                rec.row = self._recorder.native_rows(rec.row)
            if n:
                for instance in self._stepping:  # as the Python closures set it: the last step's start
                    instance.time = t0 + (n - 1 if res.status == 0 else n) * h
            if res.status == TERMINATE:  # fmi3DoStep asked to end the run (as its closure raises it)
                call = self._calls[res.op]
                stop = None if call.stop == math.inf else call.stop
                raise TerminationRequested(call.instance.name, call.instance.step_end(res.time, call.step, stop, call.origin))
            if res.status:
                call = self._calls[res.op]
                raise call.instance._fail(call.name, res.status, res.time)
            t = t0 + n * h if n < total else exp.stop
            for obs in self._sparse:
                obs.observe(n, t)
            if interrupts.requested():
                raise interrupts.take(t)
