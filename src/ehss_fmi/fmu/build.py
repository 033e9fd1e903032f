"""Build the four FMI 2.0 co-simulation FMUs, each carrying its own copy of the core.

Each FMU holds, under ``resources/``:

- ``ehss_core_<hash12>/``: ``physics/*.py`` and ``fmu/facades.py`` copied from the
  source tree, with generated ``__init__.py`` files. ``<hash12>`` is the start of
  :func:`source_hash`, so FMUs built from different sources never share a module in
  one Python process, and an FMU never imports the installed ``ehss_fmi``.
- ``ehss_<short>_<hash12>.py``: the slave script PythonFMU's binary loads (named in
  ``slavemodule.txt``); it imports the slave class from the bundled package.
- ``pythonfmu/``: PythonFMU's own Python files, as PythonFMU's builder bundles them.
- ``ehss_build.json``: model, source hash and build options (:func:`read_build_info`),
  which :func:`is_stale` compares with the current sources.

The binaries are PythonFMU 0.7.0's (``binaries/<platform>/<modelIdentifier>``). The
modelDescription.xml comes from the bundled slave class's ``to_xml``; its guid is a
uuid5 of the description's content and ``generationDateAndTime`` is fixed
(``SOURCE_DATE_EPOCH`` if set), so building twice from the same sources gives
byte-identical FMUs.
"""

from __future__ import annotations

import contextlib
import datetime
import enum
import hashlib
import importlib
import importlib.util
import json
import os
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Tuple, Union
from xml.dom import minidom
from xml.etree import ElementTree as ET

import pythonfmu

from .. import __version__

PathLike = Union[str, Path]

BUNDLE_FORMAT = 1
"""Version of the bundle layout; part of the source hash."""

BUILD_INFO = "ehss_build.json"
"""Name of the build record under ``resources/``."""

DEFAULT_EPOCH = 315532800
"""1980-01-01T00:00:00Z: generationDateAndTime and zip timestamps unless
SOURCE_DATE_EPOCH is set (a fixed value, so that builds are reproducible)."""

_GUID_NAMESPACE = uuid.UUID("5b0f8f8e-3c1d-5a6e-9f57-2f0c1e6d4a11")
_PYTHONFMU_DIR = Path(pythonfmu.__file__).resolve().parent


class BuildError(RuntimeError):
    """An FMU could not be built, or the built FMU failed validation."""


class Model(enum.Enum):
    """The FMUs this package builds: (modelIdentifier, short name)."""

    PLANT = ("EhssPlant", "plant")
    SMC = ("SmcController", "smc")
    PID = ("PidController", "pid")
    REFERENCE = ("Reference", "reference")

    @property
    def identifier(self) -> str:
        """modelIdentifier, FMU file stem and slave class name."""
        return self.value[0]

    @property
    def short(self) -> str:
        return self.value[1]

    @property
    def filename(self) -> str:
        return f"{self.identifier}.fmu"


@dataclass(frozen=True)
class BuildInfo:
    """What an FMU records about its build (``resources/ehss_build.json``)."""

    model: str
    source_hash: str
    package: str
    needs_execution_tool: bool
    ehss_fmi_version: str
    pythonfmu_version: str
    bundle_format: int


def default_source_root() -> Path:
    """The ``ehss_fmi`` package directory (holding ``physics/`` and ``fmu/facades.py``)."""
    return Path(__file__).resolve().parents[1]


FACADES = "fmu/facades.py"
SHARED_FMU_MODULES = ("fmu/interface.py", "fmu/runtime.py", "fmu/units.py")
"""Standard-library modules of ``fmu/`` bundled with every facade (FMI 2 and 3)."""


