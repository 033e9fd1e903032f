"""Put the native loader into a PythonFMU (FMI 2.0) or pythonfmu3 (FMI 3.0) FMU, and
describe what an FMU needs.

After :func:`install_native_loader` the FMU contains, in ``binaries/linux64`` (FMI 2.0) or
``binaries/x86_64-linux`` (FMI 3.0),

- ``<modelIdentifier>.so``: the ehss-fmi loader (what every host loads),
- ``<modelIdentifier>_pythonfmu.so`` (``_pythonfmu3.so``): the original library,
- ``<modelIdentifier>_variables.txt``: the variable table the loader checks arguments with,
- ``ehss_native_loader.json``: how the loader was built (read by
  :func:`describe_python_requirements`, e.g. for ``ehss-fmi info``).

Nothing else in the archive changes (entries keep their order, dates and compression).
"""
from __future__ import annotations

import json
import logging
import os
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any, Optional, Sequence
from xml.etree import ElementTree

from ...atomic import file_mode
from .loader import (
    DEBUG_ENV,
    FRONT_ENDS,
    TABLE_SUFFIX,
    LIBPYTHON_ENV,
    LOADER_VERSION,
    REAL_LIBRARY_SUFFIX,
    CompilerNotFoundError,
    NativeLoaderError,
    PythonRuntime,
    UnsupportedPlatformError,
    compile_loader_bytes,
    source_digest,
)

logger = logging.getLogger(__name__)

PLATFORM_DIR = "binaries/linux64"
#: The platform folder of the FMI 3.0 FMUs (FMI 3.0's platform tuple).
PLATFORM_DIR3 = "binaries/x86_64-linux"
MANIFEST_NAME = f"{PLATFORM_DIR}/ehss_native_loader.json"
_PLATFORM_DIRS = {2: PLATFORM_DIR, 3: PLATFORM_DIR3}
#: The tool that must have generated an FMU of each FMI version (generationTool).
_TOOLS = {2: "PythonFMU", 3: "pythonfmu3"}


class NativeLoaderWarning(UserWarning):
    """The native loader was skipped (the FMU then needs a Python host)."""


def _model_identifier(zf: zipfile.ZipFile, fmu_path: Path) -> tuple[str, str, int]:
    """(modelIdentifier, generationTool, FMI major version) from modelDescription.xml."""
    try:
        xml = zf.read("modelDescription.xml")
    except KeyError as exc:
        raise NativeLoaderError(f"{fmu_path}: no modelDescription.xml in the FMU") from exc
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as exc:
        raise NativeLoaderError(f"{fmu_path}: modelDescription.xml is not valid XML: {exc}") from exc
    major = root.get("fmiVersion", "").split(".")[0]
    if major not in ("2", "3"):
        raise NativeLoaderError(
            f"{fmu_path}: fmiVersion {root.get('fmiVersion')!r} is neither FMI 2.0 nor 3.0"
        )
    if major == "2":
        cs = root.find("CoSimulation")
        if cs is None or not cs.get("modelIdentifier"):
            raise NativeLoaderError(
                f"{fmu_path}: modelDescription.xml has no CoSimulation modelIdentifier "
                "(the loader supports FMI 2.0 co-simulation FMUs)"
            )
        return cs.get("modelIdentifier", ""), root.get("generationTool", ""), 2
    idents = {node.get("modelIdentifier", "") for node in
              (root.find("ModelExchange"), root.find("CoSimulation")) if node is not None}
    if len(idents) != 1 or "" in idents:
        raise NativeLoaderError(
            f"{fmu_path}: modelDescription.xml needs one modelIdentifier for ModelExchange "
            f"and CoSimulation (found {sorted(idents)})"
        )
    return idents.pop(), root.get("generationTool", ""), 3


