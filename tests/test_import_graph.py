"""Imports point down only: no circle between library modules, nothing outside ``cli/`` imports ``cli/``.

The layers, top to bottom (docs/design.md, "Layers"): the command line; recipes (chains of stages,
their budgets, evaluation of checkpoints); serving and baselines; evaluation; the policy; training
and RL; models, data and envs; the shared contracts (action space, prompts, presets, errors,
resources). A module may import its own layer's modules or lower ones, never a higher layer's.
Imports inside functions count too: a circle hidden in a function still ties two modules together.
The graph is read with ``ast``; nothing is imported.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "unified_vla"

# The package (first name below unified_vla) -> its layer; a top-level module not listed is a contract (0).
LAYERS = {
    "cli": 7,
    "recipes": 6,
    "serving": 5, "baselines": 5,
    "evaluation": 4,
    "policy": 3,
    "training": 2, "rl": 2,
    "models": 1, "data": 1, "envs": 1,
}
# Same-layer packages that must not import each other: models, data and envs each stand alone
# (data may render the envs' scenes for its vision-language questions).
INDEPENDENT = {("models", "data"), ("models", "envs"), ("envs", "models"), ("envs", "data"), ("data", "models")}


def _modules() -> dict[str, Path]:
    modules = {}
    for path in PACKAGE.rglob("*.py"):
        if "_shipped" in path.parts:
            continue
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    return modules


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [f"{node.module}.{alias.name}" for alias in node.names]
            for target in targets:
                if target.startswith("unified_vla"):
                    found = resolve(target)
                    if found and found != name:
                        graph[name].add(found)
    return graph


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


GRAPH = _imports(_modules())


def test_the_graph_is_read():
    assert "unified_vla.models.flow_vla" in GRAPH["unified_vla.models.modeling"]
    assert len(GRAPH) > 50


def test_no_import_circles():
    assert _cycles(GRAPH) == []


def test_a_planted_circle_is_found():
    planted = {**GRAPH, "unified_vla.errors": GRAPH["unified_vla.errors"] | {"unified_vla.presets"}}
    assert any("unified_vla.errors" in cycle for cycle in _cycles(planted))


def test_nothing_outside_cli_imports_cli():
    offenders = [f"{a} -> {b}" for a, targets in GRAPH.items() for b in targets
                 if _package(b) == "cli" and _package(a) != "cli"]
    assert offenders == []


def test_imports_point_down_only():
    offenders = []
    for a, targets in GRAPH.items():
        for b in targets:
            pa, pb = _package(a), _package(b)
            if pa == pb:
                continue
            if LAYERS.get(pb, 0) > LAYERS.get(pa, 0) or (pa, pb) in INDEPENDENT:
                offenders.append(f"{a} -> {b}")
    assert offenders == []


def test_every_package_has_a_layer():
    packages = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages <= set(LAYERS), f"add {sorted(packages - set(LAYERS))} to LAYERS"
