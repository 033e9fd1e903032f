"""The errors of SSP export and import (each names the archive and the entry)."""

from __future__ import annotations

from typing import Optional

from .schema import PathLike


class SspError(Exception):
    """Base class of the errors of this module."""


class SspFormatError(SspError):
    """An SSP archive (or one of its entries) is malformed or uses an unsupported feature.

    ``archive`` is the archive's path, ``entry`` the entry inside it (or ``None``).
    """

    def __init__(self, archive: PathLike, entry: Optional[str], message: str) -> None:
        self.archive = str(archive)
        self.entry = entry
        self.reason = message
        where = f"{self.archive}" + (f" [{entry}]" if entry else "")
        super().__init__(f"{where}: {message}")


class UnsafeArchiveError(SspFormatError):
    """An entry would escape the extraction folder (``../x``, absolute path, symlink...)."""


class SspExportError(SspError):
    """A scenario cannot be exported (an FMU is unusable, the system is inconsistent)."""
