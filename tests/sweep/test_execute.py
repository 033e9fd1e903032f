"""Distribution mechanics on a real 2-process LocalCluster: crashes, interruption,
resume, progress. The runners are in ``runners.py`` (imported by the workers)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

import runners
from ehss_fmi.sweep.cases import expand
from ehss_fmi.sweep.errors import StoreError
from ehss_fmi.sweep.execute import execute_case, run_sweep
from ehss_fmi.sweep.spec import load_spec
from ehss_fmi.sweep.store import ResultStore, Status

GRID = """
[sweep]
name = "crash"
base = "base.toml"
seed = 3
metrics = ["reaching_time", "settling_time", "max_abs_u", "chattering_index", "u_sign_changes"]
[grid]
"plant.m" = [20.0, 75.0, 135.0, 200.0, 250.0]
[[variants]]
name = "smc"
[[variants]]
name = "pid"
"""

MC = """
[sweep]
name = "mc"
base = "base.toml"
seed = 99
metrics = ["reaching_time", "settling_time", "max_abs_u", "chattering_index"]
[grid]
"plant.m" = [20.0, 200.0]
[monte_carlo]
draws = 10
[monte_carlo.parameters]
"plant.beta_e" = { distribution = "uniform", low = 500e6, high = 900e6 }
[[variants]]
name = "smc"
[[variants]]
name = "pid"
"""


def store_for(spec, path: Path) -> ResultStore:
    return ResultStore(path, spec.varied, spec.metrics, fsync=False)


def as_set(store: ResultStore, metrics) -> set:
    """The store's content, order-independent: (run id, status, metric values)."""
    return {(r["run_id"], r["status"], r["error"]) + tuple(r[m] for m in metrics)
            for r in store.latest().values()}


def test_execute_case_judges_outcomes(write_spec):
    spec_cases = [c for c in expand(load_spec(write_spec(GRID))) if c.variant == "smc"]
    by_mass = {dict(c.parameters)["plant.m"]: c for c in spec_cases}
    good = execute_case(runners.crashing, by_mass[20.0])
    assert good.status is Status.OK and good.error is None and good.wall_time_s >= 0.0
    assert good.metrics == {k: runners.analytic(by_mass[20.0])[k] for k in good.metrics}
    boom = execute_case(runners.crashing, by_mass[135.0])
    assert boom.status is Status.FAILED and boom.metrics == {}
    assert boom.error == "FloatingPointError: solver blew up at m = 135.0 kg"
    nan = execute_case(runners.crashing, by_mass[250.0])
    assert nan.status is Status.FAILED and nan.error == "diverged: non-finite metric(s) max_abs_u=nan"
    missing = execute_case(lambda case: {"settling_time": 1.0}, by_mass[20.0])
    assert missing.status is Status.FAILED and "reaching_time" in missing.error


def test_a_killed_worker_is_recorded_and_the_sweep_goes_on(client, write_spec, tmp_path):
    spec = load_spec(write_spec(GRID, "grid.toml"))
    cases = expand(spec)
    store = store_for(spec, tmp_path / "crash.csv")
    outcome = run_sweep(cases, store, runners.crashing, client=client, progress=False)
    rows = store.latest()
    assert set(rows) == {c.run_id for c in cases}  # every run stored, ok or failed
    assert (outcome.ok, outcome.failed, outcome.skipped) == (4, 6, 0)
    for c in cases:
        row, m = rows[c.run_id], dict(c.parameters)["plant.m"]
        if m == runners.CRASH_MASS:
            assert row["status"] == "failed"
            assert row["error"].startswith("worker process died while running this case "
                                           "(KilledWorker, 2 submission(s))")
            assert row["wall_time_s"] is None
        elif m == runners.FAIL_MASS:
            assert row["status"] == "failed" and "FloatingPointError" in row["error"]
        elif m == runners.NAN_MASS:
            assert row["status"] == "failed" and row["error"].startswith("diverged")
        else:
            expected = runners.analytic(c)
            assert row["status"] == "ok" and row["error"] is None
            assert all(row[k] == expected[k] for k in spec.metrics)
    # the cluster recovered: a worker is back (the sweep could go on); Dask's nannies restart both, but one whose
    # worker is killed again during its restart sometimes stays down on a loaded machine
    # (seen: 1 of 2 after 90 s): the fixture then opens a new cluster for the next test
    client.wait_for_workers(1, timeout=90)


