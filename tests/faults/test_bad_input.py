"""Classes 3, 4 and 6: limits checked before allocating, one rule for names used as
paths, and one error line ``ehss-fmi <cmd>: error: <file>: <reason>`` at the CLI
boundary for every OSError, UnicodeError and library error (``--debug``: traceback).

Each case runs the CLI in a fresh process and requires exit status 1, exactly one error
line naming the file (and the key or entry), no traceback, and nothing written.
"""

from __future__ import annotations

import os
import re
import shutil
import zipfile
from pathlib import Path

import pytest

from faults_helpers import TRACEBACK, cli, error_lines, looks_like_results, write_scenario, zip_with_zeros


def _one_error(done, command: str, *patterns: str) -> str:
    assert done.returncode == 1, (done.returncode, done.stderr)
    assert TRACEBACK not in done.stderr, done.stderr
    lines = error_lines(done.stderr, command)
    assert len(lines) == 1, done.stderr
    for pattern in patterns:
        assert re.search(pattern, done.stderr), (pattern, done.stderr)
    return lines[0]


# --------------------------------------------------------------------------- limits


def test_an_fmu_expanding_beyond_the_entry_limit_is_refused_before_extraction(fmus, tmp_path):
    """300 MiB of zeros (0.3 MB deflated) in one entry: above the 256 MiB default."""
    (tmp_path / "bomb").mkdir()
    bomb = zip_with_zeros(fmus / "EhssPlant.fmu", tmp_path / "bomb" / "EhssPlant.fmu", 300 * 1024**2)
    assert bomb.stat().st_size < 2_000_000
    scenario = write_scenario(tmp_path, fmus, edit=lambda t: t.replace(f"{fmus}/EhssPlant.fmu", str(bomb)))
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path)
    _one_error(done, "run", r"components\.plant\.fmu: resources/zeros\.bin: expands to 300 MiB",
               r"256 MiB per entry", r"--max-unpacked")
    assert not list((tmp_path / ".tmp").iterdir())  # nothing extracted
    info = cli("info", str(bomb), cwd=tmp_path)
    assert info.returncode == 1 and "resources/zeros.bin: expands to 300 MiB" in info.stderr
    assert cli("info", str(bomb), "--max-unpacked", "1GiB", cwd=tmp_path).returncode == 0


def test_the_total_limit_counts_every_entry(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus)
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path,
               env={"EHSS_FMI_MAX_UNPACKED": "500KiB"})
    _one_error(done, "run", r"the archive expands to more than 500 KiB")
    assert not looks_like_results(tmp_path / "out")


def test_extraction_counts_the_bytes_it_writes(fmus, tmp_path):
    """An entry whose data is longer than its header says is cut off by zipfile, and a
    total budget lower than the declared sizes stops extraction."""
    from ehss_fmi.archive_limits import ArchiveLimitError, Limits, check_archive, extract_zip

    total = check_archive(fmus / "EhssPlant.fmu")
    with zipfile.ZipFile(fmus / "EhssPlant.fmu") as zf:
        assert total == sum(i.file_size for i in zf.infolist())
    with pytest.raises(ArchiveLimitError, match=r"expands to more than"):
        extract_zip(fmus / "EhssPlant.fmu", tmp_path / "x", Limits(entry=10**9, total=total - 1))
    assert len(extract_zip(fmus / "EhssPlant.fmu", tmp_path / "y", Limits(entry=10**9, total=total))) > 3


@pytest.mark.parametrize("entry, reason", [("../evil.txt", r"escapes the extraction folder"),
                                           ("/abs.txt", r"absolute path"),
                                           ("C:/x.txt", r"absolute path"),
                                           ("a\\b.txt", r"backslash")])
def test_unsafe_entry_names_in_an_fmu_are_refused(fmus, tmp_path, entry, reason):
    from ehss_fmi.archive_limits import ArchiveLimitError, extract_zip

    fmu = tmp_path / "EhssPlant.fmu"
    shutil.copy(fmus / "EhssPlant.fmu", fmu)
    with zipfile.ZipFile(fmu, "a") as zf:
        zf.writestr(entry, "x")
    with pytest.raises(ArchiveLimitError, match=reason):
        extract_zip(fmu, tmp_path / "x")
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())
    assert not (tmp_path / "evil.txt").exists()


