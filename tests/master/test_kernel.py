"""The master's C kernel (ehss_fmi.master.kernel): its float text is Python's repr, byte
for byte, and the recorder writes the same CSV with and without it."""

from __future__ import annotations

import numpy as np
import pytest

from ehss_fmi.master import Recorder, kernel

from test_results import drive  # feeds a recorder as the master does

pytestmark = pytest.mark.skipif(kernel.library() is None, reason="no C compiler: the kernel is not built")


def _repr_lines(values: np.ndarray) -> list[str]:
    return kernel.format_rows([values]).split("\n")[:-1]


def test_float_text_is_repr_on_random_bit_patterns():
    rng = np.random.default_rng(20261218)
    values = rng.integers(0, 2**64, size=200_000, dtype=np.uint64).view(np.float64)  # every exponent, nan, inf
    before = kernel.library().ehss_repr_fallbacks()
    assert _repr_lines(values) == [repr(v) for v in values.tolist()]
    # the fast path decides nearly all (subnormals, 1/2048 of the patterns, and near-ties go
    # to the interpreter): the comparison above is a test of kernel.c, not of the fallback
    assert kernel.library().ehss_repr_fallbacks() - before < 0.005 * values.size


@pytest.mark.parametrize("values", [
    [0.0, -0.0, 1.0, -1.0, 0.1, 0.5, 1 / 3, 2 / 3, 100.0, 1e15, 1e16, 1e-4, 1e-5, 1e22, 1e23, 9007199254740993.0,
     123456789012345678.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, float("inf"), -float("inf"),
     float("nan")],
    [2.0 ** k for k in range(-1074, 1024)],                       # powers of two: the asymmetric interval
    [float(f"{d}e{e}") for d in (1, 12, 999999999999999, 9007199254740993) for e in range(-323, 308)],
    [n * 1e-4 for n in range(30_000)] + [float(n) for n in range(-2000, 2000)],  # times and integers
], ids=["special", "powers_of_two", "decimals", "grid"])
def test_float_text_is_repr_on_edge_cases(values):
    assert _repr_lines(np.array(values)) == [repr(v) for v in values]


@pytest.mark.parametrize("variables", [["m.x"], ["m.x", "m.k", "m.b"]], ids=["float64_chunks", "mixed_chunks"])
def test_recorded_csv_is_the_same_with_and_without_the_kernel(tmp_path, monkeypatch, variables):
    fast = Recorder(variables, stream_to=tmp_path / "k.csv", chunk_rows=512)
    drive(fast, 3000)  # x = n (float64), k = n mod 7 (Int8), b = n even; time = n * 1e-3
    text = fast.write_csv(tmp_path / "k.csv").read_bytes()
    monkeypatch.setattr(kernel, "_loaded", [None])  # the Python reference
    plain = Recorder(variables, stream_to=tmp_path / "p.csv", chunk_rows=512)
    drive(plain, 3000)
    assert plain.write_csv(tmp_path / "p.csv").read_bytes() == text
    assert text.splitlines()[8].startswith(b"0.007,7.0") and len(text.splitlines()) == 3002
