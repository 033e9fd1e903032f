"""The real runner end to end: scenario files -> master -> FMUs -> metrics, on Dask."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

missing = [m for m in ("ehss_fmi.scenario", "ehss_fmi.master", "ehss_fmi.fmu.build")
           if importlib.util.find_spec(m) is None]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"not on this branch yet: {missing}")

SMC_SCENARIO = """
[scenario]
name = "step_smc"
[components.reference]
fmu = "{fmus}/Reference.fmu"
parameters = {{ amplitude = 1e-3 }}
[components.controller]
fmu = "{fmus}/SmcController.fmu"
[components.plant]
fmu = "{fmus}/EhssPlant.fmu"
parameters = {{ m = 200.0 }}
{connections}
[[connections]]
source = "controller.u"
target = "plant.u"
[experiment]
stop = {stop}
communication_step = 1e-4
order = ["reference", "controller", "plant"]
[output]
variables = ["plant.x", "controller.u"]
[roles]
position = "plant.x"
reference = "reference.x_ref"
current = "controller.u"
load_pressure = "plant.P_L"
load_force = "plant.F_L"
switching_function = "controller.s"
"""


def connections(measured, wanted):
    text = ""
    for v in measured:
        text += f'[[connections]]\nsource = "plant.{v}"\ntarget = "controller.{v}"\n'
    for v in wanted:
        text += f'[[connections]]\nsource = "reference.{v}"\ntarget = "controller.{v}"\n'
    return text


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from ehss_fmi.fmu.build import ensure_built

    root = tmp_path_factory.mktemp("e2e")
    fmus = root / "fmus"
    ensure_built(fmus)
    smc = SMC_SCENARIO.format(fmus=fmus, stop=0.1, connections=connections(
        ("x", "v", "P_L"), ("x_ref", "v_ref", "a_ref", "j_ref")))
    pid = smc.replace("SmcController", "PidController").replace("step_smc", "step_pid")
    pid = pid.replace('switching_function = "controller.s"\n', "")  # the PID has no s
    pid = pid.replace(connections(("x", "v", "P_L"), ("x_ref", "v_ref", "a_ref", "j_ref")),
                      connections(("x", "v"), ("x_ref", "v_ref")))
    (root / "smc.toml").write_text(smc)
    (root / "pid.toml").write_text(pid)
    (root / "spec.toml").write_text("""
[sweep]
name = "e2e"
base = "smc.toml"
seed = 4
metrics = ["reaching_time", "steady_state_error", "max_abs_u", "max_abs_P_L", "chattering_index"]
[grid]
"plant.m" = [20.0, 135.0, 250.0]
[[variants]]
name = "smc"
[[variants]]
name = "pid"
scenario = "pid.toml"
[[variants]]
name = "smc_no_mass"
parameters = { "plant.nonexistent" = 1.0 }
""")
    return root


def test_real_runner_sweep_on_one_worker(study):
    from ehss_fmi.sweep.cases import expand
    from ehss_fmi.sweep.execute import run_sweep
    from ehss_fmi.sweep.runner import run_case
    from ehss_fmi.sweep.spec import load_spec
    from ehss_fmi.sweep.store import ResultStore

    spec = load_spec(study / "spec.toml")
    cases = expand(spec)
    store = ResultStore(study / "results.csv", spec.varied, spec.metrics)
    outcome = run_sweep(cases, store, workers=1, progress=False,
                        worker_paths=[str(ROOT / "src")])
    rows = {(r["variant"], r["plant.m"]): r for r in store.rows()}
    assert (outcome.ok, outcome.failed) == (6, 3)
    # named before the sweep runs: the PID's scenario maps no switching function
    from ehss_fmi.sweep.runner import metrics_missing_roles
    assert metrics_missing_roles(cases) == {"pid": {"reaching_time": ["switching_function"]}}
    for m in (20.0, 135.0, 250.0):
        smc, pid, bad = rows["smc", m], rows["pid", m], rows["smc_no_mass", m]
        assert smc["status"] == pid["status"] == "ok"
        # the SMC has a switching function: its reaching time is defined; the PID none
        assert smc["reaching_time"] is not None and 0.0 < smc["reaching_time"] < 0.1
        assert pid["reaching_time"] is None
        # a 1 mm step: currents of order 0.01 A, load pressures of order 10-400 kPa
        for r in (smc, pid):
            assert 1e-3 < r["max_abs_u"] < 0.1
            assert 1e3 < r["max_abs_P_L"] < 1e6
            assert math.isfinite(r["chattering_index"])
        assert bad["status"] == "failed" and "nonexistent" in bad["error"]
    # the mass override reached the plant FMU: the responses differ by more than 5 %
    for variant in ("smc", "pid"):
        low, high = rows[variant, 20.0]["max_abs_P_L"], rows[variant, 250.0]["max_abs_P_L"]
        assert abs(low - high) > 0.05 * max(low, high)
    # reproducible: a run of a case in this process gives the stored numbers exactly
    case = next(c for c in cases if c.variant == "smc" and dict(c.parameters)["plant.m"] == 135.0)
    again = run_case(case)
    assert all(again[k] == rows["smc", 135.0][k] for k in spec.metrics)


def test_sweep_over_action_and_noise_fields_is_the_same_in_a_worker_and_here(study):
    """Grid dimensions may name action and noise fields ("actions[0].set", "noise[0].seed");
    each run's noise depends only on its seed, so a worker process and this process give
    the same metrics, bit for bit (one worker: a second cluster of two slows the worker
    restarts that tests/sweep/test_execute.py waits for on a loaded machine)."""
    from ehss_fmi.sweep.cases import expand
    from ehss_fmi.sweep.execute import run_sweep
    from ehss_fmi.sweep.runner import run_case
    from ehss_fmi.sweep.spec import load_spec
    from ehss_fmi.sweep.store import ResultStore

    smc = (study / "smc.toml").read_text().replace("stop = 0.1", "stop = 0.05").replace("step_smc", "step_acts")
    smc += ('\n[[actions]]\nat = 0.02\ntarget = "plant.F_ext"\nset = 1000.0\n'
            '\n[[noise]]\ntarget = "controller.x"\nstd = 2e-6\nseed = 1\n')
    (study / "acts.toml").write_text(smc)
    (study / "acts_spec.toml").write_text("""
