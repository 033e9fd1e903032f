"""Every FMI 2.0 and 3.0 type and FMI 3.0 arrays with the C test FMUs (tests/cfmus):
connections, parameters, results against fmpy.simulate_fmu, and the bad-input refusals."""

from __future__ import annotations

import csv
import re

import fmpy
import numpy as np
import pytest

from ehss_fmi.master import (
    Algorithm,
    Component,
    Connection,
    Execution,
    Experiment,
    Recorder,
    System,
    SystemConsistencyError,
    simulate,
)

H = 0.01
NUMERIC3 = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")

#: per type: the scenario value (extremes of each range) and the value the FMU then holds
VALUES = {
    2: {"Real": (0.03, 0.03), "Integer": (-2**31, -2**31), "Boolean": (True, True),
        "String": ('h\u00e9llo, "world"', 'h\u00e9llo, "world"'), "Enumeration": ("Option3", 3)},
    3: {"Float32": (0.1, float(np.float32(0.1))), "Float64": (0.03, 0.03), "Int8": (-128, -128), "UInt8": (255, 255),
        "Int16": (-2**15, -2**15), "UInt16": (2**16 - 1, 2**16 - 1), "Int32": (-2**31, -2**31),
        "UInt32": (2**32 - 1, 2**32 - 1), "Int64": (-2**63, -2**63), "UInt64": (2**64 - 1, 2**64 - 1),
        "Boolean": (True, True), "String": ('h\u00e9llo, "world"', 'h\u00e9llo, "world"'),
        "Binary": ("00ff10", b"\x00\xff\x10"), "Enumeration": ("Option3", 3)},
}
DTYPES = {"Real": np.float64, "Integer": np.int32, "Boolean": np.bool_, "String": object, "Float32": np.float32,
          "Float64": np.float64, "Int8": np.int8, "UInt8": np.uint8, "Int16": np.int16, "UInt16": np.uint16,
          "Int32": np.int32, "UInt32": np.uint32, "Int64": np.int64, "UInt64": np.uint64, "Binary": object}


@pytest.mark.parametrize("version", [2, 3])
def test_every_type_through_parameters_connections_and_results(cfmu_kit, version):
    """k1.T_input is set as a constant (scenario value), k1.T_output -> k2.T_input for
    every type; k2.T_output echoes it from t = 0 on (direct feedthrough, ordered)."""
    fmu = cfmu_kit.feedthrough(version)
    values = VALUES[version]
    system = System([Component("k1", fmu, {f"{t}_input": v for t, (v, _) in values.items()}), Component("k2", fmu)],
                    [Connection(f"k1.{t}_output", f"k2.{t}_input") for t in values])
    names = [f"k2.{t}_output" for t in values] + [f"k2.{t}_input" for t in values]
    rec = Recorder(names)
    assert simulate(system, Experiment(stop=3 * H, step=H, algorithm=Algorithm.JACOBI), [rec]).completed
    r = rec.result
    for t, (_, held) in values.items():
        enum_dtype = np.int32 if version == 2 else np.int64
        for name in (f"k2.{t}_output", f"k2.{t}_input"):
            assert r.dtype[name] == (enum_dtype if t == "Enumeration" else DTYPES[t]), name
            assert r[name].tolist() == [held] * 4, name


def _all_outputs(version: int) -> list[str]:
    types = ("Real", "Integer", "Boolean", "Enumeration") if version == 2 else (*NUMERIC3, "Boolean", "Enumeration")
    names = [f"{t}_output" for t in types] + [f"{t}_parameter_output" for t in types]
    if version == 3:
        names += ["Float64_integral", "Int32_counter", "Float64_matrix_output", "Float64_vector_output"]
    else:
        names += ["Real_integral", "Integer_counter"]
    return names


