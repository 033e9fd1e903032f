"""SSP archives whose elements, systems and connectors have names as other tools write
them ("DC-Motor", "Drive Train", "speed out"; OMSimulator and ecos accept them): they run
through the CLI and the Python API and give exactly the results of the same archive written
with identifier names (same FMUs, same arithmetic, so ``np.array_equal``); results are named
by the path (``Drive Train.DC-Motor.Real_output``), quoted in results.csv's header. A name the
master cannot use (a control character, a dot inside one name) is refused with a located
one-line error. ecos runs a flat archive with such names and agrees. Everything is written here around the C kit's feedthrough FMU
(``T_output = T_input``, ``Real_integral += h * Real_input``).
"""
from __future__ import annotations

import csv

import numpy as np
import pytest

from ehss_fmi.cli import main
from ehss_fmi.ssp import SspFormatError, open_ssp, run_ssp
from ssp_builder import (bindings, component, connection, connector, connectors, inline_binding, parameter_set, ssd,
                         system, write_archive)

FT = "resources/KitFeedthrough.fmu"
VENDOR = {"train": "Drive Train", "motor": "DC-Motor", "inp": "speed in", "out": "speed out", "src": "Set Point"}
PLAIN = {"train": "DriveTrain", "motor": "DC_Motor", "inp": "speed_in", "out": "speed_out", "src": "SetPoint"}


@pytest.fixture(scope="module")
def ft2(cfmu_kit):
    return cfmu_kit.feedthrough(2)


def _archive(path, ft2, n: dict[str, str]):
    """src (Real_parameter = 2.5) -> train's input connector -> motor -> train's output
    connector -> sink; the motor also integrates its input (Real_integral)."""
    motor = component(n["motor"], FT, connectors(connector("Real_input", "input"), connector("Real_output", "output"),
                                                 connector("Real_integral", "output")))
    train = system(n["train"], motor, connectors(connector(n["inp"], "input"), connector(n["out"], "output")),
                   connection(f".{n['inp']}", f"{n['motor']}.Real_input")
                   + connection(f"{n['motor']}.Real_output", f".{n['out']}"))
    src = component(n["src"], FT, connectors(connector("Real_parameter", "parameter"),
                                             connector("Real_parameter_output", "output")),
                    bindings(inline_binding(parameter_set("p", {"Real_parameter": ("Real", 2.5)}))))
    sink = component("sink", FT, connectors(connector("Real_input", "input"), connector("Real_output", "output")))
    root = system("Root", src + train + sink, "",
                  connection(f"{n['src']}.Real_parameter_output", f"{n['train']}.{n['inp']}")
                  + connection(f"{n['train']}.{n['out']}", "sink.Real_input"))
    return write_archive(path, ssd("names", root), {FT: ft2})


def _column(n: dict[str, str], variable: str) -> str:
    return f"{n['train']}.{n['motor']}.{variable}"


def test_vendor_names_run_like_identifier_names_through_the_api(ft2, tmp_path):
    vendor = _archive(tmp_path / "vendor.ssp", ft2, VENDOR)
    plain = _archive(tmp_path / "plain.ssp", ft2, PLAIN)
    with open_ssp(vendor) as sys_:
        assert [c.name for c in sys_.components] == ["Set Point", "Drive Train.DC-Motor", "sink"]
        assert {(str(c.source), str(c.target)) for c in sys_.connections} == {
            ("Set Point.Real_parameter_output", "Drive Train.DC-Motor.Real_input"),
            ("Drive Train.DC-Motor.Real_output", "sink.Real_input")}
    ours = run_ssp(vendor, None, figures=False).result
    theirs = run_ssp(plain, None, figures=False).result
    # 0.1 s in steps of the kit's default 0.01 s: Real_integral = 2.5 * 0.01 * n (the hand value)
    assert len(ours) == 11
    assert ours[_column(VENDOR, "Real_integral")] == pytest.approx(2.5 * 0.01 * np.arange(11), rel=1e-12, abs=1e-15)
    assert np.all(ours["sink.Real_output"] == 2.5)
    assert np.array_equal(ours["time"], theirs["time"])
    for variable in ("Real_output", "Real_integral"):
        assert np.array_equal(ours[_column(VENDOR, variable)], theirs[_column(PLAIN, variable)]), variable
    assert np.array_equal(ours["sink.Real_output"], theirs["sink.Real_output"])
    assert np.array_equal(ours["Set Point.Real_parameter_output"], theirs["SetPoint.Real_parameter_output"])


