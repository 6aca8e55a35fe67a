"""navcot's own import graph, function-local imports counted: module cycles, package cycles, and how many
of the imports sit inside functions (issue 35: 0 of each cycle; function-local imports for torch-sized
third-party libraries only).

Usage: python bench/import_graph.py [src]   (exit 1 when a cycle is found)

An edge A -> B: module A imports navcot module B anywhere in its text (module level, in a function, under
TYPE_CHECKING excepted: those never run). Importing a.b.c runs a/__init__ and a/b/__init__ too, so those are
edges as well. A package cycle is one among the first-level parts (navcot_cli.models, .training, ...;
a top-level module is its own part).
"""

from __future__ import annotations

import ast
import pathlib
import sys


def module_name(root: pathlib.Path, p: pathlib.Path) -> str:
    parts = list(p.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the import nodes under `if TYPE_CHECKING:` (they never run)."""
    skip = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
            skip |= {id(m) for stmt in n.body for m in ast.walk(stmt)}
    return skip


def imports(root: pathlib.Path, modules: set[str], name: str, is_pkg: bool, tree: ast.AST):
    """(target module, function-local?) for each navcot import in a module's tree."""
    skip = type_checking_nodes(tree)
    local = {
        id(m) for f in ast.walk(tree) if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef) for m in ast.walk(f)
    }
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    for n in ast.walk(tree):
        if id(n) in skip or not isinstance(n, ast.Import | ast.ImportFrom):
            continue
        if isinstance(n, ast.Import):
            targets = [a.name for a in n.names]
        else:
            base = ".".join(here[: len(here) - n.level + 1]) if n.level else ""
            mod = f"{base}.{n.module}".strip(".") if n.module else base
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod for a in n.names]
        for t in targets:
            parts = t.split(".")
            for i in range(1, len(parts) + 1):  # the packages above run too
                t2 = ".".join(parts[:i])
                if t2 in modules and t2 != name and not name.startswith(t2 + "."):
                    yield t2, id(n) in local


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def main() -> int:
    root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "src")
    files = {module_name(root, p): p for p in sorted(root.rglob("*.py"))}
    modules = set(files)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    n_local = n_all = 0
    for name, p in files.items():
        tree = ast.parse(p.read_text())
        for target, local in imports(root, modules, name, p.name == "__init__.py", tree):
            graph[name].add(target)
            n_all += 1
            n_local += local
    part = {m: ".".join(m.split(".")[:2]) for m in modules}
    packages: dict[str, set[str]] = {}
    for a, bs in graph.items():
        packages.setdefault(part[a], set()).update(
            part[b] for b in bs if part[b] != part[a] and part[b] != "navcot_cli"
        )
    mod_cycles, pkg_cycles = cycles(graph), cycles(packages)
    print(f"navcot imports: {n_all}, inside functions: {n_local} ({100 * n_local / max(1, n_all):.0f}%)")
    print(f"module cycles: {len(mod_cycles)}")
    for c in mod_cycles:
        print("  " + " <-> ".join(c))
    print(f"package cycles: {len(pkg_cycles)}")
    for c in pkg_cycles:
        print("  " + " <-> ".join(c))
    return 1 if mod_cycles or pkg_cycles else 0


if __name__ == "__main__":
    sys.exit(main())
