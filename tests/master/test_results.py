"""Results: streamed in chunks (bounded memory), refused up front when too large for memory,
disk or the step limit; the CLI gives one located line for typed bad input."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi.master import (
    Component,
    Connection,
    DefinitionError,
    Experiment,
    ObserverBinding,
    Recorder,
    System,
    VariableRef,
    simulate,
)
from ehss_fmi.master import observers
from ehss_fmi.master.experiment import MAX_STEPS, StepLimitError
from ehss_fmi.master.fmi import FMI2_TYPES, FMI3_TYPES
from ehss_fmi.master.observers import ResultNotInMemory, ResultTooLarge
from ehss_fmi.master.schedule import Slot, ctypes_view
from ehss_fmi.scenario import ScenarioFormatError, parse_scenario

ROOT = Path(__file__).resolve().parents[2]


def drive(rec: Recorder, steps: int, h: float = 1e-3) -> None:
    """Feed a recorder as the master does: x = n (Real), k = n mod 7 (Int8), b = n even."""
    floats, ints, bools = np.zeros(1), np.zeros(1, np.int8), np.zeros(1, np.bool_)
    slots = {VariableRef("m", "x"): Slot(floats, 0, 1, FMI2_TYPES["Real"]),
             VariableRef("m", "k"): Slot(ints, 0, 1, FMI3_TYPES["Int8"]),
             VariableRef("m", "b"): Slot(bools, 0, 1, FMI3_TYPES["Boolean"])}
    rec.start(ObserverBinding(slots, Experiment(stop=steps * h, step=h)))
    x, k, b = ctypes_view(floats), ctypes_view(ints), ctypes_view(bools)
    for n in range(steps + 1):
        x[0], k[0], b[0] = float(n), n % 7, n % 2 == 0
        rec.observe(n, n * h)
    rec.finish(steps, steps * h)


def test_streamed_result_memory_does_not_grow_with_the_run(tmp_path):
    steps = 100_000  # 100001 rows x (8 + 8 + 1 + 1) bytes = 1.8 MB if kept
    rec = Recorder(["m.x", "m.k", "m.b"], stream_to=tmp_path / "r.csv", memory_limit=0, chunk_rows=250)
    tracemalloc.start()
    try:
        drive(rec, steps)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert not rec.in_memory
    assert peak < 1_800_000 / 4, peak  # a chunk of 250 rows and its text, not the 1.8 MB of the run
    path = rec.write_csv(tmp_path / "r.csv")
    with path.open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["time", "m.x", "m.k", "m.b"] and len(rows) == steps + 2
    assert rows[1] == ["0.0", "0.0", "0", "true"] and rows[8] == ["0.007", "7.0", "0", "false"]
    assert rows[-1] == ["100.0", "100000.0", str(100000 % 7), "true"]
    assert [p.name for p in tmp_path.iterdir()] == ["r.csv"]  # the temporary stream was renamed
    with pytest.raises(ResultNotInMemory, match="streamed to"):
        _ = rec.result


def test_streamed_and_in_memory_results_agree(tmp_path):
    streamed = Recorder(["m.x", "m.k", "m.b"], stream_to=tmp_path / "s.csv", chunk_rows=7)
    kept = Recorder(["m.x", "m.k", "m.b"])
    drive(streamed, 50)
    drive(kept, 50)
    assert streamed.in_memory
    for name in ("time", "m.x", "m.k", "m.b"):
        np.testing.assert_array_equal(streamed.result[name], kept.result[name])
    assert streamed.result.dtype == kept.result.dtype
    assert kept.result.dtype["m.k"] == np.int8 and kept.result.dtype["m.b"] == np.bool_
    assert streamed.write_csv(tmp_path / "s.csv").read_text() == kept.write_csv(tmp_path / "k.csv").read_text()


def test_too_large_for_memory_is_refused_with_estimate_and_hint():
    rec = Recorder(["m.x", "m.k", "m.b"], memory_limit=10_000)
    with pytest.raises(ResultTooLarge, match=r"recording 100001 rows of 4 values needs about 1\.7 MiB of memory "
                                             r"\(limit 9\.8 KiB\): record at an output interval of at least 0\.18 s"):
        drive(rec, 100_000)


def test_too_large_for_the_disk_is_refused(tmp_path, monkeypatch):
    class Usage:
        free = 1000

    monkeypatch.setattr(observers.shutil, "disk_usage", lambda path: Usage())
    rec = Recorder(["m.x"], stream_to=tmp_path / "r.csv")
    with pytest.raises(ResultTooLarge, match=r"r\.csv: 1001 rows of 2 values need about 46\.9 KiB on disk, 1000 B free in .*: record at an output interval of at least 0\.048 s"):
        drive(rec, 1000)
    assert list(tmp_path.iterdir()) == []


def test_refused_before_the_first_step(fmus):
    system = System([Component("src", fmus["MockSource"])])
    with pytest.raises(ResultTooLarge, match="of memory"):
        simulate(system, Experiment(stop=1.0, step=1e-3), [Recorder(["src.y"], memory_limit=100)])


@pytest.mark.parametrize(("step", "stop", "steps"), [("5e-324", "1.5", "inf"), ("1e-300", "1.5", "1.5e+300"),
                                                     ("1e-4", "1e6", "1e+10")])
def test_absurd_step_counts_are_one_clear_error(step, stop, steps):
    text = f"""
