"""Recorder (interval, layout, CSV) and progress reporting."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy.util import read_csv, write_csv

from ehss_fmi.master import (
    Component,
    Connection,
    DefinitionError,
    Experiment,
    ProgressReporter,
    Recorder,
    System,
    simulate,
)


@pytest.fixture()
def ramp(fmus) -> System:
    return System([Component("src", fmus["MockSource"], {"a": 2.0}), Component("integ", fmus["MockIntegrator"])],
                  [Connection("src.y", "integ.u")])


def test_recorder_interval_and_final_point(ramp):
    rec = Recorder(["src.y", "integ.x"], interval=0.3)
    simulate(ramp, Experiment(stop=1.0, step=0.1), [rec])
    r = rec.result
    assert r.dtype.names == ("time", "src.y", "integ.x")
    np.testing.assert_allclose(r["time"], [0.0, 0.3, 0.6, 0.9, 1.0], atol=1e-15)
    np.testing.assert_allclose(r["src.y"], 2.0 * r["time"], atol=1e-12)  # y = a t


def test_interval_must_be_a_multiple_of_the_step(ramp):
    with pytest.raises(DefinitionError, match="recorder interval"):
        simulate(ramp, Experiment(stop=1.0, step=0.1), [Recorder(["src.y"], interval=0.25)])


def test_result_works_with_fmpy_csv_tools(ramp, tmp_path):
    rec = Recorder(["src.y", "integ.x"])
    simulate(ramp, Experiment(stop=0.5, step=0.1), [rec])
    write_csv(tmp_path / "fmpy.csv", rec.result)  # fmpy's own writer accepts it
    ours = read_csv(rec.write_csv(tmp_path / "ours.csv"))
    assert ours.dtype.names == ("time", "src.y", "integ.x")
    for name in ours.dtype.names:
        np.testing.assert_array_equal(ours[name], rec.result[name])  # %.17g round-trips


def test_write_csv_is_atomic(ramp, tmp_path, monkeypatch):
    rec = Recorder(["src.y"])
    simulate(ramp, Experiment(stop=0.5, step=0.1), [rec])
    target = tmp_path / "out.csv"
    target.write_text("previous complete result\n")

    def broken_rows(*args, **kwargs):  # the header is written already: partial content, then failure
        raise OSError("disk full")

    monkeypatch.setattr(rec, "_format", broken_rows)  # the chunk formatter (C kernel or Python)
    with pytest.raises(OSError, match="disk full"):
        rec.write_csv(target)
    assert target.read_text() == "previous complete result\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]  # no temp file left


def test_progress_reporter(ramp):
    calls = []
    simulate(ramp, Experiment(stop=1.0, step=0.01), [ProgressReporter(lambda t, f: calls.append((t, f)), updates=10)])
    fractions = [f for _, f in calls]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and len(calls) == 11
    assert fractions == sorted(fractions)
