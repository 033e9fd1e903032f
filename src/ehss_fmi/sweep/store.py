"""The results store: one CSV row per run, appended and flushed as results arrive.

Columns: the bookkeeping columns of :data:`BOOK_COLUMNS`, then one column per varied
parameter (named ``component.parameter``, SI units), then one per metric. Floats are
written with ``repr`` (exact round trip), an undefined value (``None``, e.g. the
reaching time of a PID run) as an empty field. Every row is one line (error messages
are folded onto one line), so a row cut short by an interruption is recognised and
dropped when the store is reopened.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from .cases import Case
from .errors import StoreError

MAX_ERROR_CHARS = 2000
"""Error messages longer than this are cut (characters)."""


class Status(str, Enum):
    """Outcome of a run."""

    OK = "ok"
    FAILED = "failed"


BOOK_COLUMNS: tuple[str, ...] = (
    "run_id", "index", "variant", "draw", "seed", "status", "error", "wall_time_s", "worker")
"""Bookkeeping columns; ``wall_time_s`` is the run's wall time in the worker, s."""


@dataclass(frozen=True)
class RunResult:
    """What came back for one case.

    Attributes:
        run_id: the case's run id.
        status: ok or failed.
        error: the reason of a failure (one line), or ``None``.
        wall_time_s: wall time of the run in its worker, s (``None`` if the worker died).
        worker: the worker's address, or ``None``.
        metrics: metric name -> value (``None``: undefined); empty for failed runs.
        restart_worker: the run's failure may have left its worker process unusable
            (an FMU error: PythonFMU can leave the interpreter corrupted), so the
            worker should be restarted. Not stored.
    """

    run_id: str
    status: Status
    error: str | None
    wall_time_s: float | None
    worker: str | None
    metrics: Mapping[str, float | int | None]
    restart_worker: bool = False


def one_line(text: str) -> str:
    """Fold a message onto one line and cut it to :data:`MAX_ERROR_CHARS` characters."""
    folded = " | ".join(part.strip() for part in text.splitlines() if part.strip())
    return folded if len(folded) <= MAX_ERROR_CHARS else folded[:MAX_ERROR_CHARS - 3] + "..."


def _encode(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, Enum):
        return str(value.value)
    return str(value)


def _decode(text: str) -> float | int | str | None:
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


