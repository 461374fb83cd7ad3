"""The layer rule, read from the imports: a module imports only its own layer or below,
and no two modules import each other (directly or round a loop).

The layers (docs/architecture.md, "Layers"), lowest first; a module's layer
is that of the longest prefix listed:

1. shared pieces: messages, errors, clock, scheduler, delay upkeep, arbiter, grouping;
2. the arm;
3. the protocol parties (node, remote site, console agent) and the emulated links;
4. the scenario schema and what a run records;
5. the two runtimes and the consoles' UI;
6. reports, exports and the CLI.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mmteleop", "robot_model", "server", "console", "scenarios")
LAYERS = {
    "mmteleop": 1,
    "robot_model": 2,
    "server": 3,
    "console": 3,
    "scenarios.config": 4,
    "scenarios.config_links": 4,
    "scenarios.config_tables": 4,
    "scenarios.agents": 4,
    "scenarios.trace": 4,
    "scenarios.trace_frozen": 4,
    "scenarios.runner": 5,
    "scenarios.warmup": 5,
    "server.live": 5,
    "console.client": 5,
    "console.client_ui": 5,
    "console.viser_app": 5,
    "console.scene": 5,
    "console.status_view": 5,
    "console.controls": 5,
    "console.ik": 5,
    "scenarios": 6,
    "mmteleop.cli": 6,
    "mmteleop.cli_live": 6,
    "mmteleop.cli_output": 6,
    "mmteleop.cli_runs": 6,
    "console.launch": 6,
    "server.live.cli": 6,
}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def layer_of(module: str) -> int:
    """The layer of ``module``: that of its longest listed prefix."""
    best = ""
    for prefix in LAYERS:
        if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > len(best):
            best = prefix
    return LAYERS[best]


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


def test_every_module_has_a_layer() -> None:
    """Each module falls under a listed prefix (a new package needs a place)."""
    for m in _modules():
        assert m.split(".")[0] in PACKAGES
        layer_of(m)


def test_no_module_imports_a_higher_layer() -> None:
    """The layer rule holds for every import in the project's code."""
    bad = [
        f"{m} (layer {layer_of(m)}) imports {t} (layer {layer_of(t)})"
        for m, targets in _imports(_modules()).items()
        for t in sorted(targets)
        if layer_of(t) > layer_of(m)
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
