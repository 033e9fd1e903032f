"""Build the FMI 3.0 FMUs (pythonfmu3): ``EhssPlant.fmu`` (model exchange and
co-simulation) and ``EhssClosedLoop.fmu`` (model exchange).

Same layout and guarantees as the FMI 2.0 builder (both use :mod:`.bundle`). Under
``resources/`` each FMU holds

- ``ehss_core_<hash12>/``: ``physics/*.py``, the model declarations ``fmu/models.py``
  (with ``fmu/interface.py``, ``fmu/units.py``) and the FMI 3.0 binding
  ``fmu/facades3.py``, with generated ``__init__.py`` files; ``<hash12>`` starts
  :func:`source_hash`, which covers these sources, the builders and the pythonfmu3
  version, so FMUs from different sources never share a module in one process, and the
  FMU never imports the installed ``ehss_fmi``;
- ``ehss_<short>3_<hash12>.py``: the script the pythonfmu3 binary loads (named in
  ``slavemodule.txt``); it subclasses the bundled model class;
- ``pythonfmu3/``: pythonfmu3's Python files (as pythonfmu3's own builder bundles them);
- ``ehss_build.json``: the build record (:func:`.bundle.read_record` reads it).

The binaries are pythonfmu3 0.3.4's, with the FMI 3.0 native loader in front of the
Linux one (``binaries/x86_64-linux/<id>.so``; pythonfmu3's library is renamed
``<id>_pythonfmu3.so``, see :mod:`.native`). The modelDescription.xml comes from the bundled
class's ``to_xml``; its instantiationToken is a uuid5 of the rest of the description,
and it carries no date, so rebuilding from the same sources gives the same token (and,
with the fixed zip timestamps, byte-identical FMUs).
"""

from __future__ import annotations

import ast
import hashlib
import json
import uuid
import zipfile
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import pythonfmu3

from .. import __version__
from . import bundle as _bundle
from .bundle import BUILD_INFO, BuildError, PathLike, package_name, validate

__all__ = ["BUILD_INFO", "BUNDLE_FORMAT", "FACADES", "MODELS", "BuildError", "build_fmi3",
           "build_fmu3", "bundle_imports", "bundled_sources", "default_source_root",
           "package_name", "script_module_name", "source_hash", "validate"]

BUNDLE_FORMAT = 2
"""Version of the FMI 3 bundle layout; part of the source hash."""

FACADES = "fmu/facades3.py"
"""The FMI 3.0 binding, inside the source root and the bundled package."""

MODELS: Tuple[Tuple[str, str], ...] = (("EhssPlant", "plant"), ("EhssClosedLoop", "closedloop"))
"""(modelIdentifier = class name, short name) of the FMI 3.0 FMUs."""

_TOKEN_NAMESPACE = uuid.UUID("0c6f2d0e-8a4b-5f3c-b1e7-5a9d3c2e7f41")
_PYTHONFMU3_DIR = Path(pythonfmu3.__file__).resolve().parent

default_source_root = _bundle.default_source_root


def bundled_sources(source_root: Optional[PathLike] = None) -> List[Tuple[str, Path]]:
    """(path inside the core package, file) for every bundled source, sorted."""
    return _bundle.bundled_sources(source_root, FACADES)


def source_hash(source_root: Optional[PathLike] = None) -> str:
    """SHA-256 (hex) of the bundled sources, the builders and the pythonfmu3 version."""
    return _bundle.hash_sources(
        f"ehss-fmi fmi3 bundle {BUNDLE_FORMAT}; pythonfmu3 {pythonfmu3.__version__}",
        bundled_sources(source_root), Path(__file__))


def script_module_name(short: str, hash_: str) -> str:
    """Name of the entry script (without .py) for a model and source hash."""
    return f"ehss_{short}3_{hash_[:12]}"


def _bundle_files(identifier: str, short: str, hash_: str,
                  source_root: Optional[PathLike], info: Dict[str, object]) -> Dict[str, bytes]:
    pkg = package_name(hash_)
    files = _bundle.core_files(pkg, hash_, bundled_sources(source_root),
                               f"ehss-fmi core {__version__} bundled into an FMI 3.0 FMU",
                               "The model declarations and the FMI 3.0 binding of the "
                               "bundled core.")
    script = script_module_name(short, hash_)
    # The pythonfmu3 binary finds the class by the regex "^class X(...Fmi3SlaveBase...):"
    # in this file, so the class is declared here (a subclass of the bundled one).
    files[f"{script}.py"] = (
        f'"""Entry script of {identifier}: the pythonfmu3 binary loads the class from here."""\n'
        f"from pythonfmu3 import Fmi3SlaveBase\n\n"
        f"from {pkg}.fmu.facades3 import {identifier} as _{identifier}\n\n\n"
        f"class {identifier}(_{identifier}, Fmi3SlaveBase):\n"
        f'    """{identifier} from the bundled core {pkg}."""\n'
    ).encode()
    files["slavemodule.txt"] = script.encode()
    files.update(_bundle.tool_files(_PYTHONFMU3_DIR))
    files[BUILD_INFO] = _bundle.record_bytes(info)
    return {f"resources/{k}": v for k, v in _bundle.with_bytecode(files).items()}


