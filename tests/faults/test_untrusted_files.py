"""Issue 21, files and locks: a user's files are never lost, a planted file never redirects
a write.

Pure units on :class:`ehss_fmi.atomic.OutputDirectory` (no simulation: the staging body
writes a few files), one CLI round trip (`run` over an earlier run plus a note, then
`--force`), `export-ssp` onto its own inputs, and the removal of extraction folders that
killed processes left in ``$TMPDIR``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from ehss_fmi.atomic import OutputDirectory, OutputError, foreign_file, read_manifest
from faults_helpers import cli, error_lines, published, write_scenario


def _publish(out, files: dict[str, str]) -> None:
    """Publish ``files`` (relative name -> text) as a run would."""
    with OutputDirectory(out) as output, output.staging() as stage:
        for name, text in files.items():
            (stage / name).parent.mkdir(parents=True, exist_ok=True)
            (stage / name).write_text(text)


# --------------------------------------------------------------------------- the lock


def test_a_symlink_at_the_lock_path_is_refused_and_its_target_untouched(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("the user's data")
    (tmp_path / ".out.lock").symlink_to(victim)
    with pytest.raises(OutputError) as caught:
        OutputDirectory(tmp_path / "out").acquire()
    assert "lock" in str(caught.value) and "is a symbolic link" in str(caught.value)
    assert str(tmp_path / "out") in str(caught.value)
    assert victim.read_text() == "the user's data"
    assert (tmp_path / ".out.lock").is_symlink() and not (tmp_path / "out").exists()


def test_a_dangling_symlink_at_the_lock_path_creates_nothing(tmp_path):
    (tmp_path / ".out.lock").symlink_to(tmp_path / "created-by-the-lock")
    with pytest.raises(OutputError, match="is a symbolic link"):
        OutputDirectory(tmp_path / "out").acquire()
    assert not (tmp_path / "created-by-the-lock").exists()


def test_a_hard_link_at_the_lock_path_is_refused(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text('{"pid": 1, "command": "x", "since": "y"}')  # even a record-like file
    os.link(victim, tmp_path / ".out.lock")
    with pytest.raises(OutputError, match="2 hard links"):
        OutputDirectory(tmp_path / "out").acquire()
    assert victim.read_text() == '{"pid": 1, "command": "x", "since": "y"}'


@pytest.mark.parametrize("content", ["my notes\n", "[1, 2]", "{\"pid\": 3}"])
def test_a_foreign_file_at_the_lock_path_is_refused_unchanged(tmp_path, content):
    (tmp_path / ".out.lock").write_text(content)
    with pytest.raises(OutputError, match="is not a lock record of ehss-fmi"):
        OutputDirectory(tmp_path / "out").acquire()
    assert (tmp_path / ".out.lock").read_text() == content


def test_a_fifo_at_the_lock_path_is_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / ".out.lock")
    with pytest.raises(OutputError, match="is not a regular file"):
        OutputDirectory(tmp_path / "out").acquire()


@pytest.mark.parametrize("content", ["", '{"pid": 999999999, "command": "ehss-fmi run a.toml", "since": "x"}'])
def test_a_lock_left_by_a_killed_writer_is_taken_over(tmp_path, content):
    (tmp_path / ".out.lock").write_text(content)  # empty: killed before it wrote its record
    with OutputDirectory(tmp_path / "out") as output:
        record = json.loads((tmp_path / ".out.lock").read_text())
        assert record["pid"] == os.getpid() and output.lock_path.exists()
    assert not (tmp_path / ".out.lock").exists()


# --------------------------------------------------------------------------- ownership


def test_an_earlier_run_alone_is_replaced(tmp_path):
    out = tmp_path / "out"
    _publish(out, {"results.csv": "1\n", "figures/x.png": "png"})
    _publish(out, {"results.csv": "2\n"})
    assert (out / "results.csv").read_text() == "2\n" and not (out / "figures").exists()
    assert set(read_manifest(out)["files"]) == {"results.csv"}


@pytest.mark.parametrize("extra, phrase", [
    ("notes.txt", "holds 'notes.txt', which no ehss-fmi run wrote there"),
    ("figures/mine.png", "holds 'figures/mine.png', which no ehss-fmi run wrote there"),
    ("fmus/EhssPlant.fmu", "holds 'fmus/EhssPlant.fmu'"),
])
def test_an_earlier_run_plus_a_users_file_is_not_replaced(tmp_path, extra, phrase):
    out = tmp_path / "out"
    _publish(out, {"results.csv": "1\n", "figures/x.png": "png"})
    (out / extra).parent.mkdir(parents=True, exist_ok=True)
    (out / extra).write_text("precious")
    with pytest.raises(OutputError) as caught:
        _publish(out, {"results.csv": "2\n"})
    assert phrase in str(caught.value) and "--force" in str(caught.value)
    assert (out / extra).read_text() == "precious" and (out / "results.csv").read_text() == "1\n"
    assert not list(tmp_path.glob(".out.*"))  # no stage, no lock left


def test_an_edited_result_and_a_planted_link_count_as_the_users(tmp_path):
    out = tmp_path / "out"
    _publish(out, {"results.csv": "1.0\n", "summary.json": "{}"})
    (out / "results.csv").write_text("1.5\n")  # same size, other content
    assert "holds 'results.csv', changed since the run that wrote it" in foreign_file(out, read_manifest(out))
    (out / "results.csv").write_text("1.0\n")
    assert foreign_file(out, read_manifest(out)) is None
    (out / "link").symlink_to(tmp_path)
    assert "holds 'link' (not a regular file)" in foreign_file(out, read_manifest(out))


def test_force_replaces_a_folder_of_the_users(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("x")
    with pytest.raises(OutputError, match="holds no manifest.json.*--force"):
        _publish(out, {"a": "1"})
    with OutputDirectory(out, force=True) as output, output.staging() as stage:
        (stage / "a").write_text("1")
    assert sorted(p.name for p in out.iterdir()) == ["a", "manifest.json"]


def test_validate_and_reproduce_refuse_a_users_folder_before_any_work(tmp_path):
    from ehss_fmi import validation
    from ehss_fmi.reproduce import reproduce

    out = tmp_path / "out"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(OutputError, match="holds no manifest.json"):
        validation.run_validation(validation.quick_settings(), out)
    with pytest.raises(OutputError, match="holds no manifest.json"):
        reproduce(out)
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]


def test_run_over_an_earlier_run_with_a_note_refuses_then_force_replaces(fmus, tmp_path):
    from ehss_fmi.run import run_scenario
    from ehss_fmi.scenario import load_scenario

    scenario = write_scenario(tmp_path, fmus)
    run_scenario(load_scenario(scenario), tmp_path / "out", figures=False)  # the earlier run
    (tmp_path / "out" / "notes.md").write_text("my notes")
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path)
    assert done.returncode == 1
    (line,) = error_lines(done.stderr, "run")
    assert "out: holds 'notes.md', which no ehss-fmi run wrote there" in line and "--force" in line
    assert (tmp_path / "out" / "notes.md").read_text() == "my notes"
    run_scenario(load_scenario(scenario), tmp_path / "out", figures=False, force=True)  # as --force does
    assert published(tmp_path / "out") and not (tmp_path / "out" / "notes.md").exists()


def test_an_output_that_holds_or_is_an_input_is_refused_even_with_force(fmus, tmp_path):
    from ehss_fmi.run import run_scenario
    from ehss_fmi.scenario import load_scenario

    inside = tmp_path / "out"
    scenario = load_scenario(write_scenario(inside, fmus))
    with pytest.raises(OutputError, match=r"holds the scenario .*an input of this command"):
        run_scenario(scenario, inside, force=True)
    assert sorted(p.name for p in inside.iterdir()) == ["case.toml"]


def test_export_ssp_never_replaces_its_scenario_or_an_fmu(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus)
    text = scenario.read_text()
    plant = fmus / "EhssPlant.fmu"
    before = plant.read_bytes()
    (tmp_path / "alias.fmu").symlink_to(plant)
    os.link(scenario, tmp_path / "hard.toml")
    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import export_ssp

    done = cli("export-ssp", str(scenario), "-o", str(scenario), cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    (line,) = error_lines(done.stderr, "export-ssp")
    assert "case.toml: is the scenario (" in line and "never replaces an input" in line
    for output, what in [(plant, "components.plant.fmu"), (tmp_path / "alias.fmu", "components.plant.fmu"),
                         (tmp_path / "hard.toml", "the scenario")]:
        with pytest.raises(OutputError, match=f"is {what} \\(.*never replaces an input"):
            export_ssp(load_scenario(scenario), output)
    assert scenario.read_text() == text and plant.read_bytes() == before


# --------------------------------------------------------------------------- $TMPDIR


def test_stale_extraction_folders_of_dead_processes_are_removed_with_a_note(tmp_path, caplog):
    from ehss_fmi.master.fmi import remove_stale_extractions

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        stale = tmp_path / f"ehss_p{dead}_plant_ab12cd"
        live = tmp_path / f"ehss_p{sleeper.pid}_plant_ef34gh"
        mine = tmp_path / f"ehss_p{os.getpid()}_plant_ij56kl"
        other = tmp_path / "ehss_probe_xyz"  # not an extraction folder: never touched
        for folder in (stale, live, mine, other):
            (folder / "binaries").mkdir(parents=True)
            (folder / "binaries" / "lib.so").write_bytes(bytes(300_000))
        (tmp_path / f"ehss_p{dead}_file_x").write_text("a file, not a folder")
        with caplog.at_level("INFO", logger="ehss_fmi.master.cleanup"):  # a note
            removed = remove_stale_extractions(tmp_path)
    finally:
        sleeper.kill()
        sleeper.wait()
    assert removed == [stale] and not stale.exists()
    assert live.exists() and mine.exists() and other.exists()
    assert (tmp_path / f"ehss_p{dead}_file_x").exists()
    assert f"removed 1 FMU extraction folder(s) (0.3 MB) that killed runs left in {tmp_path}" in caplog.text


def test_a_stale_folder_removed_meanwhile_by_another_process_is_no_error(tmp_path, monkeypatch):
    """The supervisor of a crashed run, or another run, may remove a stale folder while
    this process measures it (a sweep: two workers' runs): what vanished counts 0 bytes.
    It was a FileNotFoundError naming the other run's folder (`.../binaries`), raised out
    of the FMU's instantiation: the run failed (once in about 20 sweeps of crashing runs)."""
    import shutil
    from pathlib import Path

    from ehss_fmi.master import fmi

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f"ehss_p{dead}_plant_ab12cd"
    (stale / "binaries" / "linux64").mkdir(parents=True)
    (stale / "binaries" / "linux64" / "lib.so").write_bytes(bytes(1000))
    (stale / "modelDescription.xml").write_text("<fmiModelDescription/>")
    scandir = os.scandir

    def removed_just_before(path="."):  # the other remover wins the race into the folder
        if isinstance(path, (str, os.PathLike)) and Path(path) == stale / "binaries":
            shutil.rmtree(stale, ignore_errors=True)
        return scandir(path)

    monkeypatch.setattr(fmi.os, "scandir", removed_just_before)
    assert fmi.remove_stale_extractions(tmp_path) == [stale]  # no error; gone (counted: it was stale)
    assert not stale.exists()
