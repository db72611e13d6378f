"""The export and import tables of a Windows DLL (PE32+ or PE32), read with the standard
library alone, so that `cosim validate` checks a win64 binary on a machine without MinGW.
The layout is Microsoft's "PE Format" (the COFF header, the optional header's data directories
0 = export table and 1 = import table, the section table that maps RVAs to file offsets)."""
from __future__ import annotations

import struct
from pathlib import Path


class PEError(ValueError):
    """Not a PE file, or one whose tables point outside it."""


def _sections(data: bytes, table: int, count: int) -> list[tuple[int, int, int]]:
    out = []
    for k in range(count):
        _, vsize, va, raw_size, raw = struct.unpack_from("<8sIIII", data, table + 40 * k)
        out.append((va, max(vsize, raw_size), raw))
    return out


def _offset(sections, rva: int) -> int:
    for va, size, raw in sections:
        if va <= rva < va + size:
            return raw + rva - va
    raise PEError(f"RVA {rva:#x} is in no section")


def _string(data: bytes, at: int) -> str:
    end = data.find(b"\0", at)
    if at >= len(data) or end < 0:
        raise PEError("a name runs past the end of the file")
    return data[at:end].decode("ascii", "replace")


def tables(path: str | Path) -> tuple[str, list[str], list[str]]:
    """(machine: "x86_64", "i386", "aarch64" or the hex code; exported names; imported DLLs)."""
    data = Path(path).read_bytes()
    try:
        if data[:2] != b"MZ":
            raise PEError("not a PE file (no MZ header)")
        pe = struct.unpack_from("<I", data, 0x3C)[0]
        if data[pe:pe + 4] != b"PE\0\0":
            raise PEError("not a PE file (no PE signature)")
        machine, n_sections = struct.unpack_from("<HH", data, pe + 4)
        opt_size = struct.unpack_from("<H", data, pe + 20)[0]
        opt = pe + 24
        magic = struct.unpack_from("<H", data, opt)[0]
        dirs = opt + {0x20B: 112, 0x10B: 96}.get(magic, -1)
        if dirs < opt:
            raise PEError(f"unknown optional header magic {magic:#x}")
        export_rva, _, import_rva, _ = struct.unpack_from("<IIII", data, dirs)
        sections = _sections(data, opt + opt_size, n_sections)
        exports = []
        if export_rva:
            e = _offset(sections, export_rva)
            n_names, names_rva = struct.unpack_from("<I", data, e + 24)[0], struct.unpack_from("<I", data, e + 32)[0]
            names = _offset(sections, names_rva) if n_names else 0
            exports = [_string(data, _offset(sections, struct.unpack_from("<I", data, names + 4 * k)[0]))
                       for k in range(n_names)]
        imports = []
        if import_rva:
            at = _offset(sections, import_rva)
            while True:
                descriptor = struct.unpack_from("<IIIII", data, at)
                if not any(descriptor):
                    break
                imports.append(_string(data, _offset(sections, descriptor[3])))
                at += 20
    except struct.error:
        raise PEError("the file is cut short") from None
    name = {0x8664: "x86_64", 0x14C: "i386", 0xAA64: "aarch64"}.get(machine, f"{machine:#x}")
    return name, exports, imports
