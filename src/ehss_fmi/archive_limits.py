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
FMUs expands to about 0.8 MB.

What grows with the input besides bytes is limited too, checked before the work (the
limits grow in proportion when the total is raised above its default):

- :data:`MAX_VARIABLES` variables in one model description (counted as its
  ``valueReference`` attributes before the XML is parsed);
- :data:`MAX_COMPONENTS` components and :data:`MAX_CONNECTIONS` connections in one
  system (the master checks them, for scenarios and SSPs alike), and every FMU
  extraction of a system counts toward the total: 200 components of one 3 MB FMU
  extract 600 MB.

Standard library only.
"""

from __future__ import annotations

import os
import re
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO, Callable, Optional, Union

PathLike = Union[str, os.PathLike]

TOTAL_ENV = "EHSS_FMI_MAX_UNPACKED"
ENTRY_ENV = "EHSS_FMI_MAX_UNPACKED_ENTRY"
DEFAULT_TOTAL = 512 * 1024**2
DEFAULT_ENTRY = 256 * 1024**2
MAX_VARIABLES = 200_000
"""Variables of one model description (at the default total; more in proportion)."""
MAX_COMPONENTS = 1_000
"""Components of one system (at the default total; more in proportion)."""
MAX_CONNECTIONS = 10_000
"""Connections of one system (at the default total; more in proportion)."""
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

    def _scaled(self, base: int) -> int:
        return int(base * max(1.0, self.total / DEFAULT_TOTAL))

    @property
    def variables(self) -> int:
        """Most variables of one model description."""
        return self._scaled(MAX_VARIABLES)

    @property
    def components(self) -> int:
        """Most components of one system."""
        return self._scaled(MAX_COMPONENTS)

    @property
    def connections(self) -> int:
        """Most connections of one system."""
        return self._scaled(MAX_CONNECTIONS)

    def count_hint(self) -> str:
        return (f"the limits are {self.components} components, {self.connections} connections and "
                f"{self.variables} variables per model description, at a total of "
                f"{_show(self.total)}; raise them with --max-unpacked SIZE or ${TOTAL_ENV}")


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
    parts = [p for p in name.split("/") if p not in ("", ".")]  # as PurePosixPath(name).parts
    if ".." in parts:
        raise ArchiveLimitError(archive, name, "path escapes the extraction folder ('..')")
    if info.create_system == 3 and stat.S_ISLNK(mode):
        raise ArchiveLimitError(archive, name, "symbolic link entries are refused")
    kind = stat.S_IFMT(mode)
    if info.create_system == 3 and kind and kind not in (stat.S_IFREG, stat.S_IFDIR):
        raise ArchiveLimitError(archive, name, f"not a regular file (mode {oct(mode)})")
    norm = "/".join(parts)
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
    nested_sizes: dict[str, int] = {}
    for info in zf.infolist():
        if info.file_size > limits.entry:  # before any byte is read, even of a repeat
            raise ArchiveLimitError(archive, info.filename,
                                    f"expands to {_show(info.file_size)}, more than one entry may "
                                    f"({limits.hint()})")
        norm = _check_name(archive, info, seen, zf)
        if norm is None:
            continue  # an identical repeat: neither counted nor extracted
        size = info.file_size
        if nested and info.filename.lower().endswith(NESTED_SUFFIXES) and not info.is_dir():
            size = nested_sizes[norm] = max(size, _nested_size(archive, zf, info, limits))
        total += size
        if total > limits.total:
            raise ArchiveLimitError(archive, info.filename,
                                    f"the archive expands to more than {_show(limits.total)} "
                                    f"({limits.hint()})")
    if nested:
        for info in zf.infolist():
            if info.filename.lower().endswith(SYSTEM_SUFFIXES) and not info.is_dir():
                _check_system(archive, zf, info, nested_sizes, limits)
    return total


SYSTEM_SUFFIXES = (".ssd",)
"""Entries of an SSP whose components and connections are counted (:func:`check_zip`)."""
_COMPONENT = re.compile(rb"<(?:[A-Za-z_][\w.-]*:)?Component\b([^>]*)>")
_CONNECTION = re.compile(rb"<(?:[A-Za-z_][\w.-]*:)?Connection\b")
_SOURCE = re.compile(rb"""\bsource\s*=\s*(["'])(.*?)\1""")


def _check_system(archive: PathLike, zf: zipfile.ZipFile, info: zipfile.ZipInfo,
                  nested_sizes: dict[str, int], limits: Limits) -> None:
    """Count the components and connections of a system description before it is parsed,
    and what extracting each component's FMU (one copy per component) would write."""
    data = zf.read(info)
    components = [m.group(1) for m in _COMPONENT.finditer(data)]
    if len(components) > limits.components:
        raise ArchiveLimitError(archive, info.filename, f"{len(components)} components, more than a "
                                                        f"system may have ({limits.count_hint()})")
    connections = len(_CONNECTION.findall(data))
    if connections > limits.connections:
        raise ArchiveLimitError(archive, info.filename, f"{connections} connections, more than a "
                                                        f"system may have ({limits.count_hint()})")
    folder = PurePosixPath(info.filename).parent
    extracted: dict[str, int] = {}
    for attributes in components:
        source = _SOURCE.search(attributes)
        if source is None:
            continue
        name = source.group(2).decode("utf-8", "replace")
        parts = [p for p in (folder / name).parts if p not in ("", ".")]
        entry = "/".join(parts)
        if entry in nested_sizes:
            extracted[entry] = extracted.get(entry, 0) + 1
    total = sum(nested_sizes[e] * n for e, n in extracted.items())
    if total > limits.total:
        entry = max(extracted, key=lambda e: nested_sizes[e] * extracted[e])
        raise ArchiveLimitError(archive, info.filename,
                                f"its {sum(extracted.values())} components extract their FMUs to "
                                f"about {total / 1e6:.0f} MB in all (each component its own copy; "
                                f"{extracted[entry]} of {entry}, {nested_sizes[entry] / 1e6:.1f} MB "
                                f"each), more than an extraction may write ({limits.hint()})")


MODEL_DESCRIPTION = "modelDescription.xml"
_VARIABLE_TOKEN = b"valueReference"


def count_variables(archive: PathLike, zf: zipfile.ZipFile, limits: Optional[Limits] = None) -> int:
    """The variables ``modelDescription.xml`` declares, counted (its ``valueReference``
    attributes, read in blocks) before the XML is parsed; 0 without one.

    Raises:
        ArchiveLimitError: more than :attr:`Limits.variables`, with the count.
    """
    limits = limits or Limits.from_env()
    try:
        info = zf.getinfo(MODEL_DESCRIPTION)
    except KeyError:
        return 0
    count, tail = 0, b""
    with zf.open(info) as stream:
        while True:
            block = stream.read(1 << 20)
            if not block:
                break
            data = tail + block
            count += data.count(_VARIABLE_TOKEN)
            tail = data[-(len(_VARIABLE_TOKEN) - 1):]  # a token cut by the boundary: counted next
    if count > limits.variables:
        raise ArchiveLimitError(archive, MODEL_DESCRIPTION,
                                f"declares about {count} variables, more than a model description may "
                                f"({limits.count_hint()})")
    return count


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
                nested: bool = False, select: Optional[Callable[[str], bool]] = None) -> list[Path]:
    """Check (:func:`check_zip`) and extract the archive ``path`` into the folder ``dest``.

    ``select``: extract only the entries whose normalized name (``a/b/c``, folders
    too) it accepts; the checks still cover every entry of the archive.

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
            norm = _check_name(path, info, seen, zf)
            if norm is None or (select is not None and not select(norm)):
                continue  # identical repeat (checked above), or not asked for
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
