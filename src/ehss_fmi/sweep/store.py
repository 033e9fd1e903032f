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
import json
import math
import os
import re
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
    "run_id", "index", "variant", "draw", "seed", "status", "error", "wall_time_s", "worker", "end_time_s")
"""Bookkeeping columns; ``wall_time_s`` is the run's wall time in the worker, s;
``end_time_s`` the simulation time the run ended at, s (the stop time, or earlier when an
FMU asked to terminate; empty for failed runs)."""

END_TIME = "end_time_s"
"""Key of the end time in what a runner returns (next to the metrics), and its column."""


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
    end_time_s: float | None = None
    """Simulation time the run ended at (s), when the runner says."""
    warnings: tuple[str, ...] = ()
    """The distinct warnings the run logged in its worker (at most
    ``execute.RUN_WARNINGS_KEPT``, then one line counting the rest), which the sweep
    shows once each instead of every worker printing them for every run. Not stored."""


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


BOM = "\ufeff"
"""A UTF-8 byte order mark (spreadsheets write one): skipped when reading."""

RUN_ID = re.compile(r"[0-9a-f]{16}")
TEXT_COLUMNS = ("run_id", "variant", "status", "error", "worker")


def complete_length(text: str) -> int:
    """Length of the complete rows at the start of ``text``: up to the last line end that
    is outside a quoted field (a field may hold a newline; a cut after it is a cut row)."""
    end, quoted = 0, False
    for match in re.finditer(r'["\n]', text):
        if match.group() == '"':
            quoted = not quoted  # "" inside a quoted field toggles twice
        elif not quoted:
            end = match.end()
    return end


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
        """All complete rows, decoded (numbers as int/float, empty fields as None) and
        checked (:meth:`check_row`); a row cut short at the end is left out.

        Raises:
            StoreError: not a store of this sweep (columns), or a row that is not one the
                sweep writes (hand-edited or damaged), naming the line, column and value.
        """
        return [row for _, row in self.numbered_rows()]

    def numbered_rows(self) -> list[tuple[int, dict[str, object]]]:
        """:meth:`rows` with the line number (1-based) on which each row starts."""
        if not self.exists():
            return []
        text = self._text(self.path.read_bytes())
        text = text[: complete_length(text)]
        reader = csv.reader(io.StringIO(text))
        header = next(self._records(reader), None)
        if header is None:
            return []
        self._check_header(header)
        out = []
        line = reader.line_num + 1
        for record in self._records(reader):
            if len(record) != len(self.columns):
                raise StoreError(f"{self.path}: line {line}: {len(record)} "
                                 f"fields, expected {len(self.columns)}")
            row: dict[str, object] = {}
            for column, text_value in zip(self.columns, record):
                if column in TEXT_COLUMNS:
                    row[column] = text_value or None
                else:
                    row[column] = _decode(text_value)
            self.check_row(row, line)
            out.append((line, row))
            line = reader.line_num + 1
        return out

    def check_against(self, cases: Sequence[Case]) -> None:
        """Refuse a store holding a row that is not a run of ``cases`` (another spec's
        store, or an edited row): its run id, variant, draw and varied values must be
        those of the case with that id.

        Raises:
            StoreError: naming the line and what differs.
        """
        by_id = {c.run_id: c for c in cases}
        for line, row in self.numbered_rows():
            case = by_id.get(str(row["run_id"]))
            where = f"{self.path}: line {line}"
            if case is None:
                raise StoreError(f"{where}: run {row['run_id']} is not a run of this spec: the "
                                 "store was written by another spec, or the spec lost runs (use "
                                 "another --out)")
            expected = {"variant": case.variant, "draw": case.draw, **dict(case.parameters)}
            for column, value in expected.items():
                if not _same(row[column], value):
                    raise StoreError(f"{where}: {column} = {row[column]!r}, but run {case.run_id} "
                                     f"of this spec has {value!r}: the row was edited, or the store "
                                     "is another spec's (use another --out)")

    def check_row(self, row: Mapping[str, object], line: int) -> None:
        """Refuse a row the sweep would not have written: every field is checked.

        Raises:
            StoreError: naming the line, the column and the value.
        """
        def bad(column: str, reason: str) -> StoreError:
            return StoreError(f"{self.path}: line {line}: {column} = {row.get(column)!r}: {reason}; "
                              "not a row that ehss-fmi sweep writes (was the store edited? fix or "
                              "remove the row, or use another --out)")

        if not isinstance(row["run_id"], str) or not RUN_ID.fullmatch(row["run_id"]):
            raise bad("run_id", "not a run id (16 hex digits)")
        for column in ("index", "seed"):
            if not isinstance(row[column], int) or row[column] < 0:
                raise bad(column, "not an integer >= 0")
        if row["draw"] is not None and (not isinstance(row["draw"], int) or row["draw"] < 0):
            raise bad("draw", "not empty or an integer >= 0")
        if not row["variant"]:
            raise bad("variant", "empty")
        if row["status"] not in (Status.OK.value, Status.FAILED.value):
            raise bad("status", f"not {Status.OK.value!r} or {Status.FAILED.value!r}")
        ok = row["status"] == Status.OK.value
        if ok and row["error"] is not None:
            raise bad("error", "an ok run has no error")
        if not ok and row["error"] is None:
            raise bad("error", "a failed run names its error")
        wall = row["wall_time_s"]
        if wall is not None and (isinstance(wall, str) or not math.isfinite(wall) or wall < 0):
            raise bad("wall_time_s", "not empty or a duration >= 0")
        end = row["end_time_s"]
        if end is not None and (isinstance(end, str) or not math.isfinite(end) or not ok):
            raise bad("end_time_s", "not empty or a finite time of an ok run")
        for metric in self.metrics:
            value = row[metric]
            if not ok and value is not None:
                raise bad(metric, "a failed run has no metrics")
            if value is not None and (isinstance(value, str) or not math.isfinite(value)):
                raise bad(metric, "not empty or a finite number")

    def latest(self) -> dict[str, dict[str, object]]:
        """Rows by run id; a run stored twice (a retried failure) keeps its last row."""
        return {str(row["run_id"]): row for row in self.rows()}

    def completed_ids(self, include_failed: bool = True) -> set[str]:
        """Run ids already stored (ok ones, and failed ones unless excluded)."""
        return {rid for rid, row in self.latest().items()
                if include_failed or row["status"] == Status.OK.value}

    def _text(self, data: bytes) -> str:
        try:
            text = data.decode("utf-8-sig")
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
                text = self._text(data)
                keep = complete_length(text)
                expected = ",".join(self.columns)
                if keep == 0 and expected.startswith(text.lstrip(BOM)):  # header cut short
                    raw.seek(0)
                    raw.truncate()
                else:
                    self._check_header(next(self._records(csv.reader(io.StringIO(text[:keep]))), []))
                    if keep < len(text):  # drop exactly the row cut short
                        raw.truncate(len(data) - len(text[keep:].encode("utf-8")))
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
               result.wall_time_s, result.worker, result.end_time_s]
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


