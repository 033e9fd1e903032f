"""Limits on what an archive (an FMU, an SSP with its FMUs) may expand to.

An FMU or SSP archive is checked before anything in it is read or extracted: every
entry's uncompressed size and the total are compared with the limits, the sizes of
FMUs nested in an SSP counted by their own uncompressed content (not the nested file's
compressed size). Extraction (:func:`extract_zip`) refuses unsafe entry names (absolute,
``..``, backslashes, drive letters, NUL, symbolic links, devices, duplicates whose bytes
differ) and counts the bytes it writes, so a size that lies cannot get past either. An
entry stored twice with identical bytes (the Reference FMUs' Roberts.fmu has its
``extra/`` files twice) is extracted once.

Limits (bytes; suffixes K, M, G, T, KiB... accepted):

- ``EHSS_FMI_MAX_UNPACKED``: total per archive, default 512 MiB;
- ``EHSS_FMI_MAX_UNPACKED_ENTRY``: one entry, default 256 MiB;

or ``ehss-fmi --max-unpacked SIZE ...`` (sets both for the command). Each of the project's
FMUs expands to about 0.8 MB. Standard library only.
"""

from __future__ import annotations

import os
import re
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO, Optional, Union

PathLike = Union[str, os.PathLike]

TOTAL_ENV = "EHSS_FMI_MAX_UNPACKED"
ENTRY_ENV = "EHSS_FMI_MAX_UNPACKED_ENTRY"
DEFAULT_TOTAL = 512 * 1024**2
DEFAULT_ENTRY = 256 * 1024**2
NESTED_SUFFIXES = (".fmu",)
"""Entries counted by their own uncompressed content when ``nested`` is asked for."""

_UNITS = {"": 1, "b": 1, "k": 1000, "m": 1000**2, "g": 1000**3, "t": 1000**4,
          "kb": 1000, "mb": 1000**2, "gb": 1000**3, "tb": 1000**4,
          "kib": 1024, "mib": 1024**2, "gib": 1024**3, "tib": 1024**4}


class ArchiveLimitError(ValueError):
    """An archive that is too large or unsafe to extract; names the archive and entry."""

    def __init__(self, archive: PathLike, entry: Optional[str], reason: str) -> None:
        self.archive = str(archive)
        self.entry = entry
        self.reason = reason
        super().__init__(f"{self.archive}" + (f" [{entry}]" if entry else "") + f": {reason}")


def parse_size(text: str) -> int:
    """``"512MiB"`` -> 536870912; ValueError for anything else than a size >= 0."""
    match = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?(?:[eE][0-9]+)?)\s*([A-Za-z]*)\s*", str(text))
    if not match or match.group(2).lower() not in _UNITS:
        raise ValueError(f"{text!r} is not a size (bytes, or a number with K, M, G, KiB, MiB, GiB)")
    return int(float(match.group(1)) * _UNITS[match.group(2).lower()])


