"""SSP 1.0 names (namespaces, entry names, MIME types) and the schemas: the safe XML
parser and :func:`schema_errors` against the SSP 1.0 XSDs that FMPy ships."""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Optional, Union

from lxml import etree

from ..master.units import BASE_UNITS


PathLike = Union[str, Path]

NS_SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
NS_SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
NS_SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
NS_SSM = "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
NS_SSB = "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary"
NS_EHSS = "urn:ehss-fmi:ssp-annotation:1"
ANNOTATION_TYPE = "org.ehss-fmi.scenario"
"""``ssc:Annotation/@type`` of the scenario settings SSP 1.0 has no element for."""
COMPONENT_FLAGS = (("isolate", "isolate"), ("eventMode", "event_mode"), ("earlyReturn", "early_return"))
"""The ``xs:boolean`` attributes of our annotation's ``ehss:Component`` and the fields of
:class:`~ehss_fmi.master.Component` they carry (``stepMultiple`` besides)."""
NS_OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
"""The namespace OMSimulator declares for its ``oms:`` elements (its Snapshot.cpp)."""
OMS_ANNOTATION_TYPE = "org.openmodelica"
"""``ssc:Annotation/@type`` of OMSimulator's vendor annotations."""

SSD_NAME = "SystemStructure.ssd"
FMU_MIME = "application/x-fmu-sharedlibrary"
SSV_MIME = "application/x-ssp-parameter-set"
SSM_MIME = "application/x-ssp-parameter-mapping"
SSD_MIME = "application/x-ssp-definition"

_NSMAP_SSD = {"ssd": NS_SSD, "ssc": NS_SSC, "ssv": NS_SSV, "oms": NS_OMS}
_Q = {p: (lambda ns: (lambda tag: f"{{{ns}}}{tag}"))(ns) for p, ns in
      (("ssd", NS_SSD), ("ssc", NS_SSC), ("ssv", NS_SSV), ("ssm", NS_SSM), ("ehss", NS_EHSS),
       ("oms", NS_OMS))}
_TYPE_TAGS = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")
TYPE_TAGS = frozenset(_TYPE_TAGS + ("Float64", "Float32", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
                                    "Int64", "UInt64", "Clock"))
"""The type elements of SSP 2.0 connectors and parameters (SSP 1.0's six and FMI 3.0's)."""
_BASE_UNITS = BASE_UNITS
"""The SI base units of ``ssc:BaseUnit`` (and of FMI's ``BaseUnit``), in exponent order."""


def _schema_dir() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "ssp" / "schema"


@functools.lru_cache(maxsize=None)
def _schema(filename: str) -> etree.XMLSchema:
    return etree.XMLSchema(etree.parse(str(_schema_dir() / filename)))


def _parser() -> etree.XMLParser:
    # untrusted input: no entities, no DTD, no network, no huge trees
    return etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                           huge_tree=False, remove_comments=True)


def finite_attribute(el: etree._Element, attr: str) -> Optional[float]:
    """The number in attribute ``attr`` of ``el`` (None when absent); :class:`ValueError`
    with a one-line reason when it is not a finite number."""
    text = el.get(attr)
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{attr} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{attr} = {text!r} is not finite")
    return value


def parse_untrusted(xml: bytes) -> etree._Element:
    """The root element of an untrusted XML document: no network, no entity expansion, no
    huge trees, and no DTD at all (a document with ``<!DOCTYPE``, internal or external, is
    refused). Raises :class:`ValueError` with a one-line reason."""
    try:
        tree = etree.ElementTree(etree.fromstring(xml, _parser()))
    except etree.XMLSyntaxError as exc:
        raise ValueError(f"not well-formed XML: {exc}") from exc
    if tree.docinfo.doctype or tree.docinfo.internalDTD is not None:
        raise ValueError("has a DTD (<!DOCTYPE ...>): DTDs and their entities (internal or external entity "
                         "declarations) are refused")
    return tree.getroot()


def schema_errors(xml: bytes, kind: str) -> list[str]:
    """Schema problems of an SSP 1.0 ``.ssd`` (``kind="ssd"``), ``.ssv`` (``"ssv"``),
    ``.ssm`` (``"ssm"``) or ``.ssb`` (``"ssb"``) document.

    Raises :class:`etree.XMLSyntaxError` if ``xml`` is not well-formed XML.
    """
    filename = {"ssd": "SystemStructureDescription.xsd",
                "ssv": "SystemStructureParameterValues.xsd",
                "ssm": "SystemStructureParameterMapping.xsd",
                "ssb": "SystemStructureSignalDictionary.xsd"}[kind]
    root = etree.fromstring(xml, _parser())
    schema = _schema(filename)
    if schema.validate(root):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]
