"""Rebuild a project FMU (FMI 2.0 or 3.0) that is missing or was built from other sources.

The one rule ``ehss-fmi run``, ``validate`` and ``export-ssp`` share: a file named like a
project FMU (``EhssPlant.fmu``, ...; the FMI 3.0 ones in a folder named ``fmi3``) is
rebuilt when it is missing, records another source hash or carries a native loader built
from other loader sources; a file of a project name
with no ehss-fmi build record (a vendor's FMU put in place of ours) is never touched.
It needs both builders, so it lives here rather than in either; the FMI 3.0 builder (and
pythonfmu3 with it) is imported only for a file in an ``fmi3`` folder.
"""

from __future__ import annotations

from pathlib import Path

from . import build
from .bundle import PathLike, recorded_source_hash
from .native import loader_is_stale


def refresh_project_fmu(path: PathLike, *, check: bool = True, hashes: dict[bool, str] | None = None) -> bool:
    """Build the project FMU at ``path`` if it is missing or was built from other sources.

    Other names are left alone, and so is a project name that carries no ehss-fmi build
    record. Returns True when it (re)built the file. ``hashes``: the current source
    hashes by FMI version (key: FMI 3.0), filled when first needed; a caller that checks
    several files passes one dict, so that the sources are read and hashed once.
    """
    path = Path(path)
    fmi3 = path.parent.name == "fmi3"
    if fmi3:
        from . import build3
    models = {m.identifier: m for m in build.Model}
    if path.stem not in (dict(build3.MODELS) if fmi3 else models) or path.suffix != ".fmu":
        return False
    hashes = {} if hashes is None else hashes
    if fmi3 not in hashes:
        hashes[fmi3] = build3.source_hash() if fmi3 else build.source_hash()
    current = hashes[fmi3]
    if path.exists():
        recorded = recorded_source_hash(path)
        if recorded is None or (recorded == current and not loader_is_stale(path)):
            return False
    if fmi3:
        build3.build_fmu3(path.stem, path.parent, check=check)
    else:
        build.build_fmu(models[path.stem], path.parent, check=check)
    return True
