"""The package's layers as the tree shows them: every import points down, there is no import
circle (counting the imports inside functions), and every module imports alone."""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import cosim
import hil

#: cosim's subpackages from the bottom up; a module may import its own layer and those below
LAYERS = ["fmus", "components", "fmi", "core", "files", "robot", "studies", "api", "cli"]


def modules() -> dict[str, Path]:
    """Every module of the installed cosim and hil packages, by dotted name."""
    found = {}
    for package in (cosim, hil):
        root = Path(package.__file__).parent
        for f in root.rglob("*.py"):
            parts = (package.__name__,) + f.relative_to(root).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return found


def imports(name: str, path: Path, known) -> set[str]:
    """The modules of `known` that the module imports, anywhere in it."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join(base + (node.module.split(".") if node.module else []))
            for a in node.names:
                target = f"{module}.{a.name}"
                found.add(target if target in known else module)
    return (found & set(known)) - {name}


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def layer(name: str) -> int | None:
    parts = name.split(".")
    if parts[0] != "cosim" or len(parts) == 1:
        return None
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else None


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_every_subpackage_is_a_layer():
    """Each of cosim's folders is one of the layers the test knows (a new one is placed)."""
    folders = {p.name for p in Path(cosim.__file__).parent.iterdir()
               if p.is_dir() and (p / "__init__.py").is_file()}
    assert folders <= set(LAYERS), sorted(folders - set(LAYERS))


def test_no_import_circle():
    assert circles(graph()) == []


def test_every_import_points_down():
    """A module of a layer imports only its own layer and those below it (the package root,
    which hands out the API on first use, and hil, which sits on top, are above them all);
    nothing of cosim imports hil."""
    upward = [f"{a} -> {b}" for a, targets in graph().items() for b in sorted(targets)
              if layer(a) is not None and (b.split(".")[0] == "hil" or b == "cosim"
                                           or (layer(b) is not None and layer(b) > layer(a)))]
    assert upward == []


def test_the_walk_sees_what_python_imports():
    """The graph is not empty by mistake: it holds edges the code is known to have."""
    edges = graph()
    assert "cosim.core.component" in edges["cosim.core.master"]
    assert "cosim.fmi.build" in edges["cosim.core.native"]  # an import inside a function
    assert "cosim.files.system" in edges["cosim.files.scenario"]


def test_each_module_imports_alone():
    """Each module imported first in a fresh interpreter (a forked child per module): none
    depends on another having been imported before it, none fails for an import order."""
    names = sorted(n for n in modules() if not n.endswith("__main__"))
    script = (
        "import importlib, os, sys\n"
        "bad = []\n"
        "for name in sys.argv[1:]:\n"
        "    pid = os.fork()\n"
        "    if pid == 0:\n"
        "        try:\n"
        "            importlib.import_module(name)\n"
        "        except BaseException as e:\n"
        "            print(f'{name}: {type(e).__name__}: {e}', flush=True)\n"
        "            os._exit(1)\n"
        "        os._exit(0)\n"
        "    if os.waitpid(pid, 0)[1]:\n"
        "        bad.append(name)\n"
        "sys.exit(1 if bad else 0)\n")
    r = subprocess.run([sys.executable, "-c", script, *names], capture_output=True, text=True,
                       cwd=os.path.dirname(os.path.abspath(sys.executable)))
    assert r.returncode == 0, r.stdout + r.stderr
