"""No module of jcbf is in an import cycle (grimp's graph, function-level imports included).

import-linter's layers contract only orders the top-level stages; a cycle inside one stage
(e.g. a package ``__init__`` that dispatches to its submodules while they import constants
back from it) passes it. This test finds every strongly connected component of the module
import graph and fails listing its members and one shortest cycle through them.
"""

from __future__ import annotations

from collections import deque
from itertools import pairwise

import grimp


def _strongly_connected_components(graph) -> list[set[str]]:
    """Tarjan's algorithm, iterative (no recursion limit), on grimp's direct imports."""
    successors = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    index: dict[str, int] = {}
    lowlink: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[set[str]] = []
    counter = 0
    for root in sorted(successors):
        if root in index:
            continue
        index[root] = lowlink[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        work = [(root, iter(successors[root]))]
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = lowlink[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(successors.get(child, ()))))
                elif child in on_stack:
                    lowlink[node] = min(lowlink[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                lowlink[parent] = min(lowlink[parent], lowlink[node])
            if lowlink[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                components.append(component)
    return [c for c in components if len(c) > 1 or c & set(successors[next(iter(c))])]


def _shortest_cycle(graph, component: set[str]) -> list[str]:
    """One shortest cycle inside `component`, as [m0, m1, ..., m0] (BFS from each member)."""
    best: list[str] | None = None
    for start in sorted(component):
        parents: dict[str, str | None] = {start: None}
        queue = deque([start])
        found = None
        while queue and found is None:
            node = queue.popleft()
            for child in sorted(graph.find_modules_directly_imported_by(node) & component):
                if child == start:
                    found = node
                    break
                if child not in parents:
                    parents[child] = node
                    queue.append(child)
        if found is None:
            continue
        path = [found]
        while parents[path[-1]] is not None:
            path.append(parents[path[-1]])
        cycle = [*reversed(path), start]
        if best is None or len(cycle) < len(best):
            best = cycle
    assert best is not None
    return best


def _describe(graph, cycle: list[str]) -> str:
    """`a -> b (line 12) -> a (line 3)`, each edge with the line numbers of its imports."""
    parts = [cycle[0]]
    for importer, imported in pairwise(cycle):
        lines = sorted(
            d["line_number"]
            for d in graph.get_import_details(importer=importer, imported=imported)
        )
        parts.append(f"{imported} ({importer} line {', '.join(map(str, lines))})")
    return " -> ".join(parts)


def test_jcbf_has_no_import_cycles():
    graph = grimp.build_graph("jcbf", cache_dir=None)
    cycles = [
        f"{', '.join(sorted(c))}\n  e.g. {_describe(graph, _shortest_cycle(graph, c))}"
        for c in _strongly_connected_components(graph)
    ]
    assert not cycles, "import cycles in jcbf:\n" + "\n".join(sorted(cycles))


def test_cycle_check_finds_a_cycle():
    """The check itself works: a synthetic two-module cycle and a self-import are found."""
    graph = grimp.ImportGraph()
    for name in ("pkg", "pkg.a", "pkg.b", "pkg.c", "pkg.d"):
        graph.add_module(name)
    graph.add_import(importer="pkg.a", imported="pkg.b", line_number=1, line_contents="")
    graph.add_import(importer="pkg.b", imported="pkg.a", line_number=2, line_contents="")
    graph.add_import(importer="pkg.c", imported="pkg.a", line_number=3, line_contents="")
    graph.add_import(importer="pkg.d", imported="pkg.d", line_number=4, line_contents="")
    components = _strongly_connected_components(graph)
    assert sorted(map(sorted, components)) == [["pkg.a", "pkg.b"], ["pkg.d"]]
    assert _shortest_cycle(graph, {"pkg.a", "pkg.b"}) == ["pkg.a", "pkg.b", "pkg.a"]