class ResultStore:
    """An append-only CSV of run results.

    Args:
        path: the CSV file.
        parameters: names of the varied parameters (columns after the bookkeeping ones).
        metrics: names of the metrics (last columns).
        fsync: also ``os.fsync`` after each row (survives an OS crash, not only an
            interrupted process).
    """

    def __init__(self, path: str | Path, parameters: Sequence[str], metrics: Sequence[str],
                 fsync: bool = True) -> None:
        self.path = Path(path)
        self.parameters = tuple(parameters)
        self.metrics = tuple(metrics)
        self.columns = BOOK_COLUMNS + self.parameters + self.metrics
        self.fsync = fsync
        self._stream: io.TextIOWrapper | None = None
        self._writer = None

    # ------------------------------------------------------------------ reading

    def exists(self) -> bool:
        """Whether the store holds a header (possibly no rows)."""
        return self.path.is_file() and self.path.stat().st_size > 0

    def rows(self) -> list[dict[str, object]]:
        """All complete rows, decoded (numbers as int/float, empty fields as None)."""
        if not self.exists():
            return []
        text = self._text(self.path.read_bytes())
        if not text.endswith("\n"):  # a row cut short by an interruption
            text = text[: text.rfind("\n") + 1]
        reader = csv.reader(io.StringIO(text))
        header = next(reader, None)
        if header is None:
            return []
        self._check_header(header)
        out = []
        for record in self._records(reader):
            if len(record) != len(self.columns):
                raise StoreError(f"{self.path}: line {reader.line_num}: {len(record)} "
                                 f"fields, expected {len(self.columns)}")
            row: dict[str, object] = {}
            for column, text_value in zip(self.columns, record):
                if column in ("run_id", "variant", "status", "error", "worker"):
                    row[column] = text_value or None
                else:
                    row[column] = _decode(text_value)
            out.append(row)
        return out

    def latest(self) -> dict[str, dict[str, object]]:
        """Rows by run id; a run stored twice (a retried failure) keeps its last row."""
        return {str(row["run_id"]): row for row in self.rows()}

    def completed_ids(self, include_failed: bool = True) -> set[str]:
        """Run ids already stored (ok ones, and failed ones unless excluded)."""
        return {rid for rid, row in self.latest().items()
                if include_failed or row["status"] == Status.OK.value}

    def _text(self, data: bytes) -> str:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise StoreError(f"{self.path}: not a results store of ehss-fmi sweep (not UTF-8 "
                             f"text: byte {data[exc.start]:#04x} at offset {exc.start}); "
                             "use another --out") from None
        if "\x00" in text:
            raise StoreError(f"{self.path}: not a results store of ehss-fmi sweep (NUL bytes); "
                             "use another --out")
        return text

    def _records(self, reader: Iterable[list[str]]) -> Iterable[list[str]]:
        try:
            yield from reader
        except csv.Error as exc:
            raise StoreError(f"{self.path}: not a valid CSV results store: {exc}") from None

    def _check_header(self, header: list[str]) -> None:
        if tuple(header) != self.columns:
            shown = header if len(str(header)) <= 400 else str(header)[:400] + "..."
            raise StoreError(
                f"{self.path}: its columns {shown} are not those of this sweep "
                f"{list(self.columns)}; it was written by another spec (use another --out)")

    # ------------------------------------------------------------------ writing

    def open(self) -> ResultStore:
        """Open for appending: write the header of a new store, or check an old one's
        header and drop a trailing incomplete row."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.exists():
            with self.path.open("rb+") as raw:
                data = raw.read()
                header_end = data.find(b"\n")
                text = self._text(data[:header_end] if header_end >= 0 else data)
                expected = ",".join(self.columns)
                if header_end < 0 and expected.startswith(text):  # header cut short
                    raw.seek(0)
                    raw.truncate()
                else:
                    self._check_header(next(self._records(csv.reader([text])), []))
                    if not data.endswith(b"\n"):
                        raw.truncate(data.rfind(b"\n") + 1)
        new = not self.exists()
        self._stream = self.path.open("a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._stream, lineterminator="\n")
        if new:
            self._writer.writerow(self.columns)
            self._flush()
        return self

    def append(self, case: Case, result: RunResult) -> None:
        """Write one row and flush it to disk."""
        if self._writer is None:
            raise StoreError(f"{self.path}: store not open")
        params = dict(case.parameters)
        row = [case.run_id, case.index, case.variant, case.draw, case.seed,
               result.status.value, one_line(result.error) if result.error else None,
               result.wall_time_s, result.worker]
        row += [params.get(name) for name in self.parameters]
        row += [result.metrics.get(name) for name in self.metrics]
        self._writer.writerow([_encode(v) for v in row])
        self._flush()

    def _flush(self) -> None:
        assert self._stream is not None
        self._stream.flush()
        if self.fsync:
            os.fsync(self._stream.fileno())

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None
            self._writer = None

    def __enter__(self) -> ResultStore:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def finite_or_none(values: Mapping[str, object]) -> list[str]:
    """Names of the values that are floats but not finite (nan or +-inf)."""
    return [k for k, v in values.items()
            if isinstance(v, float) and not math.isfinite(v)]


def summarise(rows: Iterable[Mapping[str, object]]) -> dict[str, int]:
    """Counts of ok and failed rows."""
    counts = {Status.OK.value: 0, Status.FAILED.value: 0}
    for row in rows:
        counts[str(row["status"])] = counts.get(str(row["status"]), 0) + 1
    return counts
