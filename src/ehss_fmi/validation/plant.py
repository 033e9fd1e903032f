"""Check 2: the FMI 2.0 co-simulation plant against the FMI 3.0 model-exchange plant
under FMPy's CVode, driven by a piecewise-constant schedule."""

from __future__ import annotations

import time as _time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, Mapping, Optional, Sequence

import numpy as np

from .settings import P_S_DEFAULT, Segment, Settings
from .verdicts import PlantStudy, relative_error


def schedule_value(schedule: Sequence[Segment], t: float) -> Segment:
    """The segment in force at ``t`` (the last one starting at or before it)."""
    current = schedule[0]
    for seg in schedule:
        if seg.time <= t + 1e-12:
            current = seg
    return current


def input_signal(schedule: Sequence[Segment], stop: float) -> np.ndarray:
    """FMPy input table for ``schedule``: each breakpoint repeated (old value, new value),
    so FMPy's ``Input`` makes a true step there (an input event, after which CVode is
    re-initialized) instead of interpolating linearly between samples."""
    rows = []
    for i, seg in enumerate(schedule):
        if i > 0:
            prev = schedule[i - 1]
            rows.append((seg.time, prev.u, prev.F_ext))
        rows.append((seg.time, seg.u, seg.F_ext))
    rows.append((stop, schedule[-1].u, schedule[-1].F_ext))
    return np.array(rows, dtype=[("time", float), ("u", float), ("F_ext", float)])