def test_os_exit_in_a_run_is_recorded(client, write_spec, tmp_path):
    spec = load_spec(write_spec(GRID.replace('name = "pid"', 'name = "pid2"'), "g.toml"))
    cases = [c for c in expand(spec) if c.variant == "smc"]
    store = store_for(spec, tmp_path / "exit.csv")
    run_sweep(cases, store, runners.exiting, client=client, progress=False)
    failed = {r["plant.m"]: r["error"] for r in store.latest().values()
              if r["status"] == "failed"}
    assert list(failed) == [runners.CRASH_MASS]
    assert "KilledWorker" in failed[runners.CRASH_MASS]
    assert len(store.rows()) == 5
    # a worker is back (the sweep could go on); Dask's nannies restart both, but one whose
    # worker is killed again during its restart sometimes stays down on a loaded machine
    # (seen: 1 of 2 after 90 s): the fixture then opens a new cluster for the next test
    client.wait_for_workers(1, timeout=90)


def test_resume_after_an_interruption_gives_the_same_store(client, write_spec, tmp_path):
    spec = load_spec(write_spec(MC, "mc.toml"))
    cases = expand(spec)
    assert len(cases) == 40
    reference = store_for(spec, tmp_path / "reference.csv")
    run_sweep(cases, reference, runners.slow, client=client, progress=False)

    interrupted = store_for(spec, tmp_path / "interrupted.csv")
    stored = []

    def stop_after_seven(case, result):
        stored.append(case.run_id)
        if len(stored) == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(cases, interrupted, runners.slow, client=client, progress=False,
                  on_result=stop_after_seven)
    # runs in flight at the interruption are lost, finished ones are all there
    assert [r["run_id"] for r in interrupted.rows()] == stored

    with pytest.raises(StoreError, match="--resume"):
        run_sweep(cases, interrupted, runners.slow, client=client, progress=False)
    second = run_sweep(cases, interrupted, runners.slow, client=client, progress=False,
                       resume=True, max_runs=10)
    assert (second.skipped, second.runs) == (7, 10)
    third = run_sweep(cases, interrupted, runners.slow, client=client, progress=False,
                      resume=True)
    assert (third.skipped, third.runs) == (17, 23)
    nothing = run_sweep(cases, interrupted, runners.slow, client=client, progress=False,
                        resume=True)
    assert (nothing.skipped, nothing.runs) == (40, 0)

    assert len(interrupted.rows()) == 40  # no run stored twice
    assert as_set(interrupted, spec.metrics) == as_set(reference, spec.metrics)
    assert len(as_set(reference, spec.metrics)) == 40
    assert [r["run_id"] for r in interrupted.rows()] != [r["run_id"] for r in reference.rows()]


def test_retry_failed_reruns_only_failures(client, write_spec, tmp_path):
    spec = load_spec(write_spec(GRID, "grid.toml"))
    cases = [c for c in expand(spec) if c.variant == "pid"]
    store = store_for(spec, tmp_path / "retry.csv")
    # first pass: m = 135 raises; second pass with a healthy runner fixes it
    run_sweep(cases, store, runners.crashing_no_kill, client=client, progress=False)
    assert sum(r["status"] == "failed" for r in store.latest().values()) == 2
    again = run_sweep(cases, store, runners.analytic, client=client, progress=False,
                      resume=True, retry_failed=True)
    assert (again.skipped, again.runs, again.failed) == (3, 2, 0)
    assert all(r["status"] == "ok" for r in store.latest().values())


def test_progress_bar_shows_counts(client, write_spec, tmp_path, capsys):
    spec = load_spec(write_spec(GRID, "grid.toml"))
    cases = [c for c in expand(spec) if c.variant == "smc"]
    store = store_for(spec, tmp_path / "p.csv")
    run_sweep(cases, store, runners.crashing_no_kill, client=client, progress=True)
    err = capsys.readouterr().err
    assert "5/5" in err and "ok=3" in err and "failed=2" in err and "left=0" in err
    quiet = store_for(spec, tmp_path / "q.csv")
    run_sweep(cases, quiet, runners.crashing_no_kill, client=client, progress=False)
    assert capsys.readouterr().err == ""


