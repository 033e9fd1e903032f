"""Hand-written SSP archives for the import tests: small XML builders (SSP 1.0 / 2.0
namespaces) and :func:`write_archive`. Everything is written here, around the C kit's FMUs."""
from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Optional

NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
      'xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping" '
      'xmlns:ssb="http://ssp-standard.org/SSP1/SystemStructureSignalDictionary"')

UNITS = ('<ssd:Units><ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit>'
         '<ssc:Unit name="mm"><ssc:BaseUnit m="1" factor="0.001"/></ssc:Unit></ssd:Units>')


def connector(name: str, kind: str, type_: str = "Real", unit: Optional[str] = None, extra: str = "") -> str:
    attrs = f' unit="{unit}"' if unit else ""
    if type_ == "Enumeration":
        attrs += ' name="Option"'
    return f'<ssd:Connector name="{name}" kind="{kind}"><ssc:{type_}{attrs}/>{extra}</ssd:Connector>'


def connectors(*items: str) -> str:
    return f"<ssd:Connectors>{''.join(items)}</ssd:Connectors>" if items else ""


def parameter_set(name: str, values: dict[str, tuple[str, object]], units: str = "") -> str:
    """``values``: parameter -> (SSP type, value); a Real value may be ``(value, unit)``."""
    body = []
    for pname, (kind, value) in values.items():
        unit = ""
        if isinstance(value, tuple):
            value, unit = value[0], f' unit="{value[1]}"'
        text = str(value).lower() if isinstance(value, bool) else str(value)
        body.append(f'<ssv:Parameter name="{pname}"><ssv:{kind} value="{text}"{unit}/></ssv:Parameter>')
    return (f'<ssv:ParameterSet version="1.0" name="{name}" {NS}><ssv:Parameters>{"".join(body)}'
            f"</ssv:Parameters>{units}</ssv:ParameterSet>")


def inline_binding(pset: str, prefix: str = "", mapping: str = "") -> str:
    pre = f' prefix="{prefix}"' if prefix else ""
    return f"<ssd:ParameterBinding{pre}><ssd:ParameterValues>{pset}</ssd:ParameterValues>{mapping}</ssd:ParameterBinding>"


def source_binding(source: str, prefix: str = "", mapping: str = "") -> str:
    pre = f' prefix="{prefix}"' if prefix else ""
    return f'<ssd:ParameterBinding source="{source}"{pre}>{mapping}</ssd:ParameterBinding>'


def bindings(*items: str) -> str:
    return f"<ssd:ParameterBindings>{''.join(items)}</ssd:ParameterBindings>" if items else ""


def component(name: str, source: str, conns: str = "", binds: str = "", extra: str = "", type_: str = "") -> str:
    t = f' type="{type_}"' if type_ else ""
    return f'<ssd:Component name="{name}" source="{source}"{t}>{conns}{binds}{extra}</ssd:Component>'


def connection(start: str, end: str, inner: str = "", suppress: bool = False) -> str:
    """``start``/``end``: ``element.connector`` or ``.connector`` (the enclosing system's)."""
    def ends(side: str, text: str) -> str:
        element, _, name = text.rpartition(".") if not text.startswith(".") else ("", "", text[1:])
        return (f' {side}Element="{element}"' if element else "") + f' {side}Connector="{name}"'
    flag = ' suppressUnitConversion="true"' if suppress else ""
    return f"<ssd:Connection{ends('start', start)}{ends('end', end)}{flag}>{inner}</ssd:Connection>"


def linear(factor: float, offset: float = 0.0) -> str:
    return f'<ssc:LinearTransformation factor="{factor!r}" offset="{offset!r}"/>'


def mapping_transformation(kind: str, pairs: list[tuple[object, object]]) -> str:
    def text(v: object) -> str:
        return str(v).lower() if isinstance(v, bool) else str(v)
    entries = "".join(f'<ssc:MapEntry source="{text(a)}" target="{text(b)}"/>' for a, b in pairs)
    return f"<ssc:{kind}MappingTransformation>{entries}</ssc:{kind}MappingTransformation>"


def system(name: str, elements: str, conns: str = "", connections_: str = "", binds: str = "",
           extra: str = "") -> str:
    els = f"<ssd:Elements>{elements}</ssd:Elements>" if elements else ""
    cons = f"<ssd:Connections>{connections_}</ssd:Connections>" if connections_ else ""
    return f'<ssd:System name="{name}">{conns}{binds}{els}{cons}{extra}</ssd:System>'



def ssd(name: str, system_xml: str, *, version: str = "1.0", stop: float = 0.1, units: str = UNITS,
        experiment_annotation: str = "") -> str:
    ann = f"<ssd:Annotations>{experiment_annotation}</ssd:Annotations>" if experiment_annotation else ""
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription {NS} name="{name}" '
            f'version="{version}">{system_xml}{units}'
            f'<ssd:DefaultExperiment startTime="0.0" stopTime="{stop!r}">{ann}</ssd:DefaultExperiment>'
            "</ssd:SystemStructureDescription>")


def write_archive(path: Path, ssd_text: str, fmus: dict[str, Path], extra: Optional[dict[str, str]] = None) -> Path:
    """``fmus``: entry name -> FMU file; ``extra``: entry name -> text (.ssv, .ssm, nested .ssd)."""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd_text)
        for entry, fmu in fmus.items():
            zf.write(fmu, entry)
        for entry, text in (extra or {}).items():
            zf.writestr(entry, text)
    return path
