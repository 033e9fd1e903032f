"""Vendor annotations (``ssc:Annotation``): a registry of handlers by annotation type.

A handler reads one annotation into :class:`AnnotationSettings` and returns notes for
the parts it ignores. Annotations without a handler, and handlers' refusals of an owner,
give one note each. Registered here:

- ``org.ehss-fmi.scenario`` (ours, on the DefaultExperiment): the scenario settings SSP
  has no element for (:class:`~ehss_fmi.ssp.model.ScenarioSettings`), among them each
  component's ``ehss:Component stepMultiple``, ``isolate``, ``eventMode`` and
  ``earlyReturn``;
- ``org.openmodelica`` (OMSimulator, on the root system): ``oms:FixedStepMaster stepSize``
  (the step) and its algorithm: OMSimulator's fixed-step master steps every FMU, then
  updates the inputs along its sorted dependency graph (``SystemWC::doStep``,
  ``updateInputs``), so feedthrough is resolved in the exchange: the master's Jacobi;
- ``com.opensimulationplatform`` (OSP: libcosim, ecos): on the DefaultExperiment
  ``osp:Algorithm/osp:FixedStepAlgorithm baseStepSize`` (the step; OSP tools step every
  FMU, then exchange: delayed Jacobi), on a component ``osp:StepSizeHint value`` (its
  own step, a multiple of the base step).

A new vendor annotation is one function::

    @register("com.example.tool")
    def _example(annotation: Annotation, context: AnnotationContext, out: AnnotationSettings) -> list[str]:
        ...   # read annotation.element (lxml), fill ``out``, return notes
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Optional

from lxml import etree

from ..master import Algorithm
from .model import ScenarioSettings
from .schema import ANNOTATION_TYPE, COMPONENT_FLAGS, NS_EHSS, NS_OMS, OMS_ANNOTATION_TYPE, finite_attribute
from .tree import Annotation, Location

OSP_ANNOTATION_TYPE = "com.opensimulationplatform"


@dataclass(frozen=True)
class AnnotationContext:
    """Where an annotation is: ``owner`` the annotated element's local name
    (``DefaultExperiment``, ``System``, ``Component``, ...), ``path`` the component or
    system path (``""`` for the root system and the DefaultExperiment), ``error`` makes a
    located :class:`~ehss_fmi.ssp.errors.SspFormatError`."""

    owner: str
    path: str
    error: Callable[[Location, str], Exception]


@dataclass
class AnnotationSettings:
    """What annotations contribute to a run."""

    scenario: Optional[ScenarioSettings] = None
    vendor_step: Optional[float] = None
    vendor_algorithm: Optional[Algorithm] = None
    vendor: str = ""
    """The tool whose settings were read (``OMSimulator``, ``OSP``), for the run's line."""
    step_hints: dict[str, tuple[float, Location]] = field(default_factory=dict)
    """Component path -> its own step (s), as OSP's ``StepSizeHint``."""


Handler = Callable[[Annotation, AnnotationContext, AnnotationSettings], list[str]]
HANDLERS: dict[str, Handler] = {}


def register(annotation_type: str) -> Callable[[Handler], Handler]:
    """Decorator: ``handler`` reads annotations of ``annotation_type``."""
    def add(handler: Handler) -> Handler:
        HANDLERS[annotation_type] = handler
        return handler
    return add


def read_annotation(annotation: Annotation, context: AnnotationContext, out: AnnotationSettings) -> list[str]:
    """Notes for what of ``annotation`` is ignored (one note if no handler knows its type)."""
    handler = HANDLERS.get(annotation.type)
    if handler is None:
        return [f"{annotation.location}: annotation of type {annotation.type!r} on {annotation.owner} ignored"]
    return handler(annotation, context, out)


def _number(context: AnnotationContext, where: Location, el: etree._Element, attr: str) -> Optional[float]:
    try:
        return finite_attribute(el, attr)
    except ValueError as exc:
        raise context.error(where, str(exc)) from None


