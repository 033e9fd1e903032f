"""The Python API of ehss_fmi.fmu.native: compiling, installing, describing."""
from __future__ import annotations

import ctypes
import json
import shutil
import sys
import warnings
import zipfile
from pathlib import Path

import pytest

from ehss_fmi.fmu.native import (
    MANIFEST_NAME,
    CompilerNotFoundError,
    NativeLoaderError,
    NativeLoaderWarning,
    PythonRuntime,
    compile_loader,
    describe_python_requirements,
    find_c_compiler,
    format_python_requirements,
    install_native_loader,
    install_native_loader_if_possible,
)

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="the native loader is Linux only")

FMI2_CS_FUNCTIONS = """
fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate fmi2FreeInstance
fmi2SetupExperiment fmi2EnterInitializationMode fmi2ExitInitializationMode fmi2Terminate
fmi2Reset fmi2GetReal fmi2GetInteger fmi2GetBoolean fmi2GetString fmi2SetReal fmi2SetInteger
fmi2SetBoolean fmi2SetString fmi2GetFMUstate fmi2SetFMUstate fmi2FreeFMUstate
fmi2SerializedFMUstateSize fmi2SerializeFMUstate fmi2DeSerializeFMUstate
fmi2GetDirectionalDerivative fmi2SetRealInputDerivatives fmi2GetRealOutputDerivatives
fmi2DoStep fmi2CancelStep fmi2GetStatus fmi2GetRealStatus fmi2GetIntegerStatus
fmi2GetBooleanStatus fmi2GetStringStatus
""".split()


def _entries(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def test_compiled_loader_exports_the_fmi2_cs_api(tmp_path, compiler):
    lib_path = compile_loader(tmp_path / "loader.so", compiler=compiler)
    lib = ctypes.CDLL(str(lib_path))  # loading alone does nothing (work starts at Instantiate)
    for name in FMI2_CS_FUNCTIONS:
        assert hasattr(lib, name), name
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    lib.fmi2GetTypesPlatform.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"
    assert lib.fmi2GetTypesPlatform() == b"default"
    assert not hasattr(lib, "ehss_load_locked")  # internals stay hidden


def test_install_keeps_every_other_entry_and_is_idempotent(stock_ramp, tmp_path, loader_bytes):
    fmu = tmp_path / stock_ramp.path.name
    shutil.copy2(stock_ramp.path, fmu)
    before = _entries(fmu)
    ident = stock_ramp.identifier
    lib, real = f"binaries/linux64/{ident}.so", f"binaries/linux64/{ident}_pythonfmu.so"

    install_native_loader(fmu, loader=loader_bytes)
    after = _entries(fmu)
    assert after[real] == before[lib]
    assert after[lib] == loader_bytes
    table = f"binaries/linux64/{ident}_variables.txt"
    assert set(after) == set(before) | {real, MANIFEST_NAME, table}
    for name, data in before.items():
        if name != lib:
            assert after[name] == data, name
    manifest = json.loads(after[MANIFEST_NAME])
    assert manifest["python"]["version"] == PythonRuntime.current().version
    assert manifest["real_library"] == real
    assert list(tmp_path.iterdir()) == [fmu]  # the temporary file was renamed away

    install_native_loader(fmu, loader=loader_bytes)  # again: replaces the loader only
    assert _entries(fmu) == after
    with zipfile.ZipFile(fmu) as zf:
        assert zf.testzip() is None
        mode = zf.getinfo(lib).external_attr >> 16
        assert mode & 0o111


def test_describe_python_requirements(stock_ramp, wrapped_ramp):
    stock = describe_python_requirements(stock_ramp.path)
    assert stock["native_loader"] is False
    assert stock["python_version"] is None
    assert "LD_PRELOAD" in stock["native_hosts"]

    info = describe_python_requirements(wrapped_ramp.path)
    runtime = PythonRuntime.current()
    assert info["native_loader"] is True
    assert info["python_version"] == runtime.version
    assert info["python"]["libpython"] == runtime.libpython
    assert any("EHSS_FMI_LIBPYTHON" in s for s in info["libpython_search"])
    assert any(f"libpython{runtime.version}" in r for r in info["target_requirements"])
    text = format_python_requirements(info)
    assert "native loader: installed" in text and runtime.version in text


def test_no_compiler_fails_clearly_or_warns(stock_ramp, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/bin/cc")
    assert find_c_compiler() is None
    fmu = tmp_path / stock_ramp.path.name
    shutil.copy2(stock_ramp.path, fmu)
    original = fmu.read_bytes()

    with pytest.raises(CompilerNotFoundError, match="no C compiler found"):
        install_native_loader(fmu)
    with pytest.raises(CompilerNotFoundError):
        install_native_loader_if_possible(fmu, required=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert install_native_loader_if_possible(fmu) is False
    assert any(issubclass(w.category, NativeLoaderWarning) for w in caught)
    (skip,) = [w for w in caught if issubclass(w.category, NativeLoaderWarning)]
    assert "native FMI hosts" in str(skip.message)
    assert fmu.read_bytes() == original
    assert list(tmp_path.iterdir()) == [fmu]


def test_compiler_error_is_reported(tmp_path):
    with pytest.raises(NativeLoaderError, match="compiling the native loader failed"):
        compile_loader(tmp_path / "x.so", compiler=["false"])


def test_rejects_what_is_not_a_pythonfmu_cs_fmu(stock_ramp, tmp_path, loader_bytes):
    not_zip = tmp_path / "broken.fmu"
    not_zip.write_bytes(b"not a zip")
    with pytest.raises(NativeLoaderError, match="not a zip archive"):
        install_native_loader(not_zip, loader=loader_bytes)
    with pytest.raises(NativeLoaderError, match="no such FMU file"):
        install_native_loader(tmp_path / "missing.fmu", loader=loader_bytes)

    other = tmp_path / "Other.fmu"
    entries = _entries(stock_ramp.path)
    md = entries["modelDescription.xml"].decode().replace(
        'generationTool="PythonFMU', 'generationTool="SomethingElse'
    )
    with zipfile.ZipFile(other, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, md if name == "modelDescription.xml" else data)
    with pytest.raises(NativeLoaderError, match="not PythonFMU"):
        install_native_loader(other, loader=loader_bytes)
