"""The platforms an FMU carries binaries for, and what builds and runs each one here.

The folder names are the standards': FMI 2.0.4 (2.3) standardises win32/win64, linux32/linux64,
darwin32/darwin64 for x86 and says that any other platform takes FMI 3.0's platform tuple
(2.5.1.4.1), so aarch64 Linux is `aarch64-linux` in both; FMI 3.0 names win64 `x86_64-windows`
and linux64 `x86_64-linux`. Windows binaries are cross-compiled with MinGW-w64 and run here under
Wine, aarch64 ones with the GNU cross compiler and run under qemu-aarch64.
"""
from __future__ import annotations

import os
import platform as _host
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from .. import fmus

TOOLCHAINS = Path(fmus.__file__).resolve().parent / "toolchains"  # cosim.fmus: the FMUs' build files
AARCH64_SYSROOT = Path("/usr/aarch64-linux-gnu")


@dataclass(frozen=True)
class Platform:
    name: str        # `cosim build --platforms` calls it this
    fmi2: str        # its binaries/ folder in FMI 2
    fmi3: str        # and in FMI 3 (the platform tuple)
    suffix: str      # of the shared library
    machine: str     # platform.machine() of a host that runs it natively
    compiler: str    # the C compiler a cross build needs
    toolchain: str   # CMake toolchain file in fmus/toolchains, for a cross build
    packages: str    # the Debian packages that bring the compiler
    runner: str      # "" for native, else what runs its programs here
    runner_packages: str  # the Debian packages that bring the runner

    def folder(self, fmi_version: int) -> str:
        return self.fmi2 if fmi_version == 2 else self.fmi3

    def native(self) -> bool:
        return sys.platform == "linux" and self.suffix == ".so" and self.machine == host_machine()


def host_machine() -> str:
    m = _host.machine().lower()
    return {"amd64": "x86_64", "arm64": "aarch64"}.get(m, m)


PLATFORMS = {p.name: p for p in (
    Platform("linux64", "linux64", "x86_64-linux", ".so", "x86_64", "x86_64-linux-gnu-gcc",
             "x86_64-linux-gnu.cmake", "gcc-x86-64-linux-gnu", "", ""),
    Platform("win64", "win64", "x86_64-windows", ".dll", "", "x86_64-w64-mingw32-gcc",
             "x86_64-w64-mingw32.cmake", "gcc-mingw-w64-x86-64", "wine", "wine64"),
    Platform("aarch64-linux", "aarch64-linux", "aarch64-linux", ".so", "aarch64",
             "aarch64-linux-gnu-gcc", "aarch64-linux-gnu.cmake",
             "gcc-aarch64-linux-gnu libc6-dev-arm64-cross", "qemu-aarch64", "qemu-user"),
)}


def parse(text: str) -> list[Platform]:
    """`--platforms a,b`: the platforms named, in order (`native`: this machine's); ValueError
    names an unknown one."""
    native = [p.name for p in PLATFORMS.values() if p.native()]
    names = [m for n in text.split(",") if n.strip() for m in (native if n.strip() == "native" else [n.strip()])]
    if not names:
        raise ValueError("--platforms names no platform" if "native" not in text else
                         f"this {_host.machine()} host has no native platform of {', '.join(PLATFORMS)}")
    unknown = [n for n in names if n not in PLATFORMS]
    if unknown:
        raise ValueError(f"unknown platform {unknown[0]!r} (known: {', '.join(PLATFORMS)}, native)")
    return [PLATFORMS[n] for n in dict.fromkeys(names)]


def missing_toolchain(p: Platform) -> str | None:
    """Why p cannot be built here, or None if it can."""
    if p.native():
        return None
    if not (TOOLCHAINS / p.toolchain).exists():
        return f"no cross toolchain file for {p.name} on this {_host.machine()} host"
    if not shutil.which(p.compiler):
        return f"{p.compiler} not found (Debian: apt-get install {p.packages})"
    return None


def available(wanted: list[Platform]) -> tuple[list[Platform], list[str]]:
    """The platforms of wanted that can be built here, and a reason for each of the others."""
    ok, skipped = [], []
    for p in wanted:
        why = missing_toolchain(p)
        if why:
            skipped.append(f"{p.name}: {why}")
        else:
            ok.append(p)
    return ok, skipped


def wine() -> str | None:
    """Debian's wine64 package installs its loader outside PATH; the `wine` package adds one."""
    for name in ("wine64", "wine"):
        if shutil.which(name):
            return shutil.which(name)
    path = Path("/usr/lib/wine/wine64")
    return str(path) if path.exists() else None


def runner(p: Platform) -> tuple[list[str] | None, str]:
    """The command prefix that runs p's programs on this machine (an empty list: natively),
    or None and why not."""
    if p.native():
        return [], ""
    if p.runner == "qemu-aarch64":
        exe = shutil.which("qemu-aarch64")
        if not exe:
            return None, f"qemu-aarch64 not found (Debian: apt-get install {p.runner_packages})"
        if not (AARCH64_SYSROOT / "lib" / "ld-linux-aarch64.so.1").exists():
            return None, "no aarch64 C library in /usr/aarch64-linux-gnu (Debian: libc6-arm64-cross)"
        return [exe, "-L", str(AARCH64_SYSROOT)], ""
    if p.runner == "wine":
        exe = wine()
        return ([exe], "") if exe else (None, f"wine not found (Debian: apt-get install {p.runner_packages})")
    return None, f"nothing here runs {p.name} programs"


def wine_environment(prefix: Path) -> dict:
    """Wine quiet and in a prefix of our own (made on first use: several seconds)."""
    env = dict(os.environ, WINEPREFIX=str(prefix), WINEDEBUG="-all", WINEDLLOVERRIDES="mscoree,mshtml=")
    env.pop("DISPLAY", None)
    return env
