"""Helpers of the fault tests and of ``tests/faults/probe.py`` (imported by name).

Every CLI call runs in a fresh interpreter with a private temporary directory
(``TMPDIR``), so that a test can check that nothing was left behind there.
"""

from __future__ import annotations

import ctypes
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path
from typing import Callable, Optional, Sequence

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
TRACEBACK = "Traceback (most recent call last)"


def build_fmus(folder: Path) -> Path:
    """The four FMI 2.0 project FMUs in ``folder``."""
    from ehss_fmi.fmu.build import build_all

    build_all(folder)
    return folder


def scenario_text(fmus: Path, stop: float = 0.02, edit: Optional[Callable[[str], str]] = None,
                  name: str = "paper_step_200kg") -> str:
    text = (SCENARIOS / f"{name}.toml").read_text().replace('"../fmus/', f'"{fmus}/')
    text = re.sub(r"(?m)^stop = .*$", f"stop = {stop!r}", text)
    return edit(text) if edit is not None else text


def write_scenario(folder: Path, fmus: Path, stop: float = 0.02,
                   edit: Optional[Callable[[str], str]] = None, file: str = "case.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / file
    path.write_text(scenario_text(fmus, stop, edit))
    return path


def environment(tmpdir: Path, extra: Optional[dict] = None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    env["TMPDIR"] = str(tmpdir)
    env.pop("EHSS_FMI_DEBUG", None)
    env.update(extra or {})
    return env


def _drop_dac() -> None:
    """In the child: without CAP_DAC_OVERRIDE/CAP_DAC_READ_SEARCH, root obeys file modes
    (so that read-only folders are read-only in a test run as root)."""
    if os.geteuid() != 0:
        return

    class Header(ctypes.Structure):
        _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]

    class Data(ctypes.Structure):
        _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32),
                    ("inheritable", ctypes.c_uint32)]

    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):  # root regains its bounding set at exec: drop them there too
        libc.prctl(24, cap, 0, 0, 0)  # PR_CAPBSET_DROP
    header = Header(0x20080522, 0)
    data = (Data * 2)()
    if libc.capget(ctypes.byref(header), data) != 0:
        return
    drop = ~((1 << 1) | (1 << 2)) & 0xFFFFFFFF  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
    data[0].effective &= drop
    data[0].permitted &= drop
    data[0].inheritable &= drop
    libc.capset(ctypes.byref(header), data)


def cli(*args: str, cwd: Optional[Path] = None, tmpdir: Optional[Path] = None,
        env: Optional[dict] = None, read_only_aware: bool = False, timeout: float = 300,
        umask: Optional[int] = None) -> subprocess.CompletedProcess:
    """``ehss-fmi ARGS`` in a fresh interpreter."""
    tmpdir = tmpdir or Path(cwd or ".") / ".tmp"
    tmpdir.mkdir(parents=True, exist_ok=True)

    def prepare() -> None:
        if umask is not None:
            os.umask(umask)
        if read_only_aware:
            _drop_dac()

    return subprocess.run([sys.executable, "-m", "ehss_fmi.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env=environment(tmpdir, env), timeout=timeout,
                          preexec_fn=prepare)


def start_cli(*args: str, cwd: Path, tmpdir: Path, env: Optional[dict] = None) -> subprocess.Popen:
    tmpdir.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen([sys.executable, "-m", "ehss_fmi.cli", *args], cwd=cwd,
                            env=environment(tmpdir, env), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for(predicate: Callable[[], bool], timeout: float = 60.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def extraction_dirs(tmpdir: Path) -> list[Path]:
    return sorted(tmpdir.glob("ehss_*")) if tmpdir.exists() else []


def interrupt_while_simulating(args: Sequence[str], cwd: Path, tmpdir: Path, signum: int,
                               components: int = 3) -> subprocess.CompletedProcess:
    """Start the CLI, wait until every FMU is extracted (simulation under way), signal it."""
    proc = start_cli(*args, cwd=cwd, tmpdir=tmpdir)
    try:
        if not wait_for(lambda: len(extraction_dirs(tmpdir)) >= components or proc.poll() is not None):
            raise AssertionError("the run never extracted its FMUs")
        time.sleep(0.4)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def error_lines(stderr: str, command: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith(f"ehss-fmi {command}: error:")]


def zip_with_zeros(source: Path, target: Path, size: int, entry: str = "resources/zeros.bin") -> Path:
    """A copy of the FMU ``source`` with ``size`` bytes of zeros added (deflated: tiny)."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info, src.read(info.filename))
        info = zipfile.ZipInfo(entry)
        info.compress_type = zipfile.ZIP_DEFLATED
        block = bytes(1 << 20)
        with dst.open(info, "w", force_zip64=True) as stream:
            left = size
            while left > 0:
                stream.write(block[:min(left, len(block))])
                left -= len(block)
    return target


def published(out: Path) -> bool:
    """True when ``out`` holds a complete run: a manifest listing files that all exist
    with the recorded size."""
    import json

    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    return all((out / name).is_file() and (out / name).stat().st_size == meta["bytes"]
               for name, meta in manifest["files"].items())


def looks_like_results(out: Path) -> bool:
    """Anything that could be mistaken for a run's results."""
    return out.exists() and any((out / n).exists() for n in ("results.csv", "summary.json", "figures"))


SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}


STOP, STEP = 0.01, 1e-3  # mini(): 10 steps, doStep at t = 0, 0.001, ..., 0.009 s


def mini(folder: Path, fmu: Path, name: str = "mini.toml", **parameters) -> Path:
    """A scenario of the faulty plant alone (u held at 1 A), with these parameters."""
    values = {"m": 200.0, "u": 1.0, **parameters}
    text = "\n".join([
        '[scenario]', 'name = "mini"',
        '[components.plant]', f'fmu = "{fmu}"',
        "parameters = { " + ", ".join(f"{k} = {v!r}" for k, v in values.items()) + " }",
        '[experiment]', 'start = 0.0', f'stop = {STOP!r}', f'communication_step = {STEP!r}',
        '[roles]', 'position = "plant.x"', 'velocity = "plant.v"', 'current = "plant.u"',
        '[output]', 'variables = ["plant.x", "plant.v"]', ''])
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path
