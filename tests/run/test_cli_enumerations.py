"""Enumeration parameters by item name, through ``ehss-fmi run`` and ``ehss-fmi info``.

The project FMUs declare ``smoothing``, ``acceleration_source`` and ``profile`` as FMI
Enumerations whose items are the physics IntEnum names lower-cased. A scenario may give
either the item name or its value: both must give byte-identical results. An unknown
item or a fraction is one located error naming the key.
"""

from __future__ import annotations

import re

import pytest

from ehss_fmi.physics.parameters import Smoothing
from run_helpers import run_cli, scenario_copy

SHORT = ("stop = 1.5", "stop = 0.05")  # 500 steps of 1e-4 s: enough to tell the laws apart


def _run(tmp_path, tag, project_fmus, edit):
    folder = tmp_path / tag
    folder.mkdir()
    scenario = scenario_copy(folder, "paper_step_200kg", project_fmus,
                             lambda t: edit(t.replace(*SHORT)))
    out = folder / "out"
    done = run_cli("run", str(scenario), "--out", str(out), "--quiet", "--no-figures")  # results only
    return done, out


def _values(smoothing, source, profile):
    return lambda t: (t.replace("smoothing = 0,", f"smoothing = {smoothing},")
                      .replace("acceleration_source = 0 }", f"acceleration_source = {source} }}")
                      .replace("profile = 0,", f"profile = {profile},"))


def test_item_names_give_the_same_results_as_values(project_fmus, tmp_path):
    runs = {
        "values 0": _values(0, 0, 0),
        "names printed_atan": _values('"printed_atan"', '"measured"', '"step"'),
        "values 4": _values(4, 1, 2),
        "names tanh": _values('"tanh"', '"nominal_model"', '"smooth_step"'),
    }
    results = {}
    for i, (tag, edit) in enumerate(runs.items()):
        done, out = _run(tmp_path, f"r{i}", project_fmus, edit)
        assert done.returncode == 0, (tag, done.stderr)
        results[tag] = (out / "results.csv").read_bytes()
    assert results["names printed_atan"] == results["values 0"]
    assert results["names tanh"] == results["values 4"]
    # the parameters reach the FMUs: other values, other results
    assert results["values 4"] != results["values 0"]


@pytest.mark.parametrize("value,pattern", [
    ('"no_such_item"', r"'no_such_item': is not an item of Smoothing \(items: printed_atan = 0, "),
    ("2.5", r"2\.5: must be an exact integer \(Enumeration\), not a fraction"),
])
def test_bad_enumeration_value_is_a_located_error(project_fmus, tmp_path, value, pattern):
    done, out = _run(tmp_path, "bad", project_fmus,
                     lambda t: t.replace("smoothing = 0,", f"smoothing = {value},"))
    assert done.returncode == 1, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("ehss-fmi run: error:")]
    assert len(lines) == 1 and "paper_step_200kg.toml" in lines[0], done.stderr
    assert re.search(r"components\.controller\.parameters\.smoothing: " + pattern, done.stderr), \
        done.stderr
    assert not (out / "results.csv").exists()


def test_info_lists_the_items(project_fmus):
    done = run_cli("info", str(project_fmus / "SmcController.fmu"))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    row = next(i for i, line in enumerate(lines) if line.split()[:2] == ["smoothing", "Enumeration"])
    assert lines[row + 1].split("items: ")[1] == ", ".join(
        f"{e.name.lower()} = {e.value}" for e in Smoothing)
