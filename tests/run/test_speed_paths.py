"""The fast paths of the master (the C kernel's loop and CSV text) give the bytes of the
Python loop and formatter on every shipped scenario (shortened to 0.05 s: the wiring and
every recorded signal, not the length, is what differs between them)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi.master import kernel
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import ScenarioFormatError, load_scenario, parse_scenario

from run_helpers import SCENARIOS, scenario_copy

SHIPPED = sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def short(text: str) -> str:
    return re.sub(r"(?m)^stop = .*$", "stop = 0.05", text)


def reference_csv(result) -> bytes:
    """results.csv as the Python recorder writes it: quoted names, repr of every float."""
    names = result.dtype.names
    lines = [",".join(f'"{n}"' for n in names)]
    lines += [",".join(repr(float(row[n])) for n in names) for row in result]
    return ("\n".join(lines) + "\n").encode()


@pytest.mark.parametrize("name", SHIPPED)
def test_results_are_the_python_loops_bytes(project_fmus, tmp_path, monkeypatch, name):
    assert len(SHIPPED) >= 6
    scenario = load_scenario(scenario_copy(tmp_path, name, project_fmus, short))

    def run(folder: Path):
        recorder = scenario.recorder(folder / "results.csv")  # streamed, as ehss-fmi run does
        with scenario.execution([recorder]) as execution:
            assert execution.run().completed
        recorder.write_csv(folder / "results.csv")
        return recorder.result, execution.native_loop, (folder / "results.csv").read_bytes()

    fast = run(tmp_path / "fast")
    monkeypatch.setattr(kernel, "_loaded", [None])  # the Python loop and formatter: the reference
    python = run(tmp_path / "python")
    # the C loop ran, then the Python loop; the FMI 3.0 plant's a depends directly on u: the
    # algebraic loop through the controller is iterated in Python
    assert fast[1] == ("fmi3" not in name) and not python[1]
    assert len(fast[0]) == 501 and all(fast[0].dtype[n].kind == "f" for n in fast[0].dtype.names)
    assert fast[0].dtype == python[0].dtype and fast[0].tobytes() == python[0].tobytes()
    assert fast[2] == python[2] == reference_csv(python[0])


def test_output_format_npy_writes_results_npy(project_fmus, tmp_path):
    edit = lambda text: short(text).replace("[output]\n", '[output]\nformat = "npy"\n')  # noqa: E731
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, edit))
    outputs = run_scenario(scenario, tmp_path / "out", figures=False, build=False)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["manifest.json", "results.npy", "summary.json"]
    stored = np.load(tmp_path / "out" / "results.npy")
    assert stored.dtype == outputs.result.dtype and stored.tobytes() == outputs.result.tobytes()
    assert outputs.summary["metrics"]["max_abs_u"] > 0  # metrics from the same run


def test_output_format_must_be_known(tmp_path):
    text = (SCENARIOS / "paper_step_200kg.toml").read_text().replace("[output]\n", '[output]\nformat = "xlsx"\n')
    with pytest.raises(ScenarioFormatError, match=r'output\.format = "?xlsx"?: must be one of "csv", "npy"'):
        parse_scenario(text, tmp_path / "x.toml")
