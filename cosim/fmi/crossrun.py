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
    import fmpy
    from .unpack import entry_problems

    md = fmpy.read_model_description(str(fmu))
    version = 2 if md.fmiVersion.startswith("2") else 3
    if md.coSimulation is None:
        raise RunError("the FMU has no co-simulation interface")
    ident = md.coSimulation.modelIdentifier
    name = f"binaries/{p.folder(version)}/{ident}{p.suffix}"
    prefix, why = pf.runner(p)
    if prefix is None:
        raise RunError(f"cannot run {p.name} programs here: {why}")
    exe = loader(p)
    with tempfile.TemporaryDirectory(prefix="robocosim-crossrun-") as tmp:
        tmp = Path(tmp)
        with zipfile.ZipFile(fmu) as zf:
            if name not in zf.namelist():
                raise RunError(f"no {name} in {Path(fmu).name}")
            wanted = [n for n in zf.namelist() if n == name or n.startswith("resources/")]
            if entry_problems(zf, wanted):
                raise RunError(f"unsafe entries in {Path(fmu).name}")
            zf.extractall(tmp, wanted)
        (tmp / "resources").mkdir(exist_ok=True)
        text, outputs = table(md, steps)
        (tmp / "table.txt").write_text(text)
        token = md.guid if version == 2 else md.instantiationToken
        resources = _resource_uri(p, tmp / "resources") if version == 2 else \
            _host_path(p, tmp / "resources", trailing=True)
        cmd = prefix + [str(exe), _host_path(p, tmp / PurePosixPath(name)), str(version), token,
                        resources, _host_path(p, tmp / "table.txt")]
        env = pf.wine_environment(cache_dir() / "wine-prefix") if p.runner == "wine" else None
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            raise RunError(f"the {p.name} loader took more than {TIMEOUT} s") from None
    if r.returncode:
        raise RunError(f"the {p.name} loader failed (exit {r.returncode}): "
                       + (r.stderr.strip().splitlines() or ["no message"])[-1])
    rows = [line.split() for line in r.stdout.splitlines() if line.strip()]
    if len(rows) != steps + 1 or any(len(row) != len(outputs) + 1 for row in rows):
        raise RunError(f"the {p.name} loader printed {len(rows)} rows, not {steps + 1}")
    return outputs, rows
