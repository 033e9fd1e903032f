"""Class 1: a run's directory appears complete or not at all; one writer at a time.

Each case runs ``ehss-fmi run`` in a fresh process on a 0.02 s scenario (200 steps) and
checks the output folder with :func:`faults_helpers.published` (every file the manifest
lists exists with its recorded size and SHA-256) and with file hashes of earlier runs.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import textwrap

import pytest

from faults_helpers import (TRACEBACK, cli, environment, error_lines, extraction_dirs, looks_like_results,
                            published, write_scenario)


def _hashes(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_run_publishes_a_manifest_of_its_files(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus)
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out"
    manifest = json.loads((out / "manifest.json").read_text())
    listed = set(manifest["files"])
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - {"manifest.json"}
    assert listed == on_disk and {"results.csv", "summary.json", "figures/x.png"} <= listed
    for name, meta in manifest["files"].items():
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == meta["sha256"]
    assert manifest["source"] == str(scenario.name) or manifest["source"].endswith("case.toml")
    # nothing beside the output folder but the scenario and the private temp folder
    assert sorted(p.name for p in tmp_path.iterdir()) == [".tmp", "case.toml", "out"]
    assert not list((tmp_path / ".tmp").iterdir())


def test_a_failing_run_leaves_the_earlier_run_unchanged_and_says_so(fmus, tmp_path):
    good = write_scenario(tmp_path, fmus)
    assert cli("run", str(good), "--out", "out", "--quiet", cwd=tmp_path).returncode == 0
    before = _hashes(tmp_path / "out")
    bad = write_scenario(tmp_path, fmus, edit=lambda t: t.replace("m = 200.0", "m = -1.0"), file="bad.toml")
    done = cli("run", str(bad), "--out", "out", "--quiet", cwd=tmp_path)
    assert done.returncode == 1
    assert len(error_lines(done.stderr, "run")) == 1
    assert "out still holds an earlier run" in done.stderr and "case.toml" in done.stderr
    assert _hashes(tmp_path / "out") == before  # the earlier run's files, byte for byte
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["parameters"]["plant"]["m"] == 200.0


def test_a_second_writer_is_refused_naming_the_holder(fmus, tmp_path):
    """The lock is held by this test process (as a first run would hold it)."""
    from ehss_fmi.atomic import OutputDirectory

    scenario = write_scenario(tmp_path, fmus)
    with OutputDirectory(tmp_path / "out"):
        done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    (line,) = error_lines(done.stderr, "run")
    import os

    assert f"out: in use by pid {os.getpid()} (" in line and "since" in line
    assert not looks_like_results(tmp_path / "out")
    # released: the next run goes through
    assert cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path).returncode == 0


def test_two_concurrent_runs_never_mix_their_files(fmus, tmp_path):
    a = write_scenario(tmp_path, fmus, stop=0.3, file="a.toml")
    b = write_scenario(tmp_path, fmus, stop=0.02, edit=lambda t: t.replace("m = 200.0", "m = 75.0"), file="b.toml")
    env = environment(tmp_path / ".tmp")
    first = subprocess.Popen([sys.executable, "-m", "ehss_fmi.cli", "run", str(a), "--out", "out", "--quiet"],
                             cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    try:
        from faults_helpers import wait_for

        assert wait_for(lambda: (tmp_path / ".out.lock").exists())
        second = cli("run", str(b), "--out", "out", "--quiet", cwd=tmp_path)
    finally:
        first.communicate(timeout=300)
    assert first.returncode == 0
    assert second.returncode == 1 and "in use by pid" in second.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["parameters"]["plant"]["m"] == 200.0 and published(tmp_path / "out")


def test_sigkill_while_figures_are_written_leaves_nothing_that_looks_complete(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus)
    script = textwrap.dedent(f"""
        import os, signal, sys
        from ehss_fmi import figures
        original, count = figures.save_figure, [0]
        def save_then_die(fig, path):
            written = original(fig, path)
            count[0] += 1
            if count[0] == 3:
                os.kill(os.getpid(), signal.SIGKILL)
            return written
        figures.save_figure = save_then_die
        from ehss_fmi.cli import main
        sys.exit(main(["run", {str(scenario)!r}, "--out", "out", "--quiet"]))
    """)
    # the figures drawn in the run's process (EHSS_FMI_FIGURE_WORKERS=0), which the hook kills
    in_process = {"EHSS_FMI_FIGURE_WORKERS": "0"}
    # unsupervised (EHSS_FMI_SUPERVISE=0): the process dies, its stage stays until the next run
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          env=environment(tmp_path / ".tmp", {"EHSS_FMI_SUPERVISE": "0", **in_process}), timeout=300)
    assert done.returncode == -9, done.stderr
    assert not (tmp_path / "out").exists()
    assert list(tmp_path.glob(".out.stage-*"))  # the killed run's hidden staging folder
    # the next run removes what the killed one left and publishes
    assert cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path).returncode == 0
    assert published(tmp_path / "out") and not list(tmp_path.glob(".out.*"))
    # supervised (the default): the supervisor says so in one line and removes the stage
    before = _hashes(tmp_path / "out")
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          env=environment(tmp_path / ".tmp", in_process), timeout=300)
    assert done.returncode == 1, done.stderr
    lines = error_lines(done.stderr, "run")  # the earlier run of `out` is named, and kept
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"ehss-fmi run: error: {scenario}: the process died outside any FMI call: "
                               f"SIGKILL (killed); out still holds an earlier run ({scenario}, finished "), lines
    assert lines[0].endswith("), left unchanged"), lines
    assert _hashes(tmp_path / "out") == before and published(tmp_path / "out")
    assert not list(tmp_path.glob(".out.*")) and not extraction_dirs(tmp_path / ".tmp")


def test_a_folder_of_the_user_is_never_replaced(fmus, tmp_path):
    scenario = write_scenario(tmp_path, fmus)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    done = cli("run", str(scenario), "--out", "mine", "--quiet", cwd=tmp_path)
    assert done.returncode == 1 and TRACEBACK not in done.stderr
    assert "holds no manifest.json" in error_lines(done.stderr, "run")[0]
    assert sorted(p.name for p in mine.iterdir()) == ["thesis.tex"]


@pytest.mark.parametrize("umask, file_mode, dir_mode", [(0o022, 0o644, 0o755), (0o077, 0o600, 0o700),
                                                        (0o002, 0o664, 0o775)])
def test_modes_follow_the_umask(fmus, tmp_path, umask, file_mode, dir_mode):
    """Results, figures, manifest, the output folder and FMUs built by the run."""
    import shutil

    own = tmp_path / "fmus"
    own.mkdir()
    for f in fmus.glob("*.fmu"):
        shutil.copy(f, own / f.name)
    (own / "Reference.fmu").unlink()  # rebuilt by the run (a project FMU, missing)
    scenario = write_scenario(tmp_path, own)
    done = cli("run", str(scenario), "--out", "out", cwd=tmp_path, umask=umask)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out"
    for path in [out / "results.csv", out / "summary.json", out / "manifest.json",
                 out / "figures" / "x.png", own / "Reference.fmu"]:
        assert path.stat().st_mode & 0o777 == file_mode, path
    for path in (out, out / "figures"):
        assert path.stat().st_mode & 0o777 == dir_mode, path
    assert "built the missing project FMU(s) Reference in" in done.stderr
