"""The CSV results store: exact round trip, one line per row, torn rows, headers."""

from __future__ import annotations

from pathlib import Path

import pytest

from ehss_fmi.sweep.cases import Case
from ehss_fmi.sweep.errors import StoreError
from ehss_fmi.sweep.store import ResultStore, RunResult, Status, one_line

METRICS = ("settling_time", "reaching_time", "u_sign_changes")


def case(i: int, m: float) -> Case:
    return Case(index=i, run_id=f"{i:016x}", variant="smc", scenario="/x.toml",
                parameters=(("plant.m", m),), fixed=(), fmus=(), seed=1000 + i, draw=None,
                metrics=METRICS)


def ok(c: Case, settling: float) -> RunResult:
    return RunResult(c.run_id, Status.OK, None, 0.25, "tcp://w",
                     {"settling_time": settling, "reaching_time": None, "u_sign_changes": 3})


def test_round_trip_is_exact(tmp_path: Path):
    store = ResultStore(tmp_path / "r.csv", ("plant.m",), METRICS)
    awkward = 0.1 + 0.2  # 0.30000000000000004
    with store:
        store.append(case(0, 20.0), ok(case(0, 20.0), awkward))
        store.append(case(1, 1 / 3), RunResult("0000000000000001", Status.FAILED,
                                               "FmuCallError: doStep\nlast log: x, \"y\"",
                                               1.5, None, {}))
    first, second = store.rows()
    assert first["settling_time"] == awkward and first["reaching_time"] is None
    assert first["u_sign_changes"] == 3 and isinstance(first["u_sign_changes"], int)
    assert first["plant.m"] == 20.0 and first["seed"] == 1000 and first["draw"] is None
    assert first["status"] == "ok" and first["error"] is None and first["wall_time_s"] == 0.25
    assert second["plant.m"] == 1 / 3
    assert second["status"] == "failed"
    assert second["error"] == 'FmuCallError: doStep | last log: x, "y"'
    assert second["settling_time"] is None
    assert (tmp_path / "r.csv").read_text().count("\n") == 3  # header + one line per row


def test_a_torn_last_row_is_dropped_on_reopen(tmp_path: Path):
    path = tmp_path / "r.csv"
    store = ResultStore(path, ("plant.m",), METRICS)
    with store:
        for i in range(3):
            store.append(case(i, 20.0 + i), ok(case(i, 20.0 + i), 0.1 * i))
    with path.open("a") as stream:
        stream.write("0000000000000003,3,smc,,10")  # interrupted mid-row
    assert [r["index"] for r in store.rows()] == [0, 1, 2]
    with store:
        store.append(case(4, 24.0), ok(case(4, 24.0), 0.4))
    assert [r["index"] for r in store.rows()] == [0, 1, 2, 4]
    assert store.completed_ids() == {f"{i:016x}" for i in (0, 1, 2, 4)}


def test_a_store_of_another_spec_is_refused(tmp_path: Path):
    path = tmp_path / "r.csv"
    with ResultStore(path, ("plant.m",), METRICS):
        pass
    other = ResultStore(path, ("plant.b",), METRICS)
    with pytest.raises(StoreError, match="written by another spec"):
        other.open()
    with pytest.raises(StoreError, match="written by another spec"):
        other.rows()


def test_latest_row_wins_and_failed_can_be_excluded(tmp_path: Path):
    store = ResultStore(tmp_path / "r.csv", ("plant.m",), METRICS)
    c = case(0, 20.0)
    with store:
        store.append(c, RunResult(c.run_id, Status.FAILED, "boom", 0.1, None, {}))
        store.append(case(1, 30.0), ok(case(1, 30.0), 0.2))
    assert store.completed_ids(include_failed=False) == {case(1, 30.0).run_id}
    with store:
        store.append(c, ok(c, 0.5))
    assert store.latest()[c.run_id]["settling_time"] == 0.5
    assert len(store.rows()) == 3


def test_one_line_folds_and_cuts():
    assert one_line("a\n\n  b  \r\nc") == "a | b | c"
    long = one_line("x" * 5000)
    assert len(long) == 2000 and long.endswith("...")
