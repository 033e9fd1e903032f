"""Issue 21, sweep stores: everything is checked before anything in ``--out`` is written.

The stores are written here as a finished sweep leaves them (``results.csv`` with the
exact metrics of ``tests/sweep/runners.analytic``, ``store.json``, ``spec.toml``,
``summary.json``), so that no Dask cluster is needed: every refusal happens before the
cluster would start. Each refusal is checked byte for byte against the folder before.
"""

from __future__ import annotations

import hashlib
import sys
import time
import tracemalloc
from pathlib import Path

import pytest

from ehss_fmi.sweep.cases import Case, definition_hash, expand
from ehss_fmi.sweep.cli import EXIT_ERROR, EXIT_OK, main
from ehss_fmi.sweep.errors import StoreError
from ehss_fmi.sweep.spec import load_spec
from ehss_fmi.sweep.store import IDENTITY_NAME, ResultStore, RunResult, Status, identity_record

SWEEP_TESTS = Path(__file__).resolve().parents[1] / "sweep"
sys.path.insert(0, str(SWEEP_TESTS))
from runners import analytic  # noqa: E402

SPEC = """[sweep]
name = "st"
base = "base.toml"
seed = 5
metrics = ["settling_time", "u_sign_changes"]
[grid]
"plant.m" = [20.0, 75.0, 200.0]
[[variants]]
name = "smc"
[[variants]]
name = "pid"
"""


def _digest(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _finished(tmp_path: Path, spec_text: str = SPEC, runs: int | None = None) -> tuple[Path, Path]:
    """A spec and the --out folder of a finished sweep of it (``runs`` stored)."""
    (tmp_path / "base.toml").write_text("# stand-in scenario\n")
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(spec_text)
    spec = load_spec(spec_path)
    out = tmp_path / "sw"
    out.mkdir()
    store = ResultStore(out / "results.csv", spec.varied, spec.metrics)
    with store:
        for case in expand(spec)[:runs]:
            store.append(case, RunResult(case.run_id, Status.OK, None, 0.5, "tcp://w",
                                         {m: analytic(case)[m] for m in spec.metrics}))
    (out / IDENTITY_NAME).write_text(identity_record(spec.name, definition_hash(spec), store.columns))
    (out / "spec.toml").write_text(spec_text)
    (out / "summary.json").write_text('{"name": "st"}\n')
    return spec_path, out


def _sweep(spec: Path, out: Path, *extra: str) -> int:
    return main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet",
                 "--runner", "runners:analytic", "--worker-path", str(SWEEP_TESTS), *extra])


def _refused(capsys, spec, out, *extra, pattern: str) -> str:
    before = _digest(out)
    assert _sweep(spec, out, *extra) == EXIT_ERROR
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("ehss-fmi sweep: error:")]
    assert len(lines) == 1, err
    assert pattern in lines[0], lines[0]
    assert _digest(out) == before  # summary.json kept, spec.toml not overwritten
    return lines[0]


def _edit(out: Path, column: str, value: str, row: int = 0) -> None:
    """Set one field of a stored row, as a hand edit would."""
    path = out / "results.csv"
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    fields = lines[1 + row].split(",")
    fields[header.index(column)] = value
    lines[1 + row] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- check first


def test_a_complete_store_resumes_without_running(tmp_path, capsys):
    spec, out = _finished(tmp_path)
    assert _sweep(spec, out, "--resume") == EXIT_OK, capsys.readouterr().err
    assert len(ResultStore(out / "results.csv", ("plant.m",), ("settling_time", "u_sign_changes")).rows()) == 6


def test_a_rerun_without_resume_changes_nothing(tmp_path, capsys):
    spec, out = _finished(tmp_path)
    _refused(capsys, spec, out, pattern="already holds results: resume the sweep (--resume)")


@pytest.mark.parametrize("column, value, pattern", [
    ("status", "weird", "line 3: status = 'weird': not 'ok' or 'failed'"),
    ("settling_time", "garbage", "line 3: settling_time = 'garbage': not empty or a finite number"),
    ("settling_time", "inf", "line 3: settling_time = inf: not empty or a finite number"),
    ("u_sign_changes", "nan", "line 3: u_sign_changes = nan: not empty or a finite number"),
    ("wall_time_s", "-0.5", "line 3: wall_time_s = -0.5: not empty or a duration >= 0"),
    ("status", "failed", "line 3: error = None: a failed run names its error"),
    ("run_id", "1234", "line 3: run_id = '1234': not a run id"),
    ("index", "-1", "line 3: index = -1: not an integer >= 0"),
    ("draw", "x", "line 3: draw = 'x': not empty or an integer >= 0"),
])
def test_a_hand_edited_row_is_refused_naming_line_and_value(tmp_path, capsys, column, value, pattern):
    spec, out = _finished(tmp_path)
    _edit(out, column, value, row=1)
    line = _refused(capsys, spec, out, "--resume", pattern=pattern)
    assert "results.csv: line 3" in line and "edited" in line