def test_vendor_names_run_through_the_cli_with_quoted_csv_headers(ft2, tmp_path, capsys):
    rows = {}
    for label, names in (("vendor", VENDOR), ("plain", PLAIN)):
        path = _archive(tmp_path / f"{label}.ssp", ft2, names)
        assert main(["run", str(path), "--out", str(tmp_path / label)]) == 0, capsys.readouterr().err
        text = (tmp_path / label / "results.csv").read_text(encoding="utf-8")
        rows[label] = list(csv.reader(text.splitlines()))
    # every output connector, in SSD order, named by its path; each name quoted in the header
    header = ["time", "Set Point.Real_parameter_output", "Drive Train.DC-Motor.Real_output",
              "Drive Train.DC-Motor.Real_integral", "sink.Real_output"]
    assert (tmp_path / "vendor" / "results.csv").read_text(encoding="utf-8").splitlines()[0] == ",".join(
        f'"{h}"' for h in header)
    assert rows["vendor"][0] == header
    assert rows["plain"][0] == ["time", "SetPoint.Real_parameter_output", "DriveTrain.DC_Motor.Real_output",
                                "DriveTrain.DC_Motor.Real_integral", "sink.Real_output"]
    assert len(rows["vendor"]) == 12 and rows["vendor"][1:] == rows["plain"][1:]  # the same numbers, as text


@pytest.mark.parametrize("name, problem", [
    ("DC&#9;Motor", r"component name 'DC\\tMotor' \(in Drive Train\): contains a control or formatting character"),
    ("DC.Motor", r"component name 'DC.Motor' \(in Drive Train\): contains '.', which ehss-fmi uses to join"),
    (" DC-Motor", r"component name ' DC-Motor' \(in Drive Train\): segment ' DC-Motor' begins or ends with whitespace"),
])
def test_a_name_the_master_cannot_use_is_refused_with_its_location(ft2, tmp_path, capsys, name, problem):
    path = _archive(tmp_path / "bad.ssp", ft2, dict(VENDOR, motor=name))
    with pytest.raises(SspFormatError, match=r"bad\.ssp \[SystemStructure\.ssd line 2\]: " + problem) as caught:
        with open_ssp(path):
            pass
    assert "\n" not in str(caught.value)
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[SystemStructure.ssd line 2]: component name" in err[0] and not (tmp_path / "o").exists()


def test_ecos_runs_the_same_vendor_names_and_agrees(ft2, tmp_path):
    """ecos (an OSP host; flat systems only) takes "DC-Motor" and "Motor 1" too, and gives
    the same integer counters as our run of the same archive (delayed Jacobi, from its OSP
    annotation): Motor 1 copies DC-Motor's counter, 0, 1, ..., 10, exactly."""
    from interop_helpers import ecos_integer_columns, find_ecos

    ecos = find_ecos()
    if ecos is None:
        pytest.skip("ecos not on PATH and EHSS_FMI_ECOS not set (tests/native/setup_ecos.sh)")
    osp = ('<ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm '
           'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">'
           '<osp:FixedStepAlgorithm baseStepSize="0.02"/></osp:Algorithm></ssc:Annotation>')
    motor = component("DC-Motor", FT, connectors(connector("Integer_counter", "output", "Integer")))
    follower = component("Motor 1", FT, connectors(connector("Integer_input", "input", "Integer"),
                                                   connector("Integer_output", "output", "Integer")))
    text = ssd("names", system("Root", motor + follower, "", connection("DC-Motor.Integer_counter",
                                                                         "Motor 1.Integer_input")),
               stop=0.2, experiment_annotation=osp)
    path = write_archive(tmp_path / "names.ssp", text, {FT: ft2})
    theirs = ecos_integer_columns(ecos, path, tmp_path / "ecos", 0.02, 0.2,
                                  ("DC-Motor.Integer_counter", "Motor 1.Integer_output"))
    ours = run_ssp(path, None, figures=False).result
    assert list(ours["Motor 1.Integer_output"]) == list(range(11))
    for name in ("DC-Motor.Integer_counter", "Motor 1.Integer_output"):
        assert theirs[name] == list(ours[name]), name
