"""Helpers for the native-host tests (imported by conftest.py and the test modules)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional


HERE = Path(__file__).parent
MODELS = HERE / "models"
#: a power of two, so that every communication point t = i*h and y = t are exact
STEP = 0.125
STOP = 2.0  # 16 steps (ecos 0.7.2 dies with SIGFPE below 10 steps)
RAMP_VARIABLES = ("y", "py_minor", "py_micro", "home_ok", "n_libpython")


@dataclass(frozen=True)
class Fmu:
    path: Path
    identifier: str
    guid: str

    def unpack(self, dest: Path) -> Path:
        if dest.exists():
            shutil.rmtree(dest)
        with zipfile.ZipFile(self.path) as zf:
            zf.extractall(dest)
        for so in (dest / "binaries" / "linux64").glob("*.so"):
            so.chmod(0o755)
        return dest


def load_fmu(path: Path) -> Fmu:
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    return Fmu(path, root.find("CoSimulation").get("modelIdentifier"), root.get("guid"))


def build_fmu(script: Path, dest: Path) -> Path:
    from pythonfmu import FmuBuilder

    try:
        return Path(FmuBuilder.build_FMU(script, dest=dest, needsExecutionTool=False))
    finally:
        # the builder imports the script; forget it so that an FMU run in this process
        # (FMPy) imports the copy bundled in the FMU's resources
        sys.modules.pop(script.stem, None)


def run_chost(
    chost: Path,
    fmu: Fmu,
    workdir: Path,
    env: Optional[dict] = None,
    nvr: int = 5,
    repeat: int = 1,
) -> subprocess.CompletedProcess:
    """Run the C host on the unpacked ``fmu``; ``env`` replaces the whole environment."""
    unpacked = fmu.unpack(workdir / fmu.identifier)
    argv = [str(chost), "--repeat", str(repeat)]
    argv += [str(unpacked), fmu.identifier, fmu.guid, repr(STOP), repr(STEP)]
    argv += [str(vr) for vr in range(nvr)]
    return subprocess.run(
        argv, env={} if env is None else env, capture_output=True, text=True, timeout=60
    )


def parse_chost(stdout: str) -> list[list[float]]:
    return [[float(x) for x in line.split(",")] for line in stdout.splitlines() if line]


def find_ecos() -> Optional[str]:
    """``ecos`` on PATH, else ``$EHSS_FMI_ECOS``."""
    found = shutil.which("ecos")
    if found:
        return found
    env = os.environ.get("EHSS_FMI_ECOS")
    if env and os.access(env, os.X_OK):
        return env
    return None


def expected_times() -> list[float]:
    return [i * STEP for i in range(int(round(STOP / STEP)) + 1)]


def mapped_libpythons() -> set[str]:
    """Real paths of the libpython files mapped into this process."""
    with open("/proc/self/maps", encoding="utf-8") as maps:
        return {
            os.path.realpath(line.split()[-1])
            for line in maps
            if "/libpython3" in line and line.split()[-1].startswith("/")
        }


def python_for_library(lib: str, minor: int) -> Optional[str]:
    """The ``python3.<minor>`` executable in an ancestor's ``bin/`` of ``lib``."""
    d = Path(os.path.realpath(lib)).parent
    for ancestor in (d, *d.parents):
        cand = ancestor / "bin" / f"python3.{minor}"
        if os.access(cand, os.X_OK):
            return str(cand)
    return None


def system_libpython(minor: int) -> Optional[tuple[str, int]]:
    """(path, micro version) of ``libpython3.<minor>.so.1.0`` known to ldconfig, if any."""
    try:
        out = subprocess.run(
            ["ldconfig", "-p"], capture_output=True, text=True, check=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    soname = f"libpython3.{minor}.so.1.0"
    for line in out.splitlines():
        parts = line.strip().split(" => ")
        if len(parts) == 2 and parts[0].split()[0] == soname and "x86-64" in parts[0]:
            lib = os.path.realpath(parts[1].strip())
            exe = python_for_library(lib, minor)
            if exe is None:
                return None
            micro = subprocess.run(
                [exe, "-c", "import sys; print(sys.version_info.micro)"],
                capture_output=True, text=True, check=True, timeout=30,
            ).stdout.strip()
            return lib, int(micro)
    return None


def static_system_python() -> Optional[str]:
    """A python3 executable that is statically linked with libpython (Debian, conda)."""
    for cand in ("/usr/bin/python3", "/usr/local/bin/python3"):
        if not os.access(cand, os.X_OK):
            continue
        ldd = subprocess.run(["ldd", cand], capture_output=True, text=True, timeout=30)
        if ldd.returncode == 0 and "libpython" not in ldd.stdout:
            return cand
    return None


def read_ecos_csv(path: Path) -> dict[str, list[float]]:
    """ecos CSV (``iterations, time, <instance>::<var>[REAL], ...``) as columns."""
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    header = [h.strip() for h in lines[0].split(",")]
    cols: dict[str, list[float]] = {h: [] for h in header}
    for ln in lines[1:]:
        for h, v in zip(header, ln.split(",")):
            cols[h].append(float(v))
    return cols
