"""The master's C kernel (ehss_fmi.master.kernel): its float text is Python's repr, byte
for byte, and the recorder writes the same CSV with and without it."""

from __future__ import annotations

import signal
import tracemalloc

import numpy as np
import pytest

from ehss_fmi.master import (
    Algorithm,
    Component,
    Connection,
    Execution,
    Experiment,
    ProgressReporter,
    Recorder,
    System,
    kernel,
)

from cfmus.kit import Capabilities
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


# --------------------------------------------------------------------------- the loop in C


def _kit_system(cfmu_kit, step_multiple: int = 1) -> System:
    """Van der Pol -> two fast kit FMUs (a feedthrough chain a -> b, feedback b.y1 -> a.u3
    through a lag, a scaled connection) -> the typed feedthrough FMU (Integer, Boolean)."""
    fast = cfmu_kit.fast(2)
    return System(
        [Component("vdp", cfmu_kit.van_der_pol(2)), Component("a", fast, {"k": 3.0}),
         Component("b", fast, step_multiple=step_multiple), Component("ft", cfmu_kit.feedthrough(2))],
        [Connection("vdp.x0", "a.u1"), Connection("vdp.x1", "a.u2", scale=1e-3, offset=0.5),
         Connection("a.g1", "b.u1"), Connection("b.y1", "a.u3"), Connection("b.g1", "ft.Real_input"),
         Connection("ft.Integer_counter", "ft.Integer_input"),
         Connection("ft.Boolean_parameter_output", "ft.Boolean_input")])


RECORDED = ["vdp.x0", "a.g1", "a.g2", "a.y3", "b.y1", "b.g1", "ft.Real_integral", "ft.Integer_output",
            "ft.Boolean_output", "ft.Real_output"]


def _run(system: System, experiment: Experiment, observers=()) -> tuple[Recorder, bool, object]:
    rec = Recorder(RECORDED, chunk_rows=700)  # chunks end inside the kernel's segments
    with Execution(system, experiment, [rec, *observers]) as execution:
        outcome = execution.run()
    return rec, execution.native_loop, outcome


@pytest.mark.parametrize("algorithm", [Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL, Algorithm.JACOBI_DELAYED])
def test_native_loop_is_bit_identical_to_the_python_loop(cfmu_kit, monkeypatch, algorithm):
    system, exp = _kit_system(cfmu_kit), Experiment(stop=3.0, step=1e-3, algorithm=algorithm)
    native, used, outcome = _run(system, exp)
    assert used and outcome.completed
    monkeypatch.setattr(kernel, "_loaded", [None])  # the Python loop, the reference
    python, used, _ = _run(system, exp)
    assert not used
    assert python.result.dtype == native.result.dtype and python.result.tobytes() == native.result.tobytes()
    r = native.result
    assert len(r) == 3001 and r["ft.Integer_output"][-1] in (2999, 3000) and r["ft.Boolean_output"].all()
    assert np.ptp(r["b.y1"]) > 0.1 and np.ptp(r["b.g1"]) > 1.0  # the lag and the chain moved
    if algorithm is not Algorithm.JACOBI_DELAYED:  # b's gain of a's output of the same point
        assert np.array_equal(r["b.g1"], 2.0 * r["a.g1"])


def test_native_loop_runs_fmi3_bit_identically(cfmu_kit, monkeypatch):
    system = System(
        [Component("vdp", cfmu_kit.van_der_pol(3)), Component("a", cfmu_kit.fast(3), {"k": 3.0}),
         Component("ft", cfmu_kit.feedthrough(3))],
        [Connection("vdp.x0", "a.u1", scale=-2.0), Connection("a.g1", "ft.Float64_input"),
         Connection("ft.Int32_counter", "ft.Int32_input"), Connection("ft.UInt8_parameter_output", "ft.UInt8_input"),
         Connection("ft.Boolean_parameter_output", "ft.Boolean_input")])
    exp = Experiment(stop=1.0, step=1e-3)

    def run() -> tuple[Recorder, bool]:
        rec = Recorder(["vdp.x0", "vdp.x1", "a.y1", "ft.Float64_output", "ft.Float64_integral", "ft.Int32_output",
                        "ft.UInt8_output", "ft.Boolean_output"])
        with Execution(system, exp, [rec]) as execution:
            assert execution.run().completed
        return rec, execution.native_loop

    native, used = run()
    monkeypatch.setattr(kernel, "_loaded", [None])
    python, python_used = run()
    assert used and not python_used
    assert native.result.dtype == python.result.dtype and native.result.tobytes() == python.result.tobytes()
    r = native.result
    assert r["ft.Int32_output"][-1] in (999, 1000) and r["ft.UInt8_output"][-1] == 6 and r["ft.Boolean_output"].all()
    # ft copies a.g1 = k * u1 = 3 (-2 x0) of the same point (the feedthrough chain), a.y1 lags it
    assert np.array_equal(r["ft.Float64_output"], 3.0 * (-2.0 * r["vdp.x0"])) and np.ptp(r["a.y1"]) > 1.0


