"""SSP 1.0/2.0 archives: export a scenario as ``SYSTEM.ssp``, read and run any SSP archive.

Export (``ehss-fmi export-ssp SCENARIO -o SYSTEM.ssp``)::

    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import export_ssp, run_ssp

    export_ssp(load_scenario("scenarios/paper_step_200kg.toml"), "paper.ssp")
    outputs = run_ssp("paper.ssp", "out/paper_ssp")      # a run.RunOutputs

The archive holds ``SystemStructure.ssd`` (components with their typed connectors and
units, ``ssd:Enumerations``, ``ssd:Units``, connections with the scale/offset the master
applies, the default experiment), the FMUs under ``resources/`` and one SSP parameter
set per component with parameters (``resources/<component>.ssv``) bound to it by an
``ssd:ParameterBinding``. The root system carries OMSimulator's annotation
(:data:`OMS_ANNOTATION_TYPE`: a weakly coupled system, its fixed-step master and the
step), without which OMSimulator refuses the system. What SSP 1.0 cannot say
(communication step, algorithm, Gauss-Seidel order, step multiples, recorded outputs,
plots, roles) travels in an ``ssc:Annotation`` of type :data:`ANNOTATION_TYPE` in the
DefaultExperiment, which other tools ignore. Before writing, the system is initialized
once with its parameters, so values an FMU rejects are refused.

Import treats the archive as untrusted: every entry is checked before anything is
written (no absolute paths, no ``..``, no symlinks, no duplicates, bounded size), files
are extracted only into a fresh temporary folder that is removed afterwards, the XML is
parsed without entities, DTDs or network access and validated against the SSP 1.0
schemas that FMPy ships, and every reference (component source, parameter set,
connection end) is resolved before the run. Errors name the archive and the entry.
Annotations of other tools are ignored with a note (:attr:`SspSystem.notes`, logged);
OMSimulator's step (``oms:FixedStepMaster stepSize``) is used when ours is absent.
See docs/interop.md.

The parts:

- :mod:`.schema`: namespaces, entry names, MIME types, the safe XML parser, schema checks;
- :mod:`.errors`: :class:`SspError` and its subclasses;
- :mod:`.model`: the flat system read from an archive (:class:`SspSystem` and its parts);
- :mod:`.tree`: the archive as read (systems, elements, connectors, connections, bindings,
  dictionaries, annotations), each node with its file and line;
- :mod:`.parse`: XML -> tree, one function per construct; SSP 2.0 structure checks; safe
  resolution of every ``source``;
- :mod:`.flatten`: tree -> components named by path and FMU-to-FMU connections, in one
  place (chains through system connectors, unit conversion then transformation,
  parameter levels);
- :mod:`.annotations`: vendor annotation handlers, registered by annotation type;
- :mod:`.archive`: archive safety (which zip entries are refused; extraction);
- :mod:`.write`: export (:func:`export_ssp`);
- :mod:`.read`: import (:func:`read_ssd` = parse + flatten, :func:`open_ssp`);
- :mod:`.run`: running an archive (:func:`to_scenario`, :func:`run_ssp`).

The command line (``export-ssp``, ``run SYSTEM.ssp``) is wired in :mod:`ehss_fmi.cli`.
"""

from __future__ import annotations

from .archive import DEFAULT_MAX_BYTES, check_entries
from .errors import SspError, SspExportError, SspFormatError, UnsafeArchiveError
from .model import ScenarioSettings, SspComponent, SspConnection, SspConnector, SspSystem, SspUnit
from .read import open_ssp, read_ssd
from .run import run_ssp, to_scenario
from .schema import (ANNOTATION_TYPE, FMU_MIME, NS_EHSS, NS_OMS, NS_SSC, NS_SSD, NS_SSM, NS_SSV,
                     OMS_ANNOTATION_TYPE, SSD_NAME, SSV_MIME, schema_errors)
from .write import export_ssp


__all__ = [
    "ANNOTATION_TYPE", "DEFAULT_MAX_BYTES", "FMU_MIME", "NS_EHSS", "NS_OMS", "NS_SSC", "NS_SSD", "NS_SSM",
    "NS_SSV", "OMS_ANNOTATION_TYPE", "SSD_NAME", "SSV_MIME", "ScenarioSettings", "SspComponent", "SspConnection",
    "SspConnector", "SspError", "SspExportError", "SspFormatError", "SspSystem", "SspUnit",
    "UnsafeArchiveError", "check_entries", "export_ssp", "open_ssp", "read_ssd", "run_ssp",
    "schema_errors", "to_scenario",
]
