"""The library's imports form layers: no circle among its modules, none among its parts.

Counted from the source with `ast` (module-level and function-level imports alike, so a
circle hidden inside a function counts): an edge ``a -> b`` for every ``import kstar_rl.b`` or
``from kstar_rl.b import x`` in ``a`` (``x`` itself when it is a module). Circles are the
strongly connected groups of that graph (Tarjan). A part is ``kstar_rl``'s top-level module or
package (``modules``, ``data``, ``training``, ...); the parts' graph without a circle is a
layer order in which every arrow runs down.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "kstar_rl"


def library_modules() -> dict[str, Path]:
    modules = {}
    for path in ROOT.rglob("*.py"):
        name = ".".join(path.relative_to(ROOT.parent).with_suffix("").parts)
        modules[name.removesuffix(".__init__")] = path
    return modules


def import_edges(modules: dict[str, Path]) -> dict[str, set[str]]:
    def resolve(target: str) -> str:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        return target

    edges = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [resolve(f"{node.module}.{a.name}") for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [resolve(a.name) for a in node.names]
            edges[name] |= {t for t in targets if t.startswith("kstar_rl") and t != name}
    return edges


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one node (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in edges.get(node, ()):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for node in list(edges):
        if node not in index:
            visit(node)
    return found


def part(module: str) -> str:
    return module.split(".")[1] if "." in module else module


def test_the_circle_finder_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_itself_round_a_circle():
    edges = import_edges(library_modules())
    assert sum(len(e) for e in edges.values()) > 100  # the scan sees the library's imports
    assert circles(edges) == []


def test_the_parts_form_layers():
    parts: dict[str, set[str]] = {}
    for module, targets in import_edges(library_modules()).items():
        parts.setdefault(part(module), set()).update(
            part(t) for t in targets if part(t) != part(module)
        )
    assert {"data", "modules", "training"} <= parts["training"] | {"training"}
    assert "checkpoints" not in parts["modules"]  # the model sits below what saves it
    assert circles(parts) == []