def test_what_the_kernel_does_not_run_keeps_the_python_loop(cfmu_kit):
    exp = Experiment(stop=0.1, step=1e-3)
    assert _run(_kit_system(cfmu_kit), exp)[1]
    assert not _run(_kit_system(cfmu_kit, step_multiple=2), exp)[1]  # multi-rate steps: Python
    _, used, _ = _run(_kit_system(cfmu_kit), exp, [Recorder(["vdp.x1"])])  # a second recorder: Python
    assert not used


def test_progress_and_interrupts_at_the_same_points_in_both_loops(cfmu_kit, monkeypatch):
    from ehss_fmi import interrupts

    def run() -> tuple[list, float, int, bool]:
        calls = []

        def progress(t, fraction):
            calls.append((t, fraction))
            if fraction >= 0.5:
                monkeypatch.setattr(interrupts, "_pending", signal.SIGINT)  # as the handler does

        rec = Recorder(RECORDED)
        with pytest.raises(interrupts.Interrupted) as stop:
            with Execution(_kit_system(cfmu_kit), Experiment(stop=4.0, step=1e-3),
                           [rec, ProgressReporter(progress, updates=8)]) as execution:
                execution.run()
        return calls, stop.value.time, rec.rows, execution.native_loop

    native = run()
    monkeypatch.setattr(kernel, "_loaded", [None])
    python = run()
    assert native[3] and not python[3]
    assert native[:3] == python[:3]
    assert native[0][-1] == (2.0, 0.5) and native[1] == 2.0 and native[2] == 2001  # stopped at t = 2 s


def test_discarded_step_ends_the_run_at_the_same_point_in_both_loops(fmus, monkeypatch):
    def run():
        system = System([Component("src", fmus["MockSource"], {"a": 1.0}),
                         Component("dut", fmus["MockDiscard"], {"discard_at": 0.5})],
                        [Connection("src.y", "dut.u")])
        rec = Recorder(["dut.x", "src.y"])
        with Execution(system, Experiment(stop=1.0, step=0.01), [rec]) as execution:
            outcome = execution.run()
        return outcome, rec.result, execution.native_loop

    native = run()
    monkeypatch.setattr(kernel, "_loaded", [None])
    python = run()
    assert native[2] and not python[2]
    assert (native[0].completed, native[0].steps, native[0].time, native[0].message) == \
        (python[0].completed, python[0].steps, python[0].time, python[0].message)
    assert native[0].steps == 50 and "discarded fmi2DoStep at t=0.5" in native[0].message
    assert native[1].tobytes() == python[1].tobytes() and len(native[1]) == 51


def _status_run(fmu, tmp_path, caplog) -> tuple[object, bytes, bool, list]:
    """Van der Pol (a C kit FMU returning a status of ``Capabilities``) 0.05 s in 1 ms steps:
    its outcome, results.csv (streamed), which loop ran, and the log records."""
    caplog.clear()
    rec = Recorder(["vdp.x0", "vdp.x1"], stream_to=tmp_path / "r.csv", chunk_rows=16)
    with caplog.at_level("DEBUG"):
        with Execution(System([Component("vdp", fmu)]), Experiment(stop=0.05, step=1e-3), [rec]) as execution:
            outcome = execution.run()
        text = rec.write_csv(tmp_path / "r.csv").read_bytes()
    records = [(r.name, r.levelname, r.getMessage()) for r in caplog.records]
    return outcome, text, execution.native_loop, records


def _same_outcome(a, b) -> None:
    assert (a.completed, a.steps, a.time, a.message, a.rejected_steps) == \
        (b.completed, b.steps, b.time, b.message, b.rejected_steps)


@pytest.mark.parametrize("version", [2, 3])
def test_warnings_of_a_c_fmu_are_the_same_in_both_loops(cfmu_kit, tmp_path, monkeypatch, caplog, version):
    """fmi2Warning/fmi3Warning from doStep (the kit's ``warn_at``): three warnings, two of
    them in one kernel segment and one chunk, the run goes on; the same records in the
    same order, the same outcome and CSV bytes as the Python loop."""
    fmu = cfmu_kit.van_der_pol(version, capabilities=Capabilities(warn_at=(0.0105, 0.0305, 0.0315)))
    native = _status_run(fmu, tmp_path / "n", caplog)
    monkeypatch.setattr(kernel, "_loaded", [None])  # the Python loop, the reference
    python = _status_run(fmu, tmp_path / "p", caplog)
    assert native[2] and not python[2]
    _same_outcome(native[0], python[0])
    assert native[0].completed and native[0].steps == 50
    assert native[1] == python[1] and len(native[1].splitlines()) == 52
    assert native[3] == python[3]
    # the FMU's message (a warning), then the master's line for the status (debug: the
    # message says it all), for the steps from t_n = n h, n = 10, 30, 31 (the FMU prints %.17g)
    expected = []
    for i, (n, at) in enumerate([(10, 0.0105), (30, 0.0305), (31, 0.0315)]):
        t = 0.0 + n * 1e-3
        text = f"[warning] logStatusWarning: warning {i} at t={at:.17g} (step from t={t:.17g})"
        expected += [("ehss_fmi.master.fmi", "WARNING", f"vdp: {text}"),
                     ("ehss_fmi.master.fmi", "DEBUG", f"vdp: fmi{version}DoStep returned warning at t={t:g}: {text}")]
    assert [r for r in native[3] if "warning" in r[2]] == expected


