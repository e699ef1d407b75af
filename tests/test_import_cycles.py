"""No import cycles in haptic/, counting the imports inside functions too.

A cycle hidden in a function-level import still ties two modules into one unit: neither can
be read, tested or moved without the other, and the import order decides which half is
half-initialised. The graph is built from the source with ast (nothing is imported):
every ``import`` and ``from ... import`` anywhere in a module, relative ones resolved, and
``from pkg import name`` meaning the submodule ``pkg.name`` when there is one. Imports under
``if TYPE_CHECKING:`` are left out: they never run, so they cannot form a cycle at run time.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "haptic"


def module_names(root: Path) -> dict[str, Path]:
    """Dotted name -> file, for every module of the package (a package is its __init__)."""
    out: dict[str, Path] = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST):
    """Every Import/ImportFrom node, at any depth, except those only for type checkers."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _resolve_base(node: ast.ImportFrom, name: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    here = name.split(".") if is_package else name.split(".")[:-1]
    keep = len(here) - (node.level - 1)
    if keep <= 0:
        raise ValueError(f"{name}: relative import beyond the top package")
    base = here[:keep]
    if node.module:
        base += node.module.split(".")
    return ".".join(base)


def _known_prefix(dotted: str, modules: dict[str, Path]) -> str | None:
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in modules:
            return candidate
    return None


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    modules = module_names(root)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        is_package = path.name == "__init__.py"
        for node in _imports(tree):
            targets: list[str | None] = []
            if isinstance(node, ast.Import):
                targets = [_known_prefix(a.name, modules) for a in node.names]
            else:
                base = _resolve_base(node, name, is_package)
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in modules else _known_prefix(base, modules))
            graph[name].update(t for t in targets if t is not None and t != name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a path that comes back to its start) per strongly connected component."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0

    for start in sorted(graph):
        if start in index:
            continue
        # iterative Tarjan: (node, iterator over its successors)
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            advanced = False
            for nxt in successors:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    components.append(sorted(comp))
    return [_one_cycle(graph, comp) for comp in sorted(components)]


def _one_cycle(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """The shortest way from the component's first module back to itself, inside it."""
    members = set(comp)
    start = comp[0]
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt_frontier = []
        for node in frontier:
            for nxt in sorted(graph[node] & members):
                if nxt == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(came_from[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if nxt not in came_from:
                    came_from[nxt] = node
                    nxt_frontier.append(nxt)
        frontier = nxt_frontier
    raise AssertionError(f"no cycle through {start} in {comp}")  # a component always has one


def test_haptic_has_no_import_cycle():
    found = cycles(import_graph())
    assert not found, "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)


def _write(root: Path, rel: str, text: str) -> None:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)


def test_the_check_sees_function_level_relative_and_submodule_imports(tmp_path):
    """The detector itself: each way of importing below makes one cycle it must report."""
    _write(tmp_path, "haptic/__init__.py", "")
    _write(tmp_path, "haptic/a/__init__.py", "")
    # a function-level relative import closing a cycle with a module-level absolute one
    _write(tmp_path, "haptic/a/x.py", "def f():\n    from .y import g\n")
    _write(tmp_path, "haptic/a/y.py", "import haptic.a.x\n")
    # `from pkg import mod` is the submodule; `from ..pkg import name` the package
    _write(tmp_path, "haptic/b/__init__.py", "from ..a import x\n")
    _write(tmp_path, "haptic/c.py", "from haptic import b\n")
    _write(tmp_path, "haptic/b/z.py", "from haptic import c\n")
    _write(tmp_path, "haptic/b/w.py", "from .z import name\n")
    # only for type checkers: no edge
    _write(
        tmp_path,
        "haptic/d.py",
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import e\n",
    )
    _write(tmp_path, "haptic/e.py", "from . import d\n")
    graph = import_graph(tmp_path)
    assert graph["haptic.a.x"] == {"haptic.a.y"}
    assert graph["haptic.b"] == {"haptic.a.x"}
    assert graph["haptic.c"] == {"haptic.b"}
    assert graph["haptic.b.w"] == {"haptic.b.z"}
    assert graph["haptic.d"] == set()
    assert cycles(graph) == [["haptic.a.x", "haptic.a.y", "haptic.a.x"]]
    # a cycle through a package's __init__ is found too
    _write(tmp_path, "haptic/a/x.py", "from haptic.b import w\n")
    found = cycles(import_graph(tmp_path))
    assert found == [
        ["haptic.a.x", "haptic.b.w", "haptic.b.z", "haptic.c", "haptic.b", "haptic.a.x"]
    ]


@pytest.mark.parametrize("bad", ["from .... import x\n"])
def test_a_relative_import_beyond_the_package_is_an_error(tmp_path, bad):
    _write(tmp_path, "haptic/__init__.py", "")
    _write(tmp_path, "haptic/m.py", bad)
    with pytest.raises(ValueError, match="beyond the top package"):
        import_graph(tmp_path)
