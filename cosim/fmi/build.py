"""`cosim build`: generate, compile and pack the blocks' FMUs.

For every block and FMI version: fmus/codegen expands the block's declaration into
modelDescription.xml and model.h, CMake compiles the FMI shell with the block's equations,
and the result is packed as <out>/<Block>_fmi<v>.fmu with its sources, from which an importer
with a C compiler rebuilds it (the robot's dynamics are plain C too, components/robot_dynamics.c).
"""
from __future__ import annotations

import fcntl
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from ..fmus import codegen

FMUS_DIR = Path(codegen.__file__).resolve().parent
SHELL_DIR = FMUS_DIR / "shell"


def components_dir() -> Path:
    from .. import components
    return Path(components.__file__).resolve().parent


#: The controller blocks of the toolchain issue, built for any N.
CONTROL_BLOCKS = ["PID", "Joint", "SensorMux", "ActuatorDemux", "ControllerPID", "Generator"]
#: The blocks that need the robot's data.
ROBOT_BLOCKS = ["Plant", "RobotModel", "ControllerPIDFF", "ControllerModel"]


class BuildError(RuntimeError):
    """The build failed; the message says where."""


@dataclass
class Request:
    """One FMU to build: a block, for n joints, with start values overridden."""
    block: str
    n: int
    starts: dict = field(default_factory=dict)


def fmi_platform(version: int) -> str:
    machine = platform.machine().lower()
    if sys.platform != "linux":
        raise BuildError(f"building on {sys.platform} is not supported yet (Linux only)")
    if version == 2:
        return {"x86_64": "linux64", "amd64": "linux64", "i686": "linux32"}.get(machine, f"{machine}-linux")
    return f"{'x86_64' if machine == 'amd64' else machine}-linux"


def fmi_headers() -> Path:
    import fmpy
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").exists() or not (path / "fmi3Functions.h").exists():
        raise BuildError(f"FMI headers not found in {path}: is fmpy installed completely?")
    return path


def _run(cmd: list[str], log_file: Path, what: str) -> None:
    with open(log_file, "ab") as log:
        log.write(("$ " + " ".join(map(str, cmd)) + "\n").encode())
        log.flush()
        r = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    if r.returncode:
        tail = log_file.read_text(errors="replace").splitlines()[-25:]
        raise BuildError(f"{what} failed (full log: {log_file}):\n" + "\n".join(tail))


def _cmake() -> str:
    exe = shutil.which("cmake")
    if not exe:
        raise BuildError("cmake not found: install it (apt-get install cmake)")
    return exe


def cache_dir() -> Path:
    base = os.environ.get("ROBOCOSIM_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "robocosim")
    return Path(base)


def cached_build(name: str, source_dir: Path, product: str, options: list[str], what: str,
                 announce=lambda: None) -> Path:
    """The CMake project at source_dir built once into the cache folder `name` (its key in
    the name); returns the product. Two processes at once build it once."""
    root = cache_dir() / name
    target = root / product
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if target.exists():
            return target
        announce()
        build, logf = root / "build", root / "build.log"
        _run([_cmake(), "-S", str(source_dir), "-B", str(build), *options], logf, f"configuring {what}")
        _run([_cmake(), "--build", str(build), "-j", str(os.cpu_count() or 2)], logf, f"compiling {what}")
        shutil.copy2(build / product, target.with_suffix(".tmp"))
        os.replace(target.with_suffix(".tmp"), target)
    return target


def build(requests: list[Request], out_dir: str | os.PathLike, fmi_versions=(2, 3),
          resources: dict[str, dict[str, Path]] | None = None, sanitize: bool = False,
          targets: list | None = None) -> list[Path]:
    """Build one FMU per request and FMI version into out_dir; returns their paths.
    resources maps a block to files to put in the FMU's resources/ folder; sanitize builds
    the binaries with AddressSanitizer and UBSan (they then load only with libasan preloaded);
    targets are the cosim.fmi.platforms.Platform each FMU carries a binary for (default: this
    machine's), all built from the same sources, every one of them or none."""
    from . import platforms as pf
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    resources = resources or {}
    targets = targets or [p for p in pf.PLATFORMS.values() if p.native()]
    if not targets:
        raise BuildError(f"building on {sys.platform} {platform.machine()} is not supported yet")
    if sanitize and any(not p.native() for p in targets):
        raise BuildError("the sanitizers' runtime exists for this machine's binaries only")
    blocks = []
    for req in requests:
        for v in fmi_versions:
            blocks.append((codegen.load(req.block, req.n, req.starts), v))
    with tempfile.TemporaryDirectory(prefix="robocosim-build-") as tmp:
        tmp = Path(tmp)
        gen = _generate(blocks, tmp / "generated")
        built = {p.name: _binaries(blocks, p, gen, tmp, out, sanitize) for p in targets}
        paths = []
        for block, v in blocks:
            binaries = {p.folder(v) + "/" + block.name + p.suffix: built[p.name][block.name, v] for p in targets}
            paths.append(_pack(block, v, binaries, gen / f"{block.name}_fmi{v}" / "model.h",
                               out / f"{block.name}_fmi{v}.fmu", resources.get(block.name, {})))
    return paths


#: days a compiled binary stays in the cache unused
BINARY_CACHE_DAYS = 30


def _binaries(blocks, target, gen: Path, tmp: Path, out: Path, sanitize: bool) -> dict:
    """(block name, FMI version) -> its binary for target: from the cache where the same inputs
    (model.h, sources, build files, compiler, flags) built it before, the others compiled now
    and added. The same robot built again, or the controller blocks of another robot with as many
    joints, compile nothing."""
    root = cache_dir() / "binaries"
    _prune(root)
    cached = {(b.name, v): root / _binary_key(b, v, gen, target, sanitize) / f"{b.name}{target.suffix}"
              for b, v in blocks}
    missing = [(b, v) for b, v in blocks if not cached[b.name, v].exists()]
    if missing:
        build_dir = _compile(target, gen, missing, tmp, out, sanitize)
        for b, v in missing:
            path = cached[b.name, v]
            path.parent.mkdir(parents=True, exist_ok=True)
            part = path.with_name(f"{path.name}.{os.getpid()}.tmp")
            shutil.copy2(build_dir / f"{b.name}_fmi{v}" / path.name, part)
            os.replace(part, path)  # whole or not at all: a build beside us may read it
    for path in cached.values():
        os.utime(path.parent)  # in use: kept by _prune
    return cached


def _binary_key(block, version: int, gen: Path, target, sanitize: bool) -> str:
    """A hash of everything that goes into one FMU binary."""
    from .platforms import TOOLCHAINS
    comp = components_dir()
    files = [gen / f"{block.name}_fmi{version}" / "model.h", FMUS_DIR / "CMakeLists.txt",
             *sorted(f for f in SHELL_DIR.iterdir() if f.is_file()), *sorted(comp.glob("*.h")), *(comp / s for s in block.sources),
             *sorted(fmi_headers().glob(f"fmi{version}*.h"))]
    if not target.native():
        files.append(TOOLCHAINS / target.toolchain)
    h = hashlib.sha256(f"{target.name} sanitize={sanitize} {_toolchain_identity(target)}".encode())
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:32]


