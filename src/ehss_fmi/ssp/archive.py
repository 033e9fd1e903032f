"""Archive safety: which entries of an untrusted zip are refused, and extraction only
into a given folder."""

from __future__ import annotations

import shutil
import stat
import zipfile
from collections.abc import Sequence
from pathlib import Path, PurePosixPath

from .errors import UnsafeArchiveError
from .schema import PathLike


DEFAULT_MAX_BYTES = 2 * 1024**3
"""Refuse archives whose entries add up to more than this (uncompressed, bytes)."""


def check_entries(archive: PathLike, zf: zipfile.ZipFile, max_bytes: int = DEFAULT_MAX_BYTES) -> list[str]:
    """The entry names of ``zf`` after refusing every unsafe entry; raises :class:`UnsafeArchiveError`."""
    names: list[str] = []
    seen: set[str] = set()
    total = 0
    for info in zf.infolist():
        name = info.filename
        mode = info.external_attr >> 16
        if "\x00" in name or "\\" in name:
            raise UnsafeArchiveError(archive, name, "entry name contains a backslash or NUL")
        if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
            raise UnsafeArchiveError(archive, name, "absolute path")
        parts = PurePosixPath(name).parts
        if ".." in parts:
            raise UnsafeArchiveError(archive, name, "path escapes the extraction folder ('..')")
        if info.create_system == 3 and stat.S_ISLNK(mode):
            raise UnsafeArchiveError(archive, name, "symbolic link entries are refused")
        ftype = stat.S_IFMT(mode)
        if info.create_system == 3 and ftype and ftype not in (stat.S_IFREG, stat.S_IFDIR):
            raise UnsafeArchiveError(archive, name, f"not a regular file (mode {oct(mode)})")
        norm = "/".join(p for p in parts if p not in ("", "."))
        if norm in seen:
            raise UnsafeArchiveError(archive, name, "entry appears twice")
        seen.add(norm)
        total += info.file_size
        if total > max_bytes:
            raise UnsafeArchiveError(archive, name, f"archive expands to more than {max_bytes} bytes")
        names.append(name)
    return names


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
