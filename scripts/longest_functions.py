"""The longest functions of the package and the app, by lines (decorators and docstring included).

    .venv/bin/python scripts/longest_functions.py [--top 5] [--limit 80] [PATH ...]

Prints the ``--top`` longest; exits 1 when one is longer than ``--limit`` lines (0: no limit).
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def functions(paths: list[Path]) -> list[tuple[int, str]]:
    """(lines, "file:line name") of every function and method under ``paths``."""
    out = []
    for path in paths:
        path = path.resolve()
        files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
        for f in files:
            tree = ast.parse(f.read_text(), filename=str(f))
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                    out.append(
                        (
                            node.end_lineno - start + 1,
                            f"{f.relative_to(ROOT) if f.is_relative_to(ROOT) else f}:{node.lineno} {node.name}",
                        )
                    )
    return sorted(out, reverse=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="*", type=Path, default=[ROOT / "cgvu", ROOT / "app.py"])
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--limit", type=int, default=0)
    a = ap.parse_args(argv)
    found = functions(a.paths)
    for n, where in found[: a.top]:
        print(f"{n:5d}  {where}")
    over = [f for f in found if a.limit and f[0] > a.limit]
    if over:
        print(f"{len(over)} function(s) over {a.limit} lines", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
