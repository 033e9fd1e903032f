"""Requirements 4, 5 and 7: each FMU runs its own bundled core (never the installed
``ehss_fmi``), builds are reproducible and record their source hash, and the
needsExecutionTool flag is a build option."""

from __future__ import annotations

import ast
import shutil
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description, simulate_fmu

import ehss_fmi
from ehss_fmi.cli import main
from ehss_fmi.fmu import build
from ehss_fmi.fmu.build import Model
from fmu_harness import Extracted, Instance, run_python

SOURCE_ROOT = Path(ehss_fmi.__file__).resolve().parent


def _copy_sources(dest: Path) -> Path:
    root = dest / "ehss_fmi"
    shutil.copytree(SOURCE_ROOT / "physics", root / "physics",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (root / "fmu").mkdir(parents=True)
    from ehss_fmi.fmu.build import FACADES, SHARED_FMU_MODULES

    for name in (FACADES, *SHARED_FMU_MODULES):
        shutil.copy2(SOURCE_ROOT / name, root / name)
    return root


CHANGED_OUTPUTS = '''

# --- test edit: this copy of the core reports twice the load force ---
_original_outputs = outputs


def outputs(p, state, u, F_ext):
    o = _original_outputs(p, state, u, F_ext)
    return o._replace(F_L=2.0 * o.F_L)
'''


# --- the bundle ---------------------------------------------------------------------


@pytest.mark.parametrize("model", list(Model))
def test_bundle_layout_and_build_record(fmus, model):
    info = build.read_build_info(fmus[model])
    assert info.source_hash == build.source_hash()
    assert info.package == f"ehss_core_{info.source_hash[:12]}"
    with zipfile.ZipFile(fmus[model]) as zf:
        names = set(zf.namelist())
        slave = zf.read("resources/slavemodule.txt").decode()
    assert slave == f"ehss_{model.short}_{info.source_hash[:12]}"
    for name in (f"resources/{slave}.py", f"resources/{info.package}/__init__.py",
                 f"resources/{info.package}/physics/plant.py",
                 f"resources/{info.package}/fmu/facades.py", "resources/pythonfmu/fmi2slave.py",
                 f"binaries/linux64/{model.identifier}.so"):
        assert name in names
    assert not any("ehss_fmi" in n for n in names)


@pytest.mark.parametrize("model", list(Model))
def test_every_bundled_module_has_its_checked_bytecode_for_this_python(fmus, model, tmp_path):
    """An FMU is extracted anew at every run: each bundled .py carries its pyc for this
    Python (PEP 552, hash-based and checked: the hash of the source beside it, so an edited
    source is compiled, not shadowed), which the interpreter then loads, not compiles."""
    import importlib.util
    import marshal

    with zipfile.ZipFile(fmus[model]) as zf:
        names = set(zf.namelist())
        sources = {n: zf.read(n) for n in names if n.endswith(".py")}
        assert len(sources) > 10
        for name, source in sources.items():
            pyc = zf.read(importlib.util.cache_from_source(name))
            assert pyc[:4] == importlib.util.MAGIC_NUMBER, name
            assert int.from_bytes(pyc[4:8], "little") == 0b11, name  # hash-based, checked
            assert pyc[8:16] == importlib.util.source_hash(source), name
            code = marshal.loads(pyc[16:])
            assert code.co_code == compile(source, name, "exec", dont_inherit=True).co_code, name
    assert {n for n in names if n.endswith(".pyc")} == {importlib.util.cache_from_source(n) for n in sources}


def test_the_interpreter_loads_the_bundled_bytecode_and_compiles_nothing(fmus, tmp_path):
    with zipfile.ZipFile(fmus[Model.PLANT]) as zf:
        zf.extractall(tmp_path)
    info = build.read_build_info(fmus[Model.PLANT])
    probe = (f"import sys, builtins\nsys.path.insert(0, {str(tmp_path / 'resources')!r})\n"
             "compiled, real = [], builtins.compile\n"  # source files; not the dataclasses' '<string>'
             "builtins.compile = lambda *a, **k: compiled.append(str(a[1])) or real(*a, **k)\n"
             f"import {info.package}.fmu.facades\n"
             f"assert {info.package}.fmu.facades.__file__.startswith({str(tmp_path)!r})\n"
             "print([f for f in compiled if f.endswith('.py')])\n")
    done = run_python(probe)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]", done.stdout


