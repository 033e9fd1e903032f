"""Sweeps with isolated components (issue 16): ``isolate = true`` in a swept scenario,
``sweep --isolate``, two instances of a once-per-process FMU, a run timeout, on Dask
workers. An isolated FMU that crashes fails its own run (the reason stored, the other
runs go on); one that hangs is killed with its run at the time limit; nothing is left in
the workers' TMPDIR, and no isolated FMU's process outlives its run.

The FMU is the kit's faulty plant (tests/cfmus): ``v += h (u - v) / tau`` with tau = 10 h,
faulting only at the mass ``fault_value``. References: its equations.
"""

from __future__ import annotations

import json

import pytest

from cfmus.kit import Capabilities
from proc_helpers import isolation_children

STEP, STOP = 1e-3, 0.01  # 10 steps


RUN = f"""
[experiment]
stop = {STOP!r}
communication_step = {STEP!r}
[roles]
position = "plant.x"
current = "plant.u"
"""


def _plant_scenario(folder, fmu, isolate: bool) -> None:
    """mini.toml: the faulty plant alone, u held at 1 A."""
    (folder / "mini.toml").write_text(f"""
[scenario]
name = "mini"
[components.plant]
fmu = "{fmu}"
isolate = {str(isolate).lower()}
parameters = {{ m = 200.0, u = 1.0 }}
""" + RUN)


def _twice_scenario(folder, fmu) -> None:
    """twice.toml: two instances of a once-per-process FMU, a.v driving plant.u (1 A per m/s)."""
    (folder / "twice.toml").write_text(f"""
[scenario]
name = "twice"
[components.a]
fmu = "{fmu}"
parameters = {{ u = 1.0 }}
[components.plant]
fmu = "{fmu}"
[[connections]]
source = "a.v"
target = "plant.u"
scale = 1.0
""" + RUN)


def _sweep(client, spec, out, *options: str) -> tuple[int, dict]:
    """``ehss-fmi sweep`` in process on the module's cluster: (exit status, the stored
    rows by (variant, plant.m))."""
    from ehss_fmi.sweep.cli import main
    from ehss_fmi.sweep.spec import load_spec
    from ehss_fmi.sweep.store import ResultStore

    code = main(["sweep", str(spec), "--scheduler", client.scheduler.address, "--out", str(out), "--quiet",
                 "--no-figures", *options])
    loaded = load_spec(spec)
    rows = {(r["variant"], r["plant.m"]): r
            for r in ResultStore(out / "results.csv", loaded.varied, loaded.metrics).latest().values()}
    return code, rows


def _left(worker_tmp) -> list:
    """What the runs left in the workers' TMPDIR (FMU extraction folders) and isolated
    FMUs' processes still running there."""
    return sorted(p.name for p in worker_tmp.glob("ehss_*")) + isolation_children(worker_tmp)


SPEC = """
[sweep]
name = "isolated"
base = "mini.toml"
seed = 3
run_timeout = 60
metrics = ["max_abs_u"]
[grid]
"plant.m" = {{ values = [200.0, 300.0] }}
[[variants]]
name = "segv"
parameters = {{ "plant.fault" = 1, "plant.fault_phase" = 3, "plant.fault_value" = 300.0, "plant.fault_time" = 0.005 }}
{twice}
"""

TWICE_VARIANT = """[[variants]]
name = "twice"
scenario = "twice.toml"
"""


def test_isolated_components_in_a_sweep_crash_alone_and_once_per_process_fmus_run(
        private_client, worker_tmp, cfmu_kit, tmp_path, capsys):
    """``isolate = true`` on the plant; the plant segfaults in its doStep at t = 0.005 s
    when m = 300 kg; the variant ``twice`` runs two instances of a once-per-process FMU
    (the second isolated automatically). Four runs with a (generous) run_timeout: the
    crash is stored failed with the isolated FMU's reason, the three others are ok."""
    _plant_scenario(tmp_path, cfmu_kit.faulty(2), isolate=True)
    _twice_scenario(tmp_path, cfmu_kit.faulty(2, capabilities=Capabilities(once_per_process=True)))
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.format(twice=TWICE_VARIANT))
    code, rows = _sweep(private_client, spec, tmp_path / "sw")
    assert code == 1
    assert {k: r["status"] for k, r in rows.items()} == {
        ("segv", 200.0): "ok", ("segv", 300.0): "failed", ("twice", 200.0): "ok", ("twice", 300.0): "ok"}
    reason = ("FmuCrashed: component plant crashed its isolated process in fmi2DoStep at t = 0.005 s: "
              "SIGSEGV (segmentation fault)")
    assert rows["segv", 300.0]["error"] == reason
    assert rows["segv", 200.0]["max_abs_u"] == 1.0  # u held at 1 A
    # twice: plant.u = a.v, the lag from rest: v_n = 1 - 0.9^n (h = tau / 10), max at n = 10
    for m in (200.0, 300.0):
        assert rows["twice", m]["max_abs_u"] == pytest.approx(1 - 0.9 ** 10, rel=1e-12)
        assert rows["twice", m]["end_time_s"] == STOP
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("ehss-fmi sweep:")]
    assert len(lines) == 1 and lines[0].startswith("ehss-fmi sweep: 1 of 4 runs failed") and lines[0].endswith(reason)
    assert _left(worker_tmp) == []


def test_sweep_isolate_runs_every_component_isolated_and_a_timeout_kills_the_isolated_fmu(
        private_client, worker_tmp, cfmu_kit, tmp_path):
    """A scenario without ``isolate``: ``sweep --isolate`` isolates the plant (its
    segfault is the isolated FMU's crash; in process it is the run's process's, with
    another reason: tests/faults/test_faulty_fmus.py); then the plant hangs
    in its doStep at m = 300 kg under ``--run-timeout 1``: the run is killed and stored
    failed, and its isolated FMU's process and extraction folder go with it."""
    _plant_scenario(tmp_path, cfmu_kit.faulty(2), isolate=False)
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.format(twice="").replace("[200.0, 300.0]", "[300.0]"))
    code, rows = _sweep(private_client, spec, tmp_path / "segv", "--isolate")
    assert code == 1 and rows["segv", 300.0]["error"] == (
        "FmuCrashed: component plant crashed its isolated process in fmi2DoStep at t = 0.005 s: "
        "SIGSEGV (segmentation fault)")
    spec.write_text(spec.read_text().replace('"plant.fault" = 1', '"plant.fault" = 4'))  # HANG
    code, rows = _sweep(private_client, spec, tmp_path / "hang", "--isolate", "--run-timeout", "1")
    error = rows["segv", 300.0]["error"]
    assert code == 1 and error.startswith("run_timeout: still running after 1 s (wall time), killed; "), error
    assert "component plant did not return from fmi2" in error  # fmi2DoStep, or its start if the machine is slow
    assert rows["segv", 300.0]["wall_time_s"] >= 1.0
    assert json.loads((tmp_path / "hang" / "summary.json").read_text())["failed"] == 1
    assert _left(worker_tmp) == []