[sweep]
name = "acts"
base = "acts.toml"
seed = 5
metrics = ["max_abs_u", "max_abs_P_L", "chattering_index"]
[grid]
"actions[0].set" = [1000.0, 3000.0]
"noise[0].seed" = [1, 2]
""")
    spec = load_spec(study / "acts_spec.toml")
    assert spec.varied == ("actions[0].set", "noise[0].seed")
    cases = expand(spec)
    store = ResultStore(study / "acts.csv", spec.varied, spec.metrics)
    outcome = run_sweep(cases, store, workers=1, progress=False, worker_paths=[str(ROOT / "src")])
    assert (outcome.ok, outcome.failed) == (4, 0)
    rows = {(r["actions[0].set"], r["noise[0].seed"]): r for r in store.rows()}
    for case in cases:
        here = run_case(case)  # this process, not a worker
        stored = rows[dict(case.parameters)["actions[0].set"], dict(case.parameters)["noise[0].seed"]]
        assert all(here[m] == stored[m] for m in spec.metrics), case
    # the fields reached the runs: another force, another pressure; another seed, another current
    assert rows[3000.0, 1]["max_abs_P_L"] != rows[1000.0, 1]["max_abs_P_L"]
    assert rows[1000.0, 1]["chattering_index"] != rows[1000.0, 2]["chattering_index"]


def test_action_fields_in_a_spec_are_checked(tmp_path):
    from ehss_fmi.sweep.errors import SweepSpecError
    from ehss_fmi.sweep.spec import loads_spec

    (tmp_path / "base.toml").write_text("# stand-in\n")
    head = '[sweep]\nname = "x"\nbase = "base.toml"\nseed = 1\n'
    with pytest.raises(SweepSpecError, match=r"noise\[0\]\.seed.*a noise seed is an integer: vary it in \[grid\]"):
        loads_spec(head + '[monte_carlo]\ndraws = 2\n[monte_carlo.parameters]\n'
                   '"noise[0].seed" = { distribution = "uniform", low = 0.0, high = 9.0 }\n', tmp_path)
    with pytest.raises(SweepSpecError, match=r"'actions\[0\]set' is not a parameter.*or a field of an action or "
                                             r"noise, e.g. 'actions\[0\].set'"):
        loads_spec(head + '[grid]\n"actions[0]set" = [1.0, 2.0]\n', tmp_path)
    spec = loads_spec(head + '[grid]\n"actions[1].ramp.to" = [1.0, 2.0]\n', tmp_path)
    assert spec.varied == ("actions[1].ramp.to",)
