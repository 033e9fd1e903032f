"""Instantiate/free cycles leak nothing of ours: the C heap (loader and PythonFMU's C++
objects) does not grow, and no Python-heap growth is allocated under a frame of the FMU's
bundled code. What does grow is PythonFMU 0.7.0's findClass leak (about 1 kB per
instantiation, docs/fmus.md "Long-lived hosts"), which the measurement must see, or it
would not be measuring anything."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from ehss_fmi.fmu.build import Model

_BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "fmu_memory.py"
_spec = importlib.util.spec_from_file_location("ehss_fmu_memory", _BENCH)
fmu_memory = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fmu_memory)


def test_no_per_instantiation_growth_of_ours(fmus):
    m = fmu_memory.measure(fmus[Model.PLANT], cycles=150, warmup=30)
    assert abs(m["c_heap"]) < 100.0, m  # B per cycle (noise); the loader alone holds ~300 B per instance
    assert m["python_heap_ours"] <= 4.0, m
    # PythonFMU's own leak: the MRO list, reprs and their bytes, the class name, the path
    assert 700.0 < m["python_heap"] < 1500.0, m
