"""The wrapped FMU runs in native hosts (C harness, ecos) and still in FMPy in-process."""
from __future__ import annotations

import dataclasses
import os
import platform
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from ehss_fmi.fmu.native import (
    PythonRuntime,
    compile_loader_bytes,
    install_native_loader,
)
from native_helpers import (
    HERE,
    RAMP_VARIABLES,
    STEP,
    STOP,
    expected_times,
    find_ecos,
    load_fmu,
    mapped_libpythons,
    parse_chost,
    read_ecos_csv,
    run_chost,
    static_system_python,
    system_libpython,
)

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(
        sys.platform != "linux" or platform.machine() != "x86_64",
        reason="the native loader targets binaries/linux64",
    ),
]

RUNTIME = PythonRuntime.current()
COL = {name: i + 1 for i, name in enumerate(RAMP_VARIABLES)}  # column 0 is time


def _column(rows, name):
    return [r[COL[name]] for r in rows]


def _assert_ramp(rows, *, micro):
    times = [r[0] for r in rows]
    assert times == expected_times()
    assert _column(rows, "y") == times  # y = t exactly at every communication point
    assert set(_column(rows, "py_minor")) == {float(RUNTIME.minor)}
    if micro is not None:
        assert set(_column(rows, "py_micro")) == {float(micro)}
    # the interpreter uses the stdlib of the libpython it runs on, and only one libpython
    assert set(_column(rows, "home_ok")) == {1.0}
    assert set(_column(rows, "n_libpython")) == {1.0}


# --------------------------------------------------------------------------- C host


def test_stock_fmu_fails_in_native_host(chost, stock_ramp, tmp_path):
    proc = run_chost(chost, stock_ramp, tmp_path)
    assert proc.returncode != 0, proc.stdout
    # dlopen refuses it (undefined _Py_* symbol), or the process dies on a signal
    assert proc.returncode < 0 or (proc.returncode == 3 and "undefined symbol: " in proc.stderr)
    assert proc.returncode < 0 or "Py" in proc.stderr.split("undefined symbol: ")[1]


def test_wrapped_fmu_runs_in_native_host_without_environment(chost, wrapped_ramp, tmp_path):
    proc = run_chost(chost, wrapped_ramp, tmp_path, env={})
    assert proc.returncode == 0, proc.stderr
    rows = parse_chost(proc.stdout)
    # with the build Python's libpython on this machine the FMU runs on exactly that one
    _assert_ramp(rows, micro=sys.version_info.micro if RUNTIME.libpython else None)


def test_wrapped_fmu_can_be_unloaded_and_reloaded_in_native_host(chost, wrapped_ramp, tmp_path):
    """dlclose finalises the interpreter PythonFMU started; the next load starts it again."""
    proc = run_chost(chost, wrapped_ramp, tmp_path, env={}, repeat=3)
    assert proc.returncode == 0, proc.stderr
    rows = parse_chost(proc.stdout)
    n = len(expected_times())
    assert len(rows) == 3 * n
    for k in range(3):
        _assert_ramp(rows[k * n:(k + 1) * n], micro=None)


def test_bad_override_fails_clearly(chost, wrapped_ramp, tmp_path):
    proc = run_chost(
        chost, wrapped_ramp, tmp_path, env={"EHSS_FMI_LIBPYTHON": "/nonexistent/libpython3.so.1.0"}
    )
    assert proc.returncode == 4, proc.stdout  # fmi2Instantiate returned NULL, no crash
    assert "fmi2Instantiate returned NULL" in proc.stderr
    assert "$EHSS_FMI_LIBPYTHON is set, so no other libpython was tried" in proc.stderr
    assert "/nonexistent/libpython3.so.1.0" in proc.stderr


def _other_system_libpython():
    found = system_libpython(RUNTIME.minor)
    if found is None:
        pytest.skip(f"no libpython3.{RUNTIME.minor}.so.1.0 known to ldconfig "
                    f"(Debian: apt-get install libpython3.{RUNTIME.minor})")
    if RUNTIME.libpython and os.path.realpath(RUNTIME.libpython) == found[0]:
        pytest.skip("the system libpython is the build Python's own")
    return found