def test_an_fmu_is_extracted_without_documentation_and_other_platforms_binaries(tmp_path):
    """What loading needs (master.fmi.needed_to_load): this platform's binaries (both
    FMI 2.0's and 3.0's folder names), resources, sources, extra; the archive checks still
    cover the entries not written: an unsafe name or the total limit refuses the archive."""
    import fmpy

    from ehss_fmi.archive_limits import ArchiveLimitError, Limits, extract_zip
    from ehss_fmi.master.fmi import needed_to_load

    kept = ["modelDescription.xml", f"binaries/{fmpy.platform}/m.so", f"binaries/{fmpy.platform_tuple}/m.so",
            "resources/r.txt", "sources/m.c", "extra/e.txt"]
    skipped = ["binaries/win64/m.dll", "binaries/darwin64/m.dylib", "documentation/index.html"]
    fmu = tmp_path / "m.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        for name in kept + skipped:
            zf.writestr(name, "x" * 100)
    for folder in "xyz":  # as FmuInstance's mkdtemp folder
        (tmp_path / folder).mkdir()
    files = extract_zip(fmu, tmp_path / "x", select=needed_to_load)
    assert sorted(f.relative_to(tmp_path / "x").as_posix() for f in files) == sorted(kept)
    assert not (tmp_path / "x" / "documentation").exists() and not (tmp_path / "x" / "binaries" / "win64").exists()
    with pytest.raises(ArchiveLimitError, match=r"more than 800 bytes"):  # 900 bytes in all, 600 written
        extract_zip(fmu, tmp_path / "y", Limits(entry=10**9, total=800), select=needed_to_load)
    with zipfile.ZipFile(fmu, "a") as zf:
        zf.writestr("documentation/../../evil.txt", "x")
    with pytest.raises(ArchiveLimitError, match=r"escapes the extraction folder"):
        extract_zip(fmu, tmp_path / "z", select=needed_to_load)
    assert not any((tmp_path / "y").iterdir()) and not any((tmp_path / "z").iterdir())
    assert not (tmp_path / "evil.txt").exists()


@pytest.mark.parametrize("grid, key", [
    ('"plant.m" = { linspace = [20, 250, 100000000000] }', r'linspace\[2\] = 100000000000'),
    ('"plant.m" = { geomspace = [20, 250, 10000000000000] }', r'geomspace\[2\] = 10000000000000'),
    ('"plant.m" = { linspace = [20, 250, 1000] }\n"plant.b" = { linspace = [1e4, 3e4, 1000] }\n'
     '"plant.k" = { linspace = [1e4, 9e4, 1000] }', r"expands to more than 1000000 runs"),
])
def test_sweep_sizes_are_checked_before_allocating_even_with_dry_run(tmp_path, grid, key):
    from faults_helpers import SCENARIOS

    spec = tmp_path / "big.toml"
    spec.write_text(f'[sweep]\nname = "big"\nbase = "{SCENARIOS / "paper_step_200kg.toml"}"\n'
                    f"seed = 1\n[grid]\n{grid}\n")
    done = cli("sweep", str(spec), "--dry-run", cwd=tmp_path, timeout=60)
    _one_error(done, "sweep", r"big\.toml: ", key)


@pytest.mark.parametrize("edit", [
    lambda t: t.replace("communication_step = 1e-4", "communication_step = 5e-324"),
    lambda t: t.replace("communication_step = 1e-4", "communication_step = 1e-300"),
    lambda t: re.sub(r"(?m)^stop = .*$", "stop = 1e6", t),
], ids=["5e-324", "1e-300", "stop-1e6"])
def test_absurd_step_counts_give_one_line(fmus, tmp_path, edit):
    scenario = write_scenario(tmp_path, fmus, edit=edit)
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path, timeout=120)
    _one_error(done, "run", r"case\.toml")
    assert not looks_like_results(tmp_path / "out")