_TYPE_CODES = {"Real": "R", "Integer": "I", "Enumeration": "I", "Boolean": "B", "String": "S"}
#: FMI 3.0 variable elements -> the type letters of loader3.c (Enumeration: fmi3Get/SetInt64).
_TYPE_CODES3 = {"Float64": "F", "Float32": "f", "Int8": "c", "UInt8": "C", "Int16": "h",
                "UInt16": "H", "Int32": "I", "UInt32": "J", "Int64": "L", "Enumeration": "E",
                "UInt64": "U", "Boolean": "B", "String": "S", "Binary": "Y", "Clock": "K"}


def _checked_name(name: str) -> str:
    if not name or any(ch.isspace() for ch in name):
        raise NativeLoaderError(f"variable name {name!r} is empty or contains white space")
    return name


def variable_table(model_description: bytes) -> str:
    """The loader's view of a model description: its guid (FMI 3.0: instantiationToken),
    model name and, per variable, value reference, type, causality, variability and name
    (FMI 3.0 also the number of values, and the interfaces and numbers of continuous states
    and event indicators), so that the loader checks value references, types, causality and
    array sizes before any Python runs (``<id>_variables.txt``)."""
    root = ElementTree.fromstring(model_description)
    if root.get("fmiVersion", "").startswith("3"):
        return _variable_table3(root)
    lines = [f"guid {root.get('guid', '')}", f"model {root.get('modelName', '')}"]
    for sv in root.iter("ScalarVariable"):
        typed = next((child for child in sv if child.tag in _TYPE_CODES), None)
        if typed is None:
            continue
        name = _checked_name(sv.get("name", ""))
        causality = sv.get("causality", "local")
        variability = sv.get("variability") or ("continuous" if typed.tag == "Real" else "discrete")
        lines.append(f"var {int(sv.get('valueReference'))} {_TYPE_CODES[typed.tag]} "
                     f"{causality} {variability} {name}")
    return "\n".join(lines) + "\n"


def _variable_table3(root: ElementTree.Element) -> str:
    interfaces = [tag for tag in ("ModelExchange", "CoSimulation", "ScheduledExecution")
                  if root.find(tag) is not None]
    structure = root.find("ModelStructure")
    states = len(structure.findall("ContinuousStateDerivative")) if structure is not None else 0
    indicators = len(structure.findall("EventIndicator")) if structure is not None else 0
    lines = [f"guid {root.get('instantiationToken', '')}", f"model {root.get('modelName', '')}",
             f"interfaces {' '.join(interfaces)}", f"continuous_states {states}",
             f"event_indicators {indicators}"]
    variables = root.find("ModelVariables")
    for var in (variables if variables is not None else ()):
        if var.tag not in _TYPE_CODES3:
            continue
        name = _checked_name(var.get("name", ""))
        causality = var.get("causality", "local")
        variability = var.get("variability") or (
            "continuous" if var.tag in ("Float64", "Float32") else "discrete")
        size = 1
        for dim in var.findall("Dimension"):
            if dim.get("start") is None:
                raise NativeLoaderError(f"variable {name}: a Dimension without a fixed start "
                                        "(structural parameters) is not supported")
            size *= int(dim.get("start"))
        lines.append(f"var {int(var.get('valueReference'))} {_TYPE_CODES3[var.tag]} "
                     f"{causality} {variability} {name} {size}")
    return "\n".join(lines) + "\n"


def _read_manifest(zf: zipfile.ZipFile, fmi: int = 2) -> Optional[dict[str, Any]]:
    try:
        return json.loads(zf.read(f"{_PLATFORM_DIRS[fmi]}/ehss_native_loader.json").decode("utf-8"))
    except KeyError:
        return None


def loader_is_stale(fmu_path: Path) -> bool:
    """True if the FMU carries a native loader built from other loader sources than the
    current ones (its manifest's ``loader_source_sha256``). An FMU without a loader (built
    where no compiler was found) is not stale for this reason: rebuilding it would not add
    one either."""
    try:
        with zipfile.ZipFile(fmu_path) as zf:
            for fmi in (2, 3):
                manifest = _read_manifest(zf, fmi)
                if manifest is not None:
                    return manifest.get("loader_source_sha256") != source_digest(fmi)
    except (OSError, zipfile.BadZipFile, ValueError):
        return False  # unreadable: the build record check decides
    return False