def test_soname_fallback_when_recorded_path_is_missing(chost, stock_ramp, compiler, tmp_path):
    """The FMU moved to a machine without the build Python: libpython found by soname."""
    lib, micro = _other_system_libpython()
    elsewhere = dataclasses.replace(
        RUNTIME,
        libpython=f"/nonexistent/lib/libpython{RUNTIME.version}.so.1.0",
        executable=f"/nonexistent/bin/python{RUNTIME.version}",
    )
    fmu_path = tmp_path / stock_ramp.path.name
    shutil.copy2(stock_ramp.path, fmu_path)
    install_native_loader(
        fmu_path, runtime=elsewhere, loader=compile_loader_bytes(runtime=elsewhere, compiler=compiler)
    )
    proc = run_chost(chost, load_fmu(fmu_path), tmp_path, env={})
    assert proc.returncode == 0, proc.stderr
    _assert_ramp(parse_chost(proc.stdout), micro=micro)


def test_other_python_version_is_a_last_resort_with_a_warning(chost, stock_ramp, compiler, tmp_path):
    """Built for 3.(N+1), only 3.N on the target: runs on 3.N and says so in the log."""
    found = system_libpython(RUNTIME.minor)
    if found is None or system_libpython(RUNTIME.minor + 1) is not None:
        pytest.skip(f"needs libpython3.{RUNTIME.minor} and no libpython3.{RUNTIME.minor + 1} "
                    "known to ldconfig")
    newer = dataclasses.replace(
        RUNTIME, minor=RUNTIME.minor + 1, libpython=None, soname=None, executable=None
    )
    fmu_path = tmp_path / stock_ramp.path.name
    shutil.copy2(stock_ramp.path, fmu_path)
    install_native_loader(
        fmu_path, runtime=newer, loader=compile_loader_bytes(runtime=newer, compiler=compiler)
    )
    proc = run_chost(chost, load_fmu(fmu_path), tmp_path, env={})
    assert proc.returncode == 0, proc.stderr
    assert (f"built with Python 3.{RUNTIME.minor + 1} but runs in Python 3.{RUNTIME.minor}"
            in proc.stderr)
    _assert_ramp(parse_chost(proc.stdout), micro=found[1])


