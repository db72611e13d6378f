"""Functions a reader can hold (issue 23): no function or method of the installed cosim and hil
packages, nor of benchmarks/, is over 60 lines unless its docstring says why, in a line that
starts "Long because:". A function's lines run from its `def` to its last line, docstring and
comments included, nested functions with it (and each nested function counted on its own too)."""
from __future__ import annotations

import ast
from pathlib import Path

import cosim
import hil

LIMIT = 60
REASON = "Long because:"
ROOT = Path(__file__).resolve().parent.parent


def roots() -> list[tuple[str, Path]]:
    """The folders walked, each with the name its files are reported under."""
    return [("cosim", Path(cosim.__file__).parent), ("hil", Path(hil.__file__).parent),
            ("benchmarks", ROOT / "benchmarks")]


def long_functions(source: str, where: str = "<source>") -> list[str]:
    """'where:line name (n lines)' for each function of source over LIMIT lines without a
    reason; name is qualified by its classes and enclosing functions (Class.method)."""
    found = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                lines = child.end_lineno - child.lineno + 1
                reason = any(line.strip().startswith(REASON)
                             for line in (ast.get_docstring(child) or "").splitlines())
                if lines > LIMIT and not reason:
                    found.append(f"{where}:{child.lineno} {name} ({lines} lines)")
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)
    visit(ast.parse(source), "")
    return found


def test_the_walk_finds_the_modules():
    """The roots are the packages themselves (not empty folders by mistake)."""
    for label, root in roots():
        files = sorted(root.rglob("*.py"))
        assert files, f"{label}: no modules under {root}"
    assert (Path(cosim.__file__).parent / "core" / "master.py").is_file()


def _function(lines: int, docstring: str | None = None, indent: str = "") -> str:
    """A function of exactly `lines` lines (its def, an optional one-line docstring, then
    statements), counted by hand."""
    body = [f'{indent}    """{docstring}"""'] if docstring else []
    body += [f"{indent}    x = {k}" for k in range(lines - 1 - len(body))]
    return "\n".join([f"{indent}def f():"] + body) + "\n"


def test_the_count_is_the_def_to_the_last_line():
    assert long_functions(_function(LIMIT)) == []
    assert long_functions(_function(LIMIT + 1)) == ["<source>:1 f (61 lines)"]


def test_a_reason_in_the_docstring_lets_it_be_long():
    assert long_functions(_function(LIMIT + 1, "Long because: one table.")) == []
    assert long_functions(_function(LIMIT + 1, "Long, for a reason not stated.")) != []
    indented = 'def f():\n    """What it does.\n\n    Long because: one table.\n    """\n'
    assert long_functions(indented + "    x = 1\n" * LIMIT) == []


def test_methods_and_nested_functions_are_named_with_their_owners():
    method = "class A:\n" + _function(LIMIT + 1, indent="    ")
    assert long_functions(method) == ["<source>:2 A.f (61 lines)"]
    nested = "def g():\n" + _function(LIMIT + 1, indent="    ")
    assert long_functions(nested) == ["<source>:1 g (62 lines)", "<source>:2 g.f (61 lines)"]


def test_no_function_is_over_60_lines_without_a_reason():
    found = []
    for label, root in roots():
        for path in sorted(root.rglob("*.py")):
            where = f"{label}/{path.relative_to(root).as_posix()}"
            found += long_functions(path.read_text(), where)
    assert found == [], (f"{len(found)} functions over {LIMIT} lines whose docstring does not say "
                         f"why in a line starting {REASON!r}:\n" + "\n".join(found))
