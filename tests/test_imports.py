"""The import graph of the packages: ``layers <- torchnav <- training``, no cycles.

Every ``import`` and ``from ... import`` is read from the source, those inside functions
too. The one upward edge allowed is the command line (``torchnav.cli`` and its modules)
importing :mod:`training` inside its subcommand functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("layers", "torchnav", "training")  # lowest first


def _modules() -> dict[str, Path]:
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


MODULES = _modules()


def _source(module: str, node: ast.ImportFrom) -> str:
    """The absolute name of what ``from ... import`` in ``module`` imports from."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if MODULES[module].name != "__init__.py":
        base.pop()
    base = base[: len(base) - node.level + 1]
    return ".".join([*base, node.module] if node.module else base)


def _targets(module: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    """The project modules an import statement of ``module`` names."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        parent = _source(module, node)
        names = [
            f"{parent}.{a.name}" if f"{parent}.{a.name}" in MODULES else parent for a in node.names
        ]
    found = []
    for name in names:
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name and name != module:
            found.append(name)
    return found


def _graph() -> tuple[dict[str, set[str]], dict[tuple[str, str], bool]]:
    """Edges, and per edge whether some import of it sits at module level."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    top_level: dict[tuple[str, str], bool] = {}
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(), str(path))
        at_top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for target in _targets(module, node):
                    graph[module].add(target)
                    edge = (module, target)
                    top_level[edge] = top_level.get(edge, False) or id(node) in at_top
    return graph, top_level


GRAPH, TOP_LEVEL = _graph()


def _cycle() -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(GRAPH[u]):
            if state.get(v) == 1:
                return [*stack[stack.index(v) :], v]
            if v not in state and (found := visit(v)):
                return found
        stack.pop()
        state[u] = 2
        return None

    for module in sorted(GRAPH):
        if module not in state and (found := visit(module)):
            return found
    return None


def test_the_graph_is_read():
    assert "training.runs" in GRAPH["training.dqn"]
    assert "torchnav.config" in GRAPH["training.runs"]


def test_no_module_imports_itself_back():
    cycle = _cycle()
    assert cycle is None, " -> ".join(cycle or [])


@pytest.mark.parametrize("package", PACKAGES)
def test_no_upward_imports(package):
    rank = {p: i for i, p in enumerate(PACKAGES)}
    upward = [
        (m, t)
        for m in GRAPH
        if m.split(".")[0] == package
        for t in GRAPH[m]
        if rank[t.split(".")[0]] > rank[package]
    ]
    allowed = [
        (m, t)
        for m, t in upward
        if m.split(".")[:2] == ["torchnav", "cli"] and not TOP_LEVEL[(m, t)]
    ]
    assert sorted(set(upward) - set(allowed)) == []


def _private_in(module: str, tree: ast.Module) -> list[str]:
    """Every ``from X import _y`` in ``module`` (inside functions too) where ``X`` is another
    module of ours (or ``X._y`` is one) and ``_y`` is private: one leading underscore, not
    a dunder."""
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom):
            continue
        source = _source(module, node)
        if source.split(".")[0] not in PACKAGES:
            continue
        for alias in node.names:
            name = alias.name
            if not name.startswith("_") or (name.startswith("__") and name.endswith("__")):
                continue
            if source != module or f"{source}.{name}" in MODULES:
                found.append(f"{module}:{node.lineno} imports {source}.{name}")
    return found


PRIVATE_IMPORTS = [
    found
    for module, path in MODULES.items()
    for found in _private_in(module, ast.parse(path.read_text(), str(path)))
]


def test_private_imports_are_found():
    """The scan reads relative imports and imports inside functions; dunders, public names
    and other packages' private names are not ours to report."""
    source = (
        "from ..render import _check_poses, ray_triangle_intersect\n"
        "from numpy import _globals\n"
        "def f():\n"
        "    from layers.tuning import __all__, _width\n"
    )
    assert _private_in("torchnav.envs.navigation", ast.parse(source)) == [
        "torchnav.envs.navigation:1 imports torchnav.render._check_poses",
        "torchnav.envs.navigation:4 imports layers.tuning._width",
    ]


def test_no_private_name_imported_from_another_module():
    """What a sibling needs is public API of its module: no ``from X import _y`` between
    modules of ``layers``, ``torchnav`` and ``training``."""
    assert PRIVATE_IMPORTS == [], "\n".join(PRIVATE_IMPORTS)