def test_interpreter_home_does_not_come_from_path(chost, wrapped_ramp, tmp_path):
    """A venv of another Python first on PATH must not lend its stdlib to the FMU.

    Without Py_SetProgramName, CPython embedded in a native host takes the first
    ``python3`` on PATH as its executable and would use that venv's base stdlib.
    """
    lib, micro = _other_system_libpython()
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    proc = run_chost(
        chost,
        wrapped_ramp,
        tmp_path,
        env={"EHSS_FMI_LIBPYTHON": lib, "PATH": f"{venv / 'bin'}:/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stderr
    _assert_ramp(parse_chost(proc.stdout), micro=micro)


# --------------------------------------------------------------------------- Python hosts


def _fmpy_rows(fmu_path: Path):
    import fmpy

    result = fmpy.simulate_fmu(
        str(fmu_path), start_time=0.0, stop_time=STOP, output_interval=STEP,
        output=list(RAMP_VARIABLES),
    )
    return result


def _fmpy_rows_elsewhere(fmu_path: Path) -> dict:
    """:func:`_fmpy_rows` in a fresh FMPy process: the stock PythonFMU library has the
    exit-time heap corruption the loader prevents (docs/fmus.md), so it stays out of the
    test process."""
    import json
    import subprocess
    import sys

    code = ("import fmpy, json, sys; r = fmpy.simulate_fmu(sys.argv[1], start_time=0.0, "
            "stop_time=float(sys.argv[2]), output_interval=float(sys.argv[3]), "
            "output=sys.argv[4:]); print(json.dumps({n: r[n].tolist() for n in r.dtype.names}))")
    done = subprocess.run([sys.executable, "-c", code, str(fmu_path), repr(STOP), repr(STEP),
                           *RAMP_VARIABLES], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.splitlines()[-1])


def test_wrapped_fmu_runs_in_fmpy_in_process(wrapped_ramp, stock_ramp):
    before = mapped_libpythons()
    wrapped = _fmpy_rows(wrapped_ramp.path)
    stock = _fmpy_rows_elsewhere(stock_ramp.path)
    assert mapped_libpythons() == before  # no (second) libpython was loaded
    assert list(wrapped["time"]) == expected_times()
    assert list(wrapped["y"]) == list(wrapped["time"])
    for name in ("time", *RAMP_VARIABLES):
        assert list(wrapped[name]) == list(stock[name]), name
    assert set(wrapped["n_libpython"]) == {float(len(before))}


def test_wrapped_fmu_in_statically_linked_python_host_loads_no_libpython(wrapped_ramp, tmp_path):
    """Debian's /usr/bin/python3 (like conda's) has libpython linked in statically."""
    python = static_system_python()
    if python is None:
        pytest.skip("no statically linked python3 on this machine")
    unpacked = wrapped_ramp.unpack(tmp_path / wrapped_ramp.identifier)
    proc = subprocess.run(
        [python, str(HERE / "ctypes_host.py"), str(unpacked), wrapped_ramp.identifier,
         wrapped_ramp.guid, repr(STOP), repr(STEP), str(len(RAMP_VARIABLES))],
        capture_output=True, text=True, timeout=60, env={},
    )
    assert proc.returncode == 0, proc.stderr
    *lines, last = proc.stdout.splitlines()
    assert last == "libpython:0"  # the loader used the host's interpreter, loaded nothing
    rows = parse_chost("\n".join(lines))
    assert [r[0] for r in rows] == expected_times()
    assert _column(rows, "y") == [r[0] for r in rows]
    assert set(_column(rows, "home_ok")) == {2.0}  # static interpreter
    assert set(_column(rows, "n_libpython")) == {0.0}


# --------------------------------------------------------------------------- ecos

ECOS = find_ecos()
needs_ecos = pytest.mark.skipif(
    ECOS is None,
    reason="ecos not on PATH and EHSS_FMI_ECOS not set (see tests/native/setup_ecos.sh: "
    "apt-get install libtbb12, pip install ecospy==0.7.2 in its own venv, chmod +x)",
)


def _ecos(args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [ECOS, "simulate", *args, "--stepSize", repr(STEP), "--stopTime", repr(STOP), "-l", "warn"],
        cwd=cwd, capture_output=True, text=True, timeout=60, env={},
    )


@needs_ecos
def test_wrapped_fmu_runs_in_ecos_like_fmpy(wrapped_ramp, tmp_path):
    proc = _ecos(["--path", str(wrapped_ramp.path)], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (csv,) = tmp_path.glob("*.csv")
    cols = read_ecos_csv(csv)
    reference = _fmpy_rows(wrapped_ramp.path)
    assert cols["time"] == list(reference["time"])
    for name in RAMP_VARIABLES:
        ecos_col = cols[f"instance::{name}[REAL]"]
        if name == "n_libpython":  # FMPy's process and ecos's each map exactly one
            assert set(ecos_col) == {1.0}
            continue
        if name == "py_micro" and not RUNTIME.libpython:
            continue
        assert ecos_col == pytest.approx(list(reference[name]), abs=5e-7), name  # "%f" output


@needs_ecos
def test_ssp_with_two_wrapped_fmus_runs_in_ecos(wrapped_ramp, wrapped_gain, tmp_path):
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" name="RampGain" version="1.0">
  <ssd:System name="RampGainSystem">
    <ssd:Elements>
      <ssd:Component name="ramp" source="resources/{wrapped_ramp.path.name}">
        <ssd:Connectors><ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="gain" source="resources/{wrapped_gain.path.name}">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="ramp" startConnector="y" endElement="gain" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
</ssd:SystemStructureDescription>
"""
    ssp = tmp_path / "RampGain.ssp"
    with zipfile.ZipFile(ssp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(wrapped_ramp.path, f"resources/{wrapped_ramp.path.name}")
        zf.write(wrapped_gain.path, f"resources/{wrapped_gain.path.name}")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    proc = _ecos(["--path", str(ssp)], run_dir)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (csv,) = run_dir.glob("*.csv")
    cols = read_ecos_csv(csv)
    t, ramp_y = cols["time"], cols["ramp::y[REAL]"]
    gain_u, gain_y = cols["gain::u[REAL]"], cols["gain::y[REAL]"]
    assert t == expected_times()
    assert ramp_y == pytest.approx(t, abs=5e-7)
    assert gain_u == pytest.approx(ramp_y, abs=5e-7)
    # y after the step from t[i-1] is 2 u(t[i-1])
    assert gain_y[0] == 0.0
    assert gain_y[1:] == pytest.approx([2 * u for u in gain_u[:-1]], abs=1e-6)
