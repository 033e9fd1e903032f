"""Notes: expected situations worth one line, not warnings (layer 0, stdlib only).

A note is a logging record at INFO level carrying ``extra=NOTE`` (e.g. "built the
missing project FMUs", "unconnected input keeps its start value"). The command line
shows each distinct note once, as ``ehss-fmi: note: ...`` (:class:`NoteFilter`), and
no other INFO record; warnings stay for what may be wrong. Library users see notes only
if they enable INFO logging for ``ehss_fmi``.
"""

from __future__ import annotations

import logging

NOTE = {"note": True}
"""``extra=`` of a logging record that is a note."""


def is_note(record: logging.LogRecord) -> bool:
    """True for a record logged with ``extra=NOTE``."""
    return bool(getattr(record, "note", False))


class NoteFilter(logging.Filter):
    """Handler filter: INFO and lower pass only as notes, each distinct note once; the
    level name of a note becomes ``note``."""

    def __init__(self) -> None:
        super().__init__()
        self._seen: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.WARNING:
            return True
        if not is_note(record):
            return False
        text = record.getMessage()
        if text in self._seen:
            return False
        self._seen.add(text)
        record.levelname = "note"
        return True


__all__ = ["NOTE", "NoteFilter", "is_note"]