# --------------------------------------------------------------------------- names


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.replace('name = "position"', 'name = "../../x"'), r'plots\[0\]\.name = "\.\./\.\./x"'),
    (lambda t: t.replace('name = "position"', 'name = "/tmp/x"'), r'plots\[0\]\.name = "/tmp/x"'),
    (lambda t: t.replace('name = "position"', 'name = ".hidden"'), r'plots\[0\]\.name = "\.hidden"'),
    (lambda t: t.replace('name = "paper_step_200kg"', 'name = "../../x"'), r'scenario\.name = "\.\./\.\./x"'),
    (lambda t: t.replace('name = "paper_step_200kg"', 'name = ".."'), r'scenario\.name = "\.\."'),
    (lambda t: t.replace('name = "paper_step_200kg"', 'name = "a\\nb"'), r'scenario\.name'),
    (lambda t: t.replace("[components.reference]", "[components.\"re/f\"]").replace('"reference.', '"re/f.'),
     r"components\.re/f"),
], ids=["plot-dotdot", "plot-absolute", "plot-hidden", "scenario-dotdot", "scenario-dots", "scenario-newline",
        "component-slash"])
def test_names_used_as_paths_follow_one_rule(fmus, tmp_path, edit, key):
    work = tmp_path / "a" / "b"
    scenario = write_scenario(work, fmus, edit=edit)
    done = cli("run", str(scenario), "--quiet", cwd=work)
    _one_error(done, "run", r"case\.toml", key)
    assert sorted(p.name for p in tmp_path.rglob("*") if ".tmp" not in p.parts) == ["a", "b", "case.toml"]


@pytest.mark.parametrize("field", ["sweep", "variant"])
def test_sweep_and_variant_names_use_the_same_rule(tmp_path, field):
    from faults_helpers import SCENARIOS

    name = "../../x"
    text = (f'[sweep]\nname = "{name if field == "sweep" else "ok"}"\n'
            f'base = "{SCENARIOS / "paper_step_200kg.toml"}"\nseed = 1\n'
            '[grid]\n"plant.m" = [100.0, 200.0]\n')
    if field == "variant":
        text += f'[[variants]]\nname = "{name}"\n'
    spec = tmp_path / "s.toml"
    spec.write_text(text)
    done = cli("sweep", str(spec), "--dry-run", cwd=tmp_path)
    _one_error(done, "sweep", r"name = '\.\./\.\./x': not usable as a file name")


def test_plot_names_are_checked_for_scenarios_made_in_python(fmus, tmp_path):
    from dataclasses import replace

    from ehss_fmi.names import UnsafeNameError
    from ehss_fmi.run import run_scenario
    from ehss_fmi.scenario import PlotSpec, load_scenario

    scenario = load_scenario(write_scenario(tmp_path, fmus))
    evil = replace(scenario, plots=(PlotSpec("../../evil", "time", ("plant.x",)),))
    with pytest.raises(UnsafeNameError, match=r"plots\[0\]\.name = '\.\./\.\./evil'"):
        run_scenario(evil, tmp_path / "out", build=False)
    assert not (tmp_path / "out").exists() and not list(tmp_path.rglob("evil*"))


# --------------------------------------------------------------------------- the error line


def test_a_scenario_that_is_not_utf8(tmp_path):
    scenario = tmp_path / "latin1.toml"
    scenario.write_bytes('[scenario]\nname = "m\xfcller"\n'.encode("latin-1"))
    _one_error(cli("run", str(scenario), cwd=tmp_path), "run",
               r"latin1\.toml: not UTF-8 text \(byte 0xfc at line 2, offset 20\)")


