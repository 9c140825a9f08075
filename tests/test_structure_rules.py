"""Rules that keep the code easy to change and the docs true to the repository.

No module over 400 lines, no function over 12 parameters (state travels in named containers),
a README a newcomer reads in minutes, and no document or comment that names a file the
repository does not have.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "bench_server"
SOURCES = sorted(PKG.rglob("*.py"))


def _tracked() -> set[str]:
    out = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout
    return set(out.splitlines())


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PKG)))
def test_no_module_over_400_lines(path: Path) -> None:
    lines = len(path.read_text(encoding="utf-8").splitlines())
    assert lines <= 400, f"{path.relative_to(ROOT)} has {lines} lines"


def _parameters(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    names = [*a.posonlyargs, *a.args, *a.kwonlyargs]
    n = len(names) + (a.vararg is not None) + (a.kwarg is not None)
    return n - (1 if names and names[0].arg in ("self", "cls") else 0)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PKG)))
def test_no_function_over_12_parameters(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    wide = [
        (fn.name, _parameters(fn))
        for fn in ast.walk(tree)
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef) and _parameters(fn) > 12
    ]
    assert wide == [], f"{path.relative_to(ROOT)}: {wide}"


def test_the_readme_is_short() -> None:
    size = len((ROOT / "README.md").read_bytes())
    assert size <= 16 * 1024, f"README.md is {size} bytes"


#: notes of the team that are not part of the repository
OUTSIDE = ("TIMING.md", "DOMAIN.md", "REALISM.md", "STYLE.md", "ECOSYSTEM.md", "paper.md")


def _texts() -> list[Path]:
    tracked = _tracked()
    return [
        ROOT / f
        for f in sorted(tracked)
        if f.endswith((".md", ".py", ".toml", ".dbc", ".sh", ".yml", ".yaml", "Makefile"))
        and (ROOT / f).is_file()
    ]


def test_no_file_names_a_note_outside_the_repository() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{i}: {name}"
        for p in _texts()
        if p.name != Path(__file__).name
        for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
        for name in OUTSIDE
        if re.search(rf"(?<![\w/.-]){re.escape(name)}", line)
    ]
    assert bad == []


def test_every_md_file_the_docs_name_exists() -> None:
    tracked = _tracked()
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    missing = []
    for doc in docs:
        text = doc.read_text(encoding="utf-8")
        for link in re.findall(r"\]\(([^)#\s]+\.md)(?:#[^)]*)?\)", text):
            target = (doc.parent / link).resolve().relative_to(ROOT).as_posix()
            if target not in tracked:
                missing.append(f"{doc.name}: {link}")
        for name in re.findall(r"(?<![\w/.-])((?:[\w.-]+/)*[\w.-]+\.md)\b", text):
            candidates = {name, f"docs/{name}", (doc.parent / name).relative_to(ROOT).as_posix()}
            if not candidates & tracked:
                missing.append(f"{doc.name}: {name}")
    assert missing == []
