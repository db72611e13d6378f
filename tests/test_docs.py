"""The guide's Python snippets are tests: every ```python block of README.md and docs/*.md runs
in a fresh subprocess, in a scratch folder that holds what the snippets name (examples/, the
Janus FMUs in out/fmus, janus.ssp), once as from the repository's root (`import cosim` takes the
source folder) and once as from anywhere else (the installed package). A block that cannot run
in a test says why in an `<!-- not run: why -->` comment just before it. Also: the README's links
point at files that exist."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import unicodedata
from pathlib import Path

import pytest

from conftest import ROOT

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
NOT_RUN = re.compile(r"<!--\s*not run:\s*(.+?)\s*-->")
#: at most a few blocks may be left out (hardware, an hour-long table)
MOST_NOT_RUN = 3
#: what a clone has beside its examples: the source folders that `import cosim` takes at the root
SOURCE_FOLDERS = ("cosim", "fmus", "components", "hil")


def blocks(page: Path) -> list[tuple[int, str, str | None]]:
    """(line of its fence, code, why not run or None) of each ```python block of the page."""
    lines = page.read_text().splitlines()
    found, i = [], 0
    while i < len(lines):
        if lines[i].strip() == "```python":
            start, code = i + 1, []
            i += 1
            while lines[i].strip() != "```":
                code.append(lines[i])
                i += 1
            before = next((line for line in reversed(lines[:start - 1]) if line.strip()), "")
            why = NOT_RUN.fullmatch(before.strip())
            found.append((start, "\n".join(code) + "\n", why.group(1) if why else None))
        i += 1
    return found


SNIPPETS = [(page, line, code, why) for page in PAGES for line, code, why in blocks(page)]


@pytest.fixture(scope="session")
def scratch(janus, tmp_path_factory) -> Path:
    """What the snippets name, laid out as in a clone after `make demo`: examples/ copied, the
    Janus FMUs in out/fmus, and janus.ssp as `cosim export-ssp examples/janus/pid.toml -o
    janus.ssp` writes it."""
    base = tmp_path_factory.mktemp("docs")
    shutil.copytree(ROOT / "examples", base / "examples")
    (base / "out" / "fmus").mkdir(parents=True)
    for p in janus.paths:
        shutil.copy(p, base / "out" / "fmus" / p.name)
    from cosim.files import ssp, system
    ssp.export(system.load(base / "examples" / "janus" / "pid.toml"), base / "janus.ssp")
    return base


def folder(scratch: Path, tmp_path: Path, at_root: bool) -> Path:
    """A fresh copy of the scratch folder; at_root: with the repository's source folders in it
    (as links), so that `import cosim` there takes the source tree as at the repository's root."""
    here = tmp_path / ("root" if at_root else "elsewhere")
    shutil.copytree(scratch, here)
    if at_root:
        for name in SOURCE_FOLDERS:
            (here / name).symlink_to(ROOT / name, target_is_directory=True)
    return here


def run_python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    """The code as a script of its own in cwd (its folder first on sys.path, as at a prompt)."""
    script = cwd / "_snippet.py"
    script.write_text(code)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["MPLBACKEND"] = "Agg"
    return subprocess.run([sys.executable, script.name], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=900)


@pytest.mark.parametrize("at_root", [True, False], ids=["at-root", "elsewhere"])
@pytest.mark.parametrize("page, line, code, why", [s for s in SNIPPETS if s[3] is None],
                         ids=[f"{s[0].relative_to(ROOT)}:{s[1]}" for s in SNIPPETS if s[3] is None])
def test_snippet_runs(page, line, code, why, at_root, scratch, tmp_path):
    r = run_python(code, folder(scratch, tmp_path, at_root))
    assert r.returncode == 0, f"{page.name}:{line} exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"


@pytest.mark.parametrize("at_root, source", [(True, True), (False, False)], ids=["at-root", "elsewhere"])
def test_import_cosim_takes_the_source_tree_only_at_the_root(at_root, source, scratch, tmp_path):
    """The two folders differ as the repository's root and anywhere else do: at the root the
    source folder, with its FMUs' sources mapped beside it; elsewhere the installed package."""
    code = "import importlib, cosim; print(cosim.__file__); print(importlib.import_module(\"cosim.fmus\").__file__)\n"
    r = run_python(code, folder(scratch, tmp_path, at_root))
    assert r.returncode == 0, r.stderr
    init, fmus = (Path(p).resolve() for p in r.stdout.split())
    assert (init == (ROOT / "cosim" / "__init__.py").resolve()) is source
    assert (fmus == (ROOT / "fmus" / "__init__.py").resolve()) is source


def test_blocks_are_found_with_their_marks(tmp_path):
    """A marked block is left out with its reason, an unmarked one runs, other languages are
    not Python; and a snippet that fails is seen to fail."""
    page = tmp_path / "page.md"
    page.write_text("text\n\n```python\nprint(1)\n```\n\n<!-- not run: needs the robot's CAN bus -->\n"
                    "```python\nimport can\n```\n\n```sh\nmake demo\n```\n")
    assert blocks(page) == [(3, "print(1)\n", None), (8, "import can\n", "needs the robot's CAN bus")]
    assert run_python("raise SystemExit(3)\n", tmp_path).returncode == 3


def test_blocks_left_out_are_few_and_say_why():
    """Every page has snippets that run; the ones left out are at most a few, each with a reason."""
    assert len(SNIPPETS) >= 8, [f"{p.name}:{n}" for p, n, _, _ in SNIPPETS]
    left_out = [(p.name, n, why) for p, n, _, why in SNIPPETS if why is not None]
    assert len(left_out) <= MOST_NOT_RUN, left_out
    assert all(len(why.split()) >= 2 for _, _, why in left_out), left_out


def slug(heading: str) -> str:
    """A heading's anchor as Python-Markdown's toc extension makes it (MkDocs' default)."""
    text = unicodedata.normalize("NFKD", heading).encode("ascii", "ignore").decode()
    return re.sub(r"[-\s]+", "-", re.sub(r"[^\w\s-]", "", text).strip().lower())


def test_the_readme_links_point_at_files():
    """The front page's links to the guide's pages and figures: each file exists, and each
    anchor is a heading of its page (the pages' own links are checked by `make docs`, in
    strict mode)."""
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#\s]+)(?:#([^)]*))?\)", text)
    assert links
    missing = [f for f, _ in links if "://" not in f and not (ROOT / f).exists()]
    assert not missing, missing
    for f, anchor in links:
        if anchor:
            headings = re.findall(r"^#+ (.+)$", (ROOT / f).read_text(), flags=re.M)
            assert anchor in {slug(h) for h in headings}, (f, anchor)
