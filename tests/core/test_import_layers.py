"""The layers contract (issue 21), read from the source's own imports: no import cycle between modules, no import
of a higher layer, the core never imports a plugin and plugins never import each other.

Imports are read with ``ast`` from every module of ``gaussedit`` and of the first-party and example plugins,
function-level imports included (they still tie the modules together); ``if TYPE_CHECKING:`` blocks are left out
(annotations only). ``from package import name`` counts as an import of ``package.name`` when that is a module, else
of the package (as grimp and import-linter count them).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

LAYERS: tuple[tuple[str, ...], ...] = (
    ("gaussedit", "errors", "text_files", "memory", "devices", "allocator", "planning", "diagnostics"),
    ("config",),
    ("registry",),
    ("cameras",),
    ("scene", "protocols", "contracts", "segment"),
    ("io", "samplers", "render", "run"),
    ("concepts",),
    ("models",),
    ("guidance",),
    ("mesh", "evaluation", "refine", "select"),
    ("edit",),
    ("testing", "ui", "batch", "doctor"),
    ("cli",),
    ("__main__",),
)
"""gaussedit's packages bottom to top: a module may import its own layer's packages and those below, never above.
``gaussedit`` alone is the package's own ``__init__`` (the version)."""

PLUGIN_FORBIDDEN = {"cli", "ui", "batch", "__main__"}
"""Core packages a plugin must not import (they sit above every component)."""


def _packages() -> dict[str, Path]:
    packages = {"gaussedit": ROOT / "gaussedit"}
    for init in [*ROOT.glob("plugins/*/*/__init__.py"), *ROOT.glob("examples/*/src/*/__init__.py")]:
        packages[init.parent.name] = init.parent
    return packages


def _modules(packages: dict[str, Path]) -> dict[str, Path]:
    modules = {}
    for base in packages.values():
        for path in base.rglob("*.py"):
            parts = list(path.relative_to(base.parent).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped.update(id(child) for stmt in node.body for child in ast.walk(stmt))
    return skipped


def import_graph() -> dict[str, set[str]]:
    """Module -> the first-party modules it imports."""
    modules = _modules(_packages())
    graph: dict[str, set[str]] = defaultdict(set)
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        skipped = _type_checking_nodes(tree)
        graph[name]  # every module is a node
        for node in ast.walk(tree):
            if id(node) in skipped:
                continue
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join([*parts, base] if base else parts)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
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


def _core_package(module: str) -> str | None:
    """``gaussedit.edit.engine`` -> ``edit``; ``gaussedit`` -> ``gaussedit``; None outside the core."""
    parts = module.split(".")
    if parts[0] != "gaussedit":
        return None
    return parts[1] if len(parts) > 1 else "gaussedit"


LAYER_OF = {package: level for level, names in enumerate(LAYERS) for package in names}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_the_graph_is_read(graph) -> None:
    assert "gaussedit.edit.engine" in graph and "gaussedit.run.checkpoint" in graph["gaussedit.edit.engine"]
    assert any(m.startswith("gaussedit_onnx.") for m in graph)
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the checker itself


def test_no_import_cycles(graph) -> None:
    assert cycles(graph) == []


def test_every_core_package_has_a_layer(graph) -> None:
    packages = {_core_package(m) for m in graph} - {None}
    assert packages <= set(LAYER_OF), f"give these packages a layer in LAYERS: {sorted(packages - set(LAYER_OF))}"


def test_no_module_imports_a_higher_layer(graph) -> None:
    upward = []
    for module, targets in graph.items():
        mine = _core_package(module)
        if mine is None:
            continue
        for target in targets:
            theirs = _core_package(target)
            if theirs is not None and LAYER_OF[theirs] > LAYER_OF[mine]:
                upward.append(f"{module} -> {target}")
    assert not upward, "imports of a higher layer:\n" + "\n".join(sorted(upward))


def test_the_core_never_imports_a_plugin_and_plugins_never_each_other(graph) -> None:
    bad = []
    for module, targets in graph.items():
        top = module.split(".")[0]
        for target in targets:
            other = target.split(".")[0]
            if top == "gaussedit" and other != "gaussedit":
                bad.append(f"core imports a plugin: {module} -> {target}")
            elif top != "gaussedit" and other not in ("gaussedit", top):
                bad.append(f"plugin imports another plugin: {module} -> {target}")
            elif top != "gaussedit" and _core_package(target) in PLUGIN_FORBIDDEN:
                bad.append(f"plugin imports the application layer: {module} -> {target}")
    assert not bad, "\n".join(sorted(bad))