def bundled_sources(source_root: Optional[PathLike] = None,
                    facades: str = FACADES) -> List[Tuple[str, Path]]:
    """(path inside the core package, file) for every bundled source, sorted.

    The physics package (every ``*.py`` below ``physics/``), the shared FMU modules and
    the facades module (``fmu/facades.py``; the FMI 3 builder passes ``fmu/facades3.py``).
    """
    root = Path(source_root) if source_root is not None else default_source_root()
    physics = root / "physics"
    wanted = [facades, *SHARED_FMU_MODULES]
    missing = [name for name in ["physics/__init__.py", *wanted] if not (root / name).is_file()]
    if missing:
        raise BuildError(f"{root} does not hold {', '.join(missing)}")
    files = [(p.relative_to(root).as_posix(), p) for p in physics.rglob("*.py")
             if "__pycache__" not in p.parts]
    files += [(name, root / name) for name in wanted]
    return sorted(files)


def hash_sources(tag: str, sources: List[Tuple[str, Path]], builder: Path) -> str:
    """SHA-256 (hex) of a tag (bundle format, tool version), the sources and the builder."""
    digest = hashlib.sha256()
    digest.update(tag.encode() + b"\0")
    for name, path in sources:
        digest.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(b"builder\0" + builder.read_bytes())
    return digest.hexdigest()


def source_hash(source_root: Optional[PathLike] = None) -> str:
    """SHA-256 (hex) of the bundled sources, the builder and the PythonFMU version.

    Any change to a file that ends up in an FMU, or to how the FMU is assembled, changes
    it; an FMU whose recorded hash differs is stale (:func:`is_stale`).
    """
    return hash_sources(f"ehss-fmi bundle {BUNDLE_FORMAT}; pythonfmu {pythonfmu.__version__}",
                        bundled_sources(source_root), Path(__file__))


def package_name(hash_: str) -> str:
    """Name of the bundled core package for a source hash."""
    return f"ehss_core_{hash_[:12]}"


def slave_module_name(model: Model, hash_: str) -> str:
    """Name of the slave script (without .py) for a model and source hash."""
    return f"ehss_{model.short}_{hash_[:12]}"


def fmu_path(out_dir: PathLike, model: Model) -> Path:
    """Where :func:`build_fmu` writes ``model`` in ``out_dir``."""
    return Path(out_dir) / model.filename


def _epoch() -> int:
    value = os.environ.get("SOURCE_DATE_EPOCH")
    if value is None or not value.strip():
        return DEFAULT_EPOCH
    try:
        return int(value)
    except ValueError:
        raise BuildError(f"SOURCE_DATE_EPOCH = {value!r} is not an integer") from None


_SLAVE_SCRIPT = '''\
"""Slave script of {model}: PythonFMU's binary loads the slave class from here.

Generated by ehss_fmi.fmu.build. PythonFMU 0.7.0 imports this module once per process
and then executes its text again at every fmi2Instantiate, with the module's namespace
as globals. Two statements work around that binary:

- it releases a reference to the module's namespace that it never took (a Py_DECREF of
  the borrowed PyModule_GetDict result) at every instantiation, so each execution takes
  one reference (a bare Py_IncRef: no memory per instantiation), or the namespace would
  be freed after the first instance;
- it inserts the resources directory in front of sys.path at every instantiation, so
  each execution drops the repeated copies of that entry.
"""
import sys as _sys

__import__("ctypes").pythonapi.Py_IncRef(__import__("ctypes").py_object(globals()))
for _i in range(len(_sys.path) - 1, 0, -1):
    if _sys.path[_i] == _sys.path[0]:
        del _sys.path[_i]

from {package}.fmu.facades import {model}  # noqa: E402
'''


