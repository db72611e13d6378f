"""Names of ports and of FMI functions, which the master, the FMU components, the compiled cycle
and the system files all spell the same way: a leaf module, so that none of them imports another
for a name."""
from __future__ import annotations

import itertools
import re


def vector_elements(names, port: str) -> list[str]:
    """A port name, or the elements of a vector port ('reference' -> reference[1..n]);
    empty if there is no such port among names."""
    if port in names:
        return [port]
    pattern = re.compile(re.escape(port) + r"\[(\d+)\]$")
    found = []
    for n in names:
        m = pattern.match(n)
        if m:
            found.append((int(m.group(1)), n))
    return [n for _, n in sorted(found)]


def element_names(v) -> list[str]:
    """The ports of variable v: its name, or its elements' (a[1], a[2]; a[1,1], a[1,2]...)."""
    shape = tuple(getattr(v, "shape", None) or ())
    if not shape:
        return [v.name]
    return [f"{v.name}[{','.join(str(i + 1) for i in index)}]"
            for index in itertools.product(*[range(n) for n in shape])]


def function_name(version: int, fmi_type: str, get: bool) -> str:
    """fmi2GetReal, fmi3SetInt64 (an FMI 3 Enumeration), fmi2SetInteger (an FMI 2 one)..."""
    suffix = fmi_type
    if fmi_type == "Enumeration":
        suffix = "Integer" if version == 2 else "Int64"
    return f"fmi{version}{'Get' if get else 'Set'}{suffix}"