[scenario]
name = "x"
[components.a]
fmu = "a.fmu"
[experiment]
stop = {stop}
communication_step = {step}
"""
    with pytest.raises(ScenarioFormatError, match=re.escape(f"is {steps} steps, more than the limit of 1e+09")):
        parse_scenario(text, Path("x.toml"))
    with pytest.raises(StepLimitError, match="use a larger step"):
        Experiment(stop=float(stop), step=float(step))
    assert issubclass(StepLimitError, DefinitionError) and MAX_STEPS == 10**9


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    return subprocess.run([sys.executable, "-m", "ehss_fmi.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)


@pytest.mark.parametrize(("connection", "message"), [
    ('source = "a.count"\ntarget = "c.u"', "connections[0]: type mismatch: a.count is Integer, c.u is Real"),
    ('source = "a.label"\ntarget = "c.u"\nconvert = true', "connections[0]: cannot convert a.label (String)"),
])
def test_cli_type_errors_are_one_located_message(fmus, tmp_path, connection, message):
    scenario = tmp_path / "typed.toml"
    scenario.write_text(f"""
[scenario]
name = "typed"
[components.a]
fmu = "{fmus['MockCounter']}"
[components.c]
fmu = "{fmus['MockIntegrator']}"
[[connections]]
{connection}
[experiment]
stop = 0.5
communication_step = 0.1
[output]
variables = ["c.x"]
""")
    out = tmp_path / "out"
    done = _cli("run", str(scenario), "--out", str(out), "--quiet")
    assert done.returncode != 0
    assert message in done.stderr and "Traceback" not in done.stderr
    assert done.stderr.startswith("ehss-fmi run: error: ") and "typed.toml" in done.stderr.splitlines()[0]
    assert not (out / "results.csv").exists()


@pytest.mark.parametrize(("clock", "connection", "message"), [
    (False, 'source = "a.Float64_vector_output"\ntarget = "b.Float64_matrix_input"',
     "connections[0]: shape mismatch: a.Float64_vector_output has shape (3,), b.Float64_matrix_input has shape (2, 3)"),
    (False, 'source = "a.Float64_matrix_output[0,3]"\ntarget = "b.Float64_input"',
     "connections[0].source: a.Float64_matrix_output[0,3]: element index [0,3] is out of range"),
    (True, 'source = "a.Boolean_output"\ntarget = "b.clock"',
     "connections[0].target: b.clock is a Clock variable; the master does not support Clock variables"),
])
def test_cli_array_and_clock_errors_are_one_located_message(cfmu_kit, tmp_path, clock, connection, message):
    fmu = cfmu_kit.feedthrough(3, clock=clock)
    scenario = tmp_path / "arrays.toml"
    scenario.write_text(f"""
