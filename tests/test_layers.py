"""The layer rule, read from the folders and the imports.

A module's folder is its layer (docs/architecture.md, "Layers"); a module imports only
its own layer or below, no two modules import each other (directly or round a loop),
the server never imports the console and the console never imports the server.

The layers, lowest first:

1. shared pieces: messages, errors, clock, delay upkeep, arbiter, grouping, the
   method's shared enums (``mmteleop/``);
2. the arm (``robot_model/``);
3. the protocol parties: node, remote site and links (``server/``), the console agent,
   its rules and operators (``console/agent/``, ``console/rules/``, ``console/operators/``);
4. the scenario schema and what a run records (``scenarios/schema/``);
5. the two runtimes and the consoles' UI (``scenarios/virtual/``, ``server/live/``,
   ``console/app/``);
6. scoring, reports, recordings and the CLI (``scenarios/scoring/``,
   ``scenarios/report/``, ``scenarios/recording/``, ``mmteleop/cli/``).

The repository's folders ``console``, ``server``, ``scenarios`` and ``robot_model`` are
the installed subpackages ``mmteleop.console`` and so on (pyproject.toml, package-dir).
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("console", "server", "scenarios", "robot_model")
LAYERS = {
    "mmteleop": 1,
    "mmteleop.messages": 1,
    "mmteleop.robot_model": 2,
    "mmteleop.console": 3,
    "mmteleop.console.agent": 3,
    "mmteleop.console.operators": 3,
    "mmteleop.console.rules": 3,
    "mmteleop.server": 3,
    "mmteleop.scenarios": 4,
    "mmteleop.scenarios.schema": 4,
    "mmteleop.console.app": 5,
    "mmteleop.scenarios.virtual": 5,
    "mmteleop.server.live": 5,
    "mmteleop.server.live.routes": 5,
    "mmteleop.cli": 6,
    "mmteleop.scenarios.recording": 6,
    "mmteleop.scenarios.report": 6,
    "mmteleop.scenarios.scoring": 6,
}
SPLIT = ("mmteleop.console", "mmteleop.scenarios")  # folders that hold only subpackages


def _modules() -> dict[str, Path]:
    """Dotted name (as installed) -> file, for every module of the project."""
    out = {}
    for top in ("mmteleop", *FOLDERS):
        for p in sorted((ROOT / top).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[0] != "mmteleop":
                parts = ["mmteleop", *parts]
            elif len(parts) > 1 and parts[1] in FOLDERS:
                continue  # the in-repo link mmteleop/<folder> -> ../<folder>
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def _package(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rsplit(".", 1)[0]


def layer_of(module: str) -> int:
    """The layer of ``module``: that of its folder (its package)."""
    path = _modules()[module]
    return LAYERS[_package(module, path)]


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (at any depth of its code)."""
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for m, p in modules.items():
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for n in names:
                if n in modules and n != m:
                    edges[m].add(n)
    return edges


def test_every_package_has_one_layer() -> None:
    """Each package is listed once, and each listed package exists."""
    modules = _modules()
    packages = {_package(m, p) for m, p in modules.items()}
    assert packages == set(LAYERS)


def test_split_folders_hold_only_subpackages() -> None:
    """``console/`` and ``scenarios/`` hold subpackages by layer, no loose modules."""
    loose = [
        m for m, p in _modules().items()
        if p.name != "__init__.py" and m.rsplit(".", 1)[0] in SPLIT
    ]
    assert not loose, loose


def test_no_module_imports_a_higher_layer() -> None:
    """The layer rule holds for every import in the project's code."""
    bad = [
        f"{m} (layer {layer_of(m)}) imports {t} (layer {layer_of(t)})"
        for m, targets in _imports(_modules()).items()
        for t in sorted(targets)
        if layer_of(t) > layer_of(m)
    ]
    assert not bad, "\n".join(bad)


def test_server_and_console_do_not_import_each_other() -> None:
    """Their shared enums live in ``mmteleop.method``; the CLI composes the two."""
    bad = [
        f"{m} imports {t}"
        for m, targets in _imports(_modules()).items()
        for t in sorted(targets)
        for a, b in (("mmteleop.server", "mmteleop.console"),
                     ("mmteleop.console", "mmteleop.server"))
        if (m == a or m.startswith(a + ".")) and (t == b or t.startswith(b + "."))
    ]
    assert not bad, "\n".join(bad)


def test_no_import_cycles() -> None:
    """No module imports itself round a loop of other modules."""
    edges = _imports(_modules())
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                cycles.append([*path[path.index(t) :], t])
            elif t not in state:
                visit(t, [*path, t])
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [m])
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_every_package_is_installed() -> None:
    """pyproject.toml lists every package, and maps each folder into ``mmteleop``."""
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = {_package(m, p) for m, p in _modules().items()}
    assert set(tool["packages"]) == packages
    assert tool["package-dir"] == {"mmteleop": "mmteleop"} | {
        f"mmteleop.{f}": f for f in FOLDERS
    }