@pytest.mark.parametrize("version", [2, 3])
def test_a_c_fmus_discard_ends_the_run_at_the_same_point_in_both_loops(cfmu_kit, tmp_path, monkeypatch, caplog,
                                                                     version):
    fmu = cfmu_kit.van_der_pol(version, capabilities=Capabilities(discard_at=0.0205))
    native = _status_run(fmu, tmp_path / "n", caplog)
    monkeypatch.setattr(kernel, "_loaded", [None])
    python = _status_run(fmu, tmp_path / "p", caplog)
    assert native[2] and not python[2]
    _same_outcome(native[0], python[0])
    # the step from t = 0.020 s is refused: 20 steps done, the rows of t = 0 ... 0.020 s kept
    assert not native[0].completed and native[0].steps == 20 and native[0].time == pytest.approx(0.02, abs=1e-15)
    assert native[1] == python[1] and len(native[1].splitlines()) == 22
    assert native[3] == python[3]
    h = 21 * 1e-3 - 20 * 1e-3  # to the next grid point: 0.0010000000000000009
    text = f"[discard] logStatusDiscard: doStep from t={0.02:.17g} over h={h:.17g} discarded: the state stays at t"
    assert native[0].message == f"component 'vdp' discarded fmi{version}DoStep at t=0.02 s: {text}"
    assert [r for r in native[3] if "discard" in r[2]] == [
        ("ehss_fmi.master.fmi", "WARNING", f"vdp: {text}"),  # the FMU's message, then the master's
        ("ehss_fmi.master.execution", "WARNING", f"simulation stopped early: {native[0].message}")]


def test_native_loop_streams_a_long_run_in_bounded_memory(cfmu_kit, tmp_path):
    steps = 200_000  # 200001 rows x 3 float64 = 4.8 MB if kept, 11 MB of CSV text
    rec = Recorder(["vdp.x0", "vdp.x1"], stream_to=tmp_path / "r.csv", memory_limit=0, chunk_rows=1000)
    with Execution(System([Component("vdp", cfmu_kit.van_der_pol(2))]), Experiment(stop=steps * 1e-3, step=1e-3),
                   [rec]) as execution:
        tracemalloc.start()
        try:
            assert execution.run().completed
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    assert execution.native_loop and not rec.in_memory
    assert peak < 1_000_000, peak  # a chunk of 1000 rows and its text (~70 kB), not the run
    with rec.write_csv(tmp_path / "r.csv").open() as handle:
        assert sum(1 for _ in handle) == steps + 2


def _cached_kernel(tmp_path, monkeypatch):
    """A private cache holding a copy of the built kernel; ``kernel.library`` will load
    from it anew."""
    import shutil

    built = kernel._cache_dir() / f"kernel-{kernel._digest()}.so"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    folder = tmp_path / "ehss-fmi"
    folder.mkdir(mode=0o700)
    copy = folder / built.name
    shutil.copy(built, copy)
    copy.chmod(0o644)
    monkeypatch.setattr(kernel, "_loaded", [])
    return copy


def test_a_cached_kernel_of_this_user_is_loaded(tmp_path, monkeypatch):
    _cached_kernel(tmp_path, monkeypatch)
    assert kernel.library() is not None


@pytest.mark.parametrize("tamper", ["folder_writable", "file_writable", "symlink", "other_owner"])
def test_a_cached_kernel_others_could_have_written_is_not_loaded(tmp_path, monkeypatch, caplog, tamper):
    """The library's name is predictable (a hash of the published source): a file planted in a
    cache that others can write must not run. One warning; the Python loop runs instead."""
    import os

    path = _cached_kernel(tmp_path, monkeypatch)
    if tamper == "folder_writable":
        path.parent.chmod(0o777)
        expected = f"its folder {path.parent} is writable by others (mode 777)"
    elif tamper == "file_writable":
        path.chmod(0o666)
        expected = f"its file {path} is writable by others (mode 666)"
    elif tamper == "symlink":
        target = tmp_path / "elsewhere.so"
        path.rename(target)
        path.symlink_to(target)
        expected = f"{path} is not a regular file"
    else:
        if os.geteuid() != 0:
            pytest.skip("changing a file's owner needs root")
        os.chown(path, 4242, -1)
        expected = f"its file {path} belongs to uid 4242, not to this user (0)"
    with caplog.at_level("WARNING", logger="ehss_fmi.master.kernel"):
        assert kernel.library() is None
    (record,) = [r for r in caplog.records if r.name == "ehss_fmi.master.kernel"]
    assert record.getMessage() == (f"master kernel {path} not loaded (the Python loop runs instead, with the "
                                   f"same results): {expected}; remove it or set EHSS_FMI_KERNEL=0")
    assert kernel.library() is None  # decided once per process