[scenario]
name = "arrays"
[components.a]
fmu = "{fmu}"
[components.b]
fmu = "{fmu}"
[[connections]]
{connection}
[experiment]
stop = 0.02
communication_step = 0.01
""")
    out = tmp_path / "out"
    done = _cli("run", str(scenario), "--out", str(out), "--quiet")
    assert done.returncode != 0
    assert message in done.stderr and "Traceback" not in done.stderr
    assert done.stderr.startswith("ehss-fmi run: error: ") and "arrays.toml" in done.stderr.splitlines()[0]
    assert not (out / "results.csv").exists()


def test_a_run_larger_than_memory_is_streamed_to_results_csv(fmus, tmp_path, monkeypatch):
    """ehss-fmi run's path: the CSV is complete, the summary says no metrics, no figures."""
    import json

    from ehss_fmi.run import run_scenario
    from ehss_fmi.scenario import load_scenario

    path = tmp_path / "ramp.toml"
    path.write_text(f"""
[scenario]
name = "ramp"
[components.src]
fmu = "{fmus['MockSource']}"
parameters = {{ a = 2.0 }}
[experiment]
stop = 1.0
communication_step = 0.001
[output]
variables = ["src.y", "src.count"]
[[plots]]
name = "ramp"
y = ["src.y"]
""")
    monkeypatch.setattr(observers, "DEFAULT_MEMORY_LIMIT", 1000)  # 1001 rows x 20 bytes do not fit
    done = run_scenario(load_scenario(path), tmp_path / "out", build=False)
    rows = list(csv.reader((tmp_path / "out" / "results.csv").open()))
    assert len(rows) == 1002 and rows[0] == ["time", "src.y", "src.count"]
    assert rows[-1] == ["1.0", "2.0", "1000"] and rows[501][2] == "500"
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["outcome"]["completed"] and len(done.result) == 0
    assert not (tmp_path / "out" / "figures").exists()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["manifest.json", "results.csv", "summary.json"]


def test_npy_result_is_the_recorded_array_streamed_or_kept(tmp_path):
    from ehss_fmi.master import ResultFormat

    kept = Recorder(["m.x", "m.k", "m.b"], result_format=ResultFormat.NPY)
    drive(kept, 3000)
    streamed = Recorder(["m.x", "m.k", "m.b"], stream_to=tmp_path / "s.npy", memory_limit=0, chunk_rows=256,
                        result_format=ResultFormat.NPY)
    drive(streamed, 3000)  # 12 chunks of rows' bytes, then the header in front
    assert not streamed.in_memory
    from_stream = np.load(streamed.write_result(tmp_path / "s.npy"))
    from_memory = np.load(kept.write_result(tmp_path / "k.npy"))
    assert [p.name for p in sorted(tmp_path.iterdir())] == ["k.npy", "s.npy"]  # the stream was moved in
    assert from_stream.dtype == from_memory.dtype == kept.result.dtype
    assert from_stream.tobytes() == from_memory.tobytes() == kept.result.tobytes()
    assert from_stream["m.k"][10] == 3 and from_stream["m.b"][3] == False and from_stream["time"][-1] == 3.0  # noqa: E712


def test_npy_result_refuses_strings():
    from ehss_fmi.master import ResultFormat

    rec = Recorder(["m.label"], result_format=ResultFormat.NPY)
    slots = {VariableRef("m", "label"): Slot([""], 0, 1, FMI2_TYPES["String"])}
    with pytest.raises(DefinitionError, match=r"recorder: m\.label is String: a \.npy result holds numbers and booleans"):
        rec.start(ObserverBinding(slots, Experiment(stop=1.0, step=0.1)))