def _positive(context: AnnotationContext, where: Location, el: etree._Element, attr: str) -> Optional[float]:
    value = _number(context, where, el, attr)
    if value is not None and value <= 0:
        raise context.error(where, f"{attr} = {el.get(attr)!r} must be > 0")
    return value


def _wrong_owner(annotation: Annotation) -> list[str]:
    return [f"{annotation.location}: annotation of type {annotation.type!r} on {annotation.owner} ignored"]


_E = f"{{{NS_EHSS}}}"
_XS_BOOLEAN = {"true": True, "1": True, "false": False, "0": False}
"""The lexical forms of ``xs:boolean``."""


@register(ANNOTATION_TYPE)
def _ehss_scenario(annotation: Annotation, context: AnnotationContext, out: AnnotationSettings) -> list[str]:
    if annotation.owner != "DefaultExperiment":
        return _wrong_owner(annotation)
    el = annotation.element.find(f"{_E}Scenario")
    if el is None:
        return [f"{annotation.location}: {ANNOTATION_TYPE} annotation without ehss:Scenario ignored"]
    where = Location(annotation.location.entry, el.sourceline)

    def num(attr: str) -> Optional[float]:
        return _number(context, where, el, attr)

    algorithm = None
    if el.get("algorithm") is not None:
        try:
            algorithm = Algorithm(el.get("algorithm"))
        except ValueError:
            raise context.error(where, f"unknown algorithm {el.get('algorithm')!r}") from None
    output = el.find(f"{_E}Output")
    variables = None if output is None else tuple(v.get("name", "") for v in output.findall(f"{_E}Variable"))
    iters = el.get("loopMaxIterations")
    multiples, flagged = [], {attribute: [] for attribute, _ in COMPONENT_FLAGS}
    for c in el.findall(f"{_E}Component"):
        here = Location(where.entry, c.sourceline)
        text = c.get("stepMultiple", "1")
        if not text.isdigit() or int(text) < 1:
            raise context.error(here, f"component {c.get('name')!r}: stepMultiple = {text!r} is not a positive integer")
        multiples.append((c.get("name", ""), int(text)))
        for attribute, names in flagged.items():
            flag = c.get(attribute, "false").strip()
            if flag not in _XS_BOOLEAN:
                raise context.error(here, f"component {c.get('name')!r}: {attribute} = {flag!r} is not a boolean "
                                    "(true, false, 1 or 0)")
            if _XS_BOOLEAN[flag]:
                names.append(c.get("name", ""))
    out.scenario = ScenarioSettings(
        step=num("communicationStep"), algorithm=algorithm,
        order=tuple(el.get("order").split()) if el.get("order") else None,
        tolerance=num("tolerance"), abs_tolerance=num("absTolerance"), min_step=num("minStep"),
        error_outputs=tuple((el.get("errorOutputs") or "").split()),
        loop_tolerance=num("loopTolerance"),
        loop_max_iterations=int(iters) if iters is not None and iters.isdigit() else None,
        output_interval=None if output is None else _number(context, where, output, "interval"),
        output_variables=variables,
        plots=tuple((p.get("name", ""), p.get("x", "time"), tuple((p.get("y") or "").split()))
                    for p in el.findall(f"{_E}Plot")),
        description=el.get("description", ""),
        step_multiples=tuple(multiples),
        isolated=tuple(flagged["isolate"]),
        event_mode=tuple(flagged["eventMode"]),
        early_return=tuple(flagged["earlyReturn"]),
        roles=tuple((r.get("name", ""), r.get("variable", "")) for r in el.findall(f"{_E}Role")),
        actions=tuple(_action(context, annotation, a) for a in el.findall(f"{_E}Action")),
        noise=tuple(_noise(context, annotation, z) for z in el.findall(f"{_E}Noise")),
    )
    return []


