"""Every FMI 2.0 type through connections, parameters, observers and results (PythonFMU
mocks); recorded inputs are the values sent; exact parameter values."""

from __future__ import annotations

import csv

import fmpy
import numpy as np
import pytest

from ehss_fmi.master import (
    Algorithm,
    Component,
    Connection,
    Experiment,
    Recorder,
    System,
    SystemConsistencyError,
    simulate,
)

H, STOP = 0.1, 1.0
N = round(STOP / H)


def chain(fmus, convert: bool = True, **params) -> System:
    """a (counter) -> b (counter): Integer, Boolean and String connections; b.count -> c.u
    (an Integer into a Real input: a lossless conversion, stated with convert)."""
    return System(
        [Component("a", fmus["MockCounter"], {"prefix": "a", **params}),
         Component("b", fmus["MockCounter"]),
         Component("c", fmus["MockIntegrator"])],
        [Connection("a.count", "b.increment"), Connection("a.even", "b.enable"), Connection("a.label", "b.tag"),
         Connection("b.count", "c.u", convert=convert)])


def expected_chain(first: int = 0) -> dict[str, list]:
    """The chain's recurrences written out: a counts by 1 from ``first``; b adds a.count
    while a.count is even; c integrates b.count (explicitly: x += h*u, u held)."""
    a = [first + n for n in range(N + 1)]
    b, x = [0], [0.0]
    for n in range(N):
        b.append(b[-1] + (a[n] if a[n] % 2 == 0 else 0))
        x.append(x[-1] + H * b[n])
    label_b = ["n=0"] + [f"n=a{a[n - 1]}{b[n]}" for n in range(1, N + 1)]
    return {"a.count": a, "a.even": [v % 2 == 0 for v in a], "a.label": [f"a{v}" for v in a],
            "b.count": b, "b.label": label_b, "b.increment": a, "b.enable": [v % 2 == 0 for v in a],
            "b.tag": [f"a{v}" for v in a], "c.x": x, "c.u": [float(v) for v in b]}


@pytest.mark.parametrize("algorithm", [Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL])
def test_three_component_chain_with_mixed_types(fmus, algorithm):
    names = list(expected_chain())
    rec = Recorder(names)
    order = ("c", "b", "a") if algorithm is Algorithm.GAUSS_SEIDEL else None  # GS without refresh = Jacobi
    outcome = simulate(chain(fmus, first=3), Experiment(stop=STOP, step=H, algorithm=algorithm, order=order), [rec])
    assert outcome.completed
    r = rec.result
    want = expected_chain(first=3)
    assert r.dtype["a.count"] == np.int32 and r.dtype["b.increment"] == np.int32
    assert r.dtype["a.even"] == np.bool_ and r.dtype["b.enable"] == np.bool_
    assert r.dtype["a.label"] == object and r.dtype["c.x"] == np.float64
    for name in names:
        if r.dtype[name] == np.float64:
            np.testing.assert_allclose(r[name], want[name], rtol=1e-12, atol=1e-12, err_msg=name)
        else:
            assert r[name].tolist() == want[name], name


def test_csv_keeps_types_and_shortest_floats(fmus, tmp_path):
    rec = Recorder(["a.count", "a.even", "a.label", "b.level", "c.x"])
    simulate(chain(fmus), Experiment(stop=STOP, step=H), [rec])
    rows = list(csv.reader(rec.write_csv(tmp_path / "r.csv").open()))
    assert rows[0] == ["time", "a.count", "a.even", "a.label", "b.level", "c.x"]
    assert rows[4][:4] == ["0.30000000000000004", "3", "false", "a3"]  # t_3 = 3*0.1 exactly as computed
    assert rows[1][:3] == ["0.0", "0", "true"] and rows[2][:3] == ["0.1", "1", "false"]
    text = (tmp_path / "r.csv").read_text().splitlines()
    assert text[2].split(",")[3] == '"a1"'  # strings quoted
    data = rec.result
    for row, expected in zip(rows[1:], data):  # every value parses back to the recorded one
        assert int(row[1]) == expected["a.count"] and float(row[4]) == expected["b.level"]
        assert float(row[5]) == expected["c.x"] and float(row[0]) == expected["time"]


