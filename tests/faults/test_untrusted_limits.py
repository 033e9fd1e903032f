"""Issue 21, sizes that grow with the input are limited before the work: every FMU
extraction counts toward the total, and components, connections and model-description
variables have documented limits (``ehss_fmi.archive_limits``), for SSPs (counted in the
archive, before it is parsed) and for scenarios (the master's system) alike.

The archives are built here: an SSP whose N components all name one FMU entry (the
project's Reference FMU, 0.9 MB unpacked), and a model description of N variables.
"""

from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

import pytest

from ehss_fmi.archive_limits import (DEFAULT_TOTAL, MAX_COMPONENTS, MAX_CONNECTIONS, MAX_VARIABLES,
                                     ArchiveLimitError, Limits, check_archive, count_variables)
from faults_helpers import cli, error_lines

SSD_HEAD = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
            'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="s">'
            '<ssd:System name="s"><ssd:Elements>')


def _ssp(path: Path, fmu: Path, components: int, connections: int = 0) -> Path:
    comps = "".join(f'<ssd:Component name="r{i}" type="application/x-fmu-sharedlibrary" '
                    f'source="resources/Reference.fmu"/>' for i in range(components))
    conns = "".join(f'<ssd:Connection startElement="r0" startConnector="x_ref" endElement="r1" '
                    f'endConnector="u{i}"/>' for i in range(connections))
    ssd = SSD_HEAD + comps + "</ssd:Elements><ssd:Connections>" + conns + \
        "</ssd:Connections></ssd:System></ssd:SystemStructureDescription>\n"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd", ssd)
        archive.write(fmu, "resources/Reference.fmu")
    return path


def _unpacked(fmu: Path) -> int:
    with zipfile.ZipFile(fmu) as archive:
        return sum(info.file_size for info in archive.infolist())