def test_a_worker_is_restarted_after_an_fmu_error(client, write_spec, tmp_path):
    spec = load_spec(write_spec(GRID, "grid.toml"))
    cases = [c for c in expand(spec) if c.variant == "smc"]
    store = store_for(spec, tmp_path / "fmu.csv")
    run_sweep(cases, store, runners.fmu_error, client=client, progress=False)
    rows = {r["plant.m"]: r for r in store.rows()}
    failed = rows[runners.FAIL_MASS]
    assert failed["status"] == "failed"
    assert failed["error"].startswith("FmuCallError: component 'plant': fmi2DoStep returned "
                                      "error at t=0.25 s")
    assert sum(r["status"] == "ok" for r in rows.values()) == 4
    client.wait_for_workers(2, timeout=90)  # the nanny restarts the exited worker
    assert failed["worker"].startswith("tcp://")
    assert failed["worker"] not in client.scheduler_info()["workers"]  # a new process


def test_a_cluster_without_workers_stops_the_sweep_instead_of_hanging(write_spec, tmp_path, monkeypatch):
    # A scheduler with no worker (as after a worker restart that never came back): the
    # sweep must stop with one error once the bound has passed, keeping the store.
    from distributed import Client, LocalCluster

    from ehss_fmi.sweep import execute
    from ehss_fmi.sweep.errors import SweepError

    monkeypatch.setattr(execute, "WORKERLESS_TIMEOUT_S", 0.5)
    monkeypatch.setattr(execute, "WORKER_CHECK_INTERVAL_S", 0.2)
    spec = load_spec(write_spec(GRID, "grid.toml"))
    cases = [c for c in expand(spec) if c.variant == "smc"]
    store = store_for(spec, tmp_path / "workerless.csv")
    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        started = time.monotonic()
        # the window of a cluster without threads: WINDOW_PER_THREAD runs submitted
        with pytest.raises(SweepError, match=rf"no worker for \d+ s with {execute.WINDOW_PER_THREAD} runs submitted"):
            run_sweep(cases, store, runners.slow, client=client, progress=False)
        # three checks at most: the first sees no worker, a later one passes the bound
        assert time.monotonic() - started < 5.0
    assert store.rows() == []


def test_the_runs_warnings_come_back_and_each_is_shown_once(client, write_spec, tmp_path, caplog):
    """Every run logs the same unit warning 3 times and 15 FMU warnings of its own
    (runners.warning): each run brings back its first RUN_WARNINGS_KEPT distinct ones and a
    count of the rest; the sweep shows each distinct one once, SWEEP_WARNINGS_SHOWN at most,
    then one line that counts them (the workers printed them all, once per run)."""
    from ehss_fmi.sweep import execute

    spec = load_spec(write_spec(GRID, "grid.toml"))
    cases = [c for c in expand(spec) if c.variant == "smc"]
    store = store_for(spec, tmp_path / "w.csv")
    unit = "components.plant.inputs.u: unit mA, source unit A: converted"
    with caplog.at_level("WARNING", logger="ehss_fmi.sweep.execute"):
        run_sweep(cases, store, runners.warning, client=client, progress=False)
    shown = [r.getMessage() for r in caplog.records if r.name == "ehss_fmi.sweep.execute"]
    # per run: the unit warning, steps 0-8 of the FMU's, "... and 6 more" (7 at FAIL_MASS)
    per_run = {c.run_id: [unit] + [f"plant: [warning] step {i} near the limit at m = "
                                   f"{dict(c.parameters)['plant.m']:g}" for i in range(9)]
               for c in cases}
    distinct = 1 + 9 * len(cases) + 2
    assert execute.RUN_WARNINGS_KEPT == 10 and execute.SWEEP_WARNINGS_SHOWN == 20
    assert len(shown) == 21 and all(line.startswith("run ") for line in shown[:20])
    assert sum(unit in line for line in shown) == 1  # 5 runs x 3 times: shown once
    first = next(run for run in per_run if shown[0].startswith(f"run {run}: "))
    assert [line.split(": ", 1)[1] for line in shown[:10]] == per_run[first]
    assert shown[10].endswith(": ... and 6 more distinct warning(s) of this run") or \
        shown[10].endswith(": ... and 7 more distinct warning(s) of this run")
    assert shown[-1] == f"5 run(s) gave warnings, {distinct} distinct: each shown once, {distinct - 20} not shown"
    assert all(r["status"] == "ok" for r in store.latest().values())