def test_same_as_fmpy_simulate_fmu(fmus):
    """One FMU alone: the master's typed result equals FMPy's (dtypes and values)."""
    fmu = fmus["MockCounter"]
    names = ["count", "even", "level"]
    ref = fmpy.simulate_fmu(str(fmu), stop_time=STOP, output_interval=H, step_size=H, output=names,
                            start_values={"first": 4, "increment": 3})
    rec = Recorder([f"k.{n}" for n in names])
    simulate(System([Component("k", fmu, {"first": 4, "increment": 3})]), Experiment(stop=STOP, step=H), [rec])
    ours = rec.result
    assert len(ours) == len(ref) == N + 1
    np.testing.assert_allclose(ours["time"], ref["time"], rtol=0, atol=1e-12)
    for n in names:
        assert ours[f"k.{n}"].dtype == ref[n].dtype, n
        np.testing.assert_array_equal(ours[f"k.{n}"], ref[n], err_msg=n)


@pytest.mark.parametrize("algorithm", [Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL, Algorithm.JACOBI_DELAYED])
def test_recorded_input_is_the_value_sent(fmus, algorithm):
    """integ.u at t_n is what the integrator received at t_n: the gain's output at t_n
    (Jacobi, Gauss-Seidel) - not the value of the previous exchange read back."""
    system = System([Component("src", fmus["MockSource"], {"a": 2.0}), Component("gain", fmus["MockGain"], {"k": 3.0}),
                     Component("integ", fmus["MockIntegrator"])],
                    [Connection("src.y", "gain.u", scale=1e-3), Connection("gain.y", "integ.u")])  # mm -> m
    rec = Recorder(["gain.y", "integ.u", "gain.u", "src.y"])
    simulate(system, Experiment(stop=STOP, step=H, algorithm=algorithm), [rec])
    r = rec.result
    t = r["time"]
    np.testing.assert_allclose(r["src.y"], 2.0 * t, atol=1e-12)
    np.testing.assert_array_equal(r["gain.u"], 1e-3 * r["src.y"])
    if algorithm is Algorithm.JACOBI_DELAYED:  # the feedthrough output reaches integ one point late
        np.testing.assert_array_equal(r["integ.u"][1:], r["gain.y"][:-1])
        return
    np.testing.assert_array_equal(r["integ.u"], r["gain.y"])
    np.testing.assert_allclose(r["integ.u"], 6e-3 * t, rtol=1e-15, atol=1e-18)


# --------------------------------------------------------------------------- bad input


def _problems(system: System) -> str:
    with pytest.raises(SystemConsistencyError) as info:
        system.validate()
    return str(info.value)


def test_type_mismatch_needs_convert_and_lossy_is_refused(fmus):
    text = _problems(chain(fmus, convert=False))
    assert "connections[3]: type mismatch: b.count is Integer, c.u is Real; set convert = true" in text
    lossy = System([Component("c", fmus["MockIntegrator"]), Component("b", fmus["MockCounter"])],
                   [Connection("c.x", "b.increment", convert=True), Connection("b.label", "c.u", convert=True)])
    text = _problems(lossy)
    assert "connections[0]: cannot convert c.x (Real) to b.increment (Integer) without loss" in text
    assert "connections[1]: cannot convert b.label (String) to c.u (Real) without loss" in text


def test_scale_needs_a_float_target(fmus):
    system = System([Component("a", fmus["MockCounter"]), Component("b", fmus["MockCounter"])],
                    [Connection("a.count", "b.increment", scale=2.0)])
    assert "scale/offset need a floating-point target; b.increment is Integer" in _problems(system)


@pytest.mark.parametrize(("key", "value", "message"), [
    ("first", 2.5, "must be an exact integer (Integer), not a fraction"),
    ("first", 0.9999, "must be an exact integer (Integer), not a fraction"),
    ("first", "two", "must be an integer (Integer)"),
    ("first", 2**31, "is outside the Integer range"),
    ("first", True, "must be an integer (Integer)"),
    ("prefix", 3, "must be a string"),
    ("enable", 0.5, "must be true or false"),
    ("increment", [1, 2], "'increment' is a scalar Integer: got a list"),
])
def test_parameters_must_be_exact(fmus, key, value, message):
    system = System([Component("a", fmus["MockCounter"], {key: value})])
    assert f"components.a.parameters.{key}: {value!r}: {message}" in _problems(system)


def test_exact_parameter_values_are_accepted(fmus):
    rec = Recorder(["a.count", "a.label", "a.enable"])
    simulate(System([Component("a", fmus["MockCounter"], {"first": 7.0, "prefix": "x", "enable": 0})]),
             Experiment(stop=0.2, step=H), [rec])
    assert rec.result["a.count"].tolist() == [7, 7, 7]  # enable = 0 (false): no counting
    assert rec.result["a.label"][0] == "x7" and rec.result["a.enable"].tolist() == [False] * 3
