"""Archive safety: which entries of an untrusted zip are refused, and extraction only
into a given folder."""

from __future__ import annotations

import shutil
import zipfile
from collections.abc import Sequence
from pathlib import Path

from ..archive_limits import ArchiveLimitError, Limits, check_zip
from .errors import UnsafeArchiveError
from .schema import PathLike


DEFAULT_MAX_BYTES = 2 * 1024**3
"""Refuse archives whose entries add up to more than this (uncompressed, bytes)."""


def check_entries(archive: PathLike, zf: zipfile.ZipFile, max_bytes: int = DEFAULT_MAX_BYTES) -> list[str]:
    """The entry names of ``zf`` after refusing every unsafe entry (the rules and the
    uncompressed size limits of :mod:`ehss_fmi.archive_limits`, FMUs in the archive
    counted by their own content); raises :class:`UnsafeArchiveError`."""
    limits = Limits.from_env()
    if max_bytes != DEFAULT_MAX_BYTES:  # an explicit limit of the caller
        limits = Limits(entry=min(limits.entry, max_bytes), total=max_bytes)
    try:
        check_zip(archive, zf, limits, nested=True)
    except ArchiveLimitError as exc:
        raise UnsafeArchiveError(archive, exc.entry, exc.reason) from exc
    return list(dict.fromkeys(info.filename for info in zf.infolist()))  # identical repeats once


def _extract(archive: Path, zf: zipfile.ZipFile, names: Sequence[str], dest: Path) -> None:
    root = dest.resolve()
    for name in names:
        target = (root / name).resolve()
        if target != root and root not in target.parents:  # belt and braces after check_entries
            raise UnsafeArchiveError(archive, name, "path escapes the extraction folder")
        if name.endswith("/"):
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        with zf.open(name) as src, open(target, "xb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