@pytest.mark.parametrize("model", list(Model))
def test_every_bundled_import_is_stdlib_relative_pythonfmu_or_the_bundle(fmus, model):
    info = build.read_build_info(fmus[model])
    allowed = set(sys.stdlib_module_names) | {"pythonfmu", info.package}
    checked = 0
    with zipfile.ZipFile(fmus[model]) as zf:
        for name in zf.namelist():
            if not (name.startswith("resources/") and name.endswith(".py")):
                continue
            tree = ast.parse(zf.read(name), filename=name)
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    tops = [a.name.split(".")[0] for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    if node.level > 0:
                        continue
                    tops = [node.module.split(".")[0]]
                else:
                    continue
                for top in tops:
                    assert top in allowed, f"{name}:{node.lineno} imports {top}"
                checked += 1
    assert checked > 20


BLOCKED_HOST = """
import importlib.abc, json, sys
from pathlib import Path

class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "ehss_fmi" or name.startswith("ehss_fmi."):
            raise ImportError(f"blocked import of {name}")
        return None

sys.meta_path.insert(0, Blocker())
sys.modules["ehss_fmi"] = None

from fmu_harness import Extracted, Instance
ex = Extracted.of(Path(sys.argv[1]))
inst = Instance(ex)
inst.initialize()
names = ex.names("input")
for k in range(20):
    inst.set(**{n: 1e-3 for n in names})
    inst.step(1e-4)
out = inst.outputs()
inst.free()
loaded = {n: getattr(m, "__file__", None) for n, m in sys.modules.items()
          if n.startswith("ehss_core_") and m is not None}
print(json.dumps({"unzipdir": str(ex.unzipdir), "loaded": loaded, "out": out,
                  "ehss_fmi": [n for n, m in sys.modules.items()
                               if n.startswith("ehss_fmi") and m is not None]}))
"""


@pytest.mark.parametrize("model", list(Model))
def test_fmu_runs_with_ehss_fmi_unimportable(fmus, model):
    import json

    done = run_python(BLOCKED_HOST, str(fmus[model]), timeout=60)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["ehss_fmi"] == []
    unzipdir = Path(result["unzipdir"]).resolve()
    info = build.read_build_info(fmus[model])
    physics = result["loaded"][f"{info.package}.physics.plant"]
    assert Path(physics).resolve().is_relative_to(unzipdir)
    assert Path(result["loaded"][f"{info.package}.fmu.facades"]).resolve().is_relative_to(unzipdir)
    assert all(v == v for v in result["out"])  # no NaN


def test_two_core_versions_in_one_process_each_run_their_own_code(tmp_path, fmus):
    root = _copy_sources(tmp_path / "src")
    plant_py = root / "physics" / "plant.py"
    plant_py.write_text(plant_py.read_text() + CHANGED_OUTPUTS)
    changed = build.build_fmu(Model.PLANT, tmp_path / "out", source_root=root)
    original = fmus[Model.PLANT]
    infos = [build.read_build_info(p) for p in (original, changed)]
    assert infos[0].package != infos[1].package

    def run(path):
        inst = Instance(Extracted.of(path))
        inst.initialize()
        for _ in range(50):
            inst.set(u=0.01)
            inst.step(1e-4)
        x, P_L, F_L = inst.get(["x", "P_L", "F_L"])
        inst.free()
        return x, P_L, F_L

    # Interleaved, in this one process: original, changed, original again.
    a, b, c = run(original), run(changed), run(original)
    omega = 5.55e-3
    assert a == c
    assert a[0] == b[0] and a[1] == b[1]  # same dynamics
    assert a[2] == pytest.approx(omega * a[1], rel=1e-15)
    assert b[2] == pytest.approx(2.0 * omega * b[1], rel=1e-15)
    for info in infos:
        assert f"{info.package}.physics.plant" in sys.modules


# --- reproducibility and staleness -----------------------------------------------------


def test_rebuilding_gives_identical_fmus(tmp_path, fmus):
    again = build.build_all(tmp_path)
    for model, path in fmus.items():
        with zipfile.ZipFile(path) as za, zipfile.ZipFile(again[model]) as zb:
            assert za.read("modelDescription.xml") == zb.read("modelDescription.xml")
        assert path.read_bytes() == again[model].read_bytes()


def test_guid_and_date_follow_the_content_and_source_date_epoch(tmp_path, fmus, monkeypatch):
    base = read_model_description(str(fmus[Model.PID]))
    assert base.generationDateAndTime == "1980-01-01T00:00:00Z"
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    other = read_model_description(str(build.build_fmu(Model.PID, tmp_path)))
    assert other.generationDateAndTime == "2023-11-14T22:13:20Z"
    assert other.guid != base.guid
    monkeypatch.delenv("SOURCE_DATE_EPOCH")
    again = read_model_description(str(build.build_fmu(Model.PID, tmp_path)))
    assert again.guid == base.guid


def test_staleness_follows_the_sources_and_the_options(tmp_path):
    root = _copy_sources(tmp_path / "src")
    out = tmp_path / "out"
    path = build.fmu_path(out, Model.REFERENCE)
    assert build.is_stale(path, source_root=root)  # missing
    build.ensure_built(out, source_root=root, models=[Model.REFERENCE])
    assert not build.is_stale(path, source_root=root)
    assert build.is_stale(path, source_root=root, needs_execution_tool=True)
    first = build.read_build_info(path).source_hash

    ref = root / "physics" / "reference.py"
    ref.write_text(ref.read_text() + "\n# an edit\n")
    assert build.is_stale(path, source_root=root)
    build.ensure_built(out, source_root=root, models=[Model.REFERENCE])
    info = build.read_build_info(path)
    assert info.source_hash == build.source_hash(root) != first
    assert not build.is_stale(path, source_root=root)
    assert build.read_build_info(tmp_path / "nothing.fmu") is None


def test_an_fmu_whose_loader_came_from_other_loader_sources_is_stale(tmp_path, fmus):
    """A change of the native loader's C sources (loader.c, pyhost.c) must reach the FMUs
    that ehss-fmi run / validate / reproduce rebuild: the FMU records its loader's source
    digest, and an FMU with another digest is stale and rebuilt (here: the manifest edited
    to say so); an FMU without any loader is not stale for this reason."""
    import json

    from ehss_fmi.fmu.native import loader_is_stale
    from ehss_fmi.fmu.native.wrap import MANIFEST_NAME
    from ehss_fmi.fmu.rebuild import refresh_project_fmu

    path = tmp_path / "EhssPlant.fmu"
    with zipfile.ZipFile(fmus[Model.PLANT]) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename.endswith(MANIFEST_NAME):
                manifest = json.loads(data)
                manifest["loader_source_sha256"] = "0" * 64
                data = json.dumps(manifest).encode()
            dst.writestr(item, data)
    assert not build.is_stale(fmus[Model.PLANT]) and not loader_is_stale(fmus[Model.PLANT])
    assert loader_is_stale(path) and build.is_stale(path)
    assert refresh_project_fmu(path, check=False)
    assert not build.is_stale(path) and not refresh_project_fmu(path, check=False)
    without = build.build_fmu(Model.PID, tmp_path / "plain", native_loader=False, check=False)
    assert not loader_is_stale(without) and not build.is_stale(without)


# --- needsExecutionTool ---------------------------------------------------------------


@pytest.mark.parametrize("flag", [False, True])
def test_needs_execution_tool_is_a_build_option(tmp_path, flag):
    path = build.build_fmu(Model.REFERENCE, tmp_path, needs_execution_tool=flag)
    md = read_model_description(str(path), validate=True)
    assert md.coSimulation.needsExecutionTool is flag
    assert build.validate(path) == []
    result = simulate_fmu(str(path), stop_time=0.01, output_interval=1e-3)
    assert result["x_ref"][-1] == pytest.approx(1e-3)


def test_default_is_no_execution_tool(extracted):
    assert all(ex.md.coSimulation.needsExecutionTool is False for ex in extracted.values())


# --- command line ----------------------------------------------------------------------


def test_cli_build(tmp_path, capsys):
    assert main(["build", "--out", str(tmp_path), "--model", "pid", "--model", "reference",
                 "--needs-execution-tool"]) == 0
    printed = capsys.readouterr().out.split()
    assert sorted(Path(p).name for p in printed) == ["PidController.fmu", "Reference.fmu"]
    md = read_model_description(str(tmp_path / "PidController.fmu"))
    assert md.coSimulation.needsExecutionTool is True
    assert main(["build", "--out", str(tmp_path), "--no-needs-execution-tool",
                 "--model", "pid"]) == 0
    md = read_model_description(str(tmp_path / "PidController.fmu"))
    assert md.coSimulation.needsExecutionTool is False
