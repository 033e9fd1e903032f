"""Layer 4: observers (recording, progress), kept apart from the algorithm.

An observer declares the variables it reads; the execution includes them in
the per-FMU get calls and calls :meth:`Observer.observe` at every
communication point ``t_n`` after the exchange, when all values are
consistent. Observers read values, never write them.
"""

from __future__ import annotations

import enum
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..atomic import atomic_path, file_mode
from . import kernel
from .errors import DefinitionError, MasterError
from .experiment import Experiment, steps_in
from .fmi import FmiType, Kind
from .schedule import Slot, ctypes_view
from .system import VariableRef


@dataclass(frozen=True)
class ObserverBinding:
    """What an observer gets at the start: where each of its variables lives.

    ``slots[ref]`` is a :class:`~ehss_fmi.master.schedule.Slot`: ``store[index : index +
    size]`` holds the values (the value sent for connected inputs, the value read for
    everything else), ``type`` their FMI type, ``shape`` the array shape.
    """

    slots: Mapping[VariableRef, Slot]
    experiment: Experiment


class Observer(Protocol):
    """Interface of every observer."""

    def variables(self) -> tuple[VariableRef, ...]:
        """Variables this observer reads."""

    def start(self, binding: ObserverBinding) -> None:
        """Called once after initialization, before ``observe(0, start)``."""

    def observe(self, n: int, t: float) -> None:
        """Called at communication point ``n`` (time ``t`` in s)."""

    def finish(self, n: int, t: float) -> None:
        """Called once with the last communication point reached."""

    # Optional: ``observe_end(n, t)``, called instead of ``observe`` at the point where an
    # FMU ended the run (a Recorder records it whatever its output interval).


DEFAULT_CHUNK_ROWS = 4096
"""Rows a :class:`Recorder` buffers before it streams them to disk (or keeps them)."""

DEFAULT_MEMORY_LIMIT = 1 << 30
"""Largest result (bytes) a :class:`Recorder` keeps in memory for :attr:`Recorder.result`."""

CSV_BYTES_PER_VALUE = 24
"""Upper estimate of the CSV text of one value (shortest float repr, separator)."""

_OBJECT_BYTES = 64  # memory estimate of one str/bytes value


class ResultFormat(enum.Enum):
    """The file a :class:`Recorder` writes: CSV text (the default) or numpy's ``.npy`` (the
    structured array of :attr:`Recorder.result`, read back by ``numpy.load``; numeric and
    Boolean values only)."""

    CSV = "csv"
    NPY = "npy"

    @property
    def file_name(self) -> str:
        """``results.csv`` / ``results.npy``."""
        return f"results.{self.value}"


class ResultTooLarge(DefinitionError):
    """A recording that would not fit in memory or on disk; refused before the first step."""


class ResultNotInMemory(MasterError):
    """The result was streamed to disk only (larger than the recorder's memory limit)."""


def _size(n: float) -> str:
    """``1000 B``, ``46.9 KiB``, ``224.0 GiB``."""
    if n < 1024:
        return f"{int(n)} B"
    for unit in ("KiB", "MiB", "GiB", "TiB", "PiB"):
        n /= 1024
        if n < 1024 or unit == "PiB":
            break
    return f"{n:.1f} {unit}"


def _interval_hint(seconds: float, step: float) -> float:
    """The smallest output interval (a multiple of ``step``) of at least ``seconds``."""
    return math.ceil(seconds / step * (1 - 1e-12)) * step


def element_names(name: str, shape: tuple[int, ...]) -> list[str]:
    """CSV column names of a variable: ``name`` for scalars, ``name[i]`` / ``name[i,j]``
    (row-major, from 0) for array elements, as FMPy's ``plot_result`` labels them."""
    if not shape:
        return [name]
    return [f"{name}[{','.join(map(str, index))}]" for index in np.ndindex(*shape)]