@pytest.mark.parametrize("column, value, pattern", [
    ("plant.m", "21.0", "plant.m = 21.0, but run "),
    ("variant", "pid", "variant = 'pid', but run "),
])
def test_an_edited_run_definition_is_refused(tmp_path, capsys, column, value, pattern):
    spec, out = _finished(tmp_path)
    _edit(out, column, value)
    _refused(capsys, spec, out, "--resume", pattern=pattern)


def test_another_specs_store_with_the_same_columns_is_refused(tmp_path, capsys):
    spec, out = _finished(tmp_path)
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace("seed = 5", "seed = 6"))  # same columns, other runs
    _refused(capsys, other, out, "--resume", pattern="the store was written by another spec")
    (out / IDENTITY_NAME).unlink()  # a store of an earlier version: its rows tell
    other.write_text(SPEC.replace("[20.0, 75.0, 200.0]", "[30.0, 75.0, 200.0]"))
    _refused(capsys, other, out, "--resume", pattern="is not a run of this spec")


def test_a_grown_spec_resumes_its_store(tmp_path, capsys):
    spec, out = _finished(tmp_path)
    original = definition_hash(load_spec(spec))
    spec.write_text(SPEC.replace("[20.0, 75.0, 200.0]", "[20.0, 75.0, 200.0, 250.0]"))
    grown = load_spec(spec)
    store = ResultStore(out / "results.csv", grown.varied, grown.metrics)
    store.check_against(expand(grown))  # the 6 stored runs are runs of the grown spec
    assert definition_hash(grown) == original


def test_a_utf8_bom_is_read_not_misreported(tmp_path, capsys):
    spec, out = _finished(tmp_path)
    path = out / "results.csv"
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))  # a spreadsheet's save
    assert _sweep(spec, out, "--resume") == EXIT_OK, capsys.readouterr().err
    store = ResultStore(path, ("plant.m",), ("settling_time", "u_sign_changes"))
    assert [r["plant.m"] for r in store.rows()] == [20.0, 20.0, 75.0, 75.0, 200.0, 200.0]


