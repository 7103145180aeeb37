"""The package's modules import each other without cycles.

The graph is read from the source with ``ast``: every ``import`` and ``from ... import`` of every
``cgvu/**/*.py``, including those inside functions (a lazy import is still a dependency), each to
the most specific ``cgvu`` module it names (``from cgvu.outputs import write`` -> ``cgvu.outputs.write``;
``from cgvu.pipeline import Pipeline`` -> ``cgvu.pipeline``). A package's parent ``__init__``, which
Python runs first, is not counted as a dependency: re-exporting a submodule's names from its package
is no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import cgvu

PACKAGE_DIR = Path(cgvu.__file__).parent


def module_files(package_dir: Path = PACKAGE_DIR) -> dict[str, Path]:
    """Dotted module name -> its file, for every ``.py`` under the package."""
    out = {}
    for p in sorted(package_dir.rglob("*.py")):
        parts = [package_dir.name, *p.relative_to(package_dir).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def import_graph(files: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (anywhere in its source)."""
    graph = {}
    for name, path in files.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name in files)
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolved against the importing module's package
                    base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for a in node.names:
                    if f"{target}.{a.name}" in files:  # a submodule
                        deps.add(f"{target}.{a.name}")
                    elif target in files:  # a name defined in the module
                        deps.add(target)
        deps.discard(name)
        graph[name] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a path [a, b, ..., a], or None (depth-first search, deterministic order)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done (no cycle through it)
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                return path[path.index(dep) :] + [dep]
            if dep not in state and (cycle := visit(dep)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_package_has_no_import_cycles():
    files = module_files()
    assert {"cgvu", "cgvu.pipeline", "cgvu.outputs.write", "cgvu.app.settings"} <= set(files)
    cycle = find_cycle(import_graph(files))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_a_lazy_import_cycle(tmp_path):
    """The reader and the search on a small package: a cycle closed by an import inside a function
    (and a relative one) is found; a package re-exporting its submodule is not a cycle."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from pkg.sub.b import f\n")
    (pkg / "a.py").write_text("import os\nfrom pkg.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..c import g\n    return g\n")
    (pkg / "c.py").write_text("def g():\n    from pkg import a\n    return a\n")
    graph = import_graph(module_files(pkg))
    assert graph == {"pkg": set(), "pkg.a": {"pkg.sub.b"}, "pkg.c": {"pkg.a"}, "pkg.sub": {"pkg.sub.b"}, "pkg.sub.b": {"pkg.c"}}
    assert find_cycle(graph) == ["pkg.a", "pkg.sub.b", "pkg.c", "pkg.a"]
    (pkg / "c.py").write_text("def g():\n    return 1\n")
    assert find_cycle(import_graph(module_files(pkg))) is None