def _formatter(t: FmiType | None, rows: kernel.RowFormatter | None = None) -> Callable[[Any], list[str]]:
    """Formats one column chunk: shortest round-trip floats (0.03, not 0.029999999999999999),
    integers as integers, booleans as true/false, strings quoted, Binary as hex. Float64
    columns go through the C kernel's ``repr`` when given (``rows``; the same text)."""
    if t is None or (t.kind is Kind.FLOAT and t.bits == 64):
        if rows is not None:
            return lambda column: rows([column], len(column)).split("\n")[:-1]
        return lambda column: list(map(repr, column.tolist()))
    if t.kind is Kind.FLOAT:
        return lambda column: [str(v) for v in column]  # numpy's shortest float32 repr
    if t.kind is Kind.INTEGER:
        return lambda column: list(map(str, column.tolist()))
    if t.kind is Kind.BOOLEAN:
        return lambda column: ["true" if v else "false" for v in column.tolist()]
    if t.kind is Kind.STRING:
        return lambda column: ['"' + str(v).replace('"', '""') + '"' for v in column]
    return lambda column: [bytes(v).hex() for v in column]


def _format_rows(formatters: Sequence[Callable[[Any], list[str]]], columns: Sequence[Any]) -> str:
    """CSV text of a chunk (one line per row)."""
    text = [f(c) for f, c in zip(formatters, columns)]
    return "".join(",".join(row) + "\n" for row in zip(*text))


def _chunk_formatter(types: Sequence[FmiType | None]) -> Callable[[Sequence[Any]], str]:
    """CSV text of a chunk of columns of ``types`` (None: time): the C kernel writes a chunk
    of float64 columns whole, and the float64 columns of a mixed chunk; Python the rest,
    or everything without the kernel (:mod:`ehss_fmi.master.kernel`: the same bytes)."""
    lib = kernel.library()
    rows = kernel.RowFormatter(lib) if lib is not None else None
    if rows is not None and all(t is None or (t.kind is Kind.FLOAT and t.bits == 64) for t in types):
        return lambda columns: rows(columns, len(columns[0]))
    formatters = [_formatter(t, rows) for t in types]
    return lambda columns: _format_rows(formatters, columns)