def test_limits_are_documented_numbers_raised_with_the_total():
    default, raised = Limits(), Limits(total=4 * DEFAULT_TOTAL)
    assert (default.components, default.connections, default.variables) == (1000, 10_000, 200_000)
    assert (MAX_COMPONENTS, MAX_CONNECTIONS, MAX_VARIABLES) == (1000, 10_000, 200_000)
    assert (raised.components, raised.connections, raised.variables) == (4000, 40_000, 800_000)
    assert Limits(total=DEFAULT_TOTAL // 100).components == 1000  # a lower total never lowers them


def test_an_ssp_whose_components_share_one_fmu_counts_every_extraction(fmus, tmp_path, monkeypatch):
    fmu = fmus / "Reference.fmu"
    each = _unpacked(fmu)
    monkeypatch.setenv("EHSS_FMI_MAX_UNPACKED", str(20 * each))  # room for 20 extractions
    ok = _ssp(tmp_path / "ok.ssp", fmu, components=19)  # 19 + the SSP's own copy
    with zipfile.ZipFile(ok) as archive:
        ssd = archive.getinfo("SystemStructure.ssd").file_size
    assert check_archive(ok, nested=True) == each + ssd  # the archive itself: one copy of the FMU
    many = _ssp(tmp_path / "many.ssp", fmu, components=21)
    with pytest.raises(ArchiveLimitError) as caught:
        check_archive(many, nested=True)
    assert caught.value.entry == "SystemStructure.ssd"
    assert f"its 21 components extract their FMUs to about {21 * each / 1e6:.0f} MB in all" in caught.value.reason
    assert f"21 of resources/Reference.fmu, {each / 1e6:.1f} MB each" in caught.value.reason


def test_the_run_refuses_such_an_ssp_before_extracting_anything(fmus, tmp_path):
    fmu = fmus / "Reference.fmu"
    each = _unpacked(fmu)
    ssp = _ssp(tmp_path / "many.ssp", fmu, components=30)
    done = cli("run", str(ssp), "--out", "out", cwd=tmp_path, env={"EHSS_FMI_MAX_UNPACKED": str(20 * each)})
    assert done.returncode == 1
    (line,) = error_lines(done.stderr, "run")
    assert "many.ssp [SystemStructure.ssd]: its 30 components extract their FMUs to about" in line
    assert "raise them with --max-unpacked SIZE" in line
    assert not list((tmp_path / ".tmp").iterdir()) and not (tmp_path / "out").exists()


@pytest.mark.parametrize("components, connections, reason", [
    (1001, 0, "1001 components, more than a system may have (the limits are 1000 components, 10000 connections"),
    (2, 10_001, "10001 connections, more than a system may have"),
])
def test_components_and_connections_of_an_ssp_are_counted_before_it_is_parsed(fmus, tmp_path, components,
                                                                              connections, reason):
    ssp = _ssp(tmp_path / "s.ssp", fmus / "Reference.fmu", components, connections)
    with pytest.raises(ArchiveLimitError) as caught:
        check_archive(ssp, nested=True)
    assert reason in caught.value.reason and "--max-unpacked" in caught.value.reason
    # raised: accepted (4 x: the 1001 copies of a 1.1 MB FMU are more than twice the default total)
    check_archive(ssp, Limits(total=4 * DEFAULT_TOTAL), nested=True)


def _scenario(folder: Path, fmu: Path, components: int) -> Path:
    text = '[scenario]\nname = "many"\n\n' + "".join(
        f'[components.r{i}]\nfmu = "{fmu}"\n' for i in range(components)) + \
        '\n[experiment]\nstart = 0.0\nstop = 0.001\ncommunication_step = 1e-4\nalgorithm = "jacobi"\n'
    path = folder / "many.toml"
    path.write_text(text)
    return path


def test_a_scenario_system_is_limited_too_counts_then_extractions(fmus, tmp_path, monkeypatch):
    from ehss_fmi.scenario import load_scenario

    fmu = fmus / "Reference.fmu"
    errors, _ = load_scenario(_scenario(tmp_path, fmu, 1001)).system().problems()
    assert [(p.path, p.message[:44]) for p in errors] == [("components", "1001 components, more than a system may have")]
    each = _unpacked(fmu)
    monkeypatch.setenv("EHSS_FMI_MAX_UNPACKED", str(10 * each))
    errors, _ = load_scenario(_scenario(tmp_path, fmu, 11)).system().problems()
    (problem,) = errors
    assert problem.path == "components"
    assert problem.message.startswith(f"the 11 components extract their FMUs to about {11 * each / 1e6:.0f} MB in all")
    assert load_scenario(_scenario(tmp_path, fmu, 10)).system().size_problems() == []


def _model_description(variables: int) -> bytes:
    body = "".join(f'<ScalarVariable name="v{i}" valueReference="{i}" causality="local"><Real/></ScalarVariable>'
                   for i in range(variables))
    return (f'<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0" modelName="m" guid="g">'
            f'<CoSimulation modelIdentifier="m"/><ModelVariables>{body}</ModelVariables>'
            f'<ModelStructure/></fmiModelDescription>').encode()


def test_a_model_description_with_too_many_variables_is_refused_before_parsing(tmp_path):
    big = tmp_path / "Big.fmu"
    with zipfile.ZipFile(big, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("modelDescription.xml", _model_description(MAX_VARIABLES + 1))
    done = cli("info", str(big), cwd=tmp_path)
    assert done.returncode == 1
    (line,) = error_lines(done.stderr, "info")
    assert "Big.fmu: modelDescription.xml: declares about 200001 variables, more than a model description may" in line
    from ehss_fmi.master import FmuLoadError
    from ehss_fmi.master.fmi import describe_fmu

    with pytest.raises(FmuLoadError, match="declares about 200001 variables"):
        describe_fmu(big)
    with zipfile.ZipFile(big) as archive:  # raised with the total: counted, accepted
        assert count_variables(big, archive, Limits(total=2 * DEFAULT_TOTAL)) == MAX_VARIABLES + 1


def test_variables_are_counted_across_read_blocks():
    token = b"valueReference"
    for cut in range(1, len(token)):  # the token split by the 1 MiB block boundary at every place
        data = b" " * ((1 << 20) - cut) + token + b'="1"' + token
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr("modelDescription.xml", data)
        with zipfile.ZipFile(buffer) as archive:
            assert count_variables("x.fmu", archive) == 2
    assert re.search(b"valueReference", _model_description(1))
