"""Packages from elsewhere (.fmu, .ssp) opened with care: entries that would land outside the
folder (absolute paths, `..`, symbolic links) are refused, so are sizes and compression ratios
no real package has, and only what is referenced is unpacked. Unpacked folders belong to the
process: removed at exit, and those of processes that were killed (SIGKILL, out of memory)
are removed by the next one."""
from __future__ import annotations

import atexit
import os
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path, PurePosixPath
from urllib.parse import unquote, urlparse

#: a zip bomb's signature: a large entry, or many, that compress far better than any FMU or XML does
MAX_RATIO = 200
RATIO_FROM = 16 * 2 ** 20   # entries larger than this, and packages unpacking to more, are held to MAX_RATIO
MAX_TOTAL = 4 * 2 ** 30     # what one package may unpack to


class PackageError(ValueError):
    """A package that is malformed or hostile; the message says which entry and why."""


def entry_problems(zf: zipfile.ZipFile, names=None) -> list[str]:
    """What is wrong with these entries (default: all) of an open zip file."""
    problems, total, packed = [], 0, 0
    infos = zf.infolist() if names is None else [zf.getinfo(n) for n in names]
    for info in infos:
        name = info.filename
        parts = PurePosixPath(name.replace("\\", "/")).parts
        if name.startswith(("/", "\\")) or (parts and ":" in parts[0]) or ".." in parts:
            problems.append(f"{name}: a path outside the package")
        if stat.S_ISLNK(info.external_attr >> 16):
            problems.append(f"{name}: a symbolic link")
        if info.file_size > RATIO_FROM and info.file_size > MAX_RATIO * max(1, info.compress_size):
            problems.append(f"{name}: unpacks to {info.file_size / 2 ** 20:.0f} MiB from "
                            f"{info.compress_size / 2 ** 20:.2f} MiB (a ratio above {MAX_RATIO})")
        total += info.file_size
        packed += info.compress_size
    if total > RATIO_FROM and total > MAX_RATIO * max(1, packed) and not problems:  # many smaller ones
        problems.append(f"unpacks to {total / 2 ** 20:.0f} MiB from {packed / 2 ** 20:.2f} MiB in all "
                        f"(a ratio above {MAX_RATIO})")
    if total > MAX_TOTAL:
        problems.append(f"unpacks to {total / 2 ** 30:.1f} GiB, more than {MAX_TOTAL / 2 ** 30:g} GiB")
    return problems


def member(zf: zipfile.ZipFile, reference: str, what: str) -> str:
    """The entry that a reference inside the package (a relative URI such as SSP's `source`)
    names; refused if it points outside the package or to nothing in it."""
    uri = urlparse(reference)
    path = PurePosixPath(unquote(uri.path))
    if uri.scheme or uri.netloc or path.is_absolute() or ".." in path.parts or not path.parts:
        raise PackageError(f"{what} {reference!r} points outside the package")
    name = str(path)
    if name not in zf.namelist():
        raise PackageError(f"{what} {reference!r} is not in the package")
    return name


def extract(zf: zipfile.ZipFile, names: list[str], folder: Path) -> None:
    """These entries of zf into folder, after entry_problems found none."""
    problems = entry_problems(zf, names)
    if problems:
        raise PackageError("; ".join(problems))
    for name in names:
        zf.extract(name, folder)


def scratch_dir(prefix: str) -> Path:
    """A new temporary folder of this process, removed at exit."""
    _sweep(prefix)
    folder = Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-"))
    atexit.register(shutil.rmtree, folder, True)
    return folder


def _sweep(prefix: str) -> None:
    """Remove the folders of processes that no longer run (their atexit never came)."""
    for folder in Path(tempfile.gettempdir()).glob(f"{prefix}*"):
        pid = folder.name[len(prefix):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