class Recorder:
    """Stores chosen variables every ``interval`` seconds (a multiple of the step).

    Each variable keeps its FMI type: the result is a numpy structured array with a
    ``time`` column first and one ``component.variable`` field per variable, of the dtype
    FMPy's ``simulate_fmu`` uses (float64, float32, int8 ... uint64, bool; object for
    String and Binary; arrays as sub-array fields of their shape). Inputs that a
    connection drives are recorded as the value sent to the FMU at that point.

    Memory stays bounded: rows are collected in chunks of ``chunk_rows``. With
    ``stream_to`` each full chunk is appended to a temporary CSV file beside that path
    (moved onto it by :meth:`write_csv`, removed by :meth:`discard`); the rows are also
    kept for :attr:`result` while the whole run fits in ``memory_limit`` bytes (None:
    :data:`DEFAULT_MEMORY_LIMIT`). Without
    ``stream_to`` a run whose result would exceed ``memory_limit`` is refused at
    :meth:`start` (:class:`ResultTooLarge`, with the estimate and a hint); so is a stream
    larger than the free space of the target's disk. The final point is always recorded.
    With ``result_format=ResultFormat.NPY`` the stream holds the rows' bytes and
    :meth:`write_result` writes a ``.npy`` file (the header, then those bytes).
    """

    def __init__(self, variables: Sequence[VariableRef | str], interval: float | None = None, *,
                 stream_to: str | Path | None = None, memory_limit: int | None = None,
                 chunk_rows: int = DEFAULT_CHUNK_ROWS, result_format: ResultFormat = ResultFormat.CSV) -> None:
        self._variables = tuple(VariableRef.parse(v) for v in variables)
        self._format_kind = ResultFormat(result_format)
        if len(set(self._variables)) != len(self._variables):
            raise DefinitionError("recorder: a variable is listed twice")
        if interval is not None and not interval > 0:
            raise DefinitionError(f"recorder interval = {interval!r}: must be > 0")
        if chunk_rows < 1:
            raise DefinitionError(f"recorder chunk_rows = {chunk_rows!r}: must be >= 1")
        self._interval = interval
        self._stream_to = Path(stream_to) if stream_to is not None else None
        self._memory_limit = DEFAULT_MEMORY_LIMIT if memory_limit is None else memory_limit
        self._chunk_rows = chunk_rows
        self._fields: list[tuple] = [("time", np.float64)]
        self._names = ["time"] + [str(v) for v in self._variables]
        self._columns: list[Any] = [np.zeros(0)]
        self._copies: tuple = ()
        self._native: list[tuple[int, int, int]] | None = None
        self._chunks: list[list[Any]] = []
        self._kept_rows = 0
        self._row = 0
        self._every = 1
        self._last = 0
        self._keep = True
        self._stream: Any = None
        self._stream_path: Path | None = None
        self._streamed_rows = 0

    def variables(self) -> tuple[VariableRef, ...]:
        return self._variables

    # -- set-up
    def start(self, binding: ObserverBinding) -> None:
        exp = binding.experiment
        self._every = 1 if self._interval is None else steps_in(self._interval, exp.step, "recorder interval")
        self._last = exp.steps
        rows = self._last // self._every + 1 + (1 if self._last % self._every else 0)
        slots = [binding.slots[v] for v in self._variables]
        self._fields = [("time", np.float64)] + [
            (str(v), s.type.dtype, s.shape) if s.shape else (str(v), s.type.dtype) for v, s in zip(self._variables, slots)]
        self._types: list[FmiType | None] = [None] + [s.type for s in slots for _ in range(s.size)]
        self._csv_names = ["time"] + [n for v, s in zip(self._variables, slots) for n in element_names(str(v), s.shape)]
        values = len(self._csv_names)
        if self._format_kind is ResultFormat.NPY:
            for v, s in zip(self._variables, slots):
                if not s.type.numeric:
                    raise DefinitionError(f"recorder: {v} is {s.type.name}: a .npy result holds numbers and "
                                          "booleans only (record it in the CSV format)")
        row_bytes = 8 + sum((_OBJECT_BYTES if not s.type.numeric else s.type.dtype.itemsize) * s.size for s in slots)
        self._check_size(exp, rows, row_bytes, values)
        chunk = max(1, min(self._chunk_rows, rows))
        self._columns = [np.zeros(chunk)]
        copies = []
        views: dict[int, Any] = {}
        native: list[tuple[int, int, int]] | None = []
        for s in slots:
            source = views.setdefault(id(s.store), ctypes_view(s.store))
            for j in range(s.size):
                column = np.zeros(chunk, dtype=s.type.dtype) if s.type.numeric else [None] * chunk
                self._columns.append(column)
                copies.append((ctypes_view(column), source, s.index + j))
                if native is None or not (isinstance(column, np.ndarray) and isinstance(s.store, np.ndarray)):
                    native = None  # a str/bytes value
                    continue
                source_at = s.store.ctypes.data + (s.index + j) * s.store.dtype.itemsize
                if s.store.dtype == column.dtype:
                    native.append((column.ctypes.data, source_at, column.dtype.itemsize))
                elif s.store.dtype == np.int32 and column.dtype == np.bool_:
                    native.append((column.ctypes.data, source_at, -1))  # FMI 2.0 Boolean: a C int
                else:
                    native = None
        self._copies = tuple(copies)
        self._native = native
        self._time = ctypes_view(self._columns[0])
        self._format = _chunk_formatter(self._types)
        self._chunk = chunk
        self._chunks, self._kept_rows, self._row, self._streamed_rows = [], 0, 0, 0
        if self._stream_to is not None:
            self._open_stream()

    def _check_size(self, exp: Experiment, rows: int, row_bytes: int, values: int) -> None:
        memory = rows * row_bytes
        span = exp.stop - exp.start
        self._keep = memory <= self._memory_limit
        if not self._keep and self._stream_to is None:
            hint = _interval_hint(span * row_bytes / max(1, self._memory_limit), exp.step)
            raise ResultTooLarge(
                f"recording {rows} rows of {values} values needs about {_size(memory)} of memory (limit "
                f"{_size(self._memory_limit)}): record at an output interval of at least {hint:.3g} s, fewer "
                "variables, or stream the result to a file")
        if self._stream_to is not None:
            need = rows * values * CSV_BYTES_PER_VALUE
            folder = self._stream_to.parent
            while not folder.exists() and folder != folder.parent:  # not created yet: its disk
                folder = folder.parent
            free = shutil.disk_usage(folder).free
            if need > free:
                hint = _interval_hint(span * values * CSV_BYTES_PER_VALUE / max(1, free), exp.step)
                raise ResultTooLarge(
                    f"{self._stream_to.name}: {rows} rows of {values} values need about {_size(need)} on disk, "
                    f"{_size(free)} free in {folder}: record at an output interval of at least {hint:.3g} s or "
                    "fewer variables")

    def _open_stream(self) -> None:
        assert self._stream_to is not None
        self.discard()
        self._stream_to.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self._stream_to.name}.", suffix=".partial", dir=self._stream_to.parent)
        os.fchmod(fd, file_mode())  # becomes results.csv: the umask's mode, not 0600
        self._stream_path = Path(tmp)
        if self._format_kind is ResultFormat.NPY:
            self._stream = os.fdopen(fd, "wb")  # the rows' bytes; the header comes in write_result
            return
        self._stream = os.fdopen(fd, "w", encoding="utf-8", newline="\n")
        self._stream.write(self._header())

    def _header(self) -> str:
        return ",".join('"' + n.replace('"', '""') + '"' for n in self._csv_names) + "\n"

    # -- hot path
    def observe(self, n: int, t: float) -> None:
        if n % self._every == 0 or n == self._last:
            r = self._row
            self._time[r] = t
            for dst, src, i in self._copies:
                dst[r] = src[i]
            r += 1
            if r == self._chunk:
                self._flush(r)
                r = 0
            self._row = r

    # -- the C kernel's recording (ehss_fmi.master.kernel)
    def native_record(self) -> tuple[int, list[tuple[int, int, int]], int, int, int, int] | None:
        """What the C kernel needs to record rows as :meth:`observe` does: (address of the
        time column, (column, source, bytes; -1: a C int into a bool) per value, current row,
        rows per chunk, output interval in steps, last step); None for str/bytes values."""
        if self._native is None:
            return None
        return self._columns[0].ctypes.data, self._native, self._row, self._chunk, self._every, self._last

    def native_rows(self, row: int) -> int:
        """The kernel filled the chunk up to ``row``: flush a full chunk; the row to go on at."""
        if row == self._chunk:
            self._flush(row)
            row = 0
        self._row = row
        return row

    def observe_end(self, n: int, t: float) -> None:
        """The point where an FMU ended the run (step ``n``, ``t`` in s): always recorded."""
        every, self._every = self._every, 1
        try:
            self.observe(n, t)
        finally:
            self._every = every

    def _flush(self, rows: int) -> None:
        block = [c[:rows].copy() if isinstance(c, np.ndarray) else c[:rows] for c in self._columns]
        if self._stream is not None:
            if self._format_kind is ResultFormat.NPY:
                self._stream.write(self._structured([block]).tobytes())
            else:
                self._stream.write(self._format(block))
            self._streamed_rows += rows
        if self._keep:
            self._chunks.append(block)
            self._kept_rows += rows

    def finish(self, n: int, t: float) -> None:
        """Stream the rows still buffered (the temporary file is then complete)."""
        if self._stream is not None:
            if self._row:
                self._flush(self._row)  # kept too, when in memory
                self._row = 0
            self._stream.close()
            self._stream = None

    # -- results
    @property
    def interval_steps(self) -> int:
        """Output interval in communication steps (valid after start)."""
        return self._every

    @property
    def in_memory(self) -> bool:
        """Whether :attr:`result` is available (the run fits in ``memory_limit``)."""
        return self._keep

    @property
    def rows(self) -> int:
        """Rows recorded so far."""
        return (self._streamed_rows if not self._keep else self._kept_rows) + self._row

    def _blocks(self) -> list[list[Any]]:
        pending = [[c[: self._row] for c in self._columns]] if self._row else []
        return self._chunks + pending

    def empty_result(self) -> np.ndarray:
        """A result with no rows and the dtype of :attr:`result`."""
        return np.zeros(0, dtype=np.dtype(self._fields))

    @property
    def result(self) -> np.ndarray:
        """Recorded rows as a structured array (``time`` first), typed as FMPy types them."""
        if not self._keep:
            raise ResultNotInMemory(
                f"the result ({self.rows} rows) is larger than the recorder's memory limit "
                f"({_size(self._memory_limit)}); it was streamed to {self._stream_to}")
        return self._structured(self._blocks())

    def _structured(self, blocks: list[list[Any]]) -> np.ndarray:
        """``blocks`` of columns as one structured array (the dtype of :attr:`result`)."""
        total = sum(len(b[0]) for b in blocks)
        out = np.zeros(total, dtype=np.dtype(self._fields))
        out["time"] = np.concatenate([b[0] for b in blocks]) if blocks else np.zeros(0)
        k = 1
        for field in self._fields[1:]:
            name, shape = field[0], (field[2] if len(field) > 2 else ())
            size = int(np.prod(shape)) if shape else 1
            parts = []
            for j in range(size):
                pieces = [np.asarray(b[k + j], dtype=out.dtype[name].base) for b in blocks]
                parts.append(np.concatenate(pieces) if pieces else np.zeros(0, out.dtype[name].base))
            if shape:
                out[name] = np.stack(parts, axis=1).reshape((total, *shape)) if total else out[name]
            elif total:
                out[name] = parts[0]
            k += size
        return out

    def write_csv(self, path: str | Path) -> Path:
        """Write the result as CSV atomically (temp file in the same folder, then rename).

        A streamed recording moves its (complete) temporary file onto ``path``. Columns:
        ``time`` then one per value (array elements ``name[i]``); see :func:`_formatter`.
        """
        target = Path(path)
        if self._stream_path is not None and self._format_kind is ResultFormat.CSV:
            self.finish(self._last, 0.0)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self._stream_path, target)
            self._stream_path = None
            return target
        with atomic_path(target) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(self._header())
            for block in self._blocks():
                handle.write(self._format(block))
        return target

    def write_result(self, path: str | Path) -> Path:
        """Write the result in the recorder's :class:`ResultFormat` (:meth:`write_csv` or
        :meth:`write_npy`)."""
        return self.write_npy(path) if self._format_kind is ResultFormat.NPY else self.write_csv(path)

    def write_npy(self, path: str | Path) -> Path:
        """Write the result as a ``.npy`` file atomically: ``numpy.load(path)`` is
        :attr:`result`. A streamed recording is the header followed by its temporary file's
        bytes (copied once into the new file, then renamed onto ``path``)."""
        target = Path(path)
        dtype = np.dtype(self._fields)
        if self._stream_path is not None and self._format_kind is ResultFormat.NPY:
            self.finish(self._last, 0.0)
            header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                      "shape": (self._streamed_rows,)}
            with atomic_path(target) as tmp, open(tmp, "wb") as handle, open(self._stream_path, "rb") as rows:
                np.lib.format.write_array_header_1_0(handle, header)
                shutil.copyfileobj(rows, handle, 1 << 20)
            self.discard()
            return target
        with atomic_path(target) as tmp, open(tmp, "wb") as handle:
            np.save(handle, self.result)
        return target

    def discard(self) -> None:
        """Remove the temporary stream file (a run that failed or is not published)."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        if self._stream_path is not None:
            self._stream_path.unlink(missing_ok=True)
            self._stream_path = None


class ProgressReporter:
    """Calls ``callback(t, fraction)`` about ``updates`` times per run (t in s).

    The CLI wraps a tqdm bar around the callback. ``fraction`` is in [0, 1].
    """

    def __init__(self, callback: Callable[[float, float], None], updates: int = 100) -> None:
        if updates < 1:
            raise DefinitionError(f"updates = {updates!r}: must be >= 1")
        self._callback = callback
        self._updates = updates
        self._every = 1
        self._total = 1

    def variables(self) -> tuple[VariableRef, ...]:
        return ()

    def start(self, binding: ObserverBinding) -> None:
        self._total = binding.experiment.steps
        self._every = max(1, self._total // self._updates)

    def observe(self, n: int, t: float) -> None:
        if n % self._every == 0:
            self._callback(t, n / self._total)

    def next_call(self, n: int) -> int:
        """The next communication point after ``n`` at which :meth:`observe` does anything
        (a loop in C calls it only there)."""
        return (n // self._every + 1) * self._every

    def finish(self, n: int, t: float) -> None:
        if n % self._every != 0:
            self._callback(t, n / self._total)