def test_a_sweep_spec_that_is_not_utf8(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_bytes(b"[sweep]\nname = \"\xff\"\n")
    _one_error(cli("sweep", str(spec), "--dry-run", cwd=tmp_path), "sweep", r"s\.toml: .*not UTF-8 text")


def test_an_fmu_path_that_is_a_symlink_loop(fmus, tmp_path):
    (tmp_path / "EhssPlant.fmu").symlink_to(tmp_path / "EhssPlant.fmu")
    scenario = write_scenario(tmp_path, fmus, edit=lambda t: t.replace(f"{fmus}/EhssPlant.fmu", "EhssPlant.fmu"))
    _one_error(cli("run", str(scenario), "--out", "out", cwd=tmp_path), "run",
               r'case\.toml: components\.plant\.fmu = "EhssPlant\.fmu": cannot resolve the path')
    assert (tmp_path / "EhssPlant.fmu").is_symlink()  # not replaced by a built FMU


def test_a_scenario_file_that_is_a_symlink_loop(tmp_path):
    (tmp_path / "loop.toml").symlink_to(tmp_path / "loop.toml")
    _one_error(cli("run", "loop.toml", cwd=tmp_path), "run", r"loop\.toml: .*symbolic links")


def test_resume_on_a_binary_store(tmp_path):
    from faults_helpers import SCENARIOS

    spec = tmp_path / "s.toml"
    spec.write_text(f'[sweep]\nname = "s"\nbase = "{SCENARIOS / "paper_step_200kg.toml"}"\nseed = 1\n'
                    '[grid]\n"plant.m" = [100.0, 200.0]\n')
    out = tmp_path / "out"
    out.mkdir()
    blob = bytes(range(256)) * 64
    (out / "results.csv").write_bytes(blob)
    done = cli("sweep", str(spec), "--out", str(out), "--resume", "--workers", "1", "--quiet", cwd=tmp_path)
    _one_error(done, "sweep", r"out/results\.csv: not a results store of ehss-fmi sweep")
    assert (out / "results.csv").read_bytes() == blob  # never truncated


def _read_only(folder: Path) -> Path:
    folder.mkdir()
    folder.chmod(0o555)
    return folder


@pytest.mark.parametrize("command", ["sweep", "export-ssp", "run"])
def test_read_only_output_folders(fmus, tmp_path, command):
    scenario = write_scenario(tmp_path, fmus)
    ro = _read_only(tmp_path / "ro")
    if command == "sweep":
        spec = tmp_path / "s.toml"
        spec.write_text(f'[sweep]\nname = "s"\nbase = "{scenario}"\nseed = 1\n[grid]\n"plant.m" = [100.0]\n')
        args = ["sweep", str(spec), "--out", "ro/sweep", "--workers", "1", "--quiet"]
        where = r"ro/sweep: Permission denied"
    elif command == "export-ssp":
        args = ["export-ssp", str(scenario), "-o", "ro/system.ssp"]
        where = r"ro/system\.ssp: Permission denied"
    else:
        args = ["run", str(scenario), "--out", "ro/run", "--quiet"]
        where = r"ro/run: Permission denied"
    try:
        done = cli(*args, cwd=tmp_path, read_only_aware=True)
    finally:
        ro.chmod(0o755)
    _one_error(done, command, where)
    assert list(ro.iterdir()) == []


def test_a_missing_project_fmu_in_a_missing_folder_is_not_built(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus, edit=lambda t: t.replace(f"{fmus}/EhssPlant.fmu", "typo/EhssPlant.fmu"))
    _one_error(cli("run", str(scenario), "--out", "out", cwd=tmp_path), "run",
               r"components\.plant\.fmu: no such FMU file", r"typo/EhssPlant\.fmu")
    assert not (tmp_path / "typo").exists()


def test_a_missing_project_fmu_is_built_with_one_note(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus, edit=lambda t: t.replace(f"{fmus}/Reference.fmu", "Reference.fmu"))
    done = cli("run", str(scenario), "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    # an expected first build: a note naming the FMU and its folder, once, no warning
    notes = re.findall(r"ehss-fmi: note: case\.toml: built the missing project FMU\(s\) Reference in "
                       + re.escape(str(tmp_path.resolve())) + "/", done.stderr)
    assert len(notes) == 1, done.stderr
    assert "WARNING" not in done.stderr
    assert zipfile.is_zipfile(tmp_path / "Reference.fmu")


def test_debug_shows_the_traceback(tmp_path):
    scenario = tmp_path / "latin1.toml"
    scenario.write_bytes(b"\xff")
    plain = cli("run", str(scenario), cwd=tmp_path)
    debug = cli("run", str(scenario), "--debug", cwd=tmp_path)
    assert TRACEBACK not in plain.stderr and TRACEBACK in debug.stderr
    assert error_lines(plain.stderr, "run") == error_lines(debug.stderr, "run")
    assert debug.returncode == plain.returncode == 1


def test_dask_errors_are_one_line():
    """A CommClosedError (as after a worker restart) at the boundary, and any exception
    raised inside numpy: named after the library, never a traceback."""
    import numpy as np
    from distributed.comm.core import CommClosedError

    from ehss_fmi.cli import describe_error

    text = describe_error(CommClosedError("in <TCP (closed) ConnectionPool.gather local=tcp://127.0.0.1:1>: "
                                          "Stream is closed"), Path("spec.toml"))
    assert text.startswith("spec.toml: Dask: CommClosedError: in <TCP (closed)")
    assert "continue with --resume" in text
    try:
        np.zeros((1 << 62, 1 << 62))
    except (ValueError, MemoryError) as exc:
        text = describe_error(exc, Path("case.toml"))
    assert text.startswith("case.toml: ") and "\n" not in text
    assert os.linesep not in text


def _ssp_with(fmus, tmp_path, replace_plant=None):
    """An SSP of the short scenario (exported through the API), its plant FMU optionally
    replaced by another file."""
    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import export_ssp

    path = export_ssp(load_scenario(write_scenario(tmp_path, fmus)), tmp_path / "system.ssp",
                      build=False, native_loader=False)
    if replace_plant is None:
        return path
    rebuilt = tmp_path / "bomb.ssp"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = replace_plant.read_bytes() if info.filename.endswith("EhssPlant.fmu") else src.read(info)
            dst.writestr(info, data)
    return rebuilt


def test_an_fmu_inside_an_ssp_counts_with_its_uncompressed_size(fmus, tmp_path):
    (tmp_path / "b").mkdir()
    bomb = zip_with_zeros(fmus / "EhssPlant.fmu", tmp_path / "b" / "EhssPlant.fmu", 300 * 1024**2)
    ssp = _ssp_with(fmus, tmp_path, bomb)
    with zipfile.ZipFile(ssp) as zf:  # the archive itself declares only a few MB
        assert sum(i.file_size for i in zf.infolist()) < 5_000_000
    done = cli("run", str(ssp), "--out", "out", "--quiet", cwd=tmp_path)
    _one_error(done, "run", r"bomb\.ssp", r"EhssPlant\.fmu \[resources/zeros\.bin\]",
               r"expands to 300 MiB")
    assert not list((tmp_path / ".tmp").iterdir()) and not looks_like_results(tmp_path / "out")


def test_the_ssp_total_counts_the_nested_fmus_content(fmus, tmp_path):
    ssp = _ssp_with(fmus, tmp_path)
    with zipfile.ZipFile(ssp) as zf:
        declared = sum(i.file_size for i in zf.infolist())
    assert declared < 2 * 1024**2  # three FMUs of ~0.25 MB compressed, ~0.78 MB unpacked each
    done = cli("run", str(ssp), "--out", "out", "--quiet", cwd=tmp_path, env={"EHSS_FMI_MAX_UNPACKED": "2MiB"})
    _one_error(done, "run", r"system\.ssp", r"the archive expands to more than 2 MiB")
    assert cli("run", str(ssp), "--out", "out", "--quiet", cwd=tmp_path).returncode == 0


def test_a_bad_limit_in_the_environment_is_one_line(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus)
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path, env={"EHSS_FMI_MAX_UNPACKED": "lots"})
    _one_error(done, "run", r"error: \$EHSS_FMI_MAX_UNPACKED = 'lots': 'lots' is not a size")
    assert not looks_like_results(tmp_path / "out")