@pytest.mark.parametrize("version", [2, 3])
def test_same_result_as_fmpy_simulate_fmu(cfmu_kit, version):
    """The FMU alone, every numeric/boolean output and the arrays recorded: dtypes, shapes
    and values equal FMPy's (FMPy does not record String/Binary)."""
    fmu = cfmu_kit.feedthrough(version)
    real = "Real" if version == 2 else "Float64"
    start = {f"{real}_input": 2.5, "Boolean_input": True, "Enumeration_input": 3,
             f"{'Integer' if version == 2 else 'Int16'}_input": -7}
    if version == 3:
        start.update({"Float64_matrix_input": [1.0, 2.0, 3.0, 4.0, 5.0, 6.5], "UInt64_input": 2**63 + 5})
    names = _all_outputs(version)
    ref = fmpy.simulate_fmu(str(fmu), stop_time=5 * H, output_interval=H, step_size=H, output=names,
                            start_values=start)
    rec = Recorder([f"k.{n}" for n in names])
    simulate(System([Component("k", fmu, start)]), Experiment(stop=5 * H, step=H), [rec])
    ours = rec.result
    assert len(ours) == len(ref) == 6
    np.testing.assert_allclose(ours["time"], ref["time"], rtol=0, atol=1e-15)
    for n in names:
        assert ours.dtype[f"k.{n}"] == ref.dtype[n], n
        if ref.dtype[n].base.kind == "f":  # FMPy accumulates t += h: steps differ in the last bit
            np.testing.assert_allclose(ours[f"k.{n}"], ref[n], rtol=1e-15, atol=0, err_msg=n)
        else:
            np.testing.assert_array_equal(ours[f"k.{n}"], ref[n], err_msg=n)
    if version == 3:
        assert ours["k.Float64_matrix_output"][0].tolist() == [[2.0, 4.0, 6.0], [8.0, 10.0, 12.5]]
        assert ours["k.UInt64_output"][-1] == 2**63 + 5


def test_arrays_whole_and_elements_with_structural_dimensions(cfmu_kit, tmp_path):
    """n = 4 (structural parameter) on both sides; a whole-array connection of shape (4,),
    an element of the [2,3] matrix into a scalar; array parameters from (TOML) lists."""
    fmu = cfmu_kit.feedthrough(3)
    system = System(
        [Component("a", fmu, {"n": 4, "Float64_vector_parameter": [1.0, 2.0, 3.0, 4.0],
                              "Float64_matrix_input": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]}),
         Component("b", fmu, {"n": 4, "Float64_vector_parameter": [0.25, 0.25, 0.25, 0.25]})],
        [Connection("a.Float64_vector_output", "b.Float64_vector_input"),
         Connection("a.Float64_matrix_output[1,2]", "b.Float64_input", scale=2.0)])
    rec = Recorder(["b.Float64_vector_output", "b.Float64_vector_input", "b.Float64_output", "a.Float64_vector_output[3]"])
    simulate(system, Experiment(stop=2 * H, step=H), [rec])
    r = rec.result
    assert r.dtype["b.Float64_vector_output"].shape == (4,)
    np.testing.assert_array_equal(r["b.Float64_vector_output"], [[1.25, 2.25, 3.25, 4.25]] * 3)
    np.testing.assert_array_equal(r["b.Float64_vector_input"], [[1.0, 2.0, 3.0, 4.0]] * 3)
    np.testing.assert_array_equal(r["b.Float64_output"], [2.0 * (6.0 + 0.5)] * 3)  # 2 * (param 6 + input 0.5)
    np.testing.assert_array_equal(r["a.Float64_vector_output[3]"], [4.0] * 3)
    with rec.write_csv(tmp_path / "r.csv").open() as handle:
        header = next(csv.reader(handle))
    assert header == ["time"] + [f"b.Float64_vector_output[{i}]" for i in range(4)] + [
        f"b.Float64_vector_input[{i}]" for i in range(4)] + ["b.Float64_output", "a.Float64_vector_output[3]"]


def test_enumeration_by_item_name_and_exactness(cfmu_kit):
    fmu = cfmu_kit.feedthrough(3)
    rec = Recorder(["k.Enumeration_parameter_output"])
    simulate(System([Component("k", fmu, {"Enumeration_parameter": "Option1"})]), Experiment(stop=H, step=H), [rec])
    assert rec.result["k.Enumeration_parameter_output"].tolist() == [1, 1]
    for value, message in (("Option9", "is not an item of Option (items: Option1 = 1, Option2 = 2, Option3 = 3)"),
                           (2.5, "must be an exact integer (Enumeration), not a fraction"),
                           (7, "is not a value of Option")):
        with pytest.raises(SystemConsistencyError, match=r"components\.k\.parameters\.Enumeration_parameter: .*" + re.escape(message)):
            System([Component("k", fmu, {"Enumeration_parameter": value})]).validate()


def _problems(system: System) -> str:
    with pytest.raises(SystemConsistencyError) as info:
        system.validate()
    return str(info.value)


