"""One FMU as a system (`cosim run MODEL.fmu`, `cosim.load("MODEL.fmu")`): its inputs fed from a
CSV table whose columns are named as the inputs, its outputs recorded, the start, stop and step
chosen as FMPy chooses them but for the step (the DefaultExperiment's, where FMPy prefers
fixedInternalStepSize and doubles it to at most 1000 steps)."""
from __future__ import annotations

from pathlib import Path

from ..core.component import SystemFileError
from ..core.names import element_names
from ..core.source import read_table
from .system import ComponentSpec, SystemSpec


def model_description(path: Path):
    """FMPy's reading of the FMU at path, unvalidated; a missing or unreadable file is bad input."""
    import fmpy
    from ..fmi.description import structure_problem, unreadable
    if not path.is_file():
        raise SystemFileError(f"FMU file not found: {path}")
    found = structure_problem(path)
    if found:
        raise SystemFileError(f"{path}: not a readable FMU ({found})")
    try:
        return fmpy.read_model_description(str(path), validate=False)
    except Exception as e:
        raise SystemFileError(f"{path}: not a readable FMU ({unreadable(path, e)})") from None


def fmu_system(path: str | Path, input: str | Path | None = None, record=None, start_time: float | None = None,
               stop_time: float | None = None, step: float | None = None, warn=None) -> SystemSpec:
    """The system of the FMU at path. record: the names of the variables to record (of any type
    but Clock; default every output a number holds); warn(text) hears of input columns that are
    no input of the FMU (they are not used)."""
    path = Path(path)
    md = model_description(path)
    interface = md.coSimulation or md.modelExchange
    name = interface.modelIdentifier if interface else md.modelName
    start, stop, period = experiment(md, start_time, stop_time, step)
    components = {name: ComponentSpec(name, path, None, {})}
    connections = []
    if input:
        used = _input_columns(md, path, input, warn)
        components["input"] = ComponentSpec("input", None, None, {}, Path(input))
        connections = [("input", c, name, c) for c in used]
    signals = [(name, n) for v in recorded(md, record) for n in element_names(v)]
    return SystemSpec(path, md.modelName, period, stop, components, connections, [], [], signals,
                      path.parent, start_time=start, qualified=False)


def _input_columns(md, path: Path, input, warn) -> list[str]:
    """The input table's columns that name an input of the FMU (a vector's elements too)."""
    _, columns = read_table(input)
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    used = [c for c in columns if c in inputs or c.split("[")[0] in inputs]
    unused = [c for c in columns if c not in used]
    if not used:
        raise SystemFileError(f"--input {input}: no column is named as an input of {path.name} "
                              f"(its inputs: {', '.join(sorted(inputs)) or 'none'})")
    if unused and warn is not None:
        warn(f"--input {input}: columns that are no input, not used: {', '.join(unused)}")
    return used


def recorded(md, record=None) -> list:
    """The variables of record (of any type but Clock), else every output a number holds."""
    if not record:
        return [v for v in md.modelVariables if v.causality == "output"
                and v.type not in ("String", "Binary", "Clock")]
    by_name = {v.name: v for v in md.modelVariables if v.type != "Clock"}
    unknown = [n for n in record if n not in by_name]
    if unknown:
        raise SystemFileError(f"--record: {md.modelName} has no variable {unknown[0]!r}")
    return [by_name[n] for n in dict.fromkeys(record)]


def experiment(md, start: float | None, stop: float | None, step: float | None) -> tuple[float, float, float]:
    """Start, stop and step of a run of one FMU: those given,
    else the DefaultExperiment, else 0, start + 1 s and FMPy's step for that length
    (fmpy.util.auto_interval: 500 to 1000 steps)."""
    from fmpy.util import auto_interval
    de = md.defaultExperiment

    def given(name):
        value = getattr(de, name, None) if de is not None else None
        return float(value) if value is not None else None
    start = start if start is not None else given("startTime") or 0.0
    stop = stop if stop is not None else given("stopTime")
    stop = stop if stop is not None else start + 1.0
    if not stop > start:
        raise SystemFileError(f"the stop time {stop:g} s is not after the start time {start:g} s")
    return start, stop, step or given("stepSize") or float(auto_interval(stop - start))