def _bundle_files(model: Model, hash_: str, source_root: Optional[PathLike],
                  info: BuildInfo) -> Dict[str, bytes]:
    """resources/... -> content, everything but the model description and binaries."""
    pkg = package_name(hash_)
    files: Dict[str, bytes] = {}
    header = (f'"""ehss-fmi core {__version__} bundled into an FMU (sources {hash_[:12]}).\n\n'
              f'Generated by ehss_fmi.fmu.build; do not edit.\n"""\n\n'
              f'SOURCE_HASH = "{hash_}"\n')
    files[f"{pkg}/__init__.py"] = header.encode()
    files[f"{pkg}/fmu/__init__.py"] = b'"""The FMU facades of the bundled core."""\n'
    for name, path in bundled_sources(source_root):
        files[f"{pkg}/{name}"] = path.read_bytes()
    slave = slave_module_name(model, hash_)
    files[f"{slave}.py"] = _SLAVE_SCRIPT.format(model=model.identifier, package=pkg).encode()
    files["slavemodule.txt"] = slave.encode()
    for path in sorted(_PYTHONFMU_DIR.glob("*.py")):
        files[f"pythonfmu/{path.name}"] = path.read_bytes()
    files[BUILD_INFO] = (json.dumps(info.__dict__, indent=2, sort_keys=True) + "\n").encode()
    return {f"resources/{k}": v for k, v in files.items()}


def tool_binaries(tool_dir: Path, identifier: str) -> Dict[str, bytes]:
    """The export tool's (PythonFMU's or pythonfmu3's) binaries, named for ``identifier``:
    ``binaries/<platform>/<identifier>.<so|dll|dylib>`` -> bytes."""
    src = tool_dir / "resources" / "binaries"
    out = {}
    for path in sorted(src.rglob("*")):
        if path.suffix in (".so", ".dll", ".dylib"):
            platform = path.parent.relative_to(src).as_posix()
            out[f"binaries/{platform}/{identifier}{path.suffix}"] = path.read_bytes()
    if not out:
        raise BuildError(f"no {tool_dir.name} binaries found under {src}")
    return out


