"""Running an FMU's binary for any platform on this machine: our C loader (fmus/loader/loader.c)
compiled for that platform runs one fixed co-simulation call sequence on it, natively, under
qemu-aarch64 or under Wine, and prints the outputs bit for bit.

The call sequence: instantiate; set every parameter and input to its start value; initialise;
read every output; N doSteps of the default experiment's step size, reading every output after
each, with every input stepped at N/5 (Reals by 0.5, 0.75, 1.0, ..., Integers by 1); terminate;
free.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import struct
import subprocess
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

from . import platforms as pf
from .build import FMUS_DIR, cache_dir, fmi_headers

LOADER = FMUS_DIR / "loader" / "loader.c"
#: what one run may take: Wine makes its prefix on first use (some seconds), qemu is ~10x slower
TIMEOUT = 300
MASK = 2 ** 64 - 1


class RunError(RuntimeError):
    """The binary could not be run, or failed; the message says where."""


def _bits(x: float) -> str:
    return struct.pack(">d", x).hex()


def from_bits(text: str) -> float:
    return struct.unpack(">d", bytes.fromhex(text))[0]


def _kind(type_: str) -> str | None:
    return {"Real": "r", "Float64": "r", "Integer": "i", "Int32": "i", "Boolean": "b"}.get(type_)


def table(md, steps: int) -> tuple[str, list]:
    """The loader's table for the model description md, and the outputs it reads (in order):
    parameters and inputs at their start values, then at a fifth of the run every input
    steps, each Real by its own amount so that no two inputs cancel."""
    de = md.defaultExperiment
    h = float(de.stepSize) if de is not None and de.stepSize else 0.01
    lines, later, outputs = [f"step {_bits(h)} {steps}"], [], []
    for v in md.modelVariables:
        kind = _kind(v.type)
        if kind is None or v.causality not in ("parameter", "input", "output"):
            continue
        if v.causality == "output":
            lines.append(f"out {kind} {v.valueReference}")
            outputs.append(v)
            continue
        start = v.start if v.start is not None else 0
        if kind == "r":
            value, moved = float(start), float(start) + 0.5 + 0.25 * len(later)
            text = [_bits(value), _bits(moved)]
        elif kind == "i":
            value = int(float(start))
            text = [f"{value & MASK:x}", f"{(value + 1) & MASK:x}"]
        else:
            value = int(start in (True, "true", "1", 1))
            text = [str(value), str(value)]
        lines.append(f"set {kind} {v.valueReference} {text[0]}")
        if v.causality == "input":
            later.append(f"at {steps // 5} {kind} {v.valueReference} {text[1]}")
    return "\n".join(lines + later) + "\n", outputs


def loader(p: pf.Platform) -> Path:
    """The loader compiled for p, once per source and compiler, in the cache folder."""
    why = pf.missing_toolchain(p)
    if why:
        raise RunError(f"cannot compile the loader for {p.name}: {why}")
    cc = (shutil.which("cc") or shutil.which("gcc") or "cc") if p.native() else p.compiler
    key = hashlib.sha256(LOADER.read_bytes() + cc.encode()).hexdigest()[:16]
    target = cache_dir() / "loader" / key / p.name / ("loader.exe" if p.suffix == ".dll" else "loader")
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + f".{os.getpid()}.tmp")
    cmd = [cc, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O2", "-Wall", "-Wextra", "-Werror",
           "-I", str(fmi_headers()), str(LOADER), "-o", str(tmp)]
    cmd += ["-static"] if p.suffix == ".dll" else ["-ldl"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        raise RunError(f"compiling the loader for {p.name} failed:\n{r.stderr[-2000:]}")
    os.replace(tmp, target)
    return target


def _host_path(p: pf.Platform, path: Path, trailing: bool = False) -> str:
    """path as the program under test sees it: Wine maps the Unix root to drive Z:."""
    text = str(path.resolve())
    if p.runner == "wine":
        text = "Z:" + text.replace("/", "\\")
        return text + ("\\" if trailing else "")
    return text + ("/" if trailing else "")


def _resource_uri(p: pf.Platform, path: Path) -> str:
    text = str(path.resolve())
    return "file:///Z:" + text if p.runner == "wine" else "file://" + text


def run(fmu: str | os.PathLike, p: pf.Platform, steps: int = 100) -> tuple[list, list[list[str]]]:
    """Run fmu's binary for p through the loader: (the outputs read, one row of values as the
    loader printed them per read: the step index, then each output, Reals as 16 hex digits)."""
    result = run_many([fmu], p, steps)[0]
    if isinstance(result, RunError):
        raise result
    return result


#: FMUs per loader process (each adds five arguments; Windows' command line ends at 32767 characters)
BATCH = 48


def run_many(fmus: list, p: pf.Platform, steps: int = 100) -> list:
    """run() of each FMU, in one loader process per BATCH of them (Wine and qemu start once, not
    per FMU): for each, (outputs, rows) or the RunError that says why it did not run. An FMU that
    fails ends its process; the FMUs after it run in the next."""
    prefix, why = pf.runner(p)
    if prefix is None:
        return [RunError(f"cannot run {p.name} programs here: {why}")] * len(fmus)
    exe = loader(p)
    results: list = [None] * len(fmus)
    with tempfile.TemporaryDirectory(prefix="robocosim-crossrun-") as tmp:
        jobs = []
        for k, fmu in enumerate(fmus):
            try:
                jobs.append((k, *_job(fmu, p, steps, Path(tmp) / str(k))))
            except RunError as e:
                results[k] = e
        for first in range(0, len(jobs), BATCH):
            _run_jobs(prefix + [str(exe)], p, jobs[first:first + BATCH], steps, results)
    return results


def _job(fmu, p: pf.Platform, steps: int, folder: Path) -> tuple[list[str], list]:
    """The loader's five arguments for fmu, its binary and table unpacked into folder; and the
    outputs it reads."""
    import fmpy
    from .unpack import entry_problems

    md = fmpy.read_model_description(str(fmu))
    version = 2 if md.fmiVersion.startswith("2") else 3
    if md.coSimulation is None:
        raise RunError("the FMU has no co-simulation interface")
    name = f"binaries/{p.folder(version)}/{md.coSimulation.modelIdentifier}{p.suffix}"
    with zipfile.ZipFile(fmu) as zf:
        if name not in zf.namelist():
            raise RunError(f"no {name} in {Path(fmu).name}")
        wanted = [n for n in zf.namelist() if n == name or n.startswith("resources/")]
        if entry_problems(zf, wanted):
            raise RunError(f"unsafe entries in {Path(fmu).name}")
        zf.extractall(folder, wanted)
    (folder / "resources").mkdir(exist_ok=True)
    text, outputs = table(md, steps)
    (folder / "table.txt").write_text(text)
    token = md.guid if version == 2 else md.instantiationToken
    resources = _resource_uri(p, folder / "resources") if version == 2 else \
        _host_path(p, folder / "resources", trailing=True)
    args = [_host_path(p, folder / PurePosixPath(name)), str(version), token, resources,
            _host_path(p, folder / "table.txt")]
    return args, outputs


def _run_jobs(cmd: list[str], p: pf.Platform, jobs: list, steps: int, results: list) -> None:
    """The jobs (index, arguments, outputs) in one loader process, and again from the one after
    a job that failed; each one's result into results[index]."""
    env = pf.wine_environment(cache_dir() / "wine-prefix") if p.runner == "wine" else None
    while jobs:
        timeout = TIMEOUT + 10 * len(jobs)
        try:
            r = subprocess.run(cmd + [a for _, args, _ in jobs for a in args], capture_output=True, text=True,
                               env=env, timeout=timeout)
        except subprocess.TimeoutExpired:
            for k, _, _ in jobs:
                results[k] = RunError(f"the {p.name} loader took more than {timeout} s")
            return
        printed = r.stdout.split("end\n")
        done = len(printed) - 1  # the jobs that ran to their end
        for (k, _, outputs), text in zip(jobs, printed):
            results[k] = _rows(p, text, outputs, steps)
        if r.returncode == 0 and done == len(jobs):
            return
        if done < len(jobs):
            results[jobs[done][0]] = RunError(f"the {p.name} loader failed (exit {r.returncode}): "
                                              + (r.stderr.strip().splitlines() or ["no message"])[-1])
        jobs = jobs[done + 1:]


def _rows(p: pf.Platform, text: str, outputs: list, steps: int):
    """(outputs, rows) of one FMU's printed lines, or a RunError if they are not as many."""
    rows = [line.split() for line in text.splitlines() if line.strip()]
    if len(rows) != steps + 1 or any(len(row) != len(outputs) + 1 for row in rows):
        return RunError(f"the {p.name} loader printed {len(rows)} rows, not {steps + 1}")
    return outputs, rows