def test_array_shape_and_element_errors(cfmu_kit):
    fmu = cfmu_kit.feedthrough(3)
    text = _problems(System(
        [Component("a", fmu, {"n": 5}), Component("b", fmu, {"n": 4, "Float64_vector_parameter": [1.0, 2.0]})],
        [Connection("a.Float64_vector_output", "b.Float64_vector_input"),
         Connection("a.Float64_matrix_output[2,0]", "b.Float64_input"),
         Connection("a.Float64_matrix_output", "b.Float32_input"),
         Connection("a.Float64_output[0]", "b.Int8_input")]))
    assert ("connections[0]: shape mismatch: a.Float64_vector_output has shape (5,), b.Float64_vector_input has "
            "shape (4,)") in text
    assert ("connections[1].source: a.Float64_matrix_output[2,0]: element index [2,0] is out of range for "
            "'Float64_matrix_output' of shape (2, 3) (indices start at 0)") in text
    assert "connections[2]: type mismatch: a.Float64_matrix_output is Float64, b.Float32_input is Float32" in text
    assert "connections[2]: shape mismatch" in text
    assert "connections[3].source: a.Float64_output[0]: 'Float64_output' is a scalar Float64; it has no element [0]" in text
    assert ("components.b.parameters.Float64_vector_parameter: [1.0, 2.0]: 'Float64_vector_parameter' has shape (4,): "
            "the list must have 4 values") in text


def test_clock_variables_are_refused_by_name(cfmu_kit):
    fmu = cfmu_kit.feedthrough(3, clock=True)
    text = _problems(System([Component("a", fmu), Component("b", fmu)], [Connection("a.Boolean_output", "b.clock")]))
    assert "connections[0].target: b.clock is a Clock variable; the master does not support Clock variables" in text
    with pytest.raises(SystemConsistencyError, match="observers.0..variables.0.: a.clock is a Clock variable"):
        with Execution(System([Component("a", fmu)]), Experiment(stop=H, step=H), [Recorder(["a.clock"])]):
            pass


def test_lossless_conversions_between_types(cfmu_kit):
    """Int16 -> Int32 -> Float64 and Boolean -> UInt8, Float32 -> Float64, stated with convert."""
    fmu = cfmu_kit.feedthrough(3)
    system = System([Component("a", fmu, {"Int16_input": -300, "Boolean_input": True, "Float32_input": 0.1}),
                     Component("b", fmu), Component("c", fmu)],
                    [Connection("a.Int16_output", "b.Int32_input", convert=True),
                     Connection("a.Int16_output", "b.Float64_input", convert=True, scale=0.5),
                     Connection("a.Boolean_output", "b.UInt8_input", convert=True),
                     Connection("a.Float32_output", "c.Float64_input", convert=True)])
    rec = Recorder(["b.Int32_output", "b.Float64_output", "b.UInt8_output", "c.Float64_output"])
    simulate(system, Experiment(stop=H, step=H), [rec])
    r = rec.result
    assert r["b.Int32_output"].tolist() == [-300, -300] and r["b.Float64_output"].tolist() == [-150.0, -150.0]
    assert r["b.UInt8_output"].tolist() == [1, 1]
    assert r["c.Float64_output"].tolist() == [float(np.float32(0.1))] * 2  # exact: 0.10000000149011612
    text = _problems(System([Component("a", fmu), Component("b", fmu)],
                            [Connection("a.Int32_output", "b.Int16_input", convert=True),
                             Connection("a.Int64_output", "b.Float64_input", convert=True),
                             Connection("a.UInt8_output", "b.Int8_input", convert=True)]))
    for i, (a, b) in enumerate((("Int32", "Int16"), ("Int64", "Float64"), ("UInt8", "Int8"))):
        assert f"connections[{i}]: cannot convert a.{a}_output ({a}) to b.{b}_input ({b}) without loss" in text


def test_single_element_of_an_input_array(cfmu_kit):
    """A connection into one element: the other elements keep their start values (0)."""
    fmu = cfmu_kit.feedthrough(3)
    system = System([Component("a", fmu, {"Float64_input": 0.5}), Component("b", fmu)],
                    [Connection("a.Float64_output", "b.Float64_vector_input[1]")])
    rec = Recorder(["b.Float64_vector_output", "b.Float64_vector_input[1]"])
    simulate(system, Experiment(stop=H, step=H), [rec])
    np.testing.assert_array_equal(rec.result["b.Float64_vector_output"], [[10.0, 20.5, 30.0]] * 2)
    assert rec.result["b.Float64_vector_input[1]"].tolist() == [0.5, 0.5]


