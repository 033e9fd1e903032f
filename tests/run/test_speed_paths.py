"""The fast paths of the master (the C kernel's CSV text) give the bytes of the Python
reference on every shipped scenario (shortened to 0.05 s: the wiring and every recorded signal, not
the length, is what differs between them)."""

from __future__ import annotations

import re

import pytest

from ehss_fmi.run import run_scenario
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
def test_results_csv_is_the_reference_text(project_fmus, tmp_path, name):
    assert len(SHIPPED) >= 6
    scenario = load_scenario(scenario_copy(tmp_path, name, project_fmus, short))
    outputs = run_scenario(scenario, tmp_path / "out", figures=False, build=False)
    result = outputs.result
    assert len(result) == 501 and all(result.dtype[n].kind == "f" for n in result.dtype.names)
    assert (tmp_path / "out" / "results.csv").read_bytes() == reference_csv(result)
