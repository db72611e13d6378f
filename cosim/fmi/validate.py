"""`cosim validate`: the compliance checks every FMU of this project passes, usable on any
FMI 2.0 / 3.0 FMU for Linux.

- fmpy.validation.validate_fmu finds no problem in modelDescription.xml;
- each binary (per platform: linux64, win64, aarch64-linux) is built for its machine, exports
  only fmi* symbols and needs nothing beyond libc/libm/libstdc++/libgcc (Windows: its own DLLs);
  one for this machine must be there;
- fmpy.simulate_fmu runs it standalone, co-simulation and model exchange where provided, with
  its inputs read from a CSV file;
- the binaries for the other platforms run 10 co-simulation steps in our loader under Wine or
  qemu-aarch64 (cosim.fmi.crossrun), where these are installed (else a note says why not).
"""
from __future__ import annotations

import contextlib
import io
import re
import subprocess
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np

ALLOWED_LIBRARIES = re.compile(r"^(libc|libm|libstdc\+\+|libgcc_s|ld-linux[-\w]*)\.so(\.\d+)*$")
#: what every Windows has: a DLL that needs more (the VC++ redistributable, MinGW's
#: libwinpthread-1.dll or libgcc_s_seh-1.dll) fails to load where it is missing
ALLOWED_DLLS = re.compile(r"^(kernel32|msvcrt|ucrtbase|ntdll|user32|advapi32|api-ms-win-[\w.-]+)\.dll$",
                          re.IGNORECASE)
#: readelf's name of each platform's machine
ELF_MACHINES = {"x86_64": "Advanced Micro Devices X86-64", "aarch64": "AArch64"}
SUFFIXES = (".so", ".dll", ".dylib")
NO_NATIVE = "no Linux binary for this platform in binaries/"


def _binaries(zf: zipfile.ZipFile, identifiers: set[str]) -> list[str]:
    return [n for n in zf.namelist() if n.startswith("binaries/") and n.endswith(SUFFIXES)
            and n.count("/") == 2 and PurePosixPath(n).stem in identifiers]


def _platform_of(name: str, version: int):
    """The cosim.fmi.platforms.Platform whose folder and suffix name is in (None: another)."""
    from .platforms import PLATFORMS
    folder, suffix = PurePosixPath(name).parent.name, PurePosixPath(name).suffix
    return next((p for p in PLATFORMS.values() if p.folder(version) == folder and p.suffix == suffix), None)


def _foreign(exported: list[str]) -> list[str]:
    foreign = sorted(s for s in exported if not s.startswith(("fmi2", "fmi3")))
    if not foreign:
        return []
    return [f"exports symbols other than fmi*: {', '.join(foreign[:10])}"
            + (f" and {len(foreign) - 10} more" if len(foreign) > 10 else "")]


def check_dll(path: Path, machine: str = "x86_64") -> list[str]:
    """Problems with the machine, exports and imported DLLs of one Windows DLL."""
    from .pe import PEError, tables
    try:
        found, exported, imported = tables(path)
    except PEError as e:
        return [f"not a readable Windows DLL: {e}"]
    problems = [] if found == machine else [f"built for {found}, not {machine}"]
    problems += _foreign(exported)
    extra = [d for d in imported if not ALLOWED_DLLS.match(d)]
    if extra:
        problems.append(f"needs DLLs beyond Windows' own: {', '.join(extra)}")
    return problems


