"""SSP archives are untrusted input: every unsafe or malformed archive is refused with an
error naming the archive and the entry, and nothing is written outside a temporary folder."""
from __future__ import annotations

import os
import re
import stat
import tempfile
import zipfile
from pathlib import Path

import pytest

from ehss_fmi.ssp import SSD_NAME, SspFormatError, UnsafeArchiveError, open_ssp, run_ssp


@pytest.fixture
def private_tmp(tmp_path, monkeypatch) -> Path:
    """tempfile's folder for this test, to check nothing is left behind."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def _copy(src: Path, dest: Path, *, edit_ssd=None, drop=(), extra=()) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            if info.filename in drop:
                continue
            data = zin.read(info.filename)
            if info.filename == SSD_NAME and edit_ssd is not None:
                data = edit_ssd(data.decode()).encode()
            zout.writestr(info, data)
        for info, data in extra:
            zout.writestr(info, data)
    return dest


def _refused(path: Path, exc_type, entry: str | None, words: str, private_tmp: Path, tmp_path: Path):
    with pytest.raises(exc_type) as caught:
        run_ssp(path, tmp_path / "out", figures=False)
    err = caught.value
    assert err.archive == str(path)
    assert err.entry == entry
    assert words in str(err) and str(path) in str(err)
    assert os.listdir(private_tmp) == []       # the temporary folder is gone
    assert not (tmp_path / "out").exists()     # no results for a refused archive
    return err


def test_entry_escaping_with_dotdot(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "a.ssp", extra=[(zipfile.ZipInfo("resources/../../evil.txt"), b"x")])
    _refused(bad, UnsafeArchiveError, "resources/../../evil.txt", "escapes", private_tmp, tmp_path)
    assert not (private_tmp.parent / "evil.txt").exists() and not (tmp_path.parent / "evil.txt").exists()


def test_absolute_entry(step_ssp, tmp_path, private_tmp):
    target = tmp_path / "abs_evil.txt"
    info = zipfile.ZipInfo("x")
    info.filename = str(target)  # ZipInfo strips a leading '/', the raw name keeps it
    bad = _copy(step_ssp, tmp_path / "b.ssp", extra=[(info, b"x")])
    _refused(bad, UnsafeArchiveError, str(target), "absolute path", private_tmp, tmp_path)
    assert not target.exists()


def test_symlink_entry(step_ssp, tmp_path, private_tmp):
    info = zipfile.ZipInfo("resources/link")
    info.create_system = 3
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    bad = _copy(step_ssp, tmp_path / "c.ssp", extra=[(info, b"/etc/passwd")])
    _refused(bad, UnsafeArchiveError, "resources/link", "symbolic link", private_tmp, tmp_path)


def test_duplicate_entry(step_ssp, tmp_path, private_tmp):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zipfile warns about the duplicate
        bad = _copy(step_ssp, tmp_path / "d.ssp", extra=[(zipfile.ZipInfo("resources/plant.ssv"), b"<x/>")])
    _refused(bad, UnsafeArchiveError, "resources/plant.ssv", "twice", private_tmp, tmp_path)


def test_missing_fmu(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "e.ssp", drop={"resources/Reference.fmu"})
    with pytest.raises(SspFormatError) as caught:
        run_ssp(bad, tmp_path / "out", figures=False)
    assert caught.value.entry.startswith(SSD_NAME) and "component 'reference'" in caught.value.entry
    assert "no entry 'resources/Reference.fmu'" in str(caught.value)
    assert os.listdir(private_tmp) == []


def test_component_source_outside_the_archive(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "f.ssp",
                edit_ssd=lambda s: s.replace('source="resources/Reference.fmu"', 'source="file:///etc/Reference.fmu"'))
    with pytest.raises(UnsafeArchiveError) as caught:
        run_ssp(bad, None, figures=False)
    assert "component 'reference'" in caught.value.entry and "not a relative path" in str(caught.value)
    bad = _copy(step_ssp, tmp_path / "g.ssp",
                edit_ssd=lambda s: s.replace('source="resources/Reference.fmu"', 'source="../Reference.fmu"'))
    with pytest.raises(UnsafeArchiveError, match="escapes the archive"):
        run_ssp(bad, None, figures=False)
    assert os.listdir(private_tmp) == []


def test_fmu_entry_that_is_not_an_fmu(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "h.ssp", drop={"resources/Reference.fmu"},
                extra=[(zipfile.ZipInfo("resources/Reference.fmu"), b"garbage")])
    _refused(bad, SspFormatError, "resources/Reference.fmu", "not an FMU", private_tmp, tmp_path)


def test_ssd_not_xml(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "i.ssp", edit_ssd=lambda s: s[:200])
    _refused(bad, SspFormatError, SSD_NAME, "not well-formed XML", private_tmp, tmp_path)


def test_ssd_schema_invalid(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "j.ssp", edit_ssd=lambda s: s.replace('kind="input"', 'kind="sideways"', 1))
    err = _refused(bad, SspFormatError, SSD_NAME, "does not validate against the SSP 1.0 schema", private_tmp, tmp_path)
    assert "sideways" in str(err)


def test_ssd_with_external_entity_is_not_expanded(step_ssp, tmp_path, private_tmp):
    secret = tmp_path / "secret.txt"
    secret.write_text("TOPSECRET")

    def edit(s: str) -> str:
        s = s.replace("<?xml version='1.0' encoding='UTF-8'?>",
                      f'<?xml version="1.0"?><!DOCTYPE x [<!ENTITY e SYSTEM "file://{secret}">]>')
        return s.replace('name="paper_step_200kg" generationTool', 'name="&e;" generationTool', 1)

    bad = _copy(step_ssp, tmp_path / "k.ssp", edit_ssd=edit)
    with pytest.raises(SspFormatError) as caught:
        run_ssp(bad, None)
    assert caught.value.entry == SSD_NAME and "external entity" in str(caught.value)
    assert "TOPSECRET" not in str(caught.value)
    assert os.listdir(private_tmp) == []


def test_connection_to_unknown_component(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "l.ssp",
                edit_ssd=lambda s: s.replace('endElement="plant" endConnector="u"', 'endElement="valve" endConnector="u"'))
    with pytest.raises(SspFormatError) as caught:
        run_ssp(bad, None, figures=False)
    assert re.fullmatch(rf"{SSD_NAME} line \d+ \(connection 8\)", caught.value.entry)
    assert "endElement 'valve': unknown component" in str(caught.value)
    assert os.listdir(private_tmp) == []


def test_connection_to_unknown_connector(step_ssp, tmp_path, private_tmp):
    bad = _copy(step_ssp, tmp_path / "m.ssp",
                edit_ssd=lambda s: s.replace('endElement="plant" endConnector="u"', 'endElement="plant" endConnector="current"'))
    with pytest.raises(SspFormatError) as caught:
        run_ssp(bad, None, figures=False)
    assert "(connection 8)" in caught.value.entry
    assert "endConnector 'current': component 'plant' has no such connector" in str(caught.value)


def test_not_a_zip_and_no_ssd(tmp_path, step_ssp, private_tmp):
    junk = tmp_path / "junk.ssp"
    junk.write_text("hello")
    with pytest.raises(SspFormatError, match="not a zip file"):
        run_ssp(junk, None)
    bad = _copy(step_ssp, tmp_path / "n.ssp", drop={SSD_NAME})
    with pytest.raises(SspFormatError) as caught:
        run_ssp(bad, None)
    assert caught.value.entry == SSD_NAME and "missing" in str(caught.value)
    with pytest.raises(SspFormatError, match="no such file"):
        run_ssp(tmp_path / "nowhere.ssp", None)


def test_oversized_archive(step_ssp, private_tmp):
    # an explicit limit applies to each entry and to the total (the SSD alone is larger)
    with pytest.raises(UnsafeArchiveError, match=r"\[SystemStructure\.ssd\]: expands to .*, more than one "
                                                  r"entry may \(the limits are 1000 bytes per entry and 1000 bytes in total"):
        with open_ssp(step_ssp, max_bytes=1000):
            pass
