"""The README, the docs and the docstrings name only what exists.

Every repository path they name (``server/live/estop.py``, ``tests/e2e/``), every
section they cite (``docs/method.md, "Fusion (Eq. 24)"``), and every module, class or
function a docstring's Sphinx role names (``:class:`~mmteleop.server.live.estop.EstopLatch```)
must exist, so that the docs cannot go stale unseen.
"""

from __future__ import annotations

import ast
import importlib
import re
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mmteleop", "robot_model", "server", "console", "scenarios")
ROOTS = (*PACKAGES, "static", "tests", "benchmarks", "scripts", "docs")
PATH = re.compile(
    r"(?<![\w/.~-])((?:" + "|".join(ROOTS) + r")/[\w./*-]*[\w*/])"
)
SECTION = re.compile(r"(README|docs/[\w-]+\.md)[,:]?\s+(?:section\s+)?\"([^\"]+)\"")
ROLE = re.compile(r":(?:mod|class|func|meth|attr|data|exc):`~?([\w.]+)`")


def _docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _sources() -> list[Path]:
    out: list[Path] = []
    for pkg in (*PACKAGES, "tests", "benchmarks", "scripts"):
        out += sorted(p for p in (ROOT / pkg).rglob("*.py") if ".venv" not in p.parts)
    return out


def _docstrings(path: Path) -> Iterator[str]:
    """The module's, classes' and functions' docstrings and its comments' text."""
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield doc
    for line in path.read_text().splitlines():
        if "#" in line:
            yield line.split("#", 1)[1]


def _texts() -> Iterator[tuple[str, str]]:
    for p in _docs():
        yield str(p.relative_to(ROOT)), p.read_text()
    for p in _sources():
        if p == Path(__file__).resolve():
            continue  # its own docstrings quote examples
        for doc in _docstrings(p):
            yield str(p.relative_to(ROOT)), doc


@cache
def _headings(path: str) -> frozenset[str]:
    text = (ROOT / path).read_text()
    return frozenset(
        m.group(1).replace("`", "").strip() for m in re.finditer(r"^#{1,6}\s+(.+?)\s*$", text, re.M)
    )


def _has_section(path: str, cited: str) -> bool:
    """A heading is the cited text, or starts with it as whole words ("Delays (Eqs. 4-9)")."""
    cited = cited.replace("`", "").strip()
    return any(
        h == cited or (h.startswith(cited) and not h[len(cited)].isalnum())
        for h in _headings(path)
    )


def _path_exists(name: str) -> bool:
    name = name.rstrip(".")
    if "*" in name:
        return any(ROOT.glob(name))
    return (ROOT / name).exists()


def _resolves(dotted: str) -> bool:
    """Whether ``a.b.C.m`` names a module of the project and attributes within it."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        mod_name = ".".join(parts[:cut])
        try:
            obj: object = importlib.import_module(mod_name)
        except ImportError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                ann = getattr(obj, "__annotations__", {})
                fields = getattr(obj, "__dataclass_fields__", {}) or getattr(
                    obj, "model_fields", {}
                )
                return attr in ann or attr in fields
            obj = getattr(obj, attr)
        return True
    return False


def test_every_path_named_exists() -> None:
    """Paths in the README, the docs and the docstrings are files or folders of the repo."""
    missing = sorted(
        {
            f"{where}: {m.group(1)}"
            for where, text in _texts()
            for m in PATH.finditer(text)
            if ".." not in m.group(1) and not _path_exists(m.group(1))
        }
    )
    assert not missing, "named but missing:\n" + "\n".join(missing)


def test_every_section_cited_exists() -> None:
    """``docs/x.md, "Section"`` and ``README "Section"`` name a heading of that file."""
    missing = []
    for where, text in _texts():
        for m in SECTION.finditer(" ".join(text.split())):
            doc, section = m.group(1), m.group(2)
            path = "README.md" if doc == "README" else doc
            if not (ROOT / path).exists() or not _has_section(path, section):
                missing.append(f"{where}: {doc} {section!r}")
    assert not missing, "cited but missing:\n" + "\n".join(sorted(set(missing)))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_role_in_a_docstring_resolves(pkg: str) -> None:
    """``:class:`~pkg.mod.Name``` and the like name modules and attributes that exist."""
    missing = sorted(
        {
            f"{where}: {m.group(1)}"
            for where, text in _texts()
            if where.startswith(pkg + "/")
            for m in ROLE.finditer(text)
            if m.group(1).split(".")[0] in PACKAGES and not _resolves(m.group(1))
        }
    )
    assert not missing, "roles that name nothing:\n" + "\n".join(missing)