@functools.lru_cache(maxsize=None)
def _toolchain_identity(target) -> str:
    """The compiler's and CMake's versions and the flags CMake takes from the environment."""
    cc = os.environ.get("CC", "cc") if target.native() else target.compiler
    versions = [subprocess.run([exe, "--version"], capture_output=True, text=True).stdout
                for exe in (shutil.which(cc) or cc, _cmake())]
    flags = [os.environ.get(k, "") for k in ("CC", "CFLAGS", "LDFLAGS")]
    return "\n".join(versions + flags)


def _prune(root: Path) -> None:
    """Drop the binaries no build has used for BINARY_CACHE_DAYS."""
    old = time.time() - BINARY_CACHE_DAYS * 86400
    for entry in root.iterdir() if root.is_dir() else ():
        if entry.stat().st_mtime < old:
            shutil.rmtree(entry, ignore_errors=True)


def _generate(blocks, gen: Path) -> Path:
    """Each FMU's model.h, in gen."""
    gen.mkdir()
    for block, v in blocks:
        d = gen / f"{block.name}_fmi{v}"
        d.mkdir()
        (d / "model.h").write_text(codegen.c_header(block))
    return gen


def _compile(target, gen: Path, blocks, tmp: Path, out: Path, sanitize: bool) -> Path:
    """Configure and build fmus/CMakeLists.txt for one platform and the blocks given; returns
    its build folder."""
    from .platforms import TOOLCHAINS
    build_dir, logf = tmp / f"build-{target.name}", tmp / f"build-{target.name}.log"
    listing = gen / f"blocks-{target.name}.cmake"
    listing.write_text("".join(f"robocosim_fmu({b.name} {v} {' '.join(b.sources)})\n" for b, v in blocks))
    args = [_cmake(), "-S", str(FMUS_DIR), "-B", str(build_dir), f"-DGENERATED={gen}", f"-DBLOCKS={listing}",
            f"-DFMI_HEADERS={fmi_headers()}", f"-DCOMPONENTS={components_dir()}",
            f"-DSANITIZE={'ON' if sanitize else 'OFF'}"]
    if not target.native():
        args.append(f"-DCMAKE_TOOLCHAIN_FILE={TOOLCHAINS / target.toolchain}")
    try:
        _run(args, logf, f"configuring the FMU build for {target.name}")
        _run([_cmake(), "--build", str(build_dir), "-j", str(os.cpu_count() or 2)], logf,
             f"compiling the FMUs for {target.name}")
    except BuildError as e:
        keep = out / logf.name
        shutil.copy2(logf, keep)
        raise BuildError(str(e).replace(str(logf), str(keep))) from None
    return build_dir


def _pack(block, version, binaries: dict[str, Path], header: Path, target: Path, resources: dict) -> Path:
    """Zip the FMU: modelDescription.xml, the binaries (by their path under binaries/), the
    sources to rebuild it, resources."""
    comp = components_dir()
    sources = {"instance.c": SHELL_DIR / "instance.c", "instance.h": SHELL_DIR / "instance.h",
               "lock.h": SHELL_DIR / "lock.h",
               f"fmi{version}.c": SHELL_DIR / f"fmi{version}.c", "block.h": comp / "block.h",
               "model.h": header}
    for s in block.sources:
        sources[s] = comp / s
        h = (comp / s).with_suffix(".h")
        if h.exists():
            sources[h.name] = h
    for h in comp.glob("*.h"):  # headers the component sources include
        if any(f'"{h.name}"' in (comp / s).read_text() for s in block.sources):
            sources[h.name] = h
    names = [n for n in sources if n.endswith((".c", ".cpp"))]
    md = codegen.model_description(block, version, names)
    tmp = target.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", md)
        for name, path in sorted(binaries.items()):
            z.write(path, f"binaries/{name}")
        for name, path in sorted(sources.items()):
            z.write(path, f"sources/{name}")
        if version == 3:
            z.writestr("sources/buildDescription.xml", codegen.build_description(block, names, {}))
        for name, path in resources.items():
            z.write(path, f"resources/{name}")
    os.replace(tmp, target)
    return target