def _model_description(identifier: str, bundle: Dict[str, bytes], pkg: str,
                       hash_: str) -> bytes:
    with _bundle.imported_binding(bundle, pkg, "facades3") as (facades, resources):
        model = getattr(facades, identifier)(
            instance_name="modelDescription", resources=str(resources))
        model.generation_tool = (f"ehss-fmi {__version__} with pythonfmu3 "
                                 f"{pythonfmu3.__version__}")
        root = model.to_xml()
    root.set("version", f"{__version__}+{hash_[:12]}")
    root.set("instantiationToken", "{00000000-0000-0000-0000-000000000000}")
    token = uuid.uuid5(_TOKEN_NAMESPACE, hashlib.sha256(_bundle.serialize(root)).hexdigest())
    root.set("instantiationToken", "{" + str(token) + "}")
    return _bundle.serialize(root)


def build_fmu3(identifier: str, out_dir: PathLike, *,
               source_root: Optional[PathLike] = None, check: bool = True,
               native_loader: bool = True, loader: Optional[bytes] = None) -> Path:
    """Build one FMI 3.0 FMU (``identifier`` from :data:`MODELS`) into ``out_dir``.

    ``native_loader``: put the FMI 3.0 native loader in front of pythonfmu3's library
    (``fmu/native/loader3.c``: argument checks, statuses, native hosts; docs/fmus.md);
    skipped with a warning where no C compiler is available. ``loader``: its bytes compiled
    already (``compile_loader_bytes(fmi_version=3)``), to build it once for many FMUs.
    """
    shorts = dict(MODELS)
    if identifier not in shorts:
        raise BuildError(f"unknown FMI 3 model {identifier!r}; one of {', '.join(shorts)}")
    hash_ = source_hash(source_root)
    pkg = package_name(hash_)
    info = {"model": identifier, "source_hash": hash_, "package": pkg, "fmi_version": "3.0",
            "ehss_fmi_version": __version__, "pythonfmu3_version": pythonfmu3.__version__,
            "bundle_format": BUNDLE_FORMAT}
    files = _bundle_files(identifier, shorts[identifier], hash_, source_root, info)
    files["modelDescription.xml"] = _model_description(identifier, files, pkg, hash_)
    files.update(_bundle.tool_binaries(_PYTHONFMU3_DIR, identifier))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{identifier}.fmu"
    _bundle.write_zip(path, files, _bundle.epoch())
    if native_loader:
        from .native import install_native_loader_if_possible

        install_native_loader_if_possible(path, loader=loader)
    if check:
        _bundle.check(path)
    return path


def build_fmi3(out_dir: Path, *, source_root: Optional[PathLike] = None,
               check: bool = True, native_loader: bool = True) -> List[Path]:
    """Write ``EhssPlant.fmu`` and ``EhssClosedLoop.fmu`` (FMI 3.0) into ``out_dir``.

    Each is validated with FMPy (``check``); raises :class:`.bundle.BuildError` on a
    problem. The native loader is compiled once for both (when a compiler is there).
    Returns the paths, in the order of :data:`MODELS`.
    """
    loader = _compiled_loader() if native_loader else None
    return [build_fmu3(identifier, out_dir, source_root=source_root, check=check,
                       native_loader=native_loader, loader=loader)
            for identifier, _ in MODELS]


def _compiled_loader() -> Optional[bytes]:
    """The FMI 3.0 loader's bytes, or None where it cannot be built (each FMU then warns)."""
    from .native import NativeLoaderError, compile_loader_bytes

    try:
        return compile_loader_bytes(fmi_version=3)
    except NativeLoaderError:
        return None


def bundle_imports(fmu: PathLike) -> Dict[str, List[str]]:
    """Absolute imports of every Python file in an FMU's bundled core and entry script
    (file inside the zip -> sorted top-level module names; relative imports omitted)."""
    out: Dict[str, List[str]] = {}
    with zipfile.ZipFile(fmu) as zf:
        script = zf.read("resources/slavemodule.txt").decode().strip()
        info = json.loads(zf.read(f"resources/{BUILD_INFO}").decode())
        pkg = info["package"]
        for name in zf.namelist():
            if not name.endswith(".py"):
                continue
            if not (name.startswith(f"resources/{pkg}/") or name == f"resources/{script}.py"):
                continue
            tree = ast.parse(zf.read(name).decode("utf-8"), name)
            mods = set()
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    mods.update(a.name.split(".")[0] for a in node.names)
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    mods.add(node.module.split(".")[0])
            out[name] = sorted(mods)
    return out