def run_plant_cs(fmu: Path, schedule: Sequence[Segment], step: float, stop: float,
                 start_values: Optional[Mapping[str, float]] = None,
                 outputs: Sequence[str] = ("x", "v", "P_L")) -> np.ndarray:
    """An FMI 2.0 CS plant stepped with FMPy's low-level API, inputs from ``schedule``
    set at each communication point t_n = n*step and held over the step (zero-order
    hold, as the master does). Returns an (N+1, 1+len(outputs)) array: time, outputs."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave

    from .. import supervision

    def crumb(function: str, t: Optional[float] = None) -> None:  # the FMI call under way
        supervision.enter(supervision.label("plant", function), t)

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    n = int(round(stop / step))
    out = np.full((n + 1, 1 + len(outputs)), np.nan)
    with _extracted(fmu, "plant") as unzipped:
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
        crumb("fmi2Instantiate")
        slave.instantiate()
        try:
            crumb("fmi2EnterInitializationMode", 0.0)
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            for name, value in (start_values or {}).items():
                slave.setReal([vr[name]], [float(value)])
            crumb("fmi2ExitInitializationMode", 0.0)
            slave.exitInitializationMode()
            out_vrs = [vr[name] for name in outputs]
            in_vrs = [vr["u"], vr["F_ext"]]
            for i in range(n + 1):
                t = i * step
                out[i, 0] = t
                out[i, 1:] = slave.getReal(out_vrs)
                if i == n:
                    break
                seg = schedule_value(schedule, t)
                slave.setReal(in_vrs, [seg.u, seg.F_ext])
                crumb("fmi2DoStep", t)
                slave.doStep(currentCommunicationPoint=t, communicationStepSize=step)
            crumb("fmi2Terminate", stop)
            slave.terminate()
        finally:
            crumb("fmi2FreeInstance", stop)
            slave.freeInstance()
    return out


@contextmanager
def _extracted(fmu: Path, name: str) -> Iterator[str]:
    """``fmu`` extracted (checked: :func:`ehss_fmi.archive_limits.extract_zip`) into a
    folder ``$TMPDIR/ehss_p<pid>_validate_<name>_XXXX`` that the supervisor removes if the
    process dies (:func:`ehss_fmi.supervision.temporary_directory`), as the master's; no
    FMI call is under way once it is left."""
    from .. import supervision
    from ..archive_limits import extract_zip

    with supervision.temporary_directory(f"ehss_validate_{name}_") as unzipped:
        extract_zip(fmu, unzipped)
        try:
            yield unzipped
        finally:
            supervision.left()


def run_me(fmu: Path, stop: float, interval: float, rtol: float,
           start_values: Optional[Mapping[str, float]] = None,
           signal: Optional[np.ndarray] = None, outputs: Sequence[str] = ("x",)) -> np.ndarray:
    """An FMI 3.0 ME FMU under FMPy's CVode; results every ``interval`` (events not recorded).

    FMPy's ``simulate_fmu`` makes the FMI calls itself, so the breadcrumb for the supervisor
    names the FMU and FMPy's function, with the last output time reached (updated from
    its ``step_finished`` callback, one store per output point); the FMU is extracted into
    a folder of ours (FMPy's own would stay in ``$TMPDIR`` when the process dies)."""
    from fmpy import simulate_fmu

    from .. import supervision

    def reached(t: float, _recorder) -> bool:
        supervision.TIME[0] = t
        return True

    name = Path(fmu).stem
    with _extracted(Path(fmu), name) as unzipped:
        supervision.enter(supervision.label(f"{name} (model exchange)", "FMPy's simulate_fmu"), 0.0)
        return simulate_fmu(unzipped, fmi_type="ModelExchange", solver="CVode",
                            relative_tolerance=rtol, stop_time=stop, output_interval=interval,
                            start_values=dict(start_values or {}), input=signal,
                            output=list(outputs), record_events=False, step_finished=reached)


def _subsample(ref_time: np.ndarray, step: float, ref_step: float, n_points: int) -> np.ndarray:
    """Indices of the reference grid at t_n = n*step (``step`` a multiple of ``ref_step``)."""
    k = int(round(step / ref_step))
    if abs(k * ref_step - step) > 1e-9 * step:
        raise ValueError(f"step {step!r} is not a multiple of {ref_step!r}")
    idx = np.arange(n_points) * k
    if idx[-1] >= len(ref_time):
        raise ValueError(f"reference has {len(ref_time)} points, need {idx[-1] + 1}")
    return idx


def plant_study(settings: Settings, progress: Callable[[str], None] = lambda s: None
                ) -> PlantStudy:
    """Check 2's runs: one CS run per step, then one CVode reference on the finest grid."""
    fmu2 = Path(settings.plant_fmu or Path(settings.fmu_dir) / "EhssPlant.fmu")
    fmu3 = Path(settings.fmu_dir) / "fmi3" / "EhssPlant.fmu"
    schedule, stop = settings.plant_schedule, settings.plant_stop
    finest = min(settings.plant_steps)
    start = {"m": settings.plant_mass}
    # The plant under test first (a vendor's, with --plant, may fail or crash: found before
    # the CVode reference is computed), the coarsest step first (the fewest steps to a fault).
    runs, wall = {}, {}
    for step in sorted(settings.plant_steps, reverse=True):
        t0 = _time.perf_counter()
        runs[step] = run_plant_cs(fmu2, schedule, step, stop, start)
        wall[step] = _time.perf_counter() - t0
        progress(f"plant: step {step:g} s")
    ref = run_me(fmu3, stop, finest, settings.rtol, start, input_signal(schedule, stop),
                 ("x", "v", "P_L"))
    progress("plant: CVode reference")
    errors = {}
    curves = {"time": ref["time"], "x": ref["x"], "P_L": ref["P_L"]}
    for step in settings.plant_steps:
        cs = runs[step]
        idx = _subsample(ref["time"], step, finest, len(cs))
        if np.max(np.abs(ref["time"][idx] - cs[:, 0])) > 1e-9:
            raise RuntimeError("reference and co-simulation grids disagree")
        errors[step] = {name: relative_error(cs[:, j + 1], ref[name][idx])
                        for j, name in enumerate(("x", "v", "P_L"))}
    p_s = P_S_DEFAULT
    max_ratio = float(np.max(np.abs(ref["P_L"]))) / p_s
    return PlantStudy(errors, max_ratio, {step: wall[step] for step in settings.plant_steps}, curves)