def _action(context: AnnotationContext, annotation: Annotation, a: etree._Element) -> dict:
    """One ``ehss:Action``: ``at``, ``target``, one of ``set``/``add``/``rampTo``+``rampDuration``
    (optional ``rampFrom``), optional ``until``."""
    where = Location(annotation.location.entry, a.sourceline)
    out: dict = {"target": a.get("target", ""), "at": _number(context, where, a, "at")}
    for key in ("set", "add", "until"):
        if a.get(key) is not None:
            out[key] = _number(context, where, a, key)
    if a.get("rampTo") is not None or a.get("rampDuration") is not None:
        out["ramp"] = {"to": _number(context, where, a, "rampTo"),
                       "duration": _number(context, where, a, "rampDuration"),
                       "from": _number(context, where, a, "rampFrom")}
    if out["at"] is None or not out["target"]:
        raise context.error(where, "ehss:Action needs at and target")
    return out


def _noise(context: AnnotationContext, annotation: Annotation, z: etree._Element) -> dict:
    """One ``ehss:Noise``: ``target``, ``std``, ``seed``, optional ``band``, ``sampleTime``."""
    where = Location(annotation.location.entry, z.sourceline)
    seed = z.get("seed", "")
    if not seed.isdigit():
        raise context.error(where, f"ehss:Noise seed = {seed!r} is not an integer >= 0")
    return {"target": z.get("target", ""), "std": _number(context, where, z, "std"), "seed": int(seed),
            "band": _number(context, where, z, "band"), "sample_time": _number(context, where, z, "sampleTime")}


_OMS = f"{{{NS_OMS}}}"


@register(OMS_ANNOTATION_TYPE)
def _omsimulator(annotation: Annotation, context: AnnotationContext, out: AnnotationSettings) -> list[str]:
    """The step of ``oms:FixedStepMaster`` on the root system; every other part is noted."""
    if annotation.owner != "System" or context.path:
        return _wrong_owner(annotation)
    notes = []
    for child in annotation.element.iter():
        if not isinstance(child.tag, str) or not child.tag.startswith(_OMS):
            continue
        local = child.tag[len(_OMS):]
        where = Location(annotation.location.entry, child.sourceline)
        if local in ("Annotations", "SimulationInformation"):
            continue
        if local == "FixedStepMaster" and child.get("stepSize") is not None:
            out.vendor_step = _positive(context, where, child, "stepSize")
            out.vendor_algorithm = Algorithm.JACOBI  # see the module docstring
            out.vendor = out.vendor or "OMSimulator"
            continue
        notes.append(f"{where}: OMSimulator annotation oms:{local} ignored")
    return notes


def _osp_children(annotation: Annotation, local: str) -> list[etree._Element]:
    return [e for e in annotation.element.iter() if isinstance(e.tag, str) and etree.QName(e).localname == local]


@register(OSP_ANNOTATION_TYPE)
def _osp(annotation: Annotation, context: AnnotationContext, out: AnnotationSettings) -> list[str]:
    """OSP (libcosim's ssp_parser): ``osp:Algorithm/osp:FixedStepAlgorithm baseStepSize`` in
    the DefaultExperiment, ``osp:StepSizeHint value`` on a component."""
    entry = annotation.location.entry
    if annotation.owner == "DefaultExperiment":
        found = _osp_children(annotation, "FixedStepAlgorithm")
        if not found:
            return [f"{annotation.location}: OSP annotation without osp:FixedStepAlgorithm ignored"]
        el = found[0]
        step = _positive(context, Location(entry, el.sourceline), el, "baseStepSize")
        if step is None:
            raise context.error(Location(entry, el.sourceline), "osp:FixedStepAlgorithm without baseStepSize")
        out.vendor_step, out.vendor_algorithm, out.vendor = step, Algorithm.JACOBI_DELAYED, "OSP"
        return []
    if annotation.owner == "Component":
        found = _osp_children(annotation, "StepSizeHint")
        if not found:
            return [f"{annotation.location}: OSP annotation without osp:StepSizeHint ignored"]
        where = Location(entry, found[0].sourceline)
        hint = _positive(context, where, found[0], "value")
        if hint is None:
            raise context.error(where, "osp:StepSizeHint without value")
        out.step_hints[context.path] = (hint, where)
        return []
    return _wrong_owner(annotation)