def _same(stored: object, value: object) -> bool:
    """Whether a decoded store value is the spec's value (numbers by value)."""
    if isinstance(value, bool) or isinstance(stored, bool):
        return str(stored) == _encode(value)
    if isinstance(value, (int, float)) and isinstance(stored, (int, float)):
        return float(stored) == float(value)
    if value is None or stored is None:
        return value is None and stored is None
    return str(stored) == _encode(value)


IDENTITY_NAME = "store.json"
"""Beside ``results.csv``: which spec (its :func:`~ehss_fmi.sweep.cases.definition_hash`)
the store belongs to."""
IDENTITY_KIND = "ehss-fmi sweep store"


def read_identity(folder: str | Path) -> dict | None:
    """The identity record of the store in ``folder``, or None when there is none.

    Raises:
        StoreError: a file that is not such a record.
    """
    path = Path(folder) / IDENTITY_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise StoreError(f"{path}: not a store record of ehss-fmi sweep ({exc}); use another "
                         "--out") from None
    if not isinstance(data, dict) or data.get("kind") != IDENTITY_KIND or \
            not isinstance(data.get("definition"), str):
        raise StoreError(f"{path}: not a store record of ehss-fmi sweep; use another --out")
    return data


def identity_record(name: str, definition: str, columns: Sequence[str]) -> str:
    """The JSON text of a store's identity record."""
    return json.dumps({"kind": IDENTITY_KIND, "sweep": name, "definition": definition,
                       "columns": list(columns)}, indent=2, allow_nan=False) + "\n"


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