@contextlib.contextmanager
def _import_bundle(resources: Path, pkg: str, facades: str = "facades") -> Iterator[object]:
    """Import the bundled ``fmu.<facades>`` from ``resources`` and forget them afterwards."""
    ours = [k for k in sys.modules if k == pkg or k.startswith(pkg + ".")]
    saved = {k: sys.modules.pop(k) for k in ours}
    try:
        spec = importlib.util.spec_from_file_location(
            pkg, resources / pkg / "__init__.py", submodule_search_locations=[str(resources / pkg)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[pkg] = module
        spec.loader.exec_module(module)
        yield importlib.import_module(f"{pkg}.fmu.{facades}")
    finally:
        for k in [k for k in sys.modules if k == pkg or k.startswith(pkg + ".")]:
            del sys.modules[k]
        sys.modules.update(saved)


def _serialize(root: ET.Element) -> bytes:
    return minidom.parseString(ET.tostring(root, encoding="utf-8")).toprettyxml(
        indent="  ", encoding="UTF-8")


def _model_description(model: Model, bundle: Dict[str, bytes], info: BuildInfo,
                       epoch: int) -> bytes:
    with tempfile.TemporaryDirectory(prefix="ehss_bundle_") as tmp:
        resources = Path(tmp) / "resources"
        for name, content in bundle.items():
            target = Path(tmp) / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(content)
        dont_write = sys.dont_write_bytecode
        sys.dont_write_bytecode = True
        try:
            with _import_bundle(resources, info.package) as facades:
                slave = getattr(facades, model.identifier)(
                    instance_name="modelDescription", resources=str(resources))
                slave.version = f"{__version__}+{info.source_hash[:12]}"
                # "PythonFMU" first: the binary is PythonFMU's (fmu.native checks this).
                slave.generation_tool = (f"PythonFMU {pythonfmu.__version__} "
                                         f"(ehss-fmi {__version__} builder)")
                slave.generation_date_and_time = datetime.datetime.fromtimestamp(
                    epoch, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
                slave.guid = uuid.UUID(int=0)
                root = slave.to_xml({"needsExecutionTool": info.needs_execution_tool})
        finally:
            sys.dont_write_bytecode = dont_write
    # guid: a uuid5 of everything else in the description.
    guid = uuid.uuid5(_GUID_NAMESPACE, hashlib.sha256(_serialize(root)).hexdigest())
    root.set("guid", "{" + str(guid) + "}")
    return _serialize(root)


def _write_zip(path: Path, files: Dict[str, bytes], epoch: int) -> None:
    stamp = datetime.datetime.fromtimestamp(max(epoch, DEFAULT_EPOCH), datetime.timezone.utc)
    date_time = stamp.timetuple()[:6]
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            for name in sorted(files):
                entry = zipfile.ZipInfo(name, date_time)
                entry.compress_type = zipfile.ZIP_DEFLATED
                entry.external_attr = 0o644 << 16
                entry.create_system = 3
                zf.writestr(entry, files[name])
        os.replace(tmp, path)  # readers never see a partial FMU
    finally:
        if tmp.exists():
            tmp.unlink()


def validate(fmu: PathLike) -> List[str]:
    """Problems FMPy finds in an FMU (``fmpy validate``); empty if none."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(fmu)))


def build_fmu(model: Model, out_dir: PathLike, *, source_root: Optional[PathLike] = None,
              needs_execution_tool: bool = False, check: bool = True,
              native_loader: bool = True, loader: Optional[bytes] = None) -> Path:
    """Build one FMU into ``out_dir`` (created if missing) and return its path.

    Args:
        model: which FMU.
        out_dir: output directory; the file is ``<modelIdentifier>.fmu``.
        source_root: directory holding ``physics/`` and ``fmu/facades.py`` (default:
            the installed ``ehss_fmi`` package).
        needs_execution_tool: the CoSimulation ``needsExecutionTool`` flag (see
            docs/fmus.md for why False is the default).
        check: run FMPy's validation on the result and raise :class:`BuildError` on any
            problem.
        native_loader: put the native-host loader into the FMU's binary (see
            docs/native-hosts.md) so that C/C++ hosts can load it; skipped with a
            warning where no C compiler is available. The modelDescription is unchanged.
        loader: the loader's bytes compiled already (to build it once for many FMUs).
    """
    hash_ = source_hash(source_root)
    epoch = _epoch()
    info = BuildInfo(
        model=model.identifier, source_hash=hash_, package=package_name(hash_),
        needs_execution_tool=bool(needs_execution_tool), ehss_fmi_version=__version__,
        pythonfmu_version=pythonfmu.__version__, bundle_format=BUNDLE_FORMAT,
    )
    files = _bundle_files(model, hash_, source_root, info)
    files["modelDescription.xml"] = _model_description(model, files, info, epoch)
    files.update(tool_binaries(_PYTHONFMU_DIR, model.identifier))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = fmu_path(out, model)
    _write_zip(path, files, epoch)
    if native_loader:
        from .native import install_native_loader_if_possible

        install_native_loader_if_possible(path, loader=loader)
    if check:
        problems = validate(path)
        if problems:
            raise BuildError(f"{path} failed validation: " + "; ".join(problems))
    return path


def build_all(out_dir: PathLike, *, source_root: Optional[PathLike] = None,
              needs_execution_tool: bool = False, check: bool = True,
              models: Optional[Iterable[Model]] = None,
              native_loader: bool = True) -> Dict[Model, Path]:
    """Build every FMU (or ``models``) into ``out_dir``; returns model -> path.

    The native loader is compiled once for all of them (when a compiler is there).
    """
    loader = _compiled_loader() if native_loader else None
    return {m: build_fmu(m, out_dir, source_root=source_root,
                         needs_execution_tool=needs_execution_tool, check=check,
                         native_loader=native_loader, loader=loader)
            for m in (Model if models is None else models)}


def _compiled_loader() -> Optional[bytes]:
    """The native loader's bytes, or None where it cannot be built (each FMU then warns)."""
    from .native import NativeLoaderError, compile_loader_bytes

    try:
        return compile_loader_bytes()
    except NativeLoaderError:
        return None


def _read_record(fmu: PathLike) -> Optional[dict]:
    """The raw build record (FMI 2 or FMI 3) of an FMU file, or None."""
    try:
        with zipfile.ZipFile(fmu) as zf:
            data = json.loads(zf.read(f"resources/{BUILD_INFO}").decode("utf-8"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    return data if isinstance(data, dict) else None


def read_build_info(fmu: PathLike) -> Optional[BuildInfo]:
    """The build record of an FMI 2.0 FMU file, or None if it has none (or is unreadable)."""
    data = _read_record(fmu)
    try:
        return BuildInfo(**data) if data is not None else None
    except TypeError:
        return None


def recorded_source_hash(fmu: PathLike) -> Optional[str]:
    """The source hash an ehss-fmi build recorded in ``fmu`` (FMI 2 or 3), None for an FMU
    this project did not build (a vendor's) or an unreadable file."""
    data = _read_record(fmu)
    value = data.get("source_hash") if data is not None else None
    return value if isinstance(value, str) else None


def refresh_project_fmu(path: PathLike, *, check: bool = True) -> bool:
    """Build the project FMU at ``path`` if it is missing or was built from other sources.

    ``path`` names a project FMU by its file name (``EhssPlant.fmu``, ...; the FMI 3.0
    ones in a folder named ``fmi3``); other names are left alone, and so is a file of a
    project name that carries no ehss-fmi build record (a vendor's FMU put in place of
    ours). Returns True when it (re)built the file.
    """
    from . import build3

    path = Path(path)
    fmi3 = path.parent.name == "fmi3"
    models = {m.identifier: m for m in Model}
    if path.stem not in (dict(build3.MODELS) if fmi3 else models) or path.suffix != ".fmu":
        return False
    current = build3.source_hash() if fmi3 else source_hash()
    if path.exists() and recorded_source_hash(path) in (None, current):
        return False
    if fmi3:
        build3.build_fmu3(path.stem, path.parent, check=check)
    else:
        build_fmu(models[path.stem], path.parent, check=check)
    return True


def is_stale(fmu: PathLike, *, source_root: Optional[PathLike] = None,
             needs_execution_tool: bool = False) -> bool:
    """True if ``fmu`` is missing, has no build record, or was built from other sources
    or with other options than :func:`build_fmu` would use now."""
    info = read_build_info(fmu)
    return (info is None
            or info.source_hash != source_hash(source_root)
            or info.needs_execution_tool != bool(needs_execution_tool)
            or info.model != Path(fmu).stem)


def ensure_built(out_dir: PathLike, *, source_root: Optional[PathLike] = None,
                 needs_execution_tool: bool = False, check: bool = True,
                 models: Optional[Iterable[Model]] = None) -> Dict[Model, Path]:
    """Rebuild the FMUs in ``out_dir`` that are missing or stale; returns model -> path."""
    out: Dict[Model, Path] = {}
    for m in (Model if models is None else models):
        path = fmu_path(out_dir, m)
        if is_stale(path, source_root=source_root, needs_execution_tool=needs_execution_tool):
            path = build_fmu(m, out_dir, source_root=source_root,
                             needs_execution_tool=needs_execution_tool, check=check)
        out[m] = path
    return out


def variable_tables() -> str:
    """Markdown tables of every FMU's variables, as docs/fmus.md shows them."""
    from . import facades

    def fmt(value: object) -> str:
        return "" if value is None else facades._fmt(value)

    lines: List[str] = []
    for cls in facades.SLAVES:
        lines += [f"### {cls.MODEL_NAME}", "",
                  "| name | causality | unit | start | min | max | depends on | description |",
                  "|---|---|---|---|---|---|---|---|"]
        for s in cls.VARIABLES:
            output = s.causality.name == "output"
            deps = (", ".join(s.depends_on) or "(none)") if output else ""
            name = f"`{s.name}`" + (" (Integer)" if s.integer else "")
            lines.append(f"| {name} | {s.causality.name} | {s.unit or ''} | "
                         f"{'' if output else fmt(s.start)} | {fmt(s.min)} | {fmt(s.max)} | "
                         f"{deps} | {s.description.replace('|', '/')} |")
        lines.append("")
    return "\n".join(lines)
