"""`cosim validate`: the compliance checks every FMU of this project passes, usable on any
FMI 2.0 / 3.0 FMU for Linux.

- fmpy.validation.validate_fmu finds no problem in modelDescription.xml;
- the binary exports only fmi* symbols and needs nothing beyond libc/libm/libstdc++/libgcc;
- fmpy.simulate_fmu runs it standalone, co-simulation and model exchange where provided, with
  its inputs read from a CSV file.
"""
from __future__ import annotations

import contextlib
import io
import re
import subprocess
import tempfile
import zipfile
from pathlib import Path

import numpy as np

ALLOWED_LIBRARIES = re.compile(r"^(libc|libm|libstdc\+\+|libgcc_s|ld-linux[-\w]*)\.so(\.\d+)*$")


def _binaries(zf: zipfile.ZipFile, identifiers: set[str]) -> list[str]:
    return [n for n in zf.namelist() if n.startswith("binaries/") and n.endswith(".so")
            and Path(n).stem in identifiers]


def check_binary(path: Path) -> list[str]:
    """Problems with the symbols and libraries of one shared object."""
    problems = []
    try:
        symbols = subprocess.run(["nm", "-D", "--defined-only", str(path)], capture_output=True,
                                 text=True, check=True).stdout
        dynamic = subprocess.run(["readelf", "-d", str(path)], capture_output=True, text=True,
                                 check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        return [f"cannot inspect {path.name} with nm/readelf (binutils): {e}"]
    exported = [line.split()[-1] for line in symbols.splitlines() if line.strip()]
    foreign = sorted(s for s in exported if not s.startswith(("fmi2", "fmi3")))
    if foreign:
        problems.append(f"exports symbols other than fmi*: {', '.join(foreign[:10])}"
                        + (f" and {len(foreign) - 10} more" if len(foreign) > 10 else ""))
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", dynamic)
    extra = [lib for lib in needed if not ALLOWED_LIBRARIES.match(lib)]
    if extra:
        problems.append(f"links libraries beyond libc/libm/libstdc++/libgcc: {', '.join(extra)}")
    return problems


def input_signals(md, stop_time: float, step: float) -> np.ndarray:
    """A structured array of the FMU's inputs over time, as fmpy.simulate_fmu takes it: each
    Real input (Float32/Float64, arrays element by element) steps from its start value to
    start + 1 halfway; Booleans and integers keep their start values (Booleans as 0/1, which
    read_csv reads back). String and Binary inputs keep their start values: FMPy's input
    table has no column type for them."""
    t = np.array([0.0, stop_time / 2, stop_time / 2, stop_time])
    dtype = [("time", np.float64)]
    columns = [t]
    for v in md.modelVariables:
        if v.causality != "input" or v.type in ("String", "Binary", "Clock"):
            continue
        shape = tuple(getattr(v, "shape", None) or ())
        size = int(np.prod(shape)) if shape else 1
        text = v.start.split() if isinstance(v.start, str) else [v.start]
        starts = [0 if x is None else x for x in text]
        starts = (starts * size)[:size] if len(starts) == 1 else starts[:size]
        if v.type in ("Real", "Float64", "Float32"):
            start = np.array([float(x) for x in starts])
            values = [start, start, start + 1.0, start + 1.0]
            kind = np.float64
        elif v.type == "Boolean":  # CSV: 0/1
            values = [np.array([int(x in (True, "true", "1", 1)) for x in starts])] * 4
            kind = np.int32
        else:
            values = [np.array([int(float(x)) for x in starts])] * 4
            kind = np.int64
        columns.append(np.array([x if shape else x[0] for x in values]))
        dtype.append((v.name, kind, shape) if shape else (v.name, kind))
    return np.array(list(zip(*columns)), dtype=dtype)


def validate(path: str | Path, simulate: bool = True, notes: list | None = None) -> list[str]:
    """Everything wrong with the FMU at path (an empty list: it passed). What was not tried,
    and why, is appended to notes."""
    import fmpy
    from fmpy.util import read_csv, write_csv
    from fmpy.validation import validate_fmu

    from .unpack import entry_problems

    path = Path(path)
    if not path.is_file():
        return ["no such file"]
    try:
        with zipfile.ZipFile(path) as zf:
            unsafe = entry_problems(zf)
    except zipfile.BadZipFile:
        return ["not an FMU (not a zip file)"]
    if unsafe:  # nothing of it is unpacked, not even to look further
        return [f"unsafe zip entry: {p}" for p in unsafe]
    problems = [f"modelDescription.xml: {p}" for p in validate_fmu(str(path))]
    if problems:
        return problems
    md = fmpy.read_model_description(str(path))
    notes = notes if notes is not None else []
    identifiers = {i.modelIdentifier for i in (md.coSimulation, md.modelExchange,
                                               getattr(md, "scheduledExecution", None)) if i}
    with tempfile.TemporaryDirectory() as tmp:
        with zipfile.ZipFile(path) as zf:
            binaries = _binaries(zf, identifiers)
            if not binaries:
                return ["no Linux binary for this platform in binaries/"]
            for name in binaries:
                zf.extract(name, tmp)
                problems += [f"{name}: {p}" for p in check_binary(Path(tmp) / name)]
        if not simulate:
            return problems
        if md.coSimulation is None and md.modelExchange is None:
            notes.append("not simulated: Scheduled Execution only, which fmpy.simulate_fmu does not run")
            return problems
        de = md.defaultExperiment
        step = float(de.stepSize) if de is not None and de.stepSize else 0.01
        stop = 100 * step
        csv = Path(tmp) / "inputs.csv"
        signals = input_signals(md, stop, step)
        if any(signals.dtype[n].shape for n in signals.dtype.names):
            inputs = signals  # read_csv does not read arrays back
        else:
            write_csv(str(csv), signals)
            inputs = read_csv(str(csv))
        for kind, interface in (("CoSimulation", md.coSimulation), ("ModelExchange", md.modelExchange)):
            if interface is None:
                continue
            try:
                with contextlib.redirect_stdout(io.StringIO()):  # FMPy prints its warnings
                    result = fmpy.simulate_fmu(str(path), fmi_type=kind, stop_time=stop,
                                               output_interval=step, step_size=step, input=inputs)
            except Exception as e:  # the FMU's own message comes through the logger as well
                problems.append(f"simulate_fmu ({kind}) failed: {e}")
                continue
            if len(result) < 2:
                problems.append(f"simulate_fmu ({kind}) returned {len(result)} rows")
            for name in result.dtype.names:
                if result[name].dtype.kind == "f" and not np.all(np.isfinite(result[name])):  # arrays too
                    problems.append(f"simulate_fmu ({kind}): {name} is not finite")
    return problems