def test_a_scenario_file_with_typed_values_lists_and_elements(cfmu_kit, tmp_path):
    from ehss_fmi.scenario import load_scenario

    fmu = cfmu_kit.feedthrough(3)
    path = tmp_path / "typed.toml"
    path.write_text(f"""
[scenario]
name = "typed"
[components.a]
fmu = "{fmu}"
[components.a.parameters]
n = 2
Float64_vector_parameter = [1.5, -2.5]
Enumeration_input = "Option2"
Int8_input = -3
Boolean_input = true
String_input = "vendor"
Binary_input = "c0ffee"
[components.b]
fmu = "{fmu}"
parameters = {{ n = 2 }}
[[connections]]
source = "a.Float64_vector_output"
target = "b.Float64_vector_input"
[[connections]]
source = "a.Int8_output"
target = "b.Int32_input"
convert = true
[[connections]]
source = "a.Enumeration_output"
target = "b.Enumeration_input"
[[connections]]
source = "a.Boolean_output"
target = "b.Boolean_input"
[[connections]]
source = "a.String_output"
target = "b.String_input"
[[connections]]
source = "a.Binary_output"
target = "b.Binary_input"
[experiment]
stop = 0.02
communication_step = 0.01
[output]
variables = ["b.Float64_vector_output", "b.Int32_output", "b.Enumeration_output", "b.Boolean_output",
             "b.String_output", "b.Binary_output"]
""")
    scenario = load_scenario(path)
    rec = scenario.recorder()
    simulate(scenario.system(), scenario.experiment, [rec])
    r = rec.result
    np.testing.assert_array_equal(r["b.Float64_vector_output"], [[11.5, 17.5]] * 3)  # + (10, 20)
    assert r["b.Int32_output"].tolist() == [-3] * 3 and r["b.Enumeration_output"].tolist() == [2] * 3
    assert r["b.Boolean_output"].tolist() == [True] * 3 and r["b.String_output"].tolist() == ["vendor"] * 3
    assert r["b.Binary_output"].tolist() == [b"\xc0\xff\xee"] * 3
    text = rec.write_csv(tmp_path / "r.csv").read_text().splitlines()
    assert text[0] == ('"time","b.Float64_vector_output[0]","b.Float64_vector_output[1]","b.Int32_output",'
                       '"b.Enumeration_output","b.Boolean_output","b.String_output","b.Binary_output"')
    assert text[1] == '0.0,11.5,17.5,-3,2,true,"vendor",c0ffee'


def test_variable_step_error_outputs_must_be_float64_scalars(cfmu_kit):
    from ehss_fmi.master import StepControl

    fmu = cfmu_kit.feedthrough(3)
    exp = Experiment(stop=H, step=H, algorithm=Algorithm.VARIABLE_STEP,
                     step_control=StepControl(outputs=("a.Int32_counter", "a.Float64_vector_output")))
    with pytest.raises(SystemConsistencyError) as info:
        with Execution(System([Component("a", fmu)]), exp):
            pass
    text = str(info.value)
    assert ("experiment.step_control.outputs[0]: a.Int32_counter is Int32; the step-size error is estimated on "
            "Real/Float64 scalars") in text
    assert "experiment.step_control.outputs[1]: a.Float64_vector_output is Float64 of shape (3,)" in text


def test_an_array_input_driven_whole_and_by_element_is_refused(cfmu_kit):
    fmu = cfmu_kit.feedthrough(3)
    text = _problems(System([Component("a", fmu), Component("b", fmu)],
                            [Connection("a.Float64_vector_output", "b.Float64_vector_input"),
                             Connection("a.Float64_output", "b.Float64_vector_input[2]"),
                             Connection("a.Float64_output", "b.Float64_matrix_input[1,0]"),
                             Connection("a.Float64_output", "b.Float64_matrix_input[1, 0]")]))
    assert ("connections[1].target: b.Float64_vector_input[2] overlaps the input driven by connections[0]") in text
    assert ("connections[3].target: b.Float64_matrix_input[1, 0] overlaps the input driven by connections[2]") in text


def test_an_absurd_structural_dimension_is_a_located_error(cfmu_kit):
    fmu = cfmu_kit.feedthrough(3)
    text = _problems(System([Component("a", fmu, {"n": 10**12}), Component("b", fmu)],
                            [Connection("a.Float64_vector_output", "b.Float64_vector_input")]))
    assert ("connections[0].source: a.Float64_vector_output: 'Float64_vector_output' would have shape "
            "(1000000000000,) (1000000000000 values): arrays the master exchanges have at most 1000000 values") in text
