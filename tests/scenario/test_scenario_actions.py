"""[[actions]] and [[noise]] in scenario files: parsing, located errors, fields for sweeps,
summary.json; and pacing to the wall clock (run --realtime)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi import interrupts
from ehss_fmi.master import Action, Noise, Ramp, SystemConsistencyError, VariableRef
from ehss_fmi.master.actions import NoiseSignal
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import ScenarioFormatError, load_scenario

BASE = """
[scenario]
name = "acts"
[components.src]
fmu = "fmus/MockSource.fmu"
[components.gain]
fmu = "fmus/MockGain.fmu"
[components.integ]
fmu = "fmus/MockIntegrator.fmu"
[[connections]]
source = "src.y"
target = "gain.u"
[experiment]
stop = 1.0
communication_step = 0.1
algorithm = "jacobi"
[output]
variables = ["gain.u", "gain.y", "integ.x", "integ.u"]
"""

ACTIONS = """
[[actions]]
at = 0.3
target = "integ.u"
set = 2.0
until = 0.6
[[actions]]
at = 0.2
target = "gain.u"
add = 0.5
until = 0.4
[[actions]]
at = 0.5
target = "gain.k"
ramp = { to = 3.0, duration = 0.2 }
[[noise]]
target = "gain.u"
std = 1e-3
seed = 11
sample_time = 0.2
"""


@pytest.fixture()
def folder(fmus, tmp_path) -> Path:
    (tmp_path / "fmus").mkdir()
    for key in ("MockIntegrator", "MockGain", "MockSource"):
        shutil.copy(fmus[key], tmp_path / "fmus")
    return tmp_path


def write(folder: Path, text: str) -> Path:
    path = folder / "acts.toml"
    path.write_text(text)
    return path


def test_actions_and_noise_parse_run_and_reach_summary_json(folder):
    scenario = load_scenario(write(folder, BASE + ACTIONS))
    assert scenario.actions == (Action(0.3, VariableRef("integ", "u"), set=2.0, until=0.6),
                                Action(0.2, VariableRef("gain", "u"), add=0.5, until=0.4),
                                Action(0.5, VariableRef("gain", "k"), ramp=Ramp(3.0, 0.2)))
    assert scenario.noise == (Noise(VariableRef("gain", "u"), 1e-3, 11, sample_time=0.2),)
    outputs = run_scenario(scenario, folder / "out", build=False, figures=False)
    r = outputs.result
    n = np.arange(11)
    np.testing.assert_array_equal(r["integ.u"], np.where((n >= 3) & (n < 6), 2.0, 0.0))
    noise = r["gain.u"] - (1e-3 * n * 0.1 + np.where((n >= 2) & (n < 4), 0.5, 0.0))
    # a new sample every 0.2 s (two steps), the same as the master's generator gives
    expected = NoiseSignal(scenario.noise[0], 0.1).samples(11)
    np.testing.assert_allclose(noise, expected, rtol=0, atol=1e-15)
    assert expected[0] == expected[1] != expected[2] == expected[3]
    k = np.select([n < 5, n == 5, n == 6], [1.0, 1.0, 2.0], 3.0)  # ramp 1 -> 3 from 0.5 over 0.2 s
    np.testing.assert_allclose(r["gain.y"], k * r["gain.u"], rtol=0, atol=1e-15)
    summary = json.loads((folder / "out" / "summary.json").read_text())
    assert summary["actions"] == [{"at": 0.3, "target": "integ.u", "set": 2.0, "until": 0.6},
                                  {"at": 0.2, "target": "gain.u", "add": 0.5, "until": 0.4},
                                  {"at": 0.5, "target": "gain.k", "ramp": {"to": 3.0, "duration": 0.2}}]
    assert summary["noise"] == [{"target": "gain.u", "std": 1e-3, "seed": 11, "sample_time": 0.2}]
    assert "realtime" not in summary


@pytest.mark.parametrize(("text", "expected"), [
    ("[[actions]]\nat = 0.35\ntarget = \"integ.u\"\nset = 1.0",
     "acts.toml: actions[0].at = 0.35: not a communication point (start + n * 0.1 s; nearest 0.30000000000000004 and 0.4"),
    ("[[actions]]\nat = 1.0\ntarget = \"integ.u\"\nset = 1.0", "acts.toml: actions[0].at = 1.0: outside the run [start, stop)"),
    ("[[actions]]\nat = -0.1\ntarget = \"integ.u\"\nset = 1.0", "acts.toml: actions[0].at = -0.1: outside the run"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nset = 1.0\nuntil = 0.2", "acts.toml: actions[0].until = 0.2: must be > actions[0].at = 0.2"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nset = 1.0\nuntil = 0.25", "acts.toml: actions[0].until = 0.25: not a communication point"),
    ("[[actions]]\nat = 0.2\ntarget = \"nope.u\"\nset = 1.0", "acts.toml: actions[0].target = \"nope.u\": unknown component 'nope'"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ\"\nset = 1.0", "acts.toml: actions[0].target = \"integ\": must be a string 'component.variable'"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"", "acts.toml: actions[0]: give exactly one of set, add, ramp (got none)"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nset = 1.0\nadd = 1.0", "acts.toml: actions[0]: give exactly one of set, add, ramp (got set, add)"),
    ("[[actions]]\ntarget = \"integ.u\"\nset = 1.0", "acts.toml: actions[0].at: required"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nset = \"high\"", "acts.toml: actions[0].set = \"high\": must be a finite number"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nset = 1.0\nwhen = 3", "acts.toml: actions[0].when = 3: unknown key"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nramp = { to = 1.0, duration = 0.0 }", "acts.toml: actions[0].ramp.duration = 0.0: must be > 0"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nramp = { to = 1.0 }", "acts.toml: actions[0].ramp.duration: required"),
    ("[[actions]]\nat = 0.2\ntarget = \"integ.u\"\nramp = { to = 1.0, duration = 1.0, slope = 2 }", "acts.toml: actions[0].ramp.slope = 2: unknown key"),
    ("actions = 3", "acts.toml: actions = 3: must be an array of [[actions]] tables"),
    ("[[noise]]\ntarget = \"gain.u\"\nstd = -1.0\nseed = 1", "acts.toml: noise[0].std = -1.0: must be >= 0"),
    ("[[noise]]\ntarget = \"gain.u\"\nstd = 1.0", "acts.toml: noise[0].seed: required"),
    ("[[noise]]\ntarget = \"gain.u\"\nstd = 1.0\nseed = 1.5", "acts.toml: noise[0].seed = 1.5: must be an integer >= 0"),
    ("[[noise]]\ntarget = \"gain.u\"\nstd = 1.0\nseed = 1\nband = 0", "acts.toml: noise[0].band = 0: must be > 0"),
    ("[[noise]]\ntarget = \"gain.u\"\nstd = 1.0\nseed = 1\nsample_time = 0.15",
     "acts.toml: noise[0].sample_time = 0.15: must be an integer multiple of experiment.communication_step = 0.1"),
])
def test_located_format_errors(folder, text, expected):
    with pytest.raises(ScenarioFormatError) as info:
        load_scenario(write(folder, text + "\n" + BASE if text.startswith("actions =") else BASE + text))
    assert any(line.startswith(expected) for line in str(info.value).splitlines()), str(info.value)


def test_target_errors_come_from_the_fmus_with_their_key(folder):
    scenario = load_scenario(write(folder, BASE + "[[actions]]\nat = 0.2\ntarget = \"gain.y\"\nset = 1.0\n"))
    with pytest.raises(SystemConsistencyError) as info:
        run_scenario(scenario, None, build=False)
    assert [str(p) for p in info.value.problems] == [
        "actions[0].target: gain.y has causality output: actions change inputs and tunable parameters"]


def test_with_field_names_action_and_noise_fields_as_sweeps_do(folder):
    scenario = load_scenario(write(folder, BASE + ACTIONS))
    assert scenario.with_field("actions[0].set", 4.0).actions[0].set == 4.0
    assert scenario.with_field("actions[2].ramp.to", 5.0).actions[2].ramp == Ramp(5.0, 0.2)
    assert scenario.with_field("actions[2].ramp.from", 1.0).actions[2].ramp == Ramp(3.0, 0.2, 1.0)
    assert scenario.with_field("noise[0].std", 0.0).noise[0].std == 0.0
    assert scenario.with_field("noise[0].seed", 12.0).noise[0].seed == 12
    assert scenario.actions[0].set == 2.0  # a new scenario each time
    for path, value, why in [
        ("actions[3].set", 1.0, "acts.toml: actions[3].set = 1.0: the scenario has 3 [[actions]] entries"),
        ("actions[0].add", 1.0, "acts.toml: actions[0].add = 1.0: actions[0] is a set action"),
        ("actions[0].at", 0.25, "acts.toml: actions[0].at = 0.25: not a communication point"),
        ("actions[0].until", 0.2, "acts.toml: actions[0].until = 0.2: until = 0.2: must be > at = 0.3"),
        ("noise[0].std", -1.0, "acts.toml: noise[0].std = -1.0: std = -1.0: must be >= 0"),
        ("noise[0].colour", 1.0, "acts.toml: noise[0].colour = 1.0: not a field of noise[0]"),
        ("plant.m", 1.0, "acts.toml: plant.m = 1.0: not a field of [[actions]] or [[noise]]"),
    ]:
        with pytest.raises(ScenarioFormatError) as info:
            scenario.with_field(path, value)
        assert str(info.value).startswith(why), str(info.value)


# --------------------------------------------------------------------------- pacing

PACED = BASE.replace("stop = 1.0", "stop = 1.0").replace("communication_step = 0.1", "communication_step = 0.01")


@pytest.mark.parametrize("factor", [1.0, 2.0])
def test_realtime_paces_a_one_second_run(folder, factor):
    """A cheap system (3 mock FMUs, ~0.1 ms per step): 1 s simulated in 1/factor s of wall
    time. The lower bound is strict by construction (the last point waits for its
    deadline); the upper bound leaves 10 % for the set-up of the run and sleeping."""
    scenario = load_scenario(write(folder, PACED))
    outputs = run_scenario(scenario, None, build=False, realtime=factor)
    pacing = outputs.outcome.pacing
    assert 1.0 / factor <= outputs.outcome.wall_time <= 1.1 / factor
    assert pacing.factor == factor and pacing.points == 100
    assert factor * 0.9 <= pacing.achieved_factor <= factor
    assert outputs.summary["realtime"]["factor"] == factor
    assert outputs.summary["realtime"]["kept_up"] == (pacing.overruns == 0)


def test_realtime_reports_overruns_when_it_cannot_keep_up(folder):
    scenario = load_scenario(write(folder, PACED.replace("communication_step = 0.01", "communication_step = 0.001")))
    outputs = run_scenario(scenario.with_experiment(stop=0.1), None, build=False, realtime=1000.0)
    pacing = outputs.outcome.pacing
    # 100 steps of ~0.1 ms each against a budget of 1 us per step: late nearly everywhere
    assert pacing.overruns > 50 and not pacing.kept_up and pacing.achieved_factor < 1000.0
    assert "could not keep up" in pacing.warning()


def test_ctrl_c_stops_a_paced_run_at_once(folder):
    scenario = load_scenario(write(folder, PACED.replace("stop = 1.0", "stop = 20.0")))
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    began = time.perf_counter()
    with interrupts.handle_signals():
        timer.start()
        with pytest.raises(interrupts.Interrupted) as info:
            run_scenario(scenario, None, build=False, realtime=1.0)
    elapsed = time.perf_counter() - began
    assert info.value.time is not None and info.value.time < 1.0
    assert elapsed < 2.0  # of a 20 s paced run: the sleep ends within one slice (10 ms) of the signal


@pytest.mark.parametrize("bad", ["-1", "0", "inf", "nan", "fast"])
def test_realtime_option_refuses_a_bad_factor(bad, capsys):
    from ehss_fmi.cli import main

    with pytest.raises(SystemExit) as info:
        main(["run", "acts.toml", "--realtime", bad])
    assert info.value.code == 2
    assert f"--realtime {bad!r}: must be" in capsys.readouterr().err


def test_realtime_is_refused_for_an_ssp_archive(tmp_path, capsys):
    from ehss_fmi.cli import main

    assert main(["run", str(tmp_path / "system.ssp"), "--realtime"]) == 2
    assert "--realtime applies to scenario files (.toml), not to SSP archives" in capsys.readouterr().err