def check_binary(path: Path, machine: str | None = None) -> list[str]:
    """Problems with the symbols and libraries of one shared object (or DLL), built for
    machine (platform.machine()'s name; None: not checked)."""
    if path.suffix == ".dll":
        return check_dll(path, machine or "x86_64")
    problems = []
    try:
        symbols = subprocess.run(["readelf", "--dyn-syms", "-W", str(path)], capture_output=True,
                                 text=True, check=True).stdout
        dynamic = subprocess.run(["readelf", "-d", "-h", str(path)], capture_output=True, text=True,
                                 check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        return [f"cannot inspect {path.name} with readelf (binutils): {e}"]
    # Num: Value Size Type Bind Vis Ndx Name: the defined global and weak ones leave the binary
    rows = [line.split() for line in symbols.splitlines()]
    exported = [r[7].split("@")[0] for r in rows if len(r) >= 8 and r[0].endswith(":")
                and r[6] != "UND" and r[4] in ("GLOBAL", "WEAK") and r[3] != "SECTION"]
    problems += _foreign(exported)
    found = re.search(r"Machine:\s+(.+)", dynamic)
    if machine in ELF_MACHINES and found and found.group(1).strip() != ELF_MACHINES[machine]:
        problems.append(f"built for {found.group(1).strip()}, not {machine}")
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", dynamic)
    extra = [lib for lib in needed if not ALLOWED_LIBRARIES.match(lib)]
    if extra:
        problems.append(f"links libraries beyond libc/libm/libstdc++/libgcc: {', '.join(extra)}")
    return problems


def check_platforms(path: Path, zf: zipfile.ZipFile, version: int, identifiers: set[str], tmp: str,
                    notes: list) -> list[str]:
    """Every binary's symbols and libraries, per platform; notes say which platforms are there
    and which were not checked (a folder cosim does not build for). Refuses an FMU without
    a binary for this machine."""
    binaries = _binaries(zf, identifiers)
    platforms = {n: _platform_of(n, version) for n in binaries}
    if not any(p is not None and p.native() for p in platforms.values()):
        return [NO_NATIVE]
    problems = []
    for name, p in platforms.items():
        if p is None:
            notes.append(f"{PurePosixPath(name).parent.name}: not checked")
            continue
        zf.extract(name, tmp)
        problems += [f"{name}: {e}" for e in check_binary(Path(tmp) / name, p.machine or "x86_64")]
    return problems


def run_other_platforms(path: Path, version: int, zf: zipfile.ZipFile, identifiers: set[str],
                        notes: list, steps: int = 10) -> list[str]:
    """Each binary for another platform loaded and stepped by our loader under its emulator
    (cosim.fmi.crossrun); a platform that cannot be run here is noted, with why."""
    from . import crossrun
    from .platforms import missing_toolchain, runner
    problems = []
    for name in _binaries(zf, identifiers):
        p = _platform_of(name, version)
        if p is None or p.native():
            continue
        prefix, why = runner(p)
        why = why or missing_toolchain(p)  # the loader is compiled for p
        if prefix is None or why:
            notes.append(f"{p.name}: not run: {why}")
            continue
        try:
            crossrun.run(path, p, steps)
            notes.append(f"{p.name}: ran {steps} steps" + (f" under {p.runner}" if p.runner else ""))
        except crossrun.RunError as e:
            problems.append(f"{name}: {e}")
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


def validate(path: str | Path, simulate: bool = True, notes: list | None = None,
             emulate: bool = True) -> list[str]:
    """Everything wrong with the FMU at path (an empty list: it passed). What was not tried,
    and why, is appended to notes. emulate: also run the binaries for other platforms
    (win64 under Wine, aarch64-linux under qemu-aarch64) where this machine has those."""
    import fmpy
    from fmpy.validation import validate_fmu

    path = Path(path)
    problems = _package_problems(path)
    if problems:
        return problems
    from .description import structure_problem
    found = structure_problem(path)
    if found:
        return [found]
    problems = [f"modelDescription.xml: {p}" for p in validate_fmu(str(path))]
    if problems:
        return problems
    md = fmpy.read_model_description(str(path))
    notes = notes if notes is not None else []
    identifiers = {i.modelIdentifier for i in (md.coSimulation, md.modelExchange,
                                               getattr(md, "scheduledExecution", None)) if i}
    with tempfile.TemporaryDirectory() as tmp:
        version = 2 if md.fmiVersion.startswith("2") else 3
        with zipfile.ZipFile(path) as zf:
            problems += check_platforms(path, zf, version, identifiers, tmp, notes)
            if problems[-1:] == [NO_NATIVE]:
                return problems
            if not simulate:
                return problems
            if emulate and md.coSimulation is not None:
                problems += run_other_platforms(path, version, zf, identifiers, notes)
        if md.coSimulation is None and md.modelExchange is None:
            notes.append("not simulated: Scheduled Execution only, which fmpy.simulate_fmu does not run")
            return problems
        problems += simulate_standalone(path, md, Path(tmp))
    return problems


def _package_problems(path: Path) -> list[str]:
    """Why the file is not a zip file that is safe to look into (an empty list: it is)."""
    from .unpack import entry_problems
    if path.is_dir():
        return ["a folder, not an FMU file"]
    if not path.is_file():
        return ["no such file"]
    try:
        with zipfile.ZipFile(path) as zf:
            unsafe = entry_problems(zf)
    except zipfile.BadZipFile:
        return ["not an FMU (not a zip file)"]
    # nothing of it is unpacked, not even to look further
    return [f"unsafe zip entry: {p}" for p in unsafe]


def simulate_standalone(path: Path, md, tmp: Path) -> list[str]:
    """fmpy.simulate_fmu over 100 default steps, co-simulation and model exchange where
    provided, with the inputs of input_signals read back from a CSV file in tmp: each run
    must give rows, all of them finite."""
    import fmpy
    from fmpy.util import read_csv, write_csv
    de = md.defaultExperiment
    step = float(de.stepSize) if de is not None and de.stepSize else 0.01
    stop = 100 * step
    csv = tmp / "inputs.csv"
    signals = input_signals(md, stop, step)
    if any(signals.dtype[n].shape for n in signals.dtype.names):
        inputs = signals  # read_csv does not read arrays back
    else:
        write_csv(str(csv), signals)
        inputs = read_csv(str(csv))
    problems = []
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
