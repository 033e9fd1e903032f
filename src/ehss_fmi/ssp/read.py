"""SSP import: ``SystemStructure.ssd`` and everything it refers to, read into a tree
(:mod:`.parse`) and flattened (:mod:`.flatten`) into an :class:`~ehss_fmi.ssp.model.SspSystem`;
:func:`open_ssp` opens an untrusted archive."""

from __future__ import annotations

import contextlib
import logging
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Optional

from ..master import FmuLoadError, describe_fmu
from ..supervision import temporary_directory
from .archive import DEFAULT_MAX_BYTES, _extract, check_entries
from .errors import SspFormatError
from .flatten import flatten
from .model import SspSystem
from .parse import Reader
from .schema import SSD_NAME, PathLike

XML_SUFFIXES = (".ssd", ".ssv", ".ssm", ".ssb", ".xml")
"""Entries read into memory (the XML an SSD may refer to); the size limits apply to them."""

_LOG = logging.getLogger(__name__)


def read_ssd(archive: Path, files: Mapping[str, bytes], extracted: Optional[Path],
             parameter_set: Optional[str] = None) -> SspSystem:
    """Check and interpret ``SystemStructure.ssd`` and what it refers to (``files``: entry ->
    bytes of every XML entry; other entries present with empty bytes): read into a tree
    (:class:`~ehss_fmi.ssp.parse.Reader`), then flattened (:func:`~ehss_fmi.ssp.flatten.flatten`).
    ``parameter_set``: apply only the parameter sets of that name."""
    document = Reader(archive, files, files.keys()).document(SSD_NAME)
    return flatten(archive, document, extracted, parameter_set)


@contextlib.contextmanager
def open_ssp(path: PathLike, *, max_bytes: int = DEFAULT_MAX_BYTES,
             parameter_set: Optional[str] = None) -> Iterator[SspSystem]:
    """Check, extract (into a temporary folder, removed on exit) and read an SSP archive.

    Raises :class:`UnsafeArchiveError` or :class:`SspFormatError` (naming the archive and
    the entry) before anything is written when the archive is unsafe or malformed.
    """
    archive = Path(path)
    if not archive.is_file():
        raise SspFormatError(archive, None, "no such file")
    try:
        zf = zipfile.ZipFile(archive)
    except zipfile.BadZipFile as exc:
        raise SspFormatError(archive, None, f"not an SSP archive (not a zip file: {exc})") from exc
    with zf, temporary_directory(prefix="ehss_ssp_") as tmp:
        names = check_entries(archive, zf, max_bytes)
        small = {n: zf.read(n) for n in names if n.lower().endswith(XML_SUFFIXES)}
        files = {n: small.get(n, b"") for n in names if not n.endswith("/")}
        read_ssd(archive, files, None, parameter_set)  # everything checked before anything is written
        _extract(archive, zf, names, Path(tmp))
        system = read_ssd(archive, files, Path(tmp).resolve(), parameter_set)
        for comp in system.components:
            try:
                describe_fmu(comp.fmu)
            except FmuLoadError as exc:
                raise SspFormatError(archive, comp.source, f"component {comp.name!r}: {exc.reason}") from exc
        for note in system.notes:
            _LOG.warning("%s: %s", archive, note)
        yield system