def _show(size: int) -> str:
    for unit, factor in (("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if size >= factor:
            return f"{size / factor:.4g} {unit}"
    return f"{size} bytes"


@dataclass(frozen=True)
class Limits:
    """Uncompressed bytes allowed: per entry and in total."""

    entry: int = DEFAULT_ENTRY
    total: int = DEFAULT_TOTAL

    @classmethod
    def from_env(cls) -> Limits:
        """The limits of :data:`ENTRY_ENV` and :data:`TOTAL_ENV` (defaults where unset)."""
        values = {}
        for field, name, default in (("entry", ENTRY_ENV, DEFAULT_ENTRY), ("total", TOTAL_ENV, DEFAULT_TOTAL)):
            raw = os.environ.get(name)
            try:
                values[field] = parse_size(raw) if raw else default
            except ValueError as exc:
                raise ArchiveLimitError(f"${name}", None, f"${name} = {raw!r}: {exc}") from None
        return cls(**values)

    def hint(self) -> str:
        return (f"the limits are {_show(self.entry)} per entry and {_show(self.total)} in total; "
                f"raise them with --max-unpacked SIZE or ${TOTAL_ENV} / ${ENTRY_ENV}")


def _check_name(archive: PathLike, info: zipfile.ZipInfo, seen: dict[str, zipfile.ZipInfo],
                zf: Optional[zipfile.ZipFile] = None) -> Optional[str]:
    """The normalized name of entry ``info``; None for a byte-identical repeat of an earlier
    entry (``seen``: the first entry of each name). Raises :class:`ArchiveLimitError`."""
    name = info.filename
    mode = info.external_attr >> 16
    if "\x00" in name or "\\" in name:
        raise ArchiveLimitError(archive, name, "entry name contains a backslash or NUL")
    if name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        raise ArchiveLimitError(archive, name, "absolute path")
    parts = PurePosixPath(name).parts
    if ".." in parts:
        raise ArchiveLimitError(archive, name, "path escapes the extraction folder ('..')")
    if info.create_system == 3 and stat.S_ISLNK(mode):
        raise ArchiveLimitError(archive, name, "symbolic link entries are refused")
    kind = stat.S_IFMT(mode)
    if info.create_system == 3 and kind and kind not in (stat.S_IFREG, stat.S_IFDIR):
        raise ArchiveLimitError(archive, name, f"not a regular file (mode {oct(mode)})")
    norm = "/".join(p for p in parts if p not in ("", "."))
    first = seen.get(norm)
    if first is not None:
        if zf is not None and _same_bytes(zf, first, info):
            return None
        raise ArchiveLimitError(archive, name, "entry appears twice, with different contents")
    seen[norm] = info
    return norm


def _same_bytes(zf: zipfile.ZipFile, a: zipfile.ZipInfo, b: zipfile.ZipInfo) -> bool:
    """Whether two entries hold the same bytes (sizes and CRC first, then the data)."""
    if a.is_dir() != b.is_dir() or a.file_size != b.file_size or a.CRC != b.CRC:
        return False
    if a.is_dir():
        return True
    with zf.open(a) as x, zf.open(b) as y:
        while True:
            block = x.read(1 << 20)
            if block != y.read(1 << 20):
                return False
            if not block:
                return True


def _nested_size(archive: PathLike, zf: zipfile.ZipFile, info: zipfile.ZipInfo, limits: Limits) -> int:
    """Uncompressed size of the archive stored in entry ``info`` (its own entries)."""
    try:
        with zf.open(info) as stream, zipfile.ZipFile(stream) as inner:
            return check_zip(archive, inner, limits, nested=False)
    except zipfile.BadZipFile:
        return info.file_size  # not an archive: counted as a file (describe_fmu says why)
    except ArchiveLimitError as exc:  # name the nested FMU and its entry
        raise ArchiveLimitError(archive, f"{info.filename} [{exc.entry}]", exc.reason) from None


def check_zip(archive: PathLike, zf: zipfile.ZipFile, limits: Optional[Limits] = None,
              nested: bool = False) -> int:
    """Check the names and declared sizes of every entry; returns the total uncompressed size.

    With ``nested``, entries that are FMUs count with their own uncompressed content.
    Raises :class:`ArchiveLimitError` before anything is extracted.
    """
    limits = limits or Limits.from_env()
    total = 0
    seen: dict[str, zipfile.ZipInfo] = {}
    for info in zf.infolist():
        if info.file_size > limits.entry:  # before any byte is read, even of a repeat
            raise ArchiveLimitError(archive, info.filename,
                                    f"expands to {_show(info.file_size)}, more than one entry may "
                                    f"({limits.hint()})")
        if _check_name(archive, info, seen, zf) is None:
            continue  # an identical repeat: neither counted nor extracted
        size = info.file_size
        if nested and info.filename.lower().endswith(NESTED_SUFFIXES) and not info.is_dir():
            size = max(size, _nested_size(archive, zf, info, limits))
        total += size
        if total > limits.total:
            raise ArchiveLimitError(archive, info.filename,
                                    f"the archive expands to more than {_show(limits.total)} "
                                    f"({limits.hint()})")
    return total


def check_archive(path: PathLike, limits: Optional[Limits] = None, nested: bool = False) -> int:
    """:func:`check_zip` for a file (``zipfile.BadZipFile`` if it is not a zip archive)."""
    with zipfile.ZipFile(path) as zf:
        return check_zip(path, zf, limits, nested)


def _copy(archive: PathLike, name: str, src: BinaryIO, dst: BinaryIO, budget: int) -> int:
    written = 0
    while True:
        block = src.read(1 << 20)
        if not block:
            return written
        written += len(block)
        if written > budget:
            raise ArchiveLimitError(archive, name, "expands to more than its declared size allows")
        dst.write(block)


def extract_zip(path: PathLike, dest: PathLike, limits: Optional[Limits] = None,
                nested: bool = False) -> list[Path]:
    """Check (:func:`check_zip`) and extract the archive ``path`` into the folder ``dest``.

    Returns the extracted files. Raises :class:`ArchiveLimitError` (nothing is written
    when the checks fail) or ``zipfile.BadZipFile``.
    """
    limits = limits or Limits.from_env()
    root = os.path.realpath(dest)
    files: list[Path] = []
    made = {root}
    with zipfile.ZipFile(path) as zf:
        check_zip(path, zf, limits, nested)
        budget = limits.total
        seen: dict[str, zipfile.ZipInfo] = {}
        for info in zf.infolist():
            if _check_name(path, info, seen, zf) is None:
                continue  # identical repeat (checked above)
            # After _check_name, belt and braces, lexically: extraction writes only regular
            # files and folders into a folder of our own, so no symbolic link can redirect
            # a path (and no realpath per entry is needed).
            target = os.path.normpath(os.path.join(root, info.filename))
            if target != root and not target.startswith(root + os.sep):
                raise ArchiveLimitError(path, info.filename, "path escapes the extraction folder")
            folder = target if info.is_dir() else os.path.dirname(target)
            if folder not in made:
                os.makedirs(folder, exist_ok=True)
                made.add(folder)
            if info.is_dir():
                continue
            with zf.open(info) as src, open(target, "xb") as dst:
                budget -= _copy(path, info.filename, src, dst, min(info.file_size, budget))
            files.append(Path(target))
    return files
