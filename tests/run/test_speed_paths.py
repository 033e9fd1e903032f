"""The fast paths of the master (the C kernel's loop and CSV text) give the bytes of the
Python loop and formatter on every shipped scenario (shortened to 0.05 s: the wiring and
every recorded signal, not the length, is what differs between them)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ehss_fmi.master import kernel
from ehss_fmi.scenario import load_scenario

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
    assert fast[1] == ("fmi3" not in name) and not python[1]  # FMI 3.0 steps stay in Python
    assert len(fast[0]) == 501 and all(fast[0].dtype[n].kind == "f" for n in fast[0].dtype.names)
    assert fast[0].dtype == python[0].dtype and fast[0].tobytes() == python[0].tobytes()
    assert fast[2] == python[2] == reference_csv(python[0])