def test_out_pointing_at_a_run_folder_is_refused(tmp_path, capsys):
    spec, _ = _finished(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    (run / "manifest.json").write_text('{"kind": "ehss-fmi output", "files": {}}')
    (run / "results.csv").write_text("time,plant.x\n0.0,0.0\n")
    _refused(capsys, spec, run, pattern="holds manifest.json: it is the output folder of an ehss-fmi run")


def test_a_folder_with_other_files_is_refused_unless_forced(tmp_path, capsys):
    spec, out = _finished(tmp_path, runs=2)
    (out / "notes.txt").write_text("mine")
    _refused(capsys, spec, out, "--resume", pattern="holds 'notes.txt', which no sweep wrote there")
    (out / "notes.txt").unlink()
    (out / "figures").mkdir()
    (out / "figures" / "draft.pdf").write_text("mine")
    _refused(capsys, spec, out, "--resume", pattern="holds 'figures/draft.pdf'")


@pytest.mark.parametrize("option, value", [("--max-runs", "-3"), ("--max-runs", "0"),
                                           ("--max-in-flight", "-1"), ("--max-in-flight", "0")])
def test_negative_or_zero_counts_are_refused(tmp_path, capsys, option, value):
    spec, out = _finished(tmp_path, runs=2)
    before = _digest(out)
    with pytest.raises(SystemExit) as stop:
        _sweep(spec, out, "--resume", option, value)
    assert stop.value.code == 2
    assert f"argument {option}: {value}: must be at least 1" in capsys.readouterr().err
    assert _digest(out) == before


def test_a_base_that_fails_validation_is_refused_before_anything(fmus, tmp_path, capsys):
    from faults_helpers import write_scenario

    base = write_scenario(tmp_path, fmus, edit=lambda t: t.replace('target = "plant.u"', 'target = "plant.uu"'))
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[sweep]\nname = "b"\nbase = "{base.name}"\nseed = 1\n[grid]\n"plant.m" = [100.0, 200.0]\n')
    out = tmp_path / "sw"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert f"ehss-fmi sweep: error: {spec}: variant 'base' ({base})" in err
    assert "connections[8].target: component 'plant' (EhssPlant) has no variable 'uu'" in err
    assert not out.exists() and not (tmp_path / ".sw.lock").exists()


# --------------------------------------------------------------------------- the tail


def _case(i: int, name: str) -> Case:
    return Case(index=i, run_id=f"{i:016x}", variant="v", scenario="/x.toml",
                parameters=(("plant.name", name),), fixed=(), fmus=(), seed=i, draw=None,
                metrics=("settling_time",))


def test_a_cut_after_a_newline_inside_a_quoted_value_drops_exactly_that_row(tmp_path):
    path = tmp_path / "r.csv"
    store = ResultStore(path, ("plant.name",), ("settling_time",))
    with store:
        for i, name in enumerate(["a", "two\nlines", "b"]):
            store.append(_case(i, name), RunResult(f"{i:016x}", Status.OK, None, 0.1, None,
                                                   {"settling_time": 0.1 * i}))
    whole = path.read_bytes()
    path.write_bytes(whole[: whole.index(b"two\n") + 4])  # cut after the newline in the quotes
    assert [r["plant.name"] for r in store.rows()] == ["a"]
    with store:  # reopened for appending: exactly the cut row goes
        pass
    header_and_a = whole.index(b"\n", whole.index(b"\n") + 1) + 1
    assert path.read_bytes() == whole[:header_and_a]
    assert [r["plant.name"] for r in store.rows()] == ["a"]
    path.write_bytes(whole)
    assert [r["plant.name"] for r in store.rows()] == ["a", "two\nlines", "b"]


def test_damage_before_the_tail_is_refused_not_repaired(tmp_path):
    path = tmp_path / "r.csv"
    store = ResultStore(path, ("plant.name",), ("settling_time",))
    with store:
        for i in range(3):
            store.append(_case(i, "x"), RunResult(f"{i:016x}", Status.OK, None, 0.1, None, {"settling_time": 1.0}))
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:2] + [lines[2][:20] + "\n"] + lines[3:]))
    before = path.read_bytes()
    with pytest.raises(StoreError, match=f"line 3: 3 fields, expected {len(store.columns)}"):
        store.rows()
    assert path.read_bytes() == before


# --------------------------------------------------------------------------- dry run


def test_dry_run_of_thirty_huge_axes_is_refused_without_building_them(tmp_path, capsys):
    (tmp_path / "base.toml").write_text("#\n")
    axes = "".join(f'"plant.p{i}" = {{ linspace = [1.0, 2.0, 1000000] }}\n' for i in range(30))
    spec = tmp_path / "big.toml"
    spec.write_text(f'[sweep]\nname = "big"\nbase = "base.toml"\nseed = 1\n[grid]\n{axes}')
    tracemalloc.start()
    started = time.perf_counter()
    try:
        assert main(["sweep", str(spec), "--dry-run"]) == EXIT_ERROR
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - started < 20  # 1 axis of 1e6 floats is built: ~0.5 s
    assert peak < 200e6  # one axis (1e6 floats as a tuple ~ 56 MB), never 30 (1.2 GB)
    assert 'grid."plant.p1".linspace[2] = 1000000: with the axes before it, the grid expands to more than 1000000 runs' \
        in capsys.readouterr().err


def test_dry_run_of_a_million_draws_counts_without_drawing(tmp_path, capsys):
    (tmp_path / "base.toml").write_text("#\n")
    spec = tmp_path / "mc.toml"
    spec.write_text('[sweep]\nname = "mc"\nbase = "base.toml"\nseed = 1\n[monte_carlo]\ndraws = 1000000\n'
                    '[monte_carlo.parameters]\n"plant.m" = { distribution = "uniform", low = 20.0, high = 250.0 }\n')
    tracemalloc.start()
    try:
        assert main(["sweep", str(spec), "--dry-run"]) == EXIT_OK
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert capsys.readouterr().out.strip() == "mc: 1000000 runs (1 variant(s) x 1 grid point(s) x 1000000 draw(s))"
    assert peak < 20e6  # nothing per run (the 62 s, 625 MB of expanding 1e6 cases)
