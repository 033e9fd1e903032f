"""Check 1: the FMUs, (re)built when missing or stale, each validated with FMPy."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Sequence

from .settings import Settings


def _find(path: Path) -> Path:
    """``path`` as given, else relative to the source checkout (scenarios/ live there)."""
    if path.exists() or path.is_absolute():
        return path
    candidate = Path(__file__).resolve().parents[3] / path
    return candidate if candidate.exists() else path


def prepare_fmus(settings: Settings) -> List[Path]:
    """Rebuild the project's FMUs that are missing or stale; returns every FMU to validate.

    A file that carries no ehss-fmi build record (a vendor's FMU put in place of ours,
    under our file name) is never rebuilt or overwritten, as in ``ehss-fmi run``.
    """
    fmu_dir = Path(settings.fmu_dir)
    if settings.build:
        from ..fmu import build, build3
        from ..fmu.rebuild import refresh_project_fmu

        for path in [build.fmu_path(fmu_dir, m) for m in build.Model] + [
                fmu_dir / "fmi3" / f"{identifier}.fmu" for identifier, _ in build3.MODELS]:
            refresh_project_fmu(path, check=False)  # check 1 validates them all
    paths = sorted(fmu_dir.glob("*.fmu")) + sorted((fmu_dir / "fmi3").glob("*.fmu"))
    if settings.plant_fmu is not None and Path(settings.plant_fmu).resolve() not in {
            p.resolve() for p in paths}:
        paths.append(Path(settings.plant_fmu))
    return paths


def validate_fmus(paths: Sequence[Path]) -> Dict[str, List[str]]:
    """``fmpy validate`` (``fmpy.validation.validate_fmu``) of each FMU: name -> problems."""
    from fmpy.validation import validate_fmu

    out = {}
    for path in paths:
        try:
            out[str(path)] = list(validate_fmu(str(path)))
        except Exception as error:  # a broken file is a validation problem, not a crash
            out[str(path)] = [f"cannot be validated: {error}"]
    return out