def install_native_loader(
    fmu_path: Path,
    *,
    loader: Optional[bytes] = None,
    runtime: Optional[PythonRuntime] = None,
    compiler: Optional[Sequence[str]] = None,
) -> None:
    """Make the FMU at ``fmu_path`` loadable by native (non-Python) FMI hosts.

    The FMU zip is rewritten in place atomically (a temporary file in the same
    folder, then :func:`os.replace`). ``loader`` may be the bytes of an already
    compiled loader (see :func:`~ehss_fmi.fmu.native.loader.compile_loader_bytes`)
    to build it once for many FMUs; it must have been built for ``runtime``.
    Installing into an FMU that already has the loader replaces the loader and keeps
    the original PythonFMU library.

    Raises :class:`CompilerNotFoundError` without a C compiler, and
    :class:`NativeLoaderError` for an FMU that is neither a PythonFMU FMI 2.0 CS FMU
    with a ``binaries/linux64`` library nor a pythonfmu3 FMI 3.0 FMU with a
    ``binaries/x86_64-linux`` one, or for ``loader`` bytes of the other FMI version.
    """
    fmu_path = Path(fmu_path)
    if not fmu_path.is_file():
        raise NativeLoaderError(f"{fmu_path}: no such FMU file")
    runtime = runtime or PythonRuntime.current()
    try:
        zin = zipfile.ZipFile(fmu_path)
    except zipfile.BadZipFile as exc:
        raise NativeLoaderError(f"{fmu_path}: not a zip archive: {exc}") from exc
    with zin:
        ident, tool, fmi = _model_identifier(zin, fmu_path)
        platform_dir = _PLATFORM_DIRS[fmi]
        manifest_name = f"{platform_dir}/ehss_native_loader.json"
        lib_name = f"{platform_dir}/{ident}.so"
        real_name = f"{platform_dir}/{ident}{FRONT_ENDS[fmi][1]}"
        table_name = f"{platform_dir}/{ident}{TABLE_SUFFIX}"
        table = variable_table(zin.read("modelDescription.xml"))
        names = zin.namelist()
        already = real_name in names
        if lib_name not in names:
            raise NativeLoaderError(f"{fmu_path}: no {lib_name} in the FMU")
        if not already and not (tool.startswith(_TOOLS[fmi]) if fmi == 2 else _TOOLS[fmi] in tool):
            raise NativeLoaderError(
                f"{fmu_path}: generated by {tool!r}, not {_TOOLS[fmi]}; the native loader for "
                f"FMI {fmi}.0 is only for {_TOOLS[fmi]} FMUs"
            )
        if loader is None:
            loader = compile_loader_bytes(runtime=runtime, compiler=compiler, fmi_version=fmi)
        elif (b"fmi3InstantiateModelExchange" in loader) != (fmi == 3):
            raise NativeLoaderError(
                f"{fmu_path}: the loader given is not the one for FMI {fmi}.0 "
                f"(compile_loader_bytes(fmi_version={fmi}))"
            )
        lib_info = zin.getinfo(lib_name)
        manifest = {
            "fmi_version": f"{fmi}.0",
            "loader_version": LOADER_VERSION,
            "loader_source_sha256": source_digest(fmi),
            "model_identifier": ident,
            "library": lib_name,
            "real_library": real_name,
            "variable_table": table_name,
            "python": runtime.as_dict(),
            "libpython_search": libpython_search_order(runtime),
            "override_env": LIBPYTHON_ENV,
            "debug_env": DEBUG_ENV,
        }
        fd, tmp_name = tempfile.mkstemp(prefix=f".{fmu_path.name}.", suffix=".tmp", dir=fmu_path.parent)
        os.fchmod(fd, file_mode())  # the umask's mode, not mkstemp's 0600
        os.close(fd)
        tmp = Path(tmp_name)
        try:
            with zipfile.ZipFile(tmp, "w") as zout:
                for info in zin.infolist():
                    if info.filename in (manifest_name, table_name) or (
                            already and info.filename == real_name):
                        continue
                    if info.filename == lib_name:
                        real_bytes = zin.read(real_name if already else lib_name)
                        real_info = zipfile.ZipInfo(real_name, date_time=lib_info.date_time)
                        real_info.compress_type = zipfile.ZIP_DEFLATED
                        real_info.external_attr = (0o100755 << 16)
                        new_info = zipfile.ZipInfo(lib_name, date_time=lib_info.date_time)
                        new_info.compress_type = zipfile.ZIP_DEFLATED
                        new_info.external_attr = (0o100755 << 16)
                        zout.writestr(new_info, loader)
                        zout.writestr(real_info, real_bytes)
                        man_info = zipfile.ZipInfo(manifest_name, date_time=lib_info.date_time)
                        man_info.compress_type = zipfile.ZIP_DEFLATED
                        man_info.external_attr = (0o100644 << 16)
                        zout.writestr(man_info, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
                        table_info = zipfile.ZipInfo(table_name, date_time=lib_info.date_time)
                        table_info.compress_type = zipfile.ZIP_DEFLATED
                        table_info.external_attr = (0o100644 << 16)
                        zout.writestr(table_info, table)
                        continue
                    zout.writestr(info, zin.read(info.filename))
            os.replace(tmp, fmu_path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    logger.info("installed the native loader in %s (Python %s)", fmu_path, runtime.version)


def install_native_loader_if_possible(fmu_path: Path, *, required: bool = False, **kwargs: Any) -> bool:
    """Like :func:`install_native_loader`, for ``ehss-fmi build``.

    Without a C compiler (or on a non-Linux build machine) it warns with
    :class:`NativeLoaderWarning` and returns ``False`` (the FMU then still runs in
    Python hosts such as FMPy), unless ``required`` is true, in which case the
    :class:`NativeLoaderError` propagates. Returns ``True`` when the loader was
    installed.
    """
    try:
        install_native_loader(fmu_path, **kwargs)
    except (CompilerNotFoundError, UnsupportedPlatformError) as exc:
        if required:
            raise
        _skip_warning(fmu_path, exc)
        return False
    return True


def _skip_warning(fmu_path: Path, exc: Exception) -> None:
    msg = (
        f"{fmu_path}: native loader NOT installed ({exc}). The FMU runs in Python hosts "
        "(FMPy) but native FMI hosts (ecos, C/C++ importers) will fail to load it."
    )
    logger.warning("%s", msg)
    warnings.warn(msg, NativeLoaderWarning, stacklevel=3)


def libpython_search_order(runtime: PythonRuntime) -> list[str]:
    """Human-readable order in which the loader looks for Python on the target."""
    v = runtime.version
    order = [
        "the host process's own Python, if it has one (FMPy etc.: nothing is loaded)",
        "a libpython already mapped into the process (promoted to RTLD_GLOBAL)",
        f"${LIBPYTHON_ENV} (if set: the only candidate)",
    ]
    if runtime.libpython:
        order.append(f"{runtime.libpython} (recorded at build time)")
    order += [
        f"libpython{v}.so.1.0 via the dynamic linker search path",
        f"libpython{v}.so via the dynamic linker search path",
        "libpython3.19 ... 3.8 .so.1.0 (other versions, with a warning)",
    ]
    return order


def describe_python_requirements(fmu_path: Path) -> dict[str, Any]:
    """What a native host needs to run this FMU (for ``ehss-fmi info``).

    Keys: ``native_loader`` (bool), ``model_identifier``, ``generation_tool``,
    ``python_version`` (``"3.11"`` or ``None`` if unknown), ``python`` (the recorded
    :class:`PythonRuntime` as a dict, if any), ``libpython_search`` (list of str),
    ``target_requirements`` (list of str), ``python_hosts`` and ``native_hosts`` (str).
    """
    fmu_path = Path(fmu_path)
    try:
        zf = zipfile.ZipFile(fmu_path)
    except (zipfile.BadZipFile, FileNotFoundError) as exc:
        raise NativeLoaderError(f"{fmu_path}: cannot open the FMU: {exc}") from exc
    with zf:
        ident, tool, fmi = _model_identifier(zf, fmu_path)
        manifest = _read_manifest(zf, fmi)
        has_linux = f"{_PLATFORM_DIRS[fmi]}/{ident}.so" in zf.namelist()
    result: dict[str, Any] = {
        "fmu": str(fmu_path),
        "model_identifier": ident,
        "generation_tool": tool,
        "has_linux64_binary": has_linux,
        "native_loader": manifest is not None,
        "python_hosts": "runs in-process in the host's interpreter (e.g. FMPy)",
    }
    if manifest is None:
        result.update(
            python_version=None,
            python=None,
            libpython_search=[],
            native_hosts=(
                "not supported as is: the PythonFMU library does not link libpython; a native "
                "host must preload it (LD_PRELOAD=libpython3.X.so.1.0) - install the ehss-fmi "
                "native loader instead"
            ),
            target_requirements=["a Python host process, or libpython preloaded by the user"],
        )
        return result
    py = manifest["python"]
    v = py["version"]
    reqs = [
        f"CPython {v} as a shared library (libpython{v}.so.1.0), e.g. Debian/Ubuntu "
        f"'apt-get install libpython{v}', or a python.org/pyenv build configured with "
        "--enable-shared",
        f"the Python standard library of that installation (the FMU bundles "
        f"{'pythonfmu' if fmi == 2 else 'pythonfmu3'} and its own code in resources/)",
        "glibc >= 2.34 and libstdc++ from GCC >= 12 (GLIBCXX_3.4.30, needed by PythonFMU's "
        "library)" if fmi == 2 else
        "glibc >= 2.34 (the loader) and libstdc++ from GCC >= 6 (GLIBCXX_3.4.22, needed by "
        "pythonfmu3's library)",
    ]
    if not py.get("shared"):
        reqs.insert(
            0,
            "the build Python is statically linked (no libpython.so): the loader can only use "
            "a libpython installed separately on the target",
        )
    result.update(
        python_version=v,
        python=py,
        loader_version=manifest.get("loader_version"),
        libpython_search=manifest.get("libpython_search", []),
        override_env=manifest.get("override_env", LIBPYTHON_ENV),
        native_hosts=(
            "supported: the loader finds and loads libpython itself, no environment "
            "variables needed"
        ),
        target_requirements=reqs,
    )
    return result


def format_python_requirements(info: dict[str, Any]) -> str:
    """Render :func:`describe_python_requirements` as text."""
    lines = [
        f"FMU: {info['fmu']} (modelIdentifier {info['model_identifier']}, {info['generation_tool']})",
        f"native loader: {'installed' if info['native_loader'] else 'NOT installed'}",
    ]
    if info.get("python_version"):
        py = info["python"]
        lines.append(
            f"built for: CPython {py['full_version']} (libpython {py.get('libpython') or 'none: static build'})"
        )
    lines.append(f"Python hosts: {info['python_hosts']}")
    lines.append(f"native hosts: {info['native_hosts']}")
    if info.get("libpython_search"):
        lines.append("libpython search order on the target:")
        lines += [f"  {i}. {s}" for i, s in enumerate(info["libpython_search"], 1)]
    lines.append("the target machine needs:")
    lines += [f"  - {r}" for r in info["target_requirements"]]
    return "\n".join(lines)
